"""The cell with conveyor tracking: boxes are imaged once as they pass a photo-eye and picked moving.

The trigger photo-eye upstream of the tracking window fires one camera frame per box; the frame's
time and the belt encoder's count are latched with it (`BeltCamera`). Vision gives the box's centre
and yaw at the latch; its position at any later time is the latch position moved on by the encoder
counts since (`TrackedSighting.track`). The arm meets the box moving (`hil.planning.tracking`):
intercept, descend_pick, grasp and lift_pick follow the belt, then the usual transfer and place.

What differs from the end-stop cell (`hil.cell.machine`):

- the camera is triggered by the photo-eye at any time, the arm being out of its view by the
  cell's layout (checked: a frame with the arm in view is a finding), and sightings queue up;
- a box the arm cannot meet inside the window is written off (`box_missed`) and the cell goes on;
- a frame without the box (or a dark or saturated one) writes the box off (`vision_no_box`, or the
  camera fault's kind) instead of imaging it again: it is gone from the view by then;
- the belt speed is watched while the arm follows a box: off the planned speed by more than
  `conveyor.tracking.speed_tol`, the pick is aborted (`belt_speed_change`), the box written off;
- while no box is seen, the arm waits at rest above the window's start, not at home.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from hil.backend.base import Backend, TrackingSample
from hil.cell.actions import Scorer
from hil.cell.camera import PICK_GATE_M, CameraModel, Finding, Frame, Imaged, Sighting, arm_in_view, frame_problem
from hil.cell.io import CellIO
from hil.cell.machine import BOX_TIMEOUT_S, CellRun, CellState, ProgressHook
from hil.cell.motion import Trip, lookahead
from hil.config import Scenario
from hil.errors import PlanningError, UnreachableError
from hil.geometry import ConveyorGeometry
from hil.kinematics import ScaraGeometry
from hil.planning.grasp import PickPose
from hil.planning.profiles import AxisState, PhaseProfile
from hil.planning.tracking import BeltTrack, OutOfWindow, TrackedPlan, TrackingPlanner
from hil.recording import NullRecorder, Recorder
from hil.report import RunReport
from hil.vision.calibration import Calibration, box_pose_in_world
from hil.vision.detect import detect

# On a real-time backend a meeting starts this long after it is planned (s), on the belt count the box is
# then at: handing its phases to the PLC must fit in it (README "Conveyor tracking").
START_LEAD_S = 0.3
# Of that lead, what must be left once the meeting is planned (s): the download of the meeting's tables, and of a
# lift off the stack once the release before it has ended, come after the planning. A PC slower than this loses
# the box, never the meeting's timing.
HAND_OVER_S = 0.1
# A lift off the stack handed over with the descent starts this much later than the release's planned end, or the
# link's hand-over (s): the chain's table ends up to a segment after its plan, and its start is a scan's count.
LIFT_MARGIN_S = 0.02
# The phases during which the arm follows the box on the belt (the belt speed is watched).
FOLLOW_PHASES = ("descend_pick", "grasp", "lift_pick")
# A meeting planned from the lift off the stack: the sighting, its plan, the lift, the lift's belt count and the
# belt count the release before it starts on.
_EarlyMeeting = tuple["TrackedSighting", TrackedPlan, PhaseProfile, int, int]


@dataclass(frozen=True)
class TrackedSighting(Sighting):
    """A box imaged on the moving belt: its pose and time at the latch (`pick`, `time_s`), and the belt encoder's
    count latched with the frame."""

    latch_count: int = 0

    def track(self, now_s: float, count: int, velocity_m_s: float, counts_per_m: float) -> BeltTrack:
        """The box now: moved on by the encoder counts since the latch, riding at `velocity_m_s` along X."""
        x_now = self.pick.x_m - (count - self.latch_count) / counts_per_m
        return BeltTrack(x_now, self.pick.y_m, self.pick.box_yaw_rad, now_s, velocity_m_s)


@dataclass(frozen=True)
class _BeltReading:
    """The plant time, the belt encoder's count and the belt's velocity along X, read together (an encoder of
    `counts_per_m`)."""

    time_s: float
    count: int
    velocity_m_s: float
    counts_per_m: float

    @property
    def counts_per_s(self) -> float:
        """The belt's count rate at this velocity."""
        return abs(self.velocity_m_s) * self.counts_per_m

    def after(self, seconds: float, count: int | None = None) -> int:
        """The belt count `seconds` after this reading (after the count `count`, when given), rounded up."""
        return (self.count if count is None else count) + math.ceil(seconds * self.counts_per_s)

    def left_s(self, start_count: int, now: int, from_count: int | None = None) -> float:
        """The lead left at the belt count `now` to `start_count` (from `from_count`, when nothing starts sooner)."""
        return (start_count - (now if from_count is None else max(now, from_count))) / self.counts_per_s

    def time_at(self, count: int) -> float:
        """The plant time the belt reaches `count`."""
        return self.time_s + (count - self.count) / self.counts_per_s


def _stack_counts(belt: _BeltReading, chain_from: tuple[int, float], plan: tuple[PhaseProfile, ...],
                  descend: PhaseProfile, release: PhaseProfile, hand_over_s: float) -> tuple[int, int]:
    """The belt counts the release starts on (by the plan of the chain started on `chain_from`: a count, and s to
    the plan) and the lift off the stack after it: once the release has ended and the link can have queued the
    lift behind it (`hand_over_s` from the release's start)."""
    count, lead_s = chain_from
    names = [p.name for p in plan]
    down = belt.after(lead_s + sum(p.duration_s for p in plan[:names.index(descend.name) + 1]), count)
    return down, belt.after(max(release.duration_s, hand_over_s) + LIFT_MARGIN_S, down)


def _short_lead(planned_at: _BeltReading, start_count: int, now: int) -> str | None:
    """Why a meeting planned from `planned_at` to start on `start_count` can no longer be handed over at the belt
    count `now` (less than `HAND_OVER_S` of its lead left), or None."""
    left_s = planned_at.left_s(start_count, now)
    if left_s >= HAND_OVER_S:
        return None
    took_s = (now - planned_at.count) / planned_at.counts_per_s
    return (f"the meeting took {took_s:.2f} s to plan, leaving {max(left_s, 0.0):.2f} s of its {START_LEAD_S:.1f} s "
            f"start lead to hand it over (needs {HAND_OVER_S:.1f} s); box written off")


def _belt_speed_trip(phase: str, speed_m_s: float, planned_m_s: float, tol: float) -> Trip | None:
    """The trip of a pick whose belt runs off its planned speed by more than `tol` of it, or None."""
    if abs(speed_m_s - planned_m_s) <= tol * planned_m_s:
        return None
    return Trip("belt_speed_change", f"{phase}: belt encoder {speed_m_s * 1e3:.0f} mm/s, planned "
                f"{planned_m_s * 1e3:.0f} mm/s (tolerance {tol:.0%}); pick aborted, box written off", lost_box=True)


class BeltCamera:
    """One frame per box on the trigger photo-eye's rising edge, latched with time and encoder count."""

    def __init__(self, scenario: Scenario, io: CellIO, camera: CameraModel, calibration: Calibration,
                 arm: ScaraGeometry, conveyor: ConveyorGeometry):
        self._scenario, self._io, self._camera, self._calibration = scenario, io, camera, calibration
        self._arm, self._conveyor = arm, conveyor
        beam = conveyor.photo_eye("trigger")
        # Where a box's centre is when its leading face breaks the beam.
        self._expected_xy_m = (beam.x_m + conveyor.box_size_m[0] / 2.0, conveyor.centre_y_m)
        self._breaks_seen = io.beam_breaks("trigger")[0]
        # The next box breaks the beam a box length of belt travel after this one at the soonest: an edge sooner is
        # the beam chattering on the same box's edge. Judged on the counts latched at the edges: the counts when
        # the cell looks may be closer, after a look late by a stall.
        self._box_counts = conveyor.box_size_m[0] * conveyor.encoder_counts_per_m
        self._last_edge_count: int | None = None

    def update(self, feed: int, q: np.ndarray) -> Imaged | None:
        """After a rising edge of the trigger beam since the last look (its edge counter), image box `feed`."""
        breaks, count = self._io.beam_breaks("trigger")
        rising, self._breaks_seen = breaks > self._breaks_seen, breaks
        if not rising or (self._last_edge_count is not None and count - self._last_edge_count < self._box_counts):
            return None
        self._last_edge_count = count
        out = Imaged()
        if arm_in_view(self._camera, self._arm, q, self._scenario.camera):
            out.find(Finding(feed, "vision_no_box", "the arm was in the camera's view at the trigger; box written off",
                             "skip"))
            return out
        latch_s, latch_count, image = self._io.trigger_frame()
        kind = frame_problem(image)
        if kind is not None:
            out.took(Frame(latch_s, image, []))
            out.find(Finding(feed, kind, f"mean grey {float(image.mean()):.0f} at the trigger; box written off",
                             "skip"))
            return out
        blobs = [b for b in detect(image, self._scenario.vision) if b.accepted]
        out.took(Frame(latch_s, image, blobs))
        size = self._scenario.boxes.size_mm[:2]
        poses = [box_pose_in_world(self._calibration, b, size_xy_mm=size) for b in blobs]
        ex, ey = self._expected_xy_m
        found = min(poses, key=lambda p: math.hypot(p[0] - ex, p[1] - ey), default=None)
        if found is None or math.hypot(found[0] - ex, found[1] - ey) > self._gate_m:
            out.find(Finding(feed, "vision_no_box", "photo-eye triggered but no box in the frame near the beam; "
                             "box written off", "skip"))
            return out
        x_m, y_m, yaw_rad = found
        out.sighting = TrackedSighting(feed, PickPose(x_m, y_m, yaw_rad), latch_s, latch_count)
        return out

    @property
    def _gate_m(self) -> float:
        """How far from where the beam puts it a box may be seen (lateral jitter, the latch's travel, yaw)."""
        return PICK_GATE_M + self._conveyor.box_size_m[0] / 2.0


class TrackingCellRun(CellRun):
    """`CellRun` for conveyor tracking: the same states, with the pick made on the moving belt."""

    def __init__(self, scenario: Scenario, backend: Backend, io: CellIO, calibration: Calibration, *,
                 camera: CameraModel, scorer: Scorer, report: RunReport, recorder: Recorder | NullRecorder,
                 blend: bool | None = None, on_progress: ProgressHook | None = None):
        super().__init__(scenario, backend, io, calibration, camera=camera, scorer=scorer, report=report,
                         recorder=recorder, blend=blend, on_progress=on_progress)
        assert isinstance(self._planner, TrackingPlanner)
        self._tracker = self._planner
        self._belt_camera = BeltCamera(scenario, io, camera, calibration, self._tracker.geometry, self._conveyor)
        self._queue: deque[TrackedSighting] = deque()  # boxes seen and not yet met
        self._tracked: TrackedPlan | None = None  # the box being picked
        # The next meeting, planned with the lift off the stack, and the chain's start: the lift's count and length.
        self._met: tuple[TrackedSighting, TrackedPlan, tuple[int, float]] | None = None
        self._early: _EarlyMeeting | None = None  # the next meeting, planned while this box is carried
        self._chain_from: tuple[int, float] | None = None  # the running chain's start: a count, and s to the plan
        self._planned_speed_m_s = 0.0  # the belt speed its plan assumes
        self._where = "home"  # "home", "ready" (at rest above the window's start) or "stack" (just off it)
        self._belt_speeds_m_s: list[float] = []

    def _make_planner(self, scenario: Scenario, blend: bool | None) -> TrackingPlanner:
        """The tracking planner; on a real-time backend every meeting starts from rest at a planned time."""
        return TrackingPlanner(scenario, blend=blend, rest_after_place=self.backend.real_time)

    # ------------------------------------------------------------ states

    def _waiting(self) -> CellState:
        """No box seen: wait above the window's start (going there first), watching the trigger."""
        if self._queue:
            return CellState.PICKING
        if not self._arrivals.more:
            return CellState.DONE
        if self._where != "ready":
            stopped = self._to_ready()
            if stopped is not None:
                return stopped
        if self._deadline_s is None:
            self._deadline_s = self.io.time_s + BOX_TIMEOUT_S
        self._update_signals()
        self._watch_trigger()
        if self._queue:
            self._deadline_s = None
            return CellState.PICKING
        return self._wait_for_box()

    def _picking(self) -> CellState:
        """Run the meeting planned with the lift off the stack, or plan one with the oldest box seen, down to the
        grasp; a box the window cannot serve is written off."""
        if self._met is not None:
            (met, planned, chain_from), self._met = self._met, None
            return self._pick(met, planned, None, chain_from=chain_from)
        while self._queue:
            sighting = self._queue.popleft()
            plan, start_count = self._plan_tracked(sighting)
            if plan is not None:
                return self._pick(sighting, plan, start_count)
        return self._after_motion()

    def _pick(self, sighting: TrackedSighting, plan: TrackedPlan, start_count: int | None, *,
              chain_from: tuple[int, float] | None = None) -> CellState:
        """Run the meeting with `sighting`'s box down to the grasp (from `start_count`, or in a chain `chain_from`)."""
        self._box, self._tracked = sighting, plan
        self._chain_from = chain_from or (None if start_count is None else (start_count, 0.0))
        self._phases = list(plan.plan.phases)
        self._planned_speed_m_s = plan.rendezvous.belt_speed_m_s
        self.recording.rendezvous(self.io.time_s, plan.rendezvous, sighting.pick.y_m, self._box_top_z_m,
                                  feed=sighting.feed)
        stopped = self._run_box_phases(through="grasp", start_at_count=start_count)
        if stopped is not None:
            return stopped
        self._belt_speeds_m_s.append(abs(self.io.belt_speed_m_s()))
        return CellState.CARRYING

    def _carrying(self) -> CellState:
        """Lift off the belt (still following it) and carry the box over its slot."""
        return self._run_box_phases(through="transfer") or CellState.PLACING

    def _placing(self) -> CellState:
        """Down onto the stack, release, and up; on a real-time backend with the next box seen, up into its meeting
        (planned before the descent, `_meet_from_the_descent`, else with the arm down, `_lift_into_meeting`)."""
        stopped = self._meet_from_the_descent() if self.backend.real_time else None
        if stopped is None and self._phases:
            stopped = self._run_box_phases(through="descend_place")
        if stopped is None and self._phases and self.backend.real_time:
            self._update_signals()
            self._watch_trigger()  # the twin has replayed the descent's last readings since the hook last looked
            if self._queue:
                stopped = self._lift_into_meeting()
        if stopped is None and self._phases:
            stopped = self._run_box_phases(through="lift_place")
            assert self._tracked is not None  # PLACING follows a tracked pick
            self._at = self._tracked.plan.phases[-1].end
        if stopped is not None:
            return stopped
        self._where = "stack"
        self._on_progress(self._placed, self.scenario.boxes.count, self.io.time_s)
        return CellState.RETURNING

    def _meet_from_the_descent(self) -> CellState | None:
        """On a real-time backend, with the next box seen: hand over the descent, the release (run on from it by the
        PLC) and the lift into that box's meeting, planned while this box was carried or now; nothing when too
        little of the lift's lead is left to queue it behind the release (planned again with the arm down)."""
        self._update_signals()
        self._watch_trigger()
        early, self._early = self._early, None
        early = early or self._plan_from_the_stack()
        if early is None:
            return None
        sighting, plan, lift, lift_count, down = early
        descend, release, _ = self._phases
        hand_over_s = self.backend.hand_over_s(release.duration_s)
        if self._belt_now().left_s(lift_count, self.io.belt_count(), down) < hand_over_s:
            self._queue.appendleft(sighting)
            return None
        return self._hand_over(sighting, plan, lift, lift_count, (descend, release))

    def _plan_from_the_stack(self) -> _EarlyMeeting | None:
        """The oldest box seen met from a lift off the stack on the count `_stack_counts` gives; None when no box is
        seen or the chain has no count to plan from (a box the window cannot serve is written off)."""
        if not self._queue or self._chain_from is None or self._tracked is None:
            return None
        descend, release = (p for p in self._phases if p.name in ("descend_place", "release"))
        sighting, belt = self._queue.popleft(), self._belt_now()
        down, lift_count = _stack_counts(belt, self._chain_from, self._tracked.plan.phases, descend, release,
                                         self.backend.hand_over_s(release.duration_s))
        lift, plan = self._meeting_after_lift(sighting, release, belt, lift_count)
        return None if plan is None else (sighting, plan, lift, lift_count, down)

    def _meeting_after_lift(self, sighting: TrackedSighting, release: PhaseProfile, belt: _BeltReading,
                            lift_count: int) -> tuple[PhaseProfile, TrackedPlan | None]:
        """The lift off the stack after `release` (ending moving up), and the meeting it runs into from `lift_count`."""
        lift = self._tracker.lift_off_stack(release.box, release.end, at_rest=False)
        return lift, self._plan_meeting(sighting, release.box + 1, lift.end,
                                        belt.time_at(lift_count) + lift.duration_s, belt, from_rest=False)

    def _lift_into_meeting(self) -> CellState | None:
        """On a real-time backend, with the box down on the stack (the PLC runs the release on) and the next one seen:
        plan its meeting from a lift off the stack on the belt count `START_LEAD_S` after the planning, and hand it
        over. A box the window cannot serve is written off, and the lift ends at rest as usual."""
        release, _ = self._phases
        sighting, belt = self._queue.popleft(), self._belt_now()
        start_count = belt.after(START_LEAD_S)
        lift, plan = self._meeting_after_lift(sighting, release, belt, start_count)
        if plan is None or not self._in_time(sighting, belt, start_count):
            return None
        return self._hand_over(sighting, plan, lift, start_count, (release,))

    def _hand_over(self, sighting: TrackedSighting, plan: TrackedPlan, lift: PhaseProfile, lift_count: int,
                   before: tuple[PhaseProfile, ...]) -> CellState | None:
        """Run `before` with the lift off the stack armed behind for `lift_count`, then the lift into `plan`."""
        assert self._box is not None  # PLACING follows a pick
        feed, chain = self._box.feed, lookahead(lift, plan.plan.phases)
        self._phases, stopped = [], None
        for index, phase in enumerate(before):
            stopped = stopped or self._run_phase(phase, feed, then=(*before[index + 1:], lift, *chain),
                                                 next_start_at_count=lift_count)
        stopped = stopped or self._run_phase(lift, feed, then=chain, start_at_count=lift_count)
        if stopped is None:
            self._at, self._met = lift.end, (sighting, plan, (lift_count, lift.duration_s))
        return stopped

    def _returning(self) -> CellState:
        """The next box is met straight from the stack when one is seen; otherwise wait above the window, or
        go home when every box is through."""
        if self._met is not None or self._queue or self._arrivals.more:
            return self._after_motion()
        return self._home()

    def _rehoming(self) -> CellState:
        """After a lost box or an aborted pick: the end-stop cell's re-homing; the arm then stands at home (a meeting
        planned from the stack is dropped, its box planned again from there)."""
        self._watch.carrying = False
        if self._early is not None:
            self._queue.appendleft(self._early[0])
            self._early = None
        state = super()._rehoming()
        self._where = "home"
        return state

    def _after_motion(self) -> CellState:
        """Where to go once the arm is free: the next box met or seen, else wait for one, else done."""
        if self._met is not None or self._queue:
            return CellState.PICKING
        return CellState.WAITING_FOR_BOX if self._arrivals.more else CellState.DONE

    # ------------------------------------------------------------ pieces

    def _plan_tracked(self, sighting: TrackedSighting) -> tuple[TrackedPlan | None, int | None]:
        """The plan meeting `sighting`'s box from where the arm is now, and the belt count its meeting starts at
        (None: at once; a real-time backend: `START_LEAD_S` after the planning, on the PLC's own count); no plan
        when the box is written off (out of the window, or no meeting could be planned)."""
        belt = self._belt_now()
        start_count = belt.after(START_LEAD_S) if self.backend.real_time else None
        start_s = belt.time_s if start_count is None else belt.time_at(start_count)
        plan = self._plan_meeting(sighting, self._placed + 1, self._at, start_s, belt,
                                  from_rest=self._where != "stack")
        if plan is None or (start_count is not None and not self._in_time(sighting, belt, start_count)):
            return None, None
        return plan, start_count

    def _belt_now(self) -> _BeltReading:
        """The plant time, the belt count and the belt's velocity, read once: a meeting's start count and the
        box's position must come from the same count."""
        return _BeltReading(self.io.time_s, self.io.belt_count(), self.io.belt_speed_m_s(),
                            self._conveyor.encoder_counts_per_m)

    def _in_time(self, sighting: TrackedSighting, planned_at: _BeltReading, start_count: int) -> bool:
        """True when, planned, the meeting starting on `start_count` can still be handed over: `HAND_OVER_S` of its
        lead left on the belt's own count. Otherwise the box is written off: a meeting started late would come
        down where the box was."""
        short = _short_lead(planned_at, start_count, self.io.belt_count())
        if short is not None:
            self._fault(sighting.feed, "box_missed", short, recovery="skip")
        return short is None

    def _plan_meeting(self, sighting: TrackedSighting, slot: int, start: AxisState, start_s: float,
                      belt: _BeltReading, *, from_rest: bool) -> TrackedPlan | None:
        """The plan meeting `sighting`'s box into pallet slot `slot` from `start` at plant time `start_s`, the box
        where `belt` puts it; None when the box is written off (out of the window, or no meeting could be
        planned)."""
        track = sighting.track(belt.time_s, belt.count, belt.velocity_m_s, self._conveyor.encoder_counts_per_m)
        try:
            return self._tracker.plan_tracked(slot, start, start_s, track, from_rest=from_rest)
        except OutOfWindow as exc:
            self._fault(sighting.feed, "box_missed", f"{exc}; box written off", recovery="skip")
        except (PlanningError, UnreachableError) as exc:  # the box runs off unpicked; the next may be fine
            self._fault(sighting.feed, "planning_error", f"{exc}; box written off", recovery="skip")
        return None

    def _to_ready(self) -> CellState | None:
        """Move to rest above the window's start."""
        slot, from_home = self._placed + 1, self._where == "home"
        wait = self._plan(lambda: self._tracker.plan_wait(slot, self._at, from_home=from_home), self._feed_now)
        stopped = CellState.STOPPED if wait is None else self._run_phase(wait, self._feed_now)
        if stopped is None and wait is not None:
            self._at, self._where = wait.end, "ready"
        return stopped

    def _home(self) -> CellState:
        """Every box is through: back home from the stack."""
        slot, start = self._placed, self._at
        back = self._plan(lambda: self._planner.plan_return(slot, start, None), self._feed_now)
        return CellState.STOPPED if back is None else (self._run_phase(back, self._feed_now) or CellState.DONE)

    @property
    def _feed_now(self) -> int:
        return self._box.feed if self._box is not None else self._arrivals.expected_feed

    def _watch_trigger(self) -> None:
        """The trigger photo-eye's edges since the last look; a frame's sighting is queued, its findings reported."""
        arrivals = self._arrivals
        imaged = self._belt_camera.update(arrivals.expected_feed, self.backend.joint_state().q)
        if imaged is None:
            return
        self._arrivals.imaged(imaged.frames[0].time_s if imaged.frames else self.io.time_s)
        for frame in imaged.frames or ():
            self.recording.frame(frame)
        for finding in imaged.findings or ():
            self._fault(finding.feed, finding.kind, finding.detail, recovery=finding.recovery)
        sighting = imaged.sighting
        if isinstance(sighting, TrackedSighting):
            pick = sighting.pick
            self._scorer.sighted(sighting.time_s, sighting.feed, (pick.x_m, pick.y_m, self._box_top_z_m),
                                 sighting.latch_count)
            self._queue.append(sighting)

    def _on_sample(self, sample: TrackingSample) -> None:
        """The end-stop cell's sample hook, the trigger watched, on a real-time backend the next box's meeting planned
        while this one is carried (`_meet_from_the_descent`), and the belt speed while a box is followed."""
        super()._on_sample(sample)
        flags, phase = self._flags, self._phase
        if flags.halted:
            return
        self._watch_trigger()
        if (self.backend.real_time and phase is not None and phase.name == "transfer" and self._queue
                and self._early is None and flags.trip is None):
            self._early = self._plan_from_the_stack()
        if phase is None or phase.name not in FOLLOW_PHASES or flags.trip is not None:
            return
        trip = _belt_speed_trip(phase.name, abs(self.io.belt_speed_m_s()), self._planned_speed_m_s,
                                self.scenario.conveyor.tracking.speed_tol)
        if trip is not None:
            flags.trip = trip
            self.backend.stop()
            self._fault(flags.feed, trip.kind, trip.detail, recovery="skip")

    def _may_render(self) -> bool:
        """Frames are taken only at the trigger (`_watch_trigger`), never by the end-stop cell's hook."""
        return False

    def run(self) -> RunReport:
        """The end-stop cell's run, with the tracking figures in the report."""
        report = super().run()
        report.pick = "tracking"
        report.belt_speeds_at_pick_m_s = list(self._belt_speeds_m_s)
        return report
