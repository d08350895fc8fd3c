"""The quadratic least-squares map, the homography, JSON round trips and accuracy on rendered scenes."""

import math

import numpy as np
import pytest

from hil.config import load_scenario
from hil.sim import calibration_scene as scene
from hil.sim.bodies import Client, create_box
from hil.vision.calibration import (
    Calibration,
    CalibrationError,
    box_pose_in_world,
    fit_homography,
    fit_quadratic,
    quadratic_design,
)
from hil.vision.detect import detect
from hil.vision.evaluate import calibrate, scenario_calibration
from hil.vision.rig import CameraRig

KNOWN_A = np.array([2.1e-6, -1.3e-6, 7.0e-7, 0.5447, -0.0123, 275.4])
KNOWN_B = np.array([-8.0e-7, 1.9e-6, -4.4e-7, 0.0081, -0.5452, 330.2])


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


@pytest.fixture(scope="module")
def result(scenario):
    return calibrate(scenario, np.random.default_rng(scenario.seed))


def _grid_px(count: int = 7) -> np.ndarray:
    u, v = np.meshgrid(np.linspace(5.0, 635.0, count), np.linspace(5.0, 475.0, count))
    return np.column_stack([u.ravel(), v.ravel()])


def test_least_squares_recovers_known_quadratic_coefficients(scenario):
    pixels = _grid_px()
    world = quadratic_design(pixels) @ np.column_stack([KNOWN_A, KNOWN_B])
    fitted = fit_quadratic(pixels, world)
    np.testing.assert_allclose(fitted, np.vstack([KNOWN_A, KNOWN_B]), rtol=1e-9, atol=0.0)


def test_homography_fit_reproduces_a_known_homography():
    known = np.array([[0.545, 0.002, 275.0], [-0.001, -0.544, 330.0], [1e-6, -2e-6, 1.0]])
    pixels = _grid_px()
    mapped = np.column_stack([pixels, np.ones(len(pixels))]) @ known.T
    world_mm = mapped[:, :2] / mapped[:, 2:]
    calibration = Calibration("homography", fit_homography(pixels, world_mm), 0.0)
    np.testing.assert_allclose(calibration.pixel_to_world_mm(pixels), world_mm, atol=1e-4)


def test_collinear_pixels_cannot_determine_the_quadratic():
    u = np.linspace(0.0, 600.0, 12)
    pixels = np.column_stack([u, 0.5 * u + 20.0])
    with pytest.raises(CalibrationError, match="degenerate"):
        fit_quadratic(pixels, pixels * 0.5)


def test_fewer_than_six_pairs_are_refused():
    pixels = _grid_px()[:5]
    with pytest.raises(CalibrationError, match="at least 6"):
        fit_quadratic(pixels, pixels)


def test_calibration_survives_a_json_round_trip(tmp_path):
    pixels = _grid_px()
    world = quadratic_design(pixels) @ np.column_stack([KNOWN_A, KNOWN_B])
    for model in ("quadratic", "homography"):
        calibration = Calibration.fit(model, pixels, world, plane_z_m=0.11)
        calibration.save(tmp_path / f"{model}.json")
        loaded = Calibration.load(tmp_path / f"{model}.json")
        assert loaded.model == model and loaded.plane_z_m == pytest.approx(0.11)
        assert loaded.pixel_to_world(123.4, 321.0) == calibration.pixel_to_world(123.4, 321.0)


def test_pixel_to_world_answers_in_metres():
    pixels = _grid_px()
    world = quadratic_design(pixels) @ np.column_stack([KNOWN_A, KNOWN_B])
    calibration = Calibration.fit("quadratic", pixels, world)
    x_m, y_m = calibration.pixel_to_world(*pixels[10])
    assert (x_m, y_m) == pytest.approx(tuple(world[10] / 1000.0), abs=1e-12)


def test_plate_calibration_meets_the_accuracy_goal_on_random_test_boxes(scenario, result):
    goal = scenario.vision.calibration
    assert result.errors.points == goal.test_points >= 100
    assert result.missed_test_boxes == 0
    for axis in (result.errors.x, result.errors.y):
        assert axis.mean_mm <= goal.goal_mean_mm and axis.max_mm <= goal.goal_max_mm


def test_the_plate_fit_is_tight_on_its_own_circles(result):
    assert result.calibration.plane_z_m == pytest.approx(0.11)
    assert result.calibration.rms_fit_mm < 0.1


def test_a_belt_height_plate_misplaces_box_tops_by_parallax(scenario):
    belt = scenario.with_updates({"vision.calibration.plate_height": "belt", "vision.calibration.test_points": 36})
    errors = calibrate(belt, np.random.default_rng(0)).errors
    # Box tops are 10 mm nearer the camera than the plate: positions scale outward by 10/600.
    assert max(errors.x.max_mm, errors.y.max_mm) > 1.5
    assert min(errors.x.mean_mm, errors.y.mean_mm) > 0.5


def test_box_pose_in_world_recovers_position_and_yaw(scenario, result):
    rig = CameraRig(scenario.camera)
    client = Client.connect()
    try:
        scene.add_belt(client, scenario)
        create_box(client, size_m=(0.05, 0.06, 0.01), mass_kg=0.0, rgba=(0.9, 0.78, 0.12, 1.0),
                   position_m=(0.52, 0.15, 0.105), yaw_rad=math.radians(25.0))
        (blob,) = detect(rig.capture(client, np.random.default_rng(9)), scenario.vision)
    finally:
        client.disconnect()
    x_m, y_m, yaw_rad = box_pose_in_world(result.calibration, blob, size_xy_mm=(50.0, 60.0))
    assert math.dist((x_m, y_m), (0.52, 0.15)) < 0.001
    assert yaw_rad == pytest.approx(math.radians(25.0), abs=math.radians(1.0))


def test_scenario_calibration_loads_the_configured_file(scenario, result, tmp_path):
    path = tmp_path / "calibration.json"
    result.calibration.save(path)
    with_file = scenario.with_updates({"vision.calibration.file": str(path)})
    loaded = scenario_calibration(with_file, np.random.default_rng(0))
    np.testing.assert_array_equal(loaded.coefficients, result.calibration.coefficients)
