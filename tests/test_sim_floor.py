"""The camera paints the floor it sees and draws the still cell once: each image equals the plainly drawn one."""

import numpy as np
import pybullet as p
import pytest

from hil.config import load_scenario
from hil.sim.camera import FLOOR_RGBA, Camera
from hil.sim.world import World


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


def _whole_floor(world: World) -> None:
    cid = world.client.id
    whole = p.createVisualShape(p.GEOM_BOX, halfExtents=(1.5, 1.5, 0.001), visualFramePosition=(0, 0, -0.001),
                                rgbaColor=FLOOR_RGBA, physicsClientId=cid)
    p.createMultiBody(0.0, -1, whole, physicsClientId=cid)


def test_the_camera_image_equals_the_image_of_a_whole_drawn_floor(scenario):
    camera = Camera(scenario.camera)
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        x, y = world.conveyor.pick_xy_m
        world.add_box((x, y, world.conveyor.top_z_m + 0.006))
        world.step()
        painted = camera.render(world.client)
        _whole_floor(world)
        drawn = camera.render(world.client)
    assert (painted.seg < 0).mean() > 0.3  # most of the view is floor, so the test means something
    assert np.array_equal(painted.rgb, drawn.rgb)


def test_no_floor_face_lies_in_the_camera_view(scenario):
    camera = Camera(scenario.camera)
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        frame = camera.render(world.client)
        assert not (frame.seg == world.floor_id).any()
        assert len(world._floor_tiles()) == 4


def test_the_whole_floor_is_drawn_on_request_and_the_camera_image_is_the_same(scenario):
    camera = Camera(scenario.camera)
    with World(scenario, np.random.default_rng(0), feeder=False) as painted, \
            World(scenario, np.random.default_rng(0), feeder=False, whole_floor=True) as drawn:
        assert len(drawn._floor_tiles()) == 1
        frame = camera.render(drawn.client)
        assert (frame.seg == drawn.floor_id).mean() > 0.3
        assert np.array_equal(frame.rgb, camera.render(painted.client).rgb)


def test_drawing_over_the_still_backdrop_gives_the_image_of_one_whole_drawing(scenario):
    # The arm reaches into the view over the belt and the end stop, so moving bodies hide still ones
    # and the other way round.
    from hil.kinematics import inverse, load_geometry

    camera = Camera(scenario.camera)
    with World(scenario, np.random.default_rng(0)) as world:
        world.step_for(3.0)  # the first boxes are on the belt
        x, y = world.conveyor.pick_xy_m
        arm_q = inverse(load_geometry(scenario.robot.urdf), x - 0.04, y + 0.03, 0.3, "right")
        world.robot.reset(np.concatenate([[world.conveyor.top_z_m + 0.03], arm_q]))
        backdrop = world.camera_backdrop(camera)
        assert world.camera_backdrop(camera) is backdrop
        layered = camera.render(world.client, backdrop=backdrop)
        whole = camera.render(world.client)
        assert {world.robot.body_id, world.conveyor.body_id, world.boxes[0].body_id} <= set(np.unique(whole.seg))
        assert np.array_equal(layered.seg, whole.seg)
        assert np.array_equal(layered.rgb, whole.rgb)
        assert np.array_equal(camera.render(world.client).rgb, whole.rgb)  # the still bodies are drawn again


@pytest.mark.parametrize("seed", range(4))
def test_a_frame_drawn_only_around_the_moving_bodies_is_the_whole_drawing_within_a_grey_level(scenario, seed):
    # Boxes on the belt at different places and the arm at a random pose, in view or not: only windows
    # around them are drawn, over the backdrop. TinyRenderer's float rounding may move a lit face's exact
    # integer colour by one grey level; what is drawn where is the same.
    rng = np.random.default_rng(seed)
    camera = Camera(scenario.camera)
    with World(scenario, np.random.default_rng(seed)) as world:
        world.step_for(1.0 + 1.5 * seed)
        world.robot.reset(world.home_q() + rng.uniform([-0.08, -1.2, -1.5, -3.0], [0.0, 1.2, 1.5, 3.0]))
        backdrop = world.camera_backdrop(camera)
        windows = camera._windows(world.client, backdrop.bodies)
        layered = camera.render(world.client, backdrop=backdrop)
        whole = camera.render(world.client)
    area = sum(w.width * w.height for w in windows)
    in_view = set(np.unique(whole.seg).tolist()) - backdrop.bodies - {-1}
    assert (area > 0) == bool(in_view)  # nothing is drawn when only the backdrop is in view
    assert area < 0.6 * scenario.camera.width_px * scenario.camera.height_px
    assert all(w.width % 2 == 0 for w in windows)
    assert np.array_equal(layered.seg, whole.seg)
    assert np.abs(layered.rgb.astype(int) - whole.rgb).max() <= 1
