"""`hil validate`, `ik`, `fk` and `workspace` through the command line, with their JSON."""

import pytest


def test_validate_default_is_feasible_with_five_degree_margin(hil):
    result = hil("validate", "default", json=True)
    assert result.code == 0
    assert result.data["feasible"] is True
    assert len(result.data["cells"]) == 27
    assert min(c["margin_deg"] for c in result.data["cells"]) >= 5.0
    first = result.data["cells"][0]
    assert set(first) >= {"index", "layer", "x_mm", "y_mm", "z_mm", "tool_deg", "elbow", "joints_deg", "margin_deg",
                          "violations"}
    assert [c["index"] for c in result.data["cells"]] == list(range(1, 28))
    assert result.data["suggestion"] is None


def test_validate_paper_names_the_cells_over_a_joint_limit_and_suggests_a_shift(hil, tmp_path):
    result = hil("validate", "paper", json=True)
    assert result.code == 1
    assert result.data["feasible"] is False
    broken = [c for c in result.data["cells"] if any("outside" in v for v in c["violations"])]
    assert broken and all(any(v.startswith("place: j") for v in c["violations"]) for c in broken)
    assert f"cells {broken[0]['index']}," in result.out.replace("\n", "")
    suggestion = result.data["suggestion"]
    assert suggestion is not None and abs(suggestion["dx_mm"]) + abs(suggestion["dy_mm"]) > 0
    shifted = tmp_path / "shifted.toml"
    from hil.paths import bundled_scenario

    shifted.write_text(
        f'extends = "{bundled_scenario("paper")}"\n[pallet]\n'
        f'centre_x_mm = {400 + suggestion["dx_mm"]}\ncentre_y_mm = {-140 + suggestion["dy_mm"]}\n'
    )
    assert hil("validate", str(shifted)).code == 0


def test_ik_json_matches_the_documented_shape(hil):
    result = hil("ik", "450", "200", json=True)
    assert result.code == 0
    assert set(result.data) == {"joints_deg", "x_mm", "y_mm", "tool_deg", "elbow", "within_limits", "violations"}
    assert result.data["within_limits"] is True


def test_ik_over_a_limit_exits_1_and_still_writes_the_angles(hil):
    result = hil("ik", "350", "-80", "--tool-deg", "0", "--elbow", "left", json=True)
    assert result.code == 1
    assert result.data["within_limits"] is False
    assert result.data["joints_deg"][1] == pytest.approx(131.503, abs=1e-3)
    assert result.data["violations"] == ["j2 = 131.5 deg outside [-110, 110] deg"]


def test_ik_out_of_reach_exits_1_with_a_clear_message(hil):
    result = hil("ik", "900", "0")
    assert result.code == 1
    assert "out of reach" in result.out


def test_fk_of_ik_answer_returns_the_point(hil):
    ik = hil("ik", "500", "-140", "--tool-deg", "15", json=True).data
    fk = hil("fk", *[str(v) for v in ik["joints_deg"]], "--z-mm", "120", json=True)
    assert fk.code == 0
    assert fk.data["x_mm"] == pytest.approx(500, abs=1e-4)
    assert fk.data["y_mm"] == pytest.approx(-140, abs=1e-4)
    assert fk.data["tool_deg"] == pytest.approx(15, abs=1e-4)


def test_fk_outside_the_z_stroke_exits_1(hil):
    result = hil("fk", "0", "10", "0", "--z-mm", "400", json=True)
    assert result.code == 1
    assert result.data["violations"] == ["z = 400.0 mm outside [40, 300] mm"]


def test_workspace_reports_560_mm_and_writes_a_png(hil, tmp_path):
    png = tmp_path / "ws.png"
    result = hil("workspace", "--png", str(png), json=True)
    assert result.code == 0
    assert result.data["samples"] == 46656
    assert result.data["max_reach_mm"] == pytest.approx(560.0, abs=0.5)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_workspace_rejects_absurd_sample_counts(hil):
    assert hil("workspace", "--samples", "1").code == 2
