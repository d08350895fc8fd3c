"""PLC URLs, the loopback rule, the version check and command replies."""

import os
import struct
import threading
import time
import tty

import pytest

from hil.errors import ConfigError
from hil.plc.client import PlcClient, PlcError, PlcRejected, parse_plc_url
from hil.plc.emulator import EmulatorThread
from hil.plc.modbus_server import rtu_frame
from hil.plc.pty import PtyPair
from hil.plc.registers import FIELDS, MAILBOX_VERSION, Command, CommandResult, d_address


def test_tcp_url_defaults_to_port_502_and_station_1():
    url = parse_plc_url("tcp://192.168.1.5")
    assert (url.scheme, url.host, url.port, url.station) == ("tcp", "192.168.1.5", 502, 1)


def test_rtu_url_carries_port_and_line_settings():
    url = parse_plc_url("rtu:///dev/ttyUSB0?baud=9600&parity=n&bytesize=8&stopbits=2&station=7")
    assert (url.host, url.baud, url.parity, url.bytesize, url.stopbits, url.station) == (
        "/dev/ttyUSB0", 9600, "N", 8, 2, 7)


def test_serial_defaults_match_the_program_for_rtu_and_the_factory_for_ascii():
    rtu, ascii_ = parse_plc_url("rtu://COM3"), parse_plc_url("ascii:///dev/ttyS0")
    assert (rtu.host, rtu.baud, rtu.parity, rtu.bytesize) == ("COM3", 115200, "E", 8)
    assert (ascii_.baud, ascii_.parity, ascii_.bytesize) == (9600, "E", 7)


@pytest.mark.parametrize(
    ("text", "message"),
    [("udp://1.2.3.4", "scheme"), ("tcp://", "needs a host"), ("tcp://h:99999", "bad TCP port"),
     ("rtu://", "needs a serial port"), ("rtu:///dev/ttyS0?baud=fast", "baud must be an integer"),
     ("rtu:///dev/ttyS0?parity=X", "parity"), ("rtu:///dev/ttyS0?speed=9600", "unknown key 'speed'"),
     ("tcp://h?baud=9600", "unknown key 'baud'"), ("rtu:///dev/ttyS0?bytesize=9", "bytesize must be within")],
)
def test_bad_urls_are_config_errors_naming_the_problem(text, message):
    with pytest.raises(ConfigError, match=message):
        parse_plc_url(text)


def test_url_round_trips_through_its_text():
    url = parse_plc_url("ascii:///dev/ttyS1?baud=19200&parity=O&station=3")
    assert parse_plc_url(str(url)) == url


@pytest.mark.parametrize(("text", "loopback"), [
    ("tcp://127.0.0.1:5020", True), ("tcp://localhost", True), ("tcp://[::1]:502", True),
    ("tcp://192.168.1.5", False), ("tcp://plc.example", False), ("rtu:///dev/ttyUSB0", False),
])
def test_loopback_is_only_the_local_host(text, loopback):
    assert parse_plc_url(text).is_loopback is loopback


def test_hardware_needs_an_explicit_allowance():
    with pytest.raises(ConfigError, match="--allow-hardware"):
        PlcClient("tcp://192.168.1.5:502")
    PlcClient("tcp://192.168.1.5:502", allow_hardware=True)


@pytest.fixture
def emulator():
    with EmulatorThread.tcp() as emu:
        yield emu


def test_connect_refuses_a_program_with_another_mailbox_version(emulator):
    emulator.call(lambda machine, now: machine.d.__setitem__(FIELDS["version"].d, MAILBOX_VERSION - 1))
    with pytest.raises(PlcError, match=f"mailbox version {MAILBOX_VERSION - 1}, expected {MAILBOX_VERSION}"):
        PlcClient(emulator.url).connect()


def test_a_refused_command_raises_with_the_plc_reason(emulator):
    with PlcClient(emulator.url) as client:
        client.configure(segment_ms=10, heartbeat_timeout_ms=1000)
        with pytest.raises(PlcRejected) as refused:
            client.command(Command.START, arg=0, count=1)
        assert refused.value.result == CommandResult.NOT_READY


def test_a_new_session_continues_the_plc_sequence_numbers(emulator):
    with PlcClient(emulator.url) as client:
        client.set_valve(True)
        client.set_valve(False)
    with PlcClient(emulator.url) as client:
        assert client.set_valve(True).ack_seq == 3


def test_close_disarms_the_watchdog(emulator):
    with PlcClient(emulator.url) as client:
        client.configure(segment_ms=10, heartbeat_timeout_ms=200)
    timeout = emulator.call(lambda machine, now: int(machine.d[FIELDS["heartbeat_timeout_ms"].d]))
    assert timeout == 0


# ------------------------------------------------------------ a late RTU reply


def _scripted_rtu_plc(fd: int, script: list[float | None], done: list) -> None:
    """Answer FC03 requests read from `fd` by the script: per request, the delay before its reply, or None to
    hold the reply back and send it just before the reply to the next request (a late reply)."""
    held: bytes | None = None
    for delay_s in script:
        request = b""
        while len(request) < 8:
            request += os.read(fd, 8 - len(request))
        address, count = struct.unpack(">HH", request[2:6])
        words = [MAILBOX_VERSION if address + i == d_address(FIELDS["version"].d) else 0 for i in range(count)]
        reply = rtu_frame(request[0], struct.pack(">BB", 3, 2 * count) + struct.pack(f">{count}H", *words))
        if delay_s is None:
            held = reply
            continue
        time.sleep(delay_s)
        os.write(fd, (held or b"") + reply)
        held = None
    done.append(True)


def test_a_late_rtu_reply_to_a_timed_out_request_is_dropped_and_the_read_asked_again():
    # The status read times out (the PLC answers after 0.35 s) and is asked again; its late reply is taken
    # for the retry, and the retry's own reply, held back, arrives only after the next read went out: that
    # read first sees 26 registers for 1 and asks again.
    script = [0.0, 0.0,  # connect: the status block and the heartbeat word
              0.35, None,  # the status read, late, and its retry, answered late too
              0.0, 0.0]  # the heartbeat read (gets the stale reply first) and its repetition
    with PtyPair() as pty:
        fd = os.open(pty.b_path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(fd)
        done: list = []
        plc = threading.Thread(target=_scripted_rtu_plc, args=(fd, script, done), daemon=True)
        plc.start()
        try:
            with PlcClient(f"rtu://{pty.a_path}?baud=115200&parity=N", timeout_s=0.3, retries=1) as client:
                assert client.read_status().version == MAILBOX_VERSION
                assert client.read_words(FIELDS["pc_heartbeat"].d, 1) == [0]
            plc.join(timeout=5.0)
            assert done == [True]
        finally:
            os.close(fd)
