"""`hil validate` with conveyor tracking: the bundled scenario passes with its window figures, belt speeds
pass or fail with a suggestion that passes, a window out of reach and a too-short window fail naming the key,
and the follow's joint speeds are the Jacobian's."""

import re
from pathlib import Path

import numpy as np
import pytest

from hil.config import load_scenario
from hil.kinematics import joint_velocity
from hil.paths import bundled_scenario
from hil.planning.follow import FOLLOW_SHARE, follow_joint_speed
from hil.planning.tracking_window import check_tracking

TRACKING_KEYS = {"feasible", "window_x_mm", "window_mm", "speed_mm_s", "follow_s", "sync_s", "travel_mm",
                 "follow_share", "follow_share_limit", "follow_share_of", "margin_deg", "tool_deg", "elbow", "box_y_mm",
                 "box_yaw_deg", "violations", "suggestion"}


def _tracking_file(tmp_path, text: str, name: str = "case") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(f'extends = "{bundled_scenario("tracking").as_posix()}"\n{text}')
    return path


def _speed(speed_mm_s: float) -> str:
    return f"[conveyor]\nspeed_mm_s = {speed_mm_s}\n"


def _window(window_mm: float) -> str:
    return f"[conveyor.tracking]\nwindow_mm = {window_mm}\n"


def _suggested(result, pattern: str) -> float:
    found = re.search(pattern, result.data["tracking"]["suggestion"])
    assert found, result.data["tracking"]["suggestion"]
    return float(found.group(1))


def test_bundled_tracking_scenario_validates_with_its_window_figures(hil):
    result = hil("validate", "tracking", json=True)
    assert result.code == 0 and result.data["feasible"] is True
    tracking = result.data["tracking"]
    assert set(tracking) == TRACKING_KEYS
    assert tracking["feasible"] is True and tracking["violations"] == [] and tracking["suggestion"] is None
    assert tracking["window_x_mm"] == [540.0, 400.0] and tracking["window_mm"] == 140.0
    assert 0.0 < tracking["travel_mm"] <= tracking["window_mm"]
    assert tracking["travel_mm"] == pytest.approx(150.0 * (tracking["sync_s"] + tracking["follow_s"]), abs=0.2)
    assert 0.0 < tracking["follow_share"] <= FOLLOW_SHARE
    assert tracking["margin_deg"] >= 5.0 and tracking["elbow"] in ("left", "right")
    out = " ".join(result.out.split())
    assert "tracking window: x = 540..400 mm (140.0 mm) at 150 mm/s" in out
    assert "feasible: all 27 cells reachable with the required margin and every box followed" in out


def test_end_stop_scenario_has_no_tracking_result(hil):
    result = hil("validate", "default", json=True)
    assert result.code == 0 and result.data["tracking"] is None
    assert "tracking window" not in result.out


# Computed with the check itself: the worst box needs j2 at 32.7 % of its speed limit at 150 mm/s, so 229 mm/s
# is the fastest belt within the 50 % share (and within the 120 mm window), and 300 mm/s needs 65.4 %.
@pytest.mark.parametrize("speed_mm_s, feasible", [(100.0, True), (150.0, True), (200.0, True), (300.0, False)])
def test_belt_speed_validates_or_fails_with_a_speed_that_passes(hil, tmp_path, speed_mm_s, feasible):
    result = hil("validate", str(_tracking_file(tmp_path, _speed(speed_mm_s))), json=True)
    assert result.data["tracking"]["feasible"] is feasible
    assert result.code == (0 if feasible else 1)
    if feasible:
        return
    out = " ".join(result.out.split())
    assert f"infeasible: conveyor.speed_mm_s: following the belt at {speed_mm_s:g} mm/s needs j2 speed at" in out
    limit = _suggested(result, r"lower conveyor\.speed_mm_s to <= (\d+)")
    assert f"suggestion: lower conveyor.speed_mm_s to <= {limit:g}" in out
    assert hil("validate", str(_tracking_file(tmp_path, _speed(limit), "slower"))).code == 0
    assert hil("validate", str(_tracking_file(tmp_path, _speed(limit + 1), "faster"))).code == 1


def test_follow_share_grows_in_proportion_to_the_belt_speed():
    scenario = load_scenario("tracking")
    slow, fast = (check_tracking(scenario.with_updates({"conveyor.speed_mm_s": v})) for v in (100.0, 200.0))
    assert slow.follow is not None and fast.follow is not None
    assert fast.follow.share == pytest.approx(2.0 * slow.follow.share, rel=1e-9)


def test_follow_joint_speeds_are_the_jacobian_solution(geometry):
    q = np.random.default_rng(2).uniform(-2.0, 2.0, size=(500, 3))
    expected = joint_velocity(geometry, q, np.array([-0.15, 0.0, 0.0]))
    np.testing.assert_allclose(follow_joint_speed(geometry, q, 0.15), expected, rtol=1e-9, atol=1e-9)


def test_follow_joint_speeds_are_infinite_at_a_singularity(geometry):
    assert np.isinf(follow_joint_speed(geometry, np.array([0.3, 0.0, -0.3]), 0.15)).all()


def test_window_beyond_reach_fails_naming_pick_x_and_the_suggested_pick_x_passes(hil, tmp_path):
    feeder = "[conveyor.feeder]\nspawn_distance_mm = 360.0\n"  # upstream of the trigger wherever the window is
    far = "[conveyor]\npick_x_mm = 560.0\n[conveyor.tracking]\ntrigger_x_mm = 760.0\n" + feeder
    result = hil("validate", str(_tracking_file(tmp_path, far)), json=True)
    assert result.code == 1 and result.data["feasible"] is False
    # The cells are checked at the window's end, which is in reach: only the window fails.
    assert all(not c["violations"] for c in result.data["cells"])
    out = " ".join(result.out.split())
    assert ("infeasible: conveyor.pick_x_mm: the tracking window x = 700..560 mm puts the box centre at its start "
            "(700.0, 203.0) mm 633 mm from the J1 axis, beyond the 560 mm reach") in out
    pick_x = _suggested(result, r"move conveyor\.pick_x_mm to (-?\d+)")
    assert pick_x < 560.0
    moved = f"[conveyor]\npick_x_mm = {pick_x}\n[conveyor.tracking]\ntrigger_x_mm = 760.0\n" + feeder
    assert hil("validate", str(_tracking_file(tmp_path, moved, "moved"))).code == 0


def test_too_short_window_fails_and_the_suggested_length_passes(hil, tmp_path):
    result = hil("validate", str(_tracking_file(tmp_path, _window(40.0))), json=True)
    assert result.code == 1
    tracking = result.data["tracking"]
    assert tracking["travel_mm"] > 40.0
    out = " ".join(result.out.split())
    assert f"infeasible: conveyor.tracking.window_mm: the box travels {tracking['travel_mm']:.1f} mm" in out
    length = _suggested(result, r"lengthen conveyor\.tracking\.window_mm to >= (\d+)")
    assert length >= tracking["travel_mm"]
    assert hil("validate", str(_tracking_file(tmp_path, _window(length), "longer"))).code == 0
    assert hil("validate", str(_tracking_file(tmp_path, _window(length - 1), "shorter"))).code == 1


def test_too_short_window_also_suggests_a_belt_speed_that_passes(hil, tmp_path):
    result = hil("validate", str(_tracking_file(tmp_path, _window(40.0))), json=True)
    speed = _suggested(result, r"lower conveyor\.speed_mm_s to <= (\d+)")
    slower = _window(40.0).replace("[conveyor.tracking]", f"[conveyor]\nspeed_mm_s = {speed}\n[conveyor.tracking]")
    assert hil("validate", str(_tracking_file(tmp_path, slower, "slower"))).code == 0


def test_lateral_jitter_is_part_of_the_reach_check():
    # On the belt's centre line at y = 300 mm the window start is 546 mm from the J1 axis; 50 mm further out, 562.
    scenario = load_scenario("tracking").with_updates({"conveyor.pick_y_mm": 300.0})
    assert check_tracking(scenario.with_updates({"conveyor.feeder.lateral_jitter_mm": 0.0}), suggest=False).feasible
    wide = check_tracking(scenario.with_updates({"conveyor.feeder.lateral_jitter_mm": 50.0}), suggest=False)
    assert wide.violations == ("conveyor.pick_x_mm: the tracking window x = 540..400 mm puts the box centre at its "
                               "start (540.0, 350.0) mm 562 mm from the J1 axis, beyond the 560 mm reach",)


def test_margin_no_pick_configuration_keeps_over_the_window_fails_with_the_reason():
    check = check_tracking(load_scenario("tracking").with_updates({"robot.min_margin_deg": 30.0}))
    assert len(check.violations) == 1
    assert check.violations[0].startswith(
        "conveyor.pick_x_mm: in the tracking window x = 540..400 mm no pick tool yaw and elbow keeps every joint "
        "30.0 deg inside its limits at every point")
    assert check.suggestion.startswith("no conveyor.pick_x_mm within 400 mm of 400 passes")


def test_a_cell_no_grasp_places_is_blamed_on_the_pallet_not_the_window(hil, tmp_path):
    # With the place tool yaw fixed at 90 deg, the cells at x = 621 mm (the first placed among them, at (621, 51))
    # are out of reach whatever the pick.
    result = hil("validate", str(_tracking_file(tmp_path, "[pallet]\ntool_yaw_deg = 90.0\n")), json=True)
    assert result.code == 1
    unreachable = [(c["index"], c["x_mm"]) for c in result.data["cells"] if c["violations"]]
    assert (1, 621.0) in unreachable and {x for _, x in unreachable} == {621.0}
    assert result.data["tracking"]["violations"][0].startswith("pallet: no grasp places cell 1 with the 5.0 deg")
    assert result.data["tracking"]["suggestion"] == "make the pallet cells feasible first (the cell check above)"
