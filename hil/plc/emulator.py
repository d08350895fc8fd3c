"""A PLC emulator: the mailbox program's semantics, served over Modbus TCP or serial RTU/ASCII.

`MailboxMachine` is the program: D/M/X/Y memory and the state machine, advanced by explicit
time, with no I/O. It is evaluated lazily: every request first advances the machine to the
current time, processing segment boundaries, the watchdog and stop ramps in time order, so what a
client reads is what a PLC scanning continuously would show.

`PlcEmulator` serves a machine with pymodbus. `EmulatorThread` runs one on its own event-loop
thread of this process; `EmulatorProcess` runs one in a process of its own (`python -m
hil.plc.emulator tcp|rtu`), as a real PLC is: its timing then owes nothing to the interpreter lock
of the process that runs the cell. Both take the plant's inputs and injected faults through the
same methods (`set_input`, `drop_pulses`, `stop_serving`).

`PlcEmulator` serves a machine with pymodbus. Like the real PLC it answers reads anywhere in the
X, Y, M and D ranges (unused elements read 0; X only with FC02); unlike it, a write outside the
mailbox's writable words gets ILLEGAL_ADDRESS, and a write into a segment bank that is running or
queued gets DEVICE_BUSY, so a driver bug shows up in tests. `EmulatorThread` runs one on its own
event-loop thread.

The machine is the ideal PLC: its scan takes no time (segments start exactly on their boundaries,
where the real program may start one up to a scan late within the pulse window), and a stop ramp
ends at its last segment that moves (the program also runs its trailing empty segments).
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import IO, Any, Literal

import numpy as np
from pymodbus import FramerType
from pymodbus.constants import ExcCodes
from pymodbus.server import ModbusSerialServer, ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from hil.plc.pulses import SegmentTable, pulse_frequencies_hz, stop_ramp_counts, table_problem
from hil.plc.registers import (
    AREAS,
    AXES,
    BANK_SEGMENTS,
    BANKS,
    FIELDS,
    IO_BY_NAME,
    MAILBOX_VERSION,
    MAX_SEGMENT_MS,
    SEGMENT_WORDS,
    START_CONTINUES,
    AxisState,
    Command,
    CommandResult,
    Fault,
    IoBit,
    Operand,
    int32_to_words,
    locate,
    words_to_int32,
    writable_ranges,
)

D_WORDS = 12000
BIT_COUNTS = {"X": 256, "Y": 256, "M": 4096}


class WriteRefused(Exception):
    """A write the emulator answers with a Modbus exception."""

    def __init__(self, code: ExcCodes, message: str):
        super().__init__(message)
        self.code = code


@dataclass
class _Chunk:
    """A table being executed or waiting: a START's bank contents, or the segments of a stop ramp."""

    seq: int
    bank: int | None
    counts: np.ndarray
    frequencies_hz: np.ndarray
    segment_s: float
    expected_start: np.ndarray
    continues: bool

    @property
    def n_segments(self) -> int:
        return len(self.counts)


def _emitted(count: np.ndarray, frequency_hz: np.ndarray, elapsed_s: float) -> np.ndarray:
    """Pulses a train of `count` at `frequency_hz` has sent `elapsed_s` after it began."""
    # The microsecond of slack keeps float time arithmetic from losing a pulse at a segment's end.
    sent = np.minimum(np.abs(count), np.floor(frequency_hz * (max(elapsed_s, 0.0) + 1e-6)).astype(np.int64))
    return np.sign(count) * sent


class MailboxMachine:
    """The PLC program's mailbox semantics on emulated PLC memory; time is passed in, never read."""

    def __init__(self, *, now_s: float, scan_s: float = 0.001, vacuum_delay_s: float = 0.05):
        self.d = np.zeros(D_WORDS, dtype=np.uint16)
        self.bits = {device: np.zeros(n, dtype=bool) for device, n in BIT_COUNTS.items()}
        self.scan_s = scan_s
        self.vacuum_delay_s = vacuum_delay_s
        self.now_s = now_s
        self._t0_s = now_s
        self._position = np.zeros(AXES, dtype=np.int64)  # at the start of the current segment
        self._run: _Chunk | None = None
        self._segment = 0
        self._segment_start_s = now_s
        self._queue: _Chunk | None = None
        self._ramping = False
        self._stop_pending = False
        self._state = AxisState.DISABLED
        self._fault = Fault.NONE
        self._referenced = False
        self._valve = False
        self._valve_changed_s = now_s - vacuum_delay_s
        self._vacuum_override: bool | None = None
        self._estop_ok = True
        self._heartbeat_changed_s = now_s
        #: Longest time the PC heartbeat stood still while the watchdog was armed (s).
        self.max_heartbeat_gap_s = 0.0
        self._last_cmd_seq = 0
        self._done_seq = 0
        self.started_at_s: float | None = None  # when the last immediate START began pulsing
        self._set("version", MAILBOX_VERSION)
        self._mirror()

    # ------------------------------------------------------------ memory

    def _get(self, name: str, index: int = 0) -> int:
        field = FIELDS[name]
        d = field.element(index)
        if field.words == 2:
            return int(words_to_int32(self.d[d : d + 2])[0])
        return int(self.d[d])

    def _get_axes(self, name: str) -> np.ndarray:
        field = FIELDS[name]
        return words_to_int32(self.d[field.d : field.last + 1])

    def _set(self, name: str, value: int, index: int = 0) -> None:
        field = FIELDS[name]
        d = field.element(index)
        if field.words == 2:
            self.d[d : d + 2] = int32_to_words([value])
        else:
            self.d[d] = int(value) & 0xFFFF

    def _set_bit(self, pin: str, value: bool) -> None:
        operand = Operand.parse(IO_BY_NAME[pin].operand)
        self.bits[operand.device][operand.number] = value

    def read_words(self, d: int, count: int, now_s: float) -> list[int]:
        """Registers D`d`.. after advancing to `now_s`."""
        self.advance(now_s)
        return [int(w) for w in self.d[d : d + count]]

    def write_words(self, d: int, values: list[int], now_s: float) -> None:
        """A PC write of D`d`..; raises WriteRefused outside the writable words or into a busy bank."""
        self.advance(now_s)
        last = d + len(values) - 1
        if not any(first <= d and last <= end for first, end in writable_ranges()):
            raise WriteRefused(ExcCodes.ILLEGAL_ADDRESS, f"D{d}..D{last} is not writable")
        for bank in BANKS:
            if d <= bank.last and last >= bank.d and self.bank_busy(bank.index):
                raise WriteRefused(ExcCodes.DEVICE_BUSY, f"bank {bank.index} is running or queued")
        heartbeat = self._get("pc_heartbeat")
        self.d[d : last + 1] = values
        if self._get("pc_heartbeat") != heartbeat:
            if self._get("heartbeat_timeout_ms") and self._fault == Fault.NONE:
                self.max_heartbeat_gap_s = max(self.max_heartbeat_gap_s, now_s - self._heartbeat_changed_s)
            self._heartbeat_changed_s = now_s
        if self._get("cmd_seq") != self._last_cmd_seq:
            self._command(now_s)
        self._mirror()

    def bank_busy(self, index: int) -> bool:
        """True while bank `index` is being executed or queued."""
        return any(chunk is not None and chunk.bank == index for chunk in (self._run, self._queue))

    # ------------------------------------------------------------ inputs

    def set_input(self, name: Literal["vacuum_switch", "estop_ok"], value: bool | None, now_s: float) -> None:
        """Drive an input: the E-stop circuit, or the vacuum switch (None: it follows the valve again)."""
        self.advance(now_s)
        if name == "estop_ok":
            self._estop_ok = bool(value)
            if not self._estop_ok:
                self._emergency_stop()
        else:
            self._vacuum_override = value
        self._mirror()

    def _vacuum(self) -> bool:
        if self._vacuum_override is not None:
            return self._vacuum_override
        settled = self.now_s - self._valve_changed_s >= self.vacuum_delay_s
        return self._valve if settled else not self._valve

    # ------------------------------------------------------------ time

    def position(self) -> np.ndarray:
        """Current commanded position per axis (pulses), at the last advanced time."""
        if self._run is None:
            return self._position.copy()
        elapsed = self.now_s - self._segment_start_s
        k = self._segment
        return self._position + _emitted(self._run.counts[k], self._run.frequencies_hz[k], elapsed)

    def drop_pulses(self, axis: int, count: int) -> None:
        """Lose `count` pulses on `axis` (a pulse output fault): the counter no longer matches the commands."""
        self._position[axis] -= count
        self._mirror()

    @property
    def state(self) -> AxisState:
        """The axes' state (all four move in lockstep)."""
        return self._state

    @property
    def fault(self) -> Fault:
        """The latched fault."""
        return self._fault

    def advance(self, now_s: float) -> None:
        """Run the program up to `now_s`: segment boundaries, watchdog, stop ramps, in time order."""
        now_s = max(now_s, self.now_s)
        while True:
            trip_s = self._watchdog_trip_s()
            end_s = self._segment_start_s + self._run.segment_s if self._run is not None else None
            if trip_s is not None and trip_s <= now_s and (end_s is None or trip_s < end_s):
                self.now_s = trip_s
                self._latch(Fault.WATCHDOG)
                continue
            if end_s is None or end_s > now_s:
                break
            self.now_s = end_s
            self._finish_segment(end_s)
        self.now_s = now_s
        self._mirror()

    def _watchdog_trip_s(self) -> float | None:
        timeout_ms = self._get("heartbeat_timeout_ms")
        if timeout_ms == 0 or self._fault != Fault.NONE:
            return None
        return self._heartbeat_changed_s + timeout_ms / 1000.0

    def _finish_segment(self, t_s: float) -> None:
        run = self._run
        assert run is not None  # `advance` finishes segments of a running table only
        last = run.counts[self._segment]
        self._position = self._position + last
        self._segment += 1
        self._segment_start_s = t_s
        if self._stop_pending:
            self._begin_ramp(last)
            return
        if self._segment < run.n_segments:
            return
        if not self._ramping:
            self._done_seq = run.seq
        if self._ramping or (self._queue is None and not run.continues):
            self._settle()
        elif self._queue is None:
            self._latch(Fault.UNDERRUN)
            self._begin_ramp(last)
        elif np.any(self._queue.expected_start != self._position):
            self._queue = None
            self._latch(Fault.POSITION_MISMATCH)
            self._begin_ramp(last)
        else:
            self._run, self._queue, self._segment = self._queue, None, 0

    def _begin_ramp(self, last_counts: np.ndarray) -> None:
        self._stop_pending = False
        self._queue = None
        ramp = stop_ramp_counts(last_counts)
        moving_rows = np.flatnonzero(np.any(ramp != 0, axis=1))
        if not len(moving_rows):
            self._settle()
            return
        ramp = ramp[: moving_rows[-1] + 1]
        run = self._run
        assert run is not None  # a ramp follows a running table
        segment_ms = round(run.segment_s * 1000)
        self._run = _Chunk(0, None, ramp, pulse_frequencies_hz(ramp, segment_ms), run.segment_s,
                           self._position.copy(), continues=False)
        self._segment = 0
        self._ramping = True
        self._state = AxisState.STOPPING

    def _settle(self) -> None:
        self._run, self._queue, self._segment = None, None, 0
        self._ramping = self._stop_pending = False
        self._state = AxisState.ERROR_STOP if self._fault != Fault.NONE else AxisState.STANDSTILL

    def _latch(self, fault: Fault) -> None:
        if self._fault == Fault.NONE:
            self._fault = fault
        if self._run is not None and not self._ramping:
            self._stop_pending = True
            self._queue = None
            self._state = AxisState.STOPPING
        elif self._run is None:
            self._state = AxisState.ERROR_STOP

    def _emergency_stop(self) -> None:
        self._position = self.position()
        self._run, self._queue, self._segment = None, None, 0
        self._ramping = self._stop_pending = False
        self._referenced = False
        if self._fault == Fault.NONE:
            self._fault = Fault.ESTOP
        self._state = AxisState.ERROR_STOP

    # ------------------------------------------------------------ commands

    def _command(self, now_s: float) -> None:
        seq = self._get("cmd_seq")
        self._last_cmd_seq = seq
        handlers: dict[int, Callable[[float], CommandResult]] = {
            Command.START: self._start,
            Command.STOP: self._stop,
            Command.RESET: self._reset,
            Command.SET_POSITION: self._set_position,
            Command.VALVE: self._valve_command,
        }
        handler = handlers.get(self._get("cmd_code"))
        result = handler(now_s) if handler else CommandResult.UNKNOWN_COMMAND
        self._set("cmd_result", result)
        self._set("ack_seq", seq)

    def _start(self, now_s: float) -> CommandResult:
        # The checks run in the program's order, so both give the same answer to a bad START.
        bank, count, flags = self._get("cmd_arg"), self._get("cmd_count"), self._get("cmd_flags")
        segment_ms = self._get("segment_ms")
        if (bank >= len(BANKS) or not 1 <= count <= BANK_SEGMENTS or flags & ~START_CONTINUES
                or not 1 <= segment_ms <= MAX_SEGMENT_MS):
            return CommandResult.BAD_ARGUMENT
        if (self._fault != Fault.NONE or self._ramping or self._stop_pending
                or self._state not in (AxisState.STANDSTILL, AxisState.DISCRETE_MOTION)):
            return CommandResult.NOT_READY
        running = self._run
        if running is not None and self._queue is not None:
            return CommandResult.QUEUE_FULL
        if running is not None and (running.bank == bank or running.segment_s != segment_ms / 1000.0):
            return CommandResult.BAD_ARGUMENT
        first = BANKS[bank].d
        table = SegmentTable.from_words(
            self.d[first : first + count * SEGMENT_WORDS], start_counts=np.zeros(AXES), segment_ms=segment_ms
        )
        if table_problem(table.counts, table.frequencies_hz, segment_ms) is not None:
            return CommandResult.BAD_TABLE
        chunk = _Chunk(self._get("cmd_seq"), bank, table.counts, table.frequencies_hz, segment_ms / 1000.0,
                       self._get_axes("cmd_position"), bool(flags & START_CONTINUES))
        if running is not None:
            self._queue = chunk
            return CommandResult.ACCEPTED
        if np.any(chunk.expected_start != self._position):
            return CommandResult.POSITION_MISMATCH
        self._run, self._segment, self._segment_start_s = chunk, 0, now_s
        self._state = AxisState.DISCRETE_MOTION
        self.started_at_s = now_s
        return CommandResult.ACCEPTED

    def _stop(self, now_s: float) -> CommandResult:
        if self._run is not None and not self._ramping:
            self._stop_pending = True
            self._queue = None
            self._state = AxisState.STOPPING
        return CommandResult.ACCEPTED

    def _reset(self, now_s: float) -> CommandResult:
        if self._run is not None or not self._estop_ok:
            return CommandResult.NOT_READY
        self._fault = Fault.NONE
        self._heartbeat_changed_s = now_s
        self._state = AxisState.STANDSTILL if self._referenced else AxisState.DISABLED
        return CommandResult.ACCEPTED

    def _set_position(self, now_s: float) -> CommandResult:
        if self._run is not None or self._state not in (AxisState.DISABLED, AxisState.STANDSTILL):
            return CommandResult.NOT_READY
        self._position = self._get_axes("cmd_position")
        self._referenced = True
        self._state = AxisState.STANDSTILL
        return CommandResult.ACCEPTED

    def _valve_command(self, now_s: float) -> CommandResult:
        on = self._get("cmd_arg")
        if on not in (0, 1):
            return CommandResult.BAD_ARGUMENT
        if bool(on) != self._valve:
            self._valve = bool(on)
            self._valve_changed_s = now_s
        return CommandResult.ACCEPTED

    # ------------------------------------------------------------ status mirror

    def _mirror(self) -> None:
        running = self._run is not None and not self._ramping
        vacuum = self._vacuum()
        io = (IoBit.VALVE if self._valve else 0) | (IoBit.VACUUM if vacuum else 0)
        io |= (IoBit.ESTOP_OK if self._estop_ok else 0) | (IoBit.QUEUED if self._queue is not None else 0)
        self._set("plc_heartbeat", int((self.now_s - self._t0_s) / self.scan_s))
        self._set("fault", self._fault)
        self._set("done_seq", self._done_seq)
        self._set("running_seq", self._run.seq if running and self._run is not None else 0)
        self._set("segment_index", self._segment if self._run is not None else 0)
        self._set("io", int(io))
        self._set("queued_seq", self._queue.seq if self._queue is not None else 0)
        for axis, count in enumerate(self.position()):
            self._set("position", int(count), axis)
            self._set("axis_state", self._state, axis)
            self._set("axis_error", self._fault, axis)
        self._set_bit("vacuum_valve", self._valve)
        self._set_bit("vacuum_switch", vacuum)
        self._set_bit("estop_ok", self._estop_ok)


# ---------------------------------------------------------------- the Modbus server

_BIT_FUNCTIONS = (1, 2, 5, 15)


def _simdata() -> tuple[list[SimData], list[SimData], list[SimData], list[SimData]]:
    """pymodbus blocks spanning the served areas; every value is filled in by the action callback."""
    def bit_area(device: str) -> list[SimData]:
        return [SimData(a.base, values=[False] * (a.last - a.first + 1), datatype=DataType.BITS)
                for a in AREAS if a.device == device]

    coils = bit_area("Y") + bit_area("M")
    discrete = bit_area("X") + bit_area("Y") + bit_area("M")
    holding = [SimData(a.base, count=a.last - a.first + 1, values=0, datatype=DataType.REGISTERS)
               for a in AREAS if a.device == "D"]
    no_input_registers = [SimData(0, count=1, datatype=DataType.INVALID)]
    return coils, discrete, holding, no_input_registers


class PlcEmulator:
    """A MailboxMachine behind a pymodbus server (TCP or serial), built inside the running event loop."""

    def __init__(self, *, station: int = 1, scan_s: float = 0.001, vacuum_delay_s: float = 0.05,
                 clock: Callable[[], float] | None = None):
        self.station = station
        self._scan_s = scan_s
        self._vacuum_delay_s = vacuum_delay_s
        self._clock = clock
        self.machine: MailboxMachine | None = None
        self._server: ModbusTcpServer | ModbusSerialServer | None = None

    def now_s(self) -> float:
        """The emulator's clock (the event loop's monotonic time unless one was given)."""
        return self._clock() if self._clock else asyncio.get_running_loop().time()

    def _device(self, station: int) -> SimDevice:
        self.machine = MailboxMachine(now_s=self.now_s(), scan_s=self._scan_s, vacuum_delay_s=self._vacuum_delay_s)
        return SimDevice(id=station, simdata=_simdata(), action=self._action)

    async def start_tcp(self, host: str = "127.0.0.1", port: int = 5020) -> tuple[str, int]:
        """Serve Modbus TCP; returns the bound (host, port), so port 0 picks a free one."""
        # Unit id 0 in pymodbus's simulator answers every unit id, as a DVPEN01 gateway does.
        self._server = ModbusTcpServer(self._device(0), address=(host, port))
        await self._server.serve_forever(background=True)
        # A listening pymodbus server keeps its asyncio.Server (which has sockets) as its transport.
        return self._server.transport.sockets[0].getsockname()[:2]  # type: ignore[attr-defined]

    async def start_serial(self, port: str, *, framer: Literal["rtu", "ascii"] = "rtu", baudrate: int = 115200,
                           bytesize: int = 8, parity: str = "N", stopbits: int = 1) -> None:
        """Serve Modbus RTU or ASCII on a serial port as station `station`."""
        self._server = ModbusSerialServer(
            self._device(self.station), framer=FramerType(framer), port=port, baudrate=baudrate,
            bytesize=bytesize, parity=parity, stopbits=stopbits,
        )
        await self._server.serve_forever(background=True)

    async def stop(self) -> None:
        """Stop serving; the machine keeps its state."""
        if self._server is not None:
            await self._server.shutdown()
            self._server = None

    async def _action(self, function_code: int, start_address: int, address: int, count: int,
                      registers: list[int], set_values: list[int] | list[bool] | None) -> ExcCodes | None:
        now_s = self.now_s()
        machine = self.machine
        assert machine is not None  # made with the server's device, before any request
        if function_code in _BIT_FUNCTIONS:
            if set_values is not None:
                return ExcCodes.ILLEGAL_ADDRESS
            machine.advance(now_s)
            self._fill_bits(start_address, address, count, registers)
            return None
        d = self._d_number(address)
        if set_values is not None:
            try:
                machine.write_words(d, [int(v) for v in set_values], now_s)
            except WriteRefused as refused:
                return refused.code
            return None
        offset = address - start_address
        registers[offset : offset + count] = machine.read_words(d, count, now_s)
        return None

    @staticmethod
    def _d_number(address: int) -> int:
        # pymodbus has already refused addresses outside the D blocks.
        place = locate(address, bits=False)
        assert place is not None
        return place[1]

    def _fill_bits(self, start_address: int, address: int, count: int, registers: list[int]) -> None:
        # Bit blocks hold 16 bits per register. Every served area starts on a multiple of 16, so
        # the 16 bits of one register always belong to one area.
        machine = self.machine
        assert machine is not None  # see `_action`
        first = address // 16 - start_address
        for r in range(first, first + count):
            place = locate((start_address + r) * 16, bits=True)
            word = 0
            if place is not None and place[0] in BIT_COUNTS:
                device, number = place
                bits = machine.bits[device][number : number + 16]
                word = int(np.packbits(bits, bitorder="little").view("<u2")[0]) if len(bits) == 16 else 0
            registers[r] = word


class EmulatorThread:
    """A PlcEmulator on its own event-loop thread: a context manager that stops everything on exit."""

    def __init__(self, emulator: PlcEmulator, start: Callable[[PlcEmulator], Any], url: Callable[[Any], str]):
        self.emulator = emulator
        self._start = start
        self._url = url
        self.url = ""
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="plc-emulator", daemon=True)

    @classmethod
    def tcp(cls, host: str = "127.0.0.1", port: int = 0, **emulator_options) -> EmulatorThread:
        """An emulator serving Modbus TCP (port 0: a free port); `url` is its `tcp://` address."""
        return cls(PlcEmulator(**emulator_options), lambda emu: emu.start_tcp(host, port),
                   lambda bound: f"tcp://{bound[0]}:{bound[1]}")

    @classmethod
    def serial(cls, port: str, *, framer: Literal["rtu", "ascii"] = "rtu", baudrate: int = 115200,
               **emulator_options) -> EmulatorThread:
        """An emulator serving Modbus RTU/ASCII 8N1 on `port`; `url` is the matching client URL."""
        emulator = PlcEmulator(**emulator_options)
        return cls(emulator, lambda emu: emu.start_serial(port, framer=framer, baudrate=baudrate),
                   lambda _: f"{framer}://{port}?baud={baudrate}&parity=N&bytesize=8&stopbits=1&station={emulator.station}")

    def start(self) -> EmulatorThread:
        """Start the loop thread and the server; returns self."""
        self._thread.start()
        bound = asyncio.run_coroutine_threadsafe(self._start(self.emulator), self._loop).result(timeout=10)
        self.url = self._url(bound)
        return self

    def call(self, fn: Callable[[MailboxMachine, float], Any]) -> Any:
        """Run `fn(machine, now_s)` on the emulator's thread (after advancing it) and return its result."""
        async def run():
            now_s = self.emulator.now_s()
            machine = self.emulator.machine
            assert machine is not None  # the server has started
            machine.advance(now_s)
            return fn(machine, now_s)

        return asyncio.run_coroutine_threadsafe(run(), self._loop).result(timeout=10)

    def stop_serving(self) -> None:
        """Close the server and its connections, keeping the machine (a cable pulled at the PLC)."""
        asyncio.run_coroutine_threadsafe(self.emulator.stop(), self._loop).result(timeout=10)

    def set_input(self, name: Literal["vacuum_switch", "estop_ok"], value: bool | None) -> None:
        """Drive an input of the emulated PLC (see `MailboxMachine.set_input`)."""
        self.call(lambda machine, now: machine.set_input(name, value, now))

    def drop_pulses(self, axis: int, count: int) -> None:
        """Lose `count` pulses on `axis` (see `MailboxMachine.drop_pulses`)."""
        self.call(lambda machine, now: machine.drop_pulses(axis, count))

    def observed(self) -> dict:
        """What the PLC saw: its longest heartbeat gap (s) and its latched fault."""
        return self.call(lambda machine, now: {"max_heartbeat_gap_s": machine.max_heartbeat_gap_s,
                                               "fault": machine.fault.name})

    def close(self) -> None:
        """Stop the server, the loop and the thread."""
        if self._thread.is_alive():
            self.stop_serving()
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=10)
        self._loop.close()

    def __enter__(self) -> EmulatorThread:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


class EmulatorProcess:
    """A PLC emulator in a process of its own (`tcp`, or `rtu` through a pty pair of its own); a context manager.

    `url` is the client's address. Inputs and faults go to it as JSON lines on its standard input;
    `seen` holds what it saw (longest heartbeat gap, latched fault), read when it is closed."""

    def __init__(self, transport: Literal["tcp", "rtu"] = "tcp"):
        if transport not in ("tcp", "rtu"):
            raise ValueError(f"transport must be tcp or rtu, got {transport!r}")
        self.transport = transport
        self.url = ""
        self.seen: dict = {}
        self._process: subprocess.Popen[str] | None = None
        self._commands: IO[str] | None = None
        self._answers: IO[str] | None = None
        self._lock = threading.Lock()

    def start(self) -> EmulatorProcess:
        """Start the process and wait for its URL; returns self."""
        self._process = subprocess.Popen([sys.executable, "-m", "hil.plc.emulator", self.transport],  # noqa: S603
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self._commands, self._answers = self._process.stdin, self._process.stdout
        assert self._commands is not None and self._answers is not None  # both piped above
        self.url = self._answers.readline().strip()
        if "://" not in self.url:
            self._process.kill()
            raise RuntimeError(f"the emulator process did not start (said {self.url!r})")
        return self

    def _ask(self, op: str, **args) -> Any:
        if self._commands is None or self._answers is None:
            raise RuntimeError("the emulator process is not started")
        with self._lock:
            self._commands.write(json.dumps({"op": op, **args}) + "\n")
            self._commands.flush()
            return json.loads(self._answers.readline())

    def set_input(self, name: Literal["vacuum_switch", "estop_ok"], value: bool | None) -> None:
        """Drive an input of the emulated PLC."""
        self._ask("set_input", name=name, value=value)

    def drop_pulses(self, axis: int, count: int) -> None:
        """Lose `count` pulses on `axis`."""
        self._ask("drop_pulses", axis=axis, count=count)

    def stop_serving(self) -> None:
        """Close the server and its connections, keeping the machine (a cable pulled at the PLC)."""
        self._ask("stop_serving")

    def observed(self) -> dict:
        """What the PLC saw so far: its longest heartbeat gap (s) and its latched fault."""
        return self._ask("observed")

    def close(self) -> None:
        """Read what it saw, then end the process; safe twice."""
        if self._process is None or self._process.poll() is not None:
            return
        try:
            self.seen = self.observed()
            if self._commands is not None:
                self._commands.close()
            self._process.wait(timeout=10)
        except (OSError, ValueError, subprocess.TimeoutExpired):
            self._process.kill()
            self._process.wait()

    def __enter__(self) -> EmulatorProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


def _serve_commands(emulator: EmulatorThread, url: str) -> None:
    """The emulator process: print the URL, then answer one JSON line per command until stdin closes."""
    print(url, flush=True)
    for line in sys.stdin:
        command = json.loads(line)
        op = command.pop("op")
        answer = getattr(emulator, op)(**command) or {}  # set_input, drop_pulses, stop_serving, observed
        print(json.dumps(answer), flush=True)


def _main(transport: str) -> None:
    from hil.plc.pty import PtyPair  # the pty null-modem: only this process needs it

    if transport == "tcp":
        with EmulatorThread.tcp() as emulator:
            _serve_commands(emulator, emulator.url)
    else:
        with PtyPair() as pty, EmulatorThread.serial(pty.b_path) as emulator:
            _serve_commands(emulator, emulator.url.replace(pty.b_path, pty.a_path))


if __name__ == "__main__":
    _main(sys.argv[1])
