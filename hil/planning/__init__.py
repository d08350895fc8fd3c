"""Pallet pattern, pick/place poses, feasibility and motion planning."""
