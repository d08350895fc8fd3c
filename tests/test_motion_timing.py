"""Cycle time and its lower bound: the closed-form move time, the bound, and the default cell's goals."""

import numpy as np
import pytest
from ruckig import InputParameter, Ruckig, Trajectory

from hil.planning.limits import axis_limits, reachable_velocity, rest_to_rest_time_s
from hil.planning.plan import plan_scenario
from hil.planning.timing import box_lower_bounds_s, summarize

PAPER_CYCLE_TIME_S = 2.8


def _ruckig_duration(distance, velocity, acceleration, jerk, target_velocity=0.0):
    inp = InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [distance]
    inp.target_velocity = [target_velocity]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [velocity], [acceleration], [jerk]
    trajectory = Trajectory(1)
    Ruckig(1).calculate(inp, trajectory)
    return trajectory.duration


@pytest.mark.parametrize("distance", [1e-4, 0.003, 0.02, 0.3, 1.5, 4.0])
@pytest.mark.parametrize("limits", [(0.16, 6.0, 300.0), (2.1, 5.6, 112.0), (6.3, 52.0, 1047.0)])
def test_closed_form_move_time_equals_ruckig(distance, limits):
    assert rest_to_rest_time_s(distance, *limits) == pytest.approx(_ruckig_duration(distance, *limits), rel=1e-9)


@pytest.mark.parametrize("distance", [0.0005, 0.005, 0.05])
def test_reachable_velocity_is_what_a_leg_can_just_reach(distance):
    velocity, acceleration, jerk = 10.0, 6.0, 300.0
    v = reachable_velocity(distance, acceleration, jerk)
    inp = InputParameter(1)
    inp.current_position, inp.target_position, inp.target_velocity = [0.0], [distance], [0.999 * v]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [velocity], [acceleration], [jerk]
    trajectory = Trajectory(1)
    Ruckig(1).calculate(inp, trajectory)
    extrema = trajectory.position_extrema[0]
    assert extrema.min >= -1e-12 and extrema.max <= distance + 1e-12  # reached moving one way only
    inp.target_velocity = [1.05 * v]
    Ruckig(1).calculate(inp, trajectory)
    extrema = trajectory.position_extrema[0]
    assert extrema.min < -1e-12 or extrema.max > distance + 1e-12  # any faster needs a detour


@pytest.fixture(scope="module")
def plans(default_scenario):
    return {blend: plan_scenario(default_scenario, blend=blend) for blend in (True, False)}


def test_lower_bound_is_below_every_box_in_both_modes(plans, default_scenario):
    limits = axis_limits(default_scenario)
    for plan in plans.values():
        assert np.all(box_lower_bounds_s(plan, limits) <= plan.cycle_times_s + 1e-9)


def test_default_cell_meets_the_paper_cycle_time_and_wastes_at_most_a_quarter(plans, default_scenario):
    summary = summarize(plans[True], axis_limits(default_scenario))
    assert summary.mean_s <= PAPER_CYCLE_TIME_S
    assert summary.efficiency_ratio <= 1.25
    assert summary.min_s <= summary.mean_s <= summary.max_s


def test_without_blending_the_cycle_is_slower_by_more_than_a_tenth(plans, default_scenario):
    limits = axis_limits(default_scenario)
    assert summarize(plans[False], limits).mean_s > 1.1 * summarize(plans[True], limits).mean_s
