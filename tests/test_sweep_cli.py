"""`hil sweep` end to end on the smoke scenario: both engines, failures, reproducers, bad input."""

from __future__ import annotations

import importlib.util
import json

import pytest

from hil.cli import main
from hil.config import load_scenario
from hil.runner import execute_run
from toolbox import SMOKE_SWEEP

# Everything but these is fixed by the seed (runs_per_node names the hosts or Ray nodes).
RUN_DEPENDENT = ("engine", "runs_per_node", "wall_time_s")


def _sweep(tmp_path, *args: str) -> tuple[int, dict]:
    json_path = tmp_path / "sweep.json"
    try:
        code = main([*args, "--json", str(json_path)])
    except SystemExit as exc:
        code = exc.code
    return code, json.loads(json_path.read_text())


def _fixed_part(data: dict) -> dict:
    return {k: v for k, v in data.items() if k not in RUN_DEPENDENT}


def test_local_sweep_has_the_documented_shape(local_sweep):
    code, data, _ = local_sweep
    assert code == 0
    assert {"runs", "succeeded", "success_rate", "cycle_time_s", "placement_error_mm", "failures", "engine",
            "wall_time_s"} <= set(data)
    assert set(data["cycle_time_s"]) == set(data["placement_error_mm"]) == {"mean", "p95", "max"}
    assert data["runs"] == 4 and data["engine"] == "local"


def test_local_sweep_varies_the_default_keys(local_sweep):
    keys = {v["key"] for v in local_sweep[1]["varied"]}
    assert keys == {"boxes.friction", "boxes.size_tolerance_mm", "boxes.mass_kg", "conveyor.speed_mm_s",
                    "camera.noise_std", "conveyor.feeder.lateral_jitter_mm"}


def test_local_sweep_writes_a_png_histogram(local_sweep):
    assert local_sweep[2].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_ray_sweep_matches_the_local_sweep(local_sweep, tmp_path):
    if importlib.util.find_spec("ray") is None:  # not importorskip: importing Ray first would fix its settings
        pytest.skip("the ray extra is not installed: pip install -e '.[ray]'")
    code, data = _sweep(tmp_path, *SMOKE_SWEEP, "--engine", "ray")
    assert code == local_sweep[0]
    assert data["engine"] == "ray"
    assert _fixed_part(data) == _fixed_part(local_sweep[1])


def test_unknown_vary_key_is_exit_2_naming_it(hil):
    result = hil("sweep", "smoke", "--runs", "2", "--vary", "boxes.stickiness=0:1")
    assert result.code == 2
    assert "boxes.stickiness" in result.err and "Traceback" not in result.err


def test_malformed_vary_is_exit_2(hil):
    result = hil("sweep", "smoke", "--runs", "2", "--vary", "boxes.friction=0.9")
    assert result.code == 2 and "boxes.friction=0.9" in result.err


@pytest.fixture(scope="module")
def failing_sweep(tmp_path_factory):
    """A sweep whose vacuum is far too weak to lift a box, with reproducer files."""
    tmp = tmp_path_factory.mktemp("failing")
    code, data = _sweep(tmp, "sweep", "smoke", "--runs", "2", "--workers", "1", "--seed", "5",
                        "--vary", "suction.vacuum_kpa=1:3", "--save-failures", str(tmp / "repro"))
    return code, data, tmp / "repro"


def test_failing_sweep_is_exit_1_with_every_run_listed(failing_sweep):
    code, data, _ = failing_sweep
    assert code == 1
    assert data["succeeded"] == 0 and [f["run"] for f in data["failures"]] == [0, 1]
    assert all(1.0 <= f["values"]["suction.vacuum_kpa"] <= 3.0 for f in data["failures"])


def test_reproducer_file_reproduces_the_failure(failing_sweep):
    _, data, directory = failing_sweep
    failure = data["failures"][0]
    (path,) = directory.glob(f"*_run0_seed{failure['seed']}.toml")
    report = execute_run(load_scenario(path), record=None)
    assert report.seed == failure["seed"]
    assert not report.succeeded and report.faults[-1].kind == failure["kind"]
