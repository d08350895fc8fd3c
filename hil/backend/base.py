"""The Backend protocol: the only thing the cell's main loop sees of what moves the arm.

A backend only moves the axes: it executes one phase profile (`hil.planning.profiles.PhaseProfile`)
at a time and keeps a clock (the valve, the switch and the other signals are the cell's I/O,
`hil.cell.io.CellIO`; the plant is built by the runner and handed in): simulated time in the simulator (as
fast as the CPU allows, deterministic), the wall clock against a PLC (real time).

Contract, the same for every backend:
- `execute(phase)` returns when the phase is over and reports it in a `PhaseResult`: completed or
  not, and the largest tracking error per axis between the planned and the measured position.
  A phase ending with a non-zero velocity (a blend) is followed at once by the next `execute`;
  the backend keeps the motion going across the boundary.
- A phase must start where the previous one ended (or where `stop` left the arm); otherwise
  `execute` raises `PlanningError` before anything moves.
- A motion fault (the drive stopped with an error, a following error, `stop()` called from the
  sample hook) is a result: `completed=False` with `fault` saying why; the arm then stands still
  and `joint_state()` tells where.
- Losing the backend itself (link down, positions no longer known) raises `BackendError`; after
  it only `stop()` and `close()` may be called, and `joint_state().positions_known` is False.
- `execute(phase, then=(next, ...))` names the phases that come next; executing anything else
  next (or calling `stop`) drops those not yet under way. Give a blend's whole chain, up to the
  first phase that ends at rest: the backend may start none of it until all of it is there.
- `execute(phase, start_at_count=n)` (a phase from rest): the phase starts when the belt encoder
  count, `CellIO.belt_count`, reaches n; the arm holds still until then. The wait is not part of
  the phase: no tracking samples, no timeout; `PhaseResult.started_s` is when it started. Without
  it a phase starts at once, as before.
- `execute(phase, then=(next, ...), next_start_at_count=n)` (`phase` ends at rest, `next` starts
  from rest): `next` is to start when the belt count reaches n, as soon as `phase` has ended,
  whenever the caller gets to it; execute it next with `start_at_count=n`. A real-time backend
  hands the start to the PLC with `phase`, so the caller's latency at the boundary cannot make it late.
  `next` is the first of `then` that `phase` does not run into: a grasp or a release right after
  `phase` runs on from it (it switches the valve as it starts), so `next` may come after that dwell.
- `wait(duration_s)` lets time pass with the arm holding still: physics steps in simulation, a
  heartbeat-keeping sleep against a PLC.
Units: z in metres, j1..j3 in radians, times in seconds; joint order (z, j1, j2, j3).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, cast, runtime_checkable

import numpy as np

from hil.errors import HilError

if TYPE_CHECKING:  # the protocol module stays stdlib + numpy for every backend and the cell
    from hil.planning.profiles import PhaseProfile


class BackendError(HilError):
    """The backend cannot go on: its link is lost or the axis positions are no longer known."""


@dataclass(frozen=True)
class JointState:
    """Measured joint state at backend time `time_s`; velocities are zero when the backend cannot measure them."""

    q: np.ndarray
    qd: np.ndarray
    time_s: float
    positions_known: bool = True


@dataclass(frozen=True)
class TrackingSample:
    """One control sample during a phase: planned and measured positions at phase time `t_s`."""

    time_s: float
    t_s: float
    q_planned: np.ndarray
    q_measured: np.ndarray


SampleHook = Callable[[TrackingSample], None]


@dataclass(frozen=True)
class PhaseResult:
    """How one phase went: when it ran (backend time), whether it completed, and its tracking error.
    `slot` is the pallet slot the phase serves (the planner's `PhaseProfile.box`)."""

    slot: int
    name: str
    started_s: float
    ended_s: float
    completed: bool
    max_tracking_error: np.ndarray
    samples: int
    fault: str | None = None

    @classmethod
    def of(cls, phase: PhaseProfile, started_s: float, ended_s: float, worst: np.ndarray, samples: int,
           fault: str | None = None) -> PhaseResult:
        """The result of `phase`: completed exactly when there is no `fault`."""
        return cls(slot=phase.box, name=phase.name, started_s=started_s, ended_s=ended_s, completed=fault is None,
                   max_tracking_error=worst, samples=samples, fault=fault)

    @property
    def max_tracking_error_mm_mrad(self) -> tuple[float, float, float, float]:
        """The largest error per axis for people: z in mm, j1..j3 in mrad."""
        return cast("tuple[float, float, float, float]", tuple(float(v) * 1000.0 for v in self.max_tracking_error))


@runtime_checkable
class Backend(Protocol):
    """What executes the plan: `SimBackend` (physics) or a PLC backend (real motors, real time)."""

    #: True when the backend runs on the wall clock (a PLC): the caller must not block between
    #: samples while the arm moves. False for simulated time.
    real_time: bool

    @property
    def time_s(self) -> float:
        """The backend clock (s)."""

    def joint_state(self) -> JointState:
        """The measured joint state now."""

    def execute(self, phase: PhaseProfile, *, on_sample: SampleHook | None = None,
                then: Sequence[PhaseProfile] = (), start_at_count: int | None = None,
                next_start_at_count: int | None = None) -> PhaseResult:
        """Run one phase to its end; `on_sample` sees every control sample (and may call `stop`).

        `then` are the phases the caller executes next, in order, as far as known: a real-time
        backend prepares them while this one runs (a chain of blends must not wait for the caller).
        `start_at_count`: the phase starts when the belt encoder count, `CellIO.belt_count`, reaches
        this; the arm holds still until then (a phase from rest only). `next_start_at_count`: the
        first of `then` will be executed with this `start_at_count` (see the module's contract). A
        phase that switches the valve (`PhaseProfile.valve_at_start`: the grasp, the release) switches it
        as it starts; a real-time backend may run such a dwell on from the phase before without waiting for
        the caller."""

    def hand_over_s(self, behind_s: float = 0.0) -> float:
        """The longest it takes to hand the next motion over for a start at a belt count (0 in simulation): from rest
        once the motion before it has ended (`behind_s` 0), else queued behind a dwell of `behind_s`, counted from
        the dwell's start. A start count must lie that far behind the end, or the start."""

    def wait(self, duration_s: float) -> None:
        """Let time pass with the arm holding still."""

    def stop(self) -> None:
        """Stop the motion as soon as possible (ramped on real drives); the arm then holds where it is."""

    def close(self) -> None:
        """Release the backend's resources; safe to call twice."""
