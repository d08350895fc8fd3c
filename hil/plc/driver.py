"""`PlcAxisDriver`: planned joint trajectories executed on the PLC through the mailbox.

Per phase the caller gives the planned joint positions (z, j1, j2, j3 in m / rad) sampled at
t = k × segment time (`pulses.segment_times_s`). The driver rounds them to absolute pulse counts,
checks them against the joint limits, and turns them into a segment table that starts at the
count it last commanded, so rounding never accumulates across phases. Tables longer than a bank
are streamed: the first chunk is downloaded and started (all axes on one scan), and each further
chunk is downloaded into the idle bank and queued while the other runs (double buffering).

The driver is single-threaded: `service()` sends the heartbeat, polls the status, and feeds the
next chunk. Call it at least every `poll_s` (the `run_phase` loop does), and never let a pause
approach the watchdog time. On a broken link
it asks for a stop once, marks the positions unknown and raises; the PLC's watchdog stops the
motors on its own if that request never arrives.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable

import numpy as np

from hil.config import Scenario
from hil.errors import PlanningError
from hil.kinematics import load_geometry
from hil.plc.client import PlcClient, PlcCommError, PlcError, PlcFault, PlcStatus
from hil.plc.pulses import PulseScale, SegmentTable, count_limits, segment_table
from hil.plc.registers import AXIS_NAMES, BANK_SEGMENTS, BANKS, AxisState

# A phase's first sample may round one count away from where the last phase ended (float noise at
# an exact half count); the table then starts from the commanded count.
START_TOLERANCE_COUNTS = 1
# How long past its planned duration a phase may take before the driver gives up on it.
PHASE_GRACE_S = 2.0
# A blending phase counts as done this long before its end, so the next phase's first chunk is
# downloaded and queued while this one still runs (more than a poll plus a table download on TCP).
BLEND_LEAD_S = 0.1

StatusHook = Callable[[PlcStatus], None]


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
        self._pending: deque[SegmentTable] = deque()
        self._in_flight: list[int] = []
        self._next_bank = 0
        self._continues = False
        self._phase_seqs: set[int] = set()
        self._phase_started_s: float | None = None
        self._phase_duration_s = 0.0
        self._status: PlcStatus | None = None
        self.stop_requested = False
        self.positions_known = False

    @classmethod
    def from_scenario(cls, client: PlcClient, scenario: Scenario, **options) -> "PlcAxisDriver":
        """A driver with the scenario's motors, joint limits and backend timing (`options` override them)."""
        scale = PulseScale.from_motors(scenario.motors)
        backend = scenario.backend
        settings = {
            "segment_ms": round(backend.segment_ms),
            "heartbeat_timeout_ms": round(backend.heartbeat_timeout_ms),
            "poll_s": backend.poll_ms / 1000.0,
            "limits": count_limits(load_geometry(scenario.robot.urdf), scale),
        }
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

    def open(self) -> PlcStatus:
        """Arm the watchdog, set the segment time, then `recover()`."""
        self.client.configure(segment_ms=self.segment_ms, heartbeat_timeout_ms=self.heartbeat_timeout_ms)
        return self.recover()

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
        self._check_limits(counts[None, :])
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

    def begin_phase(self, q_samples, *, continues: bool = False) -> SegmentTable:
        """Accept a phase (samples (N+1, 4) at k × segment time); nothing moves until `service()`."""
        if self._commanded is None:
            raise PlcError("axis positions unknown: declare_position() first")
        if self._pending:
            raise PlcError("the previous phase is still being downloaded")
        targets = self.scale.counts(np.asarray(q_samples, dtype=float).reshape(-1, len(AXIS_NAMES)))
        if len(targets) < 2:
            raise PlanningError("a phase needs at least two samples")
        offset = np.abs(targets[0] - self._commanded)
        if offset.max() > START_TOLERANCE_COUNTS:
            axis = int(np.argmax(offset))
            raise PlanningError(
                f"starts {int(offset[axis])} pulses away from the commanded position on axis {AXIS_NAMES[axis]}"
            )
        self._check_limits(targets)
        table = segment_table(self._commanded, targets[1:], self.segment_ms)
        self._pending.extend(table.chunks(BANK_SEGMENTS))
        self._continues = continues
        self._commanded = table.end_counts
        self._phase_seqs = set()
        self._phase_started_s = None
        self._phase_duration_s = table.duration_s
        return table

    def _check_limits(self, targets: np.ndarray) -> None:
        if self.limits is None:
            return
        lower, upper = self.limits
        outside = np.argwhere((targets < lower) | (targets > upper))
        if len(outside):
            sample, axis = outside[0]
            q = self.scale.joints(targets[sample])[axis]
            raise PlanningError(f"sample {sample}: axis {AXIS_NAMES[axis]} at {q:.4f} is outside its joint limits")

    def service(self) -> PlcStatus:
        """Heartbeat, poll, and feed the next chunk when a bank is free; raises on a fault or a lost link."""
        try:
            self.client.heartbeat()
            status = self.client.read_status()
            self._status = status
            if status.faulted:
                self._forget_motion()
                raise PlcFault(status)
            self._in_flight = [seq for seq in self._in_flight if seq in (status.running_seq, status.queued_seq)]
            self._note_start(status)
            if self._pending and len(self._in_flight) < len(BANKS):
                self._send_next()
            return status
        except PlcCommError:
            self._lost()
            raise

    def _send_next(self) -> None:
        table = self._pending.popleft()
        bank = BANKS[self._next_bank]
        self.client.write_table(bank, table)
        ack = self.client.start(bank, table, continues=bool(self._pending) or self._continues)
        self._in_flight.append(ack.ack_seq)
        self._phase_seqs.add(ack.ack_seq)
        self._next_bank ^= 1
        if self._phase_started_s is None and ack.running_seq == ack.ack_seq:
            self._phase_started_s = self._clock()  # started on this very scan

    def _note_start(self, status: PlcStatus) -> None:
        # Seen running at a poll (a queued chunk took over between polls): it began `segment_index`
        # segments ago plus part of one; half a segment is the best estimate of that part.
        if self._phase_started_s is not None or not self._phase_seqs:
            return
        if status.running_seq in self._phase_seqs:
            elapsed_segments = status.segment_index + 0.5
            self._phase_started_s = self._clock() - elapsed_segments * self.segment_ms / 1000.0
        elif not self._phase_seqs <= set(self._in_flight):
            # A chunk already ran to its end unseen (a phase shorter than a poll).
            self._phase_started_s = self._clock() - self._phase_duration_s

    @property
    def phase_started_s(self) -> float | None:
        """When (driver clock) the PLC was first seen executing the current phase; None before."""
        return self._phase_started_s

    @property
    def phase_done(self) -> bool:
        """True once every chunk of the phase ran; a continuing phase is done BLEND_LEAD_S before its end."""
        if self._pending:
            return False
        if self._continues:
            started = self._phase_started_s
            return started is not None and self._clock() >= started + self._phase_duration_s - BLEND_LEAD_S
        return not self._in_flight and self._status is not None and not self._status.moving

    def run_phase(self, q_samples, *, continues: bool = False, on_status: StatusHook | None = None) -> PlcStatus:
        """Execute one phase to its end (with `continues`, to just before it), paced by the clock."""
        table = self.begin_phase(q_samples, continues=continues)
        deadline = self._clock() + table.duration_s + PHASE_GRACE_S
        while True:
            status = self.service()
            if on_status is not None:
                on_status(status)
            if self.phase_done:
                return status
            if self._clock() > deadline:
                self.stop()
                raise PlcError(f"phase of {table.duration_s:.2f} s did not finish within {PHASE_GRACE_S:.1f} s extra")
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
        self._pending.clear()
        self._in_flight.clear()
        self._commanded = None

    def _lost(self) -> None:
        self.stop()
        self.positions_known = False
