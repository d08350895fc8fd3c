"""Run a scenario through the whole cell: conveyor, photo-eye, camera and vision, planner, backend,
suction and the physics verdict, all recorded.

Per box: the photo-eye reports a box at the end stop; once it has been on for the debounce time and
the arm is clear of the camera's view, one frame is taken and the box nearest the pick point gives
the pick pose through the calibration. The box's phases run up to `lift_place`; the next box is
imaged while the arm is over the pallet (out of the camera's view), so the `return` goes straight
above it. When no next box is ready by then, the arm returns home and waits there.

The cell watches only its own signals (photo-eye, camera, vacuum switch, backend results). The
physics world's ground truth is used for evaluation only: the vision error, which box went where
and the stack verdict.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hil.backend.base import Backend, BackendError, PhaseResult, TrackingSample
from hil.config import Scenario
from hil.errors import HilError, PlanningError, UnreachableError
from hil.kinematics import load_geometry
from hil.planning.grasp import PickPose
from hil.planning.plan import MotionPlanner
from hil.planning.poses import nominal_pick_xy_m
from hil.planning.profiles import AxisState, PhaseProfile
from hil.recording import NullRecorder, Recorder
from hil.report import Fault, RunReport
from hil.sim.stack import Placement, measure_stack
from hil.sim.world import World
from hil.units import mm_to_m, rad_to_deg
from hil.vision.calibration import Calibration, box_pose_in_world
from hil.vision.detect import Blob, detect
from hil.vision.rig import CameraRig

# The photo-eye must see the box this long before the frame is taken: the box has come to rest
# against the end stop (a real cell uses the same debounce).
PHOTO_EYE_DEBOUNCE_S = 0.25
# A detected box farther than this from the nominal pick point is not the box at the end stop.
PICK_GATE_M = 0.025
# How long the arm waits at home for a box before the run ends with a missing-box fault.
BOX_TIMEOUT_S = 20.0
# The arm counts as clear of the camera when every sampled point of it projects at least this far
# outside the image (the links are 50 mm wide, ~30 px at the arm's height).
ARM_CLEAR_MARGIN_PX = 40.0
# Box poses are recorded at this rate (the recorder's scene rate).
SCENE_DT_S = 1.0 / 30.0
# Height of the arm links above the tool point (URDF: the quill drop).
_ARM_ABOVE_TOOL_M = 0.15

ProgressHook = Callable[[int, int, float], None]


class _Abort(HilError):
    """The run cannot go on; the fault has been recorded and the arm stopped."""


@dataclass(frozen=True)
class Sighting:
    """One camera trigger's answer: the pick pose of the box at the end stop, and how far off it was."""

    pick: PickPose
    error_xy_m: tuple[float, float]
    time_s: float


class PhotoEye:
    """Debounced photo-eye: `ready` once the beam has been blocked for the debounce time."""

    def __init__(self, world: World, debounce_s: float = PHOTO_EYE_DEBOUNCE_S):
        self._world, self._debounce_s = world, debounce_s
        self._on_since_s: float | None = None

    def update(self) -> None:
        """Sample the beam (call every control step)."""
        if self._world.conveyor.box_present():
            if self._on_since_s is None:
                self._on_since_s = self._world.time_s
        else:
            self._on_since_s = None

    @property
    def ready(self) -> bool:
        """A box has been at the end stop for the debounce time."""
        return self._on_since_s is not None and self._world.time_s - self._on_since_s >= self._debounce_s - 1e-9


class CellRun:
    """One run of a scenario on a backend whose plant is `world` (the simulator, or the PLC's twin)."""

    def __init__(
        self,
        scenario: Scenario,
        world: World,
        backend: Backend,
        calibration: Calibration,
        rng: np.random.Generator,
        *,
        recorder: Recorder | NullRecorder,
        blend: bool | None = None,
        on_progress: ProgressHook | None = None,
    ):
        self.scenario, self.world, self.backend, self.calibration = scenario, world, backend, calibration
        self.recorder = recorder
        self._rng = rng
        self._rig = CameraRig(scenario.camera)
        self._geometry = load_geometry(scenario.robot.urdf)
        self._planner = MotionPlanner(scenario, blend=blend)
        self._eye = PhotoEye(world)
        self._on_progress = on_progress or (lambda placed, total, t: None)
        self._next: Sighting | None = None
        self._carrying = False
        self._last_scene_s = -math.inf
        self._phase: PhaseProfile | None = None
        self._sample_times: tuple[list[float], list[float]] = ([], [])
        self._placements: list[Placement] = []
        self._release_times_s: list[float] = []
        self.report = RunReport(
            scenario=scenario.name, seed=scenario.seed, backend=scenario.backend.kind, boxes_requested=scenario.boxes.count
        )

    # ------------------------------------------------------------ the run

    def run(self) -> RunReport:
        """Place every box (or stop at the first fault), then settle and judge the stack."""
        wall_start = time.perf_counter()
        self._record_static_scene()
        try:
            self._place_all()
        except _Abort:
            pass
        finally:
            self.report.wall_time_s = time.perf_counter() - wall_start
        self._judge_stack()
        self.report.sim_time_s = self.world.time_s
        self.report.wall_time_s = time.perf_counter() - wall_start
        return self.report

    def _place_all(self) -> None:
        total = self.scenario.boxes.count
        state = self._planner.home_state()
        self._next = self._wait_for_box(box=1)
        for box in range(1, total + 1):
            pick, self._next = self._next, None
            plan = self._plan(lambda: self._planner.plan_box(box, state, pick.pick), box)
            for phase in plan.phases[:-1]:
                self._run_phase(phase)
            self._on_progress(box, total, self.world.time_s)
            state = self._return(box, plan.phases[-2].end, last=box == total)

    def _return(self, box: int, start: AxisState, *, last: bool) -> AxisState:
        """The return from the place: above the next box when it is already imaged, else home."""
        if not last and self._next is None:
            self._try_sighting(box + 1)
        target = None if last or self._next is None else self._next.pick
        phase = self._plan(lambda: self._planner.plan_return(box, start, target), box)
        self._run_phase(phase)
        if not last and self._next is None:
            self._next = self._wait_for_box(box=box + 1)
        return phase.end

    def _plan(self, make, box: int):
        try:
            return make()
        except (PlanningError, UnreachableError) as exc:
            self._abort(box, "planning_error", str(exc))

    # ------------------------------------------------------------ phases and their signals

    def _run_phase(self, phase: PhaseProfile) -> PhaseResult:
        self._phase = phase
        cell = self._planner.cells[phase.box - 1]
        self.recorder.phase(self.world.time_s, phase.name, box=phase.box, detail=f"cell {cell.index}")
        if phase.name == "grasp":
            self.backend.set_vacuum(True)
        elif phase.name == "release":
            self._release(phase.box, cell)
        self._sample_times = ([], [])
        try:
            result = self.backend.execute(phase, on_sample=self._on_sample)
        except BackendError as exc:
            self._abort(phase.box, "backend_lost", str(exc), stop=False)
        finally:
            self._record_joint_series(phase)
        if not result.completed:
            self._abort(phase.box, "motion_fault", f"{phase.name}: {result.fault}")
        if phase.name == "grasp":
            self._check_grasp(phase.box)
        elif phase.name == "release":
            self._carrying = False
        return result

    def _on_sample(self, sample: TrackingSample) -> None:
        """Every control sample: signals, the recording, the vacuum watch and the next camera trigger."""
        self._eye.update()
        t_s = self.world.time_s
        self.report.control_samples += 1
        self._sample_times[0].append(t_s)
        self._sample_times[1].append(sample.t_s)
        switch_made = self.backend.vacuum_switch()
        self.recorder.suction(t_s, valve_open=self.world.suction.valve_on, switch_made=switch_made)
        if t_s - self._last_scene_s >= SCENE_DT_S:
            self._record_boxes(t_s)
        if self._carrying and not switch_made:
            self._carrying = False
            self.backend.stop()
            self._fault(self._phase.box, "vacuum_lost", f"vacuum switch dropped during {self._phase.name}")
        if self._next is None and self._phase.name in ("descend_place", "release", "lift_place"):
            self._try_sighting(self._phase.box + 1)

    def _check_grasp(self, box: int) -> None:
        if not self.backend.vacuum_switch():
            self.backend.set_vacuum(False)
            self._abort(box, "no_seal", "vacuum switch not made after the grasp dwell")
        self._carrying = True

    def _release(self, box: int, cell) -> None:
        held = self.world.suction.held_box  # ground truth: which body lands in this cell
        self.backend.set_vacuum(False)
        self._carrying = False
        if held is not None:
            self._placements.append(Placement(box=held, cell=cell))
        self._release_times_s.append(self.world.time_s)
        self.report.boxes_placed = len(self._placements)

    # ------------------------------------------------------------ camera

    def _wait_for_box(self, box: int) -> Sighting:
        """Hold still until the next box is imaged (the arm must be clear of the camera)."""
        deadline_s = self.world.time_s + BOX_TIMEOUT_S
        step_s = self.scenario.physics.dt_s
        while self.world.time_s < deadline_s:
            self._eye.update()
            sighting = self._try_sighting(box)
            if sighting is not None:
                return sighting
            self.backend.wait(step_s)
        self._abort(box, "missing_box", f"no box at the end stop within {BOX_TIMEOUT_S:.0f} s")

    def _try_sighting(self, box: int) -> Sighting | None:
        """Image the box at the end stop when it is there and the arm is out of view; None otherwise."""
        if box > self.scenario.boxes.count or not self._eye.ready or not self._arm_clear_of_camera():
            return None
        t_s = self.world.time_s
        image = self._rig.capture(self.world.client, self._rng)
        blobs = [b for b in detect(image, self.scenario.vision) if b.accepted]
        self._record_frame(t_s, image, blobs)
        found = self._pick_blob(blobs)
        if found is None:
            self._abort(box, "vision_no_box", f"photo-eye on but no box within {PICK_GATE_M * 1e3:.0f} mm of the pick point")
        x_m, y_m, yaw_rad = found
        true_xy = self._true_xy_near(x_m, y_m)
        error = (x_m - true_xy[0], y_m - true_xy[1])
        self.report.vision_errors_m.append(error)
        self.recorder.vision_estimate(t_s, [[x_m, y_m, self._box_top_z_m()]], [[*true_xy, self._box_top_z_m()]],
                                      labels=[f"box {box}"])
        self._next = Sighting(PickPose(x_m, y_m, yaw_rad), error, t_s)
        return self._next

    def _pick_blob(self, blobs: list[Blob]) -> tuple[float, float, float] | None:
        pick_x, pick_y = nominal_pick_xy_m(self.scenario)
        size = self.scenario.boxes.size_mm[:2]
        poses = [box_pose_in_world(self.calibration, b, size_xy_mm=size) for b in blobs]
        near = [p for p in poses if math.hypot(p[0] - pick_x, p[1] - pick_y) <= PICK_GATE_M]
        return min(near, key=lambda p: math.hypot(p[0] - pick_x, p[1] - pick_y), default=None)

    def _true_xy_near(self, x_m: float, y_m: float) -> tuple[float, float]:
        states = [s for s in self.world.box_states() if not s.held]
        nearest = min(states, key=lambda s: math.hypot(s.pose.position_m[0] - x_m, s.pose.position_m[1] - y_m))
        return float(nearest.pose.position_m[0]), float(nearest.pose.position_m[1])

    def _box_top_z_m(self) -> float:
        return float(mm_to_m(self.scenario.conveyor.top_z_mm + self.scenario.boxes.size_mm[2]))

    def _arm_clear_of_camera(self) -> bool:
        """True when no sampled point of the arm (links and quill) projects into the image (with a margin)."""
        points = arm_points_m(self._geometry, self.backend.joint_state().q)
        uv = self._rig.camera.project(points)
        w, h, m = self.scenario.camera.width_px, self.scenario.camera.height_px, ARM_CLEAR_MARGIN_PX
        inside = (uv[:, 0] > -m) & (uv[:, 0] < w + m) & (uv[:, 1] > -m) & (uv[:, 1] < h + m)
        return not bool(inside.any())

    # ------------------------------------------------------------ faults, verdict

    def _fault(self, box: int | None, kind: str, detail: str) -> None:
        fault = Fault(time_s=self.world.time_s, box=box, kind=kind, detail=detail)
        self.report.faults.append(fault)
        self.recorder.fault(fault.time_s, kind, detail, box=box)

    def _abort(self, box: int | None, kind: str, detail: str, *, stop: bool = True):
        self._fault(box, kind, detail)
        if stop:
            self.backend.stop()
        raise _Abort(detail)

    def _judge_stack(self) -> None:
        report = self.report
        if report.faults and any(f.kind == "vacuum_lost" for f in report.faults):
            pass  # a dropped box lies where it fell; the stack is still judged for what was placed
        self._cycle_times()
        if not self._placements:
            report.stack_valid = False
            return
        stack = measure_stack(self.world, self._placements, settle_s=self.scenario.stack.settle_s)
        self._record_boxes(self.world.time_s)
        report.stack_valid = stack.stable
        report.placement_errors_m = [b.position_error_norm_m for b in stack.boxes]
        report.max_tilt_deg = float(rad_to_deg(stack.max_tilt_rad))
        for metrics in stack.boxes:
            if not metrics.within_tolerance:
                self._fault(metrics.placement.cell.index, "stack_out_of_tolerance", _describe_metrics(metrics))

    def _cycle_times(self) -> None:
        times = np.asarray(self._release_times_s)
        self.report.cycle_times_s = [float(v) for v in np.diff(times)]

    # ------------------------------------------------------------ recording

    def _record_static_scene(self) -> None:
        pallet = self.scenario.pallet
        top_z_m = float(mm_to_m(pallet.top_z_mm))
        self.recorder.static_boxes(
            "pallet",
            centres_m=[[float(mm_to_m(pallet.centre_x_mm)), float(mm_to_m(pallet.centre_y_mm)), top_z_m / 2.0]],
            sizes_m=[[float(mm_to_m(pallet.size_mm[0])), float(mm_to_m(pallet.size_mm[1])), top_z_m]],
            colours=[(150, 110, 70)],
        )
        conveyor = self.world.conveyor
        length_m, width_m = float(mm_to_m(self.scenario.conveyor.length_mm)), float(mm_to_m(self.scenario.conveyor.width_mm))
        self.recorder.static_boxes(
            "conveyor",
            centres_m=[[conveyor.end_x_m + length_m / 2.0, conveyor.pick_xy_m[1], conveyor.top_z_m / 2.0]],
            sizes_m=[[length_m, width_m, conveyor.top_z_m]],
            colours=[(60, 60, 65)],
        )
        camera = self._rig.camera
        self.recorder.camera_model(camera.world_from_camera, camera.intrinsics.matrix(),
                                   width_px=self.scenario.camera.width_px, height_px=self.scenario.camera.height_px)

    def _record_joint_series(self, phase: PhaseProfile) -> None:
        # Evaluated once per phase, vectorised: per-sample evaluation costs more than the physics.
        times_s, phase_t_s = self._sample_times
        if not times_s:
            return
        q, qd, qdd, jerk = phase.evaluate(np.asarray(phase_t_s))
        for row, t_s in enumerate(times_s):
            self.recorder.joint_state(t_s, q[row], qd[row], qdd[row], jerk[row])

    def _record_boxes(self, t_s: float) -> None:
        states = self.world.box_states()
        self._last_scene_s = t_s
        if not states:
            return
        self.recorder.boxes(
            t_s,
            centres_m=[s.pose.position_m for s in states],
            quaternions_xyzw=[s.pose.orientation_xyzw for s in states],
            sizes_m=[s.box.size_m for s in states],
            colours=[s.box.rgb for s in states],
            labels=[f"box {s.box.number}" for s in states],
        )

    def _record_frame(self, t_s: float, image: np.ndarray, blobs: list[Blob]) -> None:
        self.recorder.camera_frame(
            t_s,
            image,
            centroids_px=[b.centroid_px for b in blobs],
            outlines_px=[blob_corners_px(b) for b in blobs],
            labels=[b.colour or "?" for b in blobs],
        )


def arm_points_m(geometry, q) -> np.ndarray:
    """Points along the arm (links at their height, the quill down to the tool) for a joint state."""
    z, t1, t2, t3 = (float(v) for v in q)
    joints = [(geometry.base_x_m, 0.0)]
    for length, angle in ((geometry.l1_m, t1), (geometry.l2_m, t1 + t2), (geometry.l3_m, t1 + t2 + t3)):
        x, y = joints[-1]
        joints.append((x + length * math.cos(angle), y + length * math.sin(angle)))
    tool_z = z + geometry.tool_z_offset_m
    link_z = tool_z + _ARM_ABOVE_TOOL_M
    s = np.linspace(0.0, 1.0, 12)[:, None]
    segments = [np.array(a) + s * (np.array(b) - np.array(a)) for a, b in zip(joints[:-1], joints[1:])]
    links = np.column_stack([np.vstack(segments), np.full(len(s) * 3, link_z)])
    quill = np.column_stack([np.tile(joints[-1], (len(s), 1)), tool_z + s[:, 0] * _ARM_ABOVE_TOOL_M])
    return np.vstack([links, quill])


def blob_corners_px(blob: Blob) -> np.ndarray:
    """The four corners (4 x 2 px) of a blob's minimum-area rectangle."""
    u, v = blob.centroid_px
    along = 0.5 * blob.length_px * np.array([math.cos(blob.angle_rad), math.sin(blob.angle_rad)])
    across = 0.5 * blob.width_px * np.array([-math.sin(blob.angle_rad), math.cos(blob.angle_rad)])
    centre = np.array([u, v])
    return np.array([centre + along + across, centre - along + across, centre - along - across, centre + along - across])


def _describe_metrics(metrics) -> str:
    error_mm = np.asarray(metrics.position_error_m) * 1000.0
    return (f"cell {metrics.placement.cell.index}: error ({error_mm[0]:.2f}, {error_mm[1]:.2f}, {error_mm[2]:.2f}) mm, "
            f"yaw {rad_to_deg(metrics.yaw_error_rad):.2f} deg, tilt {rad_to_deg(metrics.tilt_rad):.2f} deg, "
            f"drift {metrics.drift_m * 1000:.3f} mm")
