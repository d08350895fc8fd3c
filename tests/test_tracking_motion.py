"""Conveyor tracking motion: the Jacobian, the moving rendezvous and the follow of a box riding the belt."""

from __future__ import annotations

import numpy as np
import pytest

from hil.config import load_scenario
from hil.kinematics import forward, jacobian, joint_velocity, load_geometry
from hil.planning.profiles import AxisState
from hil.planning.tracking import BeltTrack, OutOfWindow, TrackingPlanner, hermite_curve

BELT_V_M_S = -0.15


@pytest.fixture(scope="module")
def planner() -> TrackingPlanner:
    return TrackingPlanner(load_scenario("tracking"))


@pytest.fixture(scope="module")
def first_box(planner):
    """Box 1 met from the ready pose, its box 30 mm upstream of the window's start at t = 0."""
    track = BeltTrack(planner.window_x_m[0] + 0.03, 0.2, 0.0, 0.0, BELT_V_M_S)
    start = planner.ready_state(1, planner.home_state().q[1:])
    return track, planner.plan_tracked(1, start, 0.0, track, from_rest=True)


def test_jacobian_matches_central_differences_of_the_forward_kinematics():
    geometry = load_geometry(load_scenario("default").robot.urdf)
    rng = np.random.default_rng(3)
    for q in rng.uniform(-1.5, 1.5, size=(20, 3)):
        step = 1e-6
        numeric = np.stack([(forward(geometry, q + step * e) - forward(geometry, q - step * e)) / (2 * step)
                            for e in np.eye(3)], axis=-1)
        assert np.abs(jacobian(geometry, q) - numeric).max() < 1e-8


def test_joint_velocity_moves_the_tool_point_at_the_asked_velocity():
    geometry = load_geometry(load_scenario("default").robot.urdf)
    q = np.array([0.2, 1.1, -0.5])
    wanted = np.array([-0.15, 0.02, 0.3])
    qd = joint_velocity(geometry, q, wanted)
    assert np.abs(jacobian(geometry, q) @ qd - wanted).max() < 1e-12


def test_hermite_curve_reproduces_a_cubic_exactly():
    t = np.linspace(0.0, 0.3, 13)
    q, qd = 0.2 + 0.5 * t - 2.0 * t**2 + 7.0 * t**3, 0.5 - 4.0 * t + 21.0 * t**2
    curve = hermite_curve(t, q, qd)
    fine = np.linspace(0.0, 0.3, 301)
    position, velocity, acceleration, jerk = curve.evaluate(fine)
    assert np.abs(position - (0.2 + 0.5 * fine - 2.0 * fine**2 + 7.0 * fine**3)).max() < 1e-12
    assert np.abs(acceleration - (-4.0 + 42.0 * fine)).max() < 1e-9
    assert np.allclose(jerk, 42.0)


def test_the_meeting_ends_over_the_box_moving_with_it(planner, first_box):
    track, tracked = first_box
    intercept = tracked.plan.phases[0]
    end = intercept.end
    x, y, _ = forward(planner.geometry, end.q[1:])
    meet_s = tracked.rendezvous.meet_s
    assert abs(intercept.duration_s - meet_s) < 1e-9  # it started at t = 0
    assert abs(x - float(track.x_at(meet_s))) < 1e-7 and abs(y - track.y_m) < 1e-7
    cup_velocity = jacobian(planner.geometry, end.q[1:]) @ end.qd[1:]
    assert np.abs(cup_velocity - [BELT_V_M_S, 0.0, 0.0]).max() < 1e-6
    assert end.q[0] == pytest.approx(planner._hover_z, abs=1e-9) and end.qd[0] < 0.0  # coming down: a blend


def test_the_meeting_is_the_earliest_that_fits(planner, first_box):
    """Asked to meet 5 ms earlier, the same move needs longer than it would be given."""
    track, tracked = first_box
    start = planner.ready_state(1, planner.home_state().q[1:])
    earlier_s = tracked.rendezvous.meet_s - 0.005
    assert earlier_s > track.time_at_x(planner.window_x_m[0])  # the window would allow it
    q = tracked.plan.phases[0].end.q[1:]
    elbow = "left" if q[1] >= 0 else "right"  # `hil.kinematics.inverse_array`'s convention
    end = planner._on_belt(1, track, earlier_s, float(forward(planner.geometry, q)[2]), elbow, planner._hover_z)
    leg = planner._horizontal(1, "home_to_approach", start, end, carrying=False, stack_top_z_m=0.1,
                              minimum_duration_s=earlier_s)
    assert leg.duration_s > earlier_s + 1e-6


def test_the_follow_keeps_the_cup_over_the_moving_box(planner, first_box):
    track, tracked = first_box
    phases = {p.name: p for p in tracked.plan.phases}
    t0_s = tracked.rendezvous.meet_s
    worst_m = 0.0
    for name in ("descend_pick", "grasp", "lift_pick"):
        phase = phases[name]
        t = np.linspace(0.0, phase.duration_s, 200)
        q = phase.at_time(t)[0]
        cup = forward(planner.geometry, q[:, 1:])
        worst_m = max(worst_m, float(np.abs(cup[:, 0] - track.x_at(t0_s + t)).max()),
                      float(np.abs(cup[:, 1] - track.y_m).max()))
        assert np.ptp(cup[:, 2]) < 1e-6  # the tool keeps its yaw in the world
        t0_s += phase.duration_s
    assert worst_m < 1e-5  # 0.01 mm between samples of the Hermite fit


def test_the_follow_hands_over_smoothly_into_and_out_of_the_belt(planner, first_box):
    _, tracked = first_box
    phases = tracked.plan.phases
    for before, after in zip(phases[:4], phases[1:5]):
        assert np.abs(before.end.q - after.start.q).max() < 1e-9, (before.name, after.name)
        assert np.abs(before.end.qd - after.start.qd).max() < 1e-6, (before.name, after.name)


def test_the_lift_ends_inside_the_window(planner, first_box):
    _, tracked = first_box
    window_start, window_end = planner.window_x_m
    r = tracked.rendezvous
    assert window_start + 1e-9 >= r.meet_x_m > r.lift_end_x_m >= window_end


def test_a_box_already_too_far_downstream_is_out_of_the_window(planner):
    track = BeltTrack(planner.window_x_m[1] + 0.01, 0.2, 0.0, 0.0, BELT_V_M_S)
    start = planner.ready_state(1, planner.home_state().q[1:])
    with pytest.raises(OutOfWindow, match="too late"):
        planner.plan_tracked(1, start, 0.0, track, from_rest=True)


def test_a_box_met_later_waits_for_the_window(planner):
    """A box far upstream is met as it enters the window, not before (the move is stretched)."""
    track = BeltTrack(planner.window_x_m[0] + 0.3, 0.2, 0.0, 0.0, BELT_V_M_S)
    start = planner.ready_state(1, planner.home_state().q[1:])
    tracked = planner.plan_tracked(1, start, 0.0, track, from_rest=True)
    assert abs(tracked.rendezvous.meet_x_m - planner.window_x_m[0]) < 1e-6
    assert isinstance(tracked.plan.phases[0].start, AxisState)


def test_hil_plan_meets_every_box_on_the_belt_within_the_limits_and_the_torque(hil):
    result = hil("plan", "tracking", json=True)
    assert result.code == 0 and result.data["limits_ok"] and result.data["torque_ok"]
    names = [p["name"] for p in result.data["phases"] if p["box"] == 5]
    assert names == ["return", "descend_pick", "grasp", "lift_pick", "transfer", "descend_place", "release",
                     "lift_place"]
    # The arm is the bottleneck: no box's cycle waits for the feed beyond the move to the window.
    assert result.data["cycle_time_s"]["max"] < 2.5
