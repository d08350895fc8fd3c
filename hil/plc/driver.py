"""`PlcAxisDriver`: planned joint trajectories executed on the PLC through the mailbox.

Per phase the caller gives the planned joint positions (z, j1, j2, j3 in m / rad) sampled at
t = k × segment time (`pulses.segment_times_s`). The driver rounds them to absolute pulse counts,
checks them against the joint limits, and turns them into a segment table that starts at the
count it last commanded, so rounding never accumulates across phases. Tables longer than a bank
are streamed: the first chunk is downloaded and started (all axes on one scan), and each further
chunk is downloaded into the idle bank and queued while the other runs (double buffering).

Phases queue: a phase may be given while the one before it still runs. An *armed* phase is
started (or queued behind the running chunk, for a blend) as soon as a bank is free; an unarmed
one is only downloaded ahead into the idle bank and started when `arm` is called, so the next
phase costs one command at the boundary, not a download. Each phase's start is known in the
PC's clock: the command's arrival for an immediate start, the end of the chunk it was queued
behind for a chained one (the PLC starts it on that segment boundary).

A phase from rest may be armed with a belt count (`arm(ticket, start_at_count=...)`, the PLC's raw
counter value): the PLC takes its first chunk at once but starts it on the first scan where its
belt encoder count reaches the target (START_AT_COUNT), so the motion meets the belt to a count
whatever the link's latency. Until then the phase has not started (`PhaseProgress.started_s` is
None); its start is dated from the first poll that sees it running, bounded by the last one that
saw it waiting, and the PLC latches the count of that scan (`PlcStatus.start_count`).

The driver is single-threaded: `service()` sends the heartbeat, polls the status, and feeds the
next chunk. `hil.plc.link.PlcLink` calls it in its own process at a fixed period; `run_phase`
does the same inline for scripts. On a broken link it asks for a stop once, marks the positions
unknown and raises; the PLC's watchdog stops the motors on its own if that request never arrives.
"""

from __future__ import annotations

import itertools
import math
import statistics
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hil.config import Scenario
from hil.errors import PlanningError
from hil.kinematics import load_geometry
from hil.plc.client import PlcClient, PlcCommError, PlcError, PlcFault, PlcStatus
from hil.plc.pulses import PulseScale, SegmentTable, count_limits, segment_table
from hil.plc.registers import (
    AXIS_NAMES,
    BANK_SEGMENTS,
    BANKS,
    CHECK_PAIRS_PER_SCAN,
    CHECK_S_PER_SEGMENT_AT_REST,
    MAX_SEGMENT_MS,
    MAX_WRITE_WORDS,
    SEGMENT_WORDS,
    AxisState,
)

# A phase's first sample may round one count away from where the last phase ended (float noise at
# an exact half count); the table then starts from the commanded count.
START_TOLERANCE_COUNTS = 1
# How long past its planned duration a phase may take before the driver gives up on it.
PHASE_GRACE_S = 2.0
# How long a phase armed with a belt count may wait for it (the belt standing still) before it overruns.
MAX_START_WAIT_S = 20.0
# A blending phase counts as done this long before its end, so the next phase's first chunk is
# downloaded and queued while this one still runs (more than a poll plus a table download on TCP).
BLEND_LEAD_S = 0.1

# A chunk's download may take at most this share of the chunk's motion time, so the next chunk is
# always in the PLC before the running one ends, with the rest as margin for a busy PC.
DOWNLOAD_SHARE = 0.5
# Polls may take at most this share of the link's time: a slower link is polled less often.
MAX_POLL_SHARE = 0.5
# ... but at least this many polls (and heartbeats) per watchdog time.
MIN_POLLS_PER_WATCHDOG = 5
# Requests timed per figure when the link is measured at open.
PROBES = 3
# The PLC's heartbeat counter (+1 a scan) is read this far apart at open to measure its scan time (s).
SCAN_PROBE_S = 0.05
# A chunk is not cut shorter than this many segments to fit the one ahead (`LinkTiming.queued_segments`).
MIN_CHUNK_SEGMENTS = 4
def _rows(table: SegmentTable, first: int, end: int) -> SegmentTable:
    """Segments `first`..`end` of a table, starting at the count the earlier ones reach."""
    start = table.start_counts + table.counts[:first].sum(axis=0)
    return SegmentTable(start, table.counts[first:end], table.frequencies_hz[first:end], table.segment_ms)


# Progress of this many finished phases is kept for callers that look it up late.
KEEP_PROGRESS = 16

StatusHook = Callable[[PlcStatus], None]


@dataclass(frozen=True)
class LinkTiming:
    """The link measured at open: a word's share of a full FC16 write, one poll, and the segment time chosen."""

    write_s_per_word: float
    poll_s_cost: float
    requested_poll_s: float
    poll_s: float
    requested_segment_ms: int
    segment_ms: int
    scan_s: float  # the PLC's scan time, from its heartbeat counter

    def hand_over_s(self, behind_s: float = 0.0) -> float:
        """The longest the link takes to start a chunk of motion from rest once the motion before it has ended (a
        poll period to see it end, the download of a full chunk and the START at twice their measured cost, a busy
        PC's, and the PLC's check of that table in the START's scan); or, behind a dwell of `behind_s` counted from
        its start, queued while it runs (the first chunk cut to `queued_segments`), else at rest after it."""
        words_s = BANK_SEGMENTS * SEGMENT_WORDS * self.write_s_per_word
        at_rest_s = 2.0 * (self.poll_s + words_s + self.poll_s_cost) + BANK_SEGMENTS * CHECK_S_PER_SEGMENT_AT_REST
        if behind_s <= 0.0:
            return at_rest_s
        return min(self.queue_hand_over_s(self.queued_segments(behind_s)), behind_s + at_rest_s)

    def queue_hand_over_s(self, segments: int) -> float:
        """The longest the link takes to queue a chunk of `segments` behind a running chunk once a bank is free: a
        poll period to see it free, the download and the START at twice their measured cost (a busy PC), and the
        PLC's check of the table, `CHECK_PAIRS_PER_SCAN` (count, frequency) pairs a scan."""
        check_s = (math.ceil(segments * len(AXIS_NAMES) / CHECK_PAIRS_PER_SCAN) + 1) * self.scan_s
        return 2.0 * (self.poll_s + segments * SEGMENT_WORDS * self.write_s_per_word + self.poll_s_cost) + check_s

    def queued_segments(self, ahead_s: float) -> int:
        """The longest chunk (segments, at most a bank) the link can queue behind a chunk of `ahead_s` from that one's
        start (`queue_hand_over_s`), so the PLC runs it on from that one's end. A whole bank when that is too short
        for the chunk after it to be queued behind it in turn (a stream of ever shorter chunks would underrun), or
        fewer than MIN_CHUNK_SEGMENTS: then the chunk starts from rest behind that one, as it would uncut."""
        fixed_s = self.queue_hand_over_s(0) + self.scan_s  # the check's ceiling: at most one scan more
        per_segment_s = self.queue_hand_over_s(1) - self.queue_hand_over_s(0)
        segment_s = self.segment_ms / 1000.0
        if per_segment_s >= segment_s:
            return BANK_SEGMENTS  # the link hands a segment over slower than the PLC runs it
        # n segments can be followed by a chunk at least as long when n x segment_s - fixed_s >= n x per_segment_s.
        followed = max(MIN_CHUNK_SEGMENTS, math.ceil(fixed_s / (segment_s - per_segment_s)))
        fits = math.floor((ahead_s - fixed_s) / per_segment_s)
        return min(fits, BANK_SEGMENTS) if fits >= followed else BANK_SEGMENTS

    def to_json(self) -> dict:
        """For the run report: milliseconds and the chunk arithmetic."""
        chunk_words = BANK_SEGMENTS * SEGMENT_WORDS
        download_s = chunk_words * self.write_s_per_word / (1.0 - self.poll_s_cost / self.poll_s)
        return {
            "segment_ms": self.segment_ms,
            "requested_segment_ms": self.requested_segment_ms,
            "write_us_per_word": round(self.write_s_per_word * 1e6, 2),
            "poll_ms": round(self.poll_s * 1e3, 1),
            "requested_poll_ms": round(self.requested_poll_s * 1e3, 1),
            "poll_cost_ms": round(self.poll_s_cost * 1e3, 3),
            "chunk_download_s": round(download_s, 4),
            "chunk_motion_s": BANK_SEGMENTS * self.segment_ms / 1000.0,
            "plc_scan_ms": round(self.scan_s * 1e3, 3),
        }


def poll_s_for(poll_s_cost: float, requested_s: float, heartbeat_timeout_ms: int) -> float:
    """The poll (and heartbeat) period: the requested one, longer when polls would take more than
    MAX_POLL_SHARE of the link; refused when that leaves fewer than MIN_POLLS_PER_WATCHDOG per watchdog time."""
    poll_s = max(requested_s, poll_s_cost / MAX_POLL_SHARE)
    if poll_s > heartbeat_timeout_ms / 1000.0 / MIN_POLLS_PER_WATCHDOG:
        raise PlcError(f"a poll takes {poll_s_cost * 1e3:.1f} ms: too slow to keep {MIN_POLLS_PER_WATCHDOG} "
                       f"heartbeats per {heartbeat_timeout_ms} ms watchdog; use a faster link or a longer "
                       "backend.heartbeat_timeout_ms")
    return poll_s


def segment_ms_for(write_s_per_word: float, poll_s_cost: float, poll_s: float, requested_ms: int) -> int:
    """The shortest whole-ms segment time, at least `requested_ms`, whose chunk downloads within
    DOWNLOAD_SHARE of its motion time while polls take `poll_s_cost` of every `poll_s`.

    Per segment the link must send SEGMENT_WORDS words; with polls taking a share c = cost / period
    of the link, a chunk of n segments needs n·SEGMENT_WORDS·w / (1 − c) seconds of wire and runs
    n·T on the PLC, so T ≥ SEGMENT_WORDS·w / ((1 − c)·DOWNLOAD_SHARE)."""
    free_share = 1.0 - poll_s_cost / poll_s
    needed_ms = math.ceil(SEGMENT_WORDS * write_s_per_word / (free_share * DOWNLOAD_SHARE) * 1000.0 - 1e-9)
    if needed_ms > MAX_SEGMENT_MS:
        raise PlcError(f"the link needs {needed_ms} ms segments to stream (at most {MAX_SEGMENT_MS}): "
                       "use Modbus RTU at 115200 baud or TCP")
    return max(requested_ms, needed_ms)


@dataclass(frozen=True)
class PhaseProgress:
    """Where one queued phase stands: when it began on the PLC (PC monotonic clock) and whether it is over."""

    started_s: float | None
    done: bool
    stopped: bool = False
    #: The start is known to within ± this (half the START request's round trip, or half a segment
    #: when only a poll saw it running).
    start_uncertainty_s: float = 0.0
    #: For a phase timed from a start at a belt count: (the count the PLC latched on that start's scan,
    #: the seconds from that scan to this phase's start). A clock that knows the belt dates it to a count.
    counted_from: tuple[int, float] | None = None
    #: Its first segment starts this long after `started_s` (a blend's grid crossed its start earlier): when
    #: the PLC switches the valve of a phase that switches it.
    lead_s: float = 0.0


@dataclass(eq=False)
class _Phase:
    """An accepted phase and what is known of its execution."""

    ticket: int
    n_segments: int
    segment_s: float
    continues: bool
    armed: bool
    start_counts: np.ndarray
    started_s: float | None = None
    start_uncertainty_s: float = 0.0
    first_chunk: _Chunk | None = None  # the chunk holding its first segments
    last_chunk: _Chunk | None = None  # the chunk holding its final segments
    start_at_count: int | None = None  # the PLC's belt count to start at (its raw counter), or None
    counted_from: tuple[int, float] | None = None  # as `PhaseProgress.counted_from`, for its first segment
    lead_s: float = 0.0  # its first sample lies this far into it (its blend's grid crossed its start earlier)
    valve: bool | None = None  # the valve output as it starts (None: left as it is)

    def runs_on_from(self, before: _Phase | None) -> bool:
        """True when it starts on the PLC right behind `before` (None: a phase already over, its blends armed with
        it) without being armed itself: `before` blends into it, or it switches the valve (a grasp, a release)."""
        if self.valve is not None:
            return True
        return before.continues if before is not None else self.armed and self.start_at_count is None

    @property
    def duration_s(self) -> float:
        """Execution time on the PLC."""
        return self.n_segments * self.segment_s

    def progress(self, done: bool, *, stopped: bool = False) -> PhaseProgress:
        """How it stands, timed from its own start: `lead_s` before its first segment."""
        started_s = None if self.started_s is None else self.started_s - self.lead_s
        counted_from = None if self.counted_from is None else (self.counted_from[0],
                                                               self.counted_from[1] - self.lead_s)
        return PhaseProgress(started_s, done, stopped=stopped, start_uncertainty_s=self.start_uncertainty_s,
                             counted_from=counted_from, lead_s=self.lead_s)


@dataclass(eq=False)
class _Chunk:
    """Segments for one bank: consecutive pieces of one phase, or of a blend and the phases it runs into."""

    table: SegmentTable
    pieces: list[tuple[_Phase, int, int]]  # (phase, its first segment in this chunk, its segment count)
    limit: int = BANK_SEGMENTS  # the most segments it may hold (`_Banks.add`)
    staged_words: int = 0  # words already downloaded into `bank`
    bank: int | None = None
    seq: int | None = None
    started_s: float | None = None
    start_uncertainty_s: float = 0.0
    waiting_seen_s: float | None = None  # the latest time a poll saw it waiting for its start count
    behind: _Chunk | None = None  # the chunk it was queued behind: it starts on the boundary where that one ends
    counted_from: tuple[int, float] | None = None  # as `PhaseProgress.counted_from`, for its start

    def date_from_behind(self) -> bool:
        """Take the start from the end of the chunk it was queued behind, once that one's start is known (then
        let go of it: no chain of every chunk of a run)."""
        if self.started_s is not None:
            self.behind = None
            return False
        ahead = self.behind
        if ahead is None or ahead.started_s is None:
            return False
        self.behind = None
        self.started_s = ahead.started_s + ahead.table.duration_s
        self.start_uncertainty_s = ahead.start_uncertainty_s
        if ahead.counted_from is not None:
            self.counted_from = (ahead.counted_from[0], ahead.counted_from[1] + ahead.table.duration_s)
        return True

    @property
    def start_at_count(self) -> int | None:
        """The belt count its first phase waits for, when it begins that phase (a start from rest)."""
        phase = self.pieces[0][0]
        return phase.start_at_count if phase.first_chunk is self else None

    @property
    def counting(self) -> bool:
        """True while it is to start at a belt count and has not been seen started."""
        return self.start_at_count is not None and self.started_s is None

    @property
    def valve(self) -> bool | None:
        """The valve output as it starts: its first phase's, when it begins that phase."""
        phase = self.pieces[0][0]
        return phase.valve if phase.first_chunk is self else None

    @property
    def armed(self) -> bool:
        """Every phase in it may start (a blend's successors are armed with it)."""
        return all(phase.armed for phase, _, _ in self.pieces)

    def append(self, phase: _Phase, piece: SegmentTable) -> None:
        """Add the next segments (of a phase this chunk's last phase runs into, or more of that phase)."""
        last, first, count = self.pieces[-1]
        if last is phase:
            self.pieces[-1] = (phase, first, count + piece.n_segments)
        else:
            self.pieces.append((phase, self.table.n_segments, piece.n_segments))
        self.table = SegmentTable(self.table.start_counts, np.vstack([self.table.counts, piece.counts]),
                                  np.vstack([self.table.frequencies_hz, piece.frequencies_hz]), self.table.segment_ms)


def driver_settings(scenario: Scenario) -> tuple[PulseScale, dict]:
    """The pulse scale, and the driver's keyword settings, from the scenario's motors, joint limits and
    backend timing."""
    scale = PulseScale.from_motors(scenario.motors)
    backend = scenario.backend
    return scale, {
        "segment_ms": round(backend.segment_ms),
        "heartbeat_timeout_ms": round(backend.heartbeat_timeout_ms),
        "poll_s": backend.poll_ms / 1000.0,
        "limits": count_limits(load_geometry(scenario.robot.urdf), scale),
    }


class _Banks:
    """The chunks on their way to the PLC's two banks: waiting (in order), and running or queued there."""

    def __init__(self):
        self.pending: deque[_Chunk] = deque()  # not yet started, in order
        self.in_flight: list[_Chunk] = []  # running or queued on the PLC
        self.last_started: _Chunk | None = None  # the chunk a chunk started next is queued behind
        self.next_bank = 0

    def can_join(self, before: _Phase | None) -> bool:
        """True when a phase after `before` may join its last chunk (a blend whose chunk has not started)."""
        return (before is not None and before.continues and bool(self.pending) and self.pending[-1].seq is None
                and self.pending[-1].pieces[-1][0] is before)

    def add(self, phase: _Phase, table: SegmentTable, joins: bool, fits: Callable[[float], int] | None = None) -> None:
        """Queue the phase's table as chunks of at most a bank, the first joining the last chunk when `joins`.

        `fits(ahead_s)`: the most segments the link can queue behind a chunk of `ahead_s` in time for the PLC to run
        them on from its end; each new chunk holds no more than that behind the chunk before it. So a short chunk
        (a release's dwell) is followed by a short one, which the PLC checks before the dwell ends, then by longer
        ones."""
        first = 0
        if joins:
            last = self.pending[-1]
            room = min(last.limit - last.table.n_segments, table.n_segments)
            if room:
                last.append(phase, _rows(table, 0, room))
                phase.first_chunk = phase.last_chunk = last
                first = room
        ahead = self.pending[-1] if self.pending else (self.in_flight[-1] if self.in_flight else None)
        while first < table.n_segments:
            limit = BANK_SEGMENTS if fits is None or ahead is None else fits(ahead.table.duration_s)
            piece = _rows(table, first, min(first + limit, table.n_segments))
            chunk = _Chunk(piece, [(phase, 0, piece.n_segments)], limit=limit)
            self.pending.append(chunk)
            phase.first_chunk = phase.first_chunk or chunk
            phase.last_chunk = chunk
            ahead, first = chunk, first + piece.n_segments

    def feed(self, client: PlcClient, on_dated: Callable[[_Chunk], None]) -> None:
        """Download chunks in order into free banks (ahead of time, unarmed ones too) and start the armed ones."""
        while self.pending:
            chunk = self.pending[0]
            if chunk.armed and not self.in_flight:
                self._uncut(chunk)
            if not self._download(client, chunk):
                return
            if not chunk.armed or (chunk.start_at_count is not None and any(c.counting for c in self.in_flight)):
                return  # one START at a belt count at a time: the PLC has one target word
            self._start(client, chunk)
            on_dated(chunk)

    def _uncut(self, chunk: _Chunk) -> None:
        """As `chunk` starts from rest, merge back into it (up to a bank) the chunks cut to follow it (`add`): with no
        chunk ahead to be checked behind, the cuts would only add hand-overs the link must make in time."""
        if chunk.limit >= BANK_SEGMENTS:
            return
        while len(self.pending) > 1:
            after = self.pending[1]
            first, last = after.pieces[0][0], chunk.pieces[-1][0]
            runs_on = first is last or (last.continues and first.valve is None)
            if not (runs_on and after.armed and chunk.table.n_segments + after.table.n_segments <= BANK_SEGMENTS):
                break
            for phase, start, count in after.pieces:
                chunk.append(phase, _rows(after.table, start, start + count))
                phase.first_chunk = chunk if phase.first_chunk is after else phase.first_chunk
                phase.last_chunk = chunk if phase.last_chunk is after else phase.last_chunk
            self.pending.remove(after)
        chunk.limit = BANK_SEGMENTS

    def _download(self, client: PlcClient, chunk: _Chunk) -> bool:
        """Have the chunk's words in a bank (only what is new since it was staged); False while no bank is free."""
        if chunk.bank is None:
            busy = {c.bank for c in self.in_flight}
            if len(busy) >= len(BANKS):
                return False
            chunk.bank = self.next_bank if self.next_bank not in busy else self.next_bank ^ 1
        words = chunk.table.words()
        if chunk.staged_words < len(words):
            bank = BANKS[chunk.bank]
            client.write_words(bank.d + chunk.staged_words, words[chunk.staged_words:], kind="table")
            chunk.staged_words = len(words)
        return True

    def _start(self, client: PlcClient, chunk: _Chunk) -> None:
        assert chunk.bank is not None  # `_download` picked its bank
        self.pending.popleft()
        self.next_bank = chunk.bank ^ 1
        queued_behind = bool(self.in_flight)
        last_phase = chunk.pieces[-1][0]
        # More of the same phase streams behind it, or its last phase blends: an empty queue at its end
        # is then an underrun. Not so for a phase staged ahead of a rest.
        continues = last_phase.continues or bool(self.pending and self.pending[0].pieces[0][0] is last_phase)
        ack = client.start(BANKS[chunk.bank], chunk.table, continues=continues, start_at_count=chunk.start_at_count,
                           valve=chunk.valve)
        chunk.seq = ack.ack_seq
        self.in_flight.append(chunk)
        if ack.running_seq == ack.ack_seq and ack.waiting:
            chunk.waiting_seen_s = ack.read_at_s - ack.read_uncertainty_s  # started when its count comes
        elif ack.running_seq == ack.ack_seq:
            if queued_behind:
                # Sent to queue, but the chunk ahead ended while the PLC checked this one's table: it started from
                # rest as the check ended, after the command and the end of the chunk ahead, by the answer.
                not_before_s = max(client.command_at_s or -math.inf, self._end_s(self.last_started))
                chunk.started_s, chunk.start_uncertainty_s = _start_seen(ack, chunk.table.segment_ms / 1000.0,
                                                                         not_before_s)
            else:  # started on the scan that took the command
                chunk.started_s, chunk.start_uncertainty_s = client.command_at_s, client.command_uncertainty_s
            if chunk.start_at_count is not None:  # its count had passed: the PLC latched the count of that scan
                chunk.counted_from = (ack.start_count, 0.0)
        elif queued_behind and chunk.start_at_count is None:
            # Queued: the PLC starts it on the boundary where the chunk ahead of it ends.
            chunk.behind = self.last_started
            chunk.date_from_behind()
        self.last_started = chunk

    @staticmethod
    def _end_s(chunk: _Chunk | None) -> float:
        """When `chunk` ends, as far as known (-inf: not known)."""
        if chunk is None or chunk.started_s is None:
            return -math.inf
        return chunk.started_s + chunk.table.duration_s

    def date_starts(self, status: PlcStatus, segment_s: float, on_dated: Callable[[_Chunk], None]) -> None:
        """Date the chunks running or queued from a poll, in the order they run (a chunk's start dates the one
        queued behind it); `on_dated` for each whose start is known."""
        for chunk in self.in_flight:
            if chunk.date_from_behind() or chunk.started_s is not None:
                on_dated(chunk)
            elif status.running_seq == chunk.seq and status.waiting:
                chunk.waiting_seen_s = status.read_at_s - status.read_uncertainty_s
            elif status.running_seq == chunk.seq:
                chunk.started_s, chunk.start_uncertainty_s = _start_seen(status, segment_s, chunk.waiting_seen_s)
                if chunk.start_at_count is not None:  # it started from rest on its count: the PLC latched that scan's
                    chunk.counted_from = (status.start_count, 0.0)
                on_dated(chunk)

    def clear(self) -> None:
        """Forget every chunk (after a stop or a fault)."""
        self.pending.clear()
        self.in_flight.clear()
        self.last_started = None


def _arm_at(phase: _Phase, start_at_count: int | None) -> None:
    """Arm `phase`, for a start at the raw belt count `start_at_count` when given (again: the same count)."""
    if start_at_count is not None and phase.start_at_count != start_at_count:
        chunk = phase.first_chunk
        if chunk is None or chunk.pieces[0][0] is not phase or chunk.seq is not None:
            raise PlcError(f"phase {phase.ticket} does not start from rest or has started: it cannot wait "
                           "for a belt count")
        phase.start_at_count = int(start_at_count)
    phase.armed = True


def _check_limits(targets: np.ndarray, limits: tuple[np.ndarray, np.ndarray] | None, scale: PulseScale) -> None:
    """Raise PlanningError when a target (counts) lies outside the axes' `limits` (lower, upper counts)."""
    if limits is None:
        return
    lower, upper = limits
    outside = np.argwhere((targets < lower) | (targets > upper))
    if len(outside):
        sample, axis = outside[0]
        q = scale.joints(targets[sample])[axis]
        raise PlanningError(f"sample {sample}: axis {AXIS_NAMES[axis]} at {q:.4f} is outside its joint limits")


def _start_seen(status: PlcStatus, segment_s: float, waiting_seen_s: float | None) -> tuple[float, float]:
    """When a chunk seen running at segment `segment_index` began, and within ± what: `segment_index`
    segments before the reading plus part of one (half a segment is the best estimate of that part), and
    not before `waiting_seen_s`, when a poll last saw it waiting for its start count."""
    earliest_s = status.read_at_s - (status.segment_index + 1) * segment_s - status.read_uncertainty_s
    latest_s = status.read_at_s - status.segment_index * segment_s + status.read_uncertainty_s
    if waiting_seen_s is not None:
        earliest_s = min(max(earliest_s, waiting_seen_s), latest_s)
    return (earliest_s + latest_s) / 2.0, (latest_s - earliest_s) / 2.0


def measure_link(client: PlcClient, *, poll_s: float, heartbeat_timeout_ms: int, segment_ms: int
                 ) -> tuple[LinkTiming, PlcStatus]:
    """Time full FC16 writes into the idle bank and whole polls; choose the poll period and the segment time
    from them. Returns the timing and the last status read."""
    writes, polls = [], []
    status = None
    for _ in range(PROBES):
        started = time.monotonic()
        client.write_words(BANKS[0].d, [0] * MAX_WRITE_WORDS, kind="probe")
        writes.append((time.monotonic() - started) / MAX_WRITE_WORDS)
        started = time.monotonic()
        client.heartbeat()
        status = client.read_status()
        polls.append(time.monotonic() - started)
    assert status is not None  # PROBES >= 1
    word_s, poll_s_cost = statistics.median(writes), statistics.median(polls)
    chosen_poll_s = poll_s_for(poll_s_cost, poll_s, heartbeat_timeout_ms)
    chosen = segment_ms_for(word_s, poll_s_cost, chosen_poll_s, segment_ms)
    scan_s, status = _scan_time(client, status)
    return LinkTiming(word_s, poll_s_cost, poll_s, chosen_poll_s, segment_ms, chosen, scan_s), status


def _scan_time(client: PlcClient, first: PlcStatus) -> tuple[float, PlcStatus]:
    """The PLC's scan time from its heartbeat counter (+1 a scan) over `SCAN_PROBE_S`, and the last status."""
    time.sleep(SCAN_PROBE_S)
    client.heartbeat()
    last = client.read_status()
    scans = (last.plc_heartbeat - first.plc_heartbeat) % 0x10000
    return (last.read_at_s - first.read_at_s) / max(scans, 1), last


class PlcAxisDriver:
    """Streams segment tables to the PLC mailbox and follows their execution."""

    def __init__(self, client: PlcClient, scale: PulseScale, *, segment_ms: int, heartbeat_timeout_ms: int,
                 poll_s: float = 0.02, limits: tuple[np.ndarray, np.ndarray] | None = None,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        self.client = client
        self.scale = scale
        self.segment_ms = segment_ms
        self.heartbeat_timeout_ms = heartbeat_timeout_ms
        self.poll_s = poll_s
        self.limits = limits
        self._clock = clock
        self._sleep = sleep
        self._commanded: np.ndarray | None = None
        self._phases: deque[_Phase] = deque()  # accepted and not yet over, oldest first
        self._progress: dict[int, PhaseProgress] = {}
        self._tickets = 0
        self._banks = _Banks()
        self._status: PlcStatus | None = None
        self.stop_requested = False
        self.positions_known = False
        self.timing: LinkTiming | None = None

    @classmethod
    def from_scenario(cls, client: PlcClient, scenario: Scenario, **options) -> PlcAxisDriver:
        """A driver with the scenario's motors, joint limits and backend timing (`options` override them)."""
        scale, settings = driver_settings(scenario)
        return cls(client, scale, **{**settings, **options})

    # ------------------------------------------------------------ state

    @property
    def commanded_counts(self) -> np.ndarray | None:
        """The absolute count the last accepted phase ends at (None when unknown)."""
        return None if self._commanded is None else self._commanded.copy()

    @property
    def status(self) -> PlcStatus | None:
        """The last status read."""
        return self._status

    def joint_positions(self, status: PlcStatus) -> np.ndarray:
        """The PLC's reported positions as joint values (m / rad)."""
        return self.scale.joints(status.positions)

    # ------------------------------------------------------------ session

    def open(self, *, reset: bool = False) -> PlcStatus:
        """Arm the watchdog, `recover()`, measure the link and set the segment time it can stream.

        A fault latched before this session raises `PlcFault` unless `reset` asks to clear it."""
        self.client.configure(segment_ms=self.segment_ms, heartbeat_timeout_ms=self.heartbeat_timeout_ms)
        found = self.client.read_status()
        if found.faulted and not reset:
            raise PlcFault(found)
        status = self.recover()
        if not status.moving:
            self.timing, self._status = measure_link(self.client, poll_s=self.poll_s, segment_ms=self.segment_ms,
                                                     heartbeat_timeout_ms=self.heartbeat_timeout_ms)
            self.poll_s = self.client.keepalive_s = self.timing.poll_s
            if self.timing.segment_ms != self.segment_ms:
                self.segment_ms = self.timing.segment_ms
                self.client.configure(segment_ms=self.segment_ms, heartbeat_timeout_ms=self.heartbeat_timeout_ms)
        return status

    def recover(self) -> PlcStatus:
        """Wait out a stop ramp, clear a latched fault, and adopt the PLC's positions when they are declared."""
        deadline = self._clock() + PHASE_GRACE_S
        status = self.client.read_status()
        while status.moving and self._clock() < deadline:
            self.client.heartbeat()
            self._sleep(self.poll_s)
            status = self.client.read_status()
        if status.faulted:
            status = self.client.reset()
        if AxisState.DISABLED not in status.axis_states and not status.moving:
            self._adopt(status)
        self._status = status
        return status

    def declare_position(self, q) -> PlcStatus:
        """Tell the PLC the axes are at joint positions `q` (after homing); they become the commanded ones."""
        counts = self.scale.counts(np.asarray(q, dtype=float).reshape(len(AXIS_NAMES)))
        _check_limits(counts[None, :], self.limits, self.scale)
        self._status = self.client.set_position(counts)
        self._adopt(self._status)
        return self._status

    def _adopt(self, status: PlcStatus) -> None:
        self._commanded = np.array(status.positions, dtype=np.int64)
        self.positions_known = True

    def close(self) -> None:
        """Disarm the watchdog and close the link."""
        self.client.close()

    # ------------------------------------------------------------ phases

    def begin_phase(self, q_samples, *, continues: bool = False, armed: bool = True, lead_s: float = 0.0,
                    valve: bool | None = None) -> int:
        """Accept a phase (samples (N+1, 4) at `lead_s` + k × segment time) after those already accepted; returns
        its ticket. (`lead_s`: a blend keeps one segment grid through its chain; its progress is timed from
        the phase's own start.) `valve`: the PLC switches its valve output to this as the phase's first
        segment starts.

        Nothing moves until `service()`; an unarmed phase is only downloaded ahead until `arm`. A
        phase after a blend whose last chunk has not started yet joins that chunk (armed with it),
        so the PLC runs a blend and what follows it as one table: no boundary that can underrun. A phase
        that switches the valve begins a chunk of its own (queued behind, it takes over on the boundary)."""
        if self._commanded is None:
            raise PlcError("axis positions unknown: declare_position() first")
        targets = self.scale.counts(np.asarray(q_samples, dtype=float).reshape(-1, len(AXIS_NAMES)))
        if len(targets) < 2:
            raise PlanningError("a phase needs at least two samples")
        offset = np.abs(targets[0] - self._commanded)
        if offset.max() > START_TOLERANCE_COUNTS:
            axis = int(np.argmax(offset))
            raise PlanningError(
                f"starts {int(offset[axis])} pulses away from the commanded position on axis {AXIS_NAMES[axis]}"
            )
        _check_limits(targets, self.limits, self.scale)
        table = segment_table(self._commanded, targets[1:], self.segment_ms)
        joins = valve is None and self._banks.can_join(self._phases[-1] if self._phases else None)
        self._tickets += 1
        phase = _Phase(self._tickets, table.n_segments, self.segment_ms / 1000.0, continues, armed or joins,
                       self._commanded.copy(), lead_s=lead_s, valve=valve)
        self._phases.append(phase)
        self._progress[phase.ticket] = PhaseProgress(None, False)
        self._commanded = table.end_counts
        self._banks.add(phase, table, joins, None if self.timing is None else self.timing.queued_segments)
        return phase.ticket

    def arm(self, ticket: int, *, start_at_count: int | None = None,
            next_start_at_count: int | None = None) -> int | None:
        """Let an accepted phase start (at the next `service()`), with the chain it runs into: the phases after it
        that it blends into, and a dwell that switches the valve (the PLC runs a grasp or a release on from the
        phase before, switching the valve on its own boundary; what follows a dwell waits for its own `arm`,
        after the caller has checked the seal); for a phase already over, from its end.

        `start_at_count` (a phase from rest, not yet started): the PLC starts it when its belt encoder count (raw,
        signed 32-bit) reaches this. `next_start_at_count`: the phase after that chain is armed too, to start from
        rest on that count; returns its ticket."""
        chain: list[_Phase | None] = [p for p in self._phases if p.ticket >= ticket]
        if chain and chain[0] is not None and chain[0].ticket == ticket:
            _arm_at(chain[0], start_at_count)
        elif ticket in self._progress:
            chain.insert(0, None)  # over already (a blend's successor was armed with it, at no count)
        else:
            raise PlcError(f"phase {ticket} was never accepted")
        for before, after in itertools.pairwise(chain):
            assert after is not None  # only the phase over stands for itself as None
            if not after.runs_on_from(before):
                if next_start_at_count is None:
                    return None
                _arm_at(after, next_start_at_count)
                return after.ticket
            after.armed = True
        if next_start_at_count is not None:
            raise PlcError(f"no phase after phase {ticket}'s chain to start at a belt count")
        return None

    def discard_ahead(self, ticket: int) -> None:
        """Drop phase `ticket`, given ahead and not armed, with any given after it; the commanded position
        goes back to before it. An armed one may already be queued on the PLC: PlcError."""
        index = next((i for i, p in enumerate(self._phases) if p.ticket == ticket), None)
        if index is None:
            return  # already over or dropped
        dropped = list(self._phases)[index:]
        if any(p.armed for p in dropped):
            raise PlcError(f"phase {ticket} is already queued on the PLC: it must run next")
        while len(self._phases) > index:
            phase = self._phases.pop()
            self._commanded = phase.start_counts
            self._progress[phase.ticket] = PhaseProgress(None, True, stopped=True)
        # An unarmed phase follows one that ends at rest, so it never shares a chunk with an armed one.
        self._banks.pending = deque(c for c in self._banks.pending if c.pieces[0][0] not in dropped)

    def progress(self, ticket: int) -> PhaseProgress:
        """How phase `ticket` stands."""
        return self._progress[ticket]

    def all_progress(self) -> dict[int, PhaseProgress]:
        """A copy of the progress of the queued and the last finished phases, by ticket."""
        return dict(self._progress)

    def service(self) -> PlcStatus:
        """Heartbeat, poll, and feed the next chunk when a bank is free; raises on a lost link.

        A latched fault ends every queued phase (the status says which fault); a START the PLC
        refuses raises `PlcRejected` with the phases dropped."""
        try:
            self.client.heartbeat()
            status = self.client.read_status()
            self._status = status
            if status.faulted:
                self._forget_motion()
                return status
            banks = self._banks
            banks.in_flight = [c for c in banks.in_flight if c.seq in (status.running_seq, status.queued_seq)]
            self._note_progress(status)
            try:
                banks.feed(self.client, self._date_pieces)
            except PlcError:
                self._forget_motion()
                raise
            return status
        except PlcCommError:
            self._lost()
            raise

    def _date_pieces(self, chunk: _Chunk) -> None:
        """Phases that begin in a chunk whose start is known begin `first` segments after it."""
        if chunk.started_s is None:
            return
        for phase, first, _ in chunk.pieces:
            if phase.first_chunk is chunk and phase.started_s is None:
                phase.started_s = chunk.started_s + first * phase.segment_s
                phase.start_uncertainty_s = chunk.start_uncertainty_s
                if chunk.counted_from is not None:
                    phase.counted_from = (chunk.counted_from[0], chunk.counted_from[1] + first * phase.segment_s)
                self._progress[phase.ticket] = phase.progress(False)

    def _note_progress(self, status: PlcStatus) -> None:
        self._banks.date_starts(status, self.segment_ms / 1000.0, self._date_pieces)
        while self._phases and self._over(self._phases[0], status):
            phase = self._phases.popleft()
            if phase.started_s is None:  # it ran to its end between two polls, unseen
                phase.started_s = status.read_at_s - phase.duration_s
            self._progress[phase.ticket] = phase.progress(True)
            self._trim_progress()

    def _over(self, phase: _Phase, status: PlcStatus) -> bool:
        chunk = phase.last_chunk
        if chunk is None or chunk.seq is None:
            return False  # not all of it started yet
        if phase.continues and phase is self._phases[-1] and phase.started_s is not None:
            # Nothing given after a blend: it counts as over just before its end, so the caller's
            # next phase is queued while it still runs.
            return self._clock() >= phase.started_s + phase.duration_s - BLEND_LEAD_S  # its table's end
        if chunk in self._banks.in_flight:
            first, count = next((f, n) for p, f, n in chunk.pieces if p is phase)
            return status.running_seq == chunk.seq and status.segment_index >= first + count
        return not status.moving or bool(self._banks.in_flight)

    def _trim_progress(self) -> None:
        while len(self._progress) > KEEP_PROGRESS + len(self._phases):
            del self._progress[min(self._progress)]

    @property
    def phase_done(self) -> bool:
        """True once every queued phase is over (a blend with nothing behind it: BLEND_LEAD_S before its end)."""
        return not self._phases

    def run_phase(self, q_samples, *, continues: bool = False, on_status: StatusHook | None = None) -> PlcStatus:
        """Execute one phase to its end (with `continues`, to just before it), paced by the clock."""
        ticket = self.begin_phase(q_samples, continues=continues)
        duration_s = self._phases[-1].duration_s
        deadline = self._clock() + duration_s + PHASE_GRACE_S
        while True:
            status = self.service()
            if status.faulted:
                raise PlcFault(status)
            if on_status is not None:
                on_status(status)
            if self.progress(ticket).done:
                return status
            if self._clock() > deadline:
                self.stop()
                raise PlcError(f"phase of {duration_s:.2f} s did not finish within {PHASE_GRACE_S:.1f} s extra")
            self._sleep(self.poll_s)

    def set_valve(self, on: bool) -> PlcStatus:
        """Switch the vacuum valve."""
        try:
            self._status = self.client.set_valve(on)
        except PlcCommError:
            self._lost()
            raise
        return self._status

    def stop(self) -> None:
        """Ask the PLC for a ramped stop and drop what was not yet sent; best effort on a dying link."""
        self.stop_requested = True
        self._forget_motion()
        try:
            self._status = self.client.stop()
        except PlcError:
            self.positions_known = False

    def _forget_motion(self) -> None:
        for phase in self._phases:
            self._progress[phase.ticket] = phase.progress(True, stopped=True)
        self._phases.clear()
        self._banks.clear()
        self._commanded = None

    def _lost(self) -> None:
        self.stop()
        self.positions_known = False
