"""The fast validator: verdicts on an unreachable pallet and on 1000-box pallets, the vectorised
checks equal the per-cell ones, the shift search's necessary conditions hold, the drawn table
equals rich's, and the benchmark runs. Speed itself is measured by tools/bench_validate.py."""

import io
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from hil.cli import validate
from hil.config import load_scenario
from hil.kinematics import forward, margins_over_yaw, yaw_grid
from hil.paths import bundled_scenario
from hil.planning.feasibility import check_cell, check_cells, check_scenario
from hil.planning.pallet import pallet_cells
from hil.planning.reach import PlaceReach, reach_annulus, shrunk_limits
from toolbox import load_tool

MARGIN_RAD = np.radians(5.0)


def _scenario_file(tmp_path, text: str) -> Path:
    path = tmp_path / "case.toml"
    path.write_text(f'extends = "{bundled_scenario("default").as_posix()}"\n{text}')
    return path


UNREACHABLE = "[pallet]\ncentre_x_mm = 2000.0\ncentre_y_mm = 2000.0\n"
PATTERN_10 = "[pallet.pattern]\nrows = 10\ncols = 10\nlayers = 10\n"
FITTING_1000 = (
    "[boxes]\ncount = 1000\nsize_mm = [20.0, 20.0, 5.0]\n[pallet]\nsize_mm = [210.0, 210.0]\n"
    + PATTERN_10
    + "pitch_x_mm = 21.0\npitch_y_mm = 21.0\n"
)


def test_unreachable_pallet_is_infeasible_with_each_cell_beyond_reach(hil, tmp_path):
    result = hil("validate", str(_scenario_file(tmp_path, UNREACHABLE)), json=True)
    assert result.code == 1 and result.data["feasible"] is False
    assert len(result.data["cells"]) == 27
    for cell in result.data["cells"]:
        assert cell["joints_deg"] is None and cell["margin_deg"] is None
        assert any("mm from the J1 axis, beyond the 560 mm reach" in v for v in cell["violations"])


def test_unreachable_pallet_gets_no_suggestion_and_the_reason(hil, tmp_path):
    result = hil("validate", str(_scenario_file(tmp_path, UNREACHABLE)), json=True)
    assert result.data["suggestion"] is None
    out = " ".join(result.out.split())
    assert "no pallet translation within 400 mm makes every cell feasible: no shift within 400 mm puts" in out
    assert "mm from the J1 axis at (100, 0) mm" in out


def test_1000_box_pallet_that_fits_is_feasible_cell_by_cell(hil, tmp_path):
    result = hil("validate", str(_scenario_file(tmp_path, FITTING_1000)), json=True)
    assert result.code == 0 and result.data["feasible"] is True
    cells = result.data["cells"]
    assert [c["index"] for c in cells] == list(range(1, 1001))
    assert {c["layer"] for c in cells} == set(range(1, 11))
    assert all(c["margin_deg"] >= 5.0 and not c["violations"] for c in cells)


def test_1000_box_pattern_wider_than_the_reach_is_infeasible_with_the_reason(hil, tmp_path):
    # Default 50 x 60 mm boxes: the 10 x 10 pattern spans 509 x 609 mm (the pallet size is not checked).
    result = hil("validate", str(_scenario_file(tmp_path, "[boxes]\ncount = 1000\n" + PATTERN_10)), json=True)
    assert result.code == 1 and result.data["feasible"] is False
    cells = result.data["cells"]
    assert len(cells) == 1000 and all("violations" in c for c in cells)
    assert any(c["violations"] for c in cells) and any(not c["violations"] for c in cells)
    assert result.data["suggestion"] is None
    assert "span 716 mm" in " ".join(result.out.split())


@pytest.mark.parametrize(
    "updates",
    [{}, {"pallet.centre_x_mm": 620.0}, {"pallet.yaw_deg": 30.0, "robot.elbow": "left"}, {"pallet.tool_yaw_deg": 30.0}],
    ids=["default", "far-x", "yawed-left-elbow", "fixed-tool-yaw"],
)
def test_vectorised_cell_check_equals_the_per_cell_check(default_scenario, geometry, updates):
    scenario = default_scenario.with_updates(updates)
    cells = pallet_cells(scenario)
    assert check_cells(scenario, geometry, cells) == tuple(check_cell(scenario, geometry, c) for c in cells)


def test_paper_suggestion_is_the_documented_shift():
    report = check_scenario(load_scenario("paper"))
    assert report.suggestion_m == pytest.approx((0.094, -0.031), abs=1e-9)


def test_shift_search_gives_up_with_a_reason_when_the_margin_cannot_be_met(default_scenario):
    report = check_scenario(default_scenario.with_updates({"robot.min_margin_deg": 40.0}))
    assert report.suggestion_m is None
    assert "keep every cell within reach leaves some cell over a joint limit or under the 40.0 deg margin" in (
        report.suggestion_note
    )


def test_reach_annulus_holds_every_pose_within_the_shrunk_limits(geometry):
    annulus = reach_annulus(geometry, MARGIN_RAD)
    lower, upper = shrunk_limits(geometry, MARGIN_RAD)
    q = np.random.default_rng(0).uniform(lower, upper, size=(200_000, 3))
    r_m = annulus.radius_m(forward(geometry, q)[:, :2])
    assert r_m.min() >= annulus.inner_m and r_m.max() <= annulus.outer_m
    assert r_m.min() - annulus.inner_m < 0.002 and annulus.outer_m - r_m.max() < 0.002


def test_reach_annulus_is_none_when_the_margin_leaves_no_range(geometry):
    assert reach_annulus(geometry, np.radians(130.0)) is None


def test_place_reach_agrees_with_the_margins_of_every_tool_yaw(geometry):
    tool_rad = yaw_grid()
    reach = PlaceReach(geometry=geometry, tool_rad=tool_rad, elbow_signs=(1.0, -1.0), margin_rad=MARGIN_RAD)
    rng = np.random.default_rng(1)
    xy_m = np.column_stack([rng.uniform(-0.5, 0.7, 400), rng.uniform(-0.6, 0.6, 400)])
    expected = [margins_over_yaw(geometry, x, y, tool_rad).max() >= MARGIN_RAD for x, y in xy_m]
    assert reach.feasible(xy_m).tolist() == expected
    assert 0 < sum(expected) < len(expected)


def _rows(violation: str, n: int) -> list[dict]:
    row = {"index": 1, "layer": 1, "x_mm": 1.0, "y_mm": -2.0, "z_mm": 3.0, "tool_deg": None, "elbow": None,
           "joints_deg": None, "margin_deg": None, "violations": []}
    return [dict(row, index=i + 1, violations=[violation] if i % 2 else []) for i in range(n)]


@pytest.mark.parametrize("width", [200, 130, 120])
@pytest.mark.parametrize("violation", ["short", "no grasp reaches both the pick (450.0, 200.0) mm and the place " * 2])
def test_drawn_table_is_the_rich_table(width, violation):
    rows = _rows(violation, 5)
    drawn, reference = (Console(file=io.StringIO(), width=width, highlight=False) for _ in range(2))
    table = validate._drawn_table(rows, drawn)
    assert table is not None
    drawn.print(table)
    reference.print(validate._table(rows))
    assert drawn.file.getvalue() == reference.file.getvalue()


def test_drawn_table_leaves_a_too_narrow_console_to_rich():
    assert validate._drawn_table(_rows("short", 3), Console(file=io.StringIO(), width=60)) is None


def _bench():
    return load_tool("bench_validate")


def test_bench_validate_prints_each_case_with_its_ratio_to_the_default(capsys):
    assert _bench().main(["--repeat", "1", "--rows", "2", "--cols", "2", "--layers", "2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "x default" in lines[0]
    rows = {line[:36].strip(): line[36:].split() for line in lines[1:]}
    assert set(rows) == {"default", "unreachable pallet", "8-box pallet", "8-box pattern, default boxes"}
    assert rows["default"][:3:2] == ["27", "1.00"] and rows["default"][3] == "feasible"
    assert rows["unreachable pallet"][3] == "infeasible"
    assert rows["8-box pallet"][0] == "8"
