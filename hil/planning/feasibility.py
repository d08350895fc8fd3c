"""Check every pose a scenario needs against reach and joint limits, before anything moves."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.config import Scenario
from hil.errors import UnreachableError
from hil.kinematics import (
    ELBOWS,
    GraspChoice,
    ScaraGeometry,
    choose_grasp,
    load_geometry,
    violations,
    z_violations,
)
from hil.planning.pallet import Cell, pallet_cells
from hil.planning.poses import heights, nominal_pick_xy_m
from hil.units import deg_to_rad, rad_to_deg

# Pallet-translation search for a suggestion: coarse grid, then a fine one around the best.
_COARSE_STEP_M = 0.010
_FINE_STEP_M = 0.001
_SEARCH_RADIUS_M = 0.400


@dataclass(frozen=True)
class CellCheck:
    """Feasibility of one pallet cell, with the grasp chosen for it (None when out of reach)."""

    cell: Cell
    grasp: GraspChoice | None
    violations: tuple[str, ...]

    @property
    def feasible(self) -> bool:
        """True when nothing is violated."""
        return not self.violations


@dataclass(frozen=True)
class FeasibilityReport:
    """The whole scenario's pose check and, when infeasible, the smallest pallet shift that fixes it."""

    cells: tuple[CellCheck, ...]
    global_violations: tuple[str, ...]
    suggestion_m: tuple[float, float] | None

    @property
    def feasible(self) -> bool:
        """True when every cell and every shared pose (home, pick heights) is feasible."""
        return not self.global_violations and all(c.feasible for c in self.cells)


def _elbows(scenario: Scenario):
    return ELBOWS if scenario.robot.elbow == "auto" else (scenario.robot.elbow,)


def check_cell(scenario: Scenario, geometry: ScaraGeometry, cell: Cell) -> CellCheck:
    """Reach, joint limits and the required margin at the pick and at this cell, and its Z heights."""
    h = heights(scenario)
    found = [f"place: {v}" for v in _z_violations(geometry, (cell.top_z_m, h.place_approach_z_m(cell)))]
    place_tool = None if scenario.pallet.tool_yaw_deg is None else deg_to_rad(scenario.pallet.tool_yaw_deg)
    try:
        grasp = choose_grasp(
            geometry,
            nominal_pick_xy_m(scenario),
            0.0,
            cell.centre_m[:2],
            cell.box_yaw_rad,
            place_tool_rad=place_tool,
            elbows=_elbows(scenario),
        )
    except UnreachableError as exc:
        return CellCheck(cell=cell, grasp=None, violations=tuple(found + [str(exc)]))
    found += [f"pick: {v}" for v in grasp.pick.violations] + [f"place: {v}" for v in grasp.place.violations]
    required = deg_to_rad(scenario.robot.min_margin_deg)
    if not (grasp.pick.violations or grasp.place.violations) and grasp.margin_rad < required:
        found.append(f"margin {rad_to_deg(grasp.margin_rad):.1f} deg < required {scenario.robot.min_margin_deg:.1f} deg")
    return CellCheck(cell=cell, grasp=grasp, violations=tuple(found))


def _z_violations(geometry: ScaraGeometry, tool_heights_m) -> list[str]:
    return [v for z in tool_heights_m for v in z_violations(geometry, geometry.z_joint_for_tool_height(z))]


def _global_violations(scenario: Scenario, geometry: ScaraGeometry) -> list[str]:
    h = heights(scenario)
    home_q = deg_to_rad(np.array(scenario.robot.home_joints_deg))
    home_z = geometry.z_joint_for_tool_height(scenario.robot.home_z_mm / 1000.0)
    found = [f"home: {v}" for v in violations(geometry, home_q, home_z)]
    shared = (h.grasp_z_m, h.pick_approach_z_m, h.clearance_z_m())
    found += [f"pick/clearance: {v}" for v in _z_violations(geometry, shared)]
    return found


def check_scenario(scenario: Scenario, *, suggest: bool = True) -> FeasibilityReport:
    """Check every cell and shared pose; suggest a pallet translation when cells fail."""
    geometry = load_geometry(scenario.robot.urdf)
    checks = tuple(check_cell(scenario, geometry, cell) for cell in pallet_cells(scenario))
    suggestion = None
    if suggest and not all(c.feasible for c in checks):
        suggestion = suggest_translation(scenario, geometry)
    return FeasibilityReport(
        cells=checks, global_violations=tuple(_global_violations(scenario, geometry)), suggestion_m=suggestion
    )


def _all_cells_feasible(scenario: Scenario, geometry: ScaraGeometry, dx: float, dy: float, order: list[int]) -> bool:
    cells = pallet_cells(scenario, dx_m=dx, dy_m=dy)
    return all(check_cell(scenario, geometry, cells[i]).feasible for i in order)


def suggest_translation(scenario: Scenario, geometry: ScaraGeometry) -> tuple[float, float] | None:
    """The smallest (dx, dy) pallet translation, to 1 mm, that makes every cell feasible; None if none
    within the search radius."""
    checks = [check_cell(scenario, geometry, cell) for cell in pallet_cells(scenario)]
    # Test the worst cells first so most candidates are rejected after one or two checks.
    order = sorted(range(len(checks)), key=lambda i: checks[i].grasp.margin_rad if checks[i].grasp else -np.inf)
    coarse = _candidates(_SEARCH_RADIUS_M, _COARSE_STEP_M, centre=(0.0, 0.0))
    found = next((c for c in coarse if _all_cells_feasible(scenario, geometry, *c, order)), None)
    if found is None:
        return None
    fine = sorted(_candidates(_COARSE_STEP_M * 1.5, _FINE_STEP_M, centre=found), key=lambda c: np.hypot(*c))
    best = next((c for c in fine if _all_cells_feasible(scenario, geometry, *c, order)), found)
    return float(best[0]), float(best[1])


def _candidates(radius_m: float, step_m: float, centre: tuple[float, float]) -> list[tuple[float, float]]:
    n = int(round(radius_m / step_m))
    offsets = np.arange(-n, n + 1) * step_m
    grid = [(centre[0] + dx, centre[1] + dy) for dx in offsets for dy in offsets if np.hypot(dx, dy) <= radius_m]
    return sorted(grid, key=lambda c: np.hypot(*c))
