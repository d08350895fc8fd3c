"""The scenario camera as the cell sees it: a pybullet render followed by the imaging chain.

This is where the simulated camera meets OpenCV; detection and calibration never import it.
"""

from __future__ import annotations

import cv2
import numpy as np

from hil.config import CameraConfig
from hil.sim.bodies import Client
from hil.sim.camera import Backdrop, Camera, Frame
from hil.vision.imaging import Imaging


class CameraRig:
    """Renders any pybullet client from the scenario camera and applies lens, exposure, noise and JPEG."""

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
                backdrop: Backdrop | None = None) -> np.ndarray:
        """The image the detector gets (RGB uint8, H x W x 3), noise drawn from `rng`; a `backdrop`
        of the scene's still bodies saves drawing them (the image is the same)."""
        rgb = self.render(client, backdrop=backdrop).rgb
        if self.blackout:
            rgb = np.zeros_like(rgb)
        elif self.shift_u_px:
            rgb = _shifted(rgb, self.shift_u_px)
        gain = self.exposure_gain if exposure_gain is None else exposure_gain
        return self.imaging.apply(rgb, rng, exposure_gain=gain)

    def pixels_of(self, points_in_world_m) -> np.ndarray:
        """Where world points (N x 3, metres) appear in the captured (distorted) image: ground truth pixels."""
        return self.imaging.distort_pixels(self.camera.project(points_in_world_m))


def _shifted(rgb: np.ndarray, du_px: float) -> np.ndarray:
    """The image moved `du_px` to the right (edge pixels repeated): the scene seen by a camera that moved."""
    move = np.array([[1.0, 0.0, du_px], [0.0, 1.0, 0.0]])
    return cv2.warpAffine(rgb, move, (rgb.shape[1], rgb.shape[0]), borderMode=cv2.BORDER_REPLICATE)
