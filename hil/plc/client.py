"""The PC side of the mailbox over pymodbus: URL parsing, version check, heartbeat, tables, commands.

Every request goes through `PlcClient._request`, which times it, reports it to the traffic hook,
and turns every failure (no reply, a broken link, a Modbus exception response) into one
`PlcCommError`. Commands are written in one FC16 request with the sequence number last, then
the client polls the status block until the PLC echoes that number and checks its answer.

PLC URLs:

- `tcp://HOST[:PORT][?station=N]` Modbus TCP (a DVPEN01-SL module), port 502 by default.
- `rtu://PORT?baud=B&parity=N|E|O&bytesize=7|8&stopbits=1|2&station=N` Modbus RTU on a serial
  port, e.g. `rtu:///dev/ttyUSB0?baud=115200&parity=E` or `rtu://COM3`; defaults 115200 8E1,
  station 1 (what the shipped PLC program sets on COM2).
- `ascii://PORT?...` Modbus ASCII, same keys; defaults 9600 7E1 station 1 (the Delta factory
  setting).
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal, TypedDict, cast
from urllib.parse import parse_qsl, urlsplit

import numpy as np
from pymodbus import FramerType
from pymodbus.client import ModbusSerialClient, ModbusTcpClient
from pymodbus.exceptions import ModbusException
from pymodbus.pdu import ModbusPDU

from hil.errors import ConfigError, HilError
from hil.plc.pulses import SegmentTable
from hil.plc.registers import (
    AXES,
    COMMAND_FIRST,
    FIELDS,
    MAILBOX_VERSION,
    MAX_READ_WORDS,
    MAX_WRITE_WORDS,
    START_AT_COUNT,
    START_CONTINUES,
    START_VALVE_OFF,
    START_VALVE_ON,
    STATUS_FIRST,
    STATUS_WORDS,
    AxisState,
    Bank,
    Command,
    CommandResult,
    Fault,
    IoBit,
    d_address,
    int32_to_words,
    split_requests,
    words_to_int32,
)


class PlcError(HilError):
    """Something went wrong talking to, or inside, the PLC."""


class PlcCommError(PlcError):
    """No reply, a broken link or a Modbus exception response."""


class PlcRejected(PlcError):
    """The PLC refused a command (`result` says why)."""

    def __init__(self, command: Command, result: CommandResult, status: PlcStatus | None = None):
        state = "" if status is None else (
            f" (fault {status.fault.name}, axes {', '.join(sorted({s.name for s in status.axis_states}))})")
        super().__init__(f"PLC refused {command.name}: {result.name}{state}")
        self.command = command
        self.result = result
        self.status = status

    def __reduce__(self):
        return type(self), (self.command, self.result, self.status)


class PlcNotHome(PlcError):
    """The PLC's axes are referenced but stand away from home: a run cannot start there."""


class PlcFault(PlcError):
    """The PLC latched a fault (watchdog, E-stop, underrun, position mismatch)."""

    def __init__(self, status: PlcStatus):
        super().__init__(f"PLC fault {status.fault.name}; axes {', '.join(s.name for s in status.axis_states)}")
        self.status = status

    def __reduce__(self):
        return type(self), (self.status,)


# ---------------------------------------------------------------- URLs

Scheme = Literal["tcp", "rtu", "ascii"]
Parity = Literal["N", "E", "O"]


class _SerialDefaults(TypedDict):
    baud: int
    parity: Parity
    bytesize: int
    stopbits: int


_SERIAL_DEFAULTS: dict[str, _SerialDefaults] = {
    "rtu": {"baud": 115200, "parity": "E", "bytesize": 8, "stopbits": 1},
    "ascii": {"baud": 9600, "parity": "E", "bytesize": 7, "stopbits": 1},
}


@dataclass(frozen=True)
class PlcUrl:
    """A parsed PLC address: Modbus TCP host and port, or a serial port with its line settings."""

    scheme: Scheme
    host: str  # TCP host, or the serial port (/dev/ttyUSB0, COM3)
    port: int = 502
    station: int = 1
    baud: int = 115200
    parity: Parity = "E"
    bytesize: int = 8
    stopbits: int = 1

    @property
    def serial(self) -> bool:
        """True for RTU and ASCII."""
        return self.scheme != "tcp"

    @property
    def is_loopback(self) -> bool:
        """True for 127.0.0.0/8, ::1, localhost, and pseudo-terminals: nothing that can move a real motor."""
        if self.serial:
            return os.path.realpath(self.host).startswith("/dev/pts/")
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False

    def __str__(self) -> str:
        if not self.serial:
            host = f"[{self.host}]" if ":" in self.host else self.host  # an IPv6 address
            return f"tcp://{host}:{self.port}?station={self.station}"
        return (f"{self.scheme}://{self.host}?baud={self.baud}&parity={self.parity}&bytesize={self.bytesize}"
                f"&stopbits={self.stopbits}&station={self.station}")


def parse_plc_url(text: str) -> PlcUrl:
    """Read a `tcp://`, `rtu://` or `ascii://` PLC URL; ConfigError names the bad part."""
    parts = urlsplit(text)
    scheme = parts.scheme.lower()
    if scheme not in ("tcp", "rtu", "ascii"):
        raise ConfigError(f"PLC URL {text!r}: scheme must be tcp://, rtu:// or ascii://")
    scheme = cast(Scheme, scheme)
    query = dict(parse_qsl(parts.query, keep_blank_values=True))
    allowed = {"station"} | (set(_SERIAL_DEFAULTS["rtu"]) if scheme != "tcp" else set())
    unknown = sorted(set(query) - allowed)
    if unknown:
        raise ConfigError(f"PLC URL {text!r}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})")
    station = _int_key(text, query, "station", 1, 0, 247)
    if scheme == "tcp":
        try:
            port = parts.port or 502
        except ValueError:
            raise ConfigError(f"PLC URL {text!r}: bad TCP port") from None
        if not parts.hostname:
            raise ConfigError(f"PLC URL {text!r}: needs a host, e.g. tcp://127.0.0.1:5020")
        return PlcUrl("tcp", parts.hostname, port=port, station=station)
    device = parts.netloc + parts.path
    if not device:
        raise ConfigError(f"PLC URL {text!r}: needs a serial port, e.g. {scheme}:///dev/ttyUSB0")
    defaults = _SERIAL_DEFAULTS[scheme]
    parity = query.get("parity", defaults["parity"]).upper()
    if parity not in ("N", "E", "O"):
        raise ConfigError(f"PLC URL {text!r}: parity must be N, E or O (got {parity!r})")
    return PlcUrl(
        scheme, device, port=0, station=max(station, 1), parity=cast(Parity, parity),
        baud=_int_key(text, query, "baud", defaults["baud"], 300, 921600),
        bytesize=_int_key(text, query, "bytesize", defaults["bytesize"], 7, 8),
        stopbits=_int_key(text, query, "stopbits", defaults["stopbits"], 1, 2),
    )


def _int_key(text: str, query: dict[str, str], key: str, default: int, low: int, high: int) -> int:
    if key not in query:
        return default
    try:
        value = int(query[key])
    except ValueError:
        raise ConfigError(f"PLC URL {text!r}: {key} must be an integer (got {query[key]!r})") from None
    if not low <= value <= high:
        raise ConfigError(f"PLC URL {text!r}: {key} must be within {low}..{high} (got {value})")
    return value


# ---------------------------------------------------------------- status


@dataclass(frozen=True)
class PlcStatus:
    """One read of the mailbox status block."""

    version: int
    plc_heartbeat: int
    fault: Fault
    ack_seq: int
    done_seq: int
    cmd_result: CommandResult
    running_seq: int
    segment_index: int
    io: IoBit
    queued_seq: int
    positions: tuple[int, ...]
    axis_states: tuple[AxisState, ...]
    axis_errors: tuple[Fault, ...]
    #: The belt encoder's high-speed counter (signed 32-bit, wraps around), as the PLC copied it in the
    #: scan before it answered.
    belt_count: int = 0
    #: The belt count latched on the scan the last chunk started from rest (a START_AT_COUNT chunk: the
    #: scan its count was reached), signed 32-bit.
    start_count: int = 0
    #: When the PLC answered (the PC's monotonic clock): the reply's arrival less half the round
    #: trip, the best estimate of when the PLC copied its counters into the reply.
    read_at_s: float = 0.0
    #: Half the round trip: the PLC took its reading within `read_at_s` ± this.
    read_uncertainty_s: float = 0.0

    @classmethod
    def from_words(cls, words: Sequence[int], *, read_at_s: float = 0.0,
                   read_uncertainty_s: float = 0.0) -> PlcStatus:
        """Decode the status block (STATUS_WORDS registers from D`STATUS_FIRST`) read at `read_at_s`."""
        def word(name: str, index: int = 0) -> int:
            return int(words[FIELDS[name].element(index) - STATUS_FIRST])

        position = FIELDS["position"]
        start = position.d - STATUS_FIRST
        belt = FIELDS["belt_count"].d - STATUS_FIRST
        latched = FIELDS["start_count"].d - STATUS_FIRST
        try:
            return cls(
                version=word("version"),
                plc_heartbeat=word("plc_heartbeat"),
                fault=Fault(word("fault")),
                ack_seq=word("ack_seq"),
                done_seq=word("done_seq"),
                cmd_result=CommandResult(word("cmd_result")),
                running_seq=word("running_seq"),
                segment_index=word("segment_index"),
                io=IoBit(word("io")),
                queued_seq=word("queued_seq"),
                positions=tuple(int(v) for v in words_to_int32(words[start : start + position.span])),
                axis_states=tuple(AxisState(word("axis_state", i)) for i in range(AXES)),
                axis_errors=tuple(Fault(word("axis_error", i)) for i in range(AXES)),
                belt_count=int(words_to_int32(words[belt : belt + 2])[0]),
                start_count=int(words_to_int32(words[latched : latched + 2])[0]),
                read_at_s=read_at_s,
                read_uncertainty_s=read_uncertainty_s,
            )
        except ValueError as exc:
            raise PlcCommError(f"status block holds a value the mailbox does not define ({exc})") from None

    @property
    def faulted(self) -> bool:
        """True when a fault is latched or any axis is in ErrorStop."""
        return self.fault != Fault.NONE or AxisState.ERROR_STOP in self.axis_states

    @property
    def moving(self) -> bool:
        """True while any axis is executing a chunk or stopping."""
        return any(s in (AxisState.DISCRETE_MOTION, AxisState.STOPPING) for s in self.axis_states)

    @property
    def waiting(self) -> bool:
        """True while the running chunk waits for its start count (START_AT_COUNT): the axes stand still."""
        return IoBit.WAITING in self.io

    @property
    def valve(self) -> bool:
        """The vacuum valve output."""
        return IoBit.VALVE in self.io

    @property
    def vacuum(self) -> bool:
        """The vacuum switch input."""
        return IoBit.VACUUM in self.io


@dataclass(frozen=True)
class Traffic:
    """One Modbus request: what it was, where, how long the reply took, and whether it succeeded."""

    kind: str
    function_code: int
    address: int
    count: int
    started_s: float
    latency_s: float
    ok: bool


# ---------------------------------------------------------------- the client


def checked_plc_url(url: PlcUrl | str, *, allow_hardware: bool) -> PlcUrl:
    """The parsed URL, refused unless it is on loopback or hardware is explicitly allowed."""
    parsed = parse_plc_url(url) if isinstance(url, str) else url
    if not parsed.is_loopback and not allow_hardware:
        raise ConfigError(f"PLC {parsed}: not on loopback; pass --allow-hardware to drive real hardware")
    return parsed


# How often a read answered with the wrong number of registers (a stale reply) is asked again.
_STALE_REPLY_RETRIES = 1


class PlcClient:
    """A synchronous Modbus connection to the mailbox; use as a context manager."""

    def __init__(self, url: PlcUrl | str, *, allow_hardware: bool = False, timeout_s: float = 0.3,
                 retries: int = 1, ack_timeout_s: float = 1.0, on_traffic: Callable[[Traffic], None] | None = None):
        self.url = checked_plc_url(url, allow_hardware=allow_hardware)
        self._ack_timeout_s = ack_timeout_s
        self._on_traffic = on_traffic
        self._seq = 0
        self._heartbeat = 0
        self._heartbeat_sent_s = float("inf")  # no gap before the first heartbeat
        #: Longest time between two heartbeats sent so far (s).
        self.max_heartbeat_gap_s = 0.0
        #: Longest time between two heartbeats while a keepalive period is set; None: no keepalive.
        self.keepalive_s: float | None = None
        #: When (monotonic, mid-request) the last command's words reached the PLC, ± half the request.
        self.command_at_s: float | None = None
        self.command_uncertainty_s = 0.0
        self._modbus: ModbusSerialClient | ModbusTcpClient
        if self.url.serial:
            self._modbus = ModbusSerialClient(
                self.url.host, framer=FramerType(self.url.scheme), baudrate=self.url.baud,
                bytesize=self.url.bytesize, parity=self.url.parity, stopbits=self.url.stopbits,
                timeout=timeout_s, retries=retries, reconnect_delay=0,
            )
        else:
            self._modbus = ModbusTcpClient(self.url.host, port=self.url.port, timeout=timeout_s, retries=retries,
                                           reconnect_delay=0)

    # ------------------------------------------------------------ the one checked request

    def _request(self, kind: str, function_code: int, address: int, count: int,
                 call: Callable[[], ModbusPDU]) -> ModbusPDU:
        if kind != "heartbeat":
            self._keep_alive()
        started = time.monotonic()
        ok = False
        try:
            response = call()
            if response.isError():
                code = getattr(response, "exception_code", "?")
                raise PlcCommError(f"{kind} at {address:#06x}: Modbus exception {code}")
            ok = True
            return response
        except ModbusException as exc:
            raise PlcCommError(f"{kind} at {address:#06x}: {exc}") from None
        except OSError as exc:
            raise PlcCommError(f"{kind} at {address:#06x}: {exc}") from None
        finally:
            if self._on_traffic is not None:
                self._on_traffic(Traffic(kind, function_code, address, count, started, time.monotonic() - started, ok))

    def _keep_alive(self) -> None:
        # Between any two requests of a long exchange (a table download, an acknowledgement
        # wait), so no exchange can starve the PLC's watchdog.
        if self.keepalive_s is not None and time.monotonic() - self._heartbeat_sent_s >= self.keepalive_s:
            # The request itself reports a broken link (and a stop is still attempted).
            with contextlib.suppress(PlcCommError):
                self.heartbeat()

    def read_words(self, d: int, count: int, kind: str = "read") -> list[int]:
        """Read D`d`.., split into requests that never cross a seam or the Modbus limit."""
        words: list[int] = []
        for first, n in split_requests("D", d, count, MAX_READ_WORDS):
            address = d_address(first)
            for attempt in range(_STALE_REPLY_RETRIES + 1):
                response = self._request(kind, 3, address, n, lambda: self._modbus.read_holding_registers(
                    address, count=n, device_id=self.url.station))  # noqa: B023 - called within this iteration
                if len(response.registers) == n:
                    break
                # RTU has no transaction ids: a reply a busy PLC sent late to a request that timed out can
                # arrive after the next request went out. The link is alive; ask again (the client drops
                # what is waiting before it sends).
                if attempt == _STALE_REPLY_RETRIES:
                    raise PlcCommError(f"{kind} at {address:#06x}: {len(response.registers)} registers for {n}")
            words.extend(response.registers)
        return words

    def write_words(self, d: int, values: Sequence[int] | np.ndarray, kind: str = "write") -> None:
        """Write D`d`.. (FC06 for one word, FC16 otherwise), split like `read_words`."""
        values = [int(v) for v in values]
        for first, n in split_requests("D", d, len(values), MAX_WRITE_WORDS):
            address, chunk = d_address(first), values[first - d : first - d + n]
            if n == 1:
                self._request(kind, 6, address, 1, lambda: self._modbus.write_register(
                    address, chunk[0], device_id=self.url.station))  # noqa: B023 - called within this iteration
            else:
                self._request(kind, 16, address, n, lambda: self._modbus.write_registers(
                    address, chunk, device_id=self.url.station))  # noqa: B023 - called within this iteration

    # ------------------------------------------------------------ session

    def connect(self) -> PlcStatus:
        """Open the link, check the program's mailbox version and pick up the sequence counters."""
        if not self._modbus.connect():
            raise PlcCommError(f"cannot open {self.url}")
        status = self.read_status()
        if status.version != MAILBOX_VERSION:
            raise PlcError(f"PLC program mailbox version {status.version}, expected {MAILBOX_VERSION}: "
                           "load hil/plc/program/scara_mailbox.il")
        self._seq = status.ack_seq
        self._heartbeat = self.read_words(FIELDS["pc_heartbeat"].d, 1)[0]
        return status

    def close(self) -> None:
        """Disarm the watchdog (a clean goodbye) and close the link; never raises."""
        try:
            if self._modbus.connected:
                self.write_words(FIELDS["heartbeat_timeout_ms"].d, [0], kind="disarm")
        except PlcCommError:
            pass
        self._modbus.close()

    def close_without_disarm(self) -> None:
        """Close the link and leave the watchdog armed, so it trips: for a PC side that is going away uncleanly."""
        self._modbus.close()

    def __enter__(self) -> PlcClient:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def configure(self, *, segment_ms: int, heartbeat_timeout_ms: int) -> None:
        """Set the segment time and arm the watchdog (heartbeat first, so it starts fresh)."""
        self.heartbeat()
        self.write_words(FIELDS["heartbeat_timeout_ms"].d, [heartbeat_timeout_ms, segment_ms], kind="configure")

    def heartbeat(self) -> None:
        """Change the PC heartbeat word."""
        self._heartbeat = (self._heartbeat + 1) & 0xFFFF
        self.write_words(FIELDS["pc_heartbeat"].d, [self._heartbeat], kind="heartbeat")
        now_s = time.monotonic()
        self.max_heartbeat_gap_s = max(self.max_heartbeat_gap_s, now_s - self._heartbeat_sent_s)
        self._heartbeat_sent_s = now_s

    def read_status(self) -> PlcStatus:
        """Read and decode the status block in one request, stamped with the PLC's answer time."""
        sent_s = time.monotonic()
        words = self.read_words(STATUS_FIRST, STATUS_WORDS, kind="status")
        received_s = time.monotonic()
        return PlcStatus.from_words(words, read_at_s=(sent_s + received_s) / 2.0,
                                    read_uncertainty_s=(received_s - sent_s) / 2.0)

    # ------------------------------------------------------------ commands

    def command(self, command: Command, *, arg: int = 0, count: int = 0, flags: int = 0,
                positions: Sequence[int] | np.ndarray = (0,) * AXES) -> PlcStatus:
        """Send one command (sequence number last, one FC16) and wait for its acknowledgement."""
        self._seq = self._seq % 0xFFFF + 1
        words = [int(command), arg, count, flags, *int32_to_words(positions), self._seq]
        sent_s = time.monotonic()
        self.write_words(COMMAND_FIRST, words, kind=command.name.lower())
        written_s = time.monotonic()
        self.command_at_s, self.command_uncertainty_s = (sent_s + written_s) / 2.0, (written_s - sent_s) / 2.0
        deadline = time.monotonic() + self._ack_timeout_s
        while True:
            status = self.read_status()
            if status.ack_seq == self._seq:
                break
            if time.monotonic() > deadline:
                raise PlcCommError(f"{command.name}: no acknowledgement within {self._ack_timeout_s:.1f} s")
            time.sleep(0.002)
        if status.cmd_result != CommandResult.ACCEPTED:
            raise PlcRejected(command, status.cmd_result, status)
        return status

    def write_table(self, bank: Bank, table: SegmentTable) -> None:
        """Download a table into a bank (it must fit)."""
        if table.n_segments > bank.segments:
            raise PlcError(f"{table.n_segments} segments do not fit bank {bank.index} ({bank.segments})")
        self.write_words(bank.d, table.words(), kind="table")

    def start(self, bank: Bank, table: SegmentTable, *, continues: bool = False,
              start_at_count: int | None = None, valve: bool | None = None) -> PlcStatus:
        """Run (or queue) a downloaded table; the acknowledging status carries its sequence number in `ack_seq`.

        `start_at_count` (at rest only): the PLC starts the table on the first scan where its belt encoder
        count has reached this value (a signed 32-bit difference, so right across the counter's wrap); the
        target goes out in its own request before the command. `valve`: the PLC switches its vacuum valve
        to this on the scan the table starts (None: leaves it)."""
        flags = START_CONTINUES if continues else 0
        if valve is not None:
            flags |= START_VALVE_ON if valve else START_VALVE_OFF
        if start_at_count is not None:
            target = (int(start_at_count) + 2**31) % 2**32 - 2**31
            self.write_words(FIELDS["cmd_start_count"].d, int32_to_words([target]), kind="start_count")
            flags |= START_AT_COUNT
        return self.command(Command.START, arg=bank.index, count=table.n_segments, flags=flags,
                            positions=table.start_counts)

    def stop(self) -> PlcStatus:
        """Ask for a ramped stop."""
        return self.command(Command.STOP)

    def reset(self) -> PlcStatus:
        """Clear a latched fault."""
        return self.command(Command.RESET)

    def set_position(self, counts: Sequence[int] | np.ndarray) -> PlcStatus:
        """Declare where the axes are (pulses); needs Disabled or Standstill."""
        return self.command(Command.SET_POSITION, positions=[int(c) for c in counts])

    def set_valve(self, on: bool) -> PlcStatus:
        """Switch the vacuum valve output."""
        return self.command(Command.VALVE, arg=int(bool(on)))
