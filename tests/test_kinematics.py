"""Forward/inverse kinematics, limits and the free-yaw choices."""

import numpy as np
import pytest

from hil.errors import UnreachableError
from hil.kinematics import (
    best_tool_yaw,
    choose_grasp,
    forward,
    inverse,
    inverse_array,
    margin_array,
    sample_workspace,
    solve,
    violations,
    workspace_stats,
)
from hil.units import wrap_rad


def _random_reachable_q(rng, geometry, n, elbow):
    lo, hi = np.array(geometry.lower_rad), np.array(geometry.upper_rad)
    q = rng.uniform(lo, hi, size=(n, 3))
    # Keep clear of the stretched-arm singularity where the two branches meet.
    q[:, 1] = np.abs(q[:, 1]).clip(0.05, None) * (1 if elbow == "left" else -1)
    return q


@pytest.mark.parametrize("elbow", ["left", "right"])
def test_fk_of_ik_round_trip_recovers_joints_on_1000_random_poses(geometry, elbow):
    rng = np.random.default_rng(1)
    q = _random_reachable_q(rng, geometry, 1000, elbow)
    x, y, tool = forward(geometry, q).T
    q_back = inverse_array(geometry, x, y, tool, elbow)
    assert np.abs(wrap_rad(q_back - q)).max() <= 1e-9


def test_ik_then_fk_returns_the_requested_tool_pose(geometry):
    rng = np.random.default_rng(2)
    q = _random_reachable_q(rng, geometry, 200, "right")
    pose = forward(geometry, q)
    for target in pose:
        back = forward(geometry, inverse(geometry, *target, "right"))
        assert np.abs(back[:2] - target[:2]).max() <= 1e-12
        assert abs(wrap_rad(back[2] - target[2])) <= 1e-12


def test_point_beyond_reach_raises(geometry):
    with pytest.raises(UnreachableError, match="out of reach"):
        inverse(geometry, 0.75, 0.0, 0.0, "left")
    with pytest.raises(UnreachableError):
        solve(geometry, 0.1 + 0.57, 0.0)


def test_point_inside_inner_hole_raises(geometry):
    with pytest.raises(UnreachableError):
        inverse(geometry, geometry.base_x_m + geometry.l3_m + 0.005, 0.0, 0.0, "left")


def test_limit_violation_is_named_with_its_value(geometry):
    found = violations(geometry, np.radians([0.0, 131.5, 0.0]))
    assert found == ["j2 = 131.5 deg outside [-110, 110] deg"]
    assert violations(geometry, np.radians([0.0, 10.0, 0.0]), z_joint_m=0.5) == ["z = 500.0 mm outside [40, 300] mm"]


def test_ik_with_fixed_yaw_reports_limits_but_still_answers(geometry):
    solution = solve(geometry, 0.35, -0.08, 0.0)
    assert not solution.within_limits
    assert any(v.startswith("j2") for v in solution.violations)
    assert np.allclose(forward(geometry, solution.joints_rad)[:2], [0.35, -0.08], atol=1e-12)


def test_free_yaw_choice_finds_a_feasible_yaw_where_fixed_yaw_fails(geometry):
    assert not solve(geometry, 0.35, -0.08, 0.0).within_limits
    chosen = best_tool_yaw(geometry, 0.35, -0.08)
    assert chosen.within_limits
    assert chosen.margin_rad > np.radians(5)


def test_free_yaw_choice_is_the_best_on_a_dense_grid(geometry):
    yaws = np.linspace(-np.pi, np.pi, 7200, endpoint=False)
    best_grid = max(
        np.nanmax(margin_array(geometry, inverse_array(geometry, 0.45, 0.2, yaws, e))) for e in ("left", "right")
    )
    assert best_tool_yaw(geometry, 0.45, 0.2).margin_rad >= best_grid - 1e-4


def test_elbow_naming_follows_the_sign_of_theta2(geometry):
    assert solve(geometry, 0.45, 0.2, 0.0, "left").joints_rad[1] > 0
    assert solve(geometry, 0.45, 0.2, 0.0, "right").joints_rad[1] < 0


def test_grasp_choice_keeps_the_box_yaw_offset_between_pick_and_place(geometry):
    pick_yaw, place_yaw = np.radians(7.0), np.radians(0.0)
    grasp = choose_grasp(geometry, (0.45, 0.2), pick_yaw, (0.55, -0.2), place_yaw)
    offset_pick = wrap_rad(grasp.pick.tool_rad - pick_yaw)
    offset_place = wrap_rad(grasp.place.tool_rad - place_yaw)
    # Same offset, or the same turned by pi (a rectangular box looks the same).
    assert min(abs(wrap_rad(offset_place - offset_pick)), abs(wrap_rad(offset_place - offset_pick - np.pi))) < 1e-9
    assert grasp.pick.within_limits and grasp.place.within_limits


def test_grasp_choice_with_fixed_place_yaw_uses_it(geometry):
    grasp = choose_grasp(geometry, (0.45, 0.2), 0.0, (0.5, -0.14), 0.0, place_tool_rad=np.radians(30))
    assert grasp.place.tool_rad == pytest.approx(np.radians(30), abs=1e-12)


def test_workspace_sampling_gives_46656_poses_and_560_mm_reach(geometry):
    points = sample_workspace(geometry, 36)
    stats = workspace_stats(geometry, points)
    assert stats.samples == 36**3 == 46656
    assert stats.max_reach_m == pytest.approx(0.560, abs=0.5e-3)
    assert stats.max_reach_m <= geometry.max_reach_m + 1e-12
