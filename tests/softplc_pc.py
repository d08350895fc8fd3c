"""The PC's side of the mailbox against a `SoftPlc` in virtual time, for the soft PLC tests."""

from pathlib import Path

import numpy as np

from hil.plc import softplc
from hil.plc.client import PlcStatus
from hil.plc.pulses import SegmentTable, segment_table
from hil.plc.registers import (
    BANKS,
    COMMAND_FIRST,
    FIELDS,
    START_CONTINUES,
    START_VALVE_OFF,
    START_VALVE_ON,
    STATUS_FIRST,
    STATUS_WORDS,
    Command,
    CommandResult,
    int32_to_words,
)
from hil.plc.softplc import SoftPlc

SCAN_S = 0.001


def program_path() -> Path:
    """The program under test (looked up at call time, so a check of an older program can swap it)."""
    return softplc.PROGRAM_PATH


class Pc:
    """A SoftPlc running the mailbox program, and the PC that talks to it, at a virtual time `t`."""

    def __init__(self, program: Path | None = None, *, scan_s: float = SCAN_S, segment_ms: int = 10):
        self.t = 100.0
        self.plc = SoftPlc(program or program_path(), now_s=self.t, scan_s=scan_s)
        self.seq = 0
        self.heartbeat = 0
        self.write(FIELDS["segment_ms"].d, [segment_ms])

    def at(self, t: float) -> "Pc":
        self.t = t
        return self

    def wait(self, s: float) -> "Pc":
        self.t += s
        return self

    def write(self, d: int, words) -> None:
        self.plc.write_words("D", d, [int(w) & 0xFFFF for w in words], self.t)

    def status(self) -> PlcStatus:
        return PlcStatus.from_words(self.plc.read_words("D", STATUS_FIRST, STATUS_WORDS, self.t))

    def send(self, code: int, *, arg=0, count=0, flags=0, positions=(0, 0, 0, 0), seq: int | None = None) -> int:
        """Write one command block (sequence number last) without waiting; returns its sequence number."""
        if seq is None:
            self.seq = self.seq % 0xFFFF + 1
            seq = self.seq
        self.write(COMMAND_FIRST, [int(code), arg, count, flags, *int32_to_words(positions), seq])
        return seq

    def acked(self, seq: int, *, within_s: float = 0.5) -> PlcStatus | None:
        """The status once `ack_seq` shows `seq`, scan by scan; None if it never does within `within_s`."""
        for _ in range(round(within_s / self.plc.scan_s)):
            self.t += self.plc.scan_s
            status = self.status()
            if status.ack_seq == seq:
                return status
        return None

    def command(self, code: int, **words) -> CommandResult:
        status = self.acked(self.send(code, **words))
        assert status is not None, "no acknowledgement"
        return CommandResult(status.cmd_result)

    def beat(self) -> None:
        self.heartbeat += 1
        self.write(FIELDS["pc_heartbeat"].d, [self.heartbeat])

    def arm(self, timeout_ms: int) -> None:
        self.beat()
        self.write(FIELDS["heartbeat_timeout_ms"].d, [timeout_ms])

    def load(self, bank: int, table: SegmentTable) -> None:
        self.write(BANKS[bank].d, table.words())

    def start(self, bank: int, table: SegmentTable, *, continues=False, valve: bool | None = None) -> CommandResult:
        self.load(bank, table)
        flags = START_CONTINUES if continues else 0
        if valve is not None:
            flags |= START_VALVE_ON if valve else START_VALVE_OFF
        return self.command(Command.START, arg=bank, count=table.n_segments, flags=flags,
                            positions=table.start_counts)


def ramp_table(start, per_segment, n, segment_ms: int = 10) -> SegmentTable:
    """`n` segments from `start` moving `per_segment` pulses each."""
    start = np.asarray(start)
    return segment_table(start, start + np.outer(np.arange(1, n + 1), per_segment), segment_ms)
