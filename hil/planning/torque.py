"""Stepper torque check: the motor torque a motion needs against the pull-out torque at that speed.

Joint efforts (Z force, joint torques) come from an inverse-dynamics model handed in by the
caller, so this module stays numpy only. Per axis, with r the transmission ratio
(`hil.planning.limits`):

    motor speed   = r * joint velocity
    motor torque  = |effort| / (r * efficiency) + rotor inertia * r * |joint acceleration|
    torque ratio  = torque_safety_factor * motor torque / pull-out torque(|motor speed|)

A ratio above 1 is a lost-step risk. The efficiency divides in both directions of power flow and
the rotor term adds to the load's magnitude, both on the safe side.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from hil.config import MotorsConfig
from hil.kinematics import JOINT_NAMES
from hil.planning.limits import motor_rad_per_joint_unit
from hil.planning.profiles import PhaseProfile
from hil.units import rad_to_deg

# efforts(q, qd, qdd, carrying) -> (N, 4) Z force in N and joint torques in N·m.
EffortModel = Callable[[np.ndarray, np.ndarray, np.ndarray, bool], np.ndarray]


@dataclass(frozen=True)
class PhaseTorque:
    """The worst torque ratio of one phase: where (axis) and when (t_s from the phase start)."""

    box: int
    name: str
    ratio_max: float
    axis: int
    t_s: float

    @property
    def lost_step_risk(self) -> bool:
        """True when the motor would need more than its pull-out torque (with the safety factor)."""
        return self.ratio_max > 1.0

    def describe(self) -> str:
        """One line naming box, phase, axis and time."""
        return (f"box {self.box}, {self.name}: {JOINT_NAMES[self.axis]} motor at {self.ratio_max:.2f} x its "
                f"usable pull-out torque at t = {self.t_s:.3f} s")


def _per_axis(motors: MotorsConfig, attribute: Callable) -> np.ndarray:
    return np.array([attribute(m) for m in motors.axes()], dtype=float)


def motor_speed_deg_s(motors: MotorsConfig, qd) -> np.ndarray:
    """Motor shaft speeds (deg/s) for joint velocities (..., 4)."""
    return rad_to_deg(np.asarray(qd) * _per_axis(motors, motor_rad_per_joint_unit))


def motor_torque_n_m(motors: MotorsConfig, efforts, qdd) -> np.ndarray:
    """Motor torque magnitudes (N·m) for joint efforts and accelerations (..., 4)."""
    ratio = _per_axis(motors, motor_rad_per_joint_unit)
    efficiency = _per_axis(motors, lambda m: m.efficiency)
    rotor = _per_axis(motors, lambda m: m.rotor_inertia_kg_m2)
    return np.abs(efforts) / (ratio * efficiency) + rotor * ratio * np.abs(qdd)


def pullout_torque_n_m(motors: MotorsConfig, speed_deg_s) -> np.ndarray:
    """Pull-out torque (N·m) at motor speeds, linear between the curve's points."""
    speeds, torques = np.array(motors.pullout_curve, dtype=float).T
    return np.interp(np.abs(speed_deg_s), speeds, torques)


def torque_ratio(motors: MotorsConfig, efforts, qd, qdd) -> np.ndarray:
    """Safety factor times the needed motor torque over the pull-out torque at that speed (..., 4)."""
    needed = motor_torque_n_m(motors, efforts, qdd)
    return motors.torque_safety_factor * needed / pullout_torque_n_m(motors, motor_speed_deg_s(motors, qd))


def check_phase(motors: MotorsConfig, phase: PhaseProfile, efforts: EffortModel, dt_s: float) -> PhaseTorque:
    """Evaluate a phase every `dt_s` and at its knots, where the acceleration plateaus end, and find the worst
    torque ratio of the efforts it needs."""
    t_s = np.union1d(phase.sample(dt_s).t_s, phase.knots_t_s)
    q, qd, qdd, _ = phase.evaluate(t_s)
    ratio = torque_ratio(motors, efforts(q, qd, qdd, phase.carrying), qd, qdd)
    k, axis = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
    return PhaseTorque(box=phase.box, name=phase.name, ratio_max=float(ratio[k, axis]), axis=int(axis),
                       t_s=float(t_s[k]))


def check_phases(motors: MotorsConfig, phases: Iterable[PhaseProfile], efforts: EffortModel,
                 dt_s: float) -> tuple[PhaseTorque, ...]:
    """`check_phase` for every phase, in order."""
    return tuple(check_phase(motors, phase, efforts, dt_s) for phase in phases)
