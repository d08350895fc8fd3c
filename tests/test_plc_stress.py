"""HIL on a slow, busy PC: the smoke run over TCP and RTU with every core burning and the cell's image
processing and planning stalled 1.5 s per call, and the watchdog still tripping when the PC process dies.

The link's thread keeps the heartbeat going through the stalls. The emulator runs in a process of
its own, as a real PLC does, and measures the longest heartbeat gap it saw: it must stay well
inside the watchdog time.
"""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hil import runner
from hil.config import load_scenario
from hil.plc.client import PlcClient
from hil.plc.emulator import EmulatorProcess, EmulatorThread
from hil.plc.link import request_retries
from hil.plc.registers import AxisState, Fault
from hil.stress import cpu_burners, stalled_cell

WATCHDOG_MS = 500
STALL_S = 1.5
# Heartbeat gaps the PLC may see under stress: half the watchdog, so a PC twice as slow again still holds.
GAP_LIMIT_MS = WATCHDOG_MS / 2


@pytest.fixture(scope="module", autouse=True)
def one_dry_run_per_scenario():
    """`hil run --backend plc` first runs the scenario in simulation; that run does not depend on the PLC's address
    or on the machine's load, so it is made once here, before the burners and stalls, and not again for each PLC."""
    made, dry_run = {}, runner.dry_run

    def once(scenario):
        key = scenario.model_dump_json(exclude={"backend": {"plc_url"}})
        if key not in made:
            made[key] = dry_run(scenario)
        return made[key]

    once(load_scenario("smoke").with_updates({"backend.kind": "plc"}))
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(runner, "dry_run", once)
        yield


def _clean(data):
    assert data["faults"] == [], data["faults"]
    assert (data["boxes_placed"], data["stack_valid"]) == (3, True)
    assert data["following_ratio_max"] < 1.0
    assert data["plc_link"]["heartbeat_timeout_ms"] == WATCHDOG_MS


@pytest.mark.parametrize("transport", ["tcp", "rtu"])
def test_smoke_is_fault_free_under_cpu_burners_and_cell_stalls(hil, transport):
    with EmulatorProcess(transport) as plc, cpu_burners(), stalled_cell(STALL_S):
        result = hil("run", "smoke", "--backend", "plc", "--plc", plc.url, "--no-record", json=True)
    assert result.code == 0, result.out
    _clean(result.data)
    assert plc.seen["fault"] == "NONE"
    assert plc.seen["max_heartbeat_gap_s"] * 1000 < GAP_LIMIT_MS


def test_smoke_on_the_embedded_emulator_is_fault_free_under_cpu_burners_and_cell_stalls(hil):
    with cpu_burners(), stalled_cell(STALL_S):
        result = hil("run", "smoke", "--backend", "plc", "--no-record", json=True)
    assert result.code == 0, result.out
    _clean(result.data)


def _freeze(pid: int, timeout_s: float = 5.0) -> None:
    """Stop process `pid` and return once every thread of it has stopped. SIGSTOP wakes one thread, which
    stops the others when it next runs: on a busy machine the emulator's server thread can answer a request
    for milliseconds after the signal was sent."""
    os.kill(pid, signal.SIGSTOP)
    deadline_s = time.monotonic() + timeout_s
    tasks = Path(f"/proc/{pid}/task")
    while not all(_thread_state(task) == "T" for task in tasks.iterdir()):
        assert time.monotonic() < deadline_s, f"process {pid} did not stop within {timeout_s} s"
        time.sleep(0.001)


def _thread_state(task: Path) -> str:
    """The scheduler state letter of a thread (/proc/PID/task/TID/stat: after the parenthesised name)."""
    return (task / "stat").read_text().rsplit(")", 1)[1].split()[0]


@pytest.mark.parametrize("transport", ["tcp", "rtu"])
def test_a_plc_answering_later_than_two_reply_timeouts_is_late_not_lost(transport, monkeypatch):
    """A request without a reply is sent again while the PLC's watchdog has time left: a PLC silent for 2.5
    reply timeouts (250 ms of the 500 ms watchdog) answers the next try. With the two tries of old it was lost."""
    timeout_s = 0.1
    retries = request_retries(WATCHDOG_MS, timeout_s)
    assert (retries + 1) * timeout_s <= 0.8 * WATCHDOG_MS / 1000.0 + 1e-9
    with EmulatorProcess(transport) as plc, PlcClient(plc.url, timeout_s=timeout_s, retries=retries) as client:
        before = client.read_status()
        _freeze(plc.pid)
        # The silence is timed from the request itself: a test thread starved before the request goes
        # out (a busy machine) must not let the PLC wake first.
        continued = []
        waking = threading.Timer(0.25, lambda: (continued.append(time.monotonic()), os.kill(plc.pid, signal.SIGCONT)))
        read = client._modbus.read_holding_registers

        def frozen_read(*args, **kwargs):
            waking.start()
            return read(*args, **kwargs)

        monkeypatch.setattr(client._modbus, "read_holding_registers", frozen_read)
        try:
            status = client.read_status()
            answered_s = time.monotonic()
        finally:
            waking.join()
    assert answered_s >= continued[0]  # the answer came after the silence, on a later try
    assert status.version == before.version and not status.faulted


# A PC program that opens the PLC, starts a 6 s move through the link and then only sleeps: the link
# process alone keeps the PLC alive until the program is killed or frozen.
_PC = """
import sys, time
import numpy as np
from hil.backend.plc import link_settings
from hil.config import load_scenario
from hil.planning.plan import MotionPlanner
from hil.plc import link as ops
from hil.plc.pulses import segment_times_s

if __name__ == "__main__":
    scenario = load_scenario("smoke")
    link = ops.PlcLink(link_settings(scenario, sys.argv[1], False, record_traffic=False)).start()
    status, segment_ms, poll_s, timing = link.call(ops.open_plc, False)
    home = MotionPlanner(scenario).home_state().q
    link.call(ops.declare_position, home)
    t = segment_times_s(6.0, segment_ms)[:, None] / 6.0
    samples = home + (10 * t**3 - 15 * t**4 + 6 * t**5) * np.array([0.0, 1.0, 0.0, 0.0])
    link.call(ops.queue_phases, [], [], [(samples, False, 0.0, None)])
    print("moving", flush=True)
    time.sleep(60)
"""


@pytest.mark.parametrize("death", [signal.SIGKILL, signal.SIGSTOP], ids=["killed", "frozen"])
def test_the_watchdog_trips_when_the_pc_process_dies(death):
    with EmulatorThread.tcp() as emulator:
        pc = subprocess.Popen([sys.executable, "-c", _PC, emulator.url], stdout=subprocess.PIPE, text=True)
        try:
            assert pc.stdout.readline().strip() == "moving"
            time.sleep(3 * WATCHDOG_MS / 1000)  # the PC's main thread sleeps; its link heartbeats
            assert emulator.call(lambda m, now: (m.fault, m.state)) == (Fault.NONE, AxisState.DISCRETE_MOTION)
            os.kill(pc.pid, death)
            died_s = emulator.call(lambda m, now: now)
            deadline_s = time.monotonic() + 5.0
            while emulator.call(lambda m, now: m.fault) == Fault.NONE and time.monotonic() < deadline_s:
                time.sleep(0.02)
            fault, heard_s = emulator.call(lambda m, now: (m.fault, m._heartbeat_changed_s))
            assert fault == Fault.WATCHDOG
            # The last heartbeat came at most a poll period plus scheduling before the process died.
            assert died_s - heard_s < 0.2
        finally:
            if death == signal.SIGSTOP:
                os.kill(pc.pid, signal.SIGCONT)
            pc.kill()
            pc.wait()
        time.sleep(1.0)  # the stop ramp runs out
        assert emulator.call(lambda m, now: m.state) == AxisState.ERROR_STOP
