"""`hil stack`: exit codes, the JSON shape, and the default pattern's verdict."""

import pytest

from hil.paths import bundled_scenario


def test_the_default_stack_is_stable_with_27_boxes_and_negligible_drift(hil):
    result = hil("stack", "scenarios/default.toml", json=True)
    assert result.code == 0, result.err
    assert result.data["boxes"] == 27
    assert result.data["stable"] is True
    assert result.data["max_drift_mm"] < 0.01
    assert "stable" in result.out


def test_the_json_has_the_documented_keys(hil):
    result = hil("stack", "smoke", "--settle-s", "1", json=True)
    assert result.code == 0, result.err
    assert {"boxes", "stable", "max_position_error_mm", "max_yaw_error_deg", "max_tilt_deg", "max_drift_mm",
            "boxes_detail"} <= result.data.keys()
    row = result.data["boxes_detail"][0]
    assert {"index", "layer", "row", "col", "position_error_mm", "yaw_error_deg", "tilt_deg", "drift_mm"} <= row.keys()
    assert len(row["position_error_mm"]) == 3
    assert result.data["settle_s"] == 1.0


def test_placement_jitter_beyond_the_position_tolerance_is_unstable_exit_1(hil, tmp_path):
    scenario = tmp_path / "sloppy.toml"
    scenario.write_text(f'extends = "{bundled_scenario("smoke")}"\nname = "sloppy"\n'
                        '[stack]\nplacement_jitter_mm = 8.0\n')
    result = hil("stack", str(scenario), "--settle-s", "1", json=True)
    assert result.code == 1
    assert result.data["stable"] is False
    assert result.data["max_position_error_mm"] > 2.0
    assert "unstable" in result.out


@pytest.mark.parametrize("value", ["0", "-1", "nan", "1e9"])
def test_a_bad_settle_time_is_a_one_line_error_exit_2(hil, value):
    result = hil("stack", "smoke", "--settle-s", value)
    assert result.code == 2
    assert "--settle-s" in result.err and len(result.err.strip().splitlines()) == 1


def test_a_missing_scenario_is_a_one_line_error_exit_2(hil, tmp_path):
    result = hil("stack", str(tmp_path / "nope.toml"))
    assert result.code == 2
    assert "nope.toml" in result.err and "Traceback" not in result.err
