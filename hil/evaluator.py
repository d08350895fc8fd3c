"""The evaluator: the only code that reads the plant's ground truth to score a run.

It scores what the cell did, never telling the cell: the vision error of each sighting (estimate
minus the true centre of the box nearest it), which box went into which pallet cell, and after
the settle window the stack verdict (`hil stack`'s metrics), with a fault per box out of tolerance.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from hil.planning.pallet import Cell
from hil.recording import NullRecorder, Recorder
from hil.report import Fault, RunReport
from hil.sim.boxes import Box
from hil.sim.stack import BoxMetrics, Placement, measure_stack
from hil.sim.world import World
from hil.units import rad_to_deg


class Evaluator:
    """Scores one run on `world` (the simulator, or the PLC's twin) into `report`."""

    def __init__(self, world: World, report: RunReport, recorder: Recorder | NullRecorder):
        self._world, self.report, self._recorder = world, report, recorder
        self.placements: list[Placement] = []
        self._seal_watched = self._awaiting_seal = False  # the pick error is measured at the seal
        self._last_held: Box | None = None  # the box the cup held last since the grasp: it lands when let go
        self._since_grasp = False  # between a grasp and its release

    @property
    def placed_numbers(self) -> set[int]:
        """Numbers of the boxes that landed on the pallet."""
        return {placement.box.number for placement in self.placements}

    def sighted(self, t_s: float, feed: int, xyz_m: tuple[float, float, float], belt_count: int | None = None) -> None:
        """Vision's estimate for the box with feed number `feed`: its error against the nearest box on the belt.
        A box riding the belt, imaged at the encoder count `belt_count`, is compared where it was then: on a
        twin the frame is taken at the trigger's edge, a little before the cell hears of it."""
        x_m, y_m, z_m = xyz_m
        conveyor = self._world.conveyor
        travel_m = 0.0 if belt_count is None else (
            (conveyor.belt_count() - belt_count) / conveyor.geometry.encoder_counts_per_m)
        states = [s for s in self._world.box_states() if not s.held]
        # The belt runs in -X: the box is `travel_m` further down it now.
        nearest = min(states, key=lambda s: math.hypot(s.pose.position_m[0] - (x_m - travel_m),
                                                       s.pose.position_m[1] - y_m))
        true_xy = float(nearest.pose.position_m[0]) + travel_m, float(nearest.pose.position_m[1])
        self.report.vision_errors_m.append((x_m - true_xy[0], y_m - true_xy[1]))
        self._recorder.vision_estimate(t_s, [[x_m, y_m, z_m]], [[*true_xy, z_m]], labels=[f"box {feed}"])

    def grasping(self) -> None:
        """The grasp starts: at the physics step the cup seals, the horizontal distance of the cup centre from the
        centre of the box it took (the pick error; on a PLC the twin replays the plant behind the cell's calls,
        so the seal, not the call, is the instant to measure)."""
        if not self._seal_watched:
            self._seal_watched = True
            self._world.add_step_hook(self._on_step)
        self._awaiting_seal, self._last_held, self._since_grasp = True, None, True

    def _on_step(self) -> None:
        if not self._since_grasp:
            return
        held = self._world.suction.held_box
        if held is None:
            return
        self._last_held = held
        if not self._awaiting_seal:
            return
        self._awaiting_seal = False
        cup = np.asarray(self._world.robot.cup_pose().position_m)
        box = np.asarray(self._world.box_pose(held).position_m)
        self.report.pick_errors_m.append(math.hypot(*(box[:2] - cup[:2])))

    def released(self, cell: Cell) -> None:
        """The cup lets go over `cell`: the box it holds (if any) is the one that lands there. On a PLC the twin may
        have let go already (the PLC runs the release on from the descent, the twin replays it when it can): the
        box it held last since the grasp, then."""
        held = (self._world.suction.held_box or self._last_held) if self._since_grasp else None
        if held is not None:
            self.placements.append(Placement(box=held, cell=cell))
        self._last_held, self._since_grasp = None, False
        self.report.boxes_placed = len(self.placements)

    def judge(self, settle_s: float, settle: Callable[[float], None]) -> None:
        """Let the stack settle (`settle(settle_s)`: the run's own loop lets that time pass) and judge it."""
        report = self.report
        if not self.placements:
            report.stack_valid = False
            return
        stack = measure_stack(self._world, self.placements, settle_s=settle_s, settle=settle, until_still=True)
        report.stack_valid = stack.stable
        report.placement_errors_m = [b.position_error_norm_m for b in stack.boxes]
        report.max_tilt_deg = float(rad_to_deg(stack.max_tilt_rad))
        for metrics in stack.boxes:
            if not metrics.within_tolerance:
                fault = Fault(time_s=self._world.time_s, box=metrics.placement.cell.index,
                              kind="stack_out_of_tolerance", detail=_describe(metrics))
                report.faults.append(fault)
                self._recorder.fault(fault.time_s, fault.kind, fault.detail, box=fault.box)


def _describe(metrics: BoxMetrics) -> str:
    error_mm = np.asarray(metrics.position_error_m) * 1000.0
    return (f"cell {metrics.placement.cell.index}: error ({error_mm[0]:.2f}, {error_mm[1]:.2f}, {error_mm[2]:.2f}) mm, "
            f"yaw {rad_to_deg(metrics.yaw_error_rad):.2f} deg, tilt {rad_to_deg(metrics.tilt_rad):.2f} deg, "
            f"drift {metrics.drift_m * 1000:.3f} mm")
