"""Cycle-time statistics of a plan and a lower bound on them under the same limits.

Lower bound of box i: the time-optimal rest-to-rest joint move B(i) -> D(i), the time-optimal move
D(i) -> B(i+1) (the last box: D -> home), and the grasp and release dwells. It uses the plan's own
grasp and place configurations and ignores the clearance rule, so no planner obeying the same
limits and dwells can beat it; `mean / lower_bound` says how much time the sequence of stops and
vertical legs costs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.planning.limits import AxisLimits, rest_to_rest_time_s
from hil.planning.plan import Plan


@dataclass(frozen=True)
class CycleSummary:
    """Mean, shortest and longest cycle time per box, and the mean lower bound (s)."""

    mean_s: float
    min_s: float
    max_s: float
    lower_bound_s: float

    @property
    def efficiency_ratio(self) -> float:
        """mean / lower bound (1 would be a perfect planner)."""
        return self.mean_s / self.lower_bound_s


def optimal_move_time_s(limits: AxisLimits, q_from, q_to) -> float:
    """Time-optimal synchronised rest-to-rest move of all four axes."""
    d = np.asarray(q_to) - np.asarray(q_from)
    return float(rest_to_rest_time_s(d, limits.velocity, limits.acceleration, limits.jerk).max())


def box_lower_bounds_s(plan: Plan, limits: AxisLimits) -> np.ndarray:
    """Each box's lower bound: B -> D -> next B (or home) with stops only for the dwells."""
    grasps = [b.phase("descend_pick").end.q for b in plan.boxes]
    places = [b.phase("descend_place").end.q for b in plan.boxes]
    onward = grasps[1:] + [plan.boxes[-1].phases[-1].end.q]
    bounds = []
    for box, b, d, nxt in zip(plan.boxes, grasps, places, onward):
        dwells = box.phase("grasp").duration_s + box.phase("release").duration_s
        bounds.append(optimal_move_time_s(limits, b, d) + optimal_move_time_s(limits, d, nxt) + dwells)
    return np.array(bounds)


def summarize(plan: Plan, limits: AxisLimits) -> CycleSummary:
    """Cycle-time statistics of a plan and its mean lower bound."""
    times = plan.cycle_times_s
    return CycleSummary(
        mean_s=float(times.mean()),
        min_s=float(times.min()),
        max_s=float(times.max()),
        lower_bound_s=float(box_lower_bounds_s(plan, limits).mean()),
    )
