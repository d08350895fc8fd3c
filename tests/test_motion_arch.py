"""Arch motion: the obstacle geometry against shapely, the clearance rule on made-up moves, and the default
plan's legs re-checked on a finer grid with an independent (shapely) implementation of the rule."""

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.kinematics import forward
from hil.planning.grasp import PickPose
from hil.planning.limits import axis_limits
from hil.planning.obstacles import (
    ArchRule,
    Block,
    Part,
    PartPath,
    belt_clear_upstream_m,
    disc_gap_m,
    quad_gap_m,
    rectangles,
)
from hil.planning.plan import MotionPlanner, nominal_pick, plan_scenario
from hil.planning.timing import summarize

MARGIN_M = 0.005
TOL_M = 0.0005
BOX_HALF_M = (0.025, 0.03)
FINE_DT_S = 2e-4


@pytest.fixture(scope="module")
def arch_plan(default_scenario):
    return plan_scenario(default_scenario)


# ------------------------------------------------------------------ geometry


finite = st.floats(-0.3, 0.3)
half = st.floats(0.001, 0.1)
yaw = st.floats(-np.pi, np.pi)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(finite, finite, half, half, yaw, finite, finite, half, half, yaw)
def test_rectangle_gap_matches_shapely(x1, y1, a1, b1, t1, x2, y2, a2, b2, t2):
    p, q = rectangles((x1, y1), (a1, b1), t1), rectangles((x2, y2), (a2, b2), t2)
    expected = shapely.Polygon(p).distance(shapely.Polygon(q))
    assert float(quad_gap_m(p, q)) == pytest.approx(expected, abs=1e-9)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(finite, finite, half, finite, finite, half, half, yaw)
def test_disc_gap_matches_shapely(x1, y1, r, x2, y2, a2, b2, t2):
    q = rectangles((x2, y2), (a2, b2), t2)
    expected = max(shapely.Point(x1, y1).distance(shapely.Polygon(q)) - r, 0.0)
    assert float(disc_gap_m(np.array([x1, y1]), r, q)) == pytest.approx(expected, abs=1e-9)


# ------------------------------------------------------------------ the rule on made-up moves


def _path(xy, bottom):
    """A made-up path; its samples stand alone (no motion in between is assumed)."""
    xy = np.asarray(xy, dtype=float)
    n = len(xy)
    return PartPath(xy_m=xy, yaw_rad=np.zeros(n), bottom_z_m=np.asarray(bottom, dtype=float),
                    from_start_m=np.hypot(*(xy - xy[0]).T), from_end_m=np.hypot(*(xy - xy[-1]).T),
                    step_m=np.zeros(n), step_z_m=np.zeros(n))


def _rule(blocks, start_xy, end_xy, start_bottom, end_bottom):
    part = Part(drop_m=0.01, half_size_m=BOX_HALF_M)
    return ArchRule(part, blocks, ends_xy_yaw=[(*start_xy, 0.0), (*end_xy, 0.0)],
                    ends_bottom_z_m=[start_bottom, end_bottom], margin_m=MARGIN_M, column_tol_m=TOL_M)


SURFACE = Block("surface", rectangles((0.0, 0.0), (0.5, 0.5), 0.0), 0.0)
# A wall touching the box's -x side, 12 mm tall (like the end stop).
WALL = Block("wall", rectangles((-0.035, 0.0), (0.01, 0.2), 0.0), 0.012)


def test_leaving_a_support_sideways_before_the_margin_above_it_clashes():
    rule = _rule([SURFACE], (0.0, 0.0), (0.3, 0.0), 0.0, 0.0)
    low_and_sideways = _path([(0.0, 0.0), (0.002, 0.0), (0.3, 0.0)], [0.0, 0.001, 0.02])
    assert rule.first_clash(low_and_sideways).block == "surface"
    straight_up_then_over = _path([(0.0, 0.0), (0.0003, 0.0), (0.002, 0.0), (0.3, 0.0)], [0.0, 0.004, 0.005, 0.02])
    assert rule.first_clash(straight_up_then_over) is None


def test_moving_away_from_a_touching_wall_is_allowed_but_not_into_it_or_along_it():
    rule = _rule([SURFACE, WALL], (0.0, 0.0), (0.3, 0.3), 0.0, 0.02)
    away = _path([(0.0, 0.0), (0.0004, 0.0), (0.003, 0.0), (0.3, 0.3)], [0.0, 0.005, 0.006, 0.02])
    assert rule.first_clash(away) is None
    into = _path([(0.0, 0.0), (-0.002, 0.0), (0.3, 0.3)], [0.0, 0.006, 0.02])
    assert rule.first_clash(into).block == "wall"
    along = _path([(0.0, 0.0), (0.0, 0.002), (0.3, 0.3)], [0.0, 0.006, 0.02])
    assert rule.first_clash(along).block == "wall"
    above = _path([(0.0, 0.0), (0.0, 0.0003), (0.0, 0.002), (0.3, 0.3)], [0.0, 0.016, 0.017, 0.02])
    assert rule.first_clash(above) is None


def test_a_neighbour_closer_than_the_margin_at_rest_keeps_that_gap_less_the_column_tolerance():
    neighbour = Block("neighbour", rectangles((0.0, -0.061), BOX_HALF_M, 0.0), 0.01)
    rule = _rule([neighbour], (0.3, 0.3), (0.0, 0.0), 0.02, 0.0)
    from_the_open_side = _path([(0.3, 0.3), (0.0, 0.004), (0.0, 0.0)], [0.02, 0.006, 0.0])
    assert rule.first_clash(from_the_open_side) is None
    over_the_neighbour = _path([(0.3, 0.3), (0.0, -0.03), (0.0, 0.0)], [0.02, 0.012, 0.0])
    assert rule.first_clash(over_the_neighbour).block == "neighbour"


def test_belt_clear_length_stops_at_the_nearest_box_upstream_or_the_frame_edge():
    assert belt_clear_upstream_m(0.45, [0.6, 0.75, 0.3], 0.62, 0.05) == pytest.approx(0.6 - 0.025 - 0.475)
    assert belt_clear_upstream_m(0.45, [], 0.62, 0.05) == pytest.approx(0.62 - 0.05 - 0.475)
    assert belt_clear_upstream_m(0.45, [0.49], 0.62, 0.05) == 0.0


# ------------------------------------------------------------------ the default plan


def test_default_plan_meets_the_cycle_goal(arch_plan, default_scenario):
    summary = summarize(arch_plan, axis_limits(default_scenario))
    assert summary.mean_s <= 1.65
    assert summary.efficiency_ratio <= 1.10


def test_arch_legs_overlap_z_with_the_arm_move(arch_plan, default_scenario):
    no_arch = plan_scenario(default_scenario, arch=False)
    for box, before in zip(arch_plan.boxes, no_arch.boxes):
        assert box.phase("lift_pick").duration_s < before.phase("lift_pick").duration_s
        transfer = box.phase("transfer")
        assert abs(transfer.start.qd[0]) > 0.01 and abs(transfer.end.qd[0]) > 0.01  # Z moves at both ends
    assert arch_plan.cycle_times_s.mean() < no_arch.cycle_times_s.mean() - 0.15


def _leg_samples(phases, dt_s):
    t0, times, states = 0.0, [], []
    for phase in phases:
        t = np.append(np.arange(0.0, phase.duration_s, dt_s), phase.duration_s)
        times.append(t + t0)
        states.append(phase.at_time(t)[0])
        t0 += phase.duration_s
    return np.concatenate(times), np.concatenate(states)


def _shapely_violations(q, geometry, planner, blocks, carrying, yaw0, tool_z0):
    """The rule re-implemented with shapely polygons: returns the names of the blocks it finds broken."""
    tool = forward(geometry, q[:, 1:])
    drop = planner.obstacles.box_height_m if carrying else 0.0
    bottom = q[:, 0] - tool_z0 - drop
    # A gap only decides the verdict at the two ends (rest, support) and where the part is low over a block,
    # so the (64-segment) cup discs and the distances are built for those samples alone.
    ends = np.isin(np.arange(len(q)), (0, len(q) - 1))
    near = ends | (bottom < max(block.top_z_m for block in blocks) + MARGIN_M - 1e-9)
    parts = np.full(len(q), None, dtype=object)
    if carrying:
        parts[near] = shapely.polygons(rectangles(tool[near, :2], BOX_HALF_M, yaw0 + tool[near, 2] - tool[0, 2]))
        reach = float(np.hypot(*BOX_HALF_M))
    else:
        parts[near] = shapely.buffer(shapely.points(tool[near, :2]), planner.obstacles.cup_radius_m, quad_segs=64)
        reach = planner.obstacles.cup_radius_m
    drift = np.minimum(*(np.hypot(*(tool[:, :2] - tool[i, :2]).T) + np.abs(tool[:, 2] - tool[i, 2]) * reach
                         for i in (0, -1)))
    broken = set()
    for block in blocks:
        poly = shapely.Polygon(block.corners_m)
        low = bottom < block.top_z_m + MARGIN_M - 1e-9
        asked = ends | low
        gaps = np.full(len(q), np.inf)
        gaps[asked] = shapely.distance(poly, parts[asked])
        rest = min(gaps[0], gaps[-1])
        support = any(gaps[i] < 1e-9 and bottom[i] >= block.top_z_m - 1e-9 for i in (0, -1))
        if support:
            bad = low & (drift > TOL_M + 1e-6) & (gaps < MARGIN_M - 1e-6)
        else:
            need = MARGIN_M if rest >= MARGIN_M else max(rest - TOL_M, 0.0)
            touching = (gaps < 1e-9) & (bottom < block.top_z_m - 1e-9) & (drift > TOL_M + 1e-6)
            bad = low & ((gaps < need - 1e-6) | touching)
        if bad.any():
            broken.add(block.name)
    return broken


def test_every_arch_leg_keeps_the_rule_on_a_finer_grid(arch_plan, default_scenario, geometry):
    planner = MotionPlanner(default_scenario)
    blocks = planner.blocks
    tool_z0 = geometry.z_joint_for_tool_height(0.0)
    pick = nominal_pick(default_scenario)
    for index, box in enumerate(arch_plan.boxes):
        placed = blocks.placed(planner.cells[: box.box - 1], blocks.box_half_size_m)
        fixed = [blocks.belt, blocks.stop, blocks.pallet]
        waiting = blocks.waiting_boxes(pick.x_m, pick.belt_clear_m)
        _, q = _leg_samples([box.phase(n) for n in ("lift_pick", "transfer", "descend_place")], FINE_DT_S)
        carry_blocks = fixed + placed + ([waiting] if waiting else [])
        assert not _shapely_violations(q, geometry, planner, carry_blocks, True, 0.0, tool_z0), box.box
        if index + 1 < len(arch_plan.boxes):
            nxt = arch_plan.boxes[index + 1]
            _, q = _leg_samples([box.phase("lift_place"), box.phase("return"), nxt.phase("descend_pick")], FINE_DT_S)
            back_blocks = (fixed + blocks.placed(planner.cells[: box.box], blocks.box_half_size_m)
                           + [blocks.box_at_pick(pick.x_m, pick.y_m, 0.0)] + ([waiting] if waiting else []))
            assert not _shapely_violations(q, geometry, planner, back_blocks, False, 0.0, tool_z0), box.box


def test_a_box_waiting_right_behind_the_pick_delays_the_move(default_scenario):
    planner = MotionPlanner(default_scenario)
    nominal = nominal_pick(default_scenario)
    state = planner.home_state()
    clear = planner.plan_box(1, state, nominal)
    crowded = planner.plan_box(1, state, PickPose(nominal.x_m, nominal.y_m, 0.0, belt_clear_m=0.0))
    assert crowded.phase("lift_pick").duration_s > clear.phase("lift_pick").duration_s + 0.03


def test_the_pallet_wide_configuration_choice_is_no_slower_than_box_by_box(default_scenario, arch_plan):
    box_by_box = plan_scenario(default_scenario.with_updates({"motion.global_choice": False}))
    assert arch_plan.cycle_times_s.sum() <= box_by_box.cycle_times_s.sum() + 1e-9
