"""`PlcBackend`: phase profiles executed by a Delta PLC's pulse outputs, with a pybullet twin as the plant.

Each phase is sampled at the PLC's segment time and handed to `PlcAxisDriver`, which turns it
into absolute pulse targets, streams the segment tables and keeps the heartbeat. While it runs,
the backend polls the PLC: the twin's joints follow the PLC's pulse counters (interpolated over
the physics steps between two polls) and its vacuum valve follows the PLC's valve output, so the
physics verdict and the recording are the same as in simulation, paced by the wall clock.

Without a URL the backend starts the emulator in-process on a free loopback port (the embedded
default); there the emulator's vacuum switch input is fed from the twin's cup, closing the loop.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from hil.backend.base import BackendError, JointState, PhaseResult, SampleHook, TrackingSample
from hil.config import Scenario
from hil.errors import PlanningError
from hil.planning.profiles import PhaseProfile
from hil.plc.client import PlcClient, PlcCommError, PlcFault, PlcStatus, Traffic
from hil.plc.driver import PHASE_GRACE_S, PlcAxisDriver
from hil.plc.emulator import EmulatorThread
from hil.plc.pulses import segment_times_s
from hil.plc.registers import AxisState
from hil.sim.world import World

# Share of the twin's offset from the counters corrected per report (an observer with a time
# constant of a few polls): the twin moves with the plan and converges on the counters.
TWIN_OFFSET_GAIN = 0.25
# Physics steps the twin may take in one catch-up; beyond that it drops wall time rather than stall.
MAX_CATCHUP_STEPS = 48
# A phase ending faster than this (m/s or rad/s) on some axis blends into the next one; below it,
# the end velocity is rounding noise of a rest-to-rest profile.
BLEND_SPEED_MIN = 1e-9


class PlcBackend:
    """The `Backend` of a PLC (or its emulator): real time, a twin world following the pulse counters."""

    real_time = True

    def __init__(self, driver: PlcAxisDriver, twin: World, *, emulator: EmulatorThread | None = None,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        self.driver = driver
        self.world = twin
        self._emulator = emulator
        self._clock = clock
        self._sleep = sleep
        self._t0_s = clock()
        self._twin_t0_s = twin.time_s
        self._q = twin.robot.joint_positions()  # the PLC's reported positions
        self._twin_q = self._q.copy()  # the twin's last drive target
        self._stop_requested = False
        self._fault: str | None = None
        self._lost = False
        self._closed = False
        self._active: PhaseProfile | None = None
        # Commanded (planned, at the PLC's time) vs reported pulse counts per sample, for the recording.
        self.on_pulses: Callable[[float, np.ndarray, tuple[int, ...]], None] | None = None

    @classmethod
    def connect(cls, scenario: Scenario, rng: np.random.Generator, *, url: str | None = None,
                allow_hardware: bool = False, gui: bool = False, feeder: bool = True,
                on_traffic: Callable[[Traffic], None] | None = None) -> "PlcBackend":
        """Open the PLC at `url` (or an embedded emulator), arm it, and declare the twin's home if needed.

        `on_traffic` sees every Modbus request (kind, latency) for the recording."""
        emulator = EmulatorThread.tcp().start() if url is None else None
        client = twin = None
        try:
            client = PlcClient(url or emulator.url, allow_hardware=allow_hardware,
                               timeout_s=scenario.backend.response_timeout_ms / 1000.0, on_traffic=on_traffic)
            client.connect()
            driver = PlcAxisDriver.from_scenario(client, scenario)
            status = driver.open()
            twin = World(scenario, rng, gui=gui, feeder=feeder)
            if AxisState.DISABLED in status.axis_states:
                driver.declare_position(twin.home_q())
            return cls(driver, twin, emulator=emulator)
        except BaseException:
            for part in (client, twin, emulator):
                if part is not None:
                    part.close()
            raise

    # ------------------------------------------------------------ the Backend protocol

    @property
    def emulator(self) -> EmulatorThread | None:
        """The embedded emulator, when the backend started one (no URL given)."""
        return self._emulator

    @property
    def time_s(self) -> float:
        """Wall-clock time since the backend was opened."""
        return self._clock() - self._t0_s

    def joint_state(self) -> JointState:
        """The PLC's reported positions (velocities are not measured: zero)."""
        if not self._lost and self._fault is None:
            self._poll()
        return JointState(q=self._q.copy(), qd=np.zeros(4), time_s=self.time_s,
                          positions_known=not self._lost and self.driver.positions_known)

    def execute(self, phase: PhaseProfile, *, on_sample: SampleHook | None = None) -> PhaseResult:
        """Run one phase on the PLC and follow it with the twin; a PLC fault ends it as a result."""
        started_s = self.time_s
        if self._lost:
            raise BackendError("PLC link lost: positions unknown")
        if self._fault is not None:
            return self._result(phase, started_s, np.zeros(4), 0, self._fault)
        t = segment_times_s(phase.duration_s, self.driver.segment_ms)
        q_samples = phase.at_time(np.minimum(t, phase.duration_s))[0]
        self._stop_requested = False
        try:
            self.driver.begin_phase(q_samples, continues=bool(np.any(np.abs(phase.end.qd) > BLEND_SPEED_MIN)))
        except PlanningError as exc:
            raise PlanningError(f"box {phase.box}, {phase.name}: {exc}") from None
        deadline_s = started_s + phase.duration_s + PHASE_GRACE_S
        self._active = phase
        try:
            return self._run(phase, started_s, deadline_s, on_sample)
        finally:
            self._active = None

    def _run(self, phase: PhaseProfile, started_s: float, deadline_s: float,
             on_sample: SampleHook | None) -> PhaseResult:
        worst, samples = np.zeros(4), 0
        while True:
            status = self._poll()
            if status is None:
                return self._result(phase, started_s, worst, samples, self._fault)
            now_s, begun_s = self.time_s, self.driver.phase_started_s
            if begun_s is not None:
                # Until the PLC reaches this phase (a queued blend) the counters belong to the previous one.
                t_s = min(now_s - (begun_s - self._t0_s), phase.duration_s)
                planned = phase.at_time(t_s)[0]
                worst = np.maximum(worst, np.abs(self._q - planned))
                samples += 1
                if self.on_pulses is not None:
                    self.on_pulses(self.world.time_s, self.driver.scale.counts(planned), status.positions)
                if on_sample is not None:
                    on_sample(TrackingSample(time_s=now_s, t_s=t_s, q_planned=planned, q_measured=self._q.copy()))
            if self._stop_requested:
                self._settle()
                return self._result(phase, started_s, worst, samples, "stopped on request")
            if self.driver.phase_done:
                return self._result(phase, started_s, worst, samples, None)
            if now_s > deadline_s:
                self.stop()
                self._settle()
                return self._result(phase, started_s, worst, samples, "phase overran its planned time")
            self._sleep(self.driver.poll_s)

    def set_vacuum(self, on: bool) -> None:
        """Switch the PLC's vacuum valve output (the twin's valve follows it)."""
        self._guard(lambda: self.driver.set_valve(on))
        self._follow(self.driver.status)

    def vacuum_switch(self) -> bool:
        """The PLC's vacuum switch input."""
        status = self._poll()
        return bool(status.vacuum) if status is not None else False

    def wait(self, duration_s: float) -> None:
        """Let wall time pass with the heartbeat going and the twin following."""
        if duration_s < 0:
            raise ValueError(f"duration_s must be >= 0, got {duration_s}")
        end_s = self.time_s + duration_s
        while self._poll() is not None and self.time_s < end_s:
            self._sleep(min(self.driver.poll_s, max(end_s - self.time_s, 0.0)))

    def stop(self) -> None:
        """Ask the PLC for a ramped stop; inside `execute` (from the sample hook) the phase ends once stopped."""
        self._stop_requested = True
        if not self._lost:
            self.driver.stop()

    def close(self) -> None:
        """Disarm the PLC's watchdog, close the link, the twin and an embedded emulator; safe twice."""
        if self._closed:
            return
        self._closed = True
        self.driver.close()
        self.world.close()
        if self._emulator is not None:
            self._emulator.close()

    # ------------------------------------------------------------ following the PLC

    def _poll(self) -> PlcStatus | None:
        """One service of the driver and the twin; None once a PLC fault has ended the motion."""
        try:
            status = self._guard(self.driver.service)
        except PlcFault as fault:
            self._fault = f"PLC fault {fault.status.fault.name}"
            self._follow(fault.status)
            return None
        self._follow(status)
        return status

    def _guard(self, call):
        try:
            return call()
        except PlcCommError as exc:
            self._lost = True
            raise BackendError(f"PLC link lost: {exc}") from None

    def _settle(self) -> None:
        """After a stop: follow the ramp to its end, then adopt where the axes stand."""
        deadline_s = self.time_s + PHASE_GRACE_S
        while (status := self._poll()) is not None and status.moving and self.time_s < deadline_s:
            self._sleep(self.driver.poll_s)
        self._follow(self._guard(self.driver.recover))

    def _follow(self, status: PlcStatus | None) -> None:
        if status is None:
            return
        target = self.driver.joint_positions(status)
        due = int(np.floor((self.time_s - (self.world.time_s - self._twin_t0_s)) / self.world.dt_s))
        steps = min(max(due, 0), MAX_CATCHUP_STEPS)
        if due > steps:
            self._twin_t0_s -= (due - steps) * self.world.dt_s
        self.world.suction.set_valve(status.valve)
        robot, dt_s = self.world.robot, self.world.dt_s
        if steps:
            targets = self._twin_targets(target, steps)
            velocities = np.diff(np.vstack([self._twin_q, targets]), axis=0) / dt_s
            for q, qd in zip(targets, velocities):
                robot.set_targets(q, qd)
                self.world.step()
            robot.set_targets(targets[-1])
            self._twin_q = targets[-1]
        self._q = np.asarray(target, dtype=float)
        if self._emulator is not None:
            vacuum = self.world.suction.vacuum_switch
            self._emulator.call(lambda machine, now: machine.set_input("vacuum_switch", vacuum, now))

    def _twin_targets(self, target: np.ndarray, steps: int) -> np.ndarray:
        """The twin's joint targets for its next `steps` physics steps, given the reported `target`.

        The counters arrive once per poll, in bursts (each segment's pulses come out within 90 % of
        it) and late when the PC is busy; a straight line between two reports puts every change of
        velocity into one physics step and shakes the carried box. While the PLC runs the current
        phase, the twin moves along the phase's planned path on its own clock and corrects a share
        of its offset from the counters per report (an observer with a time constant of a few polls).
        """
        start, dt_s = self._twin_q, self.world.dt_s
        fraction = (np.arange(1, steps + 1) / steps)[:, None]
        begun_s, phase = self.driver.phase_started_s, self._active
        if phase is None or begun_s is None:
            return start + (target - start) * fraction
        twin_now_s = self.world.time_s - self._twin_t0_s  # backend time the twin has reached
        t_s = twin_now_s - (begun_s - self._t0_s) + dt_s * np.arange(steps + 1)
        if t_s[0] < 0.0 or t_s[-1] > phase.duration_s:
            return start + (target - start) * fraction
        planned = phase.at_time(t_s)[0]
        offset_start, offset_end = start - planned[0], target - planned[-1]
        return planned[1:] + offset_start + (offset_end - offset_start) * fraction * TWIN_OFFSET_GAIN

    def _result(self, phase: PhaseProfile, started_s: float, worst: np.ndarray, samples: int,
                fault: str | None) -> PhaseResult:
        return PhaseResult(box=phase.box, name=phase.name, started_s=started_s, ended_s=self.time_s,
                           completed=fault is None, max_tracking_error=worst, samples=samples, fault=fault)

