"""Realistic imaging applied to an ideal rendered frame: lens distortion, exposure, sensor noise, JPEG.

The order follows the light path: the lens bends rays (Brown-Conrady radial and tangential
distortion), the exposure scales and clips the signal, the sensor adds noise and quantises, and the
USB camera compresses to JPEG. Images are RGB uint8 (H x W x 3) throughout.
"""

from __future__ import annotations

import cv2
import numpy as np

from hil.config import CameraConfig

# undistortPoints runs 5 unchecked iterations by default; iterate to convergence so the map is exact.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


def distortion_coefficients(camera: CameraConfig) -> np.ndarray:
    """The scenario's lens distortion in OpenCV order (k1, k2, p1, p2, k3)."""
    d = camera.distortion
    return np.array([d.k1, d.k2, d.p1, d.p2, d.k3])


def sensor_noise(shape: tuple[int, ...], std: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian noise (float32, of `shape`) with standard deviation `std`, reproducible from `rng`.

    OpenCV's generator, seeded from `rng`, draws a frame's worth four times as fast as numpy's."""
    noise = np.empty(shape, np.float32)
    cv2.setRNGSeed(int(rng.integers(2**31)))
    # One channel: with several, cv2.randn would take the scalar mean and deviation for the first alone.
    cv2.randn(noise.reshape(shape[0], -1), np.zeros(1), np.full(1, float(std)))
    return noise


class Imaging:
    """The camera's imaging chain for one scenario camera and camera matrix K (3 x 3, pixels)."""

    def __init__(self, camera: CameraConfig, camera_matrix: np.ndarray):
        self.config = camera
        self.camera_matrix = np.asarray(camera_matrix, dtype=float)
        self.dist_coeffs = distortion_coefficients(camera)
        self._map_u, self._map_v = self._distortion_maps()

    def _distortion_maps(self) -> tuple[np.ndarray, np.ndarray]:
        # For each pixel of the distorted output, the ideal-image pixel whose light lands there.
        width, height = self.config.width_px, self.config.height_px
        u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
        distorted = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        ideal = cv2.undistortPoints(
            distorted, self.camera_matrix, self.dist_coeffs, R=None, P=self.camera_matrix, criteria=_UNDISTORT_CRITERIA
        )
        ideal = ideal.reshape(height, width, 2).astype(np.float32)
        return ideal[:, :, 0], ideal[:, :, 1]

    def distort_pixels(self, ideal_px) -> np.ndarray:
        """Where ideal pinhole pixels (N x 2) appear in the distorted image (N x 2)."""
        ideal = np.atleast_2d(np.asarray(ideal_px, dtype=float))
        rays = cv2.undistortPoints(ideal.reshape(-1, 1, 2), self.camera_matrix, None)
        rays_3d = np.concatenate([rays.reshape(-1, 2), np.ones((len(ideal), 1))], axis=1)
        zero = np.zeros(3)
        pixels, _ = cv2.projectPoints(rays_3d, zero, zero, self.camera_matrix, self.dist_coeffs)
        return pixels.reshape(-1, 2)

    def distort(self, rgb: np.ndarray) -> np.ndarray:
        """The image as the lens forms it."""
        return cv2.remap(rgb, self._map_u, self._map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def expose(self, rgb: np.ndarray, rng: np.random.Generator, *, exposure_gain: float | None = None) -> np.ndarray:
        """Exposure gain, Gaussian sensor noise (grey levels) and quantisation to uint8."""
        gain = self.config.exposure_gain if exposure_gain is None else exposure_gain
        signal = rgb.astype(np.float32)
        signal *= np.float32(gain)
        if self.config.noise_std > 0:
            signal += sensor_noise(signal.shape, self.config.noise_std, rng)
        np.rint(signal, out=signal)
        return np.clip(signal, 0, 255, out=signal).astype(np.uint8)

    def compress(self, rgb: np.ndarray) -> np.ndarray:
        """A JPEG round trip at the camera's quality setting."""
        ok, encoded = cv2.imencode(
            ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, self.config.jpeg_quality]
        )
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        decoded = cv2.imdecode(encoded, cv2.IMREAD_COLOR)
        assert decoded is not None  # the bytes were just encoded
        return cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)

    def apply(self, rgb: np.ndarray, rng: np.random.Generator, *, exposure_gain: float | None = None) -> np.ndarray:
        """The whole chain on an ideal rendered RGB frame; `exposure_gain` overrides the scenario's."""
        return self.compress(self.expose(self.distort(rgb), rng, exposure_gain=exposure_gain))
