"""Conveyor tracking end to end in simulation: boxes imaged once at the trigger photo-eye and picked moving."""

from __future__ import annotations

import json

import numpy as np
import pytest
from rerun.chunk import RrdReader

from hil.cli import main
from hil.config import load_scenario
from hil.report import RunReport

BOXES = 9


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """`hil run tracking --boxes 9`, recorded: (exit code, report, recording)."""
    directory = tmp_path_factory.mktemp("tracking")
    rrd, report = directory / "tracking.rrd", directory / "tracking.json"
    code = main(["run", "tracking", "--boxes", str(BOXES), "--save", str(rrd), "--json", str(report)])
    return code, json.loads(report.read_text()), rrd


def test_every_box_is_picked_moving_and_stacked(tracked):
    code, data, _ = tracked
    assert code == 0 and data["boxes_placed"] == BOXES and data["stack_valid"]
    assert data["pick"] == "tracking" and data["faults"] == []


def test_the_belt_never_stopped_and_each_grasp_was_at_the_set_speed(tracked):
    _, data, _ = tracked
    speed = data["belt_speed_at_pick_mm_s"]
    assert 148.5 <= speed["min"] <= speed["max"] <= 151.5  # 1 % of the 150 mm/s set speed


def test_the_cup_meets_the_box_within_the_pick_error_budget(tracked):
    _, data, _ = tracked
    assert data["pick_error_mm"]["max"] <= 2.0
    assert data["vision_error_mm"]["x"]["max"] <= 1.0 and data["vision_error_mm"]["y"]["max"] <= 1.0


def test_the_recording_shows_each_rendezvous_and_the_boxes_riding_the_belt(tracked):
    _, _, rrd = tracked
    rendezvous, box_rows = 0, []
    for chunk in RrdReader(rrd).stream():
        if chunk.entity_path == "/world/tracking/rendezvous" and not chunk.is_static:
            rendezvous += chunk.num_rows
        if chunk.entity_path == "/world/boxes" and not chunk.is_static:
            box_rows += chunk.to_record_batch().column("Boxes3D:centers").to_pylist()
    assert rendezvous == BOXES
    first_box_x = [centres[0][0] for centres in box_rows if centres]
    # The first box rides the belt in -X (the feeder's spot to the window) before the arm takes it.
    assert first_box_x[0] - min(first_box_x[:60]) > 0.1


def test_end_stop_reports_keep_their_shape():
    report = RunReport(scenario="default", seed=0, backend="sim", boxes_requested=1)
    assert not {"pick", "belt_speed_at_pick_mm_s", "pick_error_mm"} & set(report.to_json())


@pytest.mark.parametrize(("speed_mm_s", "spawn_distance_mm", "interval_s"), [(100.0, 380.0, 1.57), (200.0, 480.0, 1.7)])
def test_other_belt_speeds_stack_every_box(hil, speed_mm_s, spawn_distance_mm, interval_s, tmp_path):
    """At 200 mm/s the feeder puts boxes on farther upstream, so each reaches the window as the arm does, and
    1.7 s apart: a box crosses the window in 0.7 s, too little slack for the arm's slow slots at the 1.57 s
    pitch (at 300 mm/s `hil validate` says the window cannot serve the belt: tests/test_validate_tracking.py)."""
    scenario = tmp_path / "speed.toml"
    scenario.write_text(f'extends = "{load_scenario("tracking").source}"\nname = "tracking-{speed_mm_s:.0f}"\n'
                        f"[conveyor]\nspeed_mm_s = {speed_mm_s}\n[conveyor.feeder]\n"
                        f"spawn_distance_mm = {spawn_distance_mm}\ninterval_s = {interval_s}\n", encoding="utf-8")
    result = hil("run", str(scenario), "--no-record", json=True)
    assert result.code == 0, result.data["faults"]
    assert result.data["boxes_placed"] == 27 and result.data["pick_error_mm"]["max"] <= 2.0
    speeds = result.data["belt_speed_at_pick_mm_s"]
    assert np.allclose([speeds["min"], speeds["max"]], speed_mm_s, rtol=0.01)


def test_a_box_the_trigger_beam_chatters_on_is_imaged_once(hil):
    """Seed 1: box 4 breaks the trigger beam twice within 8 ms (the sampled beam chatters on its edge). A second
    edge sooner than a box length of belt travel is the same box: before, it was imaged again as the next feed,
    written off as met too late, and every later box was reported one feed on."""
    result = hil("run", "tracking", "--seed", "1", "--no-record", json=True)
    assert result.code == 0, result.data["faults"]
    assert result.data["boxes_placed"] == 27 and result.data["faults"] == []
