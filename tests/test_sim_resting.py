"""Resting boxes off the belt are put to sleep after `physics.rest_sleep_s`, not Bullet's fixed 2 s."""

import numpy as np
import pytest

from hil.config import load_scenario
from hil.planning.pallet import pallet_cells
from hil.sim.stack import drop_box
from hil.sim.world import World


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


def _asleep(world: World, box) -> bool:
    # A sleeping body is not integrated: its velocities read exactly zero.
    linear, angular = world.box_velocity(box)
    return not linear.any() and not angular.any()


def test_a_box_resting_on_the_pallet_sleeps_within_a_second(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        placement = drop_box(world, pallet_cells(scenario)[0])
        world.step_for(1.0)
        assert _asleep(world, placement.box)


def test_without_the_rest_rule_the_same_box_is_still_awake_after_a_second(scenario):
    off = scenario.with_updates({"physics.rest_sleep_s": 0.0})
    with World(off, np.random.default_rng(0), feeder=False) as world:
        placement = drop_box(world, pallet_cells(off)[0])
        world.step_for(1.0)
        assert not _asleep(world, placement.box)


def test_the_belt_footprint_holds_a_box_at_the_end_stop_but_not_one_on_the_pallet(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        x, y = world.conveyor.pick_xy_m
        on_belt = world.add_box((x, y, world.conveyor.top_z_m + 0.005))
        on_pallet = drop_box(world, pallet_cells(scenario)[0]).box
        assert world.conveyor.over_belt(world.box_pose(on_belt).position_m)
        assert not world.conveyor.over_belt(world.box_pose(on_pallet).position_m)


def test_boxes_whose_sleep_is_disabled_stay_awake(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        placement = drop_box(world, pallet_cells(scenario)[0])
        world.allow_sleep([placement.box], False)
        world.step_for(1.0)
        assert not _asleep(world, placement.box)
