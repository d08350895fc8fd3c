"""The motion watch: what the cell checks at every control sample of a phase (the carried box still
held, every axis on its plan, the E-stop), and what to hand the backend as the phases to come."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from hil.backend.base import TrackingSample
from hil.kinematics import JOINT_NAMES
from hil.planning.profiles import PhaseProfile

# Following limit between the planned and the measured position, per axis: a floor (z m, j1..j3
# rad) plus the distance the axis covers at full speed in FOLLOWING_LAG_S. A PLC's counters are read
# once per poll and the plan is evaluated at the PC's clock, so a fast axis (j3 at 360 deg/s) is
# legitimately ~0.1 rad "off" a late sample.
FOLLOWING_FLOOR = np.array([0.003, 0.02, 0.02, 0.02])
FOLLOWING_LAG_S = 0.03


@dataclass(frozen=True)
class Trip:
    """Why the watch stopped the arm: a fault `kind` and its `detail`; `lost_box` when the carried box was lost
    (the cell re-homes), otherwise the cell stops."""

    kind: str
    detail: str
    lost_box: bool = False


class MotionWatch:
    """Watches each control sample: vacuum while carrying, the following error, the E-stop."""

    def __init__(self, velocity_limits: np.ndarray, *, following_kind: str):
        self.following_limit = FOLLOWING_FLOOR + velocity_limits * FOLLOWING_LAG_S
        #: The fault kind of a following error on this backend.
        self.following_kind = following_kind
        #: True from a made seal after the grasp until the release (or the loss of the box).
        self.carrying = False
        #: Worst following error so far, as a share of its axis' limit.
        self.ratio_max = 0.0

    def check(self, phase: PhaseProfile, sample: TrackingSample, *, switch_made: bool,
              estop: bool) -> Trip | None:
        """The reason to stop the arm at this sample, or None."""
        excess = np.abs(np.asarray(sample.q_measured) - np.asarray(sample.q_planned)) / self.following_limit
        worst = max(excess.tolist())  # the same number as `excess.max()`, at a fraction of a numpy reduction's cost
        self.ratio_max = max(self.ratio_max, worst)
        if self.carrying and not switch_made:
            self.carrying = False
            return Trip("suction_leak", f"vacuum switch dropped during {phase.name}; box written off, arm sent "
                        "home, the next box fills the same cell", lost_box=True)
        if worst > 1.0:
            axis = int(np.argmax(excess))
            unit = "mm" if axis == 0 else "mrad"
            error = abs(sample.q_measured[axis] - sample.q_planned[axis]) * 1e3
            return Trip(self.following_kind, f"{phase.name}: {JOINT_NAMES[axis]} is {error:.1f} {unit} off the plan "
                        f"(limit {self.following_limit[axis] * 1e3:.0f} {unit})")
        if estop:
            return Trip("estop", f"{phase.name}: the E-stop circuit opened")
        return None


def lookahead(phase: PhaseProfile, upcoming: Iterable[PhaseProfile]) -> tuple[PhaseProfile, ...]:
    """What to name as `then` when executing `phase`: the upcoming phases up to the first that ends at rest, and
    the grasp or release right behind it.

    After a blend that is its whole chain (a real-time backend starts none of it before all of it is
    there). After a phase ending at rest it is the next phase, downloaded ahead and started when executed,
    with the chain it blends into when it is a blend: the next phase's table then ends on the chain's
    segment grid instead of being cut at its end, which would slow the arm there on the PLC. A dwell that
    switches the valve runs on from the phase before it on a real-time backend (`Backend.execute`): named
    with that phase's chain, it is queued on the PLC long before the boundary."""
    chain: list[PhaseProfile] = []
    for following in upcoming:
        after_rest = bool(chain) and not chain[-1].ends_moving
        if after_rest and (following.valve_at_start is None or chain[-1].valve_at_start is not None):
            break
        chain.append(following)
        if after_rest:
            break  # the dwell behind the rest
    return tuple(chain)
