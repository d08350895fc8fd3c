"""`hil calibrate`: measured pairs from CSV, bad input, the rendered-plate run and its JSON."""

import json

import numpy as np
import pytest

from hil.cli import main
from hil.paths import default_scenario
from hil.vision.calibration import Calibration

KNOWN_A = [1.5e-6, -2.0e-6, 3.0e-7, 0.55, 0.01, 300.0]
KNOWN_B = [-4.0e-7, 8.0e-7, 1.0e-6, -0.02, -0.54, 250.0]


def _pairs(count: int = 30) -> list[tuple[float, float, float, float]]:
    rng = np.random.default_rng(3)
    rows = []
    for u, v in rng.uniform([0.0, 0.0], [640.0, 480.0], (count, 2)):
        terms = np.array([u * u, v * v, u * v, u, v, 1.0])
        rows.append((float(u), float(v), float(terms @ KNOWN_A), float(terms @ KNOWN_B)))
    return rows


def _write_csv(path, rows, header="u_px,v_px,x_mm,y_mm"):
    lines = [header] + [
        ",".join(repr(value) if isinstance(value, float) else str(value) for value in row) for row in rows
    ]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _exit_code(argv) -> int:
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def test_points_csv_from_a_known_quadratic_gives_its_exact_coefficients(tmp_path):
    csv_path = _write_csv(tmp_path / "pairs.csv", _pairs())
    json_path = tmp_path / "out.json"
    assert _exit_code(["calibrate", "--points", str(csv_path), "--json", str(json_path)]) == 0
    data = json.loads(json_path.read_text())
    assert data["model"] == "quadratic" and data["test_points"] == 30
    np.testing.assert_allclose(data["A"], KNOWN_A, rtol=1e-9)
    np.testing.assert_allclose(data["B"], KNOWN_B, rtol=1e-9)
    assert data["errors_mm"]["x"]["max"] < 1e-9 and data["errors_mm"]["y"]["max"] < 1e-9
    assert set(data["compare"]["homography"]["errors_mm"]) == {"x", "y"}


def test_save_writes_a_calibration_that_loads(tmp_path):
    csv_path = _write_csv(tmp_path / "pairs.csv", _pairs())
    saved = tmp_path / "cal" / "quadratic.json"
    assert _exit_code(["calibrate", "--points", str(csv_path), "--save", str(saved)]) == 0
    np.testing.assert_allclose(Calibration.load(saved).coefficients, [KNOWN_A, KNOWN_B], rtol=1e-9)


def test_model_flag_reports_the_homography_first(tmp_path):
    csv_path = _write_csv(tmp_path / "pairs.csv", _pairs())
    json_path = tmp_path / "out.json"
    _exit_code(["calibrate", "--points", str(csv_path), "--model", "homography", "--json", str(json_path)])
    data = json.loads(json_path.read_text())
    assert data["model"] == "homography" and len(data["H"]) == 3 and "quadratic" in data["compare"]


@pytest.mark.parametrize(
    ("header", "rows", "message"),
    [
        ("u_px,v_px,x_mm", [r[:3] for r in _pairs()], "missing column y_mm"),
        ("u_px,v_px,x_mm,y_mm", _pairs(5), "at least 6"),
        ("u_px,v_px,x_mm,y_mm", [(u, 2.0 * u + 1.0, x, y) for u, _, x, y in _pairs(10)], "degenerate"),
        ("u_px,v_px,x_mm,y_mm", _pairs(7)[:3] + [(1.0, "abc", 2.0, 3.0)] + _pairs(7)[3:], "line 5: v_px: not a number"),
    ],
    ids=["missing-column", "too-few-pairs", "collinear", "non-numeric"],
)
def test_bad_csv_exits_2_with_a_one_line_message(tmp_path, capsys, header, rows, message):
    csv_path = _write_csv(tmp_path / "bad.csv", rows, header=header)
    assert _exit_code(["calibrate", "--points", str(csv_path)]) == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert str(csv_path) in error and message in error


def test_missing_csv_file_exits_2(tmp_path, capsys):
    assert _exit_code(["calibrate", "--points", str(tmp_path / "nope.csv")]) == 2
    assert "file not found" in capsys.readouterr().err


def test_calibrate_default_scenario_meets_the_goal_in_json(tmp_path):
    json_path = tmp_path / "calibration.json"
    assert _exit_code(["calibrate", "default", "--json", str(json_path)]) == 0
    data = json.loads(json_path.read_text())
    assert data["model"] == "quadratic" and len(data["A"]) == 6 and len(data["B"]) == 6
    assert data["test_points"] >= 100 and data["goal_met"] is True
    for axis in ("x", "y"):
        assert data["errors_mm"][axis]["mean"] <= 0.25 and data["errors_mm"][axis]["max"] <= 1.0
        assert set(data["compare"]["homography"]["errors_mm"][axis]) == {"mean", "max", "std"}


def test_a_missed_goal_exits_1(tmp_path):
    strict = tmp_path / "strict.toml"
    base = default_scenario().as_posix()
    strict.write_text(f'extends = "{base}"\nname = "strict"\n[vision.calibration]\ngoal_max_mm = 0.001\n',
                      encoding="utf-8")
    noisy = [(u, v, x + 0.01 * (i % 3), y) for i, (u, v, x, y) in enumerate(_pairs())]
    csv_path = _write_csv(tmp_path / "noisy.csv", noisy)
    assert _exit_code(["calibrate", str(strict), "--points", str(csv_path)]) == 1
