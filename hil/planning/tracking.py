"""Conveyor tracking: the moving rendezvous with a box riding the belt, and the phases that follow it.

A box the camera saw rides the belt at the encoder's speed (`BeltTrack`). The arm meets it with an
intercept (the return from the stack, or home_to_approach from rest): Z rises to the travel height
and comes down to the hover height while the arm makes one ruckig move whose target is the box's
pose at the meeting time, with the belt's velocity and acceleration carried into joint space by the
Jacobian (`hil.kinematics.joint_velocity`). The meeting time is a fixed point (a later meeting puts
the box farther on): it is iterated until the move fits, then the move is stretched to end exactly
then (ruckig's minimum duration), never before the box has entered the tracking window.

descend_pick, grasp and lift_pick then follow the box: Z makes its own ruckig moves while j1..j3
keep the cup over the moving box at a constant tool yaw (inverse kinematics on the control grid,
joined by cubic Hermite segments, so each is a `PhaseProfile` like any other and the limit, pulse,
twin and recording code treat it alike). The transfer starts from that moving state. A meeting or a
lift that cannot happen inside the window raises `OutOfWindow`: the box is written off.

Units: metres, radians, seconds; times `*_s` are the plant's clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.errors import PlanningError
from hil.geometry import conveyor_geometry
from hil.kinematics import ELBOWS, Elbow, ScaraGeometry, forward, inverse_array, joint_velocity
from hil.planning.arch import TRAVEL_SLACK_M
from hil.planning.follow import ACCEL_STEP_S, FOLLOW_SHARE, follow_over_path
from hil.planning.grasp import PickPose, move_time_s
from hil.planning.limits import AxisLimits
from hil.planning.obstacles import Part
from hil.planning.plan import BoxPlan, MotionPlanner, Plan, _Handover, check_limits
from hil.planning.profiles import AxisCurve, AxisState, PhaseName, PhaseProfile, axis_curves, dwell, from_curves, hold
from hil.units import wrap_rad

# The earliest meeting time is found to this (s) ...
_MEET_TOL_S = 5e-4
# A meeting that cannot be planned in one configuration is tried in up to this many, each differing from
# those tried by more than this on some joint.
_CONFIGURATION_ATTEMPTS = 4
_SAME_CONFIGURATION_RAD = np.radians(10.0)
# Points along the window at which a configuration's follow is checked.
_WINDOW_POINTS = 5
# A meeting that cannot be planned (it would not keep clear) is tried again this much later (s).
_LATER_S = 0.05
# A move stretched to the meeting time lasts it to this (s).
_EXACT_S = 1e-9
# ... after at most this many fixed-point steps to a time at which the meeting move fits.
_MEET_ITERATIONS = 20


class OutOfWindow(PlanningError):
    """The box cannot be met, or the lift cannot end, inside the tracking window."""


@dataclass(frozen=True)
class BeltTrack:
    """A box riding the belt: its centre (x_m, y_m) at plant time `t0_s`, its yaw, and the belt's velocity along
    X (m/s, negative: the belt runs in -X)."""

    x_m: float
    y_m: float
    box_yaw_rad: float
    t0_s: float
    velocity_m_s: float

    def x_at(self, t_s):
        """The box centre's X at plant time(s) `t_s`."""
        return self.x_m + self.velocity_m_s * (np.asarray(t_s, dtype=float) - self.t0_s)

    def time_at_x(self, x_m: float) -> float:
        """When the box centre passes `x_m` (the past when it already has)."""
        return self.t0_s + (x_m - self.x_m) / self.velocity_m_s

    def pick_at(self, t_s: float) -> PickPose:
        """The box as a pick pose at time `t_s`."""
        return PickPose(float(self.x_at(t_s)), self.y_m, self.box_yaw_rad)


@dataclass(frozen=True)
class Rendezvous:
    """When and where the arm meets a tracked box (over it at the hover height), where the box is as the lift off
    the belt ends, and the belt speed the plan follows."""

    meet_s: float
    meet_x_m: float
    lift_end_x_m: float
    belt_speed_m_s: float


@dataclass(frozen=True)
class TrackedPlan:
    """One tracked box: the intercept first, then its phases to the lift off the stack, and its rendezvous."""

    plan: BoxPlan
    rendezvous: Rendezvous


def follow_share(geometry: ScaraGeometry, limits: AxisLimits, q, y_m: float, xs_m, velocity_m_s: float, *,
                 min_margin_rad: float = 0.0) -> np.ndarray:
    """For each arm configuration `q` (n, 3), the largest share of a joint's speed or acceleration limit that
    following a box along the belt (at `y_m`, through the centres `xs_m`, at `velocity_m_s` along X) needs with
    the configuration's tool yaw and elbow kept (`hil.planning.follow`); inf where the path leaves the reach or
    the joint margin, or meets a singularity."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    tool = forward(geometry, q)[:, 2]
    share = np.full(len(q), np.inf)
    for elbow in ELBOWS:
        mine = (q[:, 1] >= 0.0) == (elbow == "left")
        if mine.any():
            margin, shares, _ = follow_over_path(geometry, limits, np.asarray(xs_m, dtype=float), y_m, tool[mine],
                                                 (elbow,), abs(velocity_m_s))
            share[mine] = np.where(margin[0] >= min_margin_rad, shares[0].max(axis=-1), np.inf)
    return share


def hermite_curve(t_s: np.ndarray, q: np.ndarray, qd: np.ndarray) -> AxisCurve:
    """One axis through samples (`t_s`, `q`, `qd`) as cubic segments matching position and velocity at both ends
    (constant jerk inside each: the form every `PhaseProfile` holds)."""
    h = np.diff(t_s)
    gap = q[1:] - q[:-1] - qd[:-1] * h
    change = qd[1:] - qd[:-1]
    jerk = (6.0 * change * h - 12.0 * gap) / h**3
    start_accel = (change - jerk * h * h / 2.0) / h
    qdd = np.append(start_accel, start_accel[-1] + jerk[-1] * h[-1])
    return AxisCurve(np.asarray(t_s, dtype=float), np.asarray(q, dtype=float), np.asarray(qd, dtype=float), qdd, jerk)


class TrackingPlanner(MotionPlanner):
    """Plans tracked boxes: the intercept of a box on the moving belt, the follow, and the rest as usual."""

    def __init__(self, scenario, *, blend: bool | None = None, rest_after_place: bool = False):
        super().__init__(scenario, blend=blend, arch=False)
        #: The lift off the stack ends at rest unless the next meeting is planned with it (a real-time backend
        #: starts each meeting at a planned belt count).
        self.rest_after_place = rest_after_place
        #: The transfer is an arch leg (`hil.planning.arch`) where it keeps clear.
        self.tracking_arch = self.blend and scenario.motion.arch
        conveyor = conveyor_geometry(scenario)
        self.window_x_m = conveyor.window_x_m
        self._belt_y_m, self._belt_speed_m_s = conveyor.centre_y_m, conveyor.speed_m_s
        self._hover_z = self._z(self.obstacles.belt_clearance_z_m(carrying=False))
        self._grasp_z = self._z(self._heights.grasp_z_m)
        # The meeting hands over to the descent with Z already coming down (a blend), unless blending is off.
        self._hover_zd = float(self._handover_state(_Handover(np.zeros(3), self._hover_z, self._grasp_z), -1.0,
                                                    None).qd[0])
        descend = axis_curves(self._calculate(0, "descend_pick", [self._hover_z], [self._hover_zd], [self._grasp_z],
                                              [0.0]))[0]
        self._follow_z = (descend, hold(self._grasp_z, self.scenario.motion.grasp_dwell_s))
        # The lift off the belt hands over to the transfer: an arch leg, whose rule checks the carried box against
        # the belt surface and any box waiting upstream, needs the box's bottom only clear of the belt; a move
        # without one needs it clear of the top of any box on the belt (`hil.planning.clearance`).
        obstacles = self.obstacles
        self._lifts = {
            True: self._lift_curve(self.blocks.belt.top_z_m + obstacles.margin_m + obstacles.box_height_m
                                   + TRAVEL_SLACK_M),
            False: self._lift_curve(obstacles.belt_clearance_z_m(carrying=True)),
        }
        #: How long the arm follows a box at most: from the meeting to the end of the lift off the belt.
        self._follow_s = sum(curve.duration_s for curve in self._follow_z) + self._lifts[False].duration_s

    def _lift_curve(self, tool_z_m: float) -> AxisCurve:
        """Z up from the grasp to tool height `tool_z_m`, handing over to the transfer at speed."""
        lift_z = self._z(tool_z_m)
        lift_end = self._handover_state(_Handover(np.zeros(3), lift_z, self._grasp_z), 1.0, None)
        return axis_curves(self._calculate(0, "lift_pick", [self._grasp_z], [0.0], [lift_z],
                                           [float(lift_end.qd[0])]))[0]

    def ready_state(self, box: int, from_q) -> AxisState:
        """Where the arm waits for box `box` when none is seen yet: at rest at the hover height above the
        window's start, in the configuration it would meet the box with there."""
        pick = PickPose(self.window_x_m[0], self._belt_y_m)
        q = self.configurations.pick(box, from_q, pick, self._place_target(self.cells[box - 1]),
                                     allowed=self._follows(self._belt_y_m, -self._belt_speed_m_s))
        return AxisState.at_rest([self._hover_z, *q])

    def _follows(self, y_m: float, velocity_m_s: float):
        """Keeps the pick configurations that can follow a box at `y_m` through the whole window."""
        xs = np.linspace(self.window_x_m[0], self.window_x_m[1], _WINDOW_POINTS)
        return lambda q: follow_share(self.geometry, self.limits, q, y_m, xs, velocity_m_s,
                                          min_margin_rad=self._min_margin_rad) <= FOLLOW_SHARE

    def plan_wait(self, box: int, start: AxisState, *, from_home: bool) -> PhaseProfile:
        """From the lift off the stack after box `box - 1`, or from home, to `ready_state(box)`."""
        ready = self.ready_state(box, start.q[1:])
        return self._horizontal(box, "home_to_approach" if from_home else "return", start, ready, carrying=False,
                                stack_top_z_m=self.stack_top_z_m(box - 1))

    def plan_tracked(self, box: int, start: AxisState, start_s: float, track: BeltTrack, *,
                     from_rest: bool) -> TrackedPlan:
        """Box `box` (1-based) from `start` at plant time `start_s`: the intercept ("return" from the lift off
        the stack, "home_to_approach" when `from_rest`), the follow, the transfer and the place, ending with
        the lift off the stack. Raises `OutOfWindow` when the window is missed."""
        if not 1 <= box <= len(self.cells):
            raise PlanningError(f"box {box}: no such pallet cell (1..{len(self.cells)})")
        target = self._place_target(self.cells[box - 1])
        enter_s = max(start_s, track.time_at_x(self.window_x_m[0]))
        follows = self._follows(track.y_m, track.velocity_m_s)
        tried: list[np.ndarray] = []

        def untried(q: np.ndarray) -> np.ndarray:
            keep = follows(q)
            for other in tried:
                keep &= np.abs(wrap_rad(q - other)).max(axis=-1) > _SAME_CONFIGURATION_RAD
            return keep

        for _ in range(_CONFIGURATION_ATTEMPTS):
            pick_q = self.configurations.pick(box, start.q[1:], track.pick_at(enter_s), target, allowed=untried)
            try:
                return self._tracked_with(box, start, start_s, enter_s, track, pick_q, from_rest=from_rest)
            except OutOfWindow:
                raise
            except PlanningError as exc:  # e.g. the meeting move overshoots a joint limit: the next best one
                tried.append(pick_q)
                failure = exc
        raise failure

    def _tracked_with(self, box: int, start: AxisState, start_s: float, enter_s: float, track: BeltTrack,
                      pick_q: np.ndarray, *, from_rest: bool) -> TrackedPlan:
        """`plan_tracked` meeting the box in the configuration of `pick_q` (its tool yaw and elbow kept)."""
        cell = self.cells[box - 1]
        target = self._place_target(cell)
        window_end_x = self.window_x_m[1]
        tool_rad, elbow = float(forward(self.geometry, pick_q)[2]), _elbow(pick_q)
        name: PhaseName = "home_to_approach" if from_rest else "return"
        latest_s = track.time_at_x(window_end_x) - self._follow_s
        intercept, meet_s = self._intercept(box, name, start, start_s, (enter_s, latest_s), track, tool_rad, elbow)
        (descend, grasp), grasp_s = self._follow_phases(box, track, meet_s, tool_rad, elbow)
        lift_s = grasp_s + grasp.duration_s
        grasp_q = grasp.start.q[1:]
        pick = track.pick_at(grasp_s)
        place_q = self.configurations.place(box, grasp_q, pick, target)
        place = AxisState.at_rest([self._z(cell.top_z_m), *place_q])
        before, after = self.stack_top_z_m(box - 1), self.stack_top_z_m(box)
        carry = None
        if self.tracking_arch:
            lift = self._lift(box, track, lift_s, tool_rad, elbow, arch=True)
            carry = self._arch_transfer(box, lift.end, place, pick)
        if carry is None:
            lift = self._lift(box, track, lift_s, tool_rad, elbow, arch=False)
            transfer = self._horizontal(box, "transfer", lift.end, self._place_entry(box, place_q), carrying=True,
                                        stack_top_z_m=before)
            carry = (transfer, self._vertical(box, "descend_place", transfer.end, place, carrying=True))
        follow = (descend, grasp, lift)
        lift_end_x = float(track.x_at(lift_s + lift.duration_s))
        phases = (
            intercept, *follow, *carry,
            dwell(place.q, self.scenario.motion.release_dwell_s, box=box, name="release", carrying=False),
            self.lift_off_stack(box, place, at_rest=self.rest_after_place),
        )
        rendezvous = Rendezvous(meet_s=meet_s, meet_x_m=float(track.x_at(meet_s)), lift_end_x_m=lift_end_x,
                                belt_speed_m_s=abs(track.velocity_m_s))
        return TrackedPlan(BoxPlan(box=box, cell=cell, phases=phases, stack_top_before_z_m=before,
                                   stack_top_after_z_m=after), rendezvous)

    def _arch_transfer(self, box: int, start: AxisState, place: AxisState,
                       pick: PickPose) -> tuple[PhaseProfile, PhaseProfile] | None:
        """transfer and descend_place as one arch leg from the lift off the moving belt; None when no arch leg
        keeps clear."""
        part = Part(drop_m=self.obstacles.box_height_m, half_size_m=self.blocks.box_half_size_m)
        blocks = self.blocks.carrying(self.cells[: box - 1], pick)
        try:
            transfer, descend = self._arch(box, (None, "transfer", "descend_place"), start, place, part,
                                           pick.box_yaw_rad, blocks, (True, True, True))
        except PlanningError:
            return None
        return transfer, descend

    def lift_off_stack(self, box: int, place: AxisState, *, at_rest: bool) -> PhaseProfile:
        """lift_place of box `box` from `place` (at rest where it was released) up to the stack's clearance:
        ending at rest, or moving up into the next meeting."""
        clear_z = self._z(self.obstacles.stack_clearance_z_m(self.stack_top_z_m(box), carrying=False))
        if at_rest:
            end = AxisState.at_rest([clear_z, *place.q[1:]])
        else:
            end = self._handover_state(_Handover(np.asarray(place.q[1:]), clear_z, float(place.q[0])), 1.0, None)
        return self._vertical(box, "lift_place", place, end, carrying=False)

    # ------------------------------------------------------------ the intercept

    def _intercept(self, box: int, name: PhaseName, start: AxisState, start_s: float, span_s: tuple[float, float],
                   track: BeltTrack, tool_rad: float, elbow: Elbow) -> tuple[PhaseProfile, float]:
        """The move from `start` that ends over the box at the hover height, moving with it; and when: the
        earliest meeting time in `span_s` (the box in the window, with room for the follow) at which the move
        fits, an upper bound by fixed-point steps, then bisection. `OutOfWindow` when none is in the span."""
        stack_top = self.stack_top_z_m(box - 1)
        enter_s, latest_s = span_s

        def missed(meet_s: float) -> OutOfWindow:
            x_mm = float(track.x_at(meet_s + self._follow_s)) * 1e3
            return OutOfWindow(f"the arm would meet the box too late (the lift off the belt would end "
                               f"at x = {x_mm:.0f} mm, past the tracking window's end at "
                               f"{self.window_x_m[1] * 1e3:.0f} mm)")

        def leg(meet_s: float) -> PhaseProfile | None:
            end = self._on_belt(box, track, meet_s, tool_rad, elbow, self._hover_z, self._hover_zd)
            try:
                return self._horizontal(box, name, start, end, carrying=False, stack_top_z_m=stack_top,
                                        minimum_duration_s=meet_s - start_s)
            except PlanningError:  # e.g. it would come down over the stack: a later meeting may keep clear
                return None

        def fits(profile: PhaseProfile | None, meet_s: float) -> bool:
            # Only a move stretched to the meeting time ends where the box is then.
            return profile is not None and profile.duration_s <= meet_s - start_s + _EXACT_S

        low_s = high_s = enter_s
        for _ in range(_MEET_ITERATIONS):
            if high_s > latest_s:
                raise missed(high_s)
            found = leg(high_s)
            if fits(found, high_s):
                break
            later_s = start_s + found.duration_s if found is not None else high_s + _LATER_S
            low_s, high_s = high_s, max(later_s, high_s + _MEET_TOL_S)
        else:
            raise PlanningError(f"box {box}, {name}: no meeting time found with the box on the belt within "
                                f"{high_s - start_s:.3f} s")
        while high_s - low_s > _MEET_TOL_S:
            middle_s = (low_s + high_s) / 2.0
            candidate = leg(middle_s)
            if fits(candidate, middle_s):
                high_s, found = middle_s, candidate
            else:
                low_s = middle_s
        assert found is not None  # `fits` held for it
        return found, start_s + found.duration_s

    def _on_belt(self, box: int, track: BeltTrack, t_s: float, tool_rad: float, elbow: Elbow, z: float,
                 zd: float = 0.0) -> AxisState:
        """The arm over the tracked box at time `t_s`, moving with it (Z at `z`, moving at `zd`)."""
        x = track.x_at(np.array([t_s - ACCEL_STEP_S, t_s, t_s + ACCEL_STEP_S]))
        q = inverse_array(self.geometry, x, track.y_m, tool_rad, elbow)
        if np.isnan(q).any():
            raise OutOfWindow(f"the box at x = {float(x[1]) * 1e3:.0f} mm is out of the arm's reach")
        q = np.unwrap(q, axis=0)
        qd = joint_velocity(self.geometry, q, [track.velocity_m_s, 0.0, 0.0])
        qdd = (qd[2] - qd[0]) / (2.0 * ACCEL_STEP_S)
        return AxisState(np.array([z, *q[1]]), np.array([zd, *qd[1]]), np.array([0.0, *qdd]))

    # ------------------------------------------------------------ the follow

    def _follow_phases(self, box: int, track: BeltTrack, meet_s: float, tool_rad: float,
                       elbow: Elbow) -> tuple[tuple[PhaseProfile, PhaseProfile], float]:
        """descend_pick and grasp over the moving box from `meet_s`; and when the grasp starts."""
        descend, grasp = self._follow_z
        grasp_s = meet_s + descend.duration_s
        return (self._follow(box, "descend_pick", track, meet_s, descend, tool_rad, elbow, False),
                self._follow(box, "grasp", track, grasp_s, grasp, tool_rad, elbow, False)), grasp_s

    def _lift(self, box: int, track: BeltTrack, t0_s: float, tool_rad: float, elbow: Elbow, *,
              arch: bool) -> PhaseProfile:
        """lift_pick over the moving box from `t0_s`, up to where an arch transfer (`arch`) or a move takes over."""
        return self._follow(box, "lift_pick", track, t0_s, self._lifts[arch], tool_rad, elbow, True)

    def _follow(self, box: int, name: PhaseName, track: BeltTrack, t0_s: float, z: AxisCurve, tool_rad: float,
                elbow: Elbow, carrying: bool) -> PhaseProfile:
        """Z along `z` while j1..j3 keep the cup over the moving box, from plant time `t0_s`."""
        dt_s = self.scenario.motion.control_dt_s
        t = np.arange(0.0, z.duration_s, dt_s)
        t = np.append(t[z.duration_s - t > 1e-9], z.duration_s)
        q = inverse_array(self.geometry, track.x_at(t0_s + t), track.y_m, tool_rad, elbow)
        if np.isnan(q).any():
            raise OutOfWindow(f"{name}: the box leaves the arm's reach while it is followed")
        q = np.unwrap(q, axis=0)
        qd = joint_velocity(self.geometry, q, np.array([track.velocity_m_s, 0.0, 0.0]))
        arm = [hermite_curve(t, q[:, axis], qd[:, axis]) for axis in range(3)]
        phase = from_curves([z, *arm], box=box, name=name, carrying=carrying)
        self._check_follow(phase)
        return phase

    def _check_follow(self, phase: PhaseProfile) -> None:
        """Joint range and speed limits over a follow phase."""
        check_limits(self.geometry, phase)
        over = phase.peak_speed() > self.limits.velocity * (1.0 + 1e-9)
        if over.any():
            axis = int(np.argmax(over))
            raise OutOfWindow(f"box {phase.box}, {phase.name}: following the belt needs axis {axis} faster than "
                              "its limit")


def _elbow(q) -> Elbow:
    """The elbow of an arm configuration (`hil.kinematics.inverse_array`: left bends j2 positive)."""
    return "left" if float(q[1]) >= 0.0 else "right"


def plan_tracking_scenario(scenario, *, blend: bool | None = None) -> Plan:
    """Every box of a tracking scenario met on the belt (no vision, no physics), the arm the bottleneck: each box
    is fed so that it reaches the window's start as the arm, leaving the previous place, could first get there
    (the rest-to-rest estimate of that move), as a well-timed feeder does. The plan ends with the last box's
    lift off the stack."""
    planner = TrackingPlanner(scenario, blend=blend)
    window_start_x = planner.window_x_m[0]
    velocity_m_s = -conveyor_geometry(scenario).speed_m_s
    state, time_s, boxes = planner.ready_state(1, planner.home_state().q[1:]), 0.0, []
    for box in range(1, len(planner.cells) + 1):
        ready_q = planner.ready_state(box, state.q[1:]).q
        lead_s = float(move_time_s(planner.limits, state.q[1:], ready_q[1:])) if box > 1 else 0.0
        track = BeltTrack(window_start_x - velocity_m_s * lead_s, planner._belt_y_m, 0.0, time_s, velocity_m_s)
        tracked = planner.plan_tracked(box, state, time_s, track, from_rest=box == 1)
        boxes.append(tracked.plan)
        time_s += sum(phase.duration_s for phase in tracked.plan.phases)
        state = tracked.plan.phases[-1].end
    return Plan(boxes=tuple(boxes), blend=planner.blend, arch=planner.tracking_arch)
