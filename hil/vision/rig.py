"""The scenario camera as the cell sees it: a pybullet render followed by the imaging chain.

This is where the simulated camera meets OpenCV; detection and calibration never import it.
"""

from __future__ import annotations

import numpy as np

from hil.config import CameraConfig
from hil.sim.bodies import Client
from hil.sim.camera import Camera, Frame
from hil.vision.imaging import Imaging


class CameraRig:
    """Renders any pybullet client from the scenario camera and applies lens, exposure, noise and JPEG."""

    def __init__(self, config: CameraConfig):
        self.camera = Camera(config)
        self.imaging = Imaging(config, self.camera.intrinsics.matrix())

    def render(self, client: Client) -> Frame:
        """The ideal frame (RGB and segmentation mask): ground truth, for evaluation only."""
        return self.camera.render(client)

    def capture(self, client: Client, rng: np.random.Generator, *, exposure_gain: float | None = None) -> np.ndarray:
        """The image the detector gets (RGB uint8, H x W x 3), noise drawn from `rng`."""
        return self.imaging.apply(self.render(client).rgb, rng, exposure_gain=exposure_gain)

    def pixels_of(self, points_in_world_m) -> np.ndarray:
        """Where world points (N x 3, metres) appear in the captured (distorted) image: ground truth pixels."""
        return self.imaging.distort_pixels(self.camera.project(points_in_world_m))
