"""The Delta DVP-SV2 Modbus address map and the PC/PLC mailbox, as data in one place.

Everything that names a PLC device lives here: the Modbus address of each device area, the
mailbox words the PC and the PLC program exchange, the segment-table banks, the I/O pins, and
the program's own working devices. The client, the emulator, the PLC program test and the
README all read these tables; no other module spells an address.

Delta facts (confirm on the target PLC): PDU addresses are 0-based; X and Y are numbered in
octal; M and D each have a seam where the address jumps (M1535/M1536, D4095/D4096) and no
request may cross it. A 32-bit value keeps its low word in Dn and its high word in Dn+1.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass
from typing import Literal, cast

import numpy as np

MAILBOX_VERSION = 3
AXES = 4
AXIS_NAMES = ("z", "j1", "j2", "j3")
MAX_PULSE_HZ = 200_000
# A segment's pulse train must finish within this fraction of the segment, so that one PLC scan
# of lateness in starting a segment never delays the next one: the schedule cannot drift.
PULSE_WINDOW = 0.9
# A stop ramps each axis down linearly over this many segments from its last segment's count.
STOP_RAMP_SEGMENTS = 10
# The program times segments and the watchdog with 1 ms timers whose value is a signed 16-bit
# word, so a bank's whole schedule (180 segments) and the watchdog time must stay below 32.767 s.
MAX_SEGMENT_MS = 100
MAX_HEARTBEAT_TIMEOUT_MS = 30000
# Modbus PDU limits: FC03 reads up to 125 registers, FC16 writes up to 123.
MAX_READ_WORDS = 125
MAX_WRITE_WORDS = 123

Device = Literal["S", "X", "Y", "T", "M", "C", "D"]


# ---------------------------------------------------------------- the Delta address map


@dataclass(frozen=True)
class Area:
    """A contiguous run of one device type and the Modbus address of its first element."""

    device: Device
    first: int
    last: int
    base: int
    bits: bool
    octal: bool = False
    words: int = 1  # Modbus registers per element: 2 for the 32-bit counters C200-C255

    def contains(self, number: int) -> bool:
        """True when device number `number` lies in this area."""
        return self.first <= number <= self.last

    def address(self, number: int) -> int:
        """The Modbus PDU address of element `number` (of its low word when it has two)."""
        return self.base + (number - self.first) * self.words

    @property
    def last_address(self) -> int:
        """The Modbus address of the last element's last register."""
        return self.address(self.last) + self.words - 1


AREAS: tuple[Area, ...] = (
    Area("S", 0, 1023, 0x0000, bits=True),
    Area("X", 0, 0o377, 0x0400, bits=True, octal=True),
    Area("Y", 0, 0o377, 0x0500, bits=True, octal=True),
    Area("T", 0, 255, 0x0600, bits=True),
    Area("M", 0, 1535, 0x0800, bits=True),
    Area("M", 1536, 4095, 0xB000, bits=True),
    Area("C", 0, 255, 0x0E00, bits=True),
    # A timer's and a 16-bit counter's present value (FC03/FC06/FC16) share the contact's address;
    # the 32-bit counters' values sit two registers each, low word first, from 0x0700.
    Area("T", 0, 255, 0x0600, bits=False),
    Area("C", 0, 199, 0x0E00, bits=False),
    Area("C", 200, 255, 0x0700, bits=False, words=2),
    Area("D", 0, 4095, 0x1000, bits=False),
    Area("D", 4096, 11999, 0x9000, bits=False),
)

_OPERAND = re.compile(r"^([SXYTMCD])([0-9]+)$")


@dataclass(frozen=True)
class Operand:
    """One PLC device element, e.g. `D100` or `Y10` (X/Y numbers are octal, as Delta prints them)."""

    device: Device
    number: int

    @classmethod
    def parse(cls, text: str) -> Operand:
        """Read `D100`, `M1002`, `X17`; raises ValueError on anything else."""
        match = _OPERAND.match(text.strip().upper())
        if not match:
            raise ValueError(f"not a PLC operand: {text!r}")
        device, digits = cast("Device", match.group(1)), match.group(2)  # the pattern matches only devices
        number = int(digits, 8) if area_of(device, 0).octal else int(digits)
        area_of(device, number)
        return cls(device, number)

    def __str__(self) -> str:
        digits = format(self.number, "o") if area_of(self.device, 0).octal else str(self.number)
        return f"{self.device}{digits}"

    @property
    def address(self) -> int:
        """The Modbus PDU address."""
        return area_of(self.device, self.number).address(self.number)


def area_of(device: str, number: int) -> Area:
    """The area holding `device` element `number`; ValueError when there is none."""
    for area in AREAS:
        if area.device == device and area.contains(number):
            return area
    raise ValueError(f"{device}{number}: outside the DVP-SV2 device range")


def value_address(device: str, number: int) -> int:
    """The Modbus address (register space) of a T, C or D element's value, of its low word when it has two."""
    for area in AREAS:
        if area.device == device and not area.bits and area.contains(number):
            return area.address(number)
    raise ValueError(f"{device}{number}: no value register on the DVP-SV2")


def d_address(number: int) -> int:
    """Modbus address of data register D`number`."""
    return area_of("D", number).address(number)


def split_requests(device: Device, first: int, count: int, max_count: int) -> list[tuple[int, int]]:
    """Split `count` elements from `first` into (first, count) requests within one area and `max_count`."""
    pieces = []
    number, remaining = first, count
    while remaining > 0:
        area = area_of(device, number)
        n = min(remaining, max_count, area.last - number + 1)
        pieces.append((number, n))
        number, remaining = number + n, remaining - n
    return pieces


def int32_to_words(values) -> np.ndarray:
    """Signed 32-bit values to Delta word order (low word first), as uint16."""
    return np.asarray(values, dtype="<i4").reshape(-1).view("<u2").astype(np.uint16)


def words_to_int32(words) -> np.ndarray:
    """Delta word pairs (low word first) back to signed 32-bit values, as int64."""
    return np.asarray(words, dtype="<u2").reshape(-1).view("<i4").astype(np.int64)


# ---------------------------------------------------------------- the mailbox


class Command(enum.IntEnum):
    """Command codes the PC writes to `cmd_code`."""

    START = 1  # run `cmd_count` segments of bank `cmd_arg`; queued if a chunk is running (or at a belt count)
    STOP = 2  # ramped stop at the next segment boundary; drops a queued chunk
    RESET = 3  # clear a latched fault (ErrorStop -> Standstill, or Disabled after an E-stop)
    SET_POSITION = 4  # declare the axes' positions (`cmd_position`): Disabled/Standstill -> Standstill
    VALVE = 5  # vacuum valve output on (`cmd_arg` = 1) or off (0)


class CommandResult(enum.IntEnum):
    """The PLC's answer to the command whose sequence number it echoes in `ack_seq`."""

    ACCEPTED = 0
    UNKNOWN_COMMAND = 1
    BAD_ARGUMENT = 2  # bank, segment count, flags or segment time out of range; bank busy
    NOT_READY = 3  # the axes' state does not allow the command
    QUEUE_FULL = 4  # a chunk is already queued behind the running one
    POSITION_MISMATCH = 5  # START: the axes are not where the table starts
    BAD_TABLE = 6  # START: a segment's frequency is over 200 kHz or too low for its count


class AxisState(enum.IntEnum):
    """PLCopen-style axis state word."""

    DISABLED = 0  # position not declared (power-up, after an E-stop)
    STANDSTILL = 1
    DISCRETE_MOTION = 2
    STOPPING = 3
    ERROR_STOP = 4  # latched fault; needs RESET
    HOMING = 5  # reserved for a homing routine; SET_POSITION completes within one scan


class Fault(enum.IntEnum):
    """Latched fault codes, in `fault` and per axis in `axis_error`."""

    NONE = 0
    WATCHDOG = 1  # PC heartbeat unchanged for longer than `heartbeat_timeout_ms`
    ESTOP = 2  # the E-stop circuit opened: drives unpowered, positions lost
    UNDERRUN = 3  # a chunk flagged "continues" ended with nothing queued
    POSITION_MISMATCH = 4  # a queued chunk's start position differs from where the axes are


class IoBit(enum.IntFlag):
    """Bits of the `io` status word, a mirror of the I/O and the queue the PC reads with the status."""

    VALVE = 1  # Y10, the vacuum valve output
    VACUUM = 2  # X10, the vacuum switch input
    ESTOP_OK = 4  # X11, the E-stop circuit is closed
    QUEUED = 8  # a chunk waits behind the running one
    WAITING = 16  # the running chunk waits for its start count (START_AT_COUNT): the axes stand still


START_CONTINUES = 1  # `cmd_flags` bit: more chunks follow this one without a stop
# `cmd_flags` bit: start on the first scan where the belt encoder's counter C251 has reached `cmd_start_count`:
# (C251 - cmd_start_count) >= 0 as a signed 32-bit difference, right across the wrap. From rest at once; queued
# behind a running chunk, from the boundary where that one ends (the axes stand still until the count).
START_AT_COUNT = 2
# `cmd_flags` bits: switch the vacuum valve Y10 off / on on the scan the chunk starts (a queued chunk: on the
# boundary it takes over at), so a grasp or a release chained behind a motion needs no command at the boundary.
# Not both.
START_VALVE_OFF = 4
START_VALVE_ON = 8
START_FLAGS = START_CONTINUES | START_AT_COUNT | START_VALVE_OFF | START_VALVE_ON
# A START at rest has its whole table checked in one long scan: this long per segment on a DVP-SV2 (s), from the
# soft PLC's instruction times (tools/softplc_scan_time.py: 80 ms for 180 segments).
CHECK_S_PER_SEGMENT_AT_REST = 0.45e-3
# While a chunk runs, the program checks a queued START's table this many (count, frequency) pairs per scan
# (P16), so that no scan delays a segment boundary; the START is answered, and queued, when the check ends.
CHECK_PAIRS_PER_SCAN = 2


@dataclass(frozen=True)
class Field:
    """A mailbox entry: `count` elements of `words` words each (2 = 32-bit), starting at D`d`."""

    name: str
    d: int
    writer: Literal["plc", "pc"]
    description: str
    words: int = 1
    count: int = 1

    @property
    def span(self) -> int:
        """Number of D registers the entry occupies."""
        return self.words * self.count

    @property
    def last(self) -> int:
        """The last D register of the entry."""
        return self.d + self.span - 1

    def element(self, index: int) -> int:
        """The first D register of element `index`."""
        if not 0 <= index < self.count:
            raise IndexError(f"{self.name}[{index}]")
        return self.d + index * self.words


STATUS_FIELDS: tuple[Field, ...] = (
    Field("version", 100, "plc", "mailbox version of the loaded program"),
    Field("plc_heartbeat", 101, "plc", "incremented by the PLC every scan"),
    Field("fault", 102, "plc", "latched fault code (Fault), 0 when healthy"),
    Field("ack_seq", 103, "plc", "sequence number of the last command the PLC has read"),
    Field("done_seq", 104, "plc", "sequence number of the last START chunk that ran to its end"),
    Field("cmd_result", 105, "plc", "CommandResult of the command in ack_seq"),
    Field("running_seq", 106, "plc", "sequence number of the chunk being executed, 0 when none"),
    Field("segment_index", 107, "plc", "index of the segment being executed in the running chunk or stop ramp"),
    Field("io", 108, "plc", "IoBit mirror: valve, vacuum switch, E-stop circuit, chunk queued"),
    Field("queued_seq", 109, "plc", "sequence number of the queued chunk, 0 when none"),
    Field("position", 110, "plc", "commanded position, pulses (signed 32-bit), per axis", words=2, count=AXES),
    Field("axis_state", 118, "plc", "AxisState per axis", count=AXES),
    Field("axis_error", 122, "plc", "Fault per axis", count=AXES),
    Field("belt_count", 126, "plc", "belt encoder count: high-speed counter BELT_ENCODER, copied every scan "
          "(signed 32-bit, wraps around)", words=2),
    Field("start_count", 128, "plc", "belt_count on the scan the last chunk started from rest (its first "
          "pulses), latched: the exact start of a START_AT_COUNT chunk", words=2),
)
COMMAND_FIELDS: tuple[Field, ...] = (
    # A START's 32-bit argument outside the one-request command block D133-D145 (whose sequence number
    # stays last) and clear of the status block: the PC writes it in a request of its own before the command.
    Field("cmd_start_count", 98, "pc", "START with START_AT_COUNT: the belt count to start at (signed 32-bit); "
          "written before the command", words=2),
    Field("pc_heartbeat", 130, "pc", "incremented by the PC; the PLC watches it change"),
    Field("heartbeat_timeout_ms", 131, "pc", "watchdog time, ms; 0 disarms the watchdog"),
    Field("segment_ms", 132, "pc", "segment time, ms, latched at each START"),
    Field("cmd_code", 133, "pc", "Command code"),
    Field("cmd_arg", 134, "pc", "START: bank 0/1; VALVE: 1 on, 0 off"),
    Field("cmd_count", 135, "pc", "START: number of segments in the bank"),
    Field("cmd_flags", 136, "pc", "START: bit 0 = more chunks follow (START_CONTINUES), bit 1 = start at "
          "belt count cmd_start_count (START_AT_COUNT), bit 2 / bit 3 = valve off / on as the chunk starts "
          "(START_VALVE_OFF / START_VALVE_ON, not both)"),
    Field("cmd_position", 137, "pc", "START: expected start position; SET_POSITION: new position, pulses",
          words=2, count=AXES),
    Field("cmd_seq", 145, "pc", "command sequence number; written last, a change makes the PLC act"),
)
FIELDS: dict[str, Field] = {f.name: f for f in STATUS_FIELDS + COMMAND_FIELDS}
STATUS_FIRST = STATUS_FIELDS[0].d
STATUS_WORDS = STATUS_FIELDS[-1].last - STATUS_FIRST + 1
COMMAND_FIRST = FIELDS["cmd_code"].d


# ---------------------------------------------------------------- segment-table banks

# One segment: per axis a signed 32-bit pulse count and a 32-bit pulse frequency (Hz).
SEGMENT_WORDS_PER_AXIS = 4
SEGMENT_WORDS = SEGMENT_WORDS_PER_AXIS * AXES


@dataclass(frozen=True)
class Bank:
    """One segment-table buffer: `segments` segments of SEGMENT_WORDS words from D`d`."""

    index: int
    d: int
    segments: int

    @property
    def words(self) -> int:
        """Number of D registers the bank occupies."""
        return self.segments * SEGMENT_WORDS

    @property
    def last(self) -> int:
        """The last D register of the bank."""
        return self.d + self.words - 1


# Two banks for double buffering, both above the D4095/D4096 seam and clear of the special
# registers D1000-D1999, so no table request ever crosses a seam.
BANKS: tuple[Bank, ...] = (Bank(0, 4100, 180), Bank(1, 7100, 180))
BANK_SEGMENTS = BANKS[0].segments


def writable_ranges() -> tuple[tuple[int, int], ...]:
    """The D ranges (first, last) the PC may write; the emulator refuses writes anywhere else."""
    ranges: list[tuple[int, int]] = []
    for field in sorted(COMMAND_FIELDS, key=lambda f: f.d):  # contiguous PC words as one range
        if ranges and ranges[-1][1] + 1 == field.d:
            ranges[-1] = (ranges[-1][0], field.last)
        else:
            ranges.append((field.d, field.last))
    return tuple(ranges) + tuple((bank.d, bank.last) for bank in BANKS)


# ---------------------------------------------------------------- I/O and the program's own devices


@dataclass(frozen=True)
class Pin:
    """A named PLC device (or `span` consecutive ones) that the program or the wiring uses."""

    name: str
    operand: str
    description: str
    span: int = 1

    def operands(self) -> tuple[Operand, ...]:
        """Every device element the entry covers."""
        first = Operand.parse(self.operand)
        return tuple(Operand(first.device, first.number + i) for i in range(self.span))


# Pulse outputs, in joint order (z, j1, j2, j3) on CH0-CH3.
PULSE_CHANNELS: tuple[tuple[Pin, Pin], ...] = tuple(
    (
        Pin(f"{axis}_pulse", f"Y{2 * ch}", f"CH{ch} pulse output, axis {axis}"),
        Pin(f"{axis}_direction", f"Y{2 * ch + 1}", f"CH{ch} direction output, axis {axis}"),
    )
    for ch, axis in enumerate(AXIS_NAMES)
)
IO_PINS: tuple[Pin, ...] = (
    Pin("vacuum_valve", "Y10", "vacuum valve solenoid (24 V DC output)"),
    Pin("vacuum_switch", "X10", "vacuum switch, closed when the cup holds vacuum"),
    Pin("estop_ok", "X11", "E-stop circuit monitor, closed while the E-stop chain is healthy"),
)
# Devices private to the PLC program: the PC never reads or writes them.
PROGRAM_DEVICES: tuple[Pin, ...] = (
    Pin("executing", "M200", "segments are being executed (a chunk or a stop ramp)"),
    Pin("ramping", "M201", "the segments are a stop ramp"),
    Pin("faulted", "M202", "a fault is latched"),
    Pin("queued", "M203", "a chunk is queued"),
    Pin("referenced", "M204", "positions declared (SET_POSITION) and not lost since"),
    Pin("segment_due", "M205", "load the next segment and turn the drives on this scan"),
    Pin("stop_pending", "M206", "ramp down at the next segment boundary"),
    Pin("checking", "M207", "a START's table is being checked, two (count, frequency) pairs per scan"),
    Pin("waiting", "M208", "the running chunk waits for its start count (START_AT_COUNT): nothing is timed"),
    Pin("drive", "M210", "DDRVI drive contacts of CH0-CH3", span=4),
    Pin("io_mirror", "M220", "valve, vacuum, E-stop circuit, queued and waiting bits (and three spare) copied "
        "into the io word", span=8),
    Pin("axis_finished", "M230", "CH0-CH3 finished the segment's pulses (or had none)", span=4),
    Pin("segment_clock", "T246", "1 ms accumulative timer: time since the running chunk or ramp began"),
    Pin("heartbeat_age", "T247", "1 ms accumulative timer: time since pc_heartbeat last changed"),
    Pin("last_cmd_seq", "D300", "the last cmd_seq acted on"),
    Pin("last_heartbeat", "D301", "the last pc_heartbeat value seen"),
    Pin("run_bank_d", "D303", "first D register of the running bank"),
    Pin("run_count", "D304", "segments in the running chunk"),
    Pin("run_flags", "D305", "flags of the running chunk"),
    Pin("queue_bank_d", "D307", "first D register of the queued bank"),
    Pin("queue_count", "D308", "segments in the queued chunk"),
    Pin("queue_flags", "D309", "flags of the queued chunk"),
    Pin("boundary_ms", "D310", "segment clock value at which the current segment ends, 32-bit", span=2),
    Pin("run_segment_ms", "D312", "segment time latched at START, ms"),
    Pin("ramp_remaining", "D314", "ramp multiplier K - j, 32-bit", span=2),
    Pin("check_next", "D316", "the START table check's next pair, as an offset from D4100"),
    Pin("check_left", "D317", "scans of the START's table check still to go (two pairs each)"),
    Pin("state_scratch", "D318", "axis state being composed"),
    Pin("result_scratch", "D319", "result of the command being executed, copied to cmd_result with the ack"),
    Pin("scratch", "D320", "scratch words for the table check and the ramp arithmetic", span=14),
    Pin("window", "D334", "9 x segment_ms, 9 x segment_ms - 1, 180 x segment_ms, each 32-bit", span=6),
    Pin("segment_count", "D340", "pulse count per axis of the segment being output, 32-bit", span=8),
    Pin("start_valve", "D348", "a START's valve action (0 none, 1 off, 2 on) and motion flags (bits 0-1): "
        "cmd_flags / 4 and its remainder", span=2),
    Pin("ramp_base", "D350", "per-axis count the stop ramp starts from, 32-bit", span=8),
    Pin("queue_valve", "D358", "the queued chunk's valve action (0 none, 1 off, 2 on)"),
    Pin("run_valve", "D359", "the running chunk's valve action, taken as it starts"),
    Pin("queue_position", "D360", "expected start position of the queued chunk, 32-bit", span=8),
    Pin("segment_frequency", "D370", "pulse frequency per axis of the segment being output, 32-bit", span=8),
    Pin("start_target", "D380", "the waiting chunk's start count, 32-bit", span=2),
    Pin("start_difference", "D382", "C251 - start_target, 32-bit (the scan's start test)", span=2),
)
# DVP-SV2 special devices the program uses. They differ between Delta models; check each one in
# the DVP-ES2/EX2/SS2/SA2/SX2/SE/TP programming manual for the target before loading the program.
SPECIAL_DEVICES: tuple[Pin, ...] = (
    Pin("always_on", "M1000", "normally-open contact, ON while in RUN"),
    Pin("first_scan", "M1002", "ON for the first scan after RUN"),
    Pin("ch0_done", "M1029", "CH0 pulse output completed"),
    Pin("ch1_done", "M1030", "CH1 pulse output completed"),
    Pin("ch2_done", "M1036", "CH2 pulse output completed"),
    Pin("ch3_done", "M1037", "CH3 pulse output completed"),
    Pin("com2_keep", "M1120", "keep the COM2 protocol set in D1120"),
    Pin("com2_rtu", "M1143", "COM2 in Modbus RTU mode (OFF = ASCII)"),
    Pin("hsc_ab_multiplier", "D1022", "A/B phase counters' multiplier (1, 2 or 4 edges per cycle)"),
    Pin("ch0_position", "D1030", "CH0 current position, 32-bit", span=2),
    Pin("com2_protocol", "D1120", "COM2 protocol word (baud, data bits, parity, stop bits)"),
    Pin("com2_station", "D1121", "COM2 Modbus station number"),
    Pin("ch1_position", "D1336", "CH1 current position, 32-bit", span=2),
    Pin("ch2_position", "D1338", "CH2 current position, 32-bit", span=2),
    Pin("ch3_position", "D1340", "CH3 current position, 32-bit", span=2),
    Pin("ch0_ramp_ms", "D1343", "CH0 acceleration/deceleration time, ms"),
    Pin("ch1_ramp_ms", "D1353", "CH1 acceleration/deceleration time, ms"),
    Pin("ch2_ramp_ms", "D1381", "CH2 acceleration/deceleration time, ms"),
    Pin("ch3_ramp_ms", "D1382", "CH3 acceleration/deceleration time, ms"),
)
IO_BY_NAME: dict[str, Pin] = {pin.name: pin for pin in IO_PINS}


@dataclass(frozen=True)
class HighSpeedCounter:
    """A 32-bit high-speed counter of the DVP-SV2 counting an A/B (quadrature) input pair in hardware.

    The program enables it with DCNT and copies its value into a status word every scan; `multiplier`
    is the value the program writes to `multiplier_register`: edges counted per A/B cycle (4: every
    edge of both phases, the quadrature count of `conveyor.encoder_counts_per_mm`)."""

    name: str
    counter: str
    phase_a: str
    phase_b: str
    multiplier_register: str
    multiplier: int
    description: str

    def pins(self) -> tuple[Pin, Pin]:
        """The two inputs it counts, as pins."""
        return (Pin(f"{self.name}_a", self.phase_a, f"{self.description}, phase A"),
                Pin(f"{self.name}_b", self.phase_b, f"{self.description}, phase B"))


# Assumption (confirm in the DVP-SV2 manual): C251 is the 2-phase 2-input counter on X0 (A) and X1 (B),
# with no reset or start input, counting up while A leads B; D1022 sets the A/B multiplier (1, 2, 4).
# X0/X1 are free: the program's other inputs are X10/X11.
BELT_ENCODER = HighSpeedCounter("belt_encoder", "C251", "X0", "X1", "D1022", 4,
                                "belt encoder (A/B phase quadrature)")
HIGH_SPEED_COUNTERS: tuple[HighSpeedCounter, ...] = (BELT_ENCODER,)


def locate(address: int, *, bits: bool) -> tuple[Device, int] | None:
    """The (device, number) at a Modbus address in the bit or the register space, or None."""
    for area in AREAS:
        if area.bits == bits and area.base <= address <= area.last_address:
            return area.device, area.first + (address - area.base) // area.words
    return None
