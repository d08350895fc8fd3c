"""The rerun recording of a run (the only owner of rerun).

A `Recorder` streams one `.rrd` file on the simulated-time timeline `sim_time`. High-rate data
(joint states, the robot and the boxes in the scene, suction, PLC traffic) is buffered and sent as
columns every `flush_every_s` of simulated time; camera frames and events go out at once. The file
sink is attached before the first row, and the footer is written on `close()`, which the context
manager always runs: an exception, Ctrl-C or SIGTERM (turned into `Terminated`) still leaves a
complete file.

Entity paths (units and frames in the names; `world` is the robot frame, metres):

    world/scara/**                  robot from the URDF (solid, in its URDF colours), animated by
                                    world/scara/joints/{z,j1,j2,j3} at the scene rate
    world/boxes                     every box, one batched Boxes3D per scene instant; labelled as given
    world/pallet, world/conveyor    static geometry (`static_boxes`)
    world/camera                    world_from_camera; world/camera/image holds the pinhole,
                                    the JPEG frame, and detections (centroids_px, outlines_px)
    world/vision/{estimated,true}   box positions from vision and from the physics, until cleared
    plots/joint/{axis}/{quantity}   position/velocity/acceleration/jerk; z in mm, j1..j3 in deg
    plots/suction/{valve,switch}    1 = valve open / vacuum switch made; one value per change, drawn as steps
    plots/vision/error_{x,y}_mm     estimate minus truth per detected box
    plots/plc/latency_ms/{kind}     Modbus request latency by request kind
    plots/plc/pulses/{axis}/{commanded,reported}
    events                          phases (INFO), faults (WARN), the verdict (last entry)
    plant/events                    what the physics did, which the cell does not see (ground truth): seals,
                                    releases, broken grips (with the cup's load), spawns, jams, collisions
    report                          the run report as a Markdown document (static: shown at every time)
"""

from __future__ import annotations

import json
import math
import signal
import threading
import uuid
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from hil.config import Scenario
from hil.errors import ConfigError
from hil.kinematics import JOINT_NAMES
from hil.units import m_to_mm, rad_to_deg

TIMELINE = "sim_time"
APPLICATION_ID = "scara_hil"
EVENTS = "events"
PLANT_EVENTS = "plant/events"
# Plant events that show something gone wrong: logged as warnings.
_PLANT_WARNINGS = frozenset({"grip_broken", "vacuum_leak", "collision", "belt_jammed", "box_missing", "box_rejected"})
REPORT = "report"
BOXES = "world/boxes"
VISION_ESTIMATED = "world/vision/estimated"
VISION_TRUE = "world/vision/true"
TRACKING_PATH = "world/tracking/rendezvous"
CAMERA = "world/camera"
CAMERA_IMAGE = "world/camera/image"
ROBOT = "world/scara"
QUANTITIES = ("position", "velocity", "acceleration", "jerk")
_LINEAR_UNITS = ("mm", "mm_s", "mm_s2", "mm_s3")
_ANGULAR_UNITS = ("deg", "deg_s", "deg_s2", "deg_s3")
_AXIS_COLOURS = {"z": (120, 120, 130), "j1": (31, 119, 180), "j2": (255, 127, 14), "j3": (44, 160, 44)}
# Accepted detections in the colour `hil.vision.detect.draw_blobs` gives them (docs/camera.png).
_DETECTION = (0, 230, 0)
_TRUTH = (0, 200, 255)
_RENDEZVOUS = (255, 140, 0)
_VALVE_COLOUR, _SWITCH_COLOUR = (214, 39, 40), (31, 119, 180)
_COMMANDED_COLOUR, _REPORTED_COLOUR = (255, 127, 14), (31, 119, 180)
# Where the 3D view looks from and at by default (world frame, m).
SCENE_EYE_M = (0.86, -0.61, 0.60)
SCENE_TARGET_M = (0.42, 0.02, 0.12)
# Frames of the URDF get this prefix so they cannot clash with another model's "base_link".
_FRAME_PREFIX = "scara/"


def joint_series_path(axis: str, quantity: str) -> str:
    """Entity path of one axis' series, e.g. `plots/joint/j1/position_deg`, `plots/joint/z/jerk_mm_s3`."""
    units = _LINEAR_UNITS if axis == "z" else _ANGULAR_UNITS
    return f"plots/joint/{axis}/{quantity}_{units[QUANTITIES.index(quantity)]}"


def default_recording_path(scenario_name: str, *, now: datetime | None = None, directory: Path = Path("runs")) -> Path:
    """A new file under `directory` named by local time and scenario: `runs/20260513-101500_default.rrd`."""
    stamp = (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
    path = directory / f"{stamp}_{scenario_name}.rrd"
    counter = 2
    while path.exists():
        path = directory / f"{stamp}_{scenario_name}_{counter}.rrd"
        counter += 1
    return path


# ---------------------------------------------------------------- signals


class Terminated(SystemExit):
    """SIGTERM as an exception, so `finally` blocks and the recording's footer run (exit code 143)."""


@contextmanager
def sigterm_raises() -> Iterator[None]:
    """While active, SIGTERM raises `Terminated` instead of killing the process.

    Only in the main thread, and only when nobody else handles SIGTERM already.
    """
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) != signal.SIG_DFL:
        yield
        return

    def _raise(signum, _frame):
        raise Terminated(128 + signum)

    signal.signal(signal.SIGTERM, _raise)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


@contextmanager
def _signals_deferred() -> Iterator[None]:
    # A second Ctrl-C while the footer is written would tear the file; hold it until the file is
    # closed, then deliver it.
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {
        sig: signal.signal(sig, lambda signum, _frame: caught.append(signum)) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)
        if caught:
            signal.raise_signal(caught[0])


# ---------------------------------------------------------------- buffers


@dataclass
class _Series:
    """Samples of one scalar entity waiting to be sent as columns."""

    times_s: list[float] = field(default_factory=list)
    values: list[float] = field(default_factory=list)

    def add(self, t_s: float, value: float) -> None:
        self.times_s.append(t_s)
        self.values.append(value)


@dataclass
class _Step:
    """A two-state signal stored only where it changes: one value per change, at the change's time.

    Never the old value one step before the new one: the viewer averages samples that share a
    pixel, and such a pair reads 0.5 when zoomed out. The series is drawn as a step line.
    """

    series: _Series = field(default_factory=_Series)
    value: float | None = None

    def changes(self, times_s: Sequence[float], values: Sequence[float]) -> None:
        """Samples in time order; only the first one and those that differ from the one before are stored."""
        if not len(times_s):
            return
        steps = np.asarray(values, dtype=np.float64)
        previous = np.concatenate(([np.nan if self.value is None else self.value], steps[:-1]))
        for i in np.flatnonzero(steps != previous):  # NaN differs from everything: the first sample
            self.series.add(float(times_s[int(i)]), float(steps[i]))
        self.value = float(steps[-1])


def _bucket(t_s: float, dt_s: float) -> int:
    # The small bias keeps a sample exactly on a grid line in that grid cell despite float error.
    return math.floor(t_s / dt_s + 1e-9)


def _time_column(times_s) -> rr.TimeColumn:
    return rr.TimeColumn(TIMELINE, duration=np.asarray(times_s, dtype=np.float64))


# ---------------------------------------------------------------- the recorder


class Recorder:
    """Writes a run to an `.rrd` file; use as a context manager so the file is always completed.

    Times are simulated seconds; positions in metres (world = robot frame), angles in radians.
    The robot (`robot`) and the boxes (`boxes`) are drawn at most once per `scene_dt_s`, the last
    call of a run always; every joint sample (`joint_states`) is plotted.
    """

    def __init__(self, path: Path, scenario: Scenario, *, seed: int, backend: str = "sim",
                 scene_dt_s: float = 1.0 / 30.0, flush_every_s: float = 5.0) -> None:
        self.path = Path(path)
        self._scene_dt_s = scene_dt_s
        self._flush_every_s = flush_every_s
        self._jpeg_quality = scenario.camera.jpeg_quality
        self._tree = rr.urdf.UrdfTree.from_file_path(
            scenario.robot.urdf, "world", frame_prefix=_FRAME_PREFIX, static_transform_entity_path=f"{ROBOT}/tf_static"
        )
        self._joints = [self._tree.get_joint_by_name(name) for name in JOINT_NAMES]
        self._stream = _open_stream(self.path)
        self._closed = False
        self._exits = ExitStack()
        self._last_t_s = 0.0
        self._flushed_t_s = 0.0
        # (times, samples x quantity x axis) per call, appended as one pair so that a signal arriving
        # mid-call cannot leave times and rows of different lengths for the final flush.
        self._joint_batches: list[tuple[np.ndarray, np.ndarray]] = []
        self._scene = _SceneBuffer(self._stream, self._joints, scene_dt_s, self._at)
        self._vision_shown = False
        self._series: dict[str, _Series] = {}
        self._steps: dict[str, _Step] = {}
        self._styled: set[str] = set()
        self._log_header(scenario, seed=seed, backend=backend)
        self._valve = self._step("plots/suction/valve", "vacuum valve (1 = open)", _VALVE_COLOUR)
        self._switch = self._step("plots/suction/switch", "vacuum switch (1 = made)", _SWITCH_COLOUR)

    # -- lifetime

    def __enter__(self) -> Recorder:
        self._exits.enter_context(sigterm_raises())
        return self

    def __exit__(self, exc_type, exc, _tb) -> Literal[False]:
        try:
            if exc_type is not None and not self._closed:
                self._event(self._last_t_s, _abort_text(exc_type, exc), rr.TextLogLevel.ERROR)
            self.close()
        finally:
            self._exits.close()
        return False

    def close(self) -> None:
        """Send everything buffered and write the footer; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        with _signals_deferred():
            self._flush(final=True)
            self._stream.disconnect()

    # -- static content

    def static_boxes(
        self,
        name: str,
        *,
        centres_m,
        sizes_m,
        colours,
        labels: Sequence[str] | None = None,
        quaternions_xyzw=None,
    ) -> None:
        """Fixed geometry such as the pallet and the conveyor, drawn as boxes at `world/<name>`."""
        self._stream.log(
            f"world/{name}",
            rr.Boxes3D(
                centers=centres_m,
                half_sizes=np.asarray(sizes_m, dtype=np.float64) / 2.0,
                quaternions=quaternions_xyzw,
                colors=colours,
                labels=labels,
                fill_mode="solid",
            ),
            static=True,
        )

    def camera_model(self, world_from_camera, image_from_camera, *, width_px: int, height_px: int) -> None:
        """Place the camera: its 4x4 pose (optical frame x right, y down, z forward, as OpenCV) and 3x3 K."""
        pose = np.asarray(world_from_camera, dtype=np.float64)
        self._stream.log(CAMERA, rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]), static=True)
        pinhole = rr.Pinhole(
            image_from_camera=np.asarray(image_from_camera, dtype=np.float64),
            width=width_px,
            height=height_px,
            image_plane_distance=0.15,
        )
        self._stream.log(CAMERA_IMAGE, pinhole, static=True)

    # -- high-rate, buffered

    def joint_state(self, t_s: float, position, velocity, acceleration, jerk) -> None:
        """One sample of the four axes (z, j1, j2, j3): z in m, m/s, ...; revolute joints in rad, rad/s, ..."""
        self.joint_states([t_s], *(np.reshape(v, (1, 4)) for v in (position, velocity, acceleration, jerk)))

    def joint_states(self, times_s, positions, velocities, accelerations, jerks) -> None:
        """Samples of the four axes at once: times (N), and N x 4 arrays in the units of `joint_state`.

        Plotted only; the robot in the scene is drawn by `robot`."""
        times = np.asarray(times_s, dtype=np.float64)
        if not len(times):
            return
        rows = np.stack([positions, velocities, accelerations, jerks], axis=1).astype(np.float64)
        self._joint_batches.append((times, rows))
        self._advance(float(times[-1]))

    def robot(self, t_s: float, position) -> None:
        """The robot's pose in the scene from its four joint positions (z m, j1..j3 rad)."""
        self._scene.robot(t_s, position)
        self._advance(t_s)

    def boxes(self, t_s: float, *, centres_m, quaternions_xyzw, sizes_m, colours, labels: Sequence[str]) -> None:
        """Every box's pose (N x 3 centres, N x 4 quaternions, N may be 0) with its size, colour (0-255) and
        label (an empty label draws none)."""
        self._scene.boxes(t_s, centres_m=centres_m, quaternions_xyzw=quaternions_xyzw, sizes_m=sizes_m,
                          colours=colours, labels=labels)
        self._advance(t_s)

    def suction(self, t_s: float, *, valve_open: bool, switch_made: bool) -> None:
        """Vacuum valve output and vacuum switch input; call every step, only the changes are stored."""
        self.suction_series([t_s], valve_open=[valve_open], switch_made=[switch_made])

    def suction_series(self, times_s: Sequence[float], *, valve_open: Sequence[bool],
                       switch_made: Sequence[bool]) -> None:
        """`suction` for a batch of samples in time order (a phase's, say)."""
        if not len(times_s):
            return
        self._valve.changes(times_s, valve_open)
        self._switch.changes(times_s, switch_made)
        self._advance(float(times_s[-1]))

    def modbus_request(self, t_s: float, kind: str, latency_s: float) -> None:
        """One Modbus request (e.g. `read_holding_registers`) and its round-trip time."""
        self._scalar(f"plots/plc/latency_ms/{kind}", f"{kind} (ms)").add(t_s, latency_s * 1000.0)
        self._advance(t_s)

    def pulses(self, t_s: float, commanded, reported) -> None:
        """Commanded and PLC-reported pulse counts of the four axes (z, j1, j2, j3)."""
        for axis, cmd, rep in zip(JOINT_NAMES, commanded, reported, strict=True):
            commanded_series = self._scalar(f"plots/plc/pulses/{axis}/commanded", f"{axis} commanded (pulses)",
                                            _COMMANDED_COLOUR)
            reported_series = self._scalar(f"plots/plc/pulses/{axis}/reported", f"{axis} reported (pulses)",
                                           _REPORTED_COLOUR)
            commanded_series.add(t_s, float(cmd))
            reported_series.add(t_s, float(rep))
        self._advance(t_s)

    # -- camera and vision, sent at once

    def camera_frame(
        self,
        t_s: float,
        image,
        *,
        centroids_px=(),
        outlines_px=(),
        labels: Sequence[str] | None = None,
    ) -> None:
        """The frame at a trigger (JPEG bytes, or an RGB/grey uint8 array) with the detections in pixels.

        `centroids_px` is N x 2 (u, v); `outlines_px` N polygons of K x 2 corners (e.g. the rotated
        rectangle of each blob), drawn closed. Both replace the previous frame's detections.
        """
        self._at(t_s)
        self._stream.log(CAMERA_IMAGE, _encoded(image, self._jpeg_quality))
        centroids = np.asarray(centroids_px, dtype=np.float64).reshape(-1, 2)
        self._stream.log(f"{CAMERA_IMAGE}/centroids_px",
                         rr.Points2D(centroids, labels=labels, radii=3.0, colors=_DETECTION))
        polygons = [np.asarray(outline, dtype=np.float64).reshape(-1, 2) for outline in outlines_px]
        closed = [np.vstack((corners, corners[:1])) for corners in polygons]
        self._stream.log(f"{CAMERA_IMAGE}/outlines_px", rr.LineStrips2D(closed, colors=_DETECTION, radii=1.0))

    def vision_estimate(self, t_s: float, estimated_m, true_m, *, labels: Sequence[str] | None = None) -> None:
        """Box positions from vision and from the physics (N x 3 each, same order); errors are plotted in mm.

        `labels` name the points when selected in the viewer; they are not drawn, so as not to hide the box.
        They stay until `clear_vision`.
        """
        estimated = np.asarray(estimated_m, dtype=np.float64).reshape(-1, 3)
        truth = np.asarray(true_m, dtype=np.float64).reshape(-1, 3)
        self._at(t_s)
        self._stream.log(
            VISION_ESTIMATED,
            rr.Points3D(estimated, labels=labels, show_labels=False, radii=0.002, colors=_DETECTION),
        )
        self._stream.log(VISION_TRUE, rr.Points3D(truth, radii=0.002, colors=_TRUTH))
        self._vision_shown = True
        error_mm = m_to_mm(estimated - truth)
        for x_mm, y_mm in error_mm[:, :2]:
            self._scalar("plots/vision/error_x_mm", "x error (mm)").add(t_s, float(x_mm))
            self._scalar("plots/vision/error_y_mm", "y error (mm)").add(t_s, float(y_mm))

    def rendezvous(self, t_s: float, path_m, *, label: str) -> None:
        """A tracked box's predicted path (N x 3) from its meeting with the arm to the end of the lift off the belt."""
        self._at(t_s)
        self._stream.log(TRACKING_PATH, rr.LineStrips3D([path_m], labels=[label], radii=0.002, colors=_RENDEZVOUS))

    def clear_vision(self, t_s: float) -> None:
        """The imaged box has left the belt: its vision points are taken out of the scene (a no-op when none)."""
        if not self._vision_shown:
            return
        self._vision_shown = False
        self._at(t_s)
        self._stream.log(VISION_ESTIMATED, rr.Clear(recursive=False))
        self._stream.log(VISION_TRUE, rr.Clear(recursive=False))

    # -- events

    def phase(self, t_s: float, name: str, *, box: int | None = None, detail: str = "") -> None:
        """A motion phase starts (`place box 3: cell 3`); the first word is the phase name."""
        self._event(t_s, _event_text(name, box, detail), rr.TextLogLevel.INFO)

    def fault(self, t_s: float, kind: str, detail: str = "", *, box: int | None = None) -> None:
        """A fault, logged as a warning (`fault suction_leak box 4: ...`)."""
        self._event(t_s, _event_text(f"fault {kind}", box, detail), rr.TextLogLevel.WARN)

    def plant_event(self, t_s: float, kind: str, detail: str) -> None:
        """What the physics did (`sealed: box 3 sealed, gap 0.12 mm`); a broken grip, a leak or a jam as a warning."""
        level = rr.TextLogLevel.WARN if kind in _PLANT_WARNINGS else rr.TextLogLevel.INFO
        self._event(t_s, f"{kind}: {detail}", level, PLANT_EVENTS)

    def verdict(self, t_s: float, *, passed: bool, summary: str, report: dict[str, Any] | None = None) -> None:
        """The run's verdict, the last event (`verdict PASS: ...`), and the report as a static document."""
        if report is not None:
            # Static, so that the report view shows it wherever the time cursor is.
            text = f"# Run report\n\n```json\n{json.dumps(report, indent=2)}\n```\n"
            self._stream.log(REPORT, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
        level = rr.TextLogLevel.INFO if passed else rr.TextLogLevel.ERROR
        self._event(t_s, f"verdict {'PASS' if passed else 'FAIL'}: {summary}", level)

    # -- internals

    def _log_header(self, scenario: Scenario, *, seed: int, backend: str) -> None:
        self._stream.send_recording_name(f"{scenario.name} seed {seed} ({backend})")
        self._stream.send_property("run", rr.AnyValues(scenario=scenario.name, seed=seed, backend=backend))
        self._tree.log_urdf_to_recording(self._stream)
        _log_solid_robot(self._stream, self._tree, scenario.robot.urdf)
        # The robot frame is the world frame: hang the URDF root on the `world` entity.
        root = _FRAME_PREFIX + self._tree.root_link().name
        self._stream.log(f"{ROBOT}/mount", rr.Transform3D(parent_frame="tf#/world", child_frame=root), static=True)
        for axis in JOINT_NAMES:
            for quantity in QUANTITIES:
                name = f"{axis} {quantity} ({_unit_label(axis, quantity)})"
                self._style(joint_series_path(axis, quantity), name, _AXIS_COLOURS[axis])

    def _style(self, path: str, name: str, colour=None, *, stepped: bool = False) -> None:
        self._styled.add(path)
        if stepped:
            # A step line, and no averaging of neighbouring samples: a two-state signal reads 0 or 1 at any zoom.
            style = rr.SeriesLines(names=name, colors=colour, interpolation_mode="StepAfter", aggregation_policy="Off")
        else:
            style = rr.SeriesLines(names=name, colors=colour)
        self._stream.log(path, style, static=True)

    def _scalar(self, path: str, name: str, colour=None) -> _Series:
        if path not in self._styled:
            self._style(path, name, colour)
        return self._series.setdefault(path, _Series())

    def _step(self, path: str, name: str, colour=None) -> _Step:
        if path not in self._styled:
            self._style(path, name, colour, stepped=True)
        return self._steps.setdefault(path, _Step())

    def _at(self, t_s: float) -> None:
        self._last_t_s = max(self._last_t_s, t_s)
        self._stream.set_time(TIMELINE, duration=t_s)

    def _event(self, t_s: float, text: str, level, path: str = EVENTS) -> None:
        self._at(t_s)
        self._stream.log(path, rr.TextLog(text, level=level))

    def _advance(self, t_s: float) -> None:
        self._last_t_s = max(self._last_t_s, t_s)
        if t_s - self._flushed_t_s >= self._flush_every_s:
            self._flush(final=False)

    def _flush(self, *, final: bool) -> None:
        self._flushed_t_s = self._last_t_s
        batches, self._joint_batches = self._joint_batches, []
        _send_joints(self._stream, batches)
        self._scene.flush(final=final)
        for path, series in (*self._series.items(), *((p, s.series) for p, s in self._steps.items())):
            if series.times_s:
                times_s, values = series.times_s[:], series.values[:]
                series.times_s.clear()
                series.values.clear()
                self._stream.send_columns(path, indexes=[_time_column(times_s)],
                                          columns=rr.Scalars.columns(scalars=values))



def _open_stream(path: Path) -> rr.RecordingStream:
    """A recording stream on simulated time only, saving to `path` with the layout."""
    stream = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
    # Only simulated time: wall-clock timelines would make two runs of one seed differ.
    stream.set_log_time_enabled(False)
    stream.set_log_tick_enabled(False)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        stream.save(path, default_blueprint=_blueprint())
    except (OSError, RuntimeError) as exc:
        raise ConfigError(f"{path}: cannot write the recording ({exc})") from None
    return stream


def _log_solid_robot(stream: rr.RecordingStream, tree, urdf: Path) -> None:
    # The URDF loader draws primitives with a transparent fill and takes the URDF colours for
    # linear ones (pale); pybullet and docs/scene.png show them solid, as written.
    for link_name, visuals in _urdf_visuals(urdf).items():
        paths = tree.get_visual_geometry_paths(link_name)
        for path, (geometry, rgba) in zip(paths, visuals):
            archetype = rr.Boxes3D if geometry == "box" else rr.Cylinders3D if geometry == "cylinder" else None
            if archetype is not None:
                colour = None if rgba is None else np.round(np.asarray(rgba) * 255.0).astype(np.uint8)
                stream.log(path, archetype.from_fields(colors=colour, fill_mode="solid"), static=True)


def _send_joints(stream: rr.RecordingStream, batches: list[tuple[np.ndarray, np.ndarray]]) -> None:
    """Joint samples (times, samples x quantity x axis per batch) as columns, in human units."""
    if not batches:
        return
    times_s = np.concatenate([times for times, _ in batches])
    rows = np.concatenate([rows for _, rows in batches])
    index = [_time_column(times_s)]
    for a, axis in enumerate(JOINT_NAMES):
        to_human = m_to_mm if axis == "z" else rad_to_deg
        for q, quantity in enumerate(QUANTITIES):
            scalars = rr.Scalars.columns(scalars=to_human(rows[:, q, a]))
            stream.send_columns(joint_series_path(axis, quantity), indexes=index, columns=scalars)


def _abort_text(exc_type, exc) -> str:
    """The last event of a run that ended by an exception."""
    if issubclass(exc_type, Terminated):
        text = "run terminated (SIGTERM)"
    elif issubclass(exc_type, KeyboardInterrupt):
        text = "run interrupted (Ctrl-C)"
    else:
        text = f"run aborted: {exc_type.__name__}: {exc}"
    return text


class _SceneBuffer:
    """The robot and the boxes in the scene, at most once per scene interval, sent as columns on flush."""

    def __init__(self, stream: rr.RecordingStream, joints, dt_s: float, at) -> None:
        self._stream, self._joints, self._dt_s, self._at = stream, joints, dt_s, at
        self._robot_rows: list[tuple[float, np.ndarray]] = []  # (time, joint positions): one append per call
        self._robot_bucket: int | None = None
        self._robot_pending: tuple[float, np.ndarray] | None = None
        self._box_rows: list[tuple[float, np.ndarray, np.ndarray]] = []  # (time, centres, quaternions) per instant
        self._box_bucket: int | None = None
        self._box_pending: tuple | None = None
        self._box_looks: tuple[np.ndarray, np.ndarray, tuple[str, ...]] | None = None

    def robot(self, t_s: float, position) -> None:
        """Keep the robot's pose (z m, j1..j3 rad) if it opens a scene interval, else as the interval's latest."""
        bucket = _bucket(t_s, self._dt_s)
        q = np.array(position, dtype=np.float64).reshape(4)
        if bucket == self._robot_bucket:
            self._robot_pending = (t_s, q)
        else:
            self._robot_bucket, self._robot_pending = bucket, None
            self._robot_rows.append((t_s, q))

    def boxes(self, t_s: float, *, centres_m, quaternions_xyzw, sizes_m, colours, labels: Sequence[str]) -> None:
        """Draw every box if the call opens a scene interval, else keep it as the interval's latest."""
        bucket = _bucket(t_s, self._dt_s)
        if bucket == self._box_bucket:
            # Drawn at most once per scene interval; the latest call is kept for the end of the run.
            self._box_pending = (t_s, centres_m, quaternions_xyzw, sizes_m, colours, labels)
        else:
            self._box_bucket = bucket
            self._box_pending = None
            self._add_boxes(t_s, centres_m, quaternions_xyzw, sizes_m, colours, labels)

    def _add_boxes(self, t_s, centres_m, quaternions_xyzw, sizes_m, colours, labels) -> None:
        centres = np.array(centres_m, dtype=np.float64).reshape(-1, 3)
        if not len(centres) and self._box_looks is None:
            return  # no box yet: nothing to draw or to clear
        quats = np.array(quaternions_xyzw, dtype=np.float64).reshape(-1, 4)
        looks = (np.array(sizes_m, dtype=np.float64).reshape(-1, 3), np.array(colours), tuple(labels))
        if self._box_looks is not None and _same_looks(looks, self._box_looks):
            self._box_rows.append((t_s, centres, quats))
            return
        # Sizes, colours and labels are sent only when the set of boxes changes; poses every time.
        self._box_looks = looks
        sizes, colours, labels = looks
        self._at(t_s)
        self._stream.log(
            BOXES,
            rr.Boxes3D(
                centers=centres, half_sizes=sizes / 2.0, quaternions=quats, colors=colours, labels=labels,
                fill_mode="solid",
            ),
        )

    def flush(self, *, final: bool) -> None:
        """Send the buffered robot poses and box poses (with the pending latest ones at the end of the run)."""
        self._flush_robot(final=final)
        self._flush_boxes(final=final)

    def _flush_robot(self, *, final: bool) -> None:
        if final and self._robot_pending is not None:
            self._robot_rows.append(self._robot_pending)
            self._robot_pending = None
        if not self._robot_rows:
            return
        rows, self._robot_rows = self._robot_rows, []
        self._send_robot([t_s for t_s, _ in rows], np.vstack([q for _, q in rows]))

    def _flush_boxes(self, *, final: bool) -> None:
        if final and self._box_pending is not None:
            self._add_boxes(*self._box_pending)
            self._box_pending = None
        if not self._box_rows:
            return
        boxes, self._box_rows = self._box_rows, []
        columns = rr.Boxes3D.columns(
            centers=np.concatenate([centres for _, centres, _ in boxes]),
            quaternions=np.concatenate([quats for _, _, quats in boxes]),
        ).partition([len(centres) for _, centres, _ in boxes])
        self._stream.send_columns(BOXES, indexes=[_time_column([t_s for t_s, _, _ in boxes])], columns=columns)

    def _send_robot(self, times_s, positions) -> None:
        index = [_time_column(times_s)]
        for a, joint in enumerate(self._joints):
            assert joint is not None  # load_geometry has checked that the URDF has every joint
            columns = joint.compute_transform_columns(positions[:, a].tolist(), clamp=False)
            self._stream.send_columns(f"{ROBOT}/joints/{joint.name}", indexes=index, columns=columns)


class NullRecorder:
    """The recorder for `--no-record`: the same calls, nothing written."""

    path = None

    def __enter__(self) -> NullRecorder:
        return self

    def __exit__(self, exc_type, exc, _tb) -> Literal[False]:
        return False

    def close(self) -> None:
        """Nothing to close."""

    def static_boxes(self, name: str, *, centres_m, sizes_m, colours, labels=None, quaternions_xyzw=None) -> None:
        """Ignored."""

    def camera_model(self, world_from_camera, image_from_camera, *, width_px: int, height_px: int) -> None:
        """Ignored."""

    def joint_state(self, t_s: float, position, velocity, acceleration, jerk) -> None:
        """Ignored."""

    def joint_states(self, times_s, positions, velocities, accelerations, jerks) -> None:
        """Ignored."""

    def suction_series(self, times_s, *, valve_open, switch_made) -> None:
        """Ignored."""

    def robot(self, t_s: float, position) -> None:
        """Ignored."""

    def boxes(self, t_s: float, *, centres_m, quaternions_xyzw, sizes_m, colours, labels) -> None:
        """Ignored."""

    def suction(self, t_s: float, *, valve_open: bool, switch_made: bool) -> None:
        """Ignored."""

    def modbus_request(self, t_s: float, kind: str, latency_s: float) -> None:
        """Ignored."""

    def pulses(self, t_s: float, commanded, reported) -> None:
        """Ignored."""

    def camera_frame(self, t_s: float, image, *, centroids_px=(), outlines_px=(), labels=None) -> None:
        """Ignored."""

    def vision_estimate(self, t_s: float, estimated_m, true_m, *, labels=None) -> None:
        """Ignored."""

    def rendezvous(self, t_s: float, path_m, *, label: str) -> None:
        """Ignored."""

    def clear_vision(self, t_s: float) -> None:
        """Ignored."""

    def phase(self, t_s: float, name: str, *, box: int | None = None, detail: str = "") -> None:
        """Ignored."""

    def fault(self, t_s: float, kind: str, detail: str = "", *, box: int | None = None) -> None:
        """Ignored."""

    def plant_event(self, t_s: float, kind: str, detail: str) -> None:
        """Ignored."""

    def verdict(self, t_s: float, *, passed: bool, summary: str, report: dict[str, Any] | None = None) -> None:
        """Ignored."""


def open_recorder(
    path: Path | None, scenario: Scenario, *, seed: int, backend: str = "sim", **options
) -> Recorder | NullRecorder:
    """A `Recorder` writing `path`, or a `NullRecorder` when `path` is None (`--no-record`)."""
    if path is None:
        return NullRecorder()
    return Recorder(path, scenario, seed=seed, backend=backend, **options)


# ---------------------------------------------------------------- helpers


def _same_looks(a, b) -> bool:
    return a[2] == b[2] and a[0].shape == b[0].shape and np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def _urdf_visuals(urdf: Path) -> dict[str, list[tuple[str, tuple[float, ...] | None]]]:
    """Per link, in file order, each visual's geometry kind (`box`, `cylinder`, ...) and RGBA colour (0-1)."""
    root = ET.parse(urdf).getroot()
    named = {m.get("name"): m.find("color") for m in root.findall("material")}
    visuals: dict[str, list[tuple[str, tuple[float, ...] | None]]] = {}
    for link in root.findall("link"):
        entries = visuals.setdefault(link.attrib["name"], [])  # URDF links are named
        for visual in link.findall("visual"):
            geometry = visual.find("geometry")
            kind = geometry[0].tag if geometry is not None and len(geometry) else ""
            material = visual.find("material")
            colour = None
            if material is not None:
                colour = material.find("color")
                if colour is None:
                    colour = named.get(material.get("name"))
            rgba = None if colour is None else tuple(float(v) for v in colour.get("rgba", "").split())
            entries.append((kind, rgba if rgba and len(rgba) == 4 else None))
    return visuals


def _event_text(name: str, box: int | None, detail: str) -> str:
    text = name if box is None else f"{name} box {box}"
    return f"{text}: {detail}" if detail else text


def _encoded(image, jpeg_quality: int):
    if isinstance(image, bytes | bytearray | memoryview):
        return rr.EncodedImage(contents=bytes(image), media_type="image/jpeg")
    pixels = np.asarray(image, dtype=np.uint8)
    colour_model: Literal["L", "RGB"] = "L" if pixels.ndim == 2 else "RGB"
    return rr.Image(pixels, color_model=colour_model).compress(jpeg_quality=jpeg_quality)


def _blueprint() -> rrb.Blueprint:
    joint_tabs = []
    for title, axes in (("j1-j3 (deg)", JOINT_NAMES[1:]), ("z (mm)", JOINT_NAMES[:1])):
        views = [
            rrb.TimeSeriesView(
                name=f"{quantity} ({_unit_label(axes[0], quantity)})",
                contents=[f"/{joint_series_path(axis, quantity)}" for axis in axes],
            )
            for quantity in QUANTITIES
        ]
        joint_tabs.append(rrb.Vertical(*views, name=title))
    io_tab = rrb.Vertical(
        rrb.TimeSeriesView(name="suction (1 = on)", origin="/plots/suction"),
        rrb.TimeSeriesView(name="vision error (mm)", origin="/plots/vision"),
        name="suction & vision",
    )
    # One plot per axis: z counts in the tens of thousands would flatten j1-j3 in a shared one.
    pulse_views = [
        rrb.TimeSeriesView(name=f"{axis} pulses: commanded vs reported", origin=f"/plots/plc/pulses/{axis}")
        for axis in JOINT_NAMES
    ]
    plc_tab = rrb.Vertical(
        rrb.TimeSeriesView(name="Modbus latency (ms)", origin="/plots/plc/latency_ms"), *pulse_views, name="PLC"
    )
    scene = rrb.Spatial3DView(
        name="cell (world frame, m)",
        origin="/world",
        contents=["+ /world/**", f"- /{ROBOT}/collision_geometries/**"],
        # The view of docs/scene.png: arm, pallet and the end of the belt, not the whole scene's bounds.
        eye_controls=rrb.EyeControls3D(position=SCENE_EYE_M, look_target=SCENE_TARGET_M, eye_up=(0.0, 0.0, 1.0)),
    )
    left = rrb.Vertical(
        scene,
        rrb.Horizontal(
            rrb.Spatial2DView(name="camera (px)", origin=f"/{CAMERA_IMAGE}"),
            # The cell's events and the plant's side by side in time: the grasp, then the seal.
            rrb.TextLogView(name="events (cell and plant)", origin="/",
                            contents=[f"+ /{EVENTS}", f"+ /{PLANT_EVENTS}"]),
        ),
        row_shares=[3, 2],
    )
    right = rrb.Tabs(*joint_tabs, io_tab, plc_tab, rrb.TextDocumentView(name="report", origin=f"/{REPORT}"))
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[3, 2]), collapse_panels=False)


def _unit_label(axis: str, quantity: str) -> str:
    unit = joint_series_path(axis, quantity).rsplit("/", 1)[1].split("_", 1)[1]
    return unit.replace("_s3", "/s³").replace("_s2", "/s²").replace("_s", "/s")


# ---------------------------------------------------------------- reading a recording back


def summarize_recording(path: Path) -> dict[str, Any]:
    """What a recording holds, for tests and post-mortems.

    `entities`: entity path (as logged, no leading `/`) -> rows on the `sim_time` timeline (one per
    logged instant or sample); `static`: the same for timeless rows (geometry, styles); `events`:
    `{"time_s", "level", "text"}` in time order; `properties`: scenario, seed, backend; `complete`:
    the footer is there (the file was closed, not killed); `blueprint`: a layout is stored.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: recording not found")
    with warnings.catch_warnings():
        # A file without footer (process killed) is still readable; the reader warns about it.
        warnings.simplefilter("ignore")
        try:
            reader = RrdReader(path)
            chunks = list(reader.stream())
        except (RuntimeError, ValueError) as exc:
            raise ConfigError(f"{path}: not a readable rerun recording ({exc})") from None
        try:
            reader.store()
            complete = True
        except (RuntimeError, ValueError):
            complete = False
    rows: dict[str, int] = {}
    static_rows: dict[str, int] = {}
    events: list[tuple[int, bytes, str, str]] = []
    plant_events: list[tuple[int, bytes, str, str]] = []
    properties: dict[str, Any] = {}
    for chunk in chunks:
        entity = chunk.entity_path.lstrip("/")
        counts = static_rows if chunk.is_static else rows
        counts[entity] = counts.get(entity, 0) + chunk.num_rows
        if entity in (EVENTS, PLANT_EVENTS):
            (events if entity == EVENTS else plant_events).extend(_text_rows(chunk.to_record_batch()))
        elif entity == "__properties/run":
            batch = chunk.to_record_batch()
            values = {
                name: batch.column(name)[0].as_py()[0] for name in batch.schema.names if not name.startswith("rerun.")
            }
            properties.update(values)
    events.sort()
    plant_events.sort()
    return {
        "entities": dict(sorted(rows.items())),
        "static": dict(sorted(static_rows.items())),
        "events": [{"time_s": t_ns / 1e9, "level": level, "text": text} for t_ns, _, level, text in events],
        "plant_events": [{"time_s": t_ns / 1e9, "level": level, "text": text} for t_ns, _, level, text in plant_events],
        "properties": properties,
        "complete": complete,
        "blueprint": bool(reader.blueprints()),
    }


def _text_rows(batch) -> Iterator[tuple[int, bytes, str, str]]:
    times_ns = _times_ns(batch).tolist()
    row_ids = batch.column("rerun.controls.RowId").to_pylist()
    levels = batch.column("TextLog:level").to_pylist()
    texts = batch.column("TextLog:text").to_pylist()
    for t_ns, row_id, level, text in zip(times_ns, row_ids, levels, texts, strict=True):
        yield t_ns, row_id, (level or [""])[0], text[0]


def _times_ns(batch) -> np.ndarray:
    """The `sim_time` column of a chunk's record batch, in integer nanoseconds."""
    return batch.column(TIMELINE).to_numpy(zero_copy_only=False).astype("timedelta64[ns]").astype(np.int64)
