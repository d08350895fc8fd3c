"""The simulated SCARA: home pose, cup frame, drive tracking and drive limits."""

import numpy as np
import pytest

from hil.config import load_scenario
from hil.kinematics import forward, load_geometry
from hil.sim.world import World

# A smooth move out and back from rest: q(t) = home + A (1 - cos wt) / 2.
_AMPLITUDE = np.array([0.03, 0.9, -0.6, 1.8])
_OMEGA = 2.0 * np.pi / 1.5


def _profile(home, t):
    return home + _AMPLITUDE * (1.0 - np.cos(_OMEGA * t)) / 2.0, _AMPLITUDE * _OMEGA * np.sin(_OMEGA * t) / 2.0


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


@pytest.fixture
def world(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as w:
        yield w


def test_the_robot_starts_at_the_scenario_home_pose(world, scenario):
    world.step_for(0.5)
    q = world.robot.joint_positions()
    assert q[0] == pytest.approx(scenario.robot.home_z_mm / 1000.0, abs=1e-5)
    assert np.degrees(q[1:]) == pytest.approx(scenario.robot.home_joints_deg, abs=1e-3)


def test_the_cup_frame_is_the_tool_point_of_the_kinematics(world, scenario):
    q = np.array([0.15, 0.3, -0.8, 0.4])
    world.robot.reset(q)
    x, y, tool = forward(load_geometry(scenario.robot.urdf), q[1:])
    cup = world.robot.cup_pose()
    assert cup.position_m == pytest.approx((x, y, q[0]), abs=1e-6)
    assert cup.yaw_rad == pytest.approx(tool, abs=1e-6)
    assert cup.tilt_rad == pytest.approx(0.0, abs=1e-6)


def test_targets_at_the_profile_state_land_on_the_next_sample_within_a_milliradian(world):
    home = world.home_q()
    world.robot.reset(home)
    worst = np.zeros(4)
    for k in range(int(3.0 / world.dt_s)):
        t = k * world.dt_s
        world.robot.set_targets(*_profile(home, t))
        world.step()
        expected, _ = _profile(home, t + world.dt_s)
        worst = np.maximum(worst, np.abs(world.robot.joint_positions() - expected))
    assert worst[0] < 1e-4  # z, m
    assert np.all(worst[1:] < 1e-3)  # revolute joints, rad


def test_the_z_drive_carries_the_weight_of_the_arm(world):
    world.step_for(0.5)
    arm_kg = 1.6 + 1.4933 + 1.4809 + 0.1848 + 0.03  # URDF masses carried by the Z carriage
    assert world.robot.joint_efforts()[0] == pytest.approx(arm_kg * 9.81, rel=0.02)


def test_a_weak_z_drive_lets_the_arm_sag(world):
    world.robot.set_drive(max_forces=(1.0, 20.0, 20.0, 5.0))
    world.robot.set_targets(world.home_q())
    world.step_for(0.3)
    assert world.robot.joint_positions()[0] < world.home_q()[0] - 0.05
