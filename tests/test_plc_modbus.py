"""The emulator over real Modbus: what it answers, what it refuses, and a third-party client (mbpoll)."""

import json
import shutil
import signal
import socket
import subprocess
import sys
from contextlib import contextmanager

import pytest
from pymodbus.client import ModbusTcpClient

from hil.cli import build_parser, plc_emulator
from hil.errors import ConfigError
from hil.plc.client import PlcClient, PlcCommError, parse_plc_url
from hil.plc.emulator import EmulatorThread
from hil.plc.pty import PtyPair
from hil.plc.registers import FIELDS, MAILBOX_VERSION, STATUS_FIRST, Operand, d_address
from toolbox import sigint_at_default

MBPOLL = shutil.which("mbpoll")
needs_mbpoll = pytest.mark.skipif(MBPOLL is None, reason="mbpoll (Debian package) is not installed")


@pytest.fixture
def emulator():
    with EmulatorThread.tcp() as emu:
        yield emu


@pytest.fixture
def modbus(emulator):
    url = parse_plc_url(emulator.url)
    client = ModbusTcpClient(url.host, port=url.port, timeout=1, retries=0)
    assert client.connect()
    yield client
    client.close()


def test_reads_anywhere_in_d_m_x_y_answer_with_unused_words_zero(modbus):
    for d in (200, 875, 4095 - 124, 4096, 11999 - 124):
        assert modbus.read_holding_registers(d_address(d), count=125, device_id=1).registers == [0] * 125
    assert not modbus.read_coils(Operand.parse("M1536").address, count=2000, device_id=1).isError()
    assert not modbus.read_discrete_inputs(Operand.parse("X0").address, count=256, device_id=1).isError()
    assert not modbus.read_coils(Operand.parse("Y0").address, count=256, device_id=1).isError()


def test_status_block_reads_the_mailbox_version(modbus):
    words = modbus.read_holding_registers(d_address(STATUS_FIRST), count=26, device_id=1).registers
    assert words[FIELDS["version"].d - STATUS_FIRST] == MAILBOX_VERSION


def test_x_inputs_answer_fc02_only(modbus):
    assert modbus.read_discrete_inputs(Operand.parse("X11").address, count=1, device_id=1).bits[0]
    assert modbus.read_coils(Operand.parse("X11").address, count=1, device_id=1).isError()


def test_a_read_across_the_d4095_seam_gets_an_exception(modbus):
    assert modbus.read_holding_registers(d_address(4090), count=10, device_id=1).isError()


@pytest.mark.parametrize("operand", ["D100", "D110", "D200", "D4099", "D9980"])
def test_a_register_write_outside_the_mailbox_gets_illegal_address(modbus, operand):
    response = modbus.write_register(Operand.parse(operand).address, 1, device_id=1)
    assert response.isError() and response.exception_code == 2


@pytest.mark.parametrize("operand", ["Y10", "M0", "M1536"])
def test_a_coil_write_gets_illegal_address(modbus, operand):
    response = modbus.write_coil(Operand.parse(operand).address, True, device_id=1)
    assert response.isError() and response.exception_code == 2


def test_the_client_reports_an_exception_response_as_a_comm_error(emulator):
    with PlcClient(emulator.url) as client, pytest.raises(PlcCommError, match="Modbus exception 2"):
        client.write_words(FIELDS["version"].d, [7])


@needs_mbpoll
def test_mbpoll_reads_the_status_block_and_32_bit_positions(emulator):
    port = str(parse_plc_url(emulator.url).port)
    words = _mbpoll("-m", "tcp", "-p", port, "-t", "4", "-r", str(d_address(STATUS_FIRST)), "-c", "26", "127.0.0.1")
    assert words[0] == MAILBOX_VERSION
    with PlcClient(emulator.url) as client:
        client.set_position([0, -123456, 70000, 3])
    positions = _mbpoll("-m", "tcp", "-p", port, "-t", "4:int", "-r", str(d_address(FIELDS["position"].d)), "-c", "4",
                        "127.0.0.1")
    assert positions == [0, -123456, 70000, 3]


@needs_mbpoll
def test_mbpoll_reads_the_vacuum_and_estop_inputs(emulator):
    port = str(parse_plc_url(emulator.url).port)
    bits = _mbpoll("-m", "tcp", "-p", port, "-t", "1", "-r", str(Operand.parse("X10").address), "-c", "2", "127.0.0.1")
    assert bits == [0, 1]


@needs_mbpoll
def test_a_separately_started_plc_emulator_serves_mbpoll(tmp_path):
    port = _free_port()
    summary = tmp_path / "emulator.json"
    with _emulator_process("--port", str(port), "--json", str(summary)) as banner:
        assert f"127.0.0.1:{port}" in banner
        words = _mbpoll("-m", "tcp", "-p", str(port), "-t", "4", "-r", str(d_address(STATUS_FIRST)), "-c", "2",
                        "127.0.0.1")
        assert words[0] == MAILBOX_VERSION
    assert json.loads(summary.read_text())["state"] == "DISABLED"


@needs_mbpoll
def test_a_plc_emulator_on_a_serial_port_serves_mbpoll_over_rtu():
    with PtyPair() as pty, _emulator_process("--serial", pty.b_path, "--framer", "rtu", "--baud", "115200") as banner:
        assert "Modbus RTU" in banner
        words = _mbpoll("-m", "rtu", "-b", "115200", "-P", "none", "-r", str(d_address(STATUS_FIRST)), "-c", "1",
                        pty.a_path)
        assert words == [MAILBOX_VERSION]


@contextmanager
def _emulator_process(*args: str):
    """`hil plc-emulator ARGS` in a subprocess; yields its banner line, then stops it with Ctrl-C (exit 0)."""
    process = subprocess.Popen([sys.executable, "-u", "-m", "hil", "plc-emulator", "--duration-s", "30", *args],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=sigint_at_default)
    try:
        banner = ""
        for _ in range(50):
            banner = process.stdout.readline()
            if banner.startswith("hil plc-emulator: Modbus") or not banner:
                break
        yield banner
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=20) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=10)


def _mbpoll(*args: str) -> list[int]:
    out = subprocess.run([MBPOLL, "-a", "1", "-0", "-1", "-o", "2", *args],
                         capture_output=True, text=True, timeout=20)
    assert out.returncode == 0, out.stdout + out.stderr
    # Value lines look like "[4196]: 	1".
    return [int(line.split(":", 1)[1].split()[0]) for line in out.stdout.splitlines() if line.startswith("[")]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]



@pytest.mark.parametrize(("args", "message"), [
    (("--framer", "rtu"), "--framer: needs --serial PORT"),
    (("--port", "70000"), "--port 70000: must be within 0..65535"),
    (("--serial", "/dev/no-such-port", "--duration-s", "1"), "--serial /dev/no-such-port: cannot serve there"),
    (("--station", "0"), "--station 0: must be within 1..247"),
])
def test_bad_emulator_options_exit_2_with_one_line(hil, args, message):
    result = hil("plc-emulator", *args)
    assert result.code == 2 and message in result.err and "Traceback" not in result.err


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.5", "::", "plc.example"])
def test_a_non_loopback_host_without_allow_remote_exits_2_before_binding(hil, monkeypatch, host):
    monkeypatch.setattr(plc_emulator, "PlcEmulator", _must_not_serve)
    result = hil("plc-emulator", "--host", host, "--duration-s", "1")
    assert result.code == 2
    assert result.err.strip() == (f"hil: error: --host {host}: not a loopback address; "
                                  "pass --allow-remote to serve other machines")


@pytest.mark.parametrize(("args", "allowed"), [
    (("--host", "127.0.0.1"), True), (("--host", "127.1.2.3"), True), (("--host", "::1"), True),
    (("--host", "localhost"), True), (("--host", "0.0.0.0", "--allow-remote"), True), (("--host", "0.0.0.0"), False),
])
def test_only_loopback_or_allow_remote_passes_the_host_check(args, allowed):
    # The argument check alone: nothing is bound here.
    parsed = build_parser().parse_args(["plc-emulator", *args])
    if allowed:
        plc_emulator._check(parsed)
    else:
        with pytest.raises(ConfigError, match="--allow-remote"):
            plc_emulator._check(parsed)


def _must_not_serve(*args, **kwargs):
    raise AssertionError("the emulator was started before the --host check")


def test_a_port_in_use_exits_2(hil):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        result = hil("plc-emulator", "--port", str(taken.getsockname()[1]), "--duration-s", "1")
    assert result.code == 2 and "cannot serve there" in result.err
