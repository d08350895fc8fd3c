"""Shared fixtures: the bundled geometry and scenarios, and a CLI runner."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.cli import main
from hil.config import load_scenario
from hil.kinematics import load_geometry
from hil.paths import robot_urdf
from toolbox import SMOKE_SWEEP


@pytest.fixture(scope="session")
def geometry():
    """The SCARA geometry read from the bundled URDF."""
    return load_geometry(robot_urdf())


@pytest.fixture(scope="session")
def default_scenario():
    """The bundled default scenario."""
    return load_scenario("default")


class CliResult:
    """Exit code, captured output and the parsed `--json` file of one `hil` call."""

    def __init__(self, code: int, out: str, err: str, json_path: Path | None):
        self.code, self.out, self.err = code, out, err
        self.data = json.loads(json_path.read_text()) if json_path and json_path.exists() else None


@pytest.fixture
def hil(tmp_path, capsys):
    """Run `hil ARGS...` in-process; `hil(..., json=True)` adds `--json` and parses it."""

    def run(*args: str, json: bool = False) -> CliResult:
        json_path = tmp_path / "out.json" if json else None
        if json_path and json_path.exists():
            json_path.unlink()
        argv = [*args, *(["--json", str(json_path)] if json_path else [])]
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        captured = capsys.readouterr()
        return CliResult(code, captured.out, captured.err, json_path)

    return run


@pytest.fixture(scope="session")
def local_sweep(tmp_path_factory):
    """`hil SMOKE_SWEEP` on the local engine, with its histogram: (exit code, report, PNG path)."""
    tmp = tmp_path_factory.mktemp("local_sweep")
    json_path, png = tmp / "sweep.json", tmp / "hist.png"
    try:
        code = main([*SMOKE_SWEEP, "--png", str(png), "--json", str(json_path)])
    except SystemExit as exc:
        code = exc.code
    return code, json.loads(json_path.read_text()), png
