"""`PlcBackend`: phase profiles executed by a Delta PLC's pulse outputs, with a pybullet twin as the plant.

Each phase is sampled at the PLC's segment time and handed to the `PlcLink`, whose own process
talks to the PLC: heartbeat, status polls, segment downloads. This process (the cell's) only
hands it phases and reads its stamped reports, so rendering, planning or physics here never
delay a heartbeat. The phases named as `then` are downloaded while the current one runs: a blend
and the chain it runs into go to the PLC as one table; a phase after a rest is staged in the idle
bank and started with one command.

Each counter reading is judged against the plan at the time the PLC answered (the link's stamp),
not at the time it is looked at, so a late look never reads as a following error. The twin's
joints follow the readings on the twin's own clock (interpolated along the plan over the physics
steps between two readings), and its vacuum valve follows the PLC's valve output, so the
physics verdict and the recording are the same as in simulation, paced by the wall clock.

Without a URL the backend starts the emulator in a process of its own on a free loopback port (the
embedded default); there the emulator's vacuum switch input is fed from the twin's cup and its belt
encoder input from the twin's belt, closing the loop.

The belt encoder's count comes from the PLC (its high-speed counter, read with every status poll),
counted from where it stood when the backend opened: a PLC's counter runs from its power-up.
`execute(phase, start_at_count=n)` has the PLC start the phase on the first scan where that count
(in the same frame) is reached: the wait is standing still, not the phase running late, so neither
the following-error watch nor the phase timeout sees it, and the result's `started_s` is the start
the PLC made (to within a poll or a segment).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence

import numpy as np

from hil.backend.base import BackendError, JointState, PhaseResult, SampleHook, TrackingSample
from hil.backend.twin import TwinFollower
from hil.config import Scenario
from hil.errors import PlanningError
from hil.planning.profiles import PhaseProfile
from hil.plc import link as ops
from hil.plc.client import PlcCommError, PlcError, PlcNotHome, PlcStatus, Traffic, checked_plc_url
from hil.plc.driver import MAX_START_WAIT_S, PHASE_GRACE_S, START_TOLERANCE_COUNTS, LinkTiming, driver_settings
from hil.plc.emulator import EmulatorProcess
from hil.plc.link import LinkReport, LinkSettings, PlcLink
from hil.plc.pulses import PulseScale, segment_times_s
from hil.plc.registers import AXIS_NAMES, AxisState
from hil.sim.world import World

# Plan times tried across a reading's time uncertainty (odd: the stamp itself is one of them).
WINDOW_SAMPLES = 9
# A phase started on a belt count may start at most this much belt travel after it (mm): half the pick's budget.
LATE_START_MM = 1.0


class PlcBackend:
    """The `Backend` of a PLC (or its emulator): real time, a twin world following the pulse counters."""

    real_time = True

    def __init__(self, link: PlcLink, twin: World, *, segment_ms: int, timing: LinkTiming | None = None,
                 late_start_counts: int, emulator: EmulatorProcess | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.link = link
        self.late_start_counts = late_start_counts  # a start on a belt count may be this late (`_started_late`)
        self.scale = link.settings.scale
        self.segment_ms = segment_ms
        self.timing = timing
        self._emulator = emulator
        self._owned_emulator: EmulatorProcess | None = None
        self._clock = clock
        self._t0_s = clock()
        opened = link.call(ops.last_status)  # what the PLC said last, before any poll is looked at
        self._q = twin.robot.joint_positions() if opened is None else self.scale.joints(opened.positions)
        self._status = opened
        self._belt_base = 0 if opened is None else opened.belt_count  # the counter at the run's start
        self._twin = TwinFollower(twin, self.scale, link_t0_s=self._t0_s, start_q=self._q, emulator=emulator)
        self._stop_requested = False
        self._fault: str | None = None
        self._lost = False
        self._closed = False
        self._active: tuple[PhaseProfile, int] | None = None  # the running phase and its ticket
        self._ahead: list[tuple[PhaseProfile, int]] = []  # the phases given ahead, and their tickets
        self._counted_ahead: tuple[int, int] | None = None  # (ticket, raw belt count) of one armed ahead
        self._last_ticket: int | None = None  # the phase executed last
        self._lead_after_s: dict[int | None, float] = {}  # by ticket: how far its segment grid runs past its end
        _skip_stale_reports(link, opened)
        # Commanded (planned, at the PLC's time) vs reported pulse counts per sample, for the recording.
        self.on_pulses: Callable[[float, np.ndarray, tuple[int, ...]], None] | None = None

    @classmethod
    def connect(cls, scenario: Scenario, twin: World, *, url: str | None = None,
                emulator: EmulatorProcess | None = None, allow_hardware: bool = False, reset_fault: bool = False,
                on_traffic: Callable[[Traffic], None] | None = None) -> PlcBackend:
        """Open the PLC at `url`, arm it, and declare the twin's home if needed.

        `emulator` is the embedded emulator behind `url` when the caller started one: its vacuum
        switch input is then fed from the twin's cup (closing the loop) and its heartbeat figures
        go into `link_figures`. Without `url` (tests) the backend starts an emulator of its own and
        closes it with itself. Before anything moves, a PLC whose axes are referenced away from
        home is refused (`PlcNotHome`), and so is one with a fault latched (`PlcFault`) unless
        `reset_fault`. `on_traffic` sees every Modbus request (kind, latency) for the recording; it
        is called in this process, as the link's reports are read."""
        owned: EmulatorProcess | None = None
        with contextlib.ExitStack() as on_failure:  # closes what was opened, unless all went well
            if url is None:
                emulator = owned = on_failure.enter_context(EmulatorProcess("tcp"))
                url = emulator.url
            link, segment_ms, timing = _open_link(scenario, twin, url, allow_hardware, reset_fault, on_traffic)
            on_failure.callback(link.close)
            backend = cls(link, twin, segment_ms=segment_ms, timing=timing, emulator=emulator,
                          late_start_counts=round(LATE_START_MM * scenario.conveyor.encoder_counts_per_mm))
            on_failure.pop_all()
        backend._owned_emulator = owned
        return backend

    # ------------------------------------------------------------ the Backend protocol

    @property
    def time_s(self) -> float:
        """Wall-clock time since the backend was opened."""
        return self._clock() - self._t0_s

    def link_figures(self) -> dict:
        """The link's timing for the run report (`link_figures`)."""
        return link_figures(self.link, self.timing, self._emulator)

    def joint_state(self) -> JointState:
        """The PLC's last reported positions (velocities are not measured: zero)."""
        latest = self.link.latest
        q = self._q if latest is None else self.scale.joints(latest.status.positions)
        known = not self._lost and self.link.error is None and (latest is None or latest.positions_known)
        return JointState(q=q.copy(), qd=np.zeros(4), time_s=self.time_s, positions_known=known)

    def execute(self, phase: PhaseProfile, *, on_sample: SampleHook | None = None,
                then: Sequence[PhaseProfile] = (), start_at_count: int | None = None,
                next_start_at_count: int | None = None) -> PhaseResult:
        """Run one phase on the PLC and follow it with the twin; a PLC fault ends it as a result.

        `then`, the phases the caller will execute next, are downloaded while this one runs.
        `start_at_count` (a phase from rest): the PLC starts it when the belt count, in the frame of
        `belt_count()`, reaches this; the arm holds still until then (started more than `LATE_START_MM` of
        belt travel after it, the phase is stopped with a fault). `next_start_at_count`: the first
        of `then` is armed now for that count, so the PLC starts it once this phase has ended and its
        counter gets there, without a command at the boundary."""
        started_s = self.time_s
        if self._lost:
            raise BackendError("PLC link lost: positions unknown")
        self._take_reports()
        if self._fault is not None:
            return PhaseResult.of(phase, started_s, self.time_s, np.zeros(4), 0, self._fault)
        self._stop_requested = False
        raw, next_raw = (None if count is None else _counts_since(count, -self._belt_base)
                         for count in (start_at_count, next_start_at_count))
        try:
            ticket = self._queue(phase, then, raw, next_raw)
        except PlanningError as exc:
            raise PlanningError(f"box {phase.box}, {phase.name}: {exc}") from None
        except PlcError as exc:
            if isinstance(exc, PlcCommError):
                raise self._lost_link(exc) from None
            self._take_reports()  # a refusal or fault that dropped the queued motion says why better
            return PhaseResult.of(phase, started_s, self.time_s, np.zeros(4), 0, self._fault or str(exc))
        self._active = (phase, ticket)
        self._twin.ran([(phase, ticket), *self._ahead])
        try:
            return self._run(phase, ticket, started_s, on_sample, counted=raw)
        finally:
            self._active = None

    def _queue(self, phase: PhaseProfile, then: Sequence[PhaseProfile], start_at_count: int | None,
               next_start_at_count: int | None = None) -> int:
        """Arm `phase` on the link (given ahead, or new; at the PLC's raw belt count `start_at_count`) and give
        `then` ahead, the first after the chain `phase` runs into armed for `next_start_at_count`; returns the
        ticket. All in one call, so the link has a blend's whole chain before it starts the blend. Phases given
        ahead before and named again keep their place; the others are dropped."""
        ahead, self._ahead = self._ahead, []
        reused, dropped, fresh = _split_ahead(ahead, phase, then)
        start_at_count, next_start_at_count, self._counted_ahead = _counts_to_arm(
            self._counted_ahead, reused, phase, start_at_count, next_start_at_count)
        lead_s = self._lead_after_s.get(reused[-1][1] if reused else self._last_ticket, 0.0)
        new, leads_after = _chain_tables(fresh, (phase, *then), self.segment_ms, lead_s)
        tickets, counted_ticket = self.link.call(ops.queue_phases, [t for _, t in reused], [t for _, t in dropped],
                                                 new, start_at_count, next_start_at_count)
        self._lead_after_s.update(zip(tickets, leads_after))
        placed = [*(t for _, t in reused), *tickets]
        self._lead_after_s = {t: self._lead_after_s[t] for t in placed if t in self._lead_after_s}
        self._ahead = list(zip(then, placed[1:]))
        if counted_ticket is not None and next_start_at_count is not None:
            self._counted_ahead = (counted_ticket, next_start_at_count)
        self._last_ticket = placed[0]
        return placed[0]

    def _run(self, phase: PhaseProfile, ticket: int, started_s: float, on_sample: SampleHook | None, *,
             counted: int | None = None) -> PhaseResult:
        worst, samples, waits = np.zeros(4), 0, counted is not None
        deadline_s = started_s + phase.duration_s + PHASE_GRACE_S
        last: LinkReport | None = None  # the newest reading judged: its progress says whether the phase is over
        called_s = started_s
        while True:
            if waits:  # the wait for the belt count is standing still: time the phase from its start
                started_s, deadline_s = _waited_start(last, ticket, self._t0_s, called_s, phase.duration_s)
            for report in self._take_reports(wait_s=self.link.poll_s):
                last = report
                sample = self._judge(phase, ticket, report)
                if sample is None:
                    continue
                worst, samples = np.maximum(worst, np.abs(sample.q_measured - sample.q_planned)), samples + 1
                if on_sample is not None:
                    on_sample(sample)
                if self._stop_requested:
                    break
            self._twin.follow()
            if self._fault is not None:
                self._settle(recover=False)
                return PhaseResult.of(phase, started_s, self.time_s, worst, samples, self._fault)
            if (late := _started_late(last, ticket, counted, self.late_start_counts)) is not None:
                self.stop()
                self._settle()
                return PhaseResult.of(phase, started_s, self.time_s, worst, samples, late)
            if self._stop_requested:
                self._settle()
                return PhaseResult.of(phase, started_s, self.time_s, worst, samples, "stopped on request")
            progress = None if last is None else last.progress.get(ticket)
            if progress is not None and progress.done:
                fault = "the PLC dropped the queued motion" if progress.stopped else None
                return PhaseResult.of(phase, started_s, self.time_s, worst, samples, fault)
            if self.time_s > deadline_s:
                self.stop()
                self._settle()
                overran = "phase overran its planned time" if started_s != called_s or not waits else (
                    f"the belt count did not reach the phase's start count within {MAX_START_WAIT_S:.0f} s")
                return PhaseResult.of(phase, started_s, self.time_s, worst, samples, overran)

    def _judge(self, phase: PhaseProfile, ticket: int, report: LinkReport) -> TrackingSample | None:
        """The reading against the plan at the time the PLC gave it; None before the phase began."""
        progress = report.progress.get(ticket)
        if progress is None or progress.started_s is None or report.status.faulted:
            return None
        t_s = report.status.read_at_s - progress.started_s
        if t_s < 0.0 or (t_s > phase.duration_s and (phase.ends_moving or _begun(report, self._ahead))):
            return None  # the counters still belong to the phase before, or already to the next one
        t_s = min(t_s, phase.duration_s)
        measured = self.scale.joints(report.status.positions)
        uncertainty_s = report.status.read_uncertainty_s + progress.start_uncertainty_s
        planned = _nearest_in_window(phase, t_s, uncertainty_s, measured)
        if self.on_pulses is not None:  # on the twin's timeline, at the reading's time
            twin_s = self._twin.twin_time_s(report.status.read_at_s)
            self.on_pulses(twin_s, self.scale.counts(planned), report.status.positions)
        return TrackingSample(time_s=report.status.read_at_s - self._t0_s, t_s=t_s, q_planned=planned,
                              q_measured=measured)

    def hand_over_s(self, behind_s: float = 0.0) -> float:
        """The link's time to start a chunk of motion, at rest or behind a dwell (`LinkTiming.hand_over_s`)."""
        return self.timing.hand_over_s(behind_s) if self.timing is not None else 2.0 * self.link.poll_s

    def set_vacuum(self, on: bool) -> None:
        """Switch the PLC's vacuum valve output (the twin's valve follows it when it reaches the command's time)."""
        self._take_reports()
        status, set_at_s, uncertainty_s = self._call(ops.set_valve, on)
        self._status = status
        self._twin.valve_set(set_at_s, status.valve, self.link.latest, uncertainty_s)

    def vacuum_switch(self) -> bool:
        """The PLC's vacuum switch input, as last read."""
        latest = self.link.latest
        return bool(latest.status.vacuum) if latest is not None else False

    def belt_count(self) -> int:
        """The PLC's belt encoder count as last read, from the run's start (counts)."""
        latest = self.link.latest
        status = latest.status if latest is not None else self._status
        return 0 if status is None else _counts_since(status.belt_count, self._belt_base)

    @property
    def plc_status(self) -> PlcStatus | None:
        """The PLC's status as last heard (a reading or a command's answer)."""
        latest = self.link.latest
        if latest is not None and (self._status is None or latest.status.read_at_s >= self._status.read_at_s):
            return latest.status
        return self._status

    def wait(self, duration_s: float) -> None:
        """Let wall time pass with the twin following (the link keeps the heartbeat going)."""
        if duration_s < 0:
            raise ValueError(f"duration_s must be >= 0, got {duration_s}")
        end_s = self.time_s + duration_s
        while True:
            self._twin.follow()
            left_s = end_s - self.time_s
            if left_s <= 0:
                return
            self._take_reports(wait_s=min(self.link.poll_s, left_s))

    def stop(self) -> None:
        """Ask the PLC for a ramped stop; inside `execute` (from the sample hook) the phase ends once stopped."""
        self._stop_requested = True
        self._ahead, self._counted_ahead = [], None
        if not self._lost:
            with contextlib.suppress(BackendError):  # the link is gone: the PLC's watchdog stops the axes
                self._call(ops.stop)

    def close(self) -> None:
        """Disarm the PLC's watchdog and close the link (and an emulator it started itself); safe twice.
        The twin and an emulator given to `connect` belong to the caller."""
        if self._closed:
            return
        self._closed = True
        self.link.close()
        if self._owned_emulator is not None:
            self._owned_emulator.close()

    # ------------------------------------------------------------ following the PLC

    def _call(self, fn, *args):
        """`fn(driver, *args)` on the link; a lost link or a refused command is a BackendError."""
        try:
            return self.link.call(fn, *args)
        except PlcCommError as exc:
            raise self._lost_link(exc) from None
        except PlcError as exc:
            raise BackendError(str(exc)) from None

    def _lost_link(self, exc: Exception) -> BackendError:
        self._lost = True
        return BackendError(f"PLC link lost: {exc}")

    def _take_reports(self, *, wait_s: float = 0.0) -> list[LinkReport]:
        """The link's new reports; notes the counters, a fault or a refusal, and a lost link."""
        reports = self.link.reports(wait_s=wait_s) if not self._lost else []
        self._twin.note(reports)
        for report in reports:
            status = report.status
            self._q = self.scale.joints(status.positions)
            self._status = status
            if status.faulted and (self._fault is None or self._fault.startswith("PLC refused")):
                self._fault = f"PLC fault {status.fault.name}"  # the cause of a refusal that came with it
            elif report.refusal and self._fault is None:
                self._fault = report.refusal
        if self.link.error is not None and not self._lost:
            raise self._lost_link(self.link.error)
        return reports

    def _settle(self, *, recover: bool = True) -> None:
        """After a stop or a fault: follow the ramp to its end; after a stop, adopt where the axes stand."""
        deadline_s = self.time_s + PHASE_GRACE_S
        while self.time_s < deadline_s:
            self._take_reports(wait_s=self.link.poll_s)
            self._twin.follow()
            latest = self.link.latest
            if latest is not None and not latest.status.moving:
                break
        if recover and self._fault is None:
            status = self._call(ops.recover)
            self._q, self._status = self.scale.joints(status.positions), status


def segment_samples(phase: PhaseProfile, segment_ms: int, lead_s: float,
                    after: Sequence[PhaseProfile] = ()) -> tuple[np.ndarray, float]:
    """The phase's planned joint positions on the PLC's segment grid, the grid starting `lead_s` into it, and
    how far past its end the grid's last point lies: the lead of `after`, the phase it blends into (0 after a
    phase ending at rest, which holds its end, or when the phase it blends into is not given yet).

    A blend's chain keeps one grid. Cut at every phase's end, each boundary's part-segment would be stretched
    to a whole one: the arm slows there and all that follows runs late, by up to a segment per phase (a
    millimetre and more against a moving belt). So the grid's last point past the end is the next phase's."""
    t_s = lead_s + segment_times_s(phase.duration_s - lead_s, segment_ms)
    q = phase.at_time(np.minimum(t_s, phase.duration_s))[0]
    if not (phase.ends_moving and after):
        return q, 0.0
    past = t_s > phase.duration_s
    q[past] = after[0].at_time(np.minimum(t_s[past] - phase.duration_s, after[0].duration_s))[0]
    return q, float(t_s[-1] - phase.duration_s)


def _chain_tables(fresh: Sequence[PhaseProfile], chain: Sequence[PhaseProfile], segment_ms: int,
                  lead_s: float) -> tuple[list[tuple[np.ndarray, bool, float, bool | None]], list[float]]:
    """The phases `fresh` (the end of `chain`) for the link, on one segment grid from `lead_s` into the first:
    (samples, continues, lead_s, valve) each, and the lead each leaves to the next."""
    new, leads_after = [], []
    for index, given in enumerate(fresh, start=len(chain) - len(fresh)):
        lead_s = lead_s if given.starts_moving else 0.0
        samples, after_s = segment_samples(given, segment_ms, lead_s, chain[index + 1: index + 2])
        new.append((samples, given.ends_moving, lead_s, given.valve_at_start))
        leads_after.append(lead_s := after_s)
    return new, leads_after


def _begun(report: LinkReport, ahead: list[tuple[PhaseProfile, int]]) -> bool:
    """True when the first phase given `ahead` had begun when `report` was read: a grasp or a release the PLC runs
    on from the phase before, whose readings (the valve switched) are no longer the phase before's at rest."""
    progress = report.progress.get(ahead[0][1]) if ahead else None
    return progress is not None and progress.started_s is not None and progress.started_s <= report.status.read_at_s


def _split_ahead(ahead: list[tuple[PhaseProfile, int]], phase: PhaseProfile, then: Sequence[PhaseProfile]):
    """The phases given ahead to keep (named again, in place) and to drop, and the new ones."""
    kept = 0
    for given, want in zip(ahead, (phase, *then)):
        if given[0] is not want:
            break
        kept += 1
    return ahead[:kept], ahead[kept:], list((phase, *then)[kept:])


def _unless_armed_ahead(counted: tuple[int, int] | None, reused: list[tuple[PhaseProfile, int]], phase: PhaseProfile,
                        start_at_count: int | None) -> int | None:
    """`start_at_count` for `phase`, or None when it was armed ahead for that count (`counted`: ticket and count
    of the one armed with the phase before): it is not armed again, it may have started already."""
    if counted is None or not reused or reused[0][1] != counted[0]:
        return start_at_count
    if start_at_count != counted[1]:
        raise PlcError(f"{phase.name} was armed ahead for belt count {counted[1]}, not {start_at_count}")
    return None


def _counts_to_arm(counted: tuple[int, int] | None, reused: list[tuple[PhaseProfile, int]], phase: PhaseProfile,
                   start_at_count: int | None, next_start_at_count: int | None):
    """The belt counts `phase` and the phase after its chain are still to be armed for (None: armed already with an
    earlier phase; `counted`: that ticket and count), and the (ticket, count) that stays armed ahead."""
    start_at_count = _unless_armed_ahead(counted, reused, phase, start_at_count)
    if _armed_for_next(counted, reused, next_start_at_count):
        return start_at_count, None, counted
    return start_at_count, next_start_at_count, None


def _armed_for_next(counted: tuple[int, int] | None, reused: list[tuple[PhaseProfile, int]],
                    next_start_at_count: int | None) -> bool:
    """True when the phase to start on `next_start_at_count` was armed for that count with an earlier phase
    (`counted`) and is still given ahead behind this one: it is not armed again. A busy PC may execute this phase
    only after the PLC has run it and the counted one (both armed): arming that one again would find nothing."""
    return (counted is not None and next_start_at_count == counted[1]
            and any(ticket == counted[0] for _, ticket in reused[1:]))


def _started_late(report: LinkReport | None, ticket: int, counted: int | None, tolerance_counts: int) -> str | None:
    """Why a phase meant to start on the raw belt count `counted` is wrong, once its start is known: the PLC
    latched it more than `tolerance_counts` after that count (the phase was handed over late, so a meeting
    would come down behind its box); None when on time, not started yet, or not started on a count."""
    progress = None if report is None else report.progress.get(ticket)
    if counted is None or progress is None or progress.counted_from is None:
        return None
    late = _counts_since(progress.counted_from[0], counted)
    if late <= tolerance_counts:
        return None
    return (f"started {late} belt counts after its start count (at most {tolerance_counts}): it reached the PLC "
            "too late")


def _waited_start(report: LinkReport | None, ticket: int, t0_s: float, called_s: float,
                  duration_s: float) -> tuple[float, float]:
    """A phase that waits for a belt count: when it started (backend time; the call's time until the PLC has
    started it) and its deadline, from the start once known, else MAX_START_WAIT_S after the call."""
    progress = None if report is None else report.progress.get(ticket)
    if progress is None or progress.started_s is None:
        return called_s, called_s + MAX_START_WAIT_S + duration_s + PHASE_GRACE_S
    begun_s = progress.started_s - t0_s
    return begun_s, begun_s + duration_s + PHASE_GRACE_S


def _skip_stale_reports(link: PlcLink, opened: PlcStatus | None) -> None:
    """Drop the readings from before the PLC was opened (a fault since reset is not this run's), until
    one taken after it has arrived: from then on `link.latest` is this run's."""
    deadline_s = time.monotonic() + PHASE_GRACE_S
    since_s = -np.inf if opened is None else opened.read_at_s
    while time.monotonic() < deadline_s:
        if any(r.status.read_at_s >= since_s for r in link.reports(wait_s=link.poll_s)):
            return


def _nearest_in_window(phase: PhaseProfile, t_s: float, uncertainty_s: float, measured: np.ndarray) -> np.ndarray:
    """Per axis, the planned position nearest to the reading within its time uncertainty.

    The reading was taken somewhere in `t_s` ± `uncertainty_s` of phase time: half the reading's
    round trip plus half the START's (a request held up at either end widens both), so only what
    no time in that window explains is an error."""
    times = np.clip(t_s + uncertainty_s * np.linspace(-1.0, 1.0, WINDOW_SAMPLES), 0.0, phase.duration_s)
    planned = phase.at_time(times)[0]  # (WINDOW_SAMPLES, 4)
    nearest = np.argmin(np.abs(planned - measured), axis=0)
    return planned[nearest, np.arange(planned.shape[1])]


def _open_link(scenario: Scenario, twin: World, url: str, allow_hardware: bool, reset_fault: bool,
               on_traffic: Callable[[Traffic], None] | None) -> tuple[PlcLink, int, LinkTiming | None]:
    """The link to the PLC at `url`, opened and armed, the twin's home declared if the axes are not referenced
    (a PLC referenced away from home refused); its segment time and link timing. Closed again on failure."""
    link = None
    try:
        settings = link_settings(scenario, url, allow_hardware, record_traffic=on_traffic is not None)
        link = PlcLink(settings, on_traffic=on_traffic).start()
        status, segment_ms, poll_s, timing = link.call(ops.open_plc, reset_fault)
        link.poll_s = poll_s
        home_q = twin.home_q()
        if AxisState.DISABLED in status.axis_states:
            link.call(ops.declare_position, home_q)
        else:
            _check_at_home(settings.scale, status, home_q)
        return link, segment_ms, timing
    except BaseException:
        if link is not None:
            link.reports(wait_s=2 * link.poll_s)  # the requests so far, into the recording
            link.close()
        raise


def link_figures(link: PlcLink, timing: LinkTiming | None, emulator: EmulatorProcess | None) -> dict:
    """The link's timing for the run report: segment time and its arithmetic, the watchdog, and the
    longest heartbeat gap as sent (and, with the embedded emulator, as the PLC saw it)."""
    figures = timing.to_json() if timing is not None else {}
    latest = link.latest
    figures["heartbeat_timeout_ms"] = link.settings.heartbeat_timeout_ms
    figures["max_heartbeat_gap_ms"] = round((latest.max_heartbeat_gap_s if latest else 0.0) * 1e3, 1)
    if emulator is not None:
        figures["plc_max_heartbeat_gap_ms"] = round(emulator.observed()["max_heartbeat_gap_s"] * 1e3, 1)
    return figures


def link_settings(scenario: Scenario, url: str, allow_hardware: bool, *, record_traffic: bool) -> LinkSettings:
    """The link's settings: the checked URL and the driver's settings from the scenario."""
    scale, driver = driver_settings(scenario)
    return LinkSettings(url=str(checked_plc_url(url, allow_hardware=allow_hardware)), allow_hardware=allow_hardware,
                        timeout_s=scenario.backend.response_timeout_ms / 1000.0, scale=scale,
                        record_traffic=record_traffic, **driver)


def _check_at_home(scale: PulseScale, status: PlcStatus, home_q: np.ndarray) -> None:
    """Refuse a PLC whose referenced axes stand away from home: the plan starts at home."""
    offset = np.abs(np.asarray(status.positions) - scale.counts(home_q))
    if offset.max() > START_TOLERANCE_COUNTS:
        axis = int(np.argmax(offset))
        raise PlcNotHome(
            f"PLC axes stand away from home ({AXIS_NAMES[axis]} {int(offset[axis])} pulses off): jog them to the "
            "home marks and restart the PLC so it comes up unreferenced (hil plc-emulator: restart it); "
            "the run then declares home"
        )


def _counts_since(count: int, base: int) -> int:
    """Counts of the PLC's 32-bit ring counter since it read `base`: right for any run shorter than 2^31
    counts of belt travel (107 km at 20 counts/mm)."""
    return (count - base + 2**31) % 2**32 - 2**31
