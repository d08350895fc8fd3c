"""Pallet pattern: where each box goes, in the robot frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.config import Scenario
from hil.units import deg_to_rad, mm_to_m


@dataclass(frozen=True)
class Cell:
    """One pallet cell. `index` is 1-based, layer by layer, row-major (rows along Y, cols along X)."""

    index: int
    layer: int
    row: int
    col: int
    centre_m: tuple[float, float, float]
    top_z_m: float
    box_yaw_rad: float


def pallet_cells(scenario: Scenario, *, dx_m: float = 0.0, dy_m: float = 0.0) -> list[Cell]:
    """Every pallet cell in placing order, optionally with the pallet translated by (dx, dy)."""
    pallet, pattern = scenario.pallet, scenario.pallet.pattern
    height_m = mm_to_m(scenario.boxes.size_mm[2])
    yaw = deg_to_rad(pallet.yaw_deg)
    rotation = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    centre = np.array([mm_to_m(pallet.centre_x_mm) + dx_m, mm_to_m(pallet.centre_y_mm) + dy_m])
    pitch = np.array([mm_to_m(pattern.pitch_x_mm), mm_to_m(pattern.pitch_y_mm)])
    cells: list[Cell] = []
    order = pattern.order or range(1, pattern.rows * pattern.cols + 1)
    for layer in range(pattern.layers):
        for row, col in (divmod(number - 1, pattern.cols) for number in order):
            local = (np.array([col, row]) - (np.array([pattern.cols, pattern.rows]) - 1) / 2.0) * pitch
            x, y = centre + rotation @ local
            z = mm_to_m(pallet.top_z_mm) + (layer + 0.5) * height_m
            cells.append(
                Cell(
                    index=len(cells) + 1,
                    layer=layer + 1,
                    row=row + 1,
                    col=col + 1,
                    centre_m=(float(x), float(y), float(z)),
                    top_z_m=float(z + height_m / 2.0),
                    box_yaw_rad=float(yaw + deg_to_rad(pallet.box_yaw_deg)),
                )
            )
    return cells[: scenario.boxes.count]
