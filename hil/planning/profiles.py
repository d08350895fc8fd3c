"""Phase profiles: jerk-limited joint motion of the four axes (z, j1, j2, j3) as plain data.

A profile is piecewise cubic: between knots every axis moves with constant jerk, so position,
velocity, acceleration and jerk are exact at any time. Each axis is an `AxisCurve`, read from a
ruckig trajectory (the knots come from ruckig's own per-axis profiles), a hold at rest, or
several of those one after the other; `from_curves` puts four of them on one time grid.
Units: z in metres, j1..j3 in radians, time in seconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
from ruckig import Trajectory

PhaseName = Literal[
    "home_to_approach",
    "descend_pick",
    "grasp",
    "lift_pick",
    "transfer",
    "descend_place",
    "release",
    "lift_place",
    "return",
    "retreat",
]
# One box's phases in order; "retreat" (straight up from where the arm stopped) only precedes the
# return home after a box was lost on the way.
PHASE_NAMES: tuple[PhaseName, ...] = get_args(PhaseName)[:-1]
DWELL_PHASES: tuple[PhaseName, ...] = ("grasp", "release")
VERTICAL_PHASES: tuple[PhaseName, ...] = ("descend_pick", "lift_pick", "descend_place", "lift_place", "retreat")
HORIZONTAL_PHASES: tuple[PhaseName, ...] = ("home_to_approach", "transfer", "return")
AXES = 4
# Knots closer than this are merged: ruckig reports zero-length profile sections.
_KNOT_EPS_S = 1e-12
# Curves put side by side must end together to this tolerance.
_DURATION_TOL_S = 1e-9


def _evaluate(knots_t_s, q, qd, qdd, jerk, t_s):
    """(q, qd, qdd, jerk) of a piecewise-constant-jerk motion at times `t_s`, clamped to its span."""
    # minimum/maximum rather than np.clip: the same numbers, without clip's per-call overhead on short arrays.
    t = np.minimum(np.maximum(np.asarray(t_s, dtype=float), 0.0), knots_t_s[-1])
    k = np.minimum(np.maximum(np.searchsorted(knots_t_s, t, side="right") - 1, 0), len(jerk) - 1)
    tau = t - knots_t_s[k]
    if q.ndim == 2:
        tau = tau[..., None]
    q0, v0, a0, j = q[k], qd[k], qdd[k], jerk[k]
    # The end time gives the end knot itself, not the last cubic evaluated there (off by rounding).
    end = t >= knots_t_s[-1]
    if q.ndim == 2:
        end = end[..., None]
    return (
        np.where(end, q[-1], q0 + tau * (v0 + tau * (a0 / 2.0 + tau * j / 6.0))),
        np.where(end, qd[-1], v0 + tau * (a0 + tau * j / 2.0)),
        np.where(end, qdd[-1], a0 + tau * j),
        j,
    )


def _frozen(*arrays: np.ndarray) -> None:
    for array in arrays:
        array.setflags(write=False)


# A phase ending faster than this (m/s or rad/s) on some axis blends into the next one; below it,
# the end velocity is rounding noise of a rest-to-rest profile.
END_SPEED_MIN = 1e-9


@dataclass(frozen=True)
class AxisState:
    """Position, velocity and acceleration of the four axes at one instant (SI)."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray

    @classmethod
    def at_rest(cls, q) -> AxisState:
        """A state standing still at `q`."""
        q = np.asarray(q, dtype=float)
        return cls(q=q, qd=np.zeros_like(q), qdd=np.zeros_like(q))


@dataclass(frozen=True)
class ProfileSamples:
    """A profile sampled on a time grid: `t_s` (N,), the rest (N, 4)."""

    t_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    jerk: np.ndarray


@dataclass(frozen=True, eq=False)
class AxisCurve:
    """One axis over [0, duration_s]: knots (K+1,), the state there (K+1,) and the jerk inside each segment (K,)."""

    knots_t_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    jerk: np.ndarray

    def __post_init__(self):
        _frozen(self.knots_t_s, self.q, self.qd, self.qdd, self.jerk)

    @property
    def duration_s(self) -> float:
        """Length of the curve."""
        return float(self.knots_t_s[-1])

    def evaluate(self, t_s):
        """(q, qd, qdd, jerk) at time(s) `t_s`, clamped to [0, duration_s]."""
        return _evaluate(self.knots_t_s, self.q, self.qd, self.qdd, self.jerk, t_s)


def axis_curves(trajectory: Trajectory) -> tuple[AxisCurve, ...]:
    """Each axis of a calculated single-section ruckig trajectory, exactly."""
    duration = trajectory.duration
    curves = []
    for axis, profile in enumerate(trajectory.profiles[0]):
        # Ruckig's optional two-piece brake pre-profile, then its seven pieces.
        starts = np.concatenate([[0.0], np.cumsum(np.concatenate([profile.brake.t, profile.t]))])
        jerks = np.concatenate([profile.brake.j, profile.j, [0.0]])
        knots = _merge_knots(np.append(starts, duration), duration)
        states = np.array([[values[axis] for values in trajectory.at_time(float(t))] for t in knots])
        middle = (knots[:-1] + knots[1:]) / 2.0
        jerk = jerks[np.clip(np.searchsorted(starts, middle, side="right") - 1, 0, len(jerks) - 1)]
        curves.append(AxisCurve(knots, states[:, 0], states[:, 1], states[:, 2], jerk))
    return tuple(curves)


def _merge_knots(times: np.ndarray, duration_s: float) -> np.ndarray:
    """Sorted knots within [0, duration], near-duplicates merged, ending exactly at the duration."""
    knots = np.unique(np.clip(times, 0.0, duration_s))
    knots = knots[np.append(True, np.diff(knots) > _KNOT_EPS_S)]
    if len(knots) < 2:
        knots = np.append(knots, duration_s)
    knots[-1] = duration_s
    return knots


def hold(value: float, duration_s: float) -> AxisCurve:
    """An axis standing still at `value`."""
    return AxisCurve(np.array([0.0, float(duration_s)]), np.full(2, float(value)), np.zeros(2), np.zeros(2),
                     np.zeros(1))


def concatenate(curves: Sequence[AxisCurve]) -> AxisCurve:
    """Curves one after the other; each must start in the state the previous one ended in."""
    kept = [c for c in curves if c.duration_s > 0.0] or [curves[0]]
    offsets = np.concatenate([[0.0], np.cumsum([c.duration_s for c in kept])])
    parts = [(c.knots_t_s + offset, c.q, c.qd, c.qdd) for c, offset in zip(kept, offsets)]
    pick = [slice(None)] + [slice(1, None)] * (len(parts) - 1)
    t, q, qd, qdd = (np.concatenate([part[i][s] for part, s in zip(parts, pick)]) for i in range(4))
    return AxisCurve(t, q, qd, qdd, np.concatenate([c.jerk for c in kept]))


def window(curve: AxisCurve, start_s: float, end_s: float) -> AxisCurve:
    """The part of `curve` between `start_s` and `end_s`, re-timed to start at 0."""
    inner = curve.knots_t_s[(curve.knots_t_s > start_s) & (curve.knots_t_s < end_s)]
    times = _merge_knots(np.concatenate([[start_s], inner, [end_s]]) - start_s, end_s - start_s)
    q, qd, qdd, _ = curve.evaluate(times + start_s)
    jerk = curve.evaluate((times[:-1] + times[1:]) / 2.0 + start_s)[3]
    return AxisCurve(times, q, qd, qdd, np.asarray(jerk, dtype=float))


@dataclass(frozen=True, eq=False)
class PhaseProfile:
    """One phase of one box: piecewise-constant-jerk motion of (z, j1, j2, j3) over [0, duration_s].

    `knots_t_s` (K+1,) are the segment boundaries, `knots_q/qd/qdd` (K+1, 4) the state there and
    `jerk` (K, 4) the constant jerk inside each segment. `carrying` is True while a box hangs on
    the cup (lift_pick, transfer, descend_place).
    """

    box: int
    name: PhaseName
    knots_t_s: np.ndarray
    knots_q: np.ndarray
    knots_qd: np.ndarray
    knots_qdd: np.ndarray
    jerk: np.ndarray
    carrying: bool

    def __post_init__(self):
        _frozen(self.knots_t_s, self.knots_q, self.knots_qd, self.knots_qdd, self.jerk)

    @property
    def duration_s(self) -> float:
        """Length of the phase."""
        return float(self.knots_t_s[-1])

    @property
    def starts_moving(self) -> bool:
        """True when some axis moves at the start (blended into from the phase before)."""
        return bool(np.any(np.abs(self.start.qd) > END_SPEED_MIN))

    @property
    def ends_moving(self) -> bool:
        """True when some axis still moves at the end (a blend into the next phase)."""
        return bool(np.any(np.abs(self.end.qd) > END_SPEED_MIN))

    @property
    def is_dwell(self) -> bool:
        """True for the grasp and release dwells (nothing moves, the valve switches)."""
        return self.name in DWELL_PHASES

    @property
    def valve_at_start(self) -> bool | None:
        """The vacuum valve as this phase starts: opened for the grasp, closed for the release (None: as it is).
        Every backend switches it on the phase's own start, so no command is needed at the boundary."""
        return {"grasp": True, "release": False}.get(self.name)

    @property
    def start(self) -> AxisState:
        """State at t = 0."""
        return AxisState(self.knots_q[0].copy(), self.knots_qd[0].copy(), self.knots_qdd[0].copy())

    @property
    def end(self) -> AxisState:
        """State at t = duration_s."""
        return AxisState(self.knots_q[-1].copy(), self.knots_qd[-1].copy(), self.knots_qdd[-1].copy())

    def evaluate(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd, jerk) at time(s) `t_s`, clamped to [0, duration_s]: (4,) for a scalar, (N, 4) for N times."""
        return _evaluate(self.knots_t_s, self.knots_q, self.knots_qd, self.knots_qdd, self.jerk, t_s)

    def at_time(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd) at time(s) `t_s`, clamped to [0, duration_s]."""
        return self.evaluate(t_s)[:3]

    def sample_times(self, dt_s: float) -> np.ndarray:
        """0, dt, 2 dt, ... and the end time (so the last interval may be shorter)."""
        if dt_s <= 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        t = np.arange(0.0, self.duration_s, dt_s)
        return np.append(t[self.duration_s - t > _KNOT_EPS_S], self.duration_s)

    def sample(self, dt_s: float) -> ProfileSamples:
        """The profile at `sample_times(dt_s)`."""
        t = self.sample_times(dt_s)
        q, qd, qdd, jerk = self.evaluate(t)
        return ProfileSamples(t_s=t, q=q, qd=qd, qdd=qdd, jerk=jerk)

    def position_range(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact (lowest, highest) position of each axis over the phase."""
        stacked = np.concatenate([self.knots_q, *self._turning_points()])
        return stacked.min(axis=0), stacked.max(axis=0)

    def peak_speed(self) -> np.ndarray:
        """Exact largest |velocity| of each axis over the phase (m/s for z, rad/s for j1..j3)."""
        dt = np.diff(self.knots_t_s)[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            tau = np.where(self.jerk != 0.0, -self.knots_qdd[:-1] / self.jerk, -1.0)
        tau = np.where((tau > 0.0) & (tau < dt), tau, 0.0)
        qd_at = self.knots_qd[:-1] + tau * (self.knots_qdd[:-1] + tau * self.jerk / 2.0)
        return np.maximum(np.abs(self.knots_qd).max(axis=0), np.abs(qd_at).max(axis=0))

    def _turning_points(self) -> list[np.ndarray]:
        """Positions where the velocity crosses zero inside a segment (the interior extrema)."""
        dt = np.diff(self.knots_t_s)[:, None]
        c2, c1, c0 = self.jerk / 2.0, self.knots_qdd[:-1], self.knots_qd[:-1]
        points = []
        for sign in (-1.0, 1.0):
            with np.errstate(divide="ignore", invalid="ignore"):
                root = np.sqrt(np.maximum(c1 * c1 - 4.0 * c2 * c0, 0.0))
                tau = np.where(c2 != 0.0, (-c1 + sign * root) / (2.0 * c2), np.where(c1 != 0.0, -c0 / c1, -1.0))
            inside = (tau > 0.0) & (tau < dt)
            tau = np.where(inside, tau, 0.0)
            points.append(self.knots_q[:-1] + tau * (c0 + tau * (c1 / 2.0 + tau * self.jerk / 6.0)))
        return points


def from_curves(curves: Sequence[AxisCurve], *, box: int, name: PhaseName, carrying: bool) -> PhaseProfile:
    """Four axis curves of equal duration on one time grid."""
    duration = max(c.duration_s for c in curves)
    if any(abs(c.duration_s - duration) > _DURATION_TOL_S for c in curves):
        raise ValueError(f"box {box}, {name}: axis curves end at different times")
    knots = _merge_knots(np.concatenate([c.knots_t_s for c in curves]), duration)
    middle = (knots[:-1] + knots[1:]) / 2.0
    at_knots = [c.evaluate(knots) for c in curves]
    return PhaseProfile(
        box=box,
        name=name,
        knots_t_s=knots,
        knots_q=np.stack([v[0] for v in at_knots], axis=-1),
        knots_qd=np.stack([v[1] for v in at_knots], axis=-1),
        knots_qdd=np.stack([v[2] for v in at_knots], axis=-1),
        jerk=np.stack([c.evaluate(middle)[3] for c in curves], axis=-1),
        carrying=carrying,
    )


def from_trajectory(trajectory: Trajectory, *, box: int, name: PhaseName, carrying: bool) -> PhaseProfile:
    """A phase holding exactly the motion of a calculated four-axis ruckig trajectory."""
    return from_curves(axis_curves(trajectory), box=box, name=name, carrying=carrying)


def dwell(q, duration_s: float, *, box: int, name: PhaseName, carrying: bool) -> PhaseProfile:
    """Standing still at `q` for `duration_s` (the grasp and release dwells)."""
    return from_curves([hold(v, duration_s) for v in np.asarray(q, dtype=float)], box=box, name=name,
                       carrying=carrying)
