"""The soft PLC's device memory: X, Y, M, S, T, C, D, E, F, its timers and pulse trains, and operand access.

`DeviceMemory` holds what `hil.plc.softplc.SoftPlc` runs on and turns an operand of the
instruction list (`K100`, `D1030`, `D200E0`, `K4M100`, `Y10`, …) into a getter and setter of it,
so a compiled instruction touches its devices without parsing anything at run time.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable

from hil.plc.registers import HIGH_SPEED_COUNTERS, PROGRAM_DEVICES, PULSE_CHANNELS, SPECIAL_DEVICES, Operand

D_WORDS = 12000
BIT_DEVICES = {"X": 256, "Y": 256, "M": 4096, "S": 1024, "T": 256, "C": 256}
INDEX_REGISTERS = 8

# Device numbers by their names in the register map (the only place that spells them).
DEVICE = {pin.name: Operand.parse(pin.operand).number for pin in (*SPECIAL_DEVICES, *PROGRAM_DEVICES)}
M_ALWAYS_ON, M_FIRST_SCAN = DEVICE["always_on"], DEVICE["first_scan"]
# Pulse output channels: (pulse output Y, completion flag M, current-position D (32-bit)).
CHANNELS: tuple[tuple[int, int, int], ...] = tuple(
    (Operand.parse(pulse.operand).number, DEVICE[f"ch{ch}_done"], DEVICE[f"ch{ch}_position"])
    for ch, (pulse, _) in enumerate(PULSE_CHANNELS)
)

# The high-speed counters the soft PLC models: counter number -> A/B multiplier register (D).
HIGH_SPEED = {Operand.parse(c.counter).number: Operand.parse(c.multiplier_register).number for c in HIGH_SPEED_COUNTERS}
# Assumption: a multiplier register holding anything but 1, 2 or 4 counts as 2 (double, taken to be the
# power-up setting; the program sets 4 in its first scan).
DEFAULT_AB_MULTIPLIER = 2

_INDEXED = re.compile(r"^([DTC])([0-9]+)(?:([EF])([0-7]))?$")
_NIBBLES = re.compile(r"^K([1-8])([XYMS])([0-9]+)$")
_BIT = re.compile(r"^([XYMSTC])([0-9]+)$")

Getter = Callable[[], int]
Setter = Callable[[int], None]


class ProgramError(ValueError):
    """An instruction list the soft PLC cannot run (unknown instruction or operand, bad label)."""


def timer_resolution_s(number: int) -> tuple[float, bool]:
    """The time base of timer T`number` on the DVP-SV2 and whether it is accumulative (retentive)."""
    # DVP-SV2 device table (as published for the EH3/SV2 family; not checked against the SV2 manual
    # here): T0-T199 100 ms, T200-T239 10 ms, T240-T245 10 ms accumulative, T246-T249 1 ms
    # accumulative, T250-T255 100 ms accumulative.
    if number < 200:
        return 0.1, False
    if number < 240:
        return 0.01, False
    if number < 246:
        return 0.01, True
    if number < 250:
        return 0.001, True
    return 0.1, True


def _s16(value: int) -> int:
    value &= 0xFFFF
    return value - 0x10000 if value & 0x8000 else value


def _s32(value: int) -> int:
    value &= 0xFFFFFFFF
    return value - 0x100000000 if value & 0x80000000 else value


class TimerState:
    """A timer's running state: accumulated time, and the scan time it last counted up to."""

    __slots__ = ("accum_s", "last_s", "resolution_s", "retentive")

    def __init__(self, number: int):
        self.resolution_s, self.retentive = timer_resolution_s(number)
        self.accum_s = 0.0
        self.last_s: float | None = None


class PulseChannel:
    """One pulse output channel: the train it is sending (relative count, frequency) since `start_s`."""

    __slots__ = ("active", "base", "contact", "count", "frequency_hz", "start_s")

    def __init__(self) -> None:
        self.active = False
        self.contact = False
        self.count = 0
        self.frequency_hz = 0
        self.start_s = 0.0
        self.base = 0

    def sent(self, t_s: float) -> int:
        """Pulses of the current train out by `t_s` (at most its count)."""
        # The microsecond of slack keeps float time arithmetic from losing a pulse at a train's end.
        return min(abs(self.count), math.floor(self.frequency_hz * (t_s - self.start_s) + 1e-6))


class VacuumCup:
    """The emulated cup behind the valve output Y10: its vacuum switch X10 follows the valve `delay_s` later, unless
    an input override holds it."""

    def __init__(self, delay_s: float):
        self.delay_s = delay_s
        self.valve = False
        self.override: bool | None = None
        self._changes: list[tuple[float, bool]] = []  # (time, state) of the valve output

    def set_valve(self, on: bool, t_s: float) -> None:
        """The valve output is `on` from `t_s`."""
        if on == self.valve:
            return
        self.valve = on
        self._changes.append((t_s, on))
        while len(self._changes) > 1 and self._changes[1][0] <= t_s - self.delay_s - 1.0:
            del self._changes[0]  # no switch reading can need it any more

    def switch(self, t_s: float) -> bool:
        """The vacuum switch at `t_s`: the override, else the valve's state `delay_s` ago (off before any change)."""
        if self.override is not None:
            return self.override
        seen_s = t_s - self.delay_s + 1e-9  # a change exactly `delay_s` ago is seen (times are float sums)
        return next((on for change_s, on in reversed(self._changes) if change_s <= seen_s), False)


class EncoderInput:
    """An A/B input pair as the plant drives it: the edges fed so far (signed, + while A leads B), and
    a steady rate of edges on top from a given time (an emulated belt)."""

    __slots__ = ("fed", "rate_base", "rate_per_s", "rate_since_s")

    def __init__(self) -> None:
        self.fed = 0
        self.rate_per_s = 0.0
        self.rate_since_s = 0.0
        self.rate_base = 0  # edges the rates before the present one delivered

    def edges(self, t_s: float) -> int:
        """Every edge delivered by `t_s`."""
        return self.fed + self.rate_base + math.floor(self.rate_per_s * (t_s - self.rate_since_s) + 1e-9)

    def run_at(self, counts_per_s: float, t_s: float) -> None:
        """From `t_s` the input also counts `counts_per_s` edges a second (0: only what the plant feeds)."""
        self.rate_base = self.edges(t_s) - self.fed
        self.rate_per_s, self.rate_since_s = float(counts_per_s), t_s


class HighSpeedCounterInput:
    """A high-speed counter's A/B input and its counting state: it counts the input's edges (scaled by
    the multiplier in D`multiplier_d`) while its DCNT contact is on."""

    __slots__ = ("counted", "enabled", "input", "multiplier_d", "residual")

    def __init__(self, multiplier_d: int):
        self.multiplier_d = multiplier_d
        self.input = EncoderInput()
        self.enabled = False  # the DCNT contact at its last execution
        self.counted = 0  # edges taken into the counter (or passed by while it was disabled)
        self.residual = 0  # edges x multiplier not yet a whole count (quarters)


class DeviceMemory:
    """The DVP-SV2's devices, its timers' and pulse channels' state, and access to them by operand."""

    def __init__(self) -> None:
        self.d = [0] * D_WORDS
        self.bits = {device: [False] * n for device, n in BIT_DEVICES.items()}
        self.t_value = [0] * BIT_DEVICES["T"]
        self.c_value = [0] * BIT_DEVICES["C"]
        self.e = [0] * INDEX_REGISTERS
        self.f = [0] * INDEX_REGISTERS
        self.timers = [TimerState(n) for n in range(BIT_DEVICES["T"])]
        self.channels = [PulseChannel() for _ in CHANNELS]
        self.counters = {number: HighSpeedCounterInput(d) for number, d in HIGH_SPEED.items()}

    def count_edges(self, t_s: float) -> None:
        """Input refresh of the high-speed counters: the edges delivered by `t_s` into the enabled ones.

        The hardware counts between scans; the soft PLC takes what arrived in one go at the scan's start."""
        for number, counter in self.counters.items():
            edges = counter.input.edges(t_s)
            new, counter.counted = edges - counter.counted, edges
            if not counter.enabled or not new:
                continue  # Assumption: a counter whose DCNT contact is off keeps its value and misses the edges
            multiplier = self.d[counter.multiplier_d]
            counter.residual += new * (multiplier if multiplier in (1, 2, 4) else DEFAULT_AB_MULTIPLIER)
            whole, counter.residual = divmod(counter.residual, 4)
            # Assumption: the 32-bit counters are ring counters: past +2147483647 comes -2147483648.
            self.c_value[number] = _s32(self.c_value[number] + whole)

    def get32(self, d: int) -> int:
        """The signed 32-bit value of D`d` (low word) and D`d+1` (high word)."""
        return _s32(self.d[d] | self.d[d + 1] << 16)

    def set32(self, d: int, value: int) -> None:
        """Store `value` (wrapped to 32 bits) in D`d` and D`d+1`."""
        value &= 0xFFFFFFFF
        self.d[d] = value & 0xFFFF
        self.d[d + 1] = value >> 16

    def word_access(self, token: str, *, wide: bool) -> tuple[Getter, Setter | None]:
        """Getter (signed) and setter of a word operand: K/H constant, D/T/C (indexed), E/F, KnM."""
        if token[0] == "K" and (match := _NIBBLES.match(token)):
            return self.nibble_access(int(match.group(1)), match.group(2), match.group(3), wide=wide)
        if token[0] in "KH":
            try:
                value = int(token[1:], 10 if token[0] == "K" else 16)
            except ValueError:
                raise ProgramError(f"bad constant {token}") from None
            value = _s32(value) if wide else _s16(value)
            return (lambda: value), None
        if len(token) == 2 and token[0] in "EF" and token[1] in "01234567":
            regs, i = (self.e if token[0] == "E" else self.f), int(token[1])
            if wide:
                raise ProgramError(f"32-bit {token}: not supported")

            def set_index(v: int) -> None:
                regs[i] = _s16(v)
            return (lambda: regs[i]), set_index
        match = _INDEXED.match(token)
        if not match:
            raise ProgramError(f"bad word operand {token}")
        device, number = match.group(1), int(match.group(2))
        index = None
        if match.group(3):
            index = (self.e if match.group(3) == "E" else self.f), int(match.group(4))
        if device == "T":
            if index or wide:
                raise ProgramError(f"{token}: only plain 16-bit timer values are supported")
            values, timer = self.t_value, self.timers[number]

            def set_timer(v: int) -> None:
                # Assumption: writing a timer's present value sets the time it has counted; a
                # running timer counts on from there.
                values[number] = max(_s16(v), 0)
                timer.accum_s = values[number] * timer.resolution_s
            return (lambda: _s16(values[number])), set_timer
        if device == "C":
            return self._counter_access(token, number, indexed=index is not None, wide=wide)
        d = self.d
        if index is None:
            if wide:
                return (lambda: _s32(d[number] | d[number + 1] << 16)), (lambda v: self.set32(number, v))

            def set16(v: int) -> None:
                d[number] = v & 0xFFFF
            return (lambda: _s16(d[number])), set16
        regs, i = index
        if wide:
            return (lambda: self.get32(number + regs[i])), (lambda v: self.set32(number + regs[i], v))

        def set16_indexed(v: int) -> None:
            d[number + regs[i]] = v & 0xFFFF
        return (lambda: _s16(d[number + regs[i]])), set16_indexed

    def _counter_access(self, token: str, number: int, *, indexed: bool, wide: bool) -> tuple[Getter, Setter]:
        """A counter's present value: C0-C199 16-bit, C200-C255 32-bit (DMOV C251 D126)."""
        if indexed or wide != (number >= 200):
            raise ProgramError(f"{token}: only plain counters at their own width (C200-C255 32-bit) are supported")
        values, convert = self.c_value, (_s32 if wide else _s16)

        def set_counter(v: int) -> None:
            # Assumption: writing a counter's present value sets it; a high-speed counter counts on from there.
            values[number] = convert(v)
        return (lambda: convert(values[number])), set_counter

    def nibble_access(self, nibbles: int, device: str, digits: str, *, wide: bool) -> tuple[Getter, Setter]:
        """Getter (signed) and setter of the bit group K`nibbles``device``digits` (4 bits a nibble)."""
        bits = self.bits[device]
        first = Operand.parse(f"{device}{digits}").number if device in "XYM" else int(digits)
        n = 4 * nibbles
        convert = _s32 if wide else _s16

        def get() -> int:
            value = 0
            for k in range(n):
                if bits[first + k]:
                    value |= 1 << k
            return convert(value)

        def put(v: int) -> None:
            for k in range(n):
                bits[first + k] = bool(v >> k & 1)
        return get, put

    def bit_ref(self, token: str) -> tuple[list[bool], int]:
        """The bit list of a bit operand (X/Y in octal) and its number in it."""
        match = _BIT.match(token)
        if not match:
            raise ProgramError(f"bad bit operand {token}")
        device = match.group(1)
        number = int(match.group(2), 8) if device in "XY" else int(match.group(2))
        if number >= BIT_DEVICES[device]:
            raise ProgramError(f"{token}: outside the device range")
        return self.bits[device], number

    @staticmethod
    def plain_word(token: str) -> tuple[str, int] | None:
        """(device, number) of an unindexed D, T or C operand, or None for any other token."""
        match = _INDEXED.match(token)
        if not match or match.group(3):
            return None
        return match.group(1), int(match.group(2))

    def plain_d(self, token: str) -> int:
        """The number of a plain D register operand; ProgramError for any other."""
        ref = self.plain_word(token)
        if ref is None or ref[0] != "D":
            raise ProgramError(f"{token}: expected a plain D register")
        return ref[1]
