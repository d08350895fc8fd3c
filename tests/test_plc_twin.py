"""The PLC twin moves like the planned arm between counter reports, not in jerks from poll to poll, and stands
on the counters when the arm is at rest."""

import numpy as np
import pytest

from hil.backend.plc import PlcBackend
from hil.backend.twin import TwinFollower
from hil.cell.motion import lookahead
from hil.planning.plan import plan_scenario
from hil.plc.client import PlcStatus
from hil.plc.driver import PhaseProgress
from hil.plc.emulator import EmulatorProcess
from hil.plc.link import LinkReport
from hil.plc.pulses import PulseScale
from hil.plc.registers import AxisState, CommandResult, Fault, IoBit
from hil.sim.world import World

# 95th percentile of the twin's j2 and j3 acceleration during a transfer, as a multiple of the plan's
# peak. Following the counters in straight lines from poll to poll gives 4-7x (the whole change of
# velocity of a 20 ms poll lands in one 4 ms physics step), which shakes a carried box off the cup;
# following the plan between reports gives about 1x. A percentile, because the hand-over from the
# previous phase may leave one or two isolated steps.
MAX_ACCEL_RATIO = 2.0


@pytest.fixture(scope="module")
def transfer_accelerations(default_scenario):
    """(twin 95th percentile, planned peak) |acceleration| of j1..j3 in the middle 80 % of box 1's transfer."""
    scenario = default_scenario.with_updates({"boxes.count": 1})
    phases = list(plan_scenario(scenario).boxes[0].phases)
    at = [p.name for p in phases].index("transfer")
    twin = World(scenario, np.random.default_rng(0), feeder=False)
    backend = PlcBackend.connect(scenario, twin)
    positions = []
    try:
        # As the cell does: a blend names the phases it runs into, so the PLC has them before it ends.
        for index, phase in enumerate(phases[:at]):
            backend.execute(phase, then=lookahead(phase, phases[index + 1:]))
        twin.add_step_hook(lambda: positions.append(twin.robot.joint_positions().copy()))
        result = backend.execute(phases[at], then=lookahead(phases[at], phases[at + 1:]))
    finally:
        backend.close()
        twin.close()
    assert result.completed
    dt_s = scenario.physics.dt_s
    q = np.array(positions)
    accel = np.abs(np.diff(q, 2, axis=0)) / dt_s**2
    trim = len(accel) // 10
    planned = np.abs(phases[at].sample(dt_s).qdd).max(axis=0)
    return np.percentile(accel[trim:-trim, 1:], 95, axis=0), planned[1:]


def test_twin_accelerates_like_the_plan_during_a_transfer(transfer_accelerations):
    twin, planned = transfer_accelerations
    assert twin[1] <= MAX_ACCEL_RATIO * planned[1]  # j2
    assert twin[2] <= MAX_ACCEL_RATIO * planned[2]  # j3


# The twin's joints off the PLC's counters when the valve opens on a box (rad, or m on Z): under half a pulse of
# the finest axis. Converging by a share per reading, as in motion, left 0.1-0.3 mrad (0.1 mm on Z) at the seal
# on an idle machine and 1-5 mrad of yaw on a busy one; the sealed cup then turned the box against the end stop
# until the grip broke. Taking the whole offset at rest leaves a few microradians.
SEAL_OFFSET_TOL_RAD = 5e-5


@pytest.mark.parametrize("transport", ["tcp", "rtu"])
def test_the_twin_stands_on_the_counters_when_the_valve_opens(default_scenario, transport):
    """Readings of an arm at rest are dated by the counters standing still: the twin takes all of its offset
    from them, so the cup seals where the PLC's arm is."""
    scenario = default_scenario.with_updates({"boxes.count": 1})
    phases = list(plan_scenario(scenario).boxes[0].phases)
    at = [p.name for p in phases].index("grasp")
    twin = World(scenario, np.random.default_rng(0), feeder=False)
    with EmulatorProcess(transport) as plc:
        backend = PlcBackend.connect(scenario, twin, url=plc.url)
        try:
            for index, phase in enumerate(phases[:at]):
                backend.execute(phase, then=lookahead(phase, phases[index + 1:]))
            backend.set_vacuum(True)
            counters = backend.scale.joints(backend.link.latest.status.positions)
            offset = np.abs(twin.robot.joint_positions() - counters)
        finally:
            backend.close()
            twin.close()
    assert offset.max() <= SEAL_OFFSET_TOL_RAD, offset


@pytest.mark.parametrize("transport", ["tcp", "rtu"])
def test_the_twin_stands_on_the_counters_when_the_plc_opens_the_valve_behind_the_descent(default_scenario, transport):
    """The PLC runs the grasp on from the descent and opens the valve as it starts, with no command from the PC:
    the twin opens its own where the PLC's progress dates the grasp's start, standing on the counters."""
    scenario = default_scenario.with_updates({"boxes.count": 1})
    phases = list(plan_scenario(scenario).boxes[0].phases)
    at = [p.name for p in phases].index("grasp")
    twin = World(scenario, np.random.default_rng(0), feeder=False)
    sealed_at: list[np.ndarray] = []  # the twin's joints on the step its valve opened
    twin.add_step_hook(lambda: None if sealed_at or not twin.suction.valve_on
                       else sealed_at.append(twin.robot.joint_positions().copy()))
    with EmulatorProcess(transport) as plc:
        backend = PlcBackend.connect(scenario, twin, url=plc.url)
        try:
            for index, phase in enumerate(phases[:at + 1]):
                assert backend.execute(phase, then=lookahead(phase, phases[index + 1:])).completed
            status = backend.link.latest.status
        finally:
            backend.close()
            twin.close()
    assert status.valve and status.vacuum  # opened by the PLC, the cup sealed
    offset = np.abs(sealed_at[0] - backend.scale.joints(status.positions))
    assert offset.max() <= SEAL_OFFSET_TOL_RAD, offset


def _status_at(counters: np.ndarray, read_s: float, io: int = 0) -> PlcStatus:
    """A reading of `counters` taken at `read_s` (± 1 ms), nothing else of note."""
    return PlcStatus(version=0, plc_heartbeat=0, fault=Fault.NONE, ack_seq=0, done_seq=0,
                     cmd_result=CommandResult.ACCEPTED, running_seq=0, segment_index=0, io=IoBit(io),
                     queued_seq=0, positions=tuple(int(c) for c in counters),
                     axis_states=(AxisState.DISCRETE_MOTION,) * 4, axis_errors=(Fault.NONE,) * 4,
                     read_at_s=read_s, read_uncertainty_s=0.001)


def test_a_reading_just_after_the_arm_stops_puts_the_twin_on_the_counters_before_the_valve_opens(default_scenario):
    """The reading that shows the arm at rest may cover the end of its motion, and the valve may open less than a
    physics step later: the twin still stands on the counters when it seals. Before, a reading over steps with
    motion took a quarter of the offset, and with no step left before the valve the cup sealed off the counters
    (3 of 10 emulator runs on an idle machine)."""
    scenario = default_scenario.with_updates({"boxes.count": 1})
    approach, descend = plan_scenario(scenario).boxes[0].phases[:2]
    assert not descend.ends_moving
    twin = World(scenario, np.random.default_rng(0), feeder=False)
    try:
        scale = PulseScale.from_motors(scenario.motors)
        follower = TwinFollower(twin, scale, link_t0_s=0.0, start_q=approach.start.q)
        follower.ran([(approach, 1), (descend, 2)])
        counters = scale.counts(descend.end.q) + np.array([3, -3, 0, 5])  # where the PLC's arm stopped
        read_s = approach.duration_s + descend.duration_s + 0.002
        progress = {1: PhaseProgress(0.0, True), 2: PhaseProgress(approach.duration_s, True)}
        report = LinkReport(_status_at(counters, read_s), progress)
        follower.note([report])
        follower.follow()
        follower.valve_set(read_s + 0.001, True, report)
        offset = np.abs(twin.robot.joint_positions() - scale.joints(counters))
    finally:
        twin.close()
    assert offset.max() <= SEAL_OFFSET_TOL_RAD, offset


def test_the_twin_switches_the_valve_where_the_plc_starts_a_dwell_and_an_older_reading_does_not_undo_it(
        default_scenario):
    """A grasp dated to start (its first segment `lead_s` after the phase's start) opens the twin's valve on that
    physics step; a reading taken before it, still showing the valve closed, leaves it open."""
    scenario = default_scenario.with_updates({"boxes.count": 1})
    approach, descend, grasp = plan_scenario(scenario).boxes[0].phases[:3]
    twin = World(scenario, np.random.default_rng(0), feeder=False)
    try:
        scale, dt_s, t0_s = PulseScale.from_motors(scenario.motors), scenario.physics.dt_s, twin.time_s
        follower = TwinFollower(twin, scale, link_t0_s=0.0, start_q=approach.start.q)
        follower.ran([(approach, 1), (descend, 2), (grasp, 3)])
        grasp_s, lead_s = approach.duration_s + descend.duration_s, 0.004
        counters = scale.counts(descend.end.q)
        progress = {1: PhaseProgress(0.0, True), 2: PhaseProgress(approach.duration_s, True),
                    3: PhaseProgress(grasp_s, False, lead_s=lead_s)}
        opened: list[float] = []
        twin.add_step_hook(lambda: opened.append(twin.time_s - t0_s) if twin.suction.valve_on and not opened else None)
        before = LinkReport(_status_at(counters, grasp_s - 0.003), progress)
        after = LinkReport(_status_at(counters, grasp_s + 0.05, IoBit.VALVE), progress)
        follower.note([before, after])
        follower.follow()
        follower.note([LinkReport(_status_at(counters, grasp_s + 0.002), progress)])  # late, taken before the switch
        follower.follow()
        still_open = twin.suction.valve_on
    finally:
        twin.close()
    assert abs(opened[0] - (grasp_s + lead_s)) <= dt_s + 1e-9
    assert still_open


# How well a chained phase's start is known when a busy PC's poll saw it begin: half a 10 ms segment and the
# reading's own ± (`hil.plc.driver._start_seen`).
START_UNCERTAINTY_S = 0.012


def test_a_reading_inside_the_uncertainty_of_a_dated_grasp_start_does_not_close_the_valve_it_opened(
        default_scenario):
    """The twin opens its valve where the grasp is dated to start, the middle of what the readings allow. A reading
    taken after that but before the PLC really started the grasp still shows the valve closed; taken as the valve's
    state, it closed the twin's valve on the box just sealed, which the cup let go of 50 ms later and left at the
    pick as the arm lifted without it: no fault against a standalone emulator, whose switch follows its valve.
    Such a reading is now below what the start is known to."""
    scenario = default_scenario.with_updates({"boxes.count": 1})
    approach, descend, grasp = plan_scenario(scenario).boxes[0].phases[:3]
    twin = World(scenario, np.random.default_rng(0), feeder=False)
    try:
        scale = PulseScale.from_motors(scenario.motors)
        follower = TwinFollower(twin, scale, link_t0_s=0.0, start_q=approach.start.q)
        follower.ran([(approach, 1), (descend, 2), (grasp, 3)])
        grasp_s = approach.duration_s + descend.duration_s
        counters = scale.counts(descend.end.q)
        progress = {1: PhaseProgress(0.0, True), 2: PhaseProgress(approach.duration_s, True),
                    3: PhaseProgress(grasp_s, False, start_uncertainty_s=START_UNCERTAINTY_S)}
        valve: list[bool] = []
        twin.add_step_hook(lambda: valve.append(twin.suction.valve_on))
        # The PLC really started the grasp 10 ms after the dated start: this reading, 5 ms after it (± 1 ms), saw
        # the valve still closed; the next one came 150 ms later, past the cup's release time and the dwell.
        follower.note([LinkReport(_status_at(counters, grasp_s + 0.005), progress),
                       LinkReport(_status_at(counters, grasp_s + 0.15, IoBit.VALVE), progress)])
        follower.follow()
    finally:
        twin.close()
    opened = valve.index(True)
    assert all(valve[opened:]), f"closed {valve[opened:].count(False)} step(s) after it opened"


# A blend's table cut at its end runs a segment (10 ms) longer on the PLC than its plan: the next phase is dated
# to start up to that much after the blend's planned end.
CUT_GAP_S = 0.008
# The twin off the plan while it replays one reading (rad, or m on Z): the drives' lag. Heading straight for the
# reading instead puts it centimetres and a tenth of a radian off the S-curve of an 0.8 s move.
FOLLOW_TOL = 1e-3


def test_the_twin_holds_a_cut_blend_end_until_the_next_phase_is_dated_to_start(default_scenario):
    """A phase ending moving whose successor is dated to start a little after its planned end (its table was cut)
    holds its end for that gap, as the PLC does, so the twin goes on along the plan: before, the gap left no plan
    for the reading and the twin went to it in a straight line, from wherever it stood."""
    scenario = default_scenario.with_updates({"boxes.count": 1})
    approach, descend = plan_scenario(scenario).boxes[0].phases[:2]
    assert approach.ends_moving and not descend.ends_moving
    twin = World(scenario, np.random.default_rng(0), feeder=False)
    try:
        scale, t0_s = PulseScale.from_motors(scenario.motors), twin.time_s
        follower = TwinFollower(twin, scale, link_t0_s=0.0, start_q=approach.start.q)
        follower.ran([(approach, 1), (descend, 2)])
        descend_s = approach.duration_s + CUT_GAP_S
        read_s = descend_s + descend.duration_s / 2
        counters = scale.counts(descend.at_time(read_s - descend_s)[0])
        status = _status_at(counters, read_s)
        follower.note([LinkReport(status, {1: PhaseProgress(0.0, True), 2: PhaseProgress(descend_s, False)})])
        seen: list[tuple[float, np.ndarray]] = []
        twin.add_step_hook(lambda: seen.append((twin.time_s - t0_s, twin.robot.joint_positions().copy())))
        follower.follow()
    finally:
        twin.close()
    times_s = np.array([t for t, _ in seen])
    planned = np.where((times_s <= descend_s)[:, None], approach.at_time(times_s)[0],
                       descend.at_time(times_s - descend_s)[0])
    off = np.abs(np.array([q for _, q in seen]) - planned).max(axis=0)
    assert len(seen) >= 0.9 * read_s / scenario.physics.dt_s
    assert off.max() <= FOLLOW_TOL, off
