"""Box detection on rendered images: colour labels, Otsu, morphology, border rejection, orientation."""

import math

import numpy as np
import pytest

from hil.config import load_scenario
from hil.sim import calibration_scene as scene
from hil.sim.bodies import Client, create_box
from hil.vision.detect import BORDER_REASON, detect, find_blobs, hsv_mask, to_hsv
from hil.vision.rig import CameraRig

BOX_TOP_Z_M = 0.11


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


@pytest.fixture(scope="module")
def rig(scenario):
    return CameraRig(scenario.camera)


@pytest.fixture
def client(scenario):
    client = Client.connect()
    scene.add_belt(client, scenario)
    yield client
    client.disconnect()


def _add_box(client, scenario, colour: str, x_m: float, y_m: float, yaw_deg: float = 0.0) -> int:
    rgb = next(c.rgb for c in scenario.boxes.colours if c.name == colour)
    return create_box(
        client,
        size_m=(0.05, 0.06, 0.01),
        mass_kg=0.0,
        rgba=(*(c / 255.0 for c in rgb), 1.0),
        position_m=(x_m, y_m, 0.105),
        yaw_rad=math.radians(yaw_deg),
    )


def _nearest(blobs, pixel):
    return min(blobs, key=lambda b: math.dist(b.centroid_px, pixel))


def test_red_yellow_green_boxes_side_by_side_get_their_labels(scenario, rig, client):
    placed = {"red": (0.37, 0.20), "yellow": (0.45, 0.20), "green": (0.53, 0.20)}
    for colour, (x, y) in placed.items():
        _add_box(client, scenario, colour, x, y)
    blobs = detect(rig.capture(client, np.random.default_rng(0)), scenario.vision)
    assert len(blobs) == 3 and all(b.accepted for b in blobs)
    for colour, (x, y) in placed.items():
        blob = _nearest(blobs, rig.pixels_of([(x, y, BOX_TOP_Z_M)])[0])
        assert blob.colour == colour
        assert math.dist(blob.centroid_px, rig.pixels_of([(x, y, BOX_TOP_Z_M)])[0]) < 1.0


def test_otsu_finds_light_boxes_on_a_dark_belt_and_labels_them(scenario, rig, client):
    otsu = scenario.vision.model_copy(update={"method": "otsu"})
    _add_box(client, scenario, "yellow", 0.40, 0.24, yaw_deg=20.0)
    _add_box(client, scenario, "green", 0.52, 0.16, yaw_deg=-35.0)
    blobs = detect(rig.capture(client, np.random.default_rng(1)), otsu)
    assert sorted(b.colour for b in blobs) == ["green", "yellow"]
    expected_area_px = (0.05 * 0.06) * (rig.camera.intrinsics.fx_px / (0.70 - BOX_TOP_Z_M)) ** 2
    assert all(b.area_px == pytest.approx(expected_area_px, rel=0.05) for b in blobs)


def test_salt_noise_is_removed_by_opening_and_the_area_filter(scenario, rig, client):
    _add_box(client, scenario, "red", 0.45, 0.20)
    image = rig.capture(client, np.random.default_rng(2))
    rng = np.random.default_rng(3)
    rows, cols = rng.integers(0, image.shape[0], 3000), rng.integers(0, image.shape[1], 3000)
    image[rows, cols] = (200, 30, 30)  # specks of exactly the box colour
    image[40:52, 40:52] = (200, 30, 30)  # a red patch that survives opening but is far below min_area_px
    raw = find_blobs(hsv_mask(to_hsv(image), scenario.vision.colours["red"]), min_area_px=1)
    blobs = detect(image, scenario.vision)
    assert len(raw) > 1000
    assert len(blobs) == 1 and blobs[0].colour == "red" and blobs[0].accepted


def test_box_cut_by_the_image_border_is_rejected_with_a_reason(scenario, rig, client):
    edge_x_m = rig.camera.unproject_to_plane([[0.0, 239.0]], BOX_TOP_Z_M)[0, 0]
    _add_box(client, scenario, "green", edge_x_m + 0.01, 0.20)
    _add_box(client, scenario, "green", 0.50, 0.20)
    blobs = detect(rig.capture(client, np.random.default_rng(4)), scenario.vision)
    cut, whole = sorted(blobs, key=lambda b: b.centroid_px[0])
    assert cut.rejected == BORDER_REASON and not cut.accepted
    assert whole.accepted


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0, -60.0, 89.0])
def test_orientation_is_the_long_side_of_the_minimum_area_rectangle(scenario, rig, client, yaw_deg):
    _add_box(client, scenario, "yellow", 0.45, 0.20, yaw_deg=yaw_deg)
    (blob,) = detect(rig.capture(client, np.random.default_rng(5)), scenario.vision)
    # The long (60 mm) side runs along the box's y axis; image v points along world -Y.
    yaw = math.radians(yaw_deg)
    expected = math.atan2(-math.cos(yaw), -math.sin(yaw))
    difference = (blob.angle_rad - expected + math.pi / 2) % math.pi - math.pi / 2
    assert abs(difference) < math.radians(1.0)
    assert -math.pi / 2 <= blob.angle_rad < math.pi / 2
    assert blob.length_px / blob.width_px == pytest.approx(60.0 / 50.0, rel=0.03)


def test_red_hue_range_wraps_through_zero(scenario):
    hsv = np.array([[[175, 200, 200], [3, 200, 200], [90, 200, 200], [12, 200, 200]]], np.uint8)
    mask = hsv_mask(hsv, scenario.vision.colours["red"])
    assert mask[0].tolist() == [255, 255, 0, 0]
