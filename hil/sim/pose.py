"""A rigid pose in the world frame (metres, unit quaternion x, y, z, w) with the angles evaluation needs."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Pose:
    """Position (m) and orientation (quaternion x, y, z, w) of a frame in the world."""

    position_m: tuple[float, float, float]
    orientation_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    @property
    def rotation(self) -> np.ndarray:
        """3x3 rotation matrix; its columns are the frame's axes in world coordinates."""
        x, y, z, w = self.orientation_xyzw
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )

    @property
    def z_axis(self) -> tuple[float, float, float]:
        """The frame's z axis in world coordinates (the rotation's third column, without numpy)."""
        x, y, z, w = self.orientation_xyzw
        return (2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y))

    @property
    def yaw_rad(self) -> float:
        """Rotation of the frame's x axis about world Z, in [-pi, pi]."""
        x, y, z, w = self.orientation_xyzw
        return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))

    @property
    def tilt_rad(self) -> float:
        """Angle between the frame's z axis and world Z (0 = upright)."""
        x, y, _, _ = self.orientation_xyzw
        return math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y))))

    def to_local(self, point_m) -> np.ndarray:
        """A world point expressed in this frame."""
        return self.rotation.T @ (np.asarray(point_m, dtype=float) - np.asarray(self.position_m))
