"""`hil run` end to end: the simulated cell, its report, its recording, interruption and repeatability."""

import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from hil.paths import bundled_scenario
from hil.recording import joint_series_path, summarize_recording
from hil.sim.stack import SETTLE_MIN_S
from toolbox import rrd_verify, sigint_at_default

VISION_MEAN_MM, VISION_MAX_MM = 0.25, 1.0
PAPER_CYCLE_S = 2.8


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """One recorded smoke run shared by the tests that only read its results."""
    from hil.cli import main

    out = tmp_path_factory.mktemp("smoke")
    code = main(["run", "smoke", "--json", str(out / "r.json"), "--save", str(out / "r.rrd")])
    import json

    return code, json.loads((out / "r.json").read_text()), out / "r.rrd"


def _vision_within_goal(data):
    for axis in ("x", "y"):
        assert data["vision_error_mm"][axis]["mean"] <= VISION_MEAN_MM
        assert data["vision_error_mm"][axis]["max"] <= VISION_MAX_MM


def test_smoke_run_places_three_boxes_on_a_valid_stack(smoke_run):
    code, data, _ = smoke_run
    assert code == 0
    assert data["boxes_requested"] == data["boxes_placed"] == 3
    assert data["stack_valid"] is True
    assert data["faults"] == []
    assert data["placement_error_mm"]["max"] <= 2.0
    _vision_within_goal(data)


def test_report_json_has_the_documented_keys(smoke_run):
    _, data, _ = smoke_run
    assert set(data) >= {"scenario", "seed", "backend", "boxes_requested", "boxes_placed", "stack_valid",
                         "cycle_time_s", "vision_error_mm", "placement_error_mm", "max_tilt_deg", "faults",
                         "sim_time_s", "wall_time_s", "recording"}
    assert set(data["cycle_time_s"]) == {"mean", "max"}
    assert set(data["vision_error_mm"]["x"]) == {"mean", "max", "std"}


def test_recording_holds_the_cell_the_phases_and_every_joint_sample(smoke_run):
    _, data, rrd = smoke_run
    summary = summarize_recording(rrd)
    assert summary["complete"] and summary["blueprint"]
    entities = set(summary["entities"]) | set(summary["static"])
    assert {"world/boxes", "world/camera/image", "world/vision/estimated", "world/vision/true", "world/pallet",
            "world/conveyor", "plots/suction/valve", "plots/suction/switch", "events"} <= entities
    for axis in ("z", "j1", "j2", "j3"):
        for quantity in ("position", "velocity", "acceleration", "jerk"):
            assert summary["entities"][joint_series_path(axis, quantity)] == data["control_samples"]
    texts = [e["text"] for e in summary["events"]]
    assert sum(t.startswith("release box") for t in texts) == 3
    assert summary["entities"]["world/camera/image"] == 3
    assert texts[-1].startswith("verdict PASS")


def test_joint_samples_cover_the_motion_at_the_control_rate(smoke_run, default_scenario):
    _, data, _ = smoke_run
    # One sample per physics step spent in a phase; the run also waits for boxes and settles the stack (at least
    # SETTLE_MIN_S: the window ends early once the stack is still).
    motion_s = data["control_samples"] * default_scenario.physics.dt_s
    assert 3 * 1.4 < motion_s <= data["sim_time_s"] - SETTLE_MIN_S


def test_same_seed_gives_the_same_report(hil):
    first = hil("run", "smoke", "--no-record", json=True).data
    second = hil("run", "smoke", "--no-record", json=True).data
    for data in (first, second):
        data.pop("wall_time_s")
    assert first == second


def test_another_seed_gives_another_feed(hil):
    first = hil("run", "smoke", "--no-record", "--seed", "0", json=True).data
    other = hil("run", "smoke", "--no-record", "--seed", "7", json=True).data
    assert other["seed"] == 7
    assert other["vision_error_mm"] != first["vision_error_mm"]


def test_infeasible_scenario_is_refused_before_anything_moves(hil, tmp_path):
    result = hil("run", "paper", "--save", str(tmp_path / "x.rrd"), json=False)
    assert result.code == 1
    assert "refused" in result.out and "Nothing moved" in result.out
    assert not (tmp_path / "x.rrd").exists()


@pytest.mark.parametrize("args, message", [
    (["--boxes", "0"], "--boxes: 0 is outside 1..3"),
    (["--seed", "-1"], "--seed: -1 must be >= 0"),
    (["--plc", "tcp://192.0.2.1:502", "--backend", "plc"], "not on loopback; pass --allow-hardware"),
    (["--plc", "tcp://127.0.0.1:5020"], "--plc: needs --backend plc (the scenario's backend is sim)"),
    (["--plc", "tcp://127.0.0.1:5020", "--backend", "sim"], "--plc: needs --backend plc (--backend is sim)"),
])
def test_bad_run_options_exit_2_with_one_line(hil, args, message):
    result = hil("run", "smoke", "--no-record", *args)
    assert result.code == 2
    assert message in result.err
    assert len(result.err.strip().splitlines()) == 1


@pytest.fixture
def no_connect(monkeypatch):
    """Fail the test on any outgoing socket connection: the safety gate must refuse before connecting."""
    attempts = []

    def refuse(sock, address, *args):
        attempts.append(address)
        raise AssertionError(f"connection attempted to {address}")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket.socket, "connect_ex", refuse)
    return attempts


def _plc_scenario(tmp_path, backend: str) -> str:
    """The smoke scenario with extra `[backend]` lines."""
    path = tmp_path / "plc.toml"
    path.write_text(f'extends = "{bundled_scenario("smoke")}"\n[backend]\n{backend}')
    return str(path)


@pytest.mark.parametrize("scenario_backend", ['kind = "sim"\n', 'kind = "plc"\n'])
def test_a_non_loopback_plc_without_allow_hardware_exits_2_before_connecting(hil, tmp_path, no_connect,
                                                                            scenario_backend):
    result = hil("run", _plc_scenario(tmp_path, scenario_backend), "--no-record",
                 "--plc", "tcp://192.168.1.5:502", "--backend", "plc")
    assert result.code == 2
    assert "tcp://192.168.1.5:502" in result.err and "pass --allow-hardware" in result.err
    assert len(result.err.strip().splitlines()) == 1
    assert no_connect == []


def test_plc_alone_is_enough_when_the_scenario_says_plc(hil, tmp_path, no_connect):
    # Reaching the loopback check (not the --backend one) shows --plc was accepted without --backend.
    result = hil("run", _plc_scenario(tmp_path, 'kind = "plc"\n'), "--no-record", "--plc", "tcp://192.168.1.5:502")
    assert result.code == 2
    assert "--backend" not in result.err and "pass --allow-hardware" in result.err
    assert no_connect == []


def test_allow_hardware_in_a_scenario_file_is_refused_naming_the_key(hil, tmp_path, no_connect):
    scenario = _plc_scenario(tmp_path, 'kind = "plc"\nplc_url = "tcp://192.168.1.5:502"\nallow_hardware = true\n')
    result = hil("run", scenario, "--no-record")
    assert result.code == 2
    assert result.err.strip() == (f"hil: error: {scenario}: backend.allow_hardware: not a scenario setting; "
                                  "pass --allow-hardware on the command line")
    assert no_connect == []


def test_interrupted_run_leaves_a_complete_recording(tmp_path):
    rrd = tmp_path / "interrupted.rrd"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "hil", "run", "default", "--save", str(rrd)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, preexec_fn=sigint_at_default)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (not rrd.exists() or rrd.stat().st_size < 200_000):
            time.sleep(0.2)
        assert proc.poll() is None, "the run ended before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130
    summary = summarize_recording(rrd)
    assert summary["complete"]
    assert "interrupted" in summary["events"][-1]["text"]
    verified = rrd_verify(rrd)
    assert verified.returncode == 0, verified.stdout + verified.stderr


@pytest.mark.slow
def test_default_27_box_run_meets_the_papers_numbers(hil, tmp_path):
    result = hil("run", "default", "--save", str(tmp_path / "r.rrd"), json=True)
    data = result.data
    assert result.code == 0
    assert data["boxes_placed"] == 27 and data["stack_valid"] is True
    _vision_within_goal(data)
    assert data["cycle_time_s"]["mean"] <= PAPER_CYCLE_S
    summary = summarize_recording(tmp_path / "r.rrd")
    assert sum(e["text"].startswith("release box") for e in summary["events"]) == 27
    assert summary["entities"][joint_series_path("j1", "position")] == data["control_samples"]
