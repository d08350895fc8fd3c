"""The cell's actions on its backend and I/O, shared by every state of the machine (`hil.cell.machine`):
a phase run with the sample hook watching it, a camera trigger attempt, the release, and faults.

The sample hook only samples the signals, records, and sets flags (`_PhaseFlags`), calling
`Backend.stop` when a watch trips, as the Backend contract allows; `_run_phase` acts on the flags
after the backend returns, and every abort is a return value (`CellState.STOPPED`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol

from hil.backend.base import Backend, BackendError, TrackingSample
from hil.cell.arrivals import ArrivalMonitor
from hil.cell.camera import CameraModel, CameraTrigger, Imaged, Sighting
from hil.cell.io import CellIO
from hil.cell.motion import MotionWatch, Trip
from hil.cell.recording import CellRecording
from hil.config import Scenario
from hil.errors import PlanningError, UnreachableError
from hil.fault_kinds import LOST_STEPS_CODE
from hil.geometry import conveyor_geometry
from hil.kinematics import load_geometry
from hil.planning.pallet import Cell
from hil.planning.plan import MotionPlanner
from hil.planning.profiles import PhaseProfile
from hil.recording import NullRecorder, Recorder
from hil.report import Fault, RunReport
from hil.vision.calibration import Calibration

# Phases during which the next box may be imaged (the arm is over the pallet, out of the camera's view).
_IMAGING_PHASES = ("descend_place", "release", "lift_place")


@dataclass
class _PhaseFlags:
    """What the sample hook noted during one phase of the box with feed number `feed`: a watch that tripped,
    or a fault that stops the cell (recorded, the arm stopped)."""

    feed: int
    trip: Trip | None = None
    halted: bool = False


class CellState(enum.Enum):
    """Where the cell is in its cycle."""

    WAITING_FOR_BOX = "waiting for a box"
    IMAGING = "imaging"
    PICKING = "picking"
    CARRYING = "carrying"
    PLACING = "placing"
    RETURNING = "returning"
    REHOMING = "re-homing"
    STOPPED = "stopped"
    DONE = "done"


class Scorer(Protocol):
    """Where the cell's actions are scored against ground truth (`hil.evaluator.Evaluator`); the cell
    tells it what it did and never reads the answers."""

    def sighted(self, t_s: float, feed: int, xyz_m: tuple[float, float, float], belt_count: int | None = None) -> None:
        """Vision put the box with feed number `feed` at `xyz_m` at time `t_s` (riding the belt: at the belt
        encoder count `belt_count`)."""

    def released(self, cell: Cell) -> None:
        """The cup is about to let go over pallet `cell`."""

    def grasping(self) -> None:
        """The grasp dwell starts (the valve opens): the cup is over the box it is to take."""


class CellActions:
    """The parts of a cell (arrival monitor, camera trigger, motion watch, recording) and what it does with them."""

    def __init__(self, scenario: Scenario, backend: Backend, io: CellIO, calibration: Calibration, *,
                 camera: CameraModel, scorer: Scorer, report: RunReport, recorder: Recorder | NullRecorder,
                 blend: bool | None = None):
        self.scenario, self.backend, self.io, self.report = scenario, backend, io, report
        self._scorer, self._camera = scorer, camera
        conveyor = self._conveyor = conveyor_geometry(scenario)
        self._arrival_point = "at the trigger photo-eye" if conveyor.tracking else "at the end stop"
        self._box_top_z_m = conveyor.box_top_z_m
        self._planner = self._make_planner(scenario, blend)
        self.recording = CellRecording(recorder, scenario, conveyor)
        self._arrivals = ArrivalMonitor(scenario, io, conveyor)
        self._trigger = CameraTrigger(scenario, io, camera, calibration, load_geometry(scenario.robot.urdf), conveyor)
        following_kind = "plc_following_error" if scenario.backend.kind == "plc" else "following_error"
        self._watch = MotionWatch(self._planner.limits.velocity, following_kind=following_kind)
        self._next: Sighting | None = None  # the box imaged next
        self._placed = 0  # boxes the cell released onto the pallet
        self._release_times_s: list[float] = []
        # The running phase, and the flags the sample hook sets during it.
        self._phase: PhaseProfile | None = None
        self._flags = _PhaseFlags(feed=0)

    def _make_planner(self, scenario: Scenario, blend: bool | None) -> MotionPlanner:
        """The motion planner of this kind of cell."""
        return MotionPlanner(scenario, blend=blend)

    def _plan(self, make, feed: int):
        """`make()`, or None after recording a planning error and stopping."""
        try:
            return make()
        except (PlanningError, UnreachableError) as exc:
            self._abort(feed, "planning_error", str(exc))
            return None

    def _run_phase(self, phase: PhaseProfile, feed: int, *, then: tuple[PhaseProfile, ...] = (),
                   start_at_count: int | None = None, next_start_at_count: int | None = None) -> CellState | None:
        """Execute one phase with the sample hook watching (from the belt count `start_at_count` when given; the
        first of `then` to start on `next_start_at_count`, `Backend.execute`); None when it went as planned,
        else the next state."""
        self._phase = phase
        cell = self._planner.cells[phase.box - 1]
        self.recording.phase(self.io.time_s, phase, feed, cell.index)
        if phase.name == "grasp":
            self._scorer.grasping()  # the backend opens the valve as the phase starts
        elif phase.name == "release":
            self._release(cell)
        flags = self._flags = _PhaseFlags(feed=feed)
        try:
            result = self.backend.execute(phase, on_sample=self._on_sample, then=then, start_at_count=start_at_count,
                                          next_start_at_count=next_start_at_count)
        except BackendError as exc:
            self.recording.phase_done(phase)
            return self._abort(feed, "plc_comm_loss", f"{exc}; the PLC watchdog stops the axes, re-home before "
                               "restarting", stop=False)
        except PlanningError as exc:
            self.recording.phase_done(phase)
            return self._abort(feed, "planning_error", str(exc))
        self.recording.phase_done(phase)
        if flags.halted:
            return CellState.STOPPED
        if flags.trip is not None:
            if flags.trip.lost_box:
                return CellState.REHOMING
            return self._abort(feed, flags.trip.kind, flags.trip.detail)
        if not result.completed:
            return self._abort(feed, self._fault_kind(result.fault or ""), f"{phase.name}: {result.fault}")
        if phase.name == "grasp":
            if not self.io.vacuum_switch():
                self.io.set_vacuum(False)
                return self._abort(feed, "no_seal", "vacuum switch not made after the grasp dwell")
            self._watch.carrying = True
        elif phase.name == "release":
            self._watch.carrying = False
        return None

    def _on_sample(self, sample: TrackingSample) -> None:
        """Every control sample: signals, the recording, the motion watch, the next camera trigger. Sets flags
        only (and stops the arm when a watch trips); `_run_phase` acts on them after the phase."""
        flags = self._flags
        if flags.halted:
            return
        self._update_signals()
        phase = self._phase
        assert phase is not None  # samples come only from inside `_run_phase`
        self.report.control_samples += 1
        switch_made = self.io.vacuum_switch()
        self.recording.sample(self.io.time_s, sample.t_s, valve_open=self.io.vacuum_valve(), switch_made=switch_made)
        if flags.trip is None:
            trip = self._watch.check(phase, sample, switch_made=switch_made, estop=self.io.estop_pressed())
            if trip is not None:
                flags.trip = trip
                self.backend.stop()
                if trip.lost_box:
                    self._fault(flags.feed, trip.kind, trip.detail, recovery="re-home")
        if self._next is None and phase.name in _IMAGING_PHASES and self._may_render():
            self._image()

    def _may_render(self) -> bool:
        """Rendering a frame stalls the control loop for ~0.1 s: harmless in simulated time, and on a
        real-time backend only while the arm stands still (a dwell), or the twin misses the motion."""
        return not self.backend.real_time or (self._phase is not None and self._phase.is_dwell)

    def _update_signals(self) -> None:
        """Sample the photo-eye and the belt encoder; a belt that stops is reported once per stop."""
        stopped = self._arrivals.update()
        if stopped is not None:
            self._fault(stopped.feed, "conveyor_jam", "belt encoder: the belt stopped; waiting for it to run",
                        recovery="wait")

    def _image(self) -> CellState | None:
        """One camera trigger attempt: frames and findings recorded, a sighting scored and kept as the next box;
        STOPPED (the arm stopped) when a finding stops the cell."""
        imaged: Imaged | None = self._trigger.attempt(self._arrivals, self.backend.joint_state().q)
        if imaged is None:
            return None
        for frame in imaged.frames or ():
            self.recording.frame(frame)
        for finding in imaged.findings or ():
            if finding.stops:
                self._flags.halted = True
                return self._abort(finding.feed, finding.kind, finding.detail)
            self._fault(finding.feed, finding.kind, finding.detail, recovery=finding.recovery)
        sighting = imaged.sighting
        if sighting is not None:
            self._scorer.sighted(sighting.time_s, sighting.feed, (sighting.pick.x_m, sighting.pick.y_m,
                                                                  self._box_top_z_m))
            self._arrivals.imaged()
            self._next = sighting
        return None

    def _release(self, cell: Cell) -> None:
        self._scorer.released(cell)  # the backend closes the valve as the phase starts
        self._watch.carrying = False
        self._placed += 1
        self._release_times_s.append(self.io.time_s)

    # ------------------------------------------------------------ faults

    def _fault(self, feed: int | None, kind: str, detail: str, *, recovery: str = "") -> None:
        fault = Fault(time_s=self.io.time_s, box=feed, kind=kind, detail=detail, recovery=recovery)
        self.report.faults.append(fault)
        self.recording.fault(fault)

    def _fault_kind(self, fault: str) -> str:
        """The fault kind of a phase the backend ended early: a following error, lost steps (a stalled
        simulated stepper), or a motion fault."""
        if "POSITION_MISMATCH" in fault:
            return self._watch.following_kind
        return "lost_steps" if LOST_STEPS_CODE in fault else "motion_fault"

    def _abort(self, feed: int | None, kind: str, detail: str, *, stop: bool = True) -> CellState:
        """Record a fault that ends the run, stop the arm (unless the link is gone), and say so."""
        self._fault(feed, kind, detail, recovery="stop")
        if stop:
            self.backend.stop()
        return CellState.STOPPED
