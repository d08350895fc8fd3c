"""Calibration from the rendered plate, and its accuracy against pybullet ground truth.

`calibrate(scenario, rng)` renders the circle plate, detects and orders the circles, fits the
quadratic map and a homography, then measures both on test boxes at random poses across the field
of view (never on the calibration points). Ground truth (design circle positions, box poses) is
used here only to pair and score; the detector sees nothing but the image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil.config import Scenario
from hil.sim import calibration_scene as scene
from hil.sim.bodies import Client
from hil.units import m_to_mm, mm_to_m
from hil.vision.calibration import MODELS, Calibration, CalibrationError, Model
from hil.vision.detect import Blob, clean_mask, detect, find_blobs, otsu_mask
from hil.vision.rig import CameraRig

MIN_CIRCLE_AREA_SHARE = 0.3  # of the expected disc area: rejects specks, keeps every real disc
PAIRING_GATE_SHARE = 0.3  # of the circle spacing in pixels: a detection farther off is not that circle
BOX_GATE_PX = 10.0


@dataclass(frozen=True)
class AxisErrors:
    """Mean, maximum and standard deviation of |error| along one axis, mm."""

    mean_mm: float
    max_mm: float
    std_mm: float

    def to_json(self) -> dict:
        """`{"mean", "max", "std"}` in mm."""
        return {"mean": self.mean_mm, "max": self.max_mm, "std": self.std_mm}


@dataclass(frozen=True)
class ErrorTable:
    """The accuracy table in the method's form: |error| statistics in X and in Y over `points` points."""

    x: AxisErrors
    y: AxisErrors
    points: int

    @classmethod
    def from_residuals(cls, residual_mm) -> ErrorTable:
        """Statistics of the absolute residuals (N x 2, estimate minus truth, mm)."""
        absolute = np.abs(np.asarray(residual_mm, dtype=float))
        x, y = (AxisErrors(float(a.mean()), float(a.max()), float(a.std())) for a in absolute.T)
        return cls(x, y, len(absolute))

    def meets(self, *, mean_mm: float, max_mm: float) -> bool:
        """True when both axes are within the mean and max goals."""
        return all(a.mean_mm <= mean_mm and a.max_mm <= max_mm for a in (self.x, self.y))

    def to_json(self) -> dict:
        """`{"x": {...}, "y": {...}}` in mm."""
        return {"x": self.x.to_json(), "y": self.y.to_json()}


@dataclass(frozen=True)
class Pairs:
    """Pixel positions (N x 2) in the captured image paired with world X, Y in mm (N x 2)."""

    pixels_px: np.ndarray
    world_mm: np.ndarray


@dataclass(frozen=True)
class CalibrationResult:
    """The fitted map of the chosen model, its error table, and the other model's for comparison."""

    calibration: Calibration
    errors: ErrorTable
    compare: dict[Model, tuple[Calibration, ErrorTable]] = field(default_factory=dict)
    missed_test_boxes: int = 0

    def meets(self, *, mean_mm: float, max_mm: float) -> bool:
        """True when every test box was found and the chosen model is within the goals in X and Y."""
        return self.missed_test_boxes == 0 and self.errors.meets(mean_mm=mean_mm, max_mm=max_mm)


def error_table(calibration: Calibration, pairs: Pairs) -> ErrorTable:
    """The calibration's errors on the given pairs."""
    return ErrorTable.from_residuals(calibration.pixel_to_world_mm(pairs.pixels_px) - pairs.world_mm)


def fit_and_score(
    pairs: Pairs, tests: Pairs, *, model: Model, plane_z_m: float | None = None, missed: int = 0
) -> CalibrationResult:
    """Fit every model on `pairs`, score each on `tests`; `model` is the one reported first."""
    fitted = {name: Calibration.fit(name, pairs.pixels_px, pairs.world_mm, plane_z_m=plane_z_m) for name in MODELS}
    scored = {name: (cal, error_table(cal, tests)) for name, cal in fitted.items()}
    chosen, errors = scored.pop(model)
    return CalibrationResult(chosen, errors, scored, missed)


def calibrate_pairs(pairs: Pairs, *, model: Model) -> CalibrationResult:
    """Fit measured pairs (a real camera's CSV); the errors are the fit residuals on those pairs."""
    return fit_and_score(pairs, pairs, model=model)


def _plate_pairs(scenario: Scenario, rig: CameraRig, client: Client, rng: np.random.Generator):
    scene.add_belt(client, scenario)
    plate = scene.add_plate(client, scenario)
    pairs = plate_pairs(scenario, rig, client, plate, rng)
    scene.remove_bodies(client, plate.bodies)
    return pairs, plate


def calibrate(scenario: Scenario, rng: np.random.Generator, *, model: Model | None = None) -> CalibrationResult:
    """Calibrate from the rendered plate and score on `test_points` rendered test boxes."""
    rig = CameraRig(scenario.camera)
    client = Client.connect()
    try:
        pairs, plate = _plate_pairs(scenario, rig, client, rng)
        tests, missed = box_pairs(scenario, rig, client, rng)
    finally:
        client.disconnect()
    return fit_and_score(
        pairs, tests, model=model or scenario.vision.calibration.model, plane_z_m=plate.plane_z_m, missed=missed
    )


def plate_calibration(scenario: Scenario, rng: np.random.Generator, *, rig: CameraRig | None = None) -> Calibration:
    """Fit the scenario's model to the rendered plate only (no test boxes): what a cell does at start-up."""
    client = Client.connect()
    try:
        pairs, plate = _plate_pairs(scenario, rig or CameraRig(scenario.camera), client, rng)
    finally:
        client.disconnect()
    return Calibration.fit(scenario.vision.calibration.model, pairs.pixels_px, pairs.world_mm,
                           plane_z_m=plate.plane_z_m)


def scenario_calibration(scenario: Scenario, rng: np.random.Generator, *, rig: CameraRig | None = None) -> Calibration:
    """The map the cell uses: `vision.calibration.file` when the scenario names one, else a fresh plate
    fit (with `rig`, the cell's own camera, when given)."""
    path = scenario.vision.calibration.file
    return Calibration.load(path) if path is not None else plate_calibration(scenario, rng, rig=rig)


def detect_circles(image: np.ndarray, scenario: Scenario, *, min_area_px: float) -> list[Blob]:
    """Bright discs on the dark plate: Otsu, opening and closing, area filter; border blobs dropped."""
    vision = scenario.vision
    mask = clean_mask(otsu_mask(image), open_kernel_px=vision.open_kernel_px, close_kernel_px=vision.close_kernel_px)
    return [b for b in find_blobs(mask, min_area_px=min_area_px) if b.accepted]


def plate_pairs(
    scenario: Scenario, rig: CameraRig, client: Client, plate: scene.Plate, rng: np.random.Generator
) -> Pairs:
    """Detect the plate circles in one captured image and pair each with its design position."""
    cal = scenario.vision.calibration
    expected_px = rig.pixels_of(plate.circles_in_world_m)
    radius_m = float(mm_to_m(cal.circle_diameter_mm / 2.0))
    radius_px = np.linalg.norm(rig.pixels_of(plate.circles_in_world_m[:1] + [radius_m, 0, 0]) - expected_px[:1])
    circles = detect_circles(
        rig.capture(client, rng), scenario, min_area_px=MIN_CIRCLE_AREA_SHARE * math.pi * float(radius_px) ** 2
    )
    if len(circles) != len(expected_px):
        raise CalibrationError(f"plate: found {len(circles)} circles, expected {len(expected_px)}")
    spacing_px = float(np.linalg.norm(expected_px[1] - expected_px[0]))
    found = np.array([c.centroid_px for c in circles])
    order = _pair_nearest(expected_px, found, gate_px=PAIRING_GATE_SHARE * spacing_px)
    if order is None:
        raise CalibrationError("plate: the detected circles do not match the plate layout")
    return Pairs(found[order], m_to_mm(plate.circles_in_world_m[:, :2]))


def _pair_nearest(expected_px: np.ndarray, found_px: np.ndarray, *, gate_px: float) -> np.ndarray | None:
    # The design layout seen through the nominal camera orders the circles; a one-to-one nearest match
    # within the gate is unambiguous because the gate is well under half the spacing.
    distance = np.linalg.norm(expected_px[:, None, :] - found_px[None, :, :], axis=2)
    order = np.argmin(distance, axis=1)
    within = distance[np.arange(len(order)), order] <= gate_px
    return order if within.all() and len(set(order.tolist())) == len(order) else None


def box_pairs(scenario: Scenario, rig: CameraRig, client: Client, rng: np.random.Generator) -> tuple[Pairs, int]:
    """Detected centroids of `test_points` random boxes paired with their true positions, and the number
    of misses (a box not found, or found with the wrong colour label)."""
    cal = scenario.vision.calibration
    pixels, world, missed, placed = [], [], 0, 0
    while placed < cal.test_points:
        count = min(cal.boxes_per_frame, cal.test_points - placed)
        boxes = scene.add_test_boxes(client, scenario, rig.camera, rng, count)
        if not boxes:
            raise CalibrationError("no test box fits in the field of view")
        blobs = [b for b in detect(rig.capture(client, rng), scenario.vision) if b.accepted]
        truth_m = np.array([b.top_centre_in_world_m for b in boxes])
        for box, truth_px, truth in zip(boxes, rig.pixels_of(truth_m), truth_m):
            blob = _nearest_blob(blobs, truth_px)
            if blob is None or blob.colour != box.colour:
                missed += 1
                continue
            pixels.append(blob.centroid_px)
            world.append(m_to_mm(truth[:2]))
        scene.remove_bodies(client, [b.body for b in boxes])
        placed += len(boxes)
    return Pairs(np.array(pixels).reshape(-1, 2), np.array(world).reshape(-1, 2)), missed


def _nearest_blob(blobs: list[Blob], pixel: np.ndarray) -> Blob | None:
    distances = [float(np.hypot(*(np.asarray(b.centroid_px) - pixel))) for b in blobs]
    if not distances or min(distances) > BOX_GATE_PX:
        return None
    return blobs[int(np.argmin(distances))]
