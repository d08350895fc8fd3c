"""Physics speed: simulation steps per second of the full cell and the real-time factor at the scenario's dt.

The full scene is the scenario's whole pallet pattern stacked, the robot carrying a box in a sweep
beside the stack (targets set every step, as a backend does), and the belt running with boxes queued
at the end stop. A settled stack sleeps and costs almost nothing; each awake box on the belt or in
the cup costs one box's worth of contact solving per step.

    python tools/bench_physics.py [SCENARIO] [--seconds S] [--belt-boxes N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hil.config import load_scenario
from hil.planning.pallet import pallet_cells
from hil.sim.stack import build_pattern
from hil.sim.world import World
from hil.units import mm_to_m

# The benchmark sweep from home and back, q = home + A (1 - cos wt) / 2 (z m, j1..j3 rad): it starts
# at rest and stays clear of the stack and the belt.
_AMPLITUDE = np.array([0.02, 0.6, -0.5, 1.2])
_OMEGA = 2.0 * np.pi / 2.0


def _steps_per_s(world: World, seconds: float, *, move: bool) -> float:
    home = world.home_q()
    n = int(round(seconds / world.dt_s))
    start = time.perf_counter()
    for k in range(n):
        if move:
            t = k * world.dt_s
            world.robot.set_targets(
                home + _AMPLITUDE * (1.0 - np.cos(_OMEGA * t)) / 2.0, _AMPLITUDE * _OMEGA * np.sin(_OMEGA * t) / 2.0
            )
        world.step()
    return n / (time.perf_counter() - start)


def _queue_on_belt(world: World, boxes: int) -> None:
    # Boxes put down one behind the other upstream of the stop; the belt carries them to the queue.
    x, y = world.conveyor.pick_xy_m
    length_m, _, height_m = (float(v) for v in mm_to_m(world.scenario.boxes.size_mm))
    for i in range(boxes):
        world.add_box((x + (i + 0.5) * (length_m + 0.02), y, world.conveyor.top_z_m + height_m / 2.0 + 0.001))
    world.step_for(2.0)


def _pick_up_box(world: World) -> None:
    # A box straight under the cup, sealed: the sweep then carries it.
    cup = world.robot.cup_pose().position_m
    height_m = float(mm_to_m(world.scenario.boxes.size_mm[2]))
    world.add_box((cup[0], cup[1], cup[2] - height_m / 2.0), yaw_rad=world.robot.cup_pose().yaw_rad)
    world.suction.set_valve(True)
    world.step()


def _report(label: str, steps_per_s: float, dt_s: float) -> None:
    print(f"{label:<44} {steps_per_s:9.0f} steps/s   {steps_per_s * dt_s:6.1f}x real time   "
          f"{1e6 / steps_per_s:7.1f} us/step")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="default", help="scenario file or bundled name")
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per measurement")
    parser.add_argument(
        "--belt-boxes", type=int, help="boxes queued on the belt (default: the scenario's feeder max_on_belt)"
    )
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    belt_boxes = scenario.conveyor.feeder.max_on_belt if args.belt_boxes is None else args.belt_boxes
    dt_s = scenario.physics.dt_s
    print(f"scenario {scenario.name}: dt = {dt_s * 1e3:.3f} ms ({1 / dt_s:.0f} Hz), "
          f"{scenario.physics.solver_iterations} solver iterations, {args.seconds:g} s simulated per line")

    with World(scenario, np.random.default_rng(scenario.seed), feeder=False) as world:
        placements = build_pattern(world, pallet_cells(scenario), np.random.default_rng(scenario.seed))
        _queue_on_belt(world, belt_boxes)
        _pick_up_box(world)
        world.step_for(3.0)  # the stack comes to rest and sleeps
        held = "carrying a box" if world.suction.held_box else "(cup empty)"
        label = f"{len(placements)}-box stack, {belt_boxes} on belt, robot {held}"
        _report(f"full scene: {label}", _steps_per_s(world, args.seconds, move=True), dt_s)
        _report("  the same, robot holding still", _steps_per_s(world, args.seconds, move=False), dt_s)
        world.allow_sleep([pl.box for pl in placements], False)
        _report("  the same, stack kept awake (settle window)", _steps_per_s(world, args.seconds, move=True), dt_s)

    with World(scenario, np.random.default_rng(scenario.seed), feeder=False) as world:
        _report("empty cell: robot moving, belt running", _steps_per_s(world, args.seconds, move=True), dt_s)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
