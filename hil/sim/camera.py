"""The fixed overhead camera: pinhole model, pose, and headless rendering with pybullet's TinyRenderer.

Camera frame (OpenCV convention): x along image u (right), y along image v (down), z along the
optical axis. At `yaw_deg = 0` the camera looks straight down with u along world +X and v along
world -Y, so the image reads like a map of the robot frame. Pixel (u, v) = (0, 0) is the centre of
the top-left pixel. The rendered image is the ideal pinhole image; lens distortion, noise, exposure
and JPEG are applied afterwards by `hil.vision.imaging`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import pybullet as p

from hil.config import CameraConfig
from hil.sim.bodies import Client
from hil.units import deg_to_rad, mm_to_m

NEAR_M = 0.05
FAR_M = 3.0

# Light from the camera side: top faces are lit, vertical faces get only the ambient share.
LIGHT_DIRECTION = (0.0, 0.0, 1.0)
LIGHT_AMBIENT = 0.2
LIGHT_DIFFUSE = 0.8
LIGHT_SPECULAR = 0.0

# The floor. The world does not draw it where the camera looks (TinyRenderer's cost grows with every
# pixel a face covers, and the floor covers most of the image); an evenly lit plane with no shadows
# is one flat colour, so the camera paints the pixels that no body covers in that colour instead.
FLOOR_RGBA = (0.55, 0.55, 0.52, 1.0)

# OpenGL's camera looks along -z with y up; the OpenCV camera looks along +z with y down.
_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (square pixels, no skew)."""

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    width_px: int
    height_px: int

    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Frame:
    """One rendered image: RGB uint8 (H x W x 3) and pybullet's segmentation mask (body id per pixel,
    -1 for the floor)."""

    rgb: np.ndarray
    seg: np.ndarray


@dataclass(frozen=True)
class Window:
    """A rectangle of the image: first column and row, width and height (pixels)."""

    u0: int
    v0: int
    width: int
    height: int

    @staticmethod
    def clipped(u0: int, v0: int, u1: int, v1: int, image: Window) -> Window | None:
        """Columns u0..u1 and rows v0..v1 (ends excluded) cut to `image`, of even width; None when nothing
        is left."""
        u0, v0 = max(u0, image.u0), max(v0, image.v0)
        u1, v1 = min(u1, image.u0 + image.width), min(v1, image.v0 + image.height)
        return Window(u0, v0, u1 - u0, v1 - v0).even_width(image) if u1 > u0 and v1 > v0 else None

    def even_width(self, image: Window) -> Window:
        """The window one column wider when its width is odd (on the right, or on the left at the edge of
        `image`, whose width is even): TinyRenderer shades an odd-width drawing unlike the whole image."""
        if self.width % 2 == 0:
            return self
        u0 = self.u0 if self.u0 + self.width < image.u0 + image.width else self.u0 - 1
        return Window(u0, self.v0, self.width + 1, self.height)

    def overlaps(self, other: Window) -> bool:
        """True when the two share a pixel."""
        return (self.u0 < other.u0 + other.width and other.u0 < self.u0 + self.width
                and self.v0 < other.v0 + other.height and other.v0 < self.v0 + self.height)

    def around(self, other: Window) -> Window:
        """The smallest window that holds both."""
        u0, v0 = min(self.u0, other.u0), min(self.v0, other.v0)
        u1 = max(self.u0 + self.width, other.u0 + other.width)
        v1 = max(self.v0 + self.height, other.v0 + other.height)
        return Window(u0, v0, u1 - u0, v1 - v0)


@dataclass(frozen=True)
class MovingRegion:
    """A part of the scene that moves during an exposure (the running belt and what it carries): the corners
    of its footprint at the height of what moves on it (world frame, m) and its velocity (world frame, m/s)."""

    corners_m: tuple[tuple[float, float, float], ...]
    velocity_m_s: tuple[float, float, float]


@dataclass(frozen=True)
class Backdrop:
    """Bodies that never move (`bodies`, their ids), drawn once: their visual shapes (body, link, shape,
    colour) and the drawing (RGB, depth buffer, segmentation mask). A frame then draws only the other bodies and
    keeps the nearer surface per pixel -- TinyRenderer's cost grows with every pixel a face covers,
    and the still belt and pallet cover much of the view."""

    shapes: tuple[tuple[int, int, int, tuple[float, ...]], ...]
    rgb: np.ndarray
    depth: np.ndarray
    seg: np.ndarray
    bodies: frozenset[int]


def _visible_shapes(client: Client, body_ids) -> tuple[tuple[int, int, int, tuple[float, ...]], ...]:
    """(body, link, shape index within the link, rgba) of every drawn visual shape of the bodies."""
    shapes = []
    for body in body_ids:
        per_link: dict[int, int] = {}
        for row in p.getVisualShapeData(body, physicsClientId=client.id):
            link, rgba = row[1], tuple(row[7])
            index = per_link[link] = per_link.get(link, -1) + 1
            if rgba[3] > 0.0:
                shapes.append((body, link, index, rgba))
    return tuple(shapes)


def _drawn_shape_corners_m(client: Client, still_bodies: frozenset[int]) -> list[np.ndarray] | None:
    """Per drawn visual shape of the bodies other than `still_bodies`, the corners (8 x 3, world m) of the
    box that holds it; None when one of them is a mesh or a plane (no extent to bound)."""
    cid = client.id
    shapes = []
    for index in range(p.getNumBodies(physicsClientId=cid)):
        body = p.getBodyUniqueId(index, physicsClientId=cid)
        if body in still_bodies:
            continue
        frames: dict[int, tuple] = {}
        for row in p.getVisualShapeData(body, physicsClientId=cid):
            link, kind, dims, offset, turn, rgba = row[1], row[2], row[3], row[5], row[6], row[7]
            if rgba[3] <= 0.0:
                continue
            half = _half_extents_m(kind, dims)
            if half is None:
                return None
            if link not in frames:
                frames[link] = _link_frame(cid, body, link)
            position, orientation = p.multiplyTransforms(*frames[link], offset, turn)
            rotation = np.reshape(p.getMatrixFromQuaternion(orientation), (3, 3))
            shapes.append(np.asarray(position) + (_CUBE_SIGNS * half) @ rotation.T)
    return shapes


# The eight corners of a unit cube about the origin, as signs.
_CUBE_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def _half_extents_m(kind: int, dims) -> np.ndarray | None:
    """Half extents of the box around a primitive visual shape in its own frame; None for a mesh or a plane."""
    if kind == p.GEOM_BOX:
        return 0.5 * np.asarray(dims[:3], dtype=float)
    if kind == p.GEOM_SPHERE:
        return np.full(3, float(dims[0]))
    if kind in (p.GEOM_CYLINDER, p.GEOM_CAPSULE):
        length, radius = float(dims[0]), float(dims[1])
        return np.array([radius, radius, length / 2.0 + (radius if kind == p.GEOM_CAPSULE else 0.0)])
    return None


def _link_frame(cid: int, body: int, link: int) -> tuple:
    """(position, orientation) of a link's URDF frame in the world, the frame visual shapes are given in (a
    base's pose is its centre of mass's)."""
    if link >= 0:
        state = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=cid)
        return state[4], state[5]
    position, orientation = p.getBasePositionAndOrientation(body, physicsClientId=cid)
    inertial = p.getDynamicsInfo(body, -1, physicsClientId=cid)
    return p.multiplyTransforms(position, orientation, *p.invertTransform(inertial[3], inertial[4]))


def _merged(windows: list[Window], image: Window) -> list[Window]:
    """The windows (of `image`) with every overlapping pair replaced by the rectangle around both (of even
    width), until none overlap."""
    merged: list[Window] = []
    for window in windows:
        while (hit := next((w for w in merged if w.overlaps(window)), None)) is not None:
            merged.remove(hit)
            window = window.around(hit).even_width(image)
        merged.append(window)
    return merged


@contextmanager
def _hidden(client: Client, shapes) -> Iterator[None]:
    """Shapes made fully transparent (TinyRenderer skips them) for the duration of the block."""
    for body, link, index, _ in shapes:
        p.changeVisualShape(body, link, shapeIndex=index, rgbaColor=(0, 0, 0, 0), physicsClientId=client.id)
    try:
        yield
    finally:
        for body, link, index, rgba in shapes:
            p.changeVisualShape(body, link, shapeIndex=index, rgbaColor=rgba, physicsClientId=client.id)


def intrinsics_from_config(camera: CameraConfig) -> Intrinsics:
    """Intrinsics that match pybullet's projection for the scenario's vertical field of view."""
    fy = (camera.height_px / 2.0) / math.tan(deg_to_rad(camera.fov_deg) / 2.0)
    # TinyRenderer samples at integer viewport coordinates and flips rows as (H - 1 - y): the optical axis
    # lands on u = W/2, v = H/2 - 1 in pixel-centre coordinates (measured to 0.01 px on rendered discs).
    return Intrinsics(fy, fy, camera.width_px / 2.0, camera.height_px / 2.0 - 1.0, camera.width_px, camera.height_px)


def lit_rgb(rgba) -> np.ndarray:
    """The colour (uint8 RGB) TinyRenderer gives a face of colour `rgba` that faces straight up."""
    light = np.asarray(LIGHT_DIRECTION, dtype=float) / np.linalg.norm(LIGHT_DIRECTION)
    intensity = LIGHT_AMBIENT + LIGHT_DIFFUSE * max(0.0, float(light[2]))
    return np.floor(np.asarray(rgba[:3], dtype=float) * 255.0 * intensity).astype(np.uint8)


def world_from_camera(camera: CameraConfig) -> np.ndarray:
    """4x4 pose of the camera frame in the world frame (metres)."""
    yaw = deg_to_rad(camera.yaw_deg)
    x_axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    z_axis = np.array([0.0, 0.0, -1.0])
    y_axis = np.cross(z_axis, x_axis)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x_axis, y_axis, z_axis])
    pose[:3, 3] = mm_to_m(np.array(camera.position_mm))
    return pose


class Camera:
    """The scenario camera: projects world points to ideal pixels and renders any pybullet client."""

    def __init__(self, config: CameraConfig):
        self.config = config
        self.intrinsics = intrinsics_from_config(config)
        self.world_from_camera = world_from_camera(config)
        self.camera_from_world = np.linalg.inv(self.world_from_camera)
        gl_view = _GL_FROM_CV @ self.camera_from_world
        self._view = gl_view.T.reshape(-1).tolist()  # pybullet takes column-major 4x4 matrices
        self._floor_rgb = lit_rgb(FLOOR_RGBA)
        self._projection = p.computeProjectionMatrixFOV(
            fov=config.fov_deg, aspect=config.width_px / config.height_px, nearVal=NEAR_M, farVal=FAR_M
        )

    def project(self, points_in_world_m) -> np.ndarray:
        """Ideal (undistorted) pixel coordinates (N x 2) of world points (N x 3, metres)."""
        points = np.atleast_2d(np.asarray(points_in_world_m, dtype=float))
        in_camera = points @ self.camera_from_world[:3, :3].T + self.camera_from_world[:3, 3]
        k = self.intrinsics
        u = k.fx_px * in_camera[:, 0] / in_camera[:, 2] + k.cx_px
        v = k.fy_px * in_camera[:, 1] / in_camera[:, 2] + k.cy_px
        return np.column_stack([u, v])

    def unproject_to_plane(self, pixels_px, plane_z_m: float) -> np.ndarray:
        """World points (N x 3) where the rays through ideal pixels (N x 2) meet the plane z = plane_z_m."""
        pixels = np.atleast_2d(np.asarray(pixels_px, dtype=float))
        k = self.intrinsics
        rays = np.column_stack(
            [(pixels[:, 0] - k.cx_px) / k.fx_px, (pixels[:, 1] - k.cy_px) / k.fy_px, np.ones(len(pixels))]
        )
        rays_in_world = rays @ self.world_from_camera[:3, :3].T
        origin = self.world_from_camera[:3, 3]
        scale = (plane_z_m - origin[2]) / rays_in_world[:, 2]
        return origin + rays_in_world * scale[:, None]

    def render(self, client: Client, *, backdrop: Backdrop | None = None) -> Frame:
        """Render the client's scene headless (TinyRenderer): RGB and segmentation mask. With a
        `backdrop` (from `backdrop()`), only the bodies it does not hold are drawn, over it."""
        if backdrop is None:
            rgb, _, seg = self._draw(client)
            self._paint_floor(rgb, seg)
            return Frame(rgb=rgb, seg=seg)
        out_rgb, out_seg = backdrop.rgb.copy(), backdrop.seg.copy()
        windows = self._windows(client, backdrop.bodies)
        if not windows:
            return Frame(rgb=out_rgb, seg=out_seg)  # nothing but the backdrop in view
        with _hidden(client, backdrop.shapes):
            drawings = [(window, self._draw(client, window)) for window in windows]
        # Per pixel the nearer surface wins, as it does inside one drawing.
        for window, (rgb, depth, seg) in drawings:
            rows, cols = slice(window.v0, window.v0 + window.height), slice(window.u0, window.u0 + window.width)
            nearer = depth < backdrop.depth[rows, cols]
            np.copyto(out_rgb[rows, cols], rgb, where=nearer[:, :, None])
            np.copyto(out_seg[rows, cols], seg, where=nearer)
        return Frame(rgb=out_rgb, seg=out_seg)

    def _windows(self, client: Client, still_bodies: frozenset[int]) -> list[Window]:
        """Rectangles of the image, none overlapping, that hold every pixel a visual shape of the bodies other
        than `still_bodies` can cover (a pixel's margin): TinyRenderer's cost grows with the pixels it draws.
        The whole image when a shape may come near the camera or is a mesh, or the image width is odd."""
        full = Window(0, 0, self.config.width_px, self.config.height_px)
        shapes = _drawn_shape_corners_m(client, still_bodies)
        if shapes is None or full.width % 2:
            return [full]
        windows = []
        for corners in shapes:
            in_camera_z = corners @ self.camera_from_world[2, :3] + self.camera_from_world[2, 3]
            if in_camera_z.min() <= NEAR_M:
                return [full]
            uv = self.project(corners)
            (u0, v0), (u1, v1) = np.floor(uv.min(axis=0)) - 1, np.ceil(uv.max(axis=0)) + 2
            window = Window.clipped(int(u0), int(v0), int(u1), int(v1), full)
            if window is not None:
                windows.append(window)
        return _merged(windows, full)

    def backdrop(self, client: Client, body_ids: Sequence[int]) -> Backdrop:
        """The bodies that never move drawn alone, once, for `render(backdrop=...)`."""
        cid = client.id
        others = [p.getBodyUniqueId(i, physicsClientId=cid) for i in range(p.getNumBodies(physicsClientId=cid))]
        with _hidden(client, _visible_shapes(client, [b for b in others if b not in body_ids])):
            rgb, depth, seg = self._draw(client)
        self._paint_floor(rgb, seg)
        return Backdrop(shapes=_visible_shapes(client, body_ids), rgb=rgb, depth=depth, seg=seg,
                        bodies=frozenset(body_ids))

    def _paint_floor(self, rgb: np.ndarray, seg: np.ndarray) -> None:
        np.copyto(rgb, self._floor_rgb, where=(seg < 0)[:, :, None])

    def _draw(self, client: Client, window: Window | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """RGB, depth buffer and segmentation mask of the whole image, or of `window` of it."""
        width, height = self.config.width_px, self.config.height_px
        projection = self._projection
        if window is not None:
            projection = self._window_projection(window)
            width, height = window.width, window.height
        _, _, rgba, depth, seg = p.getCameraImage(
            width,
            height,
            viewMatrix=self._view,
            projectionMatrix=projection,
            renderer=p.ER_TINY_RENDERER,
            lightDirection=LIGHT_DIRECTION,
            lightAmbientCoeff=LIGHT_AMBIENT,
            lightDiffuseCoeff=LIGHT_DIFFUSE,
            lightSpecularCoeff=LIGHT_SPECULAR,
            shadow=0,
            physicsClientId=client.id,
        )
        rgb = np.ascontiguousarray(np.reshape(rgba, (height, width, 4))[:, :, :3], dtype=np.uint8)
        return (rgb, np.reshape(depth, (height, width)),
                np.reshape(seg, (height, width)).astype(np.int32, copy=False))

    def _window_projection(self, window: Window) -> list[float]:
        """The projection that draws `window` of the image as an image of its own, pixel for pixel: clip space
        scaled and shifted so that the window's columns and rows land where TinyRenderer samples them
        (viewport x = column, y = H - 1 - row)."""
        full_w, full_h = self.config.width_px, self.config.height_px
        w, h = window.width, window.height
        bottom = full_h - h - window.v0  # the window's lowest viewport row
        shift = np.eye(4)
        shift[0, 0], shift[0, 3] = full_w / w, (full_w - 2.0 * window.u0 - w) / w
        shift[1, 1], shift[1, 3] = full_h / h, (full_h - 2.0 * bottom - h) / h
        full = np.asarray(self._projection, dtype=float).reshape(4, 4).T  # pybullet's lists are column-major
        return (shift @ full).T.reshape(-1).tolist()

    def floor_footprint_xy_m(self, margin_m: float = 0.01) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the floor (z = 0) the image can show, widened by `margin_m`."""
        width, height = self.config.width_px, self.config.height_px
        corners_px = [(-0.5, -0.5), (width - 0.5, -0.5), (-0.5, height - 0.5), (width - 0.5, height - 0.5)]
        corners_m = self.unproject_to_plane(corners_px, 0.0)
        (x0, y0), (x1, y1) = corners_m[:, :2].min(axis=0), corners_m[:, :2].max(axis=0)
        return float(x0 - margin_m), float(x1 + margin_m), float(y0 - margin_m), float(y1 + margin_m)


def render_overview(client: Client, *, target_m, distance_m: float, yaw_deg: float, pitch_deg: float,
                    width_px: int = 960, height_px: int = 640, fov_deg: float = 40.0) -> np.ndarray:
    """An oblique picture of the scene (RGB uint8) for documentation, from an orbit around `target_m`
    (of a `World(..., whole_floor=True)`: a plain world leaves the floor under the camera undrawn)."""
    view = p.computeViewMatrixFromYawPitchRoll(target_m, distance_m, yaw_deg, pitch_deg, 0.0, 2,
                                               physicsClientId=client.id)
    projection = p.computeProjectionMatrixFOV(fov_deg, width_px / height_px, 0.05, 10.0, physicsClientId=client.id)
    _, _, rgba, _, _ = p.getCameraImage(width_px, height_px, viewMatrix=view, projectionMatrix=projection,
                                        renderer=p.ER_TINY_RENDERER, lightDirection=LIGHT_DIRECTION, shadow=1,
                                        physicsClientId=client.id)
    return np.ascontiguousarray(np.reshape(rgba, (height_px, width_px, 4))[:, :, :3], dtype=np.uint8)
