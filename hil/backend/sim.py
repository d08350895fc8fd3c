"""`SimBackend`: phase profiles executed by the arm's position drives in the physics world.

Every physics step the drives get the profile's position at the end of that step (the target one
sample ahead) with a zero target velocity. pybullet's drive asks for the velocity
kp (q* - q) / dt + kd (v* - v) on top of the current one, so with the world's gains at 1 a zero
v* lands the joint on q* within the step, while passing the profile velocity as v* would
overshoot it by v dt. The joints then follow within a few microradians, force limits permitting.
The drives are steppers (`hil.sim.drives.StepperDrives`): force caps from the pull-out torque at the
motor's speed, steps lost for good in a stall, and a phase ends with a `lost_steps` fault as soon as
an axis' encoder and its commanded pulse count disagree by more than 2 full steps.
Phase boundaries need not fall on physics steps: the plan time left over after a
phase's last step is carried into the next phase, so a chain of blended phases is stepped on one
unbroken timeline. `stop()` ramps the moving axes down at the plan's accelerations (a stepper
stopped at once from speed stalls), then holds the arm where it came to rest.
`execute(phase, start_at_count=n)` first steps the world with the arm held still until the belt
encoder (`Conveyor.belt_count`) reaches n, then runs the phase from that physics step.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hil.backend.base import JointState, PhaseResult, SampleHook, TrackingSample
from hil.errors import PlanningError
from hil.kinematics import JOINT_NAMES
from hil.planning.limits import axis_limits
from hil.planning.profiles import AxisState, PhaseProfile
from hil.sim.drives import StepperDrives, braking_profile
from hil.sim.world import World

# How far (m, rad) a phase may start from where the previous one left the drives.
START_TOL = 1e-6
# Rounding slack (s) when deciding whether a physics step still falls inside a phase.
_TIME_EPS_S = 1e-12
# How long (simulated) a phase may wait for its start count before it ends with a fault.
MAX_START_WAIT_S = 20.0


def _worst(measured: np.ndarray, planned: np.ndarray) -> np.ndarray:
    """The largest tracking error per axis (zeros for no samples)."""
    return np.abs(measured - planned).max(axis=0) if len(planned) else np.zeros(4)


class SimBackend:
    """The `Backend` of the simulator: steps the `World` it is given along each phase."""

    real_time = False

    def __init__(self, world: World):
        self._world = world
        self._dt_s = world.dt_s
        self._carry_s = 0.0
        self._commanded = AxisState.at_rest(world.robot.joint_positions())
        self._stop_requested = False
        self.drives = StepperDrives(world.robot, world.scenario.motors)  # motor-limited drives
        self._stop_decel = axis_limits(world.scenario).acceleration
        self._executing = False

    @property
    def time_s(self) -> float:
        """Simulated time."""
        return self._world.time_s

    def joint_state(self) -> JointState:
        """Measured joint positions and velocities."""
        robot = self._world.robot
        return JointState(q=robot.joint_positions(), qd=robot.joint_velocities(), time_s=self.time_s)

    def hand_over_s(self, behind_s: float = 0.0) -> float:
        """Nothing to hand over: simulated time stands still between phases."""
        return 0.0

    def execute(self, phase: PhaseProfile, *, on_sample: SampleHook | None = None,
                then: Sequence[PhaseProfile] = (), start_at_count: int | None = None,
                next_start_at_count: int | None = None) -> PhaseResult:
        """Step the physics along the phase and report the largest tracking error per axis.

        `start_at_count`: first hold the arm still, step by step, until the belt count reaches it.
        (`next_start_at_count` needs nothing here: simulated time stands still between phases.)"""
        self._check_start(phase)
        self._stop_requested = False
        if start_at_count is not None and not self._hold_until_count(start_at_count):
            return self._ended(phase, self.time_s, np.zeros((0, 4)), np.zeros((0, 4)),
                               f"the belt count did not reach {start_at_count} within {MAX_START_WAIT_S:.0f} s")
        started_s = self.time_s
        if phase.valve_at_start is not None:
            self._world.suction.set_valve(phase.valve_at_start)
        first_s = self._dt_s - self._carry_s
        steps = max(int(np.floor((phase.duration_s - first_s) / self._dt_s + _TIME_EPS_S)) + 1, 0)
        times_s = first_s + np.arange(steps) * self._dt_s
        targets, velocities, accelerations = phase.at_time(times_s) if steps else (np.zeros((0, 4)),) * 3
        measured = np.zeros_like(targets)
        self._executing = True  # a stop() from the hook ramps down here, with the hook still sampling
        k, stopping = -1, False
        try:
            for k, (t_s, q) in enumerate(zip(times_s.tolist(), targets)):  # Python floats: cheaper per sample
                self.drives.command(q, accelerations[k])
                self._world.step()
                lost = self.drives.check()
                measured[k] = self.drives.measured_q
                if on_sample is not None:
                    on_sample(TrackingSample(time_s=self.time_s, t_s=t_s, q_planned=q, q_measured=measured[k]))
                if lost is not None:  # a stalled stepper ends the phase with a lost_steps fault
                    self._ramp_down(q, velocities[k])
                    return self._ended(phase, started_s, measured[:k + 1], targets[:k + 1], lost.describe())
                if self._stop_requested:
                    stopping = True
                    self._ramp_down(q, velocities[k], on_sample, t_s)
                    return self._ended(phase, started_s, measured[:k + 1], targets[:k + 1], "stopped on request")
        except BaseException:
            # The hook raised mid-phase (the cell aborting): ramp down if it asked for a stop, else hold here.
            if stopping:
                pass  # the ramp ran to its end before passing the hook's exception on
            elif self._stop_requested and k >= 0:
                self._ramp_down(targets[k], velocities[k])
            else:
                self._hold_here()
            raise
        finally:
            self._executing = False
        self._carry_s = phase.duration_s - (first_s + (steps - 1) * self._dt_s)
        self._commanded = phase.end
        return PhaseResult.of(phase, started_s, self.time_s, _worst(measured, targets), steps)

    def _hold_until_count(self, count: int) -> bool:
        """Step the world with the arm held where it was commanded until the belt count reaches `count`;
        the phase then starts on that physics step. False when it is not reached within MAX_START_WAIT_S."""
        conveyor = self._world.conveyor
        if conveyor.belt_count() >= count:
            return True
        self.drives.command(self._commanded.q)
        self._commanded = AxisState.at_rest(self._commanded.q)
        for _ in range(int(np.ceil(MAX_START_WAIT_S / self._dt_s))):
            self._world.step()
            if conveyor.belt_count() >= count:
                break
        self.drives.observe()
        self._carry_s = 0.0
        return conveyor.belt_count() >= count

    def _ended(self, phase: PhaseProfile, started_s: float, measured, targets, fault: str) -> PhaseResult:
        """The result of a phase ended early after `len(targets)` steps."""
        return PhaseResult.of(phase, started_s, self.time_s, _worst(measured, targets), len(targets), fault=fault)

    def _check_start(self, phase: PhaseProfile) -> None:
        offset = np.abs(phase.start.q - self._commanded.q)
        if offset.max() > START_TOL:
            axis = int(np.argmax(offset))
            raise PlanningError(
                f"box {phase.box}, {phase.name}: starts {offset[axis] * 1e3:.3f} {'mm' if axis == 0 else 'mrad'} "
                f"away from the commanded position on axis {JOINT_NAMES[axis]}"
            )


    def wait(self, duration_s: float) -> None:
        """Step the physics for `duration_s` (on the same timeline as the phases) with the arm held still."""
        if duration_s < 0:
            raise ValueError(f"duration_s must be >= 0, got {duration_s}")
        self.drives.command(self._commanded.q)
        self._commanded = AxisState.at_rest(self._commanded.q)
        steps = int(np.floor((self._carry_s + duration_s) / self._dt_s + _TIME_EPS_S))
        self._world.step(steps)
        self.drives.observe()
        self._carry_s += duration_s - steps * self._dt_s

    def stop(self) -> None:
        """Ramp the arm down to rest and hold it there; inside `execute` (from the sample hook) the phase ends
        with the ramp, which the hook still samples."""
        self._stop_requested = True
        if not self._executing:
            self._ramp_down(self._commanded.q, self._commanded.qd)

    def _ramp_down(self, q, qd, on_sample: SampleHook | None = None, t_s: float = 0.0) -> None:
        """From the commanded state, decelerate every axis at the plan's acceleration, then hold."""
        targets, accelerations = braking_profile(q, qd, self._stop_decel, self._dt_s)
        raised: BaseException | None = None
        for k, (q_k, qdd_k) in enumerate(zip(targets, accelerations)):
            self.drives.command(q_k, qdd_k)
            self._world.step()
            self.drives.check()  # the stop has its cause already; steps lost on the ramp are resynced below
            if on_sample is not None and raised is None:
                try:
                    on_sample(TrackingSample(time_s=self.time_s, t_s=t_s + (k + 1) * self._dt_s, q_planned=q_k,
                                             q_measured=self.drives.measured_q))
                except BaseException as exc:  # the arm is still moving: finish the ramp, then pass it on
                    raised = exc
        self._hold_here()
        if raised is not None:
            raise raised

    def _hold_here(self) -> None:
        here = self._world.robot.joint_positions()
        self.drives.resync(here)
        self._commanded = AxisState.at_rest(here)
        self._carry_s = 0.0

    def close(self) -> None:
        """Nothing to release: the world belongs to whoever built it."""

