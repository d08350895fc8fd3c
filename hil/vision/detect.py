"""Box detection on one camera image: HSV or Otsu thresholding, morphology, area filter, blob geometry.

The detector sees only the image and the scenario's vision settings. Pixel coordinates: u to the
right, v down, (0, 0) at the centre of the top-left pixel. Angles are measured from +u towards +v
(clockwise on screen).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from hil.config import HsvBounds, VisionConfig
from hil.units import wrap_rad

BORDER_REASON = "touches the image border"


@dataclass(frozen=True)
class Blob:
    """One detected region: sub-pixel centroid, minimum-area-rectangle geometry, colour label.

    `angle_rad` is the direction of the rectangle's long side, in [-pi/2, pi/2). `colour` is the
    matching scenario colour name, or None when no colour's HSV bounds cover most of the blob.
    `rejected` says why the blob must not be picked (None when it may).
    """

    centroid_px: tuple[float, float]
    angle_rad: float
    length_px: float
    width_px: float
    area_px: float
    colour: str | None
    rejected: str | None = None

    @property
    def accepted(self) -> bool:
        """True when nothing rules the blob out."""
        return self.rejected is None

    def corners_px(self) -> np.ndarray:
        """The four corners (4 x 2 px) of the blob's minimum-area rectangle."""
        rect = (self.centroid_px, (self.length_px, self.width_px), math.degrees(self.angle_rad))
        return cv2.boxPoints(rect)


def to_hsv(rgb: np.ndarray) -> np.ndarray:
    """RGB uint8 to OpenCV HSV (H 0-179, S and V 0-255)."""
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)


def hsv_mask(hsv: np.ndarray, bounds: HsvBounds) -> np.ndarray:
    """Pixels inside the inclusive bounds; a low hue above the high hue wraps through 179/0 (red)."""
    low, high = np.array(bounds.low, np.uint8), np.array(bounds.high, np.uint8)
    if bounds.low[0] <= bounds.high[0]:
        return cv2.inRange(hsv, low, high)
    upper = cv2.inRange(hsv, low, np.array((179, *bounds.high[1:]), np.uint8))
    lower = cv2.inRange(hsv, np.array((0, *bounds.low[1:]), np.uint8), high)
    return cv2.bitwise_or(upper, lower)


def otsu_mask(rgb: np.ndarray) -> np.ndarray:
    """Pixels brighter than Otsu's grey-level threshold (objects lighter than the belt)."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    _, mask = cv2.threshold(grey, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    return mask


def clean_mask(mask: np.ndarray, *, open_kernel_px: int, close_kernel_px: int) -> np.ndarray:
    """Morphological opening (removes specks) then closing (fills holes), elliptical kernels."""
    opened = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _kernel(open_kernel_px))
    return cv2.morphologyEx(opened, cv2.MORPH_CLOSE, _kernel(close_kernel_px))


def _kernel(size_px: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size_px, size_px))


Labeller = Callable[[tuple[slice, slice], np.ndarray], str | None]


def find_blobs(mask: np.ndarray, *, min_area_px: float, label: Labeller = lambda *_: None) -> list[Blob]:
    """Connected regions of a binary mask with at least `min_area_px` pixels; ones touching the border are
    marked rejected. `label(window, region)` names a region's colour (window: its bounding-box slices)."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    height, width = mask.shape
    blobs = []
    for index in range(1, count):
        left, top, w, h, area = (int(s) for s in stats[index])
        if area < min_area_px:
            continue
        window = (slice(top, top + h), slice(left, left + w))
        region = (labels[window] == index).astype(np.uint8)
        on_border = left == 0 or top == 0 or left + w == width or top + h == height
        blobs.append(_blob(region, (left, top), area, label(window, region), BORDER_REASON if on_border else None))
    return blobs


def _blob(region: np.ndarray, origin: tuple[int, int], area: int, colour: str | None, rejected: str | None) -> Blob:
    moments = cv2.moments(region, binaryImage=True)
    u = origin[0] + moments["m10"] / moments["m00"]
    v = origin[1] + moments["m01"] / moments["m00"]
    contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    _, (side_a, side_b), angle_deg = cv2.minAreaRect(np.concatenate(contours))
    long_side_rad = math.radians(angle_deg) + (0.0 if side_a >= side_b else math.pi / 2)
    return Blob(
        centroid_px=(float(u), float(v)),
        angle_rad=float(wrap_rad(2.0 * long_side_rad) / 2.0),  # a side is a line: its direction is modulo pi
        length_px=float(max(side_a, side_b)),
        width_px=float(min(side_a, side_b)),
        area_px=float(area),
        colour=colour,
        rejected=rejected,
    )


def colour_label(hsv: np.ndarray, region_mask: np.ndarray, colours: dict[str, HsvBounds]) -> str | None:
    """The colour whose HSV bounds cover most (over half) of the region's pixels, or None."""
    pixels = hsv[region_mask > 0].reshape(-1, 1, 3)
    best, best_share = None, 0.5
    for name, bounds in colours.items():
        share = np.count_nonzero(hsv_mask(pixels, bounds)) / max(len(pixels), 1)
        if share > best_share:
            best, best_share = name, share
    return best


def detect(image: np.ndarray, vision: VisionConfig) -> list[Blob]:
    """Every box-sized blob in an RGB image, by the scenario's method (`hsv` per colour, or `otsu`)."""
    hsv = to_hsv(image)
    clean = {"open_kernel_px": vision.open_kernel_px, "close_kernel_px": vision.close_kernel_px}
    if vision.method == "hsv":
        blobs = []
        for name, bounds in vision.colours.items():
            mask = clean_mask(hsv_mask(hsv, bounds), **clean)
            blobs += find_blobs(mask, min_area_px=vision.min_area_px, label=lambda *_, name=name: name)
        return blobs
    mask = clean_mask(otsu_mask(image), **clean)
    return find_blobs(
        mask,
        min_area_px=vision.min_area_px,
        label=lambda window, region: colour_label(hsv[window], region, vision.colours),
    )


def draw_blobs(image: np.ndarray, blobs: list[Blob]) -> np.ndarray:
    """A copy of the image with each blob's rectangle, centroid and label drawn (green accepted, red rejected)."""
    out = image.copy()
    for blob in blobs:
        colour = (0, 230, 0) if blob.accepted else (230, 0, 0)
        cv2.polylines(out, [np.round(blob.corners_px()).astype(np.int32)], True, colour, 2)
        u, v = (int(round(c)) for c in blob.centroid_px)
        cv2.drawMarker(out, (u, v), colour, cv2.MARKER_CROSS, 14, 2)
        cv2.putText(out, blob.colour or blob.rejected or "?", (u + 8, v - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1,
                    cv2.LINE_AA)
    return out
