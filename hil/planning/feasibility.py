"""Check every pose a scenario needs against reach and joint limits, before anything moves."""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np

from hil.config import Scenario
from hil.errors import UnreachableError
from hil.kinematics import (
    ELBOWS,
    GraspChoice,
    IkSolution,
    ScaraGeometry,
    choose_grasp,
    load_geometry,
    margins_over_yaw,
    solve,
    violations,
    yaw_grid,
    z_violations,
)
from hil.planning.pallet import Cell, pallet_cells
from hil.planning.poses import heights, nominal_pick_xy_m
from hil.planning.reach import PlaceReach, ReachAnnulus, reach_annulus
from hil.units import deg_to_rad, mm_to_m, rad_to_deg

# Pallet-translation search for a suggestion: coarse grid, then a fine one around the best.
_COARSE_STEP_M = 0.010
_FINE_STEP_M = 0.001
_SEARCH_RADIUS_M = 0.400
# Place points per vectorised IK pass of the per-cell check (x 2880 grasp yaws x elbows).
_CELLS_PER_PASS = 16
# Candidate shifts per batch of the search: small first (the answer is often near zero), then larger.
_FIRST_BATCH = 8
_MAX_BATCH = 512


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
    """The whole scenario's pose check and, when infeasible, the smallest pallet shift that fixes it
    (or, in `suggestion_note`, why no shift within the search radius does)."""

    cells: tuple[CellCheck, ...]
    global_violations: tuple[str, ...]
    suggestion_m: tuple[float, float] | None
    suggestion_note: str = ""

    @property
    def feasible(self) -> bool:
        """True when every cell and every shared pose (home, pick heights) is feasible."""
        return not self.global_violations and all(c.feasible for c in self.cells)


@dataclass(frozen=True)
class ShiftSuggestion:
    """The pallet-shift search's answer: the shift, or None and the reason none works."""

    shift_m: tuple[float, float] | None
    reason: str = ""


@dataclass(frozen=True)
class GraspYaws:
    """Every grasp `choose_grasp` weighs for one box yaw: tool yaws at pick and at place, pairwise."""

    pick_tool_rad: np.ndarray
    place_tool_rad: np.ndarray


def _elbows(scenario: Scenario):
    return ELBOWS if scenario.robot.elbow == "auto" else (scenario.robot.elbow,)


def _place_tool_rad(scenario: Scenario) -> float | None:
    return None if scenario.pallet.tool_yaw_deg is None else deg_to_rad(scenario.pallet.tool_yaw_deg)


def grasp_yaws(scenario: Scenario, place_box_yaw_rad: float, pick_box_yaw_rad: float = 0.0) -> GraspYaws:
    """The grasp candidates of `hil.kinematics.choose_grasp`, in its order (the tests hold the two equal)."""
    flips = np.array([0.0, np.pi])
    place_tool = _place_tool_rad(scenario)
    if place_tool is None:
        offsets = yaw_grid()
        return GraspYaws(
            pick_tool_rad=np.tile(pick_box_yaw_rad + offsets, 2),
            place_tool_rad=(place_box_yaw_rad + offsets[None, :] + flips[:, None]).ravel(),
        )
    return GraspYaws(
        pick_tool_rad=pick_box_yaw_rad + (place_tool - place_box_yaw_rad) + flips,
        place_tool_rad=np.full(2, place_tool),
    )


# ---------------------------------------------------------------- per-cell check


def check_cell(scenario: Scenario, geometry: ScaraGeometry, cell: Cell) -> CellCheck:
    """Reach, joint limits and the required margin at the pick and at this cell, and its Z heights."""
    xy_m = cell.centre_m[:2]
    grasp = _beyond_reach(geometry, xy_m) or _choose_grasp_at(scenario, geometry, xy_m, cell.box_yaw_rad)
    return _cell_check(scenario, geometry, cell, grasp)


def check_cells(scenario: Scenario, geometry: ScaraGeometry, cells: list[Cell]) -> tuple[CellCheck, ...]:
    """`check_cell` for every cell, with the IK done once per distinct (x, y) and vectorised."""
    if not cells:
        return ()
    xy_m = sorted({c.centre_m[:2] for c in cells})
    grasps = dict(zip(xy_m, _grasps_at(scenario, geometry, xy_m, cells[0].box_yaw_rad)))
    return tuple(_cell_check(scenario, geometry, c, grasps[c.centre_m[:2]]) for c in cells)


def _cell_check(scenario: Scenario, geometry: ScaraGeometry, cell: Cell, grasp: GraspChoice | str) -> CellCheck:
    """One cell's violations from its grasp, or from why there is none."""
    h = heights(scenario)
    found = [f"place: {v}" for v in _z_violations(geometry, (cell.top_z_m, h.place_approach_z_m(cell)))]
    if isinstance(grasp, str):
        return CellCheck(cell=cell, grasp=None, violations=tuple(found + [grasp]))
    found += [f"pick: {v}" for v in grasp.pick.violations] + [f"place: {v}" for v in grasp.place.violations]
    required = deg_to_rad(scenario.robot.min_margin_deg)
    if not (grasp.pick.violations or grasp.place.violations) and grasp.margin_rad < required:
        found.append(f"margin {rad_to_deg(grasp.margin_rad):.1f} deg "
                     f"< required {scenario.robot.min_margin_deg:.1f} deg")
    return CellCheck(cell=cell, grasp=grasp, violations=tuple(found))


def _grasps_at(
    scenario: Scenario, geometry: ScaraGeometry, xy_m: list[tuple[float, float]], box_yaw_rad: float
) -> list[GraspChoice | str]:
    """`choose_grasp` at each place point (same box yaw), or why it fails: the pick side once, the
    place side for many points per IK pass, points beyond geometric reach without any IK."""
    yaws, elbows, pick_xy = grasp_yaws(scenario, box_yaw_rad), _elbows(scenario), nominal_pick_xy_m(scenario)
    pick_margins = margins_over_yaw(geometry, *pick_xy, yaws.pick_tool_rad, elbows)
    picks: dict[int, IkSolution] = {}
    result: list[GraspChoice | str | None] = [_beyond_reach(geometry, xy) for xy in xy_m]
    todo = [i for i, found in enumerate(result) if found is None]
    for start in range(0, len(todo), _CELLS_PER_PASS):
        rows = todo[start : start + _CELLS_PER_PASS]
        x_m, y_m = (np.array([xy_m[i][k] for i in rows])[:, None] for k in (0, 1))
        place_margins = margins_over_yaw(geometry, x_m, y_m, yaws.place_tool_rad, elbows)
        combined = np.minimum(pick_margins.max(axis=0), place_margins.max(axis=0))
        for row, i in enumerate(rows):
            best = int(np.argmax(combined[row]))
            if np.isneginf(combined[row, best]):
                result[i] = _choose_grasp_at(scenario, geometry, xy_m[i], box_yaw_rad)
                continue
            if best not in picks:
                elbow = elbows[int(np.argmax(pick_margins[:, best]))]
                picks[best] = solve(geometry, *pick_xy, yaws.pick_tool_rad[best], elbow)
            elbow = elbows[int(np.argmax(place_margins[:, row, best]))]
            place = solve(geometry, *xy_m[i], yaws.place_tool_rad[best], elbow)
            result[i] = GraspChoice(pick=picks[best], place=place)
    return cast("list[GraspChoice | str]", result)  # every None (within reach) was filled in above


def _beyond_reach(geometry: ScaraGeometry, xy_m: tuple[float, float]) -> str | None:
    """Why a place point is out of reach for every tool yaw (outside the arm's annulus), else None."""
    r_m = float(np.hypot(xy_m[0] - geometry.base_x_m, xy_m[1]))
    inner_m = max(abs(geometry.l1_m - geometry.l2_m) - geometry.l3_m, 0.0)
    # A hair of tolerance: IK accepts points a few ulp beyond the boundary.
    if inner_m * (1.0 - 1e-9) <= r_m <= geometry.max_reach_m * (1.0 + 1e-9):
        return None
    where = f"place ({xy_m[0] * 1e3:.1f}, {xy_m[1] * 1e3:.1f}) mm: {r_m * 1e3:.0f} mm from the J1 axis"
    if r_m > geometry.max_reach_m:
        return f"{where}, beyond the {geometry.max_reach_m * 1e3:.0f} mm reach"
    return f"{where}, inside the {inner_m * 1e3:.0f} mm the arm cannot reach"


def _choose_grasp_at(
    scenario: Scenario, geometry: ScaraGeometry, xy_m: tuple[float, float], box_yaw_rad: float
) -> GraspChoice | str:
    """`choose_grasp` itself, or its explanation when no grasp reaches: for the rare point the
    vectorised pass finds no grasp for, so the message is exactly choose_grasp's."""
    try:
        return choose_grasp(
            geometry,
            nominal_pick_xy_m(scenario),
            0.0,
            xy_m,
            box_yaw_rad,
            place_tool_rad=_place_tool_rad(scenario),
            elbows=_elbows(scenario),
        )
    except UnreachableError as exc:
        return str(exc)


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
    checks = check_cells(scenario, geometry, pallet_cells(scenario))
    search = ShiftSuggestion(None)
    if suggest and not all(c.feasible for c in checks):
        search = suggest_translation(scenario, geometry, checks)
    return FeasibilityReport(
        cells=checks,
        global_violations=tuple(_global_violations(scenario, geometry)),
        suggestion_m=search.shift_m,
        suggestion_note=search.reason,
    )


# ---------------------------------------------------------------- pallet-shift search


def suggest_translation(
    scenario: Scenario, geometry: ScaraGeometry, checks: tuple[CellCheck, ...] | None = None
) -> ShiftSuggestion:
    """The smallest (dx, dy) pallet translation, to 1 mm, that makes every cell feasible, or why none
    within the search radius does.

    Coarse 10 mm grid in order of distance, then a 1 mm grid around the first hit. What a shift
    cannot change (Z heights, the pick) is ruled out first, then the candidates that put a cell
    outside the reach annulus; only the rest get the per-cell IK, worst cell first.
    """
    checks = check_cells(scenario, geometry, pallet_cells(scenario)) if checks is None else checks
    required_rad = float(deg_to_rad(scenario.robot.min_margin_deg))
    annulus = reach_annulus(geometry, required_rad)
    reach = _place_reach(scenario, geometry, checks[0].cell.box_yaw_rad, required_rad)
    reason = _unshiftable(scenario, checks, annulus, reach)
    if reason:
        return ShiftSuggestion(None, reason)
    assert annulus is not None  # `_unshiftable` gives a reason when there is no annulus
    centre_m = _pallet_centre_m(scenario)
    offsets_m = _worst_first_offsets_m(checks, centre_m)
    coarse = _candidates(_SEARCH_RADIUS_M, _COARSE_STEP_M, centre=(0.0, 0.0))
    coarse = coarse[_within(annulus, centre_m, offsets_m, coarse)]
    if not len(coarse):
        return ShiftSuggestion(None, _annulus_reason(annulus, centre_m + offsets_m, scenario))
    found = _first_feasible(reach, centre_m, offsets_m, coarse)
    if found is None:
        return ShiftSuggestion(
            None,
            f"each of the {len(coarse)} shifts (10 mm grid) that keep every cell within reach leaves some "
            f"cell over a joint limit or under the {scenario.robot.min_margin_deg:.1f} deg margin",
        )
    fine = _candidates(_COARSE_STEP_M * 1.5, _FINE_STEP_M, centre=(float(found[0]), float(found[1])))
    fine = fine[_within(annulus, centre_m, offsets_m, fine)]
    best = _first_feasible(reach, centre_m, offsets_m, fine)
    best = found if best is None else best
    return ShiftSuggestion((float(best[0]), float(best[1])))


def _unshiftable(
    scenario: Scenario, checks: tuple[CellCheck, ...], annulus: ReachAnnulus | None, reach: PlaceReach
) -> str:
    """Why no shift can help, judged on what a shift does not change; '' when a search may succeed."""
    if any(v.startswith("place: z = ") for c in checks for v in c.violations):
        return "a cell's height is outside the Z stroke, and a pallet shift does not change heights"
    if annulus is None:
        return f"a {scenario.robot.min_margin_deg:.1f} deg margin leaves a joint no range"
    if not reach.tool_rad.size:
        return (
            f"no grasp yaw gives the pick the {scenario.robot.min_margin_deg:.1f} deg margin, "
            "and a pallet shift does not move the pick"
        )
    return ""


def _pallet_centre_m(scenario: Scenario) -> np.ndarray:
    return mm_to_m(np.array([scenario.pallet.centre_x_mm, scenario.pallet.centre_y_mm]))


def _place_reach(scenario: Scenario, geometry: ScaraGeometry, box_yaw_rad: float, required_rad: float) -> PlaceReach:
    """The place test of the search: only place yaws whose paired pick yaw has the required margin,
    since a grasp is feasible exactly when both of its poses are."""
    yaws, elbows = grasp_yaws(scenario, box_yaw_rad), _elbows(scenario)
    pick_margins = margins_over_yaw(geometry, *nominal_pick_xy_m(scenario), yaws.pick_tool_rad, elbows)
    allowed = np.unique(yaws.place_tool_rad[pick_margins.max(axis=0) >= required_rad])
    signs = tuple(1.0 if e == "left" else -1.0 for e in elbows)
    return PlaceReach(geometry=geometry, tool_rad=allowed, elbow_signs=signs, margin_rad=required_rad)


def _worst_first_offsets_m(checks: tuple[CellCheck, ...], centre_m: np.ndarray) -> np.ndarray:
    """Distinct cell positions relative to the pallet centre, smallest margin first, so most
    candidate shifts are rejected on the first cell or two."""
    margins: dict[tuple[float, float], float] = {}
    for c in checks:
        margins[c.cell.centre_m[:2]] = c.grasp.margin_rad if c.grasp else -np.inf
    ordered = sorted(margins, key=margins.__getitem__)
    return np.array(ordered) - centre_m


def _within(annulus: ReachAnnulus, centre_m: np.ndarray, offsets_m: np.ndarray, shifts_m: np.ndarray) -> np.ndarray:
    """For each shift, True when it puts every cell inside the reach annulus (a necessary condition)."""
    keep = np.ones(len(shifts_m), dtype=bool)
    for offset in offsets_m:
        keep &= annulus.contains(centre_m + shifts_m + offset)
    return keep


def _annulus_reason(annulus: ReachAnnulus, cells_xy_m: np.ndarray, scenario: Scenario) -> str:
    """Why no shift within the radius keeps every cell within reach, with the numbers."""
    r_mm = annulus.radius_m(cells_xy_m) * 1e3
    span_mm = 1e3 * np.linalg.norm(cells_xy_m[:, None, :] - cells_xy_m[None, :, :], axis=-1).max()
    return (
        f"no shift within {_SEARCH_RADIUS_M * 1e3:.0f} mm puts every cell {annulus.inner_m * 1e3:.0f}.."
        f"{annulus.outer_m * 1e3:.0f} mm from the J1 axis at ({annulus.base_x_m * 1e3:.0f}, 0) mm, where the arm "
        f"reaches with the {scenario.robot.min_margin_deg:.1f} deg margin; the cells are {r_mm.min():.0f}.."
        f"{r_mm.max():.0f} mm from it and span {span_mm:.0f} mm"
    )


def _first_feasible(
    reach: PlaceReach, centre_m: np.ndarray, offsets_m: np.ndarray, shifts_m: np.ndarray
) -> np.ndarray | None:
    """The first shift, in the given order, at which every cell offset lands on a feasible place point."""
    start, size = 0, _FIRST_BATCH
    while start < len(shifts_m):
        batch = shifts_m[start : start + size]
        alive = np.arange(len(batch))
        for offset in offsets_m:
            alive = alive[reach.feasible(centre_m + batch[alive] + offset)]
            if not alive.size:
                break
        if alive.size:
            return batch[alive[0]]
        start, size = start + size, min(2 * size, _MAX_BATCH)
    return None


def _candidates(radius_m: float, step_m: float, centre: tuple[float, float]) -> np.ndarray:
    """Grid shifts within `radius_m` of `centre`, nearest to zero first (ties in grid order) `[n, 2]`."""
    n = int(round(radius_m / step_m))
    offsets = np.arange(-n, n + 1) * step_m
    dx, dy = (v.ravel() for v in np.meshgrid(offsets, offsets, indexing="ij"))
    inside = np.hypot(dx, dy) <= radius_m
    grid = np.column_stack([centre[0] + dx[inside], centre[1] + dy[inside]])
    return grid[np.argsort(np.hypot(grid[:, 0], grid[:, 1]), kind="stable")]
