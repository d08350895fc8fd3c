"""Run speed: wall time, simulated time and real-time factor of a whole `hil run`, with a breakdown,
against the physics floor of the same run and a reference figure of the machine.

Runs the scenario exactly as `hil run` does (vision on, recording on unless `--no-record`) and times
the parts by wrapping them: physics (`World.step`, the engine and the per-step conveyor, feeder,
cup and collision updates), rendering (`Camera.render`), vision (imaging chain, detection, pixel to
world), recording (every `Recorder` method, the file sink's close included), the cell's per-sample
hook and arm check, planning (the motion planner's box, return, re-home and tracking legs), start-up
(building the world, the camera rig, the recorder and the planner with its pallet-wide
configuration choice), the calibration at start-up (its own renders count as rendering). Times are
exclusive: a part called inside another counts once, in the inner part. "other" is the rest
(profile evaluation, the backend's loop, the cell's decisions). On a shared machine the wall time
includes waiting for a core; the process CPU time printed beside it does not.

The physics floor is the same scene stepped again for the same simulated time in the same process
without the cell: every call that changed the run's physics (drive targets and force caps, the
vacuum valve, boxes kept awake, steps) is journaled during the run and replayed on a fresh world
built from the same seed, so the same boxes arrive, are carried, stack and sleep as in the run
(the replay's final box positions are compared with the run's and printed). Overhead = wall time
of the run less the floor, as a share of the floor: the figure that compares across machines (also
printed in process CPU time, which a shared machine's load does not move: the run's CPU includes
the recorder's and OpenCV's threads, the replay's is one thread). The
machine reference (a fixed pure-Python loop and a fixed pybullet scene) says how fast the machine
is, so absolute figures from two machines can be put side by side.

    python tools/bench_run.py [SCENARIO] [--boxes N] [--seed N] [--no-record] [--out PATH] [--repeat N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import defaultdict
from contextlib import ExitStack, contextmanager
from pathlib import Path

import numpy as np

import hil.cell
import hil.cell.camera
import hil.runner
from hil.cell.tracking import TrackingCellRun
from hil.config import load_scenario
from hil.planning.pallet import pallet_cells
from hil.planning.plan import MotionPlanner
from hil.planning.tracking import TrackingPlanner
from hil.recording import Recorder
from hil.sim.camera import Camera
from hil.sim.stack import build_pattern
from hil.sim.world import World
from hil.vision.imaging import Imaging

PARTS = ("physics", "rendering", "vision", "recording", "cell hook", "planning", "start-up", "calibration", "other")


class PartClock:
    """Exclusive wall time per part: time spent in a nested part is taken off the enclosing one."""

    def __init__(self):
        self.seconds = defaultdict(float)
        self.calls = defaultdict(int)
        self._open: list[list] = []  # [part, start, time taken by nested parts]

    def wrap(self, part: str, function):
        """`function`, timed as `part`."""

        def timed(*args, **kwargs):
            self._open.append([part, time.perf_counter(), 0.0])
            try:
                return function(*args, **kwargs)
            finally:
                name, start, nested = self._open.pop()
                elapsed = time.perf_counter() - start
                self.seconds[name] += elapsed - nested
                self.calls[name] += 1
                if self._open:
                    self._open[-1][2] += elapsed

        return timed


def _targets():
    """(owner, attribute, part) of every function the benchmark times."""
    recorder_methods = [name for name, value in vars(Recorder).items()
                        if callable(value) and (not name.startswith("_") or name == "__exit__")]
    return [
        (World, "step", "physics"),
        (Camera, "render", "rendering"),
        (Imaging, "apply", "vision"),
        (hil.cell.camera, "detect", "vision"),
        (hil.cell.camera, "box_pose_in_world", "vision"),
        (hil.cell.CellRun, "_on_sample", "cell hook"),
        (hil.cell.camera.CameraTrigger, "_arm_clear", "cell hook"),
        *((MotionPlanner, name, "planning") for name in ("plan_box", "plan_return", "plan_rehome")),
        *((TrackingPlanner, name, "planning") for name in ("plan_tracked", "plan_wait", "lift_off_stack")),
        (World, "__init__", "start-up"),
        (hil.runner, "CameraRig", "start-up"),
        (hil.runner, "open_recorder", "start-up"),
        (hil.cell.CellRun, "_make_planner", "start-up"),
        (TrackingCellRun, "_make_planner", "start-up"),
        (hil.runner, "scenario_calibration", "calibration"),
        *((Recorder, name, "recording") for name in recorder_methods),
    ]


@contextmanager
def timed_parts(clock: PartClock):
    """Wrap every target for the duration of the block, then put the originals back."""
    originals = [(owner, name, getattr(owner, name)) for owner, name, _ in _targets()]
    try:
        for (owner, name, part), (_, _, original) in zip(_targets(), originals):
            setattr(owner, name, clock.wrap(part, original))
        yield clock
    finally:
        for owner, name, original in originals:
            setattr(owner, name, original)


class Journal:
    """Every call that changes a world's physics, in order, per world; and each world's final box positions."""

    def __init__(self):
        self.calls: dict[int, list[tuple]] = defaultdict(list)
        self.steps: dict[int, int] = defaultdict(int)
        self.final_m: dict[int, dict[int, np.ndarray]] = {}

    def _of(self, world: World) -> list[tuple]:
        return self.calls[id(world)]

    def wraps(self):
        """(owner, attribute, wrapper factory) of the journaled calls."""
        journal = self

        def step(original):
            def journaled(world, n=1):
                journal._of(world).append(("step", n))
                journal.steps[id(world)] += n
                return original(world, n)
            return journaled

        def allow_sleep(original):
            def journaled(world, boxes, allowed):
                boxes = list(boxes)
                journal._of(world).append(("sleep", [b.number for b in boxes], allowed))
                return original(world, boxes, allowed)
            return journaled

        def close(original):
            def journaled(world):
                journal.final_m[id(world)] = {b.number: np.array(world.box_pose(b).position_m) for b in world.boxes}
                return original(world)
            return journaled

        return [(World, "step", step), (World, "allow_sleep", allow_sleep), (World, "close", close)]

    def owned(self, world: World):
        """Journal the drive targets and the valve of `world` (its robot and cup are made with it)."""
        journal = self._of(world)
        robot, cup = world.robot, world.suction
        set_targets, set_valve = robot.set_targets, cup.set_valve

        def targets(q, qd=None, *, forces_n_nm=None):
            journal.append(("targets", np.array(q, dtype=float), None if qd is None else np.array(qd, dtype=float),
                            None if forces_n_nm is None else np.array(forces_n_nm, dtype=float)))
            return set_targets(q, qd, forces_n_nm=forces_n_nm)

        def valve(on):
            journal.append(("valve", bool(on)))
            return set_valve(on)

        robot.set_targets, cup.set_valve = targets, valve

    def run_world(self) -> int:
        """The id of the world that stepped most: the run's (the calibration scene has its own)."""
        return max(self.steps, key=self.steps.__getitem__)


@contextmanager
def journaled(journal: Journal):
    """Journal every world built inside the block."""
    init = World.__init__
    originals = [(owner, name, getattr(owner, name)) for owner, name, _ in journal.wraps()]

    def built(world, *args, **kwargs):
        init(world, *args, **kwargs)
        journal.owned(world)

    try:
        for (owner, name, make), (_, _, original) in zip(journal.wraps(), originals):
            setattr(owner, name, make(original))
        World.__init__ = built  # type: ignore[method-assign]
        yield journal
    finally:
        World.__init__ = init  # type: ignore[method-assign]
        for owner, name, original in originals:
            setattr(owner, name, original)


def physics_floor(scenario, journal: Journal) -> tuple[float, float, float]:
    """Step a fresh world of `scenario` through the run's journal: (wall s, process CPU s, largest final box
    offset m)."""
    key = journal.run_world()
    calls = journal.calls[key]
    world_rng = hil.runner.run_generators(scenario.seed)[0]
    with World(scenario, world_rng) as world:
        by_number = {}
        start, cpu_start = time.perf_counter(), time.process_time()
        for call in calls:
            kind = call[0]
            if kind == "step":
                world.step(call[1])
            elif kind == "targets":
                world.robot.set_targets(call[1], call[2], forces_n_nm=call[3])
            elif kind == "valve":
                world.suction.set_valve(call[1])
            else:
                by_number.update({b.number: b for b in world.boxes})
                world.allow_sleep([by_number[n] for n in call[1]], call[2])
        wall_s, cpu_s = time.perf_counter() - start, time.process_time() - cpu_start
        final = {b.number: np.array(world.box_pose(b).position_m) for b in world.boxes}
    ran = journal.final_m.get(key, {})
    offset = max((float(np.linalg.norm(final[n] - ran[n])) for n in ran if n in final), default=float("nan"))
    if set(ran) != set(final):
        offset = float("inf")
    return wall_s, cpu_s, offset


def python_reference_mops() -> float:
    """Millions of iterations per second of a fixed pure-Python loop (arithmetic, a dict, a list)."""
    n = 1_000_000
    start = time.perf_counter()
    table: dict[int, int] = {}
    items = []
    for i in range(n):
        table[i & 1023] = i * 3 + 1
        if i % 7 == 0:
            items.append(table[i & 1023])
    return n / (time.perf_counter() - start) / 1e6


def pybullet_reference_steps_s(scenario) -> float:
    """Steps per second of a fixed pybullet scene: the scenario's stack built and awake, 500 steps."""
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        placements = build_pattern(world, pallet_cells(scenario), np.random.default_rng(0))
        world.allow_sleep([pl.box for pl in placements], False)
        start = time.perf_counter()
        world.step(500)
        return 500 / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    """Run the scenario (N times) and print wall time, simulated time, real-time factor, size and breakdown."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="default", help="scenario file or bundled name")
    parser.add_argument("--boxes", type=int, help="place only the first N boxes")
    parser.add_argument("--seed", type=int, help="override the scenario seed")
    parser.add_argument("--no-record", action="store_true", help="run without a recording")
    parser.add_argument("--out", type=Path, help="keep the recording here (default: a temporary file)")
    parser.add_argument("--repeat", type=int, default=1,
                        help="run N times and report the median and best (a shared machine's load varies)")
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    updates = {key: value for key, value in (("boxes.count", args.boxes), ("seed", args.seed)) if value is not None}
    scenario = scenario.with_updates(updates) if updates else scenario

    runs = [_timed_run(scenario, record=not args.no_record, out=args.out) for _ in range(max(args.repeat, 1))]
    report, clock, wall_s, cpu_s, size_mb, floor_s, floor_cpu_s, offset_m = sorted(runs, key=lambda run: run[2])[
        len(runs) // 2]
    data = report.to_json()
    cycle = data["cycle_time_s"]
    print(f"scenario {scenario.name}, seed {scenario.seed}: "
          f"{report.boxes_placed}/{report.boxes_requested} boxes placed, "
          f"stack {'valid' if report.stack_valid else 'INVALID'}, {len(report.faults)} fault(s)")
    print(f"cycle time:        mean {_s(cycle['mean'])}, max {_s(cycle['max'])}")
    if len(runs) > 1:
        walls = ", ".join(f"{run[2]:.2f}" for run in runs)
        best = min(run[2] for run in runs)
        print(f"runs:              {len(runs)} (wall {walls} s); best real-time factor {report.sim_time_s / best:.2f}")
        print("the median run:")
    print(f"wall time:         {wall_s:7.2f} s  (process CPU {cpu_s:.2f} s)")
    print(f"simulated time:    {report.sim_time_s:7.2f} s")
    print(f"real-time factor:  {report.sim_time_s / wall_s:7.2f}")
    print(f"recording size:    {'none (--no-record)' if size_mb is None else f'{size_mb:.2f} MB'}")
    for part in PARTS:
        seconds = clock.seconds[part]
        calls = "" if part == "other" else f"  ({clock.calls[part]} calls)"
        print(f"  {part:<12} {seconds:7.2f} s  {100.0 * seconds / wall_s:5.1f} %{calls}")
    print(f"physics floor:     {floor_s:7.2f} s  (the same scene stepped again without the cell; final boxes "
          f"within {offset_m * 1e3:.3g} mm of the run's)")
    print(f"overhead:          {wall_s - floor_s:7.2f} s  = {_share(wall_s, floor_s)} of the floor")
    # On a shared machine the load differs between the run and its replay; CPU time is what each used.
    print(f"  in CPU time:     {cpu_s - floor_cpu_s:7.2f} s  = {100.0 * (cpu_s - floor_cpu_s) / floor_cpu_s:.0f} % of "
          f"the floor's {floor_cpu_s:.2f} s CPU (every thread of the run against the replay's one)")
    physics_s = clock.seconds["physics"]
    print(f"  against the run's physics: {wall_s - physics_s:.2f} s = {_share(wall_s, physics_s)} of the "
          f"{physics_s:.2f} s its own steps took (timed through the same run, so a shared machine's load moves it "
          "least)")
    if len(runs) > 1:
        print(f"  across the {len(runs)} runs: {_spread(_share_pc(r[2], r[5]) for r in runs)} % of the floor, "
              f"{_spread(_share_pc(r[2], r[1].seconds['physics']) for r in runs)} % of the run's physics")
    print(f"machine reference: python {python_reference_mops():.2f} M loop iterations/s, "
          f"pybullet {pybullet_reference_steps_s(scenario):.0f} steps/s (the {scenario.name} stack awake)")
    return 0


def _timed_run(scenario, *, record: bool, out: Path | None):
    """One run with its parts timed, then its physics floor: (report, clock, wall s, process CPU s,
    recording MB or None, floor s, floor CPU s, the replay's largest final box offset m)."""
    with tempfile.TemporaryDirectory() as tmp, ExitStack() as stack:
        path = None if not record else (out or Path(tmp) / "bench_run.rrd")
        journal = stack.enter_context(journaled(Journal()))
        clock = stack.enter_context(timed_parts(PartClock()))
        start, cpu_start = time.perf_counter(), time.process_time()
        report = hil.runner.execute_run(scenario, record=path)
        wall_s, cpu_s = time.perf_counter() - start, time.process_time() - cpu_start
        size_mb = None if path is None else path.stat().st_size / 1e6
    clock.seconds["other"] = wall_s - sum(clock.seconds[p] for p in PARTS if p != "other")
    floor_s, floor_cpu_s, offset_m = physics_floor(scenario, journal)
    return report, clock, wall_s, cpu_s, size_mb, floor_s, floor_cpu_s, offset_m


def _share_pc(total_s: float, base_s: float) -> float:
    """How much `total_s` exceeds `base_s`, in % of `base_s`."""
    return 100.0 * (total_s - base_s) / base_s


def _share(total_s: float, base_s: float) -> str:
    return f"{_share_pc(total_s, base_s):.0f} %"


def _spread(values) -> str:
    values = sorted(values)
    return f"{values[0]:.0f}–{values[-1]:.0f}"


def _s(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f} s"


if __name__ == "__main__":
    raise SystemExit(main())
