"""SCARA palletizing hardware-in-the-loop testbed."""

__version__ = "0.1.0"
