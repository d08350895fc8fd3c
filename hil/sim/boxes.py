"""Boxes as the world knows them: identity, colour and size, and their ground-truth state."""

from __future__ import annotations

from dataclasses import dataclass

from hil.sim.pose import Pose


@dataclass(frozen=True)
class Box:
    """One box body: `number` is 1-based in creation order; size is (x, y, z) in its own frame."""

    number: int
    body_id: int
    colour: str
    rgb: tuple[int, int, int]
    size_m: tuple[float, float, float]
    mass_kg: float

    @property
    def half_extents_m(self) -> tuple[float, float, float]:
        """Half the size along each box axis."""
        x, y, z = self.size_m
        return (x / 2.0, y / 2.0, z / 2.0)


@dataclass(frozen=True)
class BoxState:
    """Ground truth of one box at one instant, for evaluation code."""

    box: Box
    pose: Pose
    held: bool
