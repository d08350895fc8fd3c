"""Helpers the test modules share: the scripts under tools/ as modules, for tests that call their `main(argv)`,
the rerun CLI's check of a recording, the smoke sweep's arguments and a child process's Ctrl-C."""

import importlib.util
import signal
import subprocess
import sys
from pathlib import Path
from types import ModuleType

TOOLS = Path(__file__).resolve().parent.parent / "tools"
RERUN_CLI = Path(sys.executable).with_name("rerun")
# The 4-run smoke sweep both engines and the Ray cluster are compared on.
SMOKE_SWEEP = ("sweep", "smoke", "--runs", "4", "--workers", "2", "--seed", "11")


def load_tool(name: str) -> ModuleType:
    """tools/NAME.py, freshly imported."""
    spec = importlib.util.spec_from_file_location(name, TOOLS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def rrd_verify(path: Path) -> subprocess.CompletedProcess:
    """`rerun rrd verify PATH`: the rerun CLI's own check of a recording."""
    return subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)


def sigint_at_default() -> None:
    """`preexec_fn` for a child the test will Ctrl-C: SIGINT at its default, as under a terminal.

    A runner started in the background of a non-interactive shell ignores SIGINT, and children inherit that.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)
