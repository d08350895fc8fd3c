"""Conveyor and feeder: friction drive, end stop queue, photo-eye, jam switch, seeded schedule."""

import numpy as np
import pytest

from hil.config import load_scenario
from hil.errors import ConfigError
from hil.sim.conveyor import plan_feed
from hil.sim.world import World


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


def _on_belt(world: World, x_m: float, y_m: float | None = None):
    """A box put down (1 mm above the belt) at x, on the belt's centre line unless y is given."""
    height_m = world.scenario.boxes.size_mm[2] / 1000.0
    y = world.conveyor.pick_xy_m[1] if y_m is None else y_m
    return world.add_box((x_m, y, world.conveyor.top_z_m + height_m / 2.0 + 0.001))


def test_a_dropped_box_reaches_belt_speed_within_3_percent_and_holds_it(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        box = _on_belt(world, 0.85)
        world.step_for(0.3)  # friction accelerates it (mu g ~ 4.7 m/s^2: ~30 ms)
        speeds = []
        for _ in range(int(1.5 / world.dt_s)):
            world.step()
            speeds.append(-world.box_velocity(box)[0][0])
        speed = world.conveyor.speed_m_s
        assert np.max(np.abs(np.array(speeds) - speed)) <= 0.03 * speed


def test_the_belt_speed_comes_from_the_scenario(scenario):
    fast = scenario.with_updates({"conveyor.speed_mm_s": 300.0})
    with World(fast, np.random.default_rng(0), feeder=False) as world:
        box = _on_belt(world, 0.85)
        world.step_for(0.5)
        assert -world.box_velocity(box)[0][0] == pytest.approx(0.3, rel=0.03)


def test_a_box_stops_at_the_end_stop_centred_on_the_pick_point(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        box = _on_belt(world, 0.6)
        world.step_for(2.0)
        x, y, z = world.box_pose(box).position_m
        assert x == pytest.approx(0.450, abs=0.5e-3)
        assert y == pytest.approx(0.200, abs=0.5e-3)
        assert z == pytest.approx(0.105, abs=0.2e-3)
        assert np.linalg.norm(world.box_velocity(box)[0]) < 1e-3


def test_three_boxes_queue_at_the_end_stop_without_overlapping(scenario):
    quick = scenario.with_updates(
        {"conveyor.feeder.interval_s": 0.8, "boxes.count": 3, "conveyor.feeder.max_on_belt": 3}
    )
    with World(quick, np.random.default_rng(1)) as world:
        world.step_for(6.0)
        assert len(world.boxes) == 3
        xs = sorted(world.box_pose(b).position_m[0] for b in world.boxes)
        length_m = quick.boxes.size_mm[0] / 1000.0
        assert xs[0] == pytest.approx(0.450, abs=0.5e-3)
        gaps = np.diff(xs) - length_m
        # Pressed together by the belt: touching (>= -0.2 mm interpenetration), not stacked or apart.
        assert np.all(gaps >= -0.2e-3) and np.all(gaps <= 1.0e-3)
        assert all(world.box_pose(b).position_m[2] == pytest.approx(0.105, abs=0.3e-3) for b in world.boxes)


def test_the_photo_eye_sees_a_box_only_at_the_end_stop(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        assert not world.conveyor.box_present()
        _on_belt(world, 0.65)
        world.step_for(0.2)
        assert not world.conveyor.box_present()  # still travelling upstream
        world.step_for(2.0)
        assert world.conveyor.box_present()


def test_a_jammed_belt_stops_its_boxes_and_running_again_moves_them(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        box = _on_belt(world, 0.85)
        world.step_for(0.5)
        world.conveyor.set_jammed(True)
        world.step_for(0.2)
        assert world.conveyor.belt_velocity_m_s() == pytest.approx(0.0, abs=1e-5)
        stopped_x = world.box_pose(box).position_m[0]
        world.step_for(1.0)
        assert abs(world.box_pose(box).position_m[0] - stopped_x) < 1e-4
        world.conveyor.set_jammed(False)
        world.step_for(1.0)
        assert -world.box_velocity(box)[0][0] == pytest.approx(world.conveyor.speed_m_s, rel=0.03)
        assert [e.kind for e in world.events if e.kind.startswith("belt")] == ["belt_jammed", "belt_running"]


def test_the_belt_keeps_its_speed_across_treadmill_wraps(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        box = _on_belt(world, 0.95)
        world.step_for(0.2)
        start = world.box_pose(box).position_m[0]
        world.step_for(3.0)  # ~0.45 m of travel: the belt link wraps twice
        travelled = start - world.box_pose(box).position_m[0]
        assert travelled == pytest.approx(3.0 * world.conveyor.speed_m_s, rel=0.01)


def test_the_feeder_follows_its_schedule_with_cycling_colours(scenario):
    three = scenario.with_updates(
        {"boxes.count": 3, "conveyor.feeder.interval_s": 1.0, "conveyor.feeder.max_on_belt": 3}
    )
    with World(three, np.random.default_rng(0)) as world:
        world.step_for(1.5)
        assert world.feeder.pending == 1
        world.step_for(1.0)
        assert world.feeder.pending == 0
        spawned = [e for e in world.events if e.kind == "box_spawned"]
        assert [round(e.time_s, 3) for e in spawned] == [round(world.dt_s, 3), 1.0, 2.0]
        assert [b.colour for b in world.boxes] == ["red", "yellow", "green"]


def test_the_feed_plan_is_the_same_for_the_same_seed_and_differs_for_another(scenario):
    a = plan_feed(scenario, np.random.default_rng(7))
    b = plan_feed(scenario, np.random.default_rng(7))
    c = plan_feed(scenario, np.random.default_rng(8))
    assert a == b
    assert a != c
    jitter_m = scenario.conveyor.feeder.lateral_jitter_mm / 1000.0
    assert all(abs(item.offset_y_m) <= jitter_m for item in a)
    assert all(abs(np.degrees(item.yaw_rad)) <= scenario.conveyor.feeder.yaw_jitter_deg for item in a)


def test_random_colours_are_drawn_from_the_scenario_colours(scenario):
    random = scenario.with_updates({"conveyor.feeder.colours": "random"})
    colours = {item.colour for item in plan_feed(random, np.random.default_rng(3))}
    assert colours == {"red", "yellow", "green"}


def test_the_feeder_waits_while_the_belt_holds_max_on_belt_boxes(scenario):
    busy = scenario.with_updates({"conveyor.feeder.interval_s": 0.5, "conveyor.feeder.max_on_belt": 2})
    with World(busy, np.random.default_rng(0)) as world:
        world.step_for(4.0)
        assert len(world.boxes) == 2
        assert any(e.kind == "feeder_waiting" for e in world.events)
        world.remove_box(world.boxes[0])  # as if picked
        world.step_for(0.1)
        assert len(world.boxes) == 2 and world.boxes[-1].number == 3


def test_a_spawn_distance_beyond_the_belt_is_a_config_error(scenario):
    far = scenario.with_updates({"conveyor.feeder.spawn_distance_mm": 790.0})
    with pytest.raises(ConfigError, match="conveyor.feeder.spawn_distance_mm"):
        World(far, np.random.default_rng(0))
