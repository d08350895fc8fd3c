"""A camera-only scene for calibration and its evaluation: belt plane, circle plate, test boxes.

Everything is static (mass 0): nothing needs stepping, and the pybullet poses are the ground truth.
The plate is a dark slab with white discs whose top faces lie exactly on the calibration plane
(the box top or the belt top, from the scenario). Test boxes are dropped in at random poses where
they are wholly in view and do not overlap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from hil.config import Scenario
from hil.sim.bodies import Client, create_box
from hil.sim.camera import Camera
from hil.units import mm_to_m

BELT_RGBA = (0.25, 0.25, 0.25, 1.0)
PLATE_RGBA = (0.04, 0.04, 0.04, 1.0)
CIRCLE_RGBA = (0.95, 0.95, 0.95, 1.0)
PLATE_MARGIN_SPACINGS = 1.0  # plate margin around the outer circles, in circle spacings
DISC_THICKNESS_M = 0.0002  # how far the disc tops stand above the slab or the belt
DISC_SEGMENTS = 96
BELT_SIZE_M = 1.5
BELT_THICKNESS_M = 0.01
IN_VIEW_MARGIN_PX = 6.0
BOX_GAP_M = 0.005
PLACEMENT_ATTEMPTS = 500


@dataclass(frozen=True)
class Plate:
    """The circle plate: body ids and the circle centres on the calibration plane, row by row.

    Row 0 has the largest Y; within a row, X increases. Circle (row r, col c) is entry r * cols + c.
    """

    bodies: tuple[int, ...]
    circles_in_world_m: np.ndarray
    plane_z_m: float


@dataclass(frozen=True)
class PlacedBox:
    """A box placed for evaluation: its body, colour name and true top-face centre."""

    body: int
    colour: str
    top_centre_in_world_m: tuple[float, float, float]


def belt_top_z_m(scenario: Scenario) -> float:
    """Height of the belt surface."""
    return float(mm_to_m(scenario.conveyor.top_z_mm))


def box_top_z_m(scenario: Scenario) -> float:
    """Height of the top face of a box lying on the belt."""
    return belt_top_z_m(scenario) + float(mm_to_m(scenario.boxes.size_mm[2]))


def plate_plane_z_m(scenario: Scenario) -> float:
    """Height of the circles' top faces: the box top, or just above the belt for `plate_height = "belt"`."""
    if scenario.vision.calibration.plate_height == "box_top":
        return box_top_z_m(scenario)
    return belt_top_z_m(scenario) + DISC_THICKNESS_M


def add_belt(client: Client, scenario: Scenario) -> int:
    """A flat dark belt surface under the whole field of view, top at the belt height."""
    centre = mm_to_m(np.array(scenario.camera.position_mm[:2]))
    z = belt_top_z_m(scenario) - BELT_THICKNESS_M / 2.0
    size = (BELT_SIZE_M, BELT_SIZE_M, BELT_THICKNESS_M)
    return create_box(client, size_m=size, mass_kg=0.0, rgba=BELT_RGBA, position_m=(*centre, z))


def plate_circles_m(scenario: Scenario) -> np.ndarray:
    """Design positions (N x 3) of the plate circles, centred under the camera, in `Plate` order."""
    cal = scenario.vision.calibration
    spacing = float(mm_to_m(cal.spacing_mm))
    centre = mm_to_m(np.array(scenario.camera.position_mm[:2]))
    cols = (np.arange(cal.plate_cols) - (cal.plate_cols - 1) / 2.0) * spacing
    rows = ((cal.plate_rows - 1) / 2.0 - np.arange(cal.plate_rows)) * spacing
    y, x = np.meshgrid(rows, cols, indexing="ij")
    z = np.full(x.size, plate_plane_z_m(scenario))
    return np.column_stack([centre[0] + x.ravel(), centre[1] + y.ravel(), z])


def add_plate(client: Client, scenario: Scenario) -> Plate:
    """The circle plate on the belt: white discs with their tops on the calibration plane, on a dark slab
    that lifts them there (no slab when the discs lie on the belt itself)."""
    cal = scenario.vision.calibration
    circles = plate_circles_m(scenario)
    plane_z = plate_plane_z_m(scenario)
    slab_top = plane_z - DISC_THICKNESS_M
    bodies = []
    if slab_top > belt_top_z_m(scenario) + 1e-9:
        bodies.append(_add_slab(client, scenario, circles, slab_top))
    disc = _disc_shape(client, float(mm_to_m(cal.circle_diameter_mm)) / 2.0)
    for position in circles:
        body = p.createMultiBody(baseVisualShapeIndex=disc, basePosition=tuple(position), physicsClientId=client.id)
        bodies.append(body)
    return Plate(bodies=tuple(bodies), circles_in_world_m=circles, plane_z_m=plane_z)


def _disc_shape(client: Client, radius_m: float) -> int:
    # A flat triangle fan with upward normals: pybullet's cylinder smooths its cap normals into the
    # sides, which renders the disc as a radial gradient and shrinks the thresholded blob.
    angles = np.linspace(0.0, 2.0 * math.pi, DISC_SEGMENTS, endpoint=False)
    rim = [(radius_m * math.cos(a), radius_m * math.sin(a), 0.0) for a in angles]
    vertices = [(0.0, 0.0, 0.0), *rim]
    indices = [i for k in range(DISC_SEGMENTS) for i in (0, 1 + k, 1 + (k + 1) % DISC_SEGMENTS)]
    return p.createVisualShape(
        p.GEOM_MESH,
        vertices=vertices,
        indices=indices,
        normals=[(0.0, 0.0, 1.0)] * len(vertices),
        rgbaColor=CIRCLE_RGBA,
        physicsClientId=client.id,
    )


def _add_slab(client: Client, scenario: Scenario, circles: np.ndarray, top_z_m: float) -> int:
    cal = scenario.vision.calibration
    spacing = float(mm_to_m(cal.spacing_mm))
    border = 2.0 * PLATE_MARGIN_SPACINGS * spacing
    size_x = (cal.plate_cols - 1) * spacing + border
    size_y = (cal.plate_rows - 1) * spacing + border
    bottom_z = belt_top_z_m(scenario)
    centre = (*circles[:, :2].mean(axis=0), (top_z_m + bottom_z) / 2.0)
    size = (size_x, size_y, top_z_m - bottom_z)
    return create_box(client, size_m=size, mass_kg=0.0, rgba=PLATE_RGBA, position_m=centre)


def remove_bodies(client: Client, bodies) -> None:
    """Take bodies out of the scene."""
    for body in bodies:
        p.removeBody(body, physicsClientId=client.id)


def add_test_boxes(
    client: Client, scenario: Scenario, camera: Camera, rng: np.random.Generator, count: int
) -> list[PlacedBox]:
    """Up to `count` boxes at random positions and yaws, each wholly in view and clear of the others."""
    placed: list[PlacedBox] = []
    for _ in range(count):
        pose = _free_pose(scenario, camera, rng, placed)
        if pose is None:
            break
        placed.append(_add_box(client, scenario, rng, pose))
    return placed


def _box_corners_m(scenario: Scenario, x: float, y: float, yaw: float) -> np.ndarray:
    half_x, half_y = (float(mm_to_m(s)) / 2.0 for s in scenario.boxes.size_mm[:2])
    local = np.array([[half_x, half_y], [-half_x, half_y], [-half_x, -half_y], [half_x, -half_y]])
    rotation = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    xy = np.array([x, y]) + local @ rotation.T
    return np.vstack([np.column_stack([xy, np.full(4, z)]) for z in (belt_top_z_m(scenario), box_top_z_m(scenario))])


def _in_view(camera: Camera, points_m: np.ndarray) -> bool:
    pixels = camera.project(points_m)
    limits = np.array([camera.config.width_px - 1, camera.config.height_px - 1]) - IN_VIEW_MARGIN_PX
    return bool(np.all(pixels >= IN_VIEW_MARGIN_PX) and np.all(pixels <= limits))


def _free_pose(scenario: Scenario, camera: Camera, rng: np.random.Generator, placed: list[PlacedBox]):
    # Rejection sampling over the footprint of the image on the box-top plane.
    corners_px = [[0, 0], [camera.config.width_px - 1, camera.config.height_px - 1]]
    low, high = np.sort(camera.unproject_to_plane(corners_px, box_top_z_m(scenario))[:, :2], axis=0)
    diagonal = float(mm_to_m(math.hypot(*scenario.boxes.size_mm[:2])))
    for _ in range(PLACEMENT_ATTEMPTS):
        x, y = rng.uniform(low, high)
        yaw = float(rng.uniform(-math.pi, math.pi))
        clear = all(math.dist((x, y), b.top_centre_in_world_m[:2]) > diagonal + BOX_GAP_M for b in placed)
        if clear and _in_view(camera, _box_corners_m(scenario, x, y, yaw)):
            return float(x), float(y), yaw
    return None


def _add_box(client: Client, scenario: Scenario, rng: np.random.Generator, pose) -> PlacedBox:
    x, y, yaw = pose
    colour = scenario.boxes.colours[int(rng.integers(len(scenario.boxes.colours)))]
    sx, sy, sz = (float(mm_to_m(s)) for s in scenario.boxes.size_mm)
    size = (sx, sy, sz)
    centre_z = belt_top_z_m(scenario) + size[2] / 2.0
    r, g, b = colour.rgb
    rgba = (r / 255.0, g / 255.0, b / 255.0, 1.0)
    body = create_box(client, size_m=size, mass_kg=0.0, rgba=rgba, position_m=(x, y, centre_z), yaw_rad=yaw)
    position, _ = p.getBasePositionAndOrientation(body, physicsClientId=client.id)
    top = (position[0], position[1], position[2] + size[2] / 2.0)
    return PlacedBox(body=body, colour=colour.name, top_centre_in_world_m=top)
