"""Pixel-to-world calibration without a camera model: the quadratic least-squares map, and a homography.

For objects on a known plane, X and Y in the robot frame are each a quadratic in the pixel
coordinates (u to the right, v down from the top-left pixel centre):

    X = a1·u² + a2·v² + a3·u·v + a4·u + a5·v + a6
    Y = b1·u² + b2·v² + b3·u·v + b4·u + b5·v + b6

The twelve coefficients (world in mm, as the method publishes them) are fitted by linear least
squares from n >= 6 pixel/world pairs. The map is exact only for the plane it was fitted on.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from hil.errors import ConfigError, HilError
from hil.units import m_to_mm, mm_to_m, wrap_rad
from hil.vision.detect import Blob

Model = Literal["quadratic", "homography"]
MODELS: tuple[Model, ...] = ("quadratic", "homography")
QUADRATIC_TERMS = ("u²", "v²", "u·v", "u", "v", "1")
MIN_PAIRS = len(QUADRATIC_TERMS)
CSV_COLUMNS = ("u_px", "v_px", "x_mm", "y_mm")
# Above this condition number (of the column-scaled design matrix) the pairs cannot pin the model down.
MAX_CONDITION = 1e8


class CalibrationError(HilError):
    """The pairs cannot determine the model, or the plate was not found in the image."""


def quadratic_design(pixels_px) -> np.ndarray:
    """The least-squares design matrix (N x 6), columns in the paper's order [u², v², u·v, u, v, 1]."""
    pixels = np.atleast_2d(np.asarray(pixels_px, dtype=float))
    u, v = pixels[:, 0], pixels[:, 1]
    return np.column_stack([u * u, v * v, u * v, u, v, np.ones_like(u)])


def check_pairs(pixels_px, world_mm) -> None:
    """Raise CalibrationError unless the pairs are enough, finite and spread out for the quadratic."""
    pixels, world = np.asarray(pixels_px, dtype=float), np.asarray(world_mm, dtype=float)
    if pixels.ndim != 2 or pixels.shape[1] != 2 or world.shape != pixels.shape:
        raise CalibrationError("pixel and world points must both be N x 2")
    if len(pixels) < MIN_PAIRS:
        raise CalibrationError(f"needs at least {MIN_PAIRS} pixel/world pairs, got {len(pixels)}")
    if not (np.all(np.isfinite(pixels)) and np.all(np.isfinite(world))):
        raise CalibrationError("pixel and world values must be finite numbers")
    scaled, _ = _column_scaled(quadratic_design(pixels))
    if np.linalg.cond(scaled) > MAX_CONDITION:
        raise CalibrationError(
            "the pixel points are degenerate (collinear, repeated or on one conic): they cannot determine "
            "the quadratic model"
        )


def _column_scaled(design: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # u² reaches 4e5 while the constant column is 1: equilibrating the columns keeps lstsq accurate.
    norms = np.linalg.norm(design, axis=0)
    norms[norms == 0] = 1.0
    return design / norms, norms


def fit_quadratic(pixels_px, world_mm) -> np.ndarray:
    """Least-squares quadratic coefficients (2 x 6: rows A and B, mm) mapping pixels to world mm."""
    check_pairs(pixels_px, world_mm)
    scaled, norms = _column_scaled(quadratic_design(pixels_px))
    solution, *_ = np.linalg.lstsq(scaled, np.asarray(world_mm, dtype=float), rcond=None)
    # C order, as a calibration loaded from its file has it: the transpose's strides would take numpy's
    # product down another path, one ulp away from the saved calibration's answer.
    return np.ascontiguousarray((solution / norms[:, None]).T)


def fit_homography(pixels_px, world_mm) -> np.ndarray:
    """Least-squares plane homography (3 x 3) mapping pixels to world mm (OpenCV, all points)."""
    check_pairs(pixels_px, world_mm)
    homography, _ = cv2.findHomography(np.asarray(pixels_px, float), np.asarray(world_mm, float), 0)
    if homography is None:
        raise CalibrationError("no homography fits the pairs")
    return homography


@dataclass(frozen=True)
class Calibration:
    """A fitted pixel-to-world map for one plane. Quadratic: `coefficients` is 2 x 6 (A; B); homography:
    3 x 3. Both map pixels to world millimetres; `pixel_to_world` returns metres."""

    model: Model
    coefficients: np.ndarray
    rms_fit_mm: float
    plane_z_m: float | None = None

    @classmethod
    def fit(cls, model: Model, pixels_px, world_mm, *, plane_z_m: float | None = None) -> Calibration:
        """Fit the model to pixel/world-mm pairs; `plane_z_m` records the plane they lie on."""
        fitter = fit_quadratic if model == "quadratic" else fit_homography
        fitted = cls(model, fitter(pixels_px, world_mm), 0.0, plane_z_m)
        residual_mm = fitted.pixel_to_world_mm(pixels_px) - np.asarray(world_mm, dtype=float)
        rms = math.sqrt(float(np.mean(np.sum(residual_mm**2, axis=1))))
        return cls(model, fitted.coefficients, rms, plane_z_m)

    def pixel_to_world_mm(self, pixels_px) -> np.ndarray:
        """World X, Y in mm (N x 2) of pixels (N x 2)."""
        pixels = np.atleast_2d(np.asarray(pixels_px, dtype=float))
        if self.model == "quadratic":
            return quadratic_design(pixels) @ self.coefficients.T
        homogeneous = np.column_stack([pixels, np.ones(len(pixels))]) @ self.coefficients.T
        return homogeneous[:, :2] / homogeneous[:, 2:]

    def pixel_to_world(self, u_px: float, v_px: float) -> tuple[float, float]:
        """World (x_m, y_m) on the calibration plane of the pixel (u, v)."""
        x_mm, y_mm = self.pixel_to_world_mm([[u_px, v_px]])[0]
        return float(mm_to_m(x_mm)), float(mm_to_m(y_mm))

    def to_json(self) -> dict:
        """The saved form: model, coefficients (`A`, `B` or `H`, mm), fit RMS and plane height (mm)."""
        data: dict = {"model": self.model}
        if self.model == "quadratic":
            data |= {"A": self.coefficients[0].tolist(), "B": self.coefficients[1].tolist()}
        else:
            data["H"] = self.coefficients.tolist()
        data["rms_fit_mm"] = self.rms_fit_mm
        data["plane_z_mm"] = None if self.plane_z_m is None else float(m_to_mm(self.plane_z_m))
        return data

    @classmethod
    def from_json(cls, data: dict) -> Calibration:
        """Inverse of `to_json`; raises KeyError/ValueError/TypeError on a malformed document."""
        model = data["model"]
        if model == "quadratic":
            coefficients = np.array([data["A"], data["B"]], dtype=float).reshape(2, 6)
        elif model == "homography":
            coefficients = np.array(data["H"], dtype=float).reshape(3, 3)
        else:
            raise ValueError(f"unknown model {model!r}")
        plane_mm = data.get("plane_z_mm")
        plane = None if plane_mm is None else float(mm_to_m(plane_mm))
        return cls(model, coefficients, float(data.get("rms_fit_mm", 0.0)), plane)

    def save(self, path: Path) -> None:
        """Write the coefficients JSON."""
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_json(), indent=2) + "\n", encoding="utf-8")

    @classmethod
    def load(cls, path: Path) -> Calibration:
        """Read a coefficients JSON written by `save`; a bad file raises ConfigError naming it."""
        try:
            return cls.from_json(json.loads(Path(path).read_text(encoding="utf-8")))
        except FileNotFoundError:
            raise ConfigError(f"{path}: file not found") from None
        except (OSError, json.JSONDecodeError, KeyError, ValueError, TypeError) as exc:
            raise ConfigError(f"{path}: not a calibration file ({exc})") from None


# How far along the blob's long side the second mapped point lies: long enough to average out pixel noise.
_DIRECTION_STEP_PX = 20.0


def box_pose_in_world(
    calibration: Calibration, blob: Blob, *, size_xy_mm: tuple[float, float]
) -> tuple[float, float, float]:
    """World (x_m, y_m, yaw_rad) of a detected box: the mapped centroid, and the yaw of the box's x side
    (modulo pi, in [-pi/2, pi/2)) from the mapped direction of the blob's long side."""
    u, v = blob.centroid_px
    step = _DIRECTION_STEP_PX * np.array([math.cos(blob.angle_rad), math.sin(blob.angle_rad)])
    centre_mm, ahead_mm = calibration.pixel_to_world_mm([[u, v], [u + step[0], v + step[1]]])
    long_side_rad = math.atan2(*(ahead_mm - centre_mm)[::-1])
    x_side_rad = long_side_rad if size_xy_mm[0] >= size_xy_mm[1] else long_side_rad - math.pi / 2
    return float(mm_to_m(centre_mm[0])), float(mm_to_m(centre_mm[1])), float(wrap_rad(2.0 * x_side_rad) / 2.0)


def read_pairs_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Measured pairs from a CSV with header `u_px,v_px,x_mm,y_mm`: pixels (N x 2) and world mm (N x 2).

    Any problem (missing file, a missing, extra or repeated column, a row with too few or too many
    cells, a non-numeric or non-finite cell, too few or degenerate pairs) raises ConfigError with
    the file, line and column.
    """
    header, rows = _read_csv(path)
    _check_header(path, header)
    columns = [header.index(c) for c in CSV_COLUMNS]
    values = np.array([_row_values(path, line, cells, header, columns) for line, cells in rows], dtype=float)
    pixels, world = values.reshape(-1, 4)[:, :2], values.reshape(-1, 4)[:, 2:]
    try:
        check_pairs(pixels, world)
    except CalibrationError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    return pixels, world


def _read_csv(path: Path) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """The header and the non-blank rows with their line numbers."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as handle:
            reader = csv.reader(handle, skipinitialspace=True)
            lines = [(reader.line_num, cells) for cells in reader if cells]
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(f"{path}: cannot read CSV ({exc})") from None
    if not lines:
        return [], []
    return lines[0][1], lines[1:]


def _check_header(path: Path, header: list[str]) -> None:
    expected = f"header must be {','.join(CSV_COLUMNS)}"
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise ConfigError(f"{path}: missing column {', '.join(missing)} ({expected})")
    extra = [c for c in header if c not in CSV_COLUMNS]
    if extra:
        raise ConfigError(f"{path}: line 1: unknown column {', '.join(map(repr, extra))} ({expected})")
    repeated = sorted({c for c in header if header.count(c) > 1})
    if repeated:
        raise ConfigError(f"{path}: line 1: column {', '.join(repeated)} given twice ({expected})")


def _row_values(path: Path, line: int, cells: list[str], header: list[str], columns: list[int]) -> list[float]:
    if len(cells) != len(header):
        raise ConfigError(f"{path}: line {line}: {len(cells)} values, expected {len(header)} ({','.join(header)})")
    return [_number(path, line, cells[index], column) for index, column in zip(columns, CSV_COLUMNS)]


def _number(path: Path, line: int, text: str, column: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{path}: line {line}: {column}: not a number ({text!r})") from None
    if not math.isfinite(value):
        raise ConfigError(f"{path}: line {line}: {column}: not a finite number ({text!r})")
    return value
