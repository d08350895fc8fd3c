"""Every PLC-side condition ends a `hil run` in a reported fault, the JSON report and a complete recording
(exit 1), never a traceback: refused commands, a PLC away from home or with a latched fault, no PLC at all."""

import socket

import numpy as np
import pytest

from hil.config import load_scenario
from hil.planning.plan import MotionPlanner
from hil.plc.client import PlcClient
from hil.plc.emulator import EmulatorThread
from hil.plc.pulses import PulseScale
from hil.plc.registers import CommandResult, Fault
from hil.recording import summarize_recording
from toolbox import sigint_at_default


@pytest.fixture
def emulator():
    with EmulatorThread.tcp() as running:
        yield running


@pytest.fixture
def model_emulator():
    """An emulator serving the Python mailbox model, whose answers a test can replace."""
    with EmulatorThread.tcp(program=None) as running:
        yield running


def _run_refused(hil, tmp_path, url: str, *extra: str):
    """`hil run smoke --boxes 1` on the PLC at `url`: exit 1, its faults, and the recording read back."""
    path = tmp_path / "run.rrd"
    result = hil("run", "smoke", "--boxes", "1", "--backend", "plc", "--plc", url, "--save", str(path), *extra,
                 json=True)
    assert result.code == 1, result.out
    assert "Traceback" not in result.out + result.err
    summary = summarize_recording(path)
    assert summary["complete"]
    assert any("verdict" in event["text"].lower() or "placed" in event["text"] for event in summary["events"])
    return result.data, summary


@pytest.mark.parametrize(("refusal", "kind"), [
    (CommandResult.NOT_READY, "motion_fault"),
    (CommandResult.QUEUE_FULL, "motion_fault"),
    (CommandResult.BAD_TABLE, "motion_fault"),
    (CommandResult.POSITION_MISMATCH, "plc_following_error"),  # the counters disagree with the PC's
])
def test_a_refused_start_ends_in_a_fault_with_the_report_and_the_recording(hil, tmp_path, model_emulator, refusal,
                                                                          kind):
    emulator = model_emulator
    machine = emulator.emulator.machine
    machine._start = lambda now_s: refusal  # the PLC program answers every START with this
    data, _ = _run_refused(hil, tmp_path, emulator.url)
    assert [fault["kind"] for fault in data["faults"]] == [kind]
    assert refusal.name in data["faults"][0]["detail"]
    assert data["boxes_placed"] == 0
    assert not emulator.call(lambda m, now: m.state.name == "DISCRETE_MOTION")  # nothing left moving


def test_a_plc_standing_away_from_home_is_refused_before_anything_moves(hil, tmp_path, emulator):
    scenario = load_scenario("smoke")
    home = PulseScale.from_motors(scenario.motors).counts(MotionPlanner(scenario).home_state().q)
    away = home + np.array([40500, 0, 0, 0])
    with PlcClient(emulator.url) as client:
        client.set_position(away)
    data, summary = _run_refused(hil, tmp_path, emulator.url)
    assert [fault["kind"] for fault in data["faults"]] == ["plc_not_home"]
    assert "z 40500 pulses off" in data["faults"][0]["detail"] and "restart" in data["faults"][0]["detail"]
    assert emulator.call(lambda m, now: tuple(m.position())) == tuple(away)  # nothing moved
    assert summary["entities"].get("plots/plc/latency_ms/status", 0) >= 1


def test_a_fault_latched_before_the_run_is_refused_until_reset_plc_asks_to_clear_it(hil, tmp_path, emulator):
    emulator.call(lambda m, now: m.set_input("estop_ok", False, now))
    emulator.call(lambda m, now: m.set_input("estop_ok", True, now))  # E-stop released, fault still latched
    data, _ = _run_refused(hil, tmp_path, emulator.url)
    assert [fault["kind"] for fault in data["faults"]] == ["plc_fault_at_start"]
    assert "ESTOP" in data["faults"][0]["detail"] and "--reset-plc" in data["faults"][0]["detail"]
    assert emulator.call(lambda m, now: m.fault) == Fault.ESTOP  # not cleared behind the user's back

    result = hil("run", "smoke", "--boxes", "1", "--backend", "plc", "--plc", emulator.url, "--reset-plc",
                 "--no-record", json=True)
    assert result.code == 0, result.out
    assert result.data["faults"] == [] and result.data["boxes_placed"] == 1


def _free_port(family=socket.AF_INET, host="127.0.0.1") -> int:
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.bind((host, 0))
        return probe.getsockname()[1]


@pytest.mark.parametrize("url", [f"tcp://127.0.0.1:{_free_port()}", "tcp://[::1]:{port}"])
def test_no_plc_listening_ends_in_a_connect_fault_with_the_report_and_the_recording(hil, tmp_path, url):
    if "{port}" in url:
        try:
            url = url.format(port=_free_port(socket.AF_INET6, "::1"))
        except OSError:
            url = url.format(port=_free_port())  # no IPv6 loopback here: the address still fails the same way
    data, _ = _run_refused(hil, tmp_path, url)
    assert [fault["kind"] for fault in data["faults"]] == ["plc_connect"]
    assert "cannot open" in data["faults"][0]["detail"]


def test_ctrl_c_mid_run_stops_the_axes_and_leaves_a_complete_recording(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    from hil.plc.emulator import EmulatorProcess
    from hil.plc.registers import AxisState

    rrd = tmp_path / "interrupted.rrd"
    with EmulatorProcess("tcp") as plc:
        run = subprocess.Popen([sys.executable, "-m", "hil", "run", "smoke", "--backend", "plc", "--plc", plc.url,
                                "--save", str(rrd)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               env={**os.environ, "PYTHONUNBUFFERED": "1"}, preexec_fn=sigint_at_default)
        try:
            with PlcClient(plc.url) as client:
                deadline = time.monotonic() + 90
                while not client.read_status().moving and time.monotonic() < deadline:
                    time.sleep(0.05)  # wait for the arm to move (after the dry run and the link's start)
                run.send_signal(signal.SIGINT)
                assert run.wait(timeout=60) == 130
                deadline = time.monotonic() + 5
                while (status := client.read_status()).moving and time.monotonic() < deadline:
                    time.sleep(0.05)
        finally:
            if run.poll() is None:
                run.kill()
                run.wait()
    assert AxisState.STANDSTILL in status.axis_states and not status.moving
    assert status.fault == Fault.NONE  # a clean stop and goodbye: the watchdog was disarmed, not tripped
    summary = summarize_recording(rrd)
    assert summary["complete"] and "interrupted" in summary["events"][-1]["text"]
