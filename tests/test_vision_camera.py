"""The overhead camera: projection against rendered pixels, image axes, and the imaging chain."""

import numpy as np
import pytest

from hil.config import load_scenario
from hil.sim import calibration_scene as scene
from hil.sim.bodies import Client
from hil.vision.detect import find_blobs, otsu_mask
from hil.vision.rig import CameraRig


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


@pytest.fixture(scope="module")
def plate_scene(scenario):
    client = Client.connect()
    scene.add_belt(client, scenario)
    plate = scene.add_plate(client, scenario)
    yield client, plate
    client.disconnect()


def _seg_centroids_px(seg: np.ndarray, bodies) -> np.ndarray:
    centroids = []
    for body in bodies:
        v, u = np.nonzero(seg == body)
        centroids.append((u.mean(), v.mean()))
    return np.array(centroids)


def test_projected_circle_centres_match_rendered_disc_centroids(scenario, plate_scene):
    client, plate = plate_scene
    rig = CameraRig(scenario.camera)
    frame = rig.render(client)
    discs = plate.bodies[-len(plate.circles_in_world_m) :]
    rendered = _seg_centroids_px(frame.seg, discs)
    offset_px = rendered - rig.camera.project(plate.circles_in_world_m)
    assert np.abs(offset_px).max() < 0.15  # binary rasterisation of a ~30 px disc
    assert np.abs(offset_px.mean(axis=0)).max() < 0.02  # no systematic principal-point error


def test_image_u_runs_along_world_x_and_v_along_minus_y(scenario):
    camera = CameraRig(scenario.camera).camera
    centre = np.array([0.45, 0.20, 0.11])
    u0, v0 = camera.project(centre)[0]
    u_x, v_x = camera.project(centre + [0.05, 0.0, 0.0])[0]
    u_y, v_y = camera.project(centre + [0.0, 0.05, 0.0])[0]
    assert u_x - u0 > 50.0 and abs(v_x - v0) < 1e-9
    assert v_y - v0 < -50.0 and abs(u_y - u0) < 1e-9


def test_world_from_camera_sits_at_scenario_position_looking_down(scenario):
    pose = CameraRig(scenario.camera).camera.world_from_camera
    np.testing.assert_allclose(pose[:3, 3], [0.45, 0.20, 0.70], atol=1e-12)
    np.testing.assert_allclose(pose[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-12)


def test_unproject_inverts_project_on_a_plane(scenario):
    camera = CameraRig(scenario.camera).camera
    points = np.array([[0.40, 0.15, 0.11], [0.55, 0.28, 0.11], [0.31, 0.09, 0.11]])
    np.testing.assert_allclose(camera.unproject_to_plane(camera.project(points), 0.11), points, atol=1e-12)


def test_lens_distortion_moves_circles_where_distort_pixels_predicts(scenario):
    strong = scenario.with_updates({"camera.distortion.k1": -0.3, "camera.noise_std": 0.0, "camera.jpeg_quality": 100})
    client = Client.connect()
    try:
        scene.add_belt(client, strong)
        plate = scene.add_plate(client, strong)
        rig = CameraRig(strong.camera)
        image = rig.imaging.distort(rig.render(client).rgb)
    finally:
        client.disconnect()
    found = np.array([b.centroid_px for b in find_blobs(otsu_mask(image), min_area_px=100)])
    predicted = rig.pixels_of(plate.circles_in_world_m)
    ideal = rig.camera.project(plate.circles_in_world_m)
    nearest = np.linalg.norm(predicted[:, None] - found[None], axis=2).argmin(axis=1)
    offset_px = found[nearest] - predicted
    assert len(found) == len(predicted)
    assert np.linalg.norm(predicted - ideal, axis=1).max() > 5.0
    assert np.abs(offset_px).max() < 0.4  # rasterised twice: render, then resampled through the lens
    assert np.abs(offset_px.mean(axis=0)).max() < 0.05


def test_sensor_noise_is_reproducible_from_the_seed(scenario, plate_scene):
    client, _ = plate_scene
    rig = CameraRig(scenario.camera)
    first = rig.capture(client, np.random.default_rng(7))
    again = rig.capture(client, np.random.default_rng(7))
    other = rig.capture(client, np.random.default_rng(8))
    assert np.array_equal(first, again)
    assert not np.array_equal(first, other)


def test_exposure_gain_scales_and_clips(scenario):
    rig = CameraRig(scenario.camera.model_copy(update={"noise_std": 0.0}))
    grey = np.full((4, 4, 3), 100, np.uint8)
    rng = np.random.default_rng(0)
    assert np.all(rig.imaging.expose(grey, rng, exposure_gain=1.5) == 150)
    assert np.all(rig.imaging.expose(grey, rng, exposure_gain=3.0) == 255)


def test_sensor_noise_has_the_scenario_standard_deviation(scenario):
    rig = CameraRig(scenario.camera)
    flat = np.full((200, 200, 3), 128, np.uint8)
    noisy = rig.imaging.expose(flat, np.random.default_rng(0)).astype(float)
    assert noisy.std() == pytest.approx(scenario.camera.noise_std, rel=0.05)


def test_jpeg_round_trip_is_lossy_but_close(scenario, plate_scene):
    client, _ = plate_scene
    rig = CameraRig(scenario.camera)
    rgb = rig.render(client).rgb
    compressed = rig.imaging.compress(rgb)
    difference = np.abs(compressed.astype(int) - rgb.astype(int))
    assert compressed.shape == rgb.shape and compressed.dtype == np.uint8
    assert 0.0 < difference.mean() < 3.0
