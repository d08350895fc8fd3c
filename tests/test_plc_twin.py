"""The PLC twin moves like the planned arm between counter reports, not in jerks from poll to poll, and stands
on the counters when the arm is at rest."""

import numpy as np
import pytest

from hil.backend.plc import PlcBackend
from hil.cell.motion import lookahead
from hil.planning.plan import plan_scenario
from hil.plc.emulator import EmulatorProcess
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
