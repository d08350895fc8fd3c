"""Motor torque check: pybullet inverse dynamics with the payload, transmissions and the pull-out curve."""

import numpy as np
import pytest

from hil.cli.plan import torque_check
from hil.planning.plan import plan_scenario
from hil.planning.torque import motor_speed_deg_s, motor_torque_n_m, pullout_torque_n_m, torque_ratio
from hil.sim.dynamics import InverseDynamics

# Masses of the links the Z screw carries (URDF: carriage, link1, link2, link3, cup).
ARM_ON_Z_KG = 1.6 + 1.4933 + 1.4809 + 0.1848 + 0.03


@pytest.fixture(scope="module")
def dynamics(default_scenario):
    with InverseDynamics.for_scenario(default_scenario) as model:
        yield model


def test_z_force_at_rest_carries_the_arm_and_the_payload(dynamics, default_scenario):
    q = np.array([[0.15, 0.1, 1.2, -0.3]])
    rest = np.zeros((1, 4))
    bare = dynamics.efforts(q, rest, rest, carrying=False)[0]
    loaded = dynamics.efforts(q, rest, rest, carrying=True)[0]
    assert bare[0] == pytest.approx(ARM_ON_Z_KG * 9.81, rel=1e-6)
    assert loaded[0] - bare[0] == pytest.approx(default_scenario.boxes.mass_kg * 9.81, rel=1e-6)
    np.testing.assert_allclose(bare[1:], 0.0, atol=1e-9)


def test_payload_adds_shoulder_inertia_of_a_point_mass_at_the_tool(dynamics, default_scenario, geometry):
    q = np.array([[0.15, 0.0, 0.0, 0.0]])
    accelerate_j1 = np.array([[0.0, 1.0, 0.0, 0.0]])
    zero = np.zeros((1, 4))
    extra = dynamics.efforts(q, zero, accelerate_j1, carrying=True)[0, 1] - \
        dynamics.efforts(q, zero, accelerate_j1, carrying=False)[0, 1]
    reach_m = geometry.max_reach_m
    sx, sy, _ = (s / 1000.0 for s in default_scenario.boxes.size_mm)
    mass = default_scenario.boxes.mass_kg
    assert extra == pytest.approx(mass * reach_m**2 + mass * (sx**2 + sy**2) / 12.0, rel=1e-3)


def test_screw_motor_torque_holds_the_weight_through_lead_and_efficiency(default_scenario):
    motors = default_scenario.motors
    force_n = 47.0
    torque = motor_torque_n_m(motors, np.array([force_n, 0, 0, 0]), np.zeros(4))
    lead_m = motors.z.screw_lead_mm / 1000.0
    assert torque[0] == pytest.approx(force_n * lead_m / (2 * np.pi * motors.z.efficiency))


def test_geared_joint_motor_spins_faster_and_sees_rotor_inertia_times_ratio(default_scenario):
    motors = default_scenario.motors
    ratio = motors.j1.gear_ratio
    speed = motor_speed_deg_s(motors, np.array([0.0, np.radians(100.0), 0, 0]))
    assert speed[1] == pytest.approx(100.0 * ratio)
    torque = motor_torque_n_m(motors, np.zeros(4), np.array([0.0, 10.0, 0, 0]))
    assert torque[1] == pytest.approx(motors.j1.rotor_inertia_kg_m2 * ratio * 10.0)


def test_pullout_curve_interpolates_and_falls_with_speed(default_scenario):
    motors = default_scenario.motors
    speeds, torques = np.array(motors.pullout_curve).T
    assert pullout_torque_n_m(motors, speeds[1]) == pytest.approx(torques[1])
    middle = (speeds[2] + speeds[3]) / 2
    assert pullout_torque_n_m(motors, -middle) == pytest.approx((torques[2] + torques[3]) / 2)
    assert np.all(np.diff(torques) < 0) and torques[0] <= motors.holding_torque_n_m


def test_ratio_includes_the_safety_factor(default_scenario):
    motors = default_scenario.motors
    efforts = np.array([0.0, 0.0, 0.0, 0.5])
    ratio = torque_ratio(motors, efforts, np.zeros(4), np.zeros(4))
    assert ratio[3] == pytest.approx(motors.torque_safety_factor * 0.5 / motors.pullout_curve[0][1])


def test_default_scenario_passes_the_torque_check(default_scenario):
    scenario = default_scenario.with_updates({"boxes.count": 9})
    torques = torque_check(scenario, plan_scenario(scenario))
    assert max(t.ratio_max for t in torques) <= 1.0
    assert not any(t.lost_step_risk for t in torques)


def test_absurd_accelerations_are_flagged_with_box_phase_axis_and_time(default_scenario):
    scenario = default_scenario.with_updates({
        "boxes.count": 2,
        "motion.joint_max_accel_deg_s2": [5000.0, 5000.0, 3000.0],
        "motion.joint_max_jerk_deg_s3": [200000.0, 200000.0, 60000.0],
    })
    torques = torque_check(scenario, plan_scenario(scenario))
    risky = [t for t in torques if t.lost_step_risk]
    assert {t.name for t in risky} >= {"transfer", "return"}
    worst = max(risky, key=lambda t: t.ratio_max)
    assert worst.axis in (1, 2) and worst.ratio_max > 2.0
    phase = next(p for p in plan_scenario(scenario).phases if (p.box, p.name) == (worst.box, worst.name))
    assert 0.0 <= worst.t_s <= phase.duration_s
    assert worst.describe().startswith(f"box {worst.box}, {worst.name}: j{worst.axis} motor at ")
