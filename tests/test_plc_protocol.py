"""The Modbus server's protocol fidelity: exception codes, TCP framing and idle clients, RTU stations,
broadcasts and resynchronisation, ASCII recovery, Delta T/C addresses, serial settings, no bricking."""

import contextlib
import logging
import os
import resource
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
from pymodbus.client import ModbusTcpClient
from pymodbus.exceptions import ModbusException

from hil.plc.client import PlcClient, PlcRejected
from hil.plc.emulator import EmulatorThread, MailboxMachine, MailboxMemory
from hil.plc.modbus_server import ModbusServer, ascii_frame, rtu_frame
from hil.plc.pty import PtyPair
from hil.plc.pulses import segment_table
from hil.plc.registers import (
    BANKS,
    COMMAND_FIRST,
    FIELDS,
    MAILBOX_VERSION,
    Command,
    CommandResult,
    d_address,
    int32_to_words,
)
from toolbox import sigint_at_default

MBPOLL = shutil.which("mbpoll")
needs_mbpoll = pytest.mark.skipif(MBPOLL is None, reason="mbpoll (Debian package) is not installed")
VERSION = d_address(FIELDS["version"].d)
HEARTBEAT = d_address(FIELDS["pc_heartbeat"].d)
REPLY_WAIT_S = 0.3  # longer than the server's 20 ms RTU silence plus scheduling under load


def read_pdu(address: int, count: int) -> bytes:
    return struct.pack(">BHH", 3, address, count)


def version_reply() -> bytes:
    return struct.pack(">BBH", 3, 2, MAILBOX_VERSION)


# ---------------------------------------------------------------- TCP


@pytest.fixture
def emulator():
    with EmulatorThread.tcp() as emu:
        yield emu


def _address(emulator) -> tuple[str, int]:
    host, port = emulator.url.removeprefix("tcp://").rsplit(":", 1)
    return host, int(port)


@pytest.fixture
def raw(emulator):
    with socket.create_connection(_address(emulator), timeout=2) as sock:
        yield sock


def mbap(pdu: bytes, *, tid: int = 1, unit: int = 1) -> bytes:
    return struct.pack(">HHHB", tid, 0, 1 + len(pdu), unit) + pdu


def recv_exactly(sock: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionError(f"closed after {len(data)} of {n} bytes")
        data += chunk
    return data


def recv_reply(sock: socket.socket) -> tuple[int, bytes]:
    """(transaction id, PDU) of one MBAP reply."""
    tid, _protocol, length, _unit = struct.unpack(">HHHB", recv_exactly(sock, 7))
    return tid, recv_exactly(sock, length - 1)


def ask(sock: socket.socket, pdu: bytes) -> bytes:
    sock.sendall(mbap(pdu))
    return recv_reply(sock)[1]


@pytest.mark.parametrize("pdu", [
    bytes([0x07]),  # read exception status: serial-line only, the DVP does not serve it
    bytes([0x04, 0x00, 0x00, 0x00, 0x01]),  # the DVP has no input registers
    bytes([0x2B, 0x0E, 0x01, 0x00]),
    bytes([0x41, 0x00]),
])
def test_an_unknown_function_code_gets_fc_or_0x80_with_exception_01(raw, pdu):
    assert ask(raw, pdu) == bytes([pdu[0] | 0x80, 0x01])


@pytest.mark.parametrize("pdu", [
    read_pdu(VERSION, 0),
    read_pdu(VERSION, 126),
    struct.pack(">BHH", 1, 0x0800, 0),
    struct.pack(">BHH", 2, 0x0800, 2001),
    struct.pack(">BHH", 5, 0x0800, 0x1234),  # a coil value other than 0x0000/0xFF00
    struct.pack(">BHHB", 16, HEARTBEAT, 0, 0),
    struct.pack(">BHHB", 15, 0x0800, 0, 0),
])
def test_a_bad_quantity_or_value_gets_exception_03(raw, pdu):
    assert ask(raw, pdu) == bytes([pdu[0] | 0x80, 0x03])


@pytest.mark.parametrize("pdu", [
    bytes([0x03, 0x10, 0x64]),  # address and count cut short
    bytes([0x03, 0x10, 0x64, 0x00, 0x01, 0x00]),  # one byte too many
    bytes([0x06, 0x10, 0x82]),
    struct.pack(">BHH", 16, HEARTBEAT, 1),  # no byte count
    struct.pack(">BHHBB", 16, HEARTBEAT, 1, 2, 0x12),  # byte count 2, one data byte
    struct.pack(">BHHBH", 16, HEARTBEAT, 1, 3, 0x1234),  # byte count disagrees with the quantity
    struct.pack(">BHHBB", 15, 0x0800, 9, 1, 0xFF),  # 9 coils need 2 bytes
])
def test_a_truncated_or_inconsistent_pdu_gets_exception_03(raw, pdu):
    assert ask(raw, pdu) == bytes([pdu[0] | 0x80, 0x03])


@pytest.mark.parametrize("pdu", [
    read_pdu(0x0000, 1),  # S has no word view
    read_pdu(d_address(4090), 10),  # across the D4095/D4096 seam
    read_pdu(0x0770, 1),  # past C255's value
    struct.pack(">BHH", 1, 0x0400, 1),  # X answers FC02 only
    struct.pack(">BHH", 2, 0x0FFF, 1),  # between C255 and D0
    struct.pack(">BHH", 6, VERSION, 7),  # a PLC-written word
])
def test_a_bad_address_gets_exception_02(raw, pdu):
    assert ask(raw, pdu) == bytes([pdu[0] | 0x80, 0x02])


def test_pipelined_requests_in_one_segment_are_each_answered_in_order(raw):
    raw.sendall(mbap(read_pdu(VERSION, 1), tid=11) + mbap(read_pdu(VERSION, 0), tid=12)
                + mbap(struct.pack(">BHH", 6, HEARTBEAT, 0x0BEE), tid=13) + mbap(read_pdu(HEARTBEAT, 1), tid=14))
    assert [recv_reply(raw) for _ in range(4)] == [
        (11, version_reply()), (12, bytes([0x83, 0x03])), (13, struct.pack(">BHH", 6, HEARTBEAT, 0x0BEE)),
        (14, struct.pack(">BBH", 3, 2, 0x0BEE))]


def test_a_request_split_over_segments_is_answered_once_whole(raw):
    frame = mbap(read_pdu(VERSION, 1), tid=5)
    for byte in frame:
        raw.sendall(bytes([byte]))
        time.sleep(0.002)
    assert recv_reply(raw) == (5, version_reply())


def test_a_stalled_client_is_disconnected_after_the_idle_timeout_and_a_polling_one_is_not():
    with EmulatorThread.tcp(idle_timeout_s=0.5) as emu, \
            socket.create_connection(_address(emu), timeout=5) as stalled, \
            socket.create_connection(_address(emu), timeout=5) as polling:
        stalled.sendall(mbap(read_pdu(VERSION, 1))[:5])  # half a request, then nothing
        t0 = time.monotonic()
        assert not select.select([stalled], [], [], 0.25)[0]  # still open before the timeout
        for _ in range(8):
            assert ask(polling, read_pdu(VERSION, 1)) == version_reply()
            time.sleep(0.2)
        try:
            closed = stalled.recv(16) == b""
        except ConnectionResetError:
            closed = True
        assert closed
        assert 0.4 <= time.monotonic() - t0 <= 3.0
        assert ask(polling, read_pdu(VERSION, 1)) == version_reply()


def test_out_of_file_descriptors_the_server_logs_a_few_lines_and_serves_again_afterwards():
    def low_fd_limit():
        resource.setrlimit(resource.RLIMIT_NOFILE, (24, resource.getrlimit(resource.RLIMIT_NOFILE)[1]))
        sigint_at_default()

    process = subprocess.Popen([sys.executable, "-u", "-m", "hil", "plc-emulator", "--port", "0",
                                "--idle-timeout-s", "1", "--duration-s", "60"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=low_fd_limit)
    stalled: list[socket.socket] = []
    try:
        banner = process.stdout.readline()
        port = int(banner.split("127.0.0.1:")[1].split()[0])
        for _ in range(120):
            sock = socket.socket()
            sock.settimeout(0.5)
            try:
                sock.connect(("127.0.0.1", port))
            except OSError:
                sock.close()
                continue
            stalled.append(sock)
        time.sleep(2.5)  # the server runs out of descriptors and closes idle clients
        for sock in stalled:
            sock.close()
        stalled.clear()
        deadline = time.monotonic() + 15
        while True:
            client = ModbusTcpClient("127.0.0.1", port=port, timeout=1, retries=0)
            try:
                if client.connect():
                    response = client.read_holding_registers(VERSION, count=1, device_id=1)
                    if not response.isError():
                        assert response.registers == [MAILBOX_VERSION]
                        break
            except ModbusException:
                pass  # still queued behind the closed clients
            finally:
                client.close()
            assert time.monotonic() < deadline, "the server never served again"
            time.sleep(0.5)
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=20)
    finally:
        for sock in stalled:
            sock.close()
        if process.poll() is None:
            process.kill()
            process.wait(timeout=10)
    assert process.returncode == 0
    assert "Traceback" not in err
    assert len(err.splitlines()) <= 25, err
    assert "pausing accepts" in err  # it did run out


# ---------------------------------------------------------------- Delta T and C


def test_timers_and_counters_are_served_at_the_delta_addresses(emulator):
    host, port = _address(emulator)
    client = ModbusTcpClient(host, port=port, timeout=2, retries=0)
    assert client.connect()
    try:
        for address, count in ((0x0600, 125), (0x06FF, 1), (0x0E00, 125), (0x0EC7, 1), (0x0700, 112)):
            response = client.read_holding_registers(address, count=count, device_id=1)
            assert not response.isError(), hex(address)
            assert len(response.registers) == count
        for address, count in ((0x0600, 256), (0x0E00, 256), (0x0000, 1024)):
            assert not client.read_coils(address, count=count, device_id=1).isError(), hex(address)
        assert client.read_holding_registers(0x0EC8, count=1, device_id=1).exception_code == 2  # C200 is 32-bit
    finally:
        client.close()


class RecordingMemory:
    """PlcMemory with C200 = 0x12345678 and C201 = 0x0000ABCD that records what the server asks for."""

    def __init__(self):
        self.calls: list[tuple] = []
        self.c32 = {200: [0x5678, 0x1234], 201: [0xABCD, 0x0000]}

    def read_bits(self, device, number, count, now_s):
        self.calls.append(("read_bits", device, number, count))
        return [True] * count

    def write_bits(self, device, number, values, now_s):
        self.calls.append(("write_bits", device, number, values))

    def read_words(self, device, number, count, now_s):
        self.calls.append(("read_words", device, number, count))
        if device == "C" and number >= 200:
            return [w for n in range(number, number + count // 2) for w in self.c32.get(n, [0, 0])]
        return list(range(count))

    def write_words(self, device, number, values, now_s):
        self.calls.append(("write_words", device, number, values))


@pytest.mark.parametrize(("pdu", "call"), [
    (read_pdu(0x0605, 1), ("read_words", "T", 5, 1)),
    (read_pdu(0x0E07, 2), ("read_words", "C", 7, 2)),
    (read_pdu(d_address(4096), 1), ("read_words", "D", 4096, 1)),
    (struct.pack(">BHH", 1, 0x0605, 3), ("read_bits", "T", 5, 3)),
    (struct.pack(">BHH", 1, 0x0EC9, 1), ("read_bits", "C", 201, 1)),
    (struct.pack(">BHH", 2, 0x0408, 2), ("read_bits", "X", 8, 2)),
    (struct.pack(">BHH", 1, 0xB000, 1), ("read_bits", "M", 1536, 1)),
    (struct.pack(">BHH", 5, 0x0510, 0xFF00), ("write_bits", "Y", 16, [True])),
])
def test_the_server_asks_the_memory_for_the_delta_device_at_each_address(pdu, call):
    memory = RecordingMemory()
    assert ModbusServer(memory, clock=lambda: 0.0).answer(pdu)[0] == pdu[0]
    assert memory.calls == [call]


def test_32_bit_counters_read_two_words_each_low_word_first_even_from_an_odd_address():
    server = ModbusServer(RecordingMemory(), clock=lambda: 0.0)
    assert server.answer(read_pdu(0x0700, 4)) == struct.pack(">BB4H", 3, 8, 0x5678, 0x1234, 0xABCD, 0)
    assert server.answer(read_pdu(0x0701, 2)) == struct.pack(">BB2H", 3, 4, 0x1234, 0xABCD)


def test_a_write_to_one_word_of_a_32_bit_counter_keeps_the_other():
    memory = RecordingMemory()
    ModbusServer(memory, clock=lambda: 0.0).answer(struct.pack(">BHH", 6, 0x0701, 0x0042))
    assert memory.calls[-1] == ("write_words", "C", 200, [0x5678, 0x0042])


def test_a_failing_memory_gets_exception_04_and_one_log_line_and_the_server_goes_on(caplog):
    class Broken(RecordingMemory):
        def read_words(self, device, number, count, now_s):
            if device == "T":
                raise OverflowError("boom")
            return super().read_words(device, number, count, now_s)

    server = ModbusServer(Broken(), clock=lambda: 0.0)
    with caplog.at_level(logging.ERROR):
        assert server.answer(read_pdu(0x0600, 1)) == bytes([0x83, 0x04])
    assert len(caplog.records) == 1 and "OverflowError: boom" in caplog.records[0].getMessage()
    assert server.answer(read_pdu(d_address(0), 1)) == struct.pack(">BBH", 3, 2, 0)


@needs_mbpoll
def test_mbpoll_reads_timers_and_32_bit_counters(emulator):
    port = str(_address(emulator)[1])
    assert _mbpoll("-m", "tcp", "-p", port, "-t", "4", "-r", str(0x0600), "-c", "4", "127.0.0.1") == [0] * 4
    assert _mbpoll("-m", "tcp", "-p", port, "-t", "4:int", "-r", str(0x0700), "-c", "2", "127.0.0.1") == [0] * 2


def _mbpoll(*args: str) -> list[int]:
    out = subprocess.run([MBPOLL, "-a", "1", "-0", "-1", "-o", "2", *args], capture_output=True, text=True, timeout=20)
    assert out.returncode == 0, out.stdout + out.stderr
    return [int(line.split(":", 1)[1].split()[0]) for line in out.stdout.splitlines() if line.startswith("[")]


# ---------------------------------------------------------------- no input can brick it


def _set_position_then_start(machine: MailboxMachine, z_counts: int, move_counts: int, now_s: float) -> int:
    machine.write_words(FIELDS["segment_ms"].d, [10], now_s)
    words = [int(Command.SET_POSITION), 0, 0, 0, *int32_to_words([z_counts, 0, 0, 0]), 1]
    machine.write_words(COMMAND_FIRST, words, now_s)
    assert machine.read_words(FIELDS["cmd_result"].d, 1, now_s) == [CommandResult.ACCEPTED]
    start = np.array([z_counts, 0, 0, 0])
    table = segment_table(start, start + np.array([[move_counts, 0, 0, 0]]), 10)
    machine.write_words(BANKS[0].d, [int(w) for w in table.words()], now_s)
    words = [int(Command.START), 0, 1, 0, *int32_to_words(start), 2]
    machine.write_words(COMMAND_FIRST, words, now_s)
    return machine.read_words(FIELDS["cmd_result"].d, 1, now_s)[0]


def test_a_start_that_would_leave_the_32_bit_range_is_refused_with_bad_argument_and_logged(caplog):
    machine = MailboxMachine(now_s=100.0)
    with caplog.at_level(logging.WARNING):
        assert _set_position_then_start(machine, 2**31 - 100, 1000, 100.0) == CommandResult.BAD_ARGUMENT
    assert any("outside the signed 32-bit range" in r.getMessage() for r in caplog.records)
    server = ModbusServer(MailboxMemory(machine), clock=lambda: 101.0)
    assert server.answer(read_pdu(VERSION, 1)) == version_reply()  # still served, one second on
    assert server.answer(struct.pack(">BHH", 1, 0x0800, 8))[0] == 1


def test_an_overflowing_start_over_modbus_leaves_every_function_answered(emulator):
    start = np.array([2**31 - 100, 0, 0, 0])
    table = segment_table(start, start + np.array([[1000, 0, 0, 0]]), 10)
    with PlcClient(emulator.url) as client:
        client.configure(segment_ms=10, heartbeat_timeout_ms=0)
        client.set_position(start)
        client.write_table(BANKS[0], table)
        with contextlib.suppress(PlcRejected):  # the model refuses it; what the PLC answers is its own
            client.start(BANKS[0], table)
        time.sleep(0.1)  # a move the PLC took is over
        client.read_status()
    host, port = _address(emulator)
    with socket.create_connection((host, port), timeout=2) as sock:
        for pdu in (read_pdu(VERSION, 1), struct.pack(">BHH", 1, 0x0800, 8), struct.pack(">BHH", 2, 0x0400, 8),
                    read_pdu(0x0600, 1), struct.pack(">BHH", 6, HEARTBEAT, 3)):
            assert ask(sock, pdu)[0] == pdu[0], pdu.hex()


def test_a_start_whose_stop_ramp_would_leave_the_32_bit_range_is_refused():
    # A stop in the segment adds up to 4.5 times its count: from 2**31 - 5000 a +1000 move may end
    # at 2**31 + 500.
    assert _set_position_then_start(MailboxMachine(now_s=0.0), 2**31 - 5000, 1000, 0.0) == CommandResult.BAD_ARGUMENT
    assert _set_position_then_start(MailboxMachine(now_s=0.0), 2**31 - 6000, 1000, 0.0) == CommandResult.ACCEPTED
    assert _set_position_then_start(MailboxMachine(now_s=0.0), -(2**31) + 100, -1000, 0.0) == CommandResult.BAD_ARGUMENT


# ---------------------------------------------------------------- RTU and ASCII on a pty


class Line:
    """The client end of a pty null-modem, raw bytes in and out."""

    def __init__(self, path: str):
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)

    def drain(self) -> None:
        while select.select([self.fd], [], [], 0)[0]:
            if not os.read(self.fd, 4096):
                return

    def exchange(self, data: bytes, *, wait_s: float = REPLY_WAIT_S, expect: int | None = None) -> bytes:
        """Send `data`; return what comes back until `expect` bytes arrived or `wait_s` passed without any."""
        self.drain()
        os.write(self.fd, data)
        reply = b""
        while expect is None or len(reply) < expect:
            if not select.select([self.fd], [], [], wait_s if expect is None else 5.0)[0]:
                break
            reply += os.read(self.fd, 4096)
        return reply

    def close(self) -> None:
        os.close(self.fd)


@pytest.fixture
def rtu():
    with PtyPair() as pty, EmulatorThread.serial(pty.b_path) as _emu:
        line = Line(pty.a_path)
        yield line
        line.close()


@pytest.fixture
def modbus_ascii():
    with PtyPair() as pty, EmulatorThread.serial(pty.b_path, framer="ascii") as _emu:
        line = Line(pty.a_path)
        yield line
        line.close()


def test_rtu_answers_its_own_station(rtu):
    expected = rtu_frame(1, version_reply())
    assert rtu.exchange(rtu_frame(1, read_pdu(VERSION, 1)), expect=len(expected)) == expected


@pytest.mark.parametrize("station", [2, 5, 247])
def test_rtu_stays_silent_for_other_stations(rtu, station):
    assert rtu.exchange(rtu_frame(station, read_pdu(VERSION, 1))) == b""
    assert rtu.exchange(rtu_frame(station, struct.pack(">BHH", 6, HEARTBEAT, 1))) == b""


def test_rtu_executes_a_broadcast_write_without_answering(rtu):
    assert rtu.exchange(rtu_frame(0, struct.pack(">BHH", 6, HEARTBEAT, 0x1234))) == b""
    expected = rtu_frame(1, struct.pack(">BBH", 3, 2, 0x1234))
    assert rtu.exchange(rtu_frame(1, read_pdu(HEARTBEAT, 1)), expect=len(expected)) == expected
    assert rtu.exchange(rtu_frame(0, struct.pack(">BHHBH", 16, HEARTBEAT, 1, 2, 0x4321))) == b""
    assert rtu.exchange(rtu_frame(0, read_pdu(VERSION, 1))) == b""  # a broadcast read: nothing to do
    expected = rtu_frame(1, struct.pack(">BBH", 3, 2, 0x4321))
    assert rtu.exchange(rtu_frame(1, read_pdu(HEARTBEAT, 1)), expect=len(expected)) == expected


@pytest.mark.parametrize("garbage", [
    b"\x00\xff\x13\x37",
    rtu_frame(1, read_pdu(VERSION, 1))[:-1] + b"\x00",  # a CRC error
    b"\x01\x03\x10",  # a frame cut short
    b"\x01\x10\x10\x82\x00\x40\x80\x00\x01",  # the start of a long write that never comes
    bytes(np.random.default_rng(7).integers(0, 256, 300, dtype=np.uint8)),
], ids=["noise", "bad-crc", "cut-short", "unfinished-write", "300-random"])
def test_rtu_serves_the_next_valid_frame_after_garbage(rtu, garbage):
    expected = rtu_frame(1, version_reply())
    assert rtu.exchange(garbage + rtu_frame(1, read_pdu(VERSION, 1)), expect=len(expected)) == expected
    assert rtu.exchange(garbage) in (b"", rtu_frame(1, bytes([0x83, 0x03])))
    assert rtu.exchange(rtu_frame(1, read_pdu(VERSION, 1)), expect=len(expected)) == expected


def test_rtu_answers_an_unknown_function_with_exception_01(rtu):
    expected = rtu_frame(1, bytes([0xAB, 0x01]))
    assert rtu.exchange(rtu_frame(1, bytes([0x2B, 0x0E, 0x01, 0x00])), expect=len(expected)) == expected


@needs_mbpoll
def test_mbpoll_over_rtu_gets_no_answer_from_another_station_and_one_from_its_own():
    with PtyPair() as pty, EmulatorThread.serial(pty.b_path):
        common = ["-m", "rtu", "-b", "115200", "-P", "none", "-0", "-1", "-o", "0.5", "-r", str(VERSION), "-c", "1"]
        other = subprocess.run([MBPOLL, "-a", "2", *common, pty.a_path], capture_output=True, text=True, timeout=20)
        assert other.returncode != 0 and "timed out" in (other.stdout + other.stderr).lower()
        own = subprocess.run([MBPOLL, "-a", "1", *common, pty.a_path], capture_output=True, text=True, timeout=20)
        assert own.returncode == 0 and f"[{VERSION}]: \t{MAILBOX_VERSION}" in own.stdout


@pytest.mark.parametrize("bad", [
    b":ZZ03106400\r\n",  # a station that is not hex
    b":0103106400010A\r\n",  # an LRC mismatch
    b":01031064",  # no end: the next ':' restarts
    b":0\r\n",
    b"garbage\r\n",
], ids=["non-hex", "bad-lrc", "unfinished", "short", "no-colon"])
def test_ascii_serves_the_next_frame_after_a_bad_one(modbus_ascii, bad):
    expected = ascii_frame(1, version_reply())
    request = ascii_frame(1, read_pdu(VERSION, 1))
    assert modbus_ascii.exchange(bad + request, expect=len(expected)) == expected
    assert modbus_ascii.exchange(bad) == b""
    assert modbus_ascii.exchange(request, expect=len(expected)) == expected


# ---------------------------------------------------------------- serial settings


def test_serial_settings_a_pty_cannot_carry_exit_2_with_one_line():
    with PtyPair() as pty:
        for _ in range(2):  # the second time the pty has been half configured by the first
            result = subprocess.run([sys.executable, "-m", "hil", "plc-emulator", "--serial", pty.b_path,
                                     "--framer", "ascii", "--parity", "E", "--bytesize", "7", "--duration-s", "5"],
                                    capture_output=True, text=True, timeout=60)
            assert result.returncode == 2
            assert len(result.stderr.splitlines()) == 1 and "Traceback" not in result.stderr
            assert f"--serial {pty.b_path}: cannot serve there" in result.stderr and "7E1" in result.stderr


def test_rtu_with_7_data_bits_exits_2_before_opening_the_port(hil):
    result = hil("plc-emulator", "--serial", "/dev/null", "--framer", "rtu", "--bytesize", "7")
    assert result.code == 2 and "--bytesize 7: Modbus RTU needs 8 data bits" in result.err


@pytest.mark.parametrize("value", ["0", "-1", "1e9"])
def test_an_idle_timeout_out_of_range_exits_2_with_one_line(hil, value):
    result = hil("plc-emulator", "--idle-timeout-s", value)
    assert result.code == 2 and len(result.err.splitlines()) == 1
    assert "--idle-timeout-s" in result.err and "must be within 0.1..86400" in result.err
