"""The physics world: construction from the scenario, time, determinism, boxes and ground truth."""

import math

import numpy as np
import pybullet as p
import pytest

from hil.config import load_scenario
from hil.sim.world import World


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


def _run(scenario, seed: int, seconds: float):
    with World(scenario, np.random.default_rng(seed)) as world:
        world.step_for(seconds)
        return [world.box_pose(b).position_m for b in world.boxes], [(e.time_s, e.kind, e.detail) for e in world.events]


def test_a_world_is_deterministic_for_a_seed(scenario):
    poses_a, events_a = _run(scenario, 3, 6.0)
    poses_b, events_b = _run(scenario, 3, 6.0)
    assert events_a == events_b
    assert np.array(poses_a) == pytest.approx(np.array(poses_b), abs=1e-12)


def test_another_seed_feeds_the_boxes_differently(scenario):
    poses_a, _ = _run(scenario, 3, 0.5)
    poses_b, _ = _run(scenario, 4, 0.5)
    assert abs(poses_a[0][1] - poses_b[0][1]) > 1e-5


def test_time_advances_in_fixed_physics_steps(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        world.step(10)
        assert world.steps == 10 and world.time_s == pytest.approx(10 * world.dt_s)
        world.step_for(0.5)
        assert world.steps == 10 + 120


def test_dt_and_gravity_come_from_the_scenario(scenario):
    moon = scenario.with_updates({"physics.dt_s": 1.0 / 480.0, "physics.gravity_m_s2": -1.62})
    with World(moon, np.random.default_rng(0), feeder=False) as world:
        assert world.dt_s == pytest.approx(1.0 / 480.0)
        box = world.add_box((0.2, -0.4, 0.5))
        world.step_for(0.4)
        fallen = 0.5 - world.box_pose(box).position_m[2]
        assert fallen == pytest.approx(0.5 * 1.62 * 0.4**2, rel=0.03)


def test_boxes_get_the_scenario_size_mass_friction_and_colour(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        box = world.add_box((0.2, -0.4, 0.005), colour="green")
        info = p.getDynamicsInfo(box.body_id, -1, physicsClientId=world.client.id)
        assert info[0] == pytest.approx(scenario.boxes.mass_kg)
        assert info[1] == pytest.approx(scenario.boxes.friction)
        assert box.size_m == pytest.approx((0.05, 0.06, 0.01))
        assert (box.colour, box.rgb) == ("green", (40, 170, 60))
        low, high = p.getAABB(box.body_id, -1, physicsClientId=world.client.id)
        assert np.subtract(high, low) == pytest.approx((0.05, 0.06, 0.01), abs=1e-3)  # AABBs carry a margin


def test_a_fixed_box_stays_at_any_pose_and_reports_it_as_ground_truth(scenario):
    tilt = math.radians(20.0)
    orientation = (math.sin(tilt / 2), 0.0, 0.0, math.cos(tilt / 2))
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        box = world.add_box((0.45, 0.2, 0.3), orientation_xyzw=orientation, fixed=True)
        world.step_for(0.5)
        (state,) = world.box_states()
        assert state.box == box and not state.held
        assert state.pose.position_m == pytest.approx((0.45, 0.2, 0.3), abs=1e-9)
        assert state.pose.tilt_rad == pytest.approx(tilt, abs=1e-9)


def test_a_box_added_with_a_yaw_reports_that_yaw(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        box = world.add_box((0.2, -0.4, 0.005), yaw_rad=0.7)
        world.step_for(0.2)
        assert world.box_pose(box).yaw_rad == pytest.approx(0.7, abs=1e-4)


def test_a_removed_box_is_gone_and_numbers_are_not_reused(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        first = world.add_box((0.2, -0.4, 0.005))
        world.remove_box(first)
        second = world.add_box((0.2, -0.4, 0.005))
        assert world.boxes == (second,) and second.number == 2


def test_an_unknown_colour_is_refused(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world, pytest.raises(ValueError, match="blue"):
        world.add_box((0.2, -0.4, 0.005), colour="blue")


def test_bodies_have_human_names(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        box = world.add_box((0.2, -0.4, 0.005))
        assert world.name_of(box.body_id) == f"box {box.number}"
        assert world.name_of(world.pallet_id) == "pallet"
        assert world.name_of(world.robot.body_id, world.robot.cup_link) == "robot cup"
        assert world.name_of(world.conveyor.body_id, 0) == "conveyor belt"


def test_closing_the_world_disconnects_its_client(scenario):
    world = World(scenario, np.random.default_rng(0), feeder=False)
    with world:
        assert p.isConnected(physicsClientId=world.client.id)
    assert not p.isConnected(physicsClientId=world.client.id)
    world.close()  # a second close is harmless
