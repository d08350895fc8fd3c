"""A soft PLC: the DVP-SV2 instruction subset of `program/scara_mailbox.il`, executed scan by scan.

`Program.parse` reads the instruction list (one instruction per line, `;` comments, `P<n>` labels);
`SoftPlc` holds the PLC's memory (X, Y, M, S, T, C, D, the index registers E0–E7/F0–F7; see
`hil.plc.softplc_memory`), compiles the program into one Python closure per instruction
(`hil.plc.softplc_compiler`) and runs it in scans at a fixed period: input refresh (X, the pulse
outputs' current positions and completion flags, the high-speed counters' edges), the program up to
FEND, output refresh (Y).
Time is passed in, never read: `advance(now_s)` runs every scan due up to `now_s`, so a Modbus
request sees the memory a PLC scanning continuously would show. Between scans it implements
`hil.plc.modbus_server.PlcMemory`.

Semantics follow the DVP-SV2 programming manual where it could be checked; every assumption that
could not be is marked "Assumption" next to the code and listed in `program/README.md`.
Each executed instruction adds an estimated execution time (`INSTRUCTION_US`), so every scan has an
estimate of how long the real PLC would take for it (`last_scan_us`, `max_scan_us`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pymodbus.constants import ExcCodes

from hil.plc.modbus_server import WriteRefused
from hil.plc.registers import (
    AXES,
    BANKS,
    BELT_ENCODER,
    FIELDS,
    IO_BY_NAME,
    PULSE_WINDOW,
    AxisState,
    Fault,
    Operand,
    writable_ranges,
)
from hil.plc.softplc_compiler import INSTRUCTION_US, PROGRAM_PATH, Compiler, Instruction, Program, ScanState
from hil.plc.softplc_memory import (
    CHANNELS,
    DEVICE,
    M_ALWAYS_ON,
    M_FIRST_SCAN,
    DeviceMemory,
    ProgramError,
    VacuumCup,
    timer_resolution_s,
)

__all__ = [
    "DEVICE", "INSTRUCTION_US", "PROGRAM_PATH", "Instruction", "Program", "ProgramError", "SoftPlc",
    "timer_resolution_s",
]

# Assumption: the fixed part of every scan (I/O refresh, COM ports, housekeeping), µs.
SCAN_OVERHEAD_US = 150.0


class SoftPlc:
    """A DVP-SV2 running an instruction list in scans of `scan_s`; implements `PlcMemory`."""

    def __init__(self, program: Program | str | Path = PROGRAM_PATH, *, now_s: float, scan_s: float = 0.001,
                 vacuum_delay_s: float = 0.05):
        if not scan_s > 0:
            raise ValueError(f"scan_s must be positive, got {scan_s}")
        self.program = program if isinstance(program, Program) else Program.load(program)
        self.scan_s = scan_s
        self.memory = DeviceMemory()
        self.d, self.bits = self.memory.d, self.memory.bits
        self.t_value, self.c_value = self.memory.t_value, self.memory.c_value
        self.e, self.f = self.memory.e, self.memory.f
        self._scan_state = ScanState(t_s=now_s)
        self._t0_s = now_s
        self.now_s = now_s
        self.scans = 0
        self.last_scan_us = 0.0
        self.max_scan_us = 0.0
        self._scan_us_sum = 0.0
        self._cup = VacuumCup(vacuum_delay_s)
        self._valve_y = Operand.parse(IO_BY_NAME["vacuum_valve"].operand).number
        self._vacuum_x = Operand.parse(IO_BY_NAME["vacuum_switch"].operand).number
        self._estop_x = Operand.parse(IO_BY_NAME["estop_ok"].operand).number
        self._belt_encoder = self.memory.counters[Operand.parse(BELT_ENCODER.counter).number]
        self.bits["X"][self._estop_x] = True  # before compiling: edge contacts start from it
        self._estop_changes: list[bool] = []  # E-stop circuit changes not yet seen by a scan
        self._executing = False
        #: When motion last began: the scan in which a START at rest (or its start count) turned its trains on (s).
        self.started_at_s: float | None = None
        #: Longest time the PC heartbeat stood still while the watchdog was armed (s).
        self.max_heartbeat_gap_s = 0.0
        self._heartbeat_changed_s = now_s
        self._ops, self._costs = Compiler(self.program, self.memory, self._scan_state).compile()
        self.advance(now_s)

    @property
    def acc(self) -> bool:
        """The logic result of the contacts executed so far."""
        return self._scan_state.acc

    @acc.setter
    def acc(self, value: bool) -> None:
        self._scan_state.acc = value

    # ------------------------------------------------------------ the scan cycle

    def advance(self, now_s: float) -> None:
        """Run every scan due up to `now_s` (the first at construction, then one per `scan_s`)."""
        # Scan n runs at t0 + n x scan_s, computed afresh so that float sums never drift.
        while self._t0_s + self.scans * self.scan_s <= now_s + 1e-9:
            self._scan(self._t0_s + self.scans * self.scan_s)
            self.scans += 1
        self.now_s = max(self.now_s, now_s)

    def _scan(self, t_s: float) -> None:
        state = self._scan_state
        state.t_s = t_s
        self._input_refresh(t_s)
        m = self.bits["M"]
        m[M_ALWAYS_ON] = True
        m[M_FIRST_SCAN] = self.scans == 0
        state.us = SCAN_OVERHEAD_US
        state.blocks.clear()
        state.mps.clear()
        state.calls.clear()
        state.loops.clear()
        ops, costs = self._ops, self._costs
        pc = 0
        us = 0.0
        while pc >= 0:
            us += costs[pc]
            pc = ops[pc](pc)
        self.last_scan_us = state.us + us
        self.max_scan_us = max(self.max_scan_us, self.last_scan_us)
        self._scan_us_sum += self.last_scan_us
        executing = m[DEVICE["executing"]] and not m[DEVICE["waiting"]]  # not while it waits for its count
        if executing and not self._executing:
            self.started_at_s = t_s
        self._executing = executing
        self._output_refresh(t_s)

    def _input_refresh(self, t_s: float) -> None:
        x = self.bits["X"]
        if self._estop_changes:
            x[self._estop_x] = self._estop_changes.pop(0)
        x[self._vacuum_x] = self._cup.switch(t_s)
        for channel, (_, flag, position) in zip(self.memory.channels, CHANNELS, strict=True):
            if channel.active:
                sent = channel.sent(t_s)
                self.memory.set32(position, channel.base + (sent if channel.count >= 0 else -sent))
                if sent == abs(channel.count):
                    channel.active = False
                    self.bits["M"][flag] = True
        self.memory.count_edges(t_s)

    def _output_refresh(self, t_s: float) -> None:
        y = self.bits["Y"]
        for channel, (pulse, _, _) in zip(self.memory.channels, CHANNELS, strict=True):
            y[pulse] = channel.active
        self._cup.set_valve(y[self._valve_y], t_s)

    @property
    def mean_scan_us(self) -> float:
        """The mean estimated DVP-SV2 execution time of the scans so far, µs."""
        return self._scan_us_sum / max(self.scans, 1)

    def scan_report(self) -> str:
        """The estimated real scan time, judged against the segment time the PC set (D132).

        A segment starts up to one scan after its boundary, and its pulses must fit the rest of it:
        the longest scan has to stay within the pulse window's slack, (1 - PULSE_WINDOW) x segment."""
        segment_ms = self.d[FIELDS["segment_ms"].d] or 10
        slack_us = (1.0 - PULSE_WINDOW) * segment_ms * 1000.0
        verdict = "within" if self.max_scan_us <= slack_us else "LONGER than"
        return (f"estimated DVP-SV2 scan time: mean {self.mean_scan_us:.0f} us, longest {self.max_scan_us:.0f} us "
                f"over {self.scans} scans; {verdict} the {slack_us:.0f} us a {segment_ms} ms segment leaves")

    def _get32(self, d: int) -> int:
        return self.memory.get32(d)

    # ------------------------------------------------------------ PlcMemory

    def read_bits(self, device: str, number: int, count: int, now_s: float) -> list[bool]:
        """`count` bits of `device` from `number`, after the scans due by `now_s`."""
        self.advance(now_s)
        return list(self.bits[device][number : number + count])

    def write_bits(self, device: str, number: int, values: list[bool], now_s: float) -> None:
        """Refused: the PC drives the PLC through the mailbox words only."""
        raise WriteRefused(ExcCodes.ILLEGAL_ADDRESS, f"{device}{number}: bits are not writable")

    def read_words(self, device: str, number: int, count: int, now_s: float) -> list[int]:
        """`count` words of D, T or C from `number` (C200-C255 two words each), after the scans due by `now_s`."""
        self.advance(now_s)
        if device == "D":
            return self.d[number : number + count]
        if device == "T":
            return [v & 0xFFFF for v in self.t_value[number : number + count]]
        if device == "C":
            if number < 200:
                return [v & 0xFFFF for v in self.c_value[number : number + count]]
            words: list[int] = []
            for c in range(number, number + (count + 1) // 2):
                value = self.c_value[c] & 0xFFFFFFFF
                words += [value & 0xFFFF, value >> 16]
            return words[:count]
        raise WriteRefused(ExcCodes.ILLEGAL_ADDRESS, f"{device}: not a word device")

    def write_words(self, device: str, number: int, values: list[int], now_s: float) -> None:
        """A PC write of D`number`..; refused outside the mailbox's writable words or into a busy bank.

        The real PLC accepts writes anywhere; the emulator refuses the ones a sound PC never makes,
        so a driver bug shows up in tests. The program sees the new words at its next scan."""
        self.advance(now_s)
        last = number + len(values) - 1
        if device != "D" or not any(first <= number and last <= end for first, end in writable_ranges()):
            raise WriteRefused(ExcCodes.ILLEGAL_ADDRESS, f"{device}{number}..{device}{last} is not writable")
        for bank in BANKS:
            if number <= bank.last and last >= bank.d and self.bank_busy(bank.index):
                raise WriteRefused(ExcCodes.DEVICE_BUSY, f"bank {bank.index} is running or queued")
        heartbeat_d = FIELDS["pc_heartbeat"].d
        old_heartbeat = self.d[heartbeat_d]
        self.d[number : last + 1] = [int(v) & 0xFFFF for v in values]
        if self.d[heartbeat_d] != old_heartbeat:
            if self.d[FIELDS["heartbeat_timeout_ms"].d] and self.d[FIELDS["fault"].d] == Fault.NONE:
                self.max_heartbeat_gap_s = max(self.max_heartbeat_gap_s, now_s - self._heartbeat_changed_s)
            self._heartbeat_changed_s = now_s

    def bank_busy(self, index: int) -> bool:
        """True while bank `index` is being executed (a chunk, not a stop ramp) or queued."""
        m, d, first = self.bits["M"], self.d, BANKS[index].d
        executing = m[DEVICE["executing"]] and not m[DEVICE["ramping"]] and d[DEVICE["run_bank_d"]] == first
        return executing or (m[DEVICE["queued"]] and d[DEVICE["queue_bank_d"]] == first)

    # ------------------------------------------------------------ the emulator's hooks

    def set_input(self, name: Literal["vacuum_switch", "estop_ok"], value: bool | None, now_s: float) -> None:
        """Drive an input: the E-stop circuit (X11), or the vacuum switch (X10; None: it follows the valve)."""
        self.advance(now_s)
        if name == "estop_ok":
            # Every change lasts at least one scan: the program sees each one, however quick the next.
            self._estop_changes.append(bool(value))
        else:
            self._cup.override = value

    def count_encoder(self, counts: int, now_s: float) -> None:
        """The belt moved: `counts` quadrature counts (edges of the A/B pair; negative: backwards) reach the
        belt encoder's inputs now; the high-speed counter takes them in at the next scan."""
        self.advance(now_s)
        self._belt_encoder.input.fed += int(counts)

    def run_encoder(self, counts_per_s: float, now_s: float) -> None:
        """From now the belt encoder's inputs also count `counts_per_s` edges a second (an emulated belt at a
        steady speed, for a PLC no plant feeds; 0 stops it)."""
        self.advance(now_s)
        self._belt_encoder.input.run_at(counts_per_s, now_s)

    def drop_pulses(self, axis: int, count: int) -> None:
        """Lose `count` pulses on `axis` (a pulse output fault): the counter no longer matches the commands."""
        channel, (_, _, position) = self.memory.channels[axis], CHANNELS[axis]
        channel.base -= count
        self.memory.set32(position, self.memory.get32(position) - count)

    def position(self) -> list[int]:
        """The positions the program reports (pulses), per axis."""
        first = FIELDS["position"].d
        return [self.memory.get32(first + 2 * axis) for axis in range(AXES)]

    @property
    def fault(self) -> Fault:
        """The latched fault the program reports."""
        code = self.d[FIELDS["fault"].d]
        return Fault(code) if code in Fault._value2member_map_ else Fault.NONE

    @property
    def state(self) -> AxisState:
        """The state the program reports for the first axis (all four move in lockstep)."""
        code = self.d[FIELDS["axis_state"].d]
        return AxisState(code) if code in AxisState._value2member_map_ else AxisState.DISABLED
