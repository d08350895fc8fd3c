"""Recordings of whole `hil run`s: accepted by `rerun rrd verify`, and covering the whole run at the scene rate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from hil.config import load_scenario
from hil.kinematics import JOINT_NAMES
from hil.planning.poses import nominal_pick_xy_m
from hil.recording import _times_ns
from toolbox import rrd_verify

# The scene is drawn at 30 Hz of simulated time; a gap longer than this is a frozen scene.
MAX_SCENE_GAP_S = 0.1


def _assert_verified(path: Path) -> None:
    result = rrd_verify(path)
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.fixture(scope="module")
def conveyor_jam(tmp_path_factory):
    """A recorded run of faults/conveyor_jam: (exit code, report, recording)."""
    import json

    from hil.cli import main

    out = tmp_path_factory.mktemp("jam")
    code = main(["run", "faults/conveyor_jam", "--json", str(out / "r.json"), "--save", str(out / "r.rrd")])
    return code, json.loads((out / "r.json").read_text()), out / "r.rrd"


def _rows(path: Path, entity: str, column: str) -> list[tuple[float, object]]:
    """(time s, value) of every timed row of one component of an entity, in time order."""
    rows = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if column in batch.schema.names:
            rows += zip((_times_ns(batch) / 1e9).tolist(), batch.column(column).to_pylist())
    return sorted(rows, key=lambda row: row[0])


# ---------------------------------------------------------------- rerun rrd verify


@pytest.fixture(scope="module")
def smoke_recording(tmp_path_factory):
    """The recording of a normal smoke run, and the run's exit code."""
    from hil.cli import main

    path = tmp_path_factory.mktemp("smoke") / "smoke.rrd"
    return main(["run", "smoke", "--save", str(path)]), path


def test_rerun_verifies_the_recording_of_a_normal_run(smoke_recording):
    code, path = smoke_recording
    assert code == 0
    _assert_verified(path)


def test_rerun_verifies_the_recording_of_a_failed_run(hil, tmp_path):
    result = hil("run", "faults/box_offset", "--save", str(tmp_path / "failed.rrd"))
    assert result.code == 1
    _assert_verified(tmp_path / "failed.rrd")


def test_rerun_verify_refuses_a_torn_file(tmp_path, smoke_recording):
    # The checks above mean something: a file cut short is refused.
    data = smoke_recording[1].read_bytes()
    (tmp_path / "torn.rrd").write_bytes(data[: len(data) // 2])
    assert rrd_verify(tmp_path / "torn.rrd").returncode != 0


# ---------------------------------------------------------------- the whole run in the scene


def test_every_box_has_a_pose_at_the_scene_rate_from_its_spawn_to_the_end(conveyor_jam):
    code, data, rrd = conveyor_jam
    assert code == 0 and data["faults"][0]["kind"] == "conveyor_jam"
    scenario = load_scenario("faults/conveyor_jam")
    rows = _rows(rrd, "/world/boxes", "Boxes3D:centers")
    times_s = np.array([t for t, _ in rows])
    counts = np.array([len(centres) for _, centres in rows])
    assert np.all(np.diff(counts) >= 0), "a box vanished from the scene"
    assert counts[-1] == scenario.boxes.count
    pick_x_m = nominal_pick_xy_m(scenario)[0]
    upstream_m = 0.5 * scenario.conveyor.feeder.spawn_distance_mm / 1000.0
    for box in range(counts[-1]):
        present = counts > box
        first = int(np.argmax(present))
        # It appears where the feeder puts it, up the belt: its ride to the end stop is in the scene.
        assert rows[first][1][box][0] > pick_x_m + upstream_m, f"box {box + 1} first seen at the end stop"
        gaps_s = np.diff(times_s[present])
        assert gaps_s.max() <= MAX_SCENE_GAP_S, f"box {box + 1}: no pose for {gaps_s.max():.2f} s"
    # To the end of the settle window, which ends the run.
    assert times_s[-1] == pytest.approx(data["sim_time_s"], abs=1e-3)


def test_the_robot_is_drawn_at_the_scene_rate_from_the_start_to_the_end(conveyor_jam):
    _, data, rrd = conveyor_jam
    for joint in JOINT_NAMES:
        times_s = np.array([t for t, _ in _rows(rrd, f"/world/scara/joints/{joint}", "Transform3D:child_frame")])
        assert times_s[0] == pytest.approx(0.0, abs=1e-9)
        assert np.diff(times_s).max() <= MAX_SCENE_GAP_S
        assert times_s[-1] == pytest.approx(data["sim_time_s"], abs=1e-3)


def test_suction_series_hold_one_value_per_change(conveyor_jam):
    _, data, rrd = conveyor_jam
    for signal_name in ("valve", "switch"):
        values = [v[0] for _, v in _rows(rrd, f"/plots/suction/{signal_name}", "Scalars:scalars")]
        assert values[0] == 0.0
        assert all(a != b for a, b in zip(values, values[1:])), f"{signal_name}: a value repeated"
        # On, then off again, for each of the three boxes.
        assert values == [0.0, 1.0] * data["boxes_placed"] + [0.0]


# ---------------------------------------------------------------- the plant's events


def test_the_plant_events_show_each_box_sealed_in_its_grasp_and_let_go_after_its_release(smoke_recording):
    """The physics' own events (ground truth the cell does not see) are in the recording beside the cell's: each box
    seals within the grasp's dwell and is let go the cup's release time after the release begins."""
    from hil.recording import summarize_recording

    code, path = smoke_recording
    summary = summarize_recording(path)
    scenario = load_scenario("smoke")
    cell = {e["text"].split(":")[0]: e["time_s"] for e in summary["events"]}
    plant = {" ".join(e["text"].split()[:3]): e["time_s"] for e in summary["plant_events"]}
    assert code == 0
    for box in (1, 2, 3):
        grasp_s, release_s = cell[f"grasp box {box}"], cell[f"release box {box}"]
        assert grasp_s <= plant[f"sealed: box {box}"] <= grasp_s + scenario.motion.grasp_dwell_s
        assert plant[f"released: box {box}"] - release_s == pytest.approx(scenario.suction.release_time_s, abs=0.01)
    assert {e["level"] for e in summary["plant_events"]} == {"INFO"}


def test_a_jammed_belt_is_a_warning_among_the_plant_events(conveyor_jam):
    from hil.recording import summarize_recording

    _, _, path = conveyor_jam
    jams = [e for e in summarize_recording(path)["plant_events"] if e["text"].startswith("belt_jammed:")]
    assert len(jams) == 1 and jams[0]["level"] == "WARN"
