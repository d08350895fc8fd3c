"""Motion planning speed and the cycle time per box, with and without blending, against the paper's 2.8 s.

    python tools/bench_motion.py [SCENARIO] [--repeats N]
"""

from __future__ import annotations

import argparse
import statistics
import time

from ruckig import InputParameter, Ruckig, Trajectory

from hil.cli.plan import PAPER_CYCLE_TIME_S, torque_check
from hil.config import load_scenario
from hil.planning.limits import axis_limits
from hil.planning.plan import plan_scenario
from hil.planning.profiles import from_trajectory
from hil.planning.timing import summarize

_CALCULATIONS = 2000


def _median_s(function, repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def _transfer_input(plan, limits) -> InputParameter:
    """The first box's transfer as one four-axis rest-to-rest ruckig input."""
    transfer = plan.boxes[0].phase("transfer")
    inp = InputParameter(4)
    inp.current_position, inp.target_position = list(transfer.start.q), list(transfer.end.q)
    inp.max_velocity, inp.max_acceleration = list(limits.velocity), list(limits.acceleration)
    inp.max_jerk = list(limits.jerk)
    return inp


def _profile_rates(inp: InputParameter) -> tuple[float, float]:
    """Ruckig calculations per second, and calculations plus conversion to a phase profile per second."""
    solver, trajectory = Ruckig(4), Trajectory(4)
    start = time.perf_counter()
    for _ in range(_CALCULATIONS):
        solver.calculate(inp, trajectory)
    calculate_s = (time.perf_counter() - start) / _CALCULATIONS
    start = time.perf_counter()
    for _ in range(_CALCULATIONS // 10):
        solver.calculate(inp, trajectory)
        from_trajectory(trajectory, box=1, name="transfer", carrying=True)
    profile_s = (time.perf_counter() - start) / (_CALCULATIONS // 10)
    return 1.0 / calculate_s, 1.0 / profile_s


def main(argv: list[str] | None = None) -> int:
    """Time whole-scenario planning and the torque check, and print cycle times in both modes."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="default")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    limits = axis_limits(scenario)
    print(f"scenario {scenario.name}: {scenario.boxes.count} boxes")
    calculations, profiles = _profile_rates(_transfer_input(plan_scenario(scenario), limits))
    print(f"ruckig 4-axis calculations: {calculations:9.0f} /s; with conversion to a phase profile: {profiles:7.0f} /s")
    for blend in (True, False):
        plan = plan_scenario(scenario, blend=blend)
        plan_s = _median_s(lambda: plan_scenario(scenario, blend=blend), args.repeats)  # noqa: B023 - timed now
        profiles = len([p for p in plan.phases if not p.is_dwell])
        summary = summarize(plan, limits)
        label = "blend   " if blend else "no blend"
        print(f"{label}: {profiles / plan_s:8.0f} phase profiles/s ({plan_s * 1e3:6.1f} ms per plan, grasp choice and "
              f"clearance checks included)")
        print(f"{label}: cycle time per box mean {summary.mean_s:.3f} s (min {summary.min_s:.3f}, max "
              f"{summary.max_s:.3f}), lower bound {summary.lower_bound_s:.3f} s, ratio {summary.efficiency_ratio:.3f}, "
              f"{summary.mean_s / PAPER_CYCLE_TIME_S * 100:.0f} % of the paper's {PAPER_CYCLE_TIME_S} s")
    plan = plan_scenario(scenario)
    torque_s = _median_s(lambda: torque_check(scenario, plan), max(1, args.repeats // 2))
    worst = max(torque_check(scenario, plan), key=lambda t: t.ratio_max)
    print(f"torque check: {torque_s * 1e3:.0f} ms for {len(plan.phases)} phases; worst ratio {worst.ratio_max:.2f} "
          f"({worst.describe()})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
