"""Fast reach tests for the pallet-shift search: the reach annulus, then a vectorised place check.

Both answer one question about a place point: can the arm put the tool there with every joint at
least `margin_rad` inside its limits, at one of the allowed tool yaws? The annulus is a necessary
condition that costs a distance per point; `PlaceReach.feasible` is the exact answer on the same
tool-yaw grid as `hil.kinematics.choose_grasp`, computed for many points at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.kinematics import ScaraGeometry

# Tool yaws tried first: every n-th allowed yaw. Most reachable points pass on these alone.
_COARSE_YAW_STRIDE = 8
# Points x yaws per numpy pass: large enough to amortise call overhead, small enough for the cache.
_CHUNK_ELEMENTS = 32768
# Samples of j2 over its range when bounding the annulus.
_RADIUS_SAMPLES = 4001
_TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class ReachAnnulus:
    """Distances from the J1 axis the tool point can take with every joint `margin_rad` inside its limits."""

    base_x_m: float
    inner_m: float
    outer_m: float

    def radius_m(self, xy_m: np.ndarray) -> np.ndarray:
        """Distance of points `[..., 2]` from the J1 axis."""
        return np.hypot(xy_m[..., 0] - self.base_x_m, xy_m[..., 1])

    def contains(self, xy_m: np.ndarray) -> np.ndarray:
        """True for each point `[..., 2]` inside the annulus."""
        r_m = self.radius_m(xy_m)
        return (r_m >= self.inner_m) & (r_m <= self.outer_m)


def shrunk_limits(geometry: ScaraGeometry, margin_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Joint limits (j1, j2, j3) moved inwards by the margin; lower > upper when nothing is left."""
    return np.asarray(geometry.lower_rad) + margin_rad, np.asarray(geometry.upper_rad) - margin_rad


def reach_annulus(geometry: ScaraGeometry, margin_rad: float) -> ReachAnnulus | None:
    """The annulus of tool distances from J1 over j2, j3 within their shrunk limits (j1 only turns
    it); None when the margin leaves a joint no range.

    The bounds are widened by how far the tool moves between j2 samples (and the outer one by the
    hair IK accepts beyond full stretch), so they are never tighter than the true ones and the
    annulus stays a necessary condition.
    """
    lower, upper = shrunk_limits(geometry, margin_rad)
    if (lower > upper).any():
        return None
    q2_rad = np.linspace(lower[1], upper[1], _RADIUS_SAMPLES)
    wrist = geometry.l1_m + geometry.l2_m * np.exp(1j * q2_rad)
    # Relative angle of link 3 to the wrist vector, over j3's range: the tool is nearest J1 when
    # it points back along the wrist vector and farthest when it points along it.
    start_rad = q2_rad + lower[2] - np.angle(wrist)
    end_rad = q2_rad + upper[2] - np.angle(wrist)
    r_wrist, l3 = np.abs(wrist), geometry.l3_m
    nearest = np.sqrt(np.maximum(r_wrist**2 + l3**2 + 2 * r_wrist * l3 * _min_cos(start_rad, end_rad), 0.0))
    farthest = np.sqrt(r_wrist**2 + l3**2 + 2 * r_wrist * l3 * -_min_cos(start_rad + np.pi, end_rad + np.pi))
    slack_m = (geometry.l2_m + l3) * (q2_rad[1] - q2_rad[0]) / 2.0
    return ReachAnnulus(
        base_x_m=geometry.base_x_m,
        inner_m=float(max(nearest.min() - slack_m, 0.0)),
        outer_m=float(min(farthest.max() + slack_m, geometry.max_reach_m * (1.0 + 1e-9))),
    )


def _min_cos(start_rad: np.ndarray, end_rad: np.ndarray) -> np.ndarray:
    """Smallest cosine over each angle interval [start, end] (end >= start)."""
    k = np.ceil((start_rad - np.pi) / _TWO_PI)
    holds_pi = np.pi + _TWO_PI * k <= end_rad
    return np.where(holds_pi, -1.0, np.minimum(np.cos(start_rad), np.cos(end_rad)))


def _wrap(angle_rad: np.ndarray) -> np.ndarray:
    """Angles to [-pi, pi); `hil.units.wrap_rad` without np.mod, which dominates this loop."""
    return angle_rad - _TWO_PI * np.floor((angle_rad + np.pi) / _TWO_PI)


@dataclass(frozen=True)
class PlaceReach:
    """Which place points have a tool yaw (from `tool_rad`) and elbow with every joint `margin_rad`
    inside its limits: the per-cell test of the shift search, for many points at once."""

    geometry: ScaraGeometry
    tool_rad: np.ndarray
    elbow_signs: tuple[float, ...]
    margin_rad: float

    def feasible(self, xy_m: np.ndarray) -> np.ndarray:
        """True for each place point `[n, 2]` that some allowed tool yaw and elbow reaches."""
        xy_m = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        ok = self._any_yaw(xy_m, self.tool_rad[::_COARSE_YAW_STRIDE])
        rest = np.flatnonzero(~ok)
        if rest.size and self.tool_rad.size > 1:
            ok[rest] = self._any_yaw(xy_m[rest], self.tool_rad)
        return ok

    def _any_yaw(self, xy_m: np.ndarray, tool_rad: np.ndarray) -> np.ndarray:
        ok = np.zeros(len(xy_m), dtype=bool)
        if tool_rad.size == 0:
            return ok
        rows = max(1, _CHUNK_ELEMENTS // tool_rad.size)
        for start in range(0, len(xy_m), rows):
            ok[start : start + rows] = self._chunk(xy_m[start : start + rows], tool_rad)
        return ok

    def _chunk(self, xy_m: np.ndarray, tool_rad: np.ndarray) -> np.ndarray:
        """The same IK as `hil.kinematics.inverse_array`, both elbows from one set of transcendentals."""
        g = self.geometry
        lower, upper = shrunk_limits(g, self.margin_rad)
        a = xy_m[:, :1] - g.base_x_m - g.l3_m * np.cos(tool_rad)
        b = xy_m[:, 1:] - g.l3_m * np.sin(tool_rad)
        cos_q2 = (a * a + b * b - g.l1_m**2 - g.l2_m**2) / (2.0 * g.l1_m * g.l2_m)
        reachable = np.abs(cos_q2) <= 1.0 + 1e-12
        cos_q2 = np.clip(cos_q2, -1.0, 1.0)
        q2_abs = np.arccos(cos_q2)
        elbow_rad = np.arctan2(g.l2_m * np.sqrt(1.0 - cos_q2 * cos_q2), g.l1_m + g.l2_m * cos_q2)
        bearing_rad = np.arctan2(b, a)
        ok = np.zeros(a.shape, dtype=bool)
        for sign in self.elbow_signs:
            q1 = _wrap(bearing_rad - sign * elbow_rad)
            q2 = sign * q2_abs
            q3 = _wrap(tool_rad - q1 - q2)
            ok |= (
                (q1 >= lower[0]) & (q1 <= upper[0])
                & (q2 >= lower[1]) & (q2 <= upper[1])
                & (q3 >= lower[2]) & (q3 <= upper[2])
            )
        return (ok & reachable).any(axis=1)
