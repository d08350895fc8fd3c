"""The scripts under tools/ as modules, for tests that call their `main(argv)`."""

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

TOOLS = Path(__file__).resolve().parent.parent / "tools"
RERUN_CLI = Path(sys.executable).with_name("rerun")


def load_tool(name: str) -> ModuleType:
    """tools/NAME.py, freshly imported."""
    spec = importlib.util.spec_from_file_location(name, TOOLS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def rrd_verify(path: Path) -> subprocess.CompletedProcess:
    """`rerun rrd verify PATH`: the rerun CLI's own check of a recording."""
    return subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
