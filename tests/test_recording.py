"""The rerun recording: what a run writes, read back with `rerun.chunk.RrdReader`."""

from __future__ import annotations

import inspect
import signal
import subprocess
import sys
from datetime import datetime

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from hil.config import load_scenario
from hil.errors import ConfigError
from hil.kinematics import JOINT_NAMES
from hil.recording import (
    QUANTITIES,
    NullRecorder,
    Recorder,
    _signals_deferred,
    _times_ns,
    default_recording_path,
    joint_series_path,
    open_recorder,
    sigterm_raises,
    summarize_recording,
)
from toolbox import sigint_at_default

DT_S = 1.0 / 240.0
BOX_SIZE_M = (0.05, 0.06, 0.01)


@pytest.fixture(scope="module")
def smoke():
    """The bundled three-box scenario."""
    return load_scenario("smoke")


@pytest.fixture(scope="module", autouse=True)
def strict_rerun():
    """Malformed data raises instead of being dropped with a warning."""
    previous = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(previous)


def _q(t_s: float) -> np.ndarray:
    return np.array((0.2 + 0.02 * np.sin(t_s), 0.5 * np.sin(t_s), 1.0 * np.cos(t_s), 0.2 * np.sin(2 * t_s)))


def _boxes(recorder, t_s: float, count: int) -> None:
    centres = [(0.45, 0.2 - 0.07 * i, 0.105) for i in range(count)]
    recorder.boxes(
        t_s,
        centres_m=centres,
        quaternions_xyzw=[(0.0, 0.0, 0.0, 1.0)] * count,
        sizes_m=[BOX_SIZE_M] * count,
        colours=[(200, 30, 30)] * count,
        labels=[f"box {i + 1}" for i in range(count)],
    )


def _record_run(recorder, *, steps: int, boxes: int = 3) -> None:
    """A small run through the whole API: every step logs joints, the robot, boxes and suction."""
    recorder.static_boxes("pallet", centres_m=[(0.5, -0.14, 0.095)], sizes_m=[(0.16, 0.19, 0.01)],
                          colours=[(150, 110, 60)])
    recorder.static_boxes("conveyor", centres_m=[(0.85, 0.2, 0.09)], sizes_m=[(0.8, 0.16, 0.02)],
                          colours=[(60, 60, 60)])
    world_from_camera = np.eye(4)
    world_from_camera[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking straight down
    world_from_camera[:3, 3] = (0.45, 0.2, 0.7)
    image_from_camera = np.array([[1082.0, 0.0, 320.0], [0.0, 1082.0, 239.0], [0.0, 0.0, 1.0]])
    recorder.camera_model(world_from_camera, image_from_camera, width_px=640, height_px=480)
    per_box = steps // boxes
    for k in range(steps):
        t_s = k * DT_S
        q = _q(t_s)
        recorder.joint_state(t_s, q, np.cos(q), -np.sin(q), -np.cos(q))
        recorder.robot(t_s, q)
        _boxes(recorder, t_s, min(boxes, k // per_box + 1))
        recorder.suction(t_s, valve_open=(k % per_box) >= per_box // 2, switch_made=(k % per_box) >= per_box // 2 + 3)
        if k % per_box == 0:
            box = k // per_box + 1
            frame = np.full((480, 640, 3), 90, dtype=np.uint8)
            label = [f"box {box}"]
            outline = [(290, 215), (350, 215), (350, 265), (290, 265)]
            recorder.camera_frame(t_s, frame, centroids_px=[(320.0, 240.0)], outlines_px=[outline], labels=label)
            recorder.vision_estimate(t_s, [(0.4505, 0.2003, 0.11)], [(0.45, 0.2, 0.11)], labels=label)
            recorder.phase(t_s, "approach", box=box)
        if k % per_box == per_box // 2:
            recorder.phase(t_s, "place", box=k // per_box + 1, detail="cell 1")
    recorder.fault(steps * DT_S, "suction_leak", "vacuum lost", box=2)
    recorder.verdict(steps * DT_S, passed=True, summary=f"{boxes} boxes placed", report={"boxes_placed": boxes})


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, smoke):
    """A 480-step, three-box recording and its summary."""
    path = tmp_path_factory.mktemp("rec") / "run.rrd"
    with Recorder(path, smoke, seed=7) as recorder:
        _record_run(recorder, steps=480)
    return path, summarize_recording(path)


def test_recording_holds_robot_boxes_camera_plots_events_and_blueprint(recorded):
    _, summary = recorded
    timed, static = summary["entities"], summary["static"]
    for joint in JOINT_NAMES:
        assert f"world/scara/joints/{joint}" in timed
    assert any(path.startswith("world/scara/visual_geometries/link1") for path in static)
    assert {"world/pallet", "world/conveyor", "world/camera", "world/scara/mount"} <= set(static)
    expected = {
        "world/boxes", "world/camera/image", "world/camera/image/outlines_px", "world/camera/image/centroids_px",
        "world/vision/estimated", "world/vision/true", "plots/vision/error_x_mm", "plots/vision/error_y_mm",
        "plots/suction/valve", "plots/suction/switch", "events",
    }
    assert expected <= set(timed)
    assert "report" in static and "report" not in timed
    assert summary["complete"] is True
    assert summary["blueprint"] is True
    assert summary["properties"] == {"scenario": "smoke", "seed": 7, "backend": "sim"}


def test_every_joint_sample_is_one_row_of_each_series_in_human_units(recorded):
    _, summary = recorded
    for axis in JOINT_NAMES:
        for quantity in QUANTITIES:
            assert summary["entities"][joint_series_path(axis, quantity)] == 480
    assert joint_series_path("j1", "position") == "plots/joint/j1/position_deg"
    assert joint_series_path("z", "jerk") == "plots/joint/z/jerk_mm_s3"


def test_series_values_are_converted_to_mm_and_degrees(recorded):
    path, _ = recorded
    values = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path in ("/plots/joint/z/position_mm", "/plots/joint/j1/position_deg") and not chunk.is_static:
            batch = chunk.to_record_batch()
            values.setdefault(chunk.entity_path, []).extend(v[0] for v in batch.column("Scalars:scalars").to_pylist())
    q0 = _q(0.0)
    assert values["/plots/joint/z/position_mm"][0] == pytest.approx(q0[0] * 1000.0, abs=1e-9)
    assert values["/plots/joint/j1/position_deg"][0] == pytest.approx(np.degrees(q0[1]), abs=1e-9)


def test_robot_and_boxes_are_drawn_at_the_scene_rate_and_end_on_the_last_sample(recorded):
    _, summary = recorded
    # 480 samples at 240 Hz span 2 s: 60 scene instants at 30 Hz, plus the last sample at the close.
    assert summary["entities"]["world/scara/joints/j1"] == 61
    assert summary["entities"]["world/boxes"] == 61


def test_box_sizes_colours_and_labels_are_sent_only_when_the_set_of_boxes_changes(recorded):
    path, _ = recorded
    with_labels = 0
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == "/world/boxes" and "Boxes3D:labels" in chunk.to_record_batch().schema.names:
            with_labels += sum(1 for v in chunk.to_record_batch().column("Boxes3D:labels").to_pylist() if v is not None)
    assert with_labels == 3


def test_events_are_in_time_order_with_faults_as_warnings_and_the_verdict_last(recorded):
    _, summary = recorded
    events = summary["events"]
    assert [e["text"].split()[0] for e in events].count("place") == 3
    assert [e["time_s"] for e in events] == sorted(e["time_s"] for e in events)
    fault = next(e for e in events if e["text"].startswith("fault"))
    assert fault["level"] == "WARN" and fault["text"] == "fault suction_leak box 2: vacuum lost"
    assert events[-1]["text"] == "verdict PASS: 3 boxes placed"
    assert events[-1]["level"] == "INFO"
    assert events[-1]["time_s"] == pytest.approx(480 * DT_S, abs=1e-9)


def _valve_series(path):
    values, times = [], []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == "/plots/suction/valve" and not chunk.is_static:
            batch = chunk.to_record_batch()
            values += [v[0] for v in batch.column("Scalars:scalars").to_pylist()]
            times += list(_times_ns(batch) / 1e9)
    return values, times


def test_suction_stores_one_value_per_change_at_the_change(tmp_path, smoke):
    # Never the old value one step before the new one: the viewer would average the pair to 0.5.
    path = tmp_path / "suction.rrd"
    with Recorder(path, smoke, seed=0) as recorder:
        for k in range(100):
            recorder.suction(k * DT_S, valve_open=30 <= k < 60, switch_made=False)
    values, times = _valve_series(path)
    assert values == [0.0, 1.0, 0.0]
    assert times == pytest.approx([0.0, 30 * DT_S, 60 * DT_S], abs=1e-9)


def test_suction_in_batches_stores_the_same_changes_as_sample_by_sample(tmp_path, smoke):
    # Batches split right at a change and in between: the changes must not notice.
    valve = [30 <= k < 60 or k == 75 for k in range(100)]
    with Recorder(tmp_path / "one.rrd", smoke, seed=0) as recorder:
        for k in range(100):
            recorder.suction(k * DT_S, valve_open=valve[k], switch_made=False)
    with Recorder(tmp_path / "batches.rrd", smoke, seed=0) as recorder:
        for lo, hi in ((0, 30), (30, 45), (45, 75), (75, 76), (76, 100)):
            recorder.suction_series([k * DT_S for k in range(lo, hi)], valve_open=valve[lo:hi],
                                    switch_made=[False] * (hi - lo))
    one, batches = _valve_series(tmp_path / "one.rrd"), _valve_series(tmp_path / "batches.rrd")
    assert one[0] == batches[0] == [0.0, 1.0, 0.0, 1.0, 0.0]
    assert batches[1] == pytest.approx(one[1], abs=1e-12)
    assert batches[1] == pytest.approx([0.0, 30 * DT_S, 60 * DT_S, 75 * DT_S, 76 * DT_S], abs=1e-9)


def _static_columns(path, entity: str) -> dict:
    columns = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and chunk.is_static:
            batch = chunk.to_record_batch()
            columns.update({name: batch.column(name).to_pylist() for name in batch.schema.names
                            if not name.startswith("rerun.")})
    return columns


def test_two_state_signals_are_step_lines_without_averaging(recorded):
    path, _ = recorded
    for signal_path in ("/plots/suction/valve", "/plots/suction/switch"):
        style = _static_columns(path, signal_path)
        assert style["SeriesLines:interpolation_mode"] == [[rr.components.InterpolationMode.StepAfter.value]]
        assert style["SeriesLines:aggregation_policy"] == [[rr.components.AggregationPolicy.Off.value]]


def test_robot_is_drawn_solid_in_its_urdf_colours(recorded):
    path, _ = recorded
    link = _static_columns(path, "/world/scara/visual_geometries/link1/visual_0")  # orange 0.95 0.45 0.10
    assert link["Boxes3D:fill_mode"] == [[rr.components.FillMode.Solid.value]]
    assert link["Boxes3D:colors"] == [[(242 << 24) | (115 << 16) | (26 << 8) | 255]]
    cup = _static_columns(path, "/world/scara/visual_geometries/cup/visual_0")
    assert cup["Cylinders3D:fill_mode"] == [[rr.components.FillMode.Solid.value]]


def test_the_report_is_static_so_it_shows_at_every_time(recorded):
    path, summary = recorded
    assert summary["static"]["report"] == 1
    assert "boxes_placed" in _static_columns(path, "/report")["TextDocument:text"][0][0]


def test_vision_points_are_unlabelled_on_screen_and_cleared_when_asked(tmp_path, smoke):
    path = tmp_path / "vision.rrd"
    with Recorder(path, smoke, seed=0) as recorder:
        recorder.clear_vision(0.5)  # nothing shown yet: nothing logged
        recorder.vision_estimate(1.0, [(0.45, 0.2, 0.11)], [(0.45, 0.2, 0.11)], labels=["box 1"])
        recorder.clear_vision(2.0)
        recorder.clear_vision(2.5)  # already cleared
    rows = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == "/world/vision/estimated" and not chunk.is_static:
            batch = chunk.to_record_batch()
            names = batch.schema.names
            for i, t_ns in enumerate(_times_ns(batch)):
                kind = "clear" if "Clear:is_recursive" in names else "points"
                shown = batch.column("Points3D:show_labels").to_pylist()[i] if kind == "points" else None
                rows.append((t_ns / 1e9, kind, shown))
    assert sorted(rows) == [(1.0, "points", [False]), (2.0, "clear", None)]


def test_boxes_may_come_and_all_go(tmp_path, smoke):
    path = tmp_path / "boxes.rrd"
    with Recorder(path, smoke, seed=0) as recorder:
        _boxes(recorder, 0.0, 0)  # before the first box: nothing to draw
        _boxes(recorder, 0.1, 2)
        _boxes(recorder, 0.2, 0)  # every box gone: an empty set clears them
    counts = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == "/world/boxes" and not chunk.is_static:
            batch = chunk.to_record_batch()
            centres = batch.column("Boxes3D:centers").to_pylist()
            counts += [(round(t_ns / 1e9, 3), len(c)) for t_ns, c in zip(_times_ns(batch), centres)]
    assert sorted(counts) == [(0.1, 2), (0.2, 0)]


def test_joint_samples_are_plotted_but_do_not_move_the_robot(tmp_path, smoke):
    path = tmp_path / "joints.rrd"
    with Recorder(path, smoke, seed=0) as recorder:
        for k in range(48):
            recorder.joint_state(k * DT_S, _q(k * DT_S), np.zeros(4), np.zeros(4), np.zeros(4))
    summary = summarize_recording(path)
    assert summary["entities"][joint_series_path("j1", "position")] == 48
    assert "world/scara/joints/j1" not in summary["entities"]


def test_camera_frame_is_stored_as_jpeg_from_an_array_or_from_bytes(tmp_path, smoke):
    path = tmp_path / "camera.rrd"
    with Recorder(path, smoke, seed=0) as recorder:
        recorder.camera_frame(0.0, np.full((48, 64, 3), 120, dtype=np.uint8))
        recorder.camera_frame(0.5, b"\xff\xd8\xff\xe0 not decoded here")
    media = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == "/world/camera/image" and not chunk.is_static:
            media += [m[0] for m in chunk.to_record_batch().column("EncodedImage:media_type").to_pylist()]
    assert media == ["image/jpeg", "image/jpeg"]


def test_plc_traffic_and_pulses_are_plotted_per_request_kind_and_axis(tmp_path, smoke):
    path = tmp_path / "plc.rrd"
    with Recorder(path, smoke, seed=0, backend="plc") as recorder:
        for k in range(10):
            recorder.modbus_request(k * 0.01, "write_registers", 0.004)
            recorder.modbus_request(k * 0.01, "read_holding_registers", 0.003)
            recorder.pulses(k * 0.01, commanded=[k, 2 * k, 3 * k, 4 * k], reported=[k, 2 * k, 3 * k, 4 * k - 1])
    summary = summarize_recording(path)
    assert summary["entities"]["plots/plc/latency_ms/write_registers"] == 10
    assert summary["entities"]["plots/plc/latency_ms/read_holding_registers"] == 10
    for axis in JOINT_NAMES:
        assert summary["entities"][f"plots/plc/pulses/{axis}/commanded"] == 10
        assert summary["entities"][f"plots/plc/pulses/{axis}/reported"] == 10
    assert summary["properties"]["backend"] == "plc"


def test_an_exception_in_the_run_leaves_a_complete_file_ending_with_the_abort(tmp_path, smoke):
    path = tmp_path / "crash.rrd"
    with pytest.raises(ZeroDivisionError), Recorder(path, smoke, seed=0) as recorder:
        for k in range(50):
            recorder.joint_state(k * DT_S, _q(0.0), np.zeros(4), np.zeros(4), np.zeros(4))
        raise ZeroDivisionError("division by zero")  # a bug in the middle of the run
    summary = summarize_recording(path)
    assert summary["complete"] is True
    assert summary["entities"]["plots/joint/j2/velocity_deg_s"] == 50
    assert summary["events"][-1] == {"time_s": pytest.approx(49 * DT_S, abs=1e-9), "level": "ERROR",
                                     "text": "run aborted: ZeroDivisionError: division by zero"}


_INTERRUPTED_RUN = """
import sys
from pathlib import Path
import numpy as np
from hil.config import load_scenario
from hil.recording import Recorder

with Recorder(Path(sys.argv[1]), load_scenario("smoke"), seed=0, flush_every_s=0.5) as recorder:
    recorder.phase(0.0, "approach", box=1)
    for k in range(2_000_000):
        t_s = k / 240.0
        recorder.joint_state(t_s, np.full(4, 0.1), np.zeros(4), np.zeros(4), np.zeros(4))
        if k == 480:
            print("recording", flush=True)
"""


@pytest.mark.parametrize(
    ("sig", "last_event", "exit_codes"),
    [
        (signal.SIGINT, "run interrupted (Ctrl-C)", (-signal.SIGINT, 1, 130)),
        (signal.SIGTERM, "run terminated (SIGTERM)", (143,)),
    ],
    ids=["sigint", "sigterm"],
)
def test_a_signal_mid_run_leaves_a_complete_readable_file(tmp_path, sig, last_event, exit_codes):
    script = tmp_path / "run.py"
    script.write_text(_INTERRUPTED_RUN)
    path = tmp_path / "interrupted.rrd"
    process = subprocess.Popen(
        [sys.executable, str(script), str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        cwd=tmp_path, preexec_fn=sigint_at_default,
    )
    try:
        assert process.stdout.readline().strip() == "recording"
        process.send_signal(sig)
        process.wait(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode in exit_codes
    summary = summarize_recording(path)
    assert summary["complete"] is True
    assert summary["entities"]["plots/joint/j1/position_deg"] > 480
    assert summary["events"][0]["text"] == "approach box 1"
    assert summary["events"][-1]["text"] == last_event


@pytest.fixture
def ctrl_c_raises():
    """SIGINT raises KeyboardInterrupt during the test, as under a terminal, whatever the runner inherited."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, signal.SIG_DFL if previous is None else previous)


def test_a_second_signal_while_the_file_is_closed_waits_for_the_close(ctrl_c_raises):
    reached_end = False
    with pytest.raises(KeyboardInterrupt), _signals_deferred():
        signal.raise_signal(signal.SIGINT)
        reached_end = True
    assert reached_end


def test_sigterm_raises_only_while_active_and_restores_the_default():
    with sigterm_raises():
        with pytest.raises(SystemExit) as raised:
            signal.raise_signal(signal.SIGTERM)
        assert raised.value.code == 143
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


def test_null_recorder_writes_nothing(tmp_path, smoke, monkeypatch):
    monkeypatch.chdir(tmp_path)
    recorder = open_recorder(None, smoke, seed=0)
    assert isinstance(recorder, NullRecorder)
    with recorder:
        _record_run(recorder, steps=60)
    assert list(tmp_path.iterdir()) == []


def test_null_recorder_has_the_same_calls_as_the_recorder():
    public = {name for name in dir(Recorder) if not name.startswith("_")} | {"__enter__", "__exit__"}
    for name in public:
        assert hasattr(NullRecorder, name), name
        if callable(getattr(Recorder, name)):
            assert inspect.signature(getattr(NullRecorder, name)).parameters.keys() == inspect.signature(
                getattr(Recorder, name)
            ).parameters.keys(), name


def test_an_unwritable_path_is_a_one_line_config_error(tmp_path, smoke):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ConfigError, match=r"cannot write the recording"):
        Recorder(blocker / "run.rrd", smoke, seed=0)


def test_default_recording_path_is_named_by_time_and_scenario_and_never_reused(tmp_path):
    now = datetime(2026, 5, 13, 10, 15, 0)
    first = default_recording_path("default", now=now, directory=tmp_path)
    assert first == tmp_path / "20260513-101500_default.rrd"
    first.write_bytes(b"")
    assert default_recording_path("default", now=now, directory=tmp_path) == tmp_path / "20260513-101500_default_2.rrd"


def test_summarizing_a_missing_or_foreign_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        summarize_recording(tmp_path / "none.rrd")
    foreign = tmp_path / "foreign.rrd"
    foreign.write_bytes(b"not a recording at all")
    with pytest.raises(ConfigError, match="not a readable rerun recording"):
        summarize_recording(foreign)
