"""A blend downloaded ahead behind a phase ending at rest (the lift behind the grasp) keeps its chain's segment
grid on the PLC: its table is not cut at its end, so the arm does not slow there and the phase it runs into
starts on time."""

from dataclasses import dataclass

import numpy as np
import pytest

from hil.backend.plc import PlcBackend
from hil.cell.motion import lookahead
from hil.planning.plan import plan_scenario
from hil.planning.profiles import PhaseProfile
from hil.sim.world import World

# The cut table's part-segment took a whole 10 ms segment: the transfer started 8 ms late after a 32 ms lift.
START_TOL_S = 0.002


@dataclass
class BoxRun:
    """Box 1 run through the PLC backend as the cell runs it."""

    started_s: dict[str, float]  # the PLC's start of each phase given ahead (PC clock, as the link dates it)
    plans: dict[str, PhaseProfile]


@pytest.fixture(scope="module")
def box_run(default_scenario):
    scenario = default_scenario.with_updates({"boxes.count": 1})
    phases = list(plan_scenario(scenario).boxes[0].phases)
    twin = World(scenario, np.random.default_rng(0), feeder=False)
    backend = PlcBackend.connect(scenario, twin)
    tickets, started_s = {}, {}
    try:
        for index, phase in enumerate(phases):
            assert backend.execute(phase, then=lookahead(phase, phases[index + 1:])).completed
            tickets.update((given.name, ticket) for given, ticket in backend._ahead)
            progress = backend.link.latest.progress
            started_s.update((name, progress[t].started_s) for name, t in tickets.items() if t in progress)
    finally:
        backend.close()
        twin.close()
    return BoxRun(started_s, {p.name: p for p in phases})


def test_a_phase_at_rest_names_the_blend_after_it_with_its_chain(box_run):
    plans = box_run.plans
    grasp, lift, transfer, descend = (plans[n] for n in ("grasp", "lift_pick", "transfer", "descend_place"))
    assert lookahead(grasp, [lift, transfer, descend]) == (lift, transfer, descend)
    assert lookahead(descend, [plans["release"], lift]) == (plans["release"],)


def test_the_transfer_starts_where_the_lift_downloaded_ahead_of_it_ends(box_run):
    started_s, plans = box_run.started_s, box_run.plans
    assert started_s["transfer"] - started_s["lift_pick"] == pytest.approx(plans["lift_pick"].duration_s,
                                                                          abs=START_TOL_S)

