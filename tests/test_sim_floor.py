"""The floor is drawn only where the scenario camera can see it: the image is that of a whole floor."""

import numpy as np
import pybullet as p
import pytest

from hil.config import load_scenario
from hil.sim.camera import Camera
from hil.sim.world import World


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


def test_the_camera_image_equals_the_image_with_a_whole_floor_under_the_belt(scenario):
    camera = Camera(scenario.camera)
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        x, y = world.conveyor.pick_xy_m
        world.add_box((x, y, world.conveyor.top_z_m + 0.006))
        world.step()
        cut = camera.render(world.client)
        cid = world.client.id
        whole = p.createVisualShape(p.GEOM_BOX, halfExtents=(1.5, 1.5, 0.001), visualFramePosition=(0, 0, -0.001),
                                    rgbaColor=(0.55, 0.55, 0.52, 1.0), physicsClientId=cid)
        p.createMultiBody(0.0, -1, whole, physicsClientId=cid)
        reference = camera.render(world.client)
    assert np.array_equal(cut.rgb, reference.rgb)


def test_the_floor_is_cut_under_the_belt_only_when_the_camera_is_above_the_belt(scenario):
    aside = scenario.with_updates({"camera.position_mm": [300.0, 0.0, 700.0]})
    with World(scenario, np.random.default_rng(0), feeder=False) as above_belt, \
            World(aside, np.random.default_rng(0), feeder=False) as beside_belt:
        assert len(above_belt._floor_tiles()) == 4
        assert len(beside_belt._floor_tiles()) == 1
