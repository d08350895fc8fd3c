"""The PLC's twin: the pybullet world that lives through the PLC's motion, reading by reading.

The twin is the plant of a PLC run: its joints follow the pulse counters (interpolated along the
plan over the physics steps between two readings), its vacuum valve follows the PLC's valve output
(switched by a command, or by a grasp or release as the PLC starts it: where its progress dates that),
and with the embedded emulator its cup's vacuum switch and its belt's encoder counts are fed back
into the PLC's inputs.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Iterable

import numpy as np

from hil.planning.profiles import PhaseProfile
from hil.plc.driver import PhaseProgress
from hil.plc.emulator import EmulatorProcess
from hil.plc.link import LinkReport
from hil.plc.pulses import PulseScale
from hil.sim.world import World

# Share of the twin's offset from the counters corrected per reading (an observer with a time
# constant of a few polls): the twin moves with the plan and converges on the counters.
TWIN_OFFSET_GAIN = 0.25
# Readings whose time is known only to more than ± this (s) do not correct the twin's replay of the plan.
UNDATED_READING_S = 0.02
# Phases whose plan the twin may still need while it replays readings of the past.
RECENT_PHASES = 12
# Below this belt rate a count is too coarse a clock to date a reading by (counts per second).
_MIN_DATING_RATE_PER_S = 200.0
# The plan stands still between two times when it moves less than this (rad, or m on Z): a dwell's pose and the
# end of the move before it may differ in the last bits.
_STILL_TOL = 1e-9
# The emulated encoder's rate is set again when the belt's speed moves by more than this share of it.
_RATE_TOL = 0.01


class TwinFollower:
    """Replays a PLC's readings on `world`; times on the link's clock, which read `link_t0_s` at the world's start."""

    def __init__(self, world: World, scale: PulseScale, *, link_t0_s: float, start_q: np.ndarray,
                 emulator: EmulatorProcess | None = None):
        self._world, self._scale, self._emulator = world, scale, emulator
        self._link_t0_s = link_t0_s
        self._world_t0_s = world.time_s
        self._q = start_q.copy()  # the twin's last drive target
        self._recent: deque[tuple[PhaseProfile, int]] = deque(maxlen=RECENT_PHASES)
        self._backlog: list[LinkReport] = []  # readings taken and not yet replayed
        self._progress: dict[int, PhaseProgress] = {}  # the phases' progress as the newest reading gives it
        self._valve_set_s = -np.inf  # link-clock time by which the last valve switch the twin took surely happened
        self._valve_phases: dict[int, bool] = {}  # tickets of phases that switch the valve as they start: to take
        self._valve_taken = 0  # the last such ticket taken
        self._vacuum_fed: bool | None = None
        counts_per_m = world.conveyor.geometry.encoder_counts_per_m
        self._belt = None if emulator is None else BeltEncoderFeed(emulator, counts_per_m)

    def twin_time_s(self, link_s: float) -> float:
        """The twin's time that corresponds to link-clock time `link_s`."""
        return link_s - self._link_t0_s + self._world_t0_s

    def taken_at_s(self, report: LinkReport) -> float:
        """When the PLC took `report` (link clock). The round trip only bounds it (`read_at_s` ± half of it, tens
        of milliseconds on a busy PC); with the embedded emulator the belt encoder's count of the same scan dates
        it to a count: the twin's belt is the plant that drove that count."""
        status = report.status
        return self._count_at_s(status.belt_count, status.read_at_s, status.read_uncertainty_s)

    def _count_at_s(self, count: int, estimate_s: float, uncertainty_s: float) -> float:
        """When (link clock) the PLC's counter read `count`, known otherwise as `estimate_s` ± `uncertainty_s`."""
        if self._belt is None:
            return estimate_s
        conveyor = self._world.conveyor
        rate_per_s = -conveyor.belt_velocity_m_s() * self._belt.counts_per_m
        if abs(rate_per_s) < _MIN_DATING_RATE_PER_S:
            return estimate_s
        now_s = self._link_t0_s + self._world.time_s - self._world_t0_s
        dated_s = now_s + (count - conveyor.belt_count()) / rate_per_s
        bound_s = uncertainty_s + 1.0 / abs(rate_per_s)
        return min(max(dated_s, estimate_s - bound_s), estimate_s + bound_s)

    def ran(self, given: Iterable[tuple[PhaseProfile, int]]) -> None:
        """Phases given to the link (to run now or next), each with its ticket: their plans guide the replay of
        their readings."""
        for phase, ticket in given:
            if all(known != ticket for _, known in self._recent):
                self._recent.append((phase, ticket))
            if phase.valve_at_start is not None and ticket > self._valve_taken:
                self._valve_phases[ticket] = phase.valve_at_start

    def note(self, reports: Iterable[LinkReport]) -> None:
        """Readings to replay at the next `follow`."""
        self._backlog.extend(reports)
        if self._backlog:  # the newest progress dates every phase an older reading's did, and maybe more
            self._progress = self._backlog[-1].progress

    def valve_set(self, set_at_s: float, valve: bool, latest: LinkReport | None, uncertainty_s: float = 0.0) -> None:
        """The PLC switched its valve output at link time `set_at_s` (± `uncertainty_s`): the twin replays what it
        has, steps up to then and takes it (readings not surely after the command no longer switch its valve)."""
        self._valve_set_s = set_at_s + uncertainty_s
        self.follow()
        self.step_to(set_at_s - self._link_t0_s, latest)
        self._world.suction.set_valve(valve)

    def follow(self) -> None:
        """Replay the readings taken since the last call on the twin, each at its own time.

        The twin is the plant: it must live through every physics step the PLC's motion took, in
        order, with the valve switching when the PLC switched it. So it steps up to each reading's
        time and then takes that reading's valve; a run that was busy for a second makes
        the twin run behind for a while, never skip."""
        backlog, self._backlog = self._backlog, []
        for report in backlog:
            self.step_to(self.taken_at_s(report) - self._link_t0_s, report)
            status = report.status
            if status.read_at_s - status.read_uncertainty_s >= self._valve_set_s:  # surely after the last switch
                self._world.suction.set_valve(status.valve)
        self._feed_inputs()

    def _feed_inputs(self) -> None:
        """The plant's signals into the embedded emulator's inputs: the cup's vacuum switch, and the belt
        encoder's counts since the last feed (its A/B pulses, as the belt ran)."""
        if self._emulator is None or self._belt is None:
            return
        vacuum = self._world.suction.vacuum_switch
        if vacuum != self._vacuum_fed:
            self._emulator.set_input("vacuum_switch", vacuum)
            self._vacuum_fed = vacuum
        conveyor = self._world.conveyor
        link_s = self._link_t0_s + self._world.time_s - self._world_t0_s  # the twin's now on the link's clock
        self._belt.feed(conveyor.belt_count(), conveyor.belt_velocity_m_s(), link_s)

    def step_to(self, until_s: float, report: LinkReport | None) -> None:
        """Step the twin's physics from where it is up to backend time `until_s`, toward `report`'s counters,
        switching the valve where a phase that switches it starts on the PLC."""
        if report is None:
            return
        for at_s, uncertainty_s, ticket, on in self._valve_switches(until_s):
            self._step_to(at_s, report)
            self._world.suction.set_valve(on)
            # A reading dated before the latest the switch can have been may still show the valve as it was: taken,
            # it would close a valve just opened on a sealed box, which then drops as the grasp's dwell ends.
            self._valve_set_s = at_s + uncertainty_s + self._link_t0_s
            self._valve_taken = ticket
        self._step_to(until_s, report)

    def _valve_switches(self, until_s: float) -> list[tuple[float, float, int, bool]]:
        """The valve switches due by backend time `until_s`, in order: (when, ± how well known, ticket, valve),
        taken off the list. A phase switches it on its first segment's start, as the newest reading dates it."""
        due = []
        for ticket in sorted(self._valve_phases):
            progress = self._progress.get(ticket)
            if progress is not None and progress.stopped:
                del self._valve_phases[ticket]  # dropped before it ran
                continue
            if progress is None or progress.started_s is None:
                break  # not dated yet, nor any after it
            at_s = self._begun_s(progress) + progress.lead_s - self._link_t0_s
            if at_s > until_s:
                break
            due.append((at_s, progress.start_uncertainty_s, ticket, self._valve_phases.pop(ticket)))
        return due

    def _step_to(self, until_s: float, report: LinkReport) -> None:
        steps = int(np.floor((until_s - (self._world.time_s - self._world_t0_s)) / self._world.dt_s + 1e-9))
        if steps <= 0:
            return
        robot, dt_s = self._world.robot, self._world.dt_s
        targets = self._targets(report, steps)
        path = np.vstack([self._q, targets])
        # A drive given (q, qd) is at about q + qd·dt after the step (`Robot.set_targets`): each step is
        # commanded from where it starts, with the velocity that takes it to its target.
        for q, qd in zip(path[:-1], np.diff(path, axis=0) / dt_s):
            robot.set_targets(q, qd)
            self._world.step()
        robot.set_targets(targets[-1])
        self._q = targets[-1]

    def _targets(self, report: LinkReport, steps: int) -> np.ndarray:
        """The twin's joint targets for its next `steps` physics steps, toward the reading `report`.

        The counters arrive once per poll, in bursts (each segment's pulses come out within 90 % of
        it); a straight line between two readings puts every change of velocity into one physics
        step and shakes the carried box. Where the plans of the phases given cover the steps (across
        phase boundaries too), the twin moves along them and corrects a share of its offset from the
        counters (taken at the reading's own time) per reading: an observer with a time constant of a
        few polls. Steps past the reading (up to a valve command) go on along the plan.
        """
        start, dt_s = self._q, self._world.dt_s
        target = self._scale.joints(report.status.positions)
        twin_s = self._world.time_s - self._world_t0_s  # backend time the twin has reached
        times_s = self._link_t0_s + twin_s + dt_s * np.arange(steps + 1)  # the same, on the link's clock
        taken_s = self.taken_at_s(report)
        earliest_s = taken_s - report.status.read_uncertainty_s
        planned = self._planned(np.append(times_s, [earliest_s, taken_s]))
        fraction = (np.arange(1, steps + 1) / steps)[:, None]
        if planned is None:
            return start + (target - start) * fraction
        offset_start, offset_end = start - planned[0], target - planned[-1]
        gain = self._offset_gain(planned[-2:], report)
        return planned[1:-2] + offset_start + (offset_end - offset_start) * fraction * gain

    @staticmethod
    def _offset_gain(at_reading: np.ndarray, report: LinkReport) -> float:
        """The share of its offset from the counters the twin takes toward `report`, given the plan at the
        earliest and the likeliest time the PLC took it."""
        if np.abs(at_reading[1] - at_reading[0]).max() <= _STILL_TOL:
            # The plan stands still whenever the reading was taken: the counters say where the arm is, however
            # the reading is dated. All of the offset goes, so a cup about to seal stands where the PLC's arm is
            # (an offset taken after the seal would push the box held against the end stop through the rigid
            # seal). Judged at the reading, not over the steps up to it: a reading just after the arm stopped
            # may be the last before the valve opens, with no step left between them to take the rest.
            return 1.0
        # A reading dated no better than this (a reply that came late, or after a retry) says where the arm was,
        # not when: correcting toward it would shake the twin's arm by the motion in that time.
        return TWIN_OFFSET_GAIN if report.status.read_uncertainty_s <= UNDATED_READING_S else 0.0

    def _begun_s(self, progress: PhaseProgress) -> float:
        """When (link clock) a dated phase began: from its count when it was timed from a start at a belt count."""
        assert progress.started_s is not None  # dated
        if progress.counted_from is None:
            return progress.started_s
        count, after_s = progress.counted_from
        return self._count_at_s(count, progress.started_s - after_s, progress.start_uncertainty_s) + after_s

    def _planned(self, times_s: np.ndarray) -> np.ndarray | None:
        """The planned joint positions at link-clock `times_s`, from the recent phases as the newest reading dates them
        (a phase timed from a start at a belt count: from when the counter read it); None where a time falls
        outside them (before the first, or past a phase ending moving until the next is dated)."""
        planned = np.full((len(times_s), 4), np.nan)
        claimed = np.zeros(len(times_s), dtype=bool)  # times a later phase has begun by
        dated_after = False  # a later phase's start is known
        for phase, ticket in reversed(self._recent):  # the newest first: a phase holds from its start on
            progress = self._progress.get(ticket)
            if progress is None or progress.started_s is None or progress.stopped:
                continue
            t_s = times_s - self._begun_s(progress)
            # A phase ending at rest holds its end until the next one starts; so does one ending moving when
            # the next one is dated to start later (its table was cut at its end: the PLC slowed to its end).
            holds = not phase.ends_moving or dated_after
            covers = ~claimed & (t_s >= 0.0) & ((t_s <= phase.duration_s) | holds)
            if covers.any():
                planned[covers] = phase.at_time(np.minimum(t_s[covers], phase.duration_s))[0]
            claimed |= t_s >= 0.0
            dated_after = True
            if claimed.all():
                break
        return None if np.isnan(planned).any() else planned


class BeltEncoderFeed:
    """The embedded emulator's encoder input, driven as a belt drives a real PLC's: at the belt's rate between
    readings, so the PLC's counter moves on every scan, and corrected at each feed to the count the twin's belt
    has at the link clock's now. The twin replays the PLC's readings and so lags real time; its belt's speed
    carries its count over that lag (fed only once per catch-up, the counter would lag a poll of belt travel,
    and a start at a belt count with it)."""

    def __init__(self, emulator: EmulatorProcess, counts_per_m: float, clock: Callable[[], float] = time.monotonic):
        self._emulator, self.counts_per_m, self._clock = emulator, counts_per_m, clock
        # A mirror of the emulator's input (`hil.plc.softplc_memory.EncoderInput`): edges fed, and a rate of
        # edges from a time on top of what the rates before delivered.
        self._fed, self._rate_per_s, self._since_s, self._rate_base = 0, 0.0, 0.0, 0

    def _edges(self, t_s: float) -> int:
        return self._fed + self._rate_base + math.floor(self._rate_per_s * (t_s - self._since_s) + 1e-9)

    def feed(self, count: int, velocity_m_s: float, count_at_s: float) -> None:
        """The twin's belt counted `count` at link time `count_at_s`, running at `velocity_m_s` along X."""
        rate_per_s = -velocity_m_s * self.counts_per_m  # the belt runs in -X: counts up
        if abs(rate_per_s - self._rate_per_s) > _RATE_TOL * max(abs(rate_per_s), 1.0):
            since_s = self._emulator.run_encoder(rate_per_s)
            self._rate_base = self._edges(since_s) - self._fed
            self._rate_per_s, self._since_s = rate_per_s, since_s
        now_s = self._clock()
        correction = count + round(rate_per_s * (now_s - count_at_s)) - self._edges(now_s)
        if correction:
            self._emulator.count_encoder(correction)
            self._fed += correction
