"""Tool heights and the nominal pick pose of a scenario, in metres and radians."""

from __future__ import annotations

from dataclasses import dataclass

from hil.config import Scenario
from hil.planning.pallet import Cell
from hil.units import mm_to_m


@dataclass(frozen=True)
class Heights:
    """Tool-point heights used by the pick-and-place sequence."""

    grasp_z_m: float
    pick_approach_z_m: float
    stack_top_z_m: float
    approach_height_m: float
    clearance_margin_m: float

    def place_approach_z_m(self, cell: Cell) -> float:
        """Approach height above a pallet cell."""
        return cell.top_z_m + self.approach_height_m

    def clearance_z_m(self, stack_top_z_m: float | None = None) -> float:
        """Lowest height at which the tool may move horizontally over the stack and the belt."""
        top = self.stack_top_z_m if stack_top_z_m is None else stack_top_z_m
        return max(top, self.grasp_z_m) + self.clearance_margin_m


def heights(scenario: Scenario) -> Heights:
    """The scenario's grasp, approach and clearance heights."""
    box_h_m = mm_to_m(scenario.boxes.size_mm[2])
    grasp_z = mm_to_m(scenario.conveyor.top_z_mm) + box_h_m
    approach_m = mm_to_m(scenario.motion.approach_height_mm)
    stack_top = mm_to_m(scenario.pallet.top_z_mm) + scenario.pallet.pattern.layers * box_h_m
    return Heights(
        grasp_z_m=grasp_z,
        pick_approach_z_m=grasp_z + approach_m,
        stack_top_z_m=stack_top,
        approach_height_m=approach_m,
        clearance_margin_m=mm_to_m(scenario.motion.clearance_margin_mm),
    )


def nominal_pick_xy_m(scenario: Scenario) -> tuple[float, float]:
    """Where a box at the conveyor's end stop is centred."""
    return mm_to_m(scenario.conveyor.pick_x_mm), mm_to_m(scenario.conveyor.pick_y_mm)
