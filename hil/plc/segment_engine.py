"""The mailbox model's axes: the table running and the one queued, segment by segment, and stop ramps.

`SegmentEngine` is the motion half of `hil.plc.emulator.MailboxMachine`: where the axes stand,
which chunk runs and which waits, the stop ramp a stop or fault adds, the axes' state and the
latched fault. The machine decides when a segment ends; the engine decides what follows. `BeltTrigger` is the
start of a chunk at a belt count (START_AT_COUNT): the scan on which the counter reaches it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.plc.pulses import pulse_frequencies_hz, stop_ramp_counts
from hil.plc.registers import AXES, AxisState, CommandResult, Fault
from hil.plc.softplc_memory import EncoderInput

INT32_MIN = -(2**31)
TIE_S = 1e-9  # events this close together happen in one scan


@dataclass
class Chunk:
    """A table being executed or waiting: a START's bank contents, or the segments of a stop ramp."""

    seq: int
    bank: int | None
    counts: np.ndarray
    frequencies_hz: np.ndarray
    segment_s: float
    expected_start: np.ndarray
    continues: bool
    valve: bool | None = None  # the valve output as the chunk starts (None: left as it is)
    start_count: int | None = None  # the belt count a START_AT_COUNT chunk waits for

    @property
    def n_segments(self) -> int:
        """The number of segments in the table."""
        return len(self.counts)


def emitted(count: np.ndarray, frequency_hz: np.ndarray, elapsed_s: float) -> np.ndarray:
    """Pulses a train of `count` at `frequency_hz` has sent `elapsed_s` after it began."""
    # The microsecond of slack keeps float time arithmetic from losing a pulse at a segment's end.
    sent = np.minimum(np.abs(count), np.floor(frequency_hz * (max(elapsed_s, 0.0) + 1e-6)).astype(np.int64))
    return np.sign(count) * sent


class SegmentEngine:
    """The axes' position, running and queued chunks, stop ramps, state and latched fault."""

    def __init__(self, *, now_s: float):
        self.position = np.zeros(AXES, dtype=np.int64)  # at the start of the current segment
        self.run: Chunk | None = None
        self.segment = 0
        self.segment_start_s = now_s
        self.queue: Chunk | None = None
        self.ramping = False
        self.stop_pending = False
        self.waiting = False  # the running chunk waits for its start count: nothing is timed or sent
        self.state = AxisState.DISABLED
        self.fault = Fault.NONE
        self.referenced = False
        self.done_seq = 0

    def position_at(self, now_s: float) -> np.ndarray:
        """Commanded position per axis (pulses) at `now_s`, within the current segment."""
        if self.run is None or self.waiting:
            return self.position.copy()
        elapsed = now_s - self.segment_start_s
        k = self.segment
        return self.position + emitted(self.run.counts[k], self.run.frequencies_hz[k], elapsed)

    def segment_end_s(self) -> float | None:
        """When the current segment ends, or None at rest or while the chunk waits for its start count."""
        return self.segment_start_s + self.run.segment_s if self.run is not None and not self.waiting else None

    def holds(self, bank: int) -> bool:
        """True while the table of bank `bank` is running or queued."""
        return any(chunk is not None and chunk.bank == bank for chunk in (self.run, self.queue))

    def not_ready(self, bank: int, segment_ms: int) -> CommandResult | None:
        """Why the axes cannot take a START of `bank` now (None: they can, at rest or queued)."""
        if (self.fault != Fault.NONE or self.ramping or self.stop_pending
                or self.state not in (AxisState.STANDSTILL, AxisState.DISCRETE_MOTION)):
            return CommandResult.NOT_READY
        running = self.run
        if running is not None and self.queue is not None:
            return CommandResult.QUEUE_FULL
        if running is not None and (running.bank == bank or running.segment_s != segment_ms / 1000.0):
            return CommandResult.BAD_ARGUMENT
        return None

    def begin(self, chunk: Chunk, now_s: float) -> None:
        """Start running `chunk` at rest, its first segment from `now_s`."""
        self.run, self.segment, self.segment_start_s = chunk, 0, now_s
        self.waiting = False
        self.state = AxisState.DISCRETE_MOTION

    def wait(self, chunk: Chunk) -> None:
        """Take `chunk` at rest to start later (`begin`), when the belt reaches its start count: it runs (and
        holds its bank, and a chunk may queue behind it) but sends nothing until then."""
        self.run, self.segment, self.waiting = chunk, 0, True
        self.state = AxisState.DISCRETE_MOTION

    def reference(self, position: np.ndarray) -> bool:
        """Declare the axes at `position` (pulses); False, changing nothing, while moving or in a fault."""
        if self.run is not None or self.state not in (AxisState.DISABLED, AxisState.STANDSTILL):
            return False
        self.position = position
        self.referenced = True
        self.state = AxisState.STANDSTILL
        return True

    def clear_fault(self) -> None:
        """Clear the latched fault (the axes at rest): standing still if referenced, else disabled."""
        self.fault = Fault.NONE
        self.state = AxisState.STANDSTILL if self.referenced else AxisState.DISABLED

    def finish_segment(self, t_s: float) -> None:
        """End the current segment at `t_s`: the next one, the queued chunk, a stop ramp or rest."""
        run = self.run
        assert run is not None  # only a running table has segments to finish
        last = run.counts[self.segment]
        self.position = self.position + last
        self.segment += 1
        self.segment_start_s = t_s
        if self.stop_pending:
            self._begin_ramp(last)
            return
        if self.segment < run.n_segments:
            return
        if not self.ramping:
            self.done_seq = run.seq
        if self.ramping or (self.queue is None and not run.continues):
            self._settle()
        elif self.queue is None:
            self.latch(Fault.UNDERRUN)
            self._begin_ramp(last)
        elif np.any(self.queue.expected_start != self.position):
            self.queue = None
            self.latch(Fault.POSITION_MISMATCH)
            self._begin_ramp(last)
        else:  # the queued chunk takes over; one at a belt count waits for it from this boundary on
            self.run, self.queue, self.segment = self.queue, None, 0
            self.waiting = self.run.start_count is not None

    def stop(self) -> None:
        """Stop a running table with a ramp at its next segment boundary, dropping the queued one; a chunk
        still waiting for its start count has sent nothing and ends at once."""
        if self.waiting:
            self._settle()
        elif self.run is not None and not self.ramping:
            self.stop_pending = True
            self.queue = None
            self.state = AxisState.STOPPING

    def latch(self, fault: Fault) -> None:
        """Latch `fault` (the first one stays) and stop the axes."""
        if self.fault == Fault.NONE:
            self.fault = fault
        if self.run is None:
            self.state = AxisState.ERROR_STOP
        else:
            self.stop()

    def emergency_stop(self, now_s: float) -> None:
        """Stop dead at `now_s` (the E-stop circuit opened): no ramp, the reference is lost."""
        self.position = self.position_at(now_s)
        self.run, self.queue, self.segment = None, None, 0
        self.ramping = self.stop_pending = self.waiting = False
        self.referenced = False
        if self.fault == Fault.NONE:
            self.fault = Fault.ESTOP
        self.state = AxisState.ERROR_STOP

    def _begin_ramp(self, last_counts: np.ndarray) -> None:
        self.stop_pending = False
        self.queue = None
        ramp = stop_ramp_counts(last_counts)
        moving_rows = np.flatnonzero(np.any(ramp != 0, axis=1))
        if not len(moving_rows):
            self._settle()
            return
        ramp = ramp[: moving_rows[-1] + 1]
        run = self.run
        assert run is not None  # a ramp follows a running table
        segment_ms = round(run.segment_s * 1000)
        self.run = Chunk(0, None, ramp, pulse_frequencies_hz(ramp, segment_ms), run.segment_s,
                         self.position.copy(), continues=False)
        self.segment = 0
        self.ramping = True
        self.state = AxisState.STOPPING

    def _settle(self) -> None:
        self.run, self.queue, self.segment = None, None, 0
        self.ramping = self.stop_pending = self.waiting = False
        self.state = AxisState.ERROR_STOP if self.fault != Fault.NONE else AxisState.STANDSTILL


def reached(count: int, target: int) -> bool:
    """True when the belt counter `count` has reached `target`: (count - target) >= 0 as a signed 32-bit
    difference, right across the counter's wrap."""
    return (count - target - INT32_MIN) % 2**32 + INT32_MIN >= 0


class BeltTrigger:
    """A START at a belt count: its target, the scans that have tested it, and the count latched at the
    last start from rest. The program tests the counter every scan, as taken in at the scan's start;
    scan n runs at t0 + n x scan_s (the soft PLC's schedule), so both models start on the same scan."""

    def __init__(self, *, t0_s: float, scan_s: float):
        self.t0_s, self.scan_s = t0_s, scan_s
        self.target = 0
        self.tested_s = t0_s  # the scans up to this time have tested the target
        self.latched = 0

    def arm(self, target: int, count: int, now_s: float) -> bool:
        """Take `target` in this scan, whose counter reads `count`; True when it is reached already."""
        self.target, self.tested_s = target, now_s
        return reached(count, target)

    def tested(self, now_s: float, *, input_due: bool) -> None:
        """The scans up to `now_s` have tested the target; with an input or a write about to arrive at
        `now_s` (`input_due`), not the scan at `now_s`, which takes it in."""
        self.tested_s = max(self.tested_s, now_s - self.scan_s / 2 if input_due else now_s)

    def first_scan_s(self, encoder: EncoderInput, until_s: float) -> float | None:
        """The first scan after the last one tested, up to `until_s`, whose counter has reached the target."""
        first = math.floor((self.tested_s - self.t0_s) / self.scan_s + 1e-7) + 1
        last = math.floor((until_s + TIE_S - self.t0_s) / self.scan_s + 1e-7)
        if last < first:
            return None
        times_s = self.t0_s + np.arange(first, last + 1) * self.scan_s
        edges = encoder.fed + encoder.rate_base + np.floor(encoder.rate_per_s * (times_s - encoder.rate_since_s) + 1e-9)
        difference = (edges.astype(np.int64) - self.target - INT32_MIN) % 2**32 + INT32_MIN
        hits = np.flatnonzero(difference >= 0)
        return float(times_s[hits[0]]) if len(hits) else None
