"""`hil plan` through the command line: the documented JSON, the goals on the default cell, exit codes."""

import json

import pytest

from hil.cli import main
from hil.paths import bundled_scenario

PAPER_CYCLE_TIME_S = 2.8


@pytest.fixture(scope="module")
def default_runs(tmp_path_factory):
    """`hil plan default` with and without blending (run once: the torque check takes a second)."""
    out = {}
    for flag in ((), ("--no-blend",)):
        path = tmp_path_factory.mktemp("plan") / "plan.json"
        code = main(["plan", "default", *flag, "--json", str(path)])
        out[bool(flag)] = (code, json.loads(path.read_text()))
    return out


def test_plan_json_has_the_documented_shape(default_runs):
    code, data = default_runs[False]
    assert code == 0
    assert set(data) >= {"boxes", "blend", "cycle_time_s", "lower_bound_s", "limits_ok", "torque_ok", "phases"}
    assert data["boxes"] == 27 and data["blend"] is True
    assert set(data["cycle_time_s"]) == {"mean", "min", "max"}
    phase = data["phases"][0]
    assert set(phase) == {"box", "name", "duration_s", "peak_speed_deg_s", "torque_ratio_max"}
    assert (phase["box"], phase["name"]) == (1, "home_to_approach")
    assert len(phase["peak_speed_deg_s"]) == 4
    assert len(data["phases"]) == 1 + 27 * 8


def test_default_plan_meets_the_goals(default_runs):
    _, data = default_runs[False]
    assert data["limits_ok"] is True and data["torque_ok"] is True
    assert data["cycle_time_s"]["mean"] <= PAPER_CYCLE_TIME_S
    assert data["cycle_time_s"]["mean"] / data["lower_bound_s"] <= 1.25
    assert max(p["torque_ratio_max"] for p in data["phases"]) <= 1.0


def test_no_blend_is_measurably_slower(default_runs):
    code, data = default_runs[True]
    assert code == 0 and data["blend"] is False
    assert data["cycle_time_s"]["mean"] > default_runs[False][1]["cycle_time_s"]["mean"] + 0.2


def test_vertical_phase_peak_speed_is_z_only_in_mm_per_second(default_runs, default_scenario):
    _, data = default_runs[False]
    lift = next(p for p in data["phases"] if p["name"] == "lift_pick")
    z_limit_mm_s = default_scenario.motors.z.max_speed_deg_s / 360.0 * default_scenario.motors.z.screw_lead_mm
    assert 0.0 < lift["peak_speed_deg_s"][0] <= z_limit_mm_s + 1e-6
    assert lift["peak_speed_deg_s"][1:] == [0.0, 0.0, 0.0]


def test_plan_prints_every_box_and_the_cycle_time(hil):
    result = hil("plan", "smoke")
    assert result.code == 0
    assert "cycle time per box: mean" in result.out and "lower bound" in result.out
    assert "torque ok" in result.out


def test_absurd_accelerations_exit_1_with_a_lost_step_risk(hil, tmp_path):
    scenario = tmp_path / "hasty.toml"
    scenario.write_text(
        'extends = "' + str(bundled_scenario("smoke")) + '"\n[motion]\n'
        "joint_max_accel_deg_s2 = [5000.0, 5000.0, 3000.0]\njoint_max_jerk_deg_s3 = [200000.0, 200000.0, 60000.0]\n"
    )
    result = hil("plan", str(scenario), json=True)
    assert result.code == 1
    assert result.data["torque_ok"] is False and result.data["limits_ok"] is True
    assert "lost-step risk" in result.out and "box 1, transfer: j" in result.out.replace("\n", " ")


def test_a_joint_limit_violation_exits_1_naming_box_phase_and_joint(hil, tmp_path):
    scenario = tmp_path / "tall.toml"
    scenario.write_text('extends = "' + str(bundled_scenario("smoke")) + '"\n'
                        '[pallet]\ntop_z_mm = 285.0\n[robot]\nhome_joints_deg = [0.0, 90.0, 0.0]\n')
    result = hil("plan", str(scenario), "--no-blend", json=True)
    assert result.code == 1
    assert result.data["limits_ok"] is False
    assert result.data["error"].startswith("box 1, transfer: z [")


def test_bad_scenario_exits_2_with_one_line(hil, tmp_path):
    scenario = tmp_path / "bad.toml"
    scenario.write_text('extends = "' + str(bundled_scenario("smoke")) + '"\n[motors.z]\nmax_speed_deg_s = 9000.0\n')
    result = hil("plan", str(scenario))
    assert result.code == 2
    assert "motors" in result.err and "pull-out curve" in result.err and len(result.err.strip().splitlines()) == 1

