"""A PC made slow on purpose, to prove timing promises: CPU burner processes and stalls in the cell's work.

`cpu_burners(n)` starts `n` processes that spin at normal priority (a busy PC: compilers, a
browser, a second run); `stalled_cell(seconds)` makes every image processing and box planning
call of the cell spin for `seconds` first, in pure Python on the cell's thread (holding the
interpreter lock as CPU-bound Python code does); `EmulatorProcess` runs the PLC emulator in a
process of its own, as a real PLC is, so what it measures (the heartbeat gaps it saw) is the
PLC's view, not its share of the PC process. Used by the PLC stress tests and
`tools/bench_plc.py --stress`.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

_SPIN = "while True: pass"


@contextmanager
def cpu_burners(n: int | None = None) -> Iterator[list[int]]:
    """`n` spinning processes (default: one per core) for the duration of the block; yields their pids."""
    count = (os.cpu_count() or 1) if n is None else n
    burners = [subprocess.Popen([sys.executable, "-c", _SPIN]) for _ in range(count)]  # noqa: S603
    try:
        yield [b.pid for b in burners]
    finally:
        for burner in burners:
            burner.kill()
            burner.wait()


def spin(seconds: float) -> None:
    """Busy-wait `seconds` in Python bytecode (the interpreter lock is held but handed over between bytecodes)."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


@contextmanager
def stalled_cell(seconds: float) -> Iterator[None]:
    """Every frame's detection and every box plan of `hil.cell` spins `seconds` first, for the block."""
    import hil.cell as cell  # the module patched: imported only when a stall is asked for

    detect, plan_box = cell.detect, cell.MotionPlanner.plan_box

    @functools.wraps(detect)
    def slow_detect(*args, **kwargs):
        spin(seconds)
        return detect(*args, **kwargs)

    @functools.wraps(plan_box)
    def slow_plan_box(*args, **kwargs):
        spin(seconds)
        return plan_box(*args, **kwargs)

    cell.detect, cell.MotionPlanner.plan_box = slow_detect, slow_plan_box
    try:
        yield
    finally:
        cell.detect, cell.MotionPlanner.plan_box = detect, plan_box


# The emulator on its own process, as a real PLC is: its timing then owes nothing to the PC
# process's interpreter lock. It prints the client URL, serves until its stdin closes, then prints
# what it saw as one JSON line.
_EMULATOR = """
import json, sys
from hil.plc.emulator import EmulatorThread
from hil.plc.pty import PtyPair

def serve(emulator, url):
    print(url, flush=True)
    sys.stdin.read()
    seen = emulator.call(lambda m, now: {"max_heartbeat_gap_s": m.max_heartbeat_gap_s, "fault": m.fault.name})
    print(json.dumps(seen), flush=True)

if sys.argv[1] == "tcp":
    with EmulatorThread.tcp() as emulator:
        serve(emulator, emulator.url)
else:
    with PtyPair() as pty, EmulatorThread.serial(pty.b_path) as emulator:
        serve(emulator, emulator.url.replace(pty.b_path, pty.a_path))
"""


class EmulatorProcess:
    """A PLC emulator in a child process (`tcp` or `rtu` through a pty pair of its own); a context manager.

    `url` is the client's address; `seen` (after the block) holds the emulator's longest heartbeat gap
    (`max_heartbeat_gap_s`) and its latched fault."""

    def __init__(self, transport: str):
        if transport not in ("tcp", "rtu"):
            raise ValueError(f"transport must be tcp or rtu, got {transport!r}")
        self.transport = transport
        self.url = ""
        self.seen: dict = {}
        self._process: subprocess.Popen | None = None

    def __enter__(self) -> "EmulatorProcess":
        self._process = subprocess.Popen([sys.executable, "-c", _EMULATOR, self.transport],  # noqa: S603
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.url = self._process.stdout.readline().strip()
        if "://" not in self.url:
            self._process.kill()
            raise RuntimeError(f"the emulator process did not start (said {self.url!r})")
        return self

    def __exit__(self, *exc) -> None:
        import json

        out, _ = self._process.communicate(timeout=30)
        lines = [line for line in out.splitlines() if line.startswith("{")]
        self.seen = json.loads(lines[-1]) if lines else {}
