"""A PLC emulator: the mailbox program's semantics, served over Modbus TCP or serial RTU/ASCII.

`MailboxMachine` is the program: D/M/X/Y memory and the state machine (its axes' motion in
`hil.plc.segment_engine.SegmentEngine`), advanced by explicit time, with no I/O. It is evaluated
lazily: every request first advances the machine to the current time, processing segment
boundaries, the watchdog and stop ramps in time order, so what a client reads is what a PLC
scanning continuously would show.

`PlcEmulator` serves a PLC through `hil.plc.modbus_server` (pymodbus only frames there): by
default the soft PLC (`hil.plc.softplc.SoftPlc`) executing the shipped instruction list
`program/scara_mailbox.il`, so the tests run the program the PLC runs; with `program=None` this
module's `MailboxMachine`, the reference model the program is tested against
(tests/test_plc_differential.py).
`EmulatorThread` runs one on its own event-loop thread of this process; `EmulatorProcess` runs
one in a process of its own (`python -m hil.plc.emulator tcp|rtu`), as a real PLC is: its timing
then owes nothing to the interpreter lock of the process that runs the cell. Both take the
plant's inputs and injected faults through the same methods (`set_input`, `drop_pulses`,
`stop_serving`), and the belt encoder's input the same way (`count_encoder`, `run_encoder`).

Like the real PLC it answers reads anywhere in the S, X, Y, T, M, C and D ranges (unused elements
read 0; X only with FC02; T and C values with FC03 at the Delta addresses); unlike it, a write
outside the mailbox's writable words gets ILLEGAL_ADDRESS, and a write into a segment bank that
is running or queued gets DEVICE_BUSY, so a driver bug shows up in tests.

The machine is the ideal PLC: its scan takes no time (segments start exactly on their boundaries,
where the real program may start one up to a scan late within the pulse window), and a stop ramp
ends at its last segment that moves (the program also runs its trailing empty segments).
"""

from __future__ import annotations

import asyncio
import json
import logging
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np
from pymodbus.constants import ExcCodes

from hil.plc.modbus_server import DEFAULT_IDLE_TIMEOUT_S, ModbusServer, PlcMemory, WriteRefused
from hil.plc.pulses import SegmentTable, bad_pairs, stop_ramp_counts, table_problem
from hil.plc.registers import (
    AXES,
    AXIS_NAMES,
    BANK_SEGMENTS,
    BANKS,
    BELT_ENCODER,
    CHECK_PAIRS_PER_SCAN,
    COMMAND_FIRST,
    FIELDS,
    IO_BY_NAME,
    MAILBOX_VERSION,
    MAX_SEGMENT_MS,
    SEGMENT_WORDS,
    START_AT_COUNT,
    START_CONTINUES,
    START_FLAGS,
    START_VALVE_OFF,
    START_VALVE_ON,
    AxisState,
    Command,
    CommandResult,
    Fault,
    IoBit,
    Operand,
    int32_to_words,
    words_to_int32,
    writable_ranges,
)
from hil.plc.segment_engine import BeltTrigger, Chunk, SegmentEngine
from hil.plc.softplc import PROGRAM_PATH, SoftPlc
from hil.plc.softplc_memory import EncoderInput, VacuumCup

D_WORDS = 12000
SCAN_TICK_S = 0.005  # how often an idle emulator catches its soft PLC up with the clock
BIT_COUNTS = {"X": 256, "Y": 256, "M": 4096}
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
# The program times the watchdog with a 1 ms timer that counts to 32767; a longer time is that long.
TIMER_MAX_MS = 32767
TIE_S = 1e-9  # events this close together happen in one scan, in the program's order
_VALVE_FLAGS = START_VALVE_OFF | START_VALVE_ON


def newer_seq(seq: int, last: int) -> bool:
    """True when command sequence number `seq` is ahead of `last` by 1..32767 (modulo 65536); 0 never is."""
    return seq != 0 and 0 < (seq - last) % 65536 < 32768

log = logging.getLogger(__name__)


def _out_of_range(start: np.ndarray, counts: np.ndarray) -> tuple[int, int] | None:
    """(axis, pulses) of a position outside int32 that a table from `start` can reach, or None.

    Counted are the end of every segment and of the stop ramp a stop or fault in it would add."""
    ends = start[None, :] + np.cumsum(counts, axis=0)
    ramps = np.array([stop_ramp_counts(row).sum(axis=0) for row in counts]).reshape(ends.shape)
    for reached in (ends, ends + ramps):
        bad = np.argwhere((reached < INT32_MIN) | (reached > INT32_MAX))
        if len(bad):
            k, axis = bad[0]
            return int(axis), int(reached[k, axis])
    return None


class _MailboxWords:
    """The model's D words and X/Y/M bits, read and written by their names in the register map."""

    def __init__(self) -> None:
        self.d = np.zeros(D_WORDS, dtype=np.uint16)
        self.bits = {device: np.zeros(n, dtype=bool) for device, n in BIT_COUNTS.items()}

    def get(self, name: str, index: int = 0) -> int:
        """Field `name` (element `index`), a 32-bit one signed."""
        field = FIELDS[name]
        d = field.element(index)
        if field.words == 2:
            return int(words_to_int32(self.d[d : d + 2])[0])
        return int(self.d[d])

    def get_axes(self, name: str) -> np.ndarray:
        """The per-axis 32-bit field `name`, signed."""
        field = FIELDS[name]
        return words_to_int32(self.d[field.d : field.last + 1])

    def set(self, name: str, value: int, index: int = 0) -> None:
        """Store `value` in field `name` (element `index`)."""
        field = FIELDS[name]
        d = field.element(index)
        if field.words == 2:
            # Like the PLC's 32-bit registers, wrap rather than fail: START refuses tables that
            # would leave the range, so only an injected fault (drop_pulses) can get here.
            self.d[d : d + 2] = int32_to_words([(int(value) - INT32_MIN) % 2**32 + INT32_MIN])
        else:
            self.d[d] = int(value) & 0xFFFF

    def set_bit(self, pin: str, value: bool) -> None:
        """Set the X/Y bit of I/O pin `pin`."""
        operand = Operand.parse(IO_BY_NAME[pin].operand)
        self.bits[operand.device][operand.number] = value

    def start_table(self) -> SegmentTable:
        """The table a START's words name (its bank's first `cmd_count` segments)."""
        bank, count, segment_ms = self.get("cmd_arg"), self.get("cmd_count"), self.get("segment_ms")
        first = BANKS[bank].d
        return SegmentTable.from_words(
            self.d[first : first + count * SEGMENT_WORDS], start_counts=np.zeros(AXES), segment_ms=segment_ms
        )

    def check_scans(self, axes: SegmentEngine, pairs_per_scan: int | None) -> int:
        """Scans after this one the program takes to check a START's table: none at rest (one long
        scan), else `pairs_per_scan` pairs per scan up to the first bad one (None: no time at all)."""
        if axes.run is None or pairs_per_scan is None or self.start_refusal(axes) is not None:
            return 0
        table = self.start_table()
        bad = np.flatnonzero(bad_pairs(table.counts, table.frequencies_hz, self.get("segment_ms")))
        pairs = int(bad[0]) + 1 if len(bad) else table.counts.size
        return -(-pairs // pairs_per_scan) - 1

    def start_refusal(self, axes: SegmentEngine) -> CommandResult | None:
        """The answer to a START from its words and the axes' state alone, or None when its table decides."""
        get = self.get
        bank, count, flags, segment_ms = get("cmd_arg"), get("cmd_count"), get("cmd_flags"), get("segment_ms")
        if (bank >= len(BANKS) or not 1 <= count <= BANK_SEGMENTS or flags & ~START_FLAGS
                or flags & _VALVE_FLAGS == _VALVE_FLAGS or not 1 <= segment_ms <= MAX_SEGMENT_MS):
            return CommandResult.BAD_ARGUMENT
        refusal = axes.not_ready(bank, segment_ms)
        if refusal is None and axes.waiting and flags & START_AT_COUNT:
            return CommandResult.BAD_ARGUMENT  # one target: none queues behind a chunk waiting for its count
        return refusal


class MailboxMachine:
    """The PLC program's mailbox semantics on emulated PLC memory; time is passed in, never read."""

    def __init__(self, *, now_s: float, scan_s: float = 0.001, vacuum_delay_s: float = 0.05):
        self._words = _MailboxWords()
        self.d, self.bits = self._words.d, self._words.bits
        self.scan_s = scan_s
        self.now_s = now_s
        self._t0_s = now_s
        self._axes = SegmentEngine(now_s=now_s)
        self._cup = VacuumCup(vacuum_delay_s)
        self._estop_ok = True
        # The belt encoder's A/B input; the program counts every edge (x4) from its first scan on.
        self._encoder = EncoderInput()
        self._heartbeat_changed_s = now_s
        #: Longest time the PC heartbeat stood still while the watchdog was armed (s).
        self.max_heartbeat_gap_s = 0.0
        self._last_cmd_seq = 0
        self._timeout_set_s = now_s
        #: (count, frequency) pairs of a START's table the program checks per scan while a chunk runs
        #: (None: the check takes no time, an ideal PLC).
        self.check_pairs_per_scan: int | None = CHECK_PAIRS_PER_SCAN
        # (when, seq): a queued START's table check ends then; seq None: a command written meanwhile runs then.
        self._pending: tuple[float, int | None] | None = None
        self._start_words = np.zeros(0, dtype=np.uint16)  # the pending START's command words
        self.started_at_s: float | None = None  # when the last START at rest began pulsing
        self._trigger = BeltTrigger(t0_s=now_s, scan_s=scan_s)  # a START at a belt count
        self._words.set("version", MAILBOX_VERSION)
        self._mirror()

    # ------------------------------------------------------------ memory

    def read_words(self, d: int, count: int, now_s: float) -> list[int]:
        """Registers D`d`.. after advancing to `now_s`."""
        self.advance(now_s)
        return [int(w) for w in self.d[d : d + count]]

    def write_words(self, d: int, values: list[int], now_s: float) -> None:
        """A PC write of D`d`..; raises WriteRefused outside the writable words or into a busy bank."""
        last = d + len(values) - 1
        # The program reads its command words after its watchdog, everything else before.
        self.advance(now_s, before_rank=1 if d <= FIELDS["cmd_seq"].d and last >= COMMAND_FIRST else 0)
        if not any(first <= d and last <= end for first, end in writable_ranges()):
            raise WriteRefused(ExcCodes.ILLEGAL_ADDRESS, f"D{d}..D{last} is not writable")
        for bank in BANKS:
            if d <= bank.last and last >= bank.d and self.bank_busy(bank.index):
                raise WriteRefused(ExcCodes.DEVICE_BUSY, f"bank {bank.index} is running or queued")
        heartbeat, timeout_ms = self._words.get("pc_heartbeat"), self._words.get("heartbeat_timeout_ms")
        self.d[d : last + 1] = values
        if self._words.get("heartbeat_timeout_ms") != timeout_ms:
            self._timeout_set_s = now_s  # the watchdog cannot have tripped before its time was set
        if self._words.get("pc_heartbeat") != heartbeat:
            if self._words.get("heartbeat_timeout_ms") and self._axes.fault == Fault.NONE:
                self.max_heartbeat_gap_s = max(self.max_heartbeat_gap_s, now_s - self._heartbeat_changed_s)
            self._heartbeat_changed_s = now_s
        if self._pending is None and newer_seq(self._words.get("cmd_seq"), self._last_cmd_seq):
            self._command(now_s)
        self._mirror()

    def bank_busy(self, index: int) -> bool:
        """True while bank `index` is being executed or queued."""
        return self._axes.holds(index)

    # ------------------------------------------------------------ inputs

    def set_input(self, name: Literal["vacuum_switch", "estop_ok"], value: bool | None, now_s: float) -> None:
        """Drive an input: the E-stop circuit, or the vacuum switch (None: it follows the valve again)."""
        self.advance(now_s, before_rank=0)
        if name == "estop_ok":
            self._estop_ok = bool(value)
            if not self._estop_ok:
                self._axes.emergency_stop(self.now_s)
        else:
            self._cup.override = value
        self._mirror()

    def count_encoder(self, counts: int, now_s: float) -> None:
        """The belt moved `counts` quadrature counts (negative: backwards), reaching the encoder input now."""
        self.advance(now_s, before_rank=0)
        self._encoder.fed += int(counts)
        self._mirror()

    def run_encoder(self, counts_per_s: float, now_s: float) -> None:
        """From now the encoder input also counts `counts_per_s` a second (an emulated belt; 0 stops it)."""
        self.advance(now_s, before_rank=0)
        self._encoder.run_at(counts_per_s, now_s)
        self._mirror()

    def belt_count(self) -> int:
        """The belt encoder's high-speed counter (signed 32-bit, a ring counter), at the last advanced time."""
        return (self._encoder.edges(self.now_s) - INT32_MIN) % 2**32 + INT32_MIN

    # ------------------------------------------------------------ time

    def position(self) -> np.ndarray:
        """Current commanded position per axis (pulses), at the last advanced time."""
        return self._axes.position_at(self.now_s)

    def drop_pulses(self, axis: int, count: int) -> None:
        """Lose `count` pulses on `axis` (a pulse output fault): the counter no longer matches the commands."""
        self._axes.position[axis] -= count
        self._mirror()

    @property
    def state(self) -> AxisState:
        """The axes' state (all four move in lockstep)."""
        return self._axes.state

    @property
    def fault(self) -> Fault:
        """The latched fault."""
        return self._axes.fault

    def advance(self, now_s: float, *, before_rank: int | None = None) -> None:
        """Run the program up to `now_s`: segment boundaries, watchdog, stop ramps, in time order.

        Events within a nanosecond of each other happen in one scan, in the program's order: the
        watchdog (rank 0), the commands and a START's table check (1), the segment engine (2).
        `before_rank`: for a write or an input change at `now_s`, which the program takes in at that
        scan's rank `before_rank`: events due at that instant with a lower rank come before it."""
        now_s = max(now_s, self.now_s)
        while True:
            axes = self._axes
            end_s = self._trigger.first_scan_s(self._encoder, now_s) if axes.waiting else axes.segment_end_s()
            pending_s = self._pending[0] if self._pending is not None else None
            # At one instant the program runs the watchdog, then the commands, then the segment engine.
            due = [(t_s, rank) for rank, t_s in enumerate((self._watchdog_trip_s(), pending_s, end_s))
                   if t_s is not None and t_s <= now_s + TIE_S]
            if not due:
                break
            first_s = min(t_s for t_s, _ in due)
            rank, t_s = min((rank, t_s) for t_s, rank in due if t_s <= first_s + TIE_S)
            if before_rank is not None and t_s >= now_s - TIE_S and rank >= before_rank:
                break
            self.now_s = max(self.now_s, t_s)
            if rank == 0:
                self._axes.latch(Fault.WATCHDOG)
            elif rank == 1:
                self._finish_pending(t_s)
            elif self._axes.run is not None and self._axes.waiting:
                self._begin(self._axes.run, t_s)
            else:
                self._finish_segment(t_s)
        self.now_s = max(self.now_s, now_s)
        self._trigger.tested(now_s, input_due=before_rank is not None)
        self._mirror()

    def _finish_segment(self, t_s: float) -> None:
        """A segment boundary; a queued chunk taking over on it starts (its valve switched), or waits for its count."""
        ending = self._axes.run
        self._axes.finish_segment(t_s)
        taken = self._axes.run
        if taken is None or taken is ending or self._axes.ramping:
            return
        if taken.start_count is not None:
            self._trigger.arm(taken.start_count, self.belt_count(), t_s)  # tested from the next scan on
        else:
            self._switch_valve(taken.valve, t_s)

    def _begin(self, chunk: Chunk, now_s: float) -> None:
        self._axes.begin(chunk, now_s)
        self.started_at_s = now_s
        self._trigger.latched = self.belt_count()
        self._switch_valve(chunk.valve, now_s)

    def _switch_valve(self, on: bool | None, now_s: float) -> None:
        """The valve output to `on` at `now_s` (None: as it is)."""
        if on is not None:
            self._cup.set_valve(on, now_s)

    def _watchdog_trip_s(self) -> float | None:
        timeout_ms = min(self._words.get("heartbeat_timeout_ms"), TIMER_MAX_MS)
        if timeout_ms == 0 or self._axes.fault != Fault.NONE:
            return None
        return max(self._heartbeat_changed_s + timeout_ms / 1000.0, self._timeout_set_s)

    # ------------------------------------------------------------ commands

    def _command(self, now_s: float) -> None:
        seq = self._words.get("cmd_seq")
        self._last_cmd_seq = seq
        code = self._words.get("cmd_code")
        # The command words are used up: writing only cmd_seq again runs nothing (UNKNOWN_COMMAND).
        self._words.set("cmd_code", 0)
        if code == Command.START and (scans := self._words.check_scans(self._axes, self.check_pairs_per_scan)) > 0:
            self._pending = (now_s + scans * self.scan_s, seq)
            self._start_words = self.d[COMMAND_FIRST : FIELDS["cmd_seq"].d].copy()
            return
        handlers: dict[int, Callable[[float], CommandResult]] = {
            Command.START: self._start,
            Command.STOP: self._stop,
            Command.RESET: self._reset,
            Command.SET_POSITION: self._set_position,
            Command.VALVE: self._valve_command,
        }
        handler = handlers.get(code)
        self._answer(seq, handler(now_s) if handler else CommandResult.UNKNOWN_COMMAND)

    def _answer(self, seq: int, result: CommandResult) -> None:
        self._words.set("cmd_result", result)
        self._words.set("ack_seq", seq)

    def _finish_pending(self, t_s: float) -> None:
        assert self._pending is not None  # `advance` finishes a pending check only
        seq = self._pending[1]
        self._pending = None
        if seq is not None:
            # The program finishes the START it took in, with its words, whatever was written since.
            words = slice(COMMAND_FIRST, FIELDS["cmd_seq"].d)
            since, self.d[words] = self.d[words].copy(), self._start_words
            result = self._start(t_s)
            self.d[words] = since
            self._answer(seq, result)
            # A command written while the table was checked runs in the program's next scan.
            if newer_seq(self._words.get("cmd_seq"), self._last_cmd_seq):
                self._pending = (t_s + self.scan_s, None)
        elif newer_seq(self._words.get("cmd_seq"), self._last_cmd_seq):
            self._command(t_s)

    def _start(self, now_s: float) -> CommandResult:
        # The checks run in the program's order, so both give the same answer to a bad START.
        refusal = self._words.start_refusal(self._axes)
        if refusal is not None:
            return refusal
        get = self._words.get
        bank, flags, segment_ms = get("cmd_arg"), get("cmd_flags"), get("segment_ms")
        table = self._words.start_table()
        if table_problem(table.counts, table.frequencies_hz, segment_ms) is not None:
            return CommandResult.BAD_TABLE
        reach = _out_of_range(self._words.get_axes("cmd_position"), table.counts)
        if reach is not None:
            log.warning("START (seq %d) refused with BAD_ARGUMENT: axis %s would reach %d pulses, outside the "
                        "signed 32-bit range", self._last_cmd_seq, AXIS_NAMES[reach[0]], reach[1])
            return CommandResult.BAD_ARGUMENT
        valve = {START_VALVE_ON: True, START_VALVE_OFF: False}.get(flags & _VALVE_FLAGS)
        target = self._words.get("cmd_start_count")
        chunk = Chunk(self._last_cmd_seq, bank, table.counts, table.frequencies_hz, segment_ms / 1000.0,
                      self._words.get_axes("cmd_position"), bool(flags & START_CONTINUES), valve,
                      target if flags & START_AT_COUNT else None)
        if self._axes.run is not None:
            self._axes.queue = chunk
            return CommandResult.ACCEPTED
        if np.any(chunk.expected_start != self._axes.position):
            return CommandResult.POSITION_MISMATCH
        if flags & START_AT_COUNT and not self._trigger.arm(target, self.belt_count(), now_s):
            self._axes.wait(chunk)
        else:
            self._begin(chunk, now_s)
        return CommandResult.ACCEPTED

    def _stop(self, now_s: float) -> CommandResult:
        self._axes.stop()
        return CommandResult.ACCEPTED

    def _reset(self, now_s: float) -> CommandResult:
        if self._axes.run is not None or not self._estop_ok:
            return CommandResult.NOT_READY
        self._axes.clear_fault()
        self._heartbeat_changed_s = now_s
        return CommandResult.ACCEPTED

    def _set_position(self, now_s: float) -> CommandResult:
        accepted = self._axes.reference(self._words.get_axes("cmd_position"))
        return CommandResult.ACCEPTED if accepted else CommandResult.NOT_READY

    def _valve_command(self, now_s: float) -> CommandResult:
        on = self._words.get("cmd_arg")
        if on not in (0, 1):
            return CommandResult.BAD_ARGUMENT
        self._switch_valve(bool(on), now_s)
        return CommandResult.ACCEPTED

    # ------------------------------------------------------------ status mirror

    def _mirror(self) -> None:
        axes = self._axes
        running = axes.run is not None and not axes.ramping
        vacuum = self._cup.switch(self.now_s)
        io = (IoBit.VALVE if self._cup.valve else 0) | (IoBit.VACUUM if vacuum else 0)
        io |= (IoBit.ESTOP_OK if self._estop_ok else 0) | (IoBit.QUEUED if axes.queue is not None else 0)
        io |= IoBit.WAITING if axes.waiting else 0
        self._words.set("plc_heartbeat", int((self.now_s - self._t0_s) / self.scan_s))
        self._words.set("fault", axes.fault)
        self._words.set("done_seq", axes.done_seq)
        self._words.set("running_seq", axes.run.seq if running and axes.run is not None else 0)
        self._words.set("segment_index", axes.segment if axes.run is not None else 0)
        self._words.set("io", int(io))
        self._words.set("queued_seq", axes.queue.seq if axes.queue is not None else 0)
        for axis, count in enumerate(self.position()):
            self._words.set("position", int(count), axis)
            self._words.set("axis_state", axes.state, axis)
            self._words.set("axis_error", axes.fault, axis)
        self._words.set("belt_count", self.belt_count())
        self._words.set("start_count", self._trigger.latched)
        self._words.set_bit("vacuum_valve", self._cup.valve)
        self._words.set_bit("vacuum_switch", vacuum)
        self._words.set_bit("estop_ok", self._estop_ok)


# ---------------------------------------------------------------- the Modbus server


class MailboxMemory:
    """A MailboxMachine as PlcMemory: X/Y/M bits and D words as the model holds them.

    S, T and C read 0 (the model runs no timers or counters of its own), but for the belt encoder's
    high-speed counter; every write other than a mailbox D write is refused with ILLEGAL_ADDRESS, so a
    driver bug shows up in tests."""

    def __init__(self, machine: MailboxMachine):
        self.machine = machine

    def read_bits(self, device: str, number: int, count: int, now_s: float) -> list[bool]:
        """`count` bits of `device` from `number` after advancing to `now_s`."""
        self.machine.advance(now_s)
        bits = self.machine.bits.get(device)
        if bits is None:
            return [False] * count
        served = [bool(b) for b in bits[number : number + count]]
        return served + [False] * (count - len(served))

    def write_bits(self, device: str, number: int, values: list[bool], now_s: float) -> None:
        """Refused: the PC drives the mailbox through D words only."""
        raise WriteRefused(ExcCodes.ILLEGAL_ADDRESS, f"{device}{number}: bit writes are not part of the mailbox")

    def read_words(self, device: str, number: int, count: int, now_s: float) -> list[int]:
        """`count` words of `device` from `number` after advancing to `now_s` (T and C read 0, but the belt
        encoder's counter: C200-C255 are two words each)."""
        if device != "D":
            self.machine.advance(now_s)
            words = [0] * count
            counter = Operand.parse(BELT_ENCODER.counter).number
            if device == "C" and number >= 200:
                low = 2 * (counter - number)
                for i, word in enumerate(int32_to_words([self.machine.belt_count()])):
                    if 0 <= low + i < count:
                        words[low + i] = int(word)
            return words
        return self.machine.read_words(number, count, now_s)

    def write_words(self, device: str, number: int, values: list[int], now_s: float) -> None:
        """A PC write of D words (see `MailboxMachine.write_words`); T and C are refused."""
        if device != "D":
            raise WriteRefused(ExcCodes.ILLEGAL_ADDRESS, f"{device}{number}: not a mailbox word")
        self.machine.write_words(number, values, now_s)


class PlcEmulator:
    """A PLC behind a Modbus server (TCP or serial), built inside the running event loop.

    The PLC is the soft PLC running the instruction list `program` (default: the bundled
    `scara_mailbox.il`), or with `program=None` the Python reference model `MailboxMachine`."""

    def __init__(self, *, station: int = 1, scan_s: float = 0.001, vacuum_delay_s: float = 0.05,
                 clock: Callable[[], float] | None = None, idle_timeout_s: float = DEFAULT_IDLE_TIMEOUT_S,
                 program: str | Path | None = PROGRAM_PATH):
        self.program = None if program is None else Path(program)
        self.station = station
        self._scan_s = scan_s
        self._vacuum_delay_s = vacuum_delay_s
        self._clock = clock
        self._idle_timeout_s = idle_timeout_s
        self.machine: MailboxMachine | SoftPlc | None = None
        self._server: ModbusServer | None = None

    def now_s(self) -> float:
        """The emulator's clock (the event loop's monotonic time unless one was given)."""
        return self._clock() if self._clock else asyncio.get_running_loop().time()

    def _serve(self) -> ModbusServer:
        memory: PlcMemory
        if self.program is None:
            self.machine = MailboxMachine(now_s=self.now_s(), scan_s=self._scan_s,
                                          vacuum_delay_s=self._vacuum_delay_s)
            memory = MailboxMemory(self.machine)
        else:
            self.machine = memory = SoftPlc(self.program, now_s=self.now_s(), scan_s=self._scan_s,
                                            vacuum_delay_s=self._vacuum_delay_s)
            self._keep_scanning()
        self._server = ModbusServer(memory, clock=self.now_s, station=self.station,
                                    idle_timeout_s=self._idle_timeout_s)
        return self._server

    async def start_tcp(self, host: str = "127.0.0.1", port: int = 5020) -> tuple[str, int]:
        """Serve Modbus TCP (any unit id, as a DVPEN01 gateway); returns the bound (host, port), 0 picks a free one."""
        return await self._serve().serve_tcp(host, port)

    async def start_serial(self, port: str, *, framer: Literal["rtu", "ascii"] = "rtu", baudrate: int = 115200,
                           bytesize: int = 8, parity: str = "N", stopbits: int = 1) -> None:
        """Serve Modbus RTU or ASCII on a serial port as station `station`; ServeError if it cannot."""
        await self._serve().serve_serial(port, framer=framer, baudrate=baudrate, bytesize=bytesize, parity=parity,
                                         stopbits=stopbits)

    def _keep_scanning(self) -> None:
        # The soft PLC scans on its own, like the real one, whether or not anyone asks: without
        # this it would run a long silence's scans in one burst at the next request.
        machine = self.machine
        if machine is not None:
            machine.advance(self.now_s())
        asyncio.get_running_loop().call_later(SCAN_TICK_S, self._keep_scanning)

    async def stop(self) -> None:
        """Stop serving; the machine keeps its state (and a soft PLC keeps scanning)."""
        if self._server is not None:
            await self._server.close()
            self._server = None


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

    def call(self, fn: Callable[[Any, float], Any]) -> Any:
        """Run `fn(machine, now_s)` on the emulator's thread (after advancing it) and return its result.

        `machine` is the emulator's `SoftPlc`, or its `MailboxMachine` when it runs the model."""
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

    def count_encoder(self, counts: int) -> None:
        """The belt moved `counts` quadrature counts, now (see `MailboxMachine.count_encoder`)."""
        self.call(lambda machine, now: machine.count_encoder(counts, now))

    def run_encoder(self, counts_per_s: float) -> dict:
        """From now the encoder input counts `counts_per_s` a second on its own; returns when that began on the
        emulator's clock (`since_s`, the monotonic clock of a default emulator)."""
        def run(machine, now_s: float) -> dict:
            machine.run_encoder(counts_per_s, now_s)
            return {"since_s": now_s}
        return self.call(run)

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

    def __init__(self, transport: Literal["tcp", "rtu"] = "tcp", *, program: str | Path | None = PROGRAM_PATH):
        if transport not in ("tcp", "rtu"):
            raise ValueError(f"transport must be tcp or rtu, got {transport!r}")
        self.transport = transport
        self.program = program  # the instruction list it runs; None: the Python model
        self.url = ""
        self.seen: dict = {}
        self._process: subprocess.Popen[str] | None = None
        self._commands: IO[str] | None = None
        self._answers: IO[str] | None = None
        self._lock = threading.Lock()

    def start(self) -> EmulatorProcess:
        """Start the process and wait for its URL; returns self."""
        program = ["--model"] if self.program is None else ["--program", str(self.program)]
        self._process = subprocess.Popen([sys.executable, "-m", "hil.plc.emulator", self.transport, *program],  # noqa: S603
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self._commands, self._answers = self._process.stdin, self._process.stdout
        assert self._commands is not None and self._answers is not None  # both piped above
        self.url = self._answers.readline().strip()
        if "://" not in self.url:
            self._process.kill()
            raise RuntimeError(f"the emulator process did not start (said {self.url!r})")
        return self

    @property
    def pid(self) -> int:
        """The emulator process's id (freezing it stands for a PLC that answers late)."""
        if self._process is None:
            raise RuntimeError("the emulator process is not started")
        return self._process.pid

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

    def count_encoder(self, counts: int) -> None:
        """The belt moved `counts` quadrature counts, now: the encoder input of the emulated PLC."""
        self._ask("count_encoder", counts=int(counts))

    def run_encoder(self, counts_per_s: float) -> float:
        """From now the encoder input counts `counts_per_s` a second on its own; when that began (the
        emulator's clock: the monotonic clock this process shares)."""
        return float(self._ask("run_encoder", counts_per_s=float(counts_per_s))["since_s"])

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
        # set_input, drop_pulses, count_encoder, run_encoder, stop_serving, observed
        answer = getattr(emulator, op)(**command) or {}
        print(json.dumps(answer), flush=True)


def _main(argv: list[str]) -> None:
    """`python -m hil.plc.emulator tcp|rtu [--program PATH | --model]`: the process of `EmulatorProcess`."""
    import argparse

    from hil.plc.pty import PtyPair  # the pty null-modem: only this process needs it

    parser = argparse.ArgumentParser(prog="python -m hil.plc.emulator")
    parser.add_argument("transport", choices=("tcp", "rtu"))
    parser.add_argument("--program", default=str(PROGRAM_PATH), help="instruction list the soft PLC runs")
    parser.add_argument("--model", action="store_true", help="serve the Python reference model instead")
    args = parser.parse_args(argv)
    program = None if args.model else Path(args.program)
    if args.transport == "tcp":
        with EmulatorThread.tcp(program=program) as emulator:
            _serve_commands(emulator, emulator.url)
    else:
        with PtyPair() as pty, EmulatorThread.serial(pty.b_path, program=program) as emulator:
            _serve_commands(emulator, emulator.url.replace(pty.b_path, pty.a_path))


if __name__ == "__main__":
    _main(sys.argv[1:])
