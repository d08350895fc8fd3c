"""Stack physics and the stack verdict."""

import math

import numpy as np
import pytest

from hil.config import load_scenario
from hil.planning.pallet import pallet_cells
from hil.sim.boxes import Box
from hil.sim.pose import Pose
from hil.sim.stack import Placement, StackTolerances, box_metrics, build_pattern, drop_box, measure_stack, yaw_error_rad
from hil.sim.world import World


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


@pytest.fixture(scope="module")
def default_stack_report(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        placements = build_pattern(world, pallet_cells(scenario), np.random.default_rng(0))
        return measure_stack(world, placements, settle_s=10.0)


def test_the_default_27_box_stack_drifts_less_than_0_01_mm_over_10_s(default_stack_report):
    assert len(default_stack_report.boxes) == 27
    assert default_stack_report.max_drift_m < 0.01e-3


def test_the_default_stack_is_stable_within_the_scenario_tolerances(default_stack_report, scenario):
    assert default_stack_report.stable
    # Released with 0.3 mm / 0.3 deg of jitter: the boxes stay about where they were put.
    assert default_stack_report.max_position_error_m < 0.6e-3
    assert default_stack_report.max_tilt_rad < math.radians(0.1)


def test_a_box_overhanging_an_empty_cell_by_30_mm_makes_the_stack_unstable(scenario):
    cells = pallet_cells(scenario)
    below, above = cells[0], cells[9]  # layer 1 and layer 2 of row 1, col 1; col 2 (+x) stays empty
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        support = drop_box(world, below)
        world.step_for(0.3)
        overhang = drop_box(world, above, offset_m=(0.030, 0.0))  # centre of mass 5 mm past the edge
        report = measure_stack(world, [support, overhang], settle_s=2.0)
    assert not report.stable
    lower, upper = report.boxes
    assert lower.within_tolerance
    assert upper.tilt_rad > math.radians(10.0)  # it tipped over the edge, not just sat off-centre


def test_yaw_error_treats_a_half_turn_as_the_same_placement():
    assert yaw_error_rad(math.pi + 0.01, 0.0) == pytest.approx(0.01)
    assert yaw_error_rad(-0.02, 0.0) == pytest.approx(-0.02)
    assert yaw_error_rad(math.pi / 2 + 0.01, 0.0) == pytest.approx(-math.pi / 2 + 0.01)


def _placement(scenario) -> Placement:
    box = Box(1, 0, "red", (200, 30, 30), (0.05, 0.06, 0.01), 0.05)
    return Placement(box, pallet_cells(scenario)[0])


def test_drift_over_the_window_beyond_its_tolerance_fails_the_box(scenario):
    placement = _placement(scenario)
    tolerances = StackTolerances.from_config(scenario.stack)
    centre = np.asarray(placement.cell.centre_m)
    still = box_metrics(placement, Pose(tuple(centre)), Pose(tuple(centre + [0.00005, 0, 0])), tolerances)
    crept = box_metrics(placement, Pose(tuple(centre)), Pose(tuple(centre + [0.0002, 0, 0])), tolerances)
    assert still.within_tolerance and still.drift_m == pytest.approx(0.00005)
    assert not crept.within_tolerance and crept.drift_m == pytest.approx(0.0002)


def test_a_box_a_layer_below_its_cell_has_fallen(scenario):
    placement = _placement(scenario)
    tolerances = StackTolerances.from_config(scenario.stack)
    x, y, z = placement.cell.centre_m
    on_floor = Pose((x + 0.1, y, 0.005))
    metrics = box_metrics(placement, on_floor, on_floor, tolerances)
    assert metrics.fallen and not metrics.within_tolerance
    assert metrics.position_error_m[2] == pytest.approx(0.005 - z)


def test_building_a_pattern_is_deterministic_for_a_seed(scenario):
    three = scenario.with_updates({"boxes.count": 3})

    def build():
        with World(three, np.random.default_rng(5), feeder=False) as world:
            placements = build_pattern(world, pallet_cells(three), np.random.default_rng(5))
            return [world.box_pose(p.box).position_m for p in placements]

    assert np.array(build()) == pytest.approx(np.array(build()), abs=1e-12)
