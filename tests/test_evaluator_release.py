"""The evaluator places each box in the pallet cell the cell released it over, whenever the cell reports it."""

import numpy as np
import pytest
from test_sim_suction import _grasp, _lift

from hil.config import load_scenario
from hil.evaluator import Evaluator
from hil.planning.pallet import pallet_cells
from hil.recording import NullRecorder
from hil.report import RunReport
from hil.sim.world import World


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


def _let_go(world: World, scenario) -> None:
    world.suction.set_valve(False)
    world.step_for(scenario.suction.release_time_s + 0.05)
    assert world.suction.held_box is None


@pytest.mark.parametrize("let_go_first", [False, True], ids=["still_held", "let_go_before_the_report"])
def test_the_box_held_since_the_grasp_is_placed_when_the_release_is_reported(scenario, let_go_first):
    """In simulation the cell reports the release while the cup still holds the box. On a PLC the twin may have
    replayed the release the PLC ran on from the descent, and let go, before the cell gets there: the box the cup
    held last since the grasp is the one placed (before, the box was left out of the count). A second report with
    no grasp in between places nothing."""
    cells = pallet_cells(scenario)
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        report = RunReport(scenario=scenario.name, seed=0, backend="plc", boxes_requested=2)
        evaluator = Evaluator(world, report, NullRecorder())
        evaluator.grasping()
        box = _grasp(world)
        _lift(world, 0.02)
        if let_go_first:
            _let_go(world, scenario)
        evaluator.released(cells[0])
        _let_go(world, scenario)
        evaluator.released(cells[1])
    assert [(p.box, p.cell) for p in evaluator.placements] == [(box, cells[0])]
    assert report.boxes_placed == 1
