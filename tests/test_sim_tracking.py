"""The plant side of conveyor tracking: belt encoder, open belt end and reject chute, trigger photo-eye,
motion blur of the camera's exposure, and the belt speed-change fault."""

import math

import numpy as np
import pytest

from hil.config import load_scenario
from hil.faults import FaultInjector
from hil.sim.camera import MovingRegion
from hil.sim.io import SimCellIO
from hil.sim.world import World
from hil.vision.detect import detect
from hil.vision.rig import CameraRig


@pytest.fixture(scope="module")
def tracking():
    return load_scenario("tracking")


def _box_on_belt(world, x_m, *, y_offset_m=0.0):
    conveyor = world.conveyor
    z_m = conveyor.top_z_m + conveyor.geometry.box_size_m[2] / 2.0 + 0.0005
    return world.add_box((x_m, conveyor.pick_xy_m[1] + y_offset_m, z_m))


def test_belt_count_equals_the_belt_travel_over_several_wraps(tracking):
    with World(tracking, np.random.default_rng(0), feeder=False) as world:
        conveyor = world.conveyor
        assert conveyor.belt_count() == 0
        box = _box_on_belt(world, conveyor.geometry.far_end_x_m - 0.05)
        world.step_for(0.5)  # the box has landed and runs with the belt
        count0, x0 = conveyor.belt_count(), world.box_pose(box).position_m[0]
        integrated_m = 0.0
        for _ in range(int(round(2.5 / world.dt_s))):  # 0.375 m at 150 mm/s: almost two 0.2 m wraps
            world.step()
            integrated_m -= conveyor.belt_velocity_m_s() * world.dt_s
        counts_per_m = conveyor.geometry.encoder_counts_per_m
        box_counts = (x0 - world.box_pose(box).position_m[0]) * counts_per_m
        assert integrated_m > 0.35
        assert conveyor.belt_count() - count0 == pytest.approx(integrated_m * counts_per_m, abs=2.0)
        assert conveyor.belt_count() - count0 == pytest.approx(box_counts, abs=2.0)


def test_belt_count_stops_while_the_belt_is_jammed(tracking):
    with World(tracking, np.random.default_rng(0), feeder=False) as world:
        world.step_for(0.5)
        world.conveyor.set_jammed(True)
        world.step_for(0.1)  # the drive brings the belt to rest within a step
        jammed_at = world.conveyor.belt_count()
        world.step_for(1.0)
        assert world.conveyor.belt_count() == jammed_at
        world.conveyor.set_jammed(False)
        world.step_for(0.5)
        assert world.conveyor.belt_count() - jammed_at == pytest.approx(0.5 * 0.15 * 20000, abs=20)


def test_trigger_beam_is_blocked_while_a_box_passes(tracking):
    with World(tracking, np.random.default_rng(0), feeder=False) as world:
        conveyor, half_m = world.conveyor, tracking.boxes.size_mm[0] / 2000.0
        trigger_x_m = conveyor.geometry.photo_eye("trigger").x_m
        box = _box_on_belt(world, trigger_x_m + half_m + 0.05)
        mismatches = 0
        blocked_steps = 0
        for _ in range(int(round(1.5 / world.dt_s))):
            world.step()
            x_m = world.box_pose(box).position_m[0]
            blocked = conveyor.box_present("trigger")
            blocked_steps += blocked
            # Away from the faces (one step's travel), the beam is blocked exactly while the box spans it.
            if abs(abs(x_m - trigger_x_m) - half_m) > 0.001:
                mismatches += blocked != (abs(x_m - trigger_x_m) < half_m)
        assert mismatches == 0
        assert blocked_steps * world.dt_s == pytest.approx(2.0 * half_m / 0.15, abs=0.02)


def test_unpicked_box_runs_off_the_belt_end_and_is_removed(tracking):
    with World(tracking, np.random.default_rng(0), feeder=False) as world:
        conveyor = world.conveyor
        box = _box_on_belt(world, conveyor.end_x_m + 0.06)
        world.step_for(1.0)
        assert box not in world.boxes
        rejected = [e for e in world.events if e.kind == "box_rejected"]
        assert [e.box for e in rejected] == [box.number]
        assert rejected[0].time_s == pytest.approx(0.06 / 0.15, abs=0.05)
        assert conveyor.boxes_on_belt({}, 0.02) == 0
        world.step_for(0.2)  # nothing else looks the removed box up


def test_the_feeder_refills_the_belt_as_boxes_run_off(tracking):
    scenario = tracking.with_updates({"boxes.count": 4, "conveyor.feeder.first_at_s": 0.0,
                                      "conveyor.feeder.interval_s": 1.0, "conveyor.feeder.spawn_distance_mm": 420.0,
                                      "conveyor.feeder.max_on_belt": 2})
    with World(scenario, np.random.default_rng(0)) as world:
        world.step_for(6.5)  # box 3 comes at 3 s, box 4 at 4 s, each as a box runs off; box 3 runs off at 6 s
        kinds = [e.kind for e in world.events]
        assert kinds.count("box_spawned") == 4
        assert kinds.count("box_rejected") == 3
        assert [b.number for b in world.boxes] == [4]


def _centroid_px(image, scenario):
    blobs = [b for b in detect(image, scenario.vision) if b.accepted]
    assert len(blobs) == 1
    return np.array(blobs[0].centroid_px)


def _edge_width_px(row, low, high):
    """Width of a blurred edge (a rising row of grey levels): the distance between its 10 % and 90 % points,
    interpolated between pixels, over 0.8 (a linear ramp of the blur's length)."""
    fraction = (np.asarray(row, dtype=float) - low) / (high - low)
    index = np.arange(len(fraction), dtype=float)
    first, last = (float(np.interp(level, np.maximum.accumulate(fraction), index)) for level in (0.1, 0.9))
    return (last - first) / 0.8


@pytest.mark.parametrize("speed_m_s", [0.15, 0.3])
def test_motion_blur_keeps_the_detected_box_centre(tracking, speed_m_s):
    scenario = tracking.with_updates({"camera.exposure_ms": 20.0})
    rig = CameraRig(scenario.camera)
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        world.conveyor.set_jammed(True)
        # Under the camera, where no side face of the box is in view (off the axis, the side face seen is
        # smeared too, and the thresholded blob moves by a fraction of a pixel).
        _box_on_belt(world, scenario.camera.position_mm[0] / 1000.0)
        world.step_for(0.2)
        region = world.conveyor.moving_region()
        assert region is not None
        moving = MovingRegion(corners_m=region.corners_m, velocity_m_s=(-speed_m_s, 0.0, 0.0))
        sharp = rig.render(world.client).rgb
    blurred = rig.motion_blurred(sharp, moving)
    assert float(np.hypot(*rig.blur_px(moving))) > 9.0  # 20 ms at 150 mm/s or more
    assert np.linalg.norm(_centroid_px(blurred, scenario) - _centroid_px(sharp, scenario)) <= 0.3


def test_motion_blur_is_as_long_as_the_box_travel_in_the_exposure(tracking):
    speed_m_s, exposure_ms = 0.3, 20.0
    scenario = tracking.with_updates({"camera.exposure_ms": exposure_ms})
    rig = CameraRig(scenario.camera)
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        world.conveyor.set_jammed(True)
        box = _box_on_belt(world, scenario.camera.position_mm[0] / 1000.0)  # under the camera
        world.step_for(0.2)
        sharp = rig.render(world.client).rgb
        region = world.conveyor.moving_region()
        assert region is not None
        moving = MovingRegion(corners_m=region.corners_m, velocity_m_s=(-speed_m_s, 0.0, 0.0))
        blurred = rig.motion_blurred(sharp, moving)
        u_px, v_px = (round(c) for c in rig.camera.project([world.box_pose(box).position_m])[0])
        box_top_z_m = world.conveyor.geometry.box_top_z_m
    expected_px = (speed_m_s * exposure_ms / 1000.0 * rig.camera.intrinsics.fx_px
                   / (scenario.camera.position_mm[2] / 1000.0 - box_top_z_m))
    assert float(np.hypot(*rig.blur_px(moving))) == pytest.approx(expected_px, rel=1e-9)
    belt, red = float(sharp[v_px, 5, 0]), float(sharp[v_px, u_px, 0])
    row = blurred[v_px, :, 0].astype(float)
    for edge in (row[:u_px], row[u_px:][::-1]):  # the leading and the trailing edge, each rising
        assert _edge_width_px(edge, belt, red) == pytest.approx(expected_px, abs=1.0)
    assert _edge_width_px(sharp[v_px, :u_px, 0].astype(float), belt, red) <= 1.0 + 1e-9  # one pixel step


def test_end_stop_frames_do_not_depend_on_the_exposure_time(default_scenario):
    frames = []
    for exposure_ms in (0.0, 50.0):
        scenario = default_scenario.with_updates({"camera.exposure_ms": exposure_ms})
        with World(scenario, np.random.default_rng(0), feeder=False) as world:
            conveyor = world.conveyor
            assert conveyor.moving_region() is None
            _box_on_belt(world, conveyor.pick_xy_m[0] + 0.03)
            world.step_for(0.5)  # the box rests at the stop, the belt runs under it
            io = SimCellIO(world, {"overhead": CameraRig(scenario.camera)}, np.random.default_rng(1))
            frames.append(io.camera_frame())
    assert np.array_equal(frames[0], frames[1])


def test_belt_speed_change_runs_the_belt_at_its_share_then_at_the_set_speed(tracking):
    scenario = tracking.with_updates(
        {"faults": [{"kind": "belt_speed_change", "at_s": 0.5, "duration_s": 0.5, "magnitude": 0.7}]})
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        io = SimCellIO(world, {"overhead": CameraRig(scenario.camera)}, np.random.default_rng(0))
        FaultInjector(scenario, world, io)
        speeds = []
        for t_s in (0.45, 0.95, 1.45):
            world.step_for(t_s - world.time_s)
            speeds.append(-io.belt_speed_m_s())
        assert speeds == pytest.approx([0.15, 0.7 * 0.15, 0.15], abs=1e-6)
        count_at = io.belt_count()
        world.step_for(0.5)
        assert io.belt_count() - count_at == pytest.approx(0.5 * 0.15 * 20000, abs=2)
        assert [e.kind for e in world.events].count("belt_speed_changed") == 2
        assert math.isclose(world.conveyor.speed_share, 1.0)
