"""Scenario loading: bundled files load, bad files give one clear line and exit code 2."""

import subprocess
import sys

import pytest

from hil.config import load_scenario
from hil.errors import ConfigError
from hil.paths import robot_urdf, scenarios_dir

BUNDLED = sorted(scenarios_dir().rglob("*.toml"))


@pytest.mark.parametrize("path", BUNDLED, ids=[p.stem for p in BUNDLED])
def test_every_bundled_scenario_loads(path):
    scenario = load_scenario(path)
    assert scenario.name
    assert scenario.robot.urdf.is_file()


def test_extends_merges_tables_and_keeps_base_values():
    smoke, default = load_scenario("smoke"), load_scenario("default")
    assert smoke.boxes.count == 3
    assert smoke.boxes.size_mm == default.boxes.size_mm
    assert smoke.robot.urdf == default.robot.urdf


def test_dotted_overrides_are_validated():
    scenario = load_scenario("default")
    assert scenario.with_updates({"boxes.count": 5}).boxes.count == 5
    with pytest.raises(ConfigError, match="boxes.mass_kg"):
        scenario.with_updates({"boxes.mass_kg": -1.0})
    with pytest.raises(ConfigError, match="boxes.nope: no such scenario key"):
        scenario.with_updates({"boxes.nope": 1})
    with pytest.raises(ConfigError, match="backend.allow_hardware: no such scenario key"):
        scenario.with_updates({"backend.allow_hardware": True})


def _head() -> str:
    return f'name = "bad"\n[robot]\nurdf = "{robot_urdf()}"\n'


MALFORMED = {
    "unknown_top_key": (_head() + 'colour = "red"\n', "colour: unknown key"),
    "unknown_nested_key": (_head() + "[motion]\nspeedy = 1\n", "motion.speedy: unknown key"),
    "wrong_type": (_head() + '[conveyor]\nspeed_mm_s = "fast"\n', "conveyor.speed_mm_s"),
    "negative_length": (_head() + "[boxes]\nsize_mm = [-50.0, 60.0, 10.0]\n",
                        "boxes.size_mm.0: Input should be greater than 0"),
    "missing_section": ('name = "bad"\n[motion]\nblend = true\n', "robot: missing required key"),
    "toml_syntax": (_head() + "[motion\nblend = true\n", "TOML syntax error"),
    "missing_urdf": ('name = "bad"\n[robot]\nurdf = "nowhere/scara.urdf"\n', "robot.urdf: file not found"),
    "out_of_range": (_head() + "[camera]\nfov_deg = 500\n",
                     "camera.fov_deg: Input should be less than or equal to 120"),
    "too_many_boxes": (_head() + "[boxes]\ncount = 40\n", "boxes.count = 40 exceeds the 27 pallet cells"),
    "bad_hsv": (_head() + "[vision.colours.red]\nlow = [200, 0, 0]\nhigh = [10, 255, 255]\n", "vision.colours.red"),
    "bad_enum": (_head() + '[vision]\nmethod = "sift"\n', "vision.method"),
    "fault_two_triggers": (_head() + '[[faults]]\nkind = "conveyor_jam"\nbox = 2\nat_s = 3.0\n',
                           "faults.0: give exactly one trigger"),
    "missing_extends": ('extends = "nope.toml"\n' + _head(), "nope.toml: file not found"),
    "curve_not_ascending": (_head() + "[motors]\npullout_curve = [[100.0, 1.0], [50.0, 0.5]]\n",
                            "motors.pullout_curve"),
    "order_not_a_permutation": (_head() + "[pallet.pattern]\norder = [1, 2, 3, 4, 5, 6, 7, 8, 8]\n",
                                "pallet.pattern.order: must name each of the cells 1..9 once"),
    "hardware_in_file": (_head() + "[backend]\nallow_hardware = true\n",
                         "backend.allow_hardware: not a scenario setting; pass --allow-hardware on the command line"),
    "hardware_after_another_error": (_head() + "[camera]\nfov_deg = 500\n[backend]\nallow_hardware = true\n",
                                     "backend.allow_hardware: not a scenario setting"),
}


@pytest.mark.parametrize("kind", sorted(MALFORMED))
def test_malformed_scenario_exits_2_with_one_line_naming_the_key(kind, tmp_path, hil):
    text, expected = MALFORMED[kind]
    path = tmp_path / f"{kind}.toml"
    path.write_text(text)
    result = hil("validate", str(path))
    assert result.code == 2
    lines = result.err.strip().splitlines()
    assert len(lines) == 1, result.err
    assert lines[0].startswith("hil: error: ")
    assert expected in lines[0]
    assert "Traceback" not in result.err


def test_missing_scenario_file_exits_2_without_traceback(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "hil", "validate", str(tmp_path / "absent.toml")],
        capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 2
    assert result.stderr.strip().endswith("absent.toml: file not found")
    assert "Traceback" not in result.stderr


def test_unknown_flag_exits_2_with_usage(hil):
    result = hil("validate", "default", "--frobnicate")
    assert result.code == 2
    assert "unrecognized arguments: --frobnicate" in result.err


def test_the_placing_order_puts_the_named_cells_first_in_every_layer():
    from hil.planning.pallet import pallet_cells

    scenario = load_scenario("default")
    rows = pallet_cells(scenario)
    ordered = pallet_cells(scenario.with_updates({"pallet.pattern.order": [9, 4, 7, 8, 3, 6, 5, 2, 1]}))
    by_place = {(c.layer, c.row, c.col): c.centre_m for c in rows}
    assert [(c.row, c.col) for c in ordered[:3]] == [(3, 3), (2, 1), (3, 1)]  # cell n: row (n-1)//3+1, col (n-1)%3+1
    assert [c.layer for c in ordered] == [c.layer for c in rows]  # layer by layer, as before
    assert all(c.centre_m == by_place[(c.layer, c.row, c.col)] for c in ordered)  # the same cells, reordered
    assert [c.index for c in ordered] == list(range(1, 28))
