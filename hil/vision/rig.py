"""The scenario camera as the cell sees it: a pybullet render followed by the imaging chain.

This is where the simulated camera meets OpenCV; detection and calibration never import it.
"""

from __future__ import annotations

import cv2
import numpy as np

from hil.config import CameraConfig
from hil.sim.bodies import Client
from hil.sim.camera import Backdrop, Camera, Frame, MovingRegion
from hil.vision.imaging import Imaging


class CameraRig:
    """Renders any pybullet client from the scenario camera and applies motion blur, lens, exposure, noise
    and JPEG."""

    def __init__(self, config: CameraConfig):
        self.camera = Camera(config)
        self.imaging = Imaging(config, self.camera.intrinsics.matrix())
        # Plant faults: a covered lens or dead sensor, a wrong exposure, a camera knocked sideways.
        self.blackout = False
        self.exposure_gain: float | None = None
        self.shift_u_px = 0.0

    def render(self, client: Client, *, backdrop: Backdrop | None = None) -> Frame:
        """The ideal frame (RGB and segmentation mask): ground truth, for evaluation only."""
        return self.camera.render(client, backdrop=backdrop)

    def capture(self, client: Client, rng: np.random.Generator, *, exposure_gain: float | None = None,
                backdrop: Backdrop | None = None, moving: MovingRegion | None = None) -> np.ndarray:
        """The image the detector gets (RGB uint8, H x W x 3), noise drawn from `rng`; a `backdrop`
        of the scene's still bodies saves drawing them (the image is the same). What lies in the `moving`
        region is blurred by its travel during `camera.exposure_ms`, centred on the rendered pose: the
        frame's time is the middle of the exposure."""
        rgb = self.render(client, backdrop=backdrop).rgb
        if moving is not None:
            rgb = self.motion_blurred(rgb, moving)
        if self.blackout:
            rgb = np.zeros_like(rgb)
        elif self.shift_u_px:
            rgb = _shifted(rgb, self.shift_u_px)
        gain = self.exposure_gain if exposure_gain is None else exposure_gain
        return self.imaging.apply(rgb, rng, exposure_gain=gain)

    def blur_px(self, moving: MovingRegion) -> np.ndarray:
        """The image travel (du, dv px) of what moves in `moving` during one exposure, at the region's height."""
        travel_m = np.asarray(moving.velocity_m_s, dtype=float) * (self.camera.config.exposure_ms / 1000.0)
        centre_m = np.mean(np.asarray(moving.corners_m, dtype=float), axis=0)
        start_px, end_px = self.camera.project([centre_m - travel_m / 2.0, centre_m + travel_m / 2.0])
        return end_px - start_px

    def motion_blurred(self, rgb: np.ndarray, moving: MovingRegion) -> np.ndarray:
        """The ideal frame with the `moving` region blurred along its image motion during the exposure."""
        blur_px = self.blur_px(moving)
        if float(np.hypot(*blur_px)) < _MIN_BLUR_PX:
            return rgb
        blurred = cv2.filter2D(rgb.astype(np.float32), -1, line_kernel(blur_px), borderType=cv2.BORDER_REPLICATE)
        np.rint(blurred, out=blurred)
        np.clip(blurred, 0, 255, out=blurred)
        # Only the belt's region is blurred: the floor, pallet, conveyor frame and the arm do not move with
        # the belt (the arm's own motion in a frame is not modelled), and blurring them would smear still
        # edges. The region is the belt's footprint at box-top height (it covers every box on the belt),
        # widened by half the travel each way so a box's smeared edge is not cut.
        corners_px = self.camera.project(moving.corners_m)
        outline = np.concatenate([corners_px - blur_px / 2.0, corners_px + blur_px / 2.0])
        hull = cv2.convexHull(np.round(outline).astype(np.int32))
        region = np.zeros(rgb.shape[:2], np.uint8)
        cv2.fillConvexPoly(region, hull, 1)
        out = rgb.copy()
        # A masked copy, not boolean indexing: the region is most of the frame, and indexing it costs 3x as much.
        np.copyto(out, blurred.astype(np.uint8), where=region.view(bool)[:, :, None])
        return out

    def pixels_of(self, points_in_world_m) -> np.ndarray:
        """Where world points (N x 3, metres) appear in the captured (distorted) image: ground truth pixels."""
        return self.imaging.distort_pixels(self.camera.project(points_in_world_m))


# A blur shorter than this (px) leaves the frame as rendered.
_MIN_BLUR_PX = 0.01
# Points sampled per pixel of blur length when drawing the line kernel.
_KERNEL_SAMPLES_PER_PX = 16


def line_kernel(blur_px) -> np.ndarray:
    """A normalised motion-blur kernel (odd square, float32): a line of length |blur_px| along (du, dv),
    centred on the kernel's middle pixel, drawn with bilinear weights so a fractional length is exact."""
    du, dv = (float(v) for v in blur_px)
    length = float(np.hypot(du, dv))
    half = int(np.ceil(length / 2.0)) + 1
    size = 2 * half + 1
    kernel = np.zeros((size, size), np.float64)
    n = max(_KERNEL_SAMPLES_PER_PX, int(np.ceil(length * _KERNEL_SAMPLES_PER_PX)))
    t = (np.arange(n) + 0.5) / n - 0.5  # sample midpoints along the line, symmetric about 0
    us, vs = half + t * du, half + t * dv
    u0, v0 = np.floor(us).astype(int), np.floor(vs).astype(int)
    fu, fv = us - u0, vs - v0
    for dy, dx, w in ((0, 0, (1 - fu) * (1 - fv)), (0, 1, fu * (1 - fv)), (1, 0, (1 - fu) * fv), (1, 1, fu * fv)):
        np.add.at(kernel, (v0 + dy, u0 + dx), w)
    return (kernel / kernel.sum()).astype(np.float32)


def _shifted(rgb: np.ndarray, du_px: float) -> np.ndarray:
    """The image moved `du_px` to the right (edge pixels repeated): the scene seen by a camera that moved."""
    move = np.array([[1.0, 0.0, du_px], [0.0, 1.0, 0.0]])
    return cv2.warpAffine(rgb, move, (rgb.shape[1], rgb.shape[0]), borderMode=cv2.BORDER_REPLICATE)
