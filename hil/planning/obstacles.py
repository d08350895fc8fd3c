"""The cell's real obstacles as blocks, and the clearance rule an arch leg is checked against.

A block is a rectangle in the XY plane of the robot frame standing from the floor up to `top_z_m`:
the belt surface, the end stop, the belt upstream of the box being picked (where the next box may
be), the pallet, and each box placed so far. The moving part is the carried box (its rectangle
turning with the tool) or, with the cup empty, the cup's disc; its bottom is the tool height less
the box height when carrying.

The rule, for every block and at every sample of a leg, wherever the part's bottom is less than
the margin above the block's top:

- a block the part stands on at an end of the leg (the belt under the box being picked, the box
  or pallet under the one being placed, the box the empty cup comes down onto) is left straight up
  (reached straight down): the part stays within `column_tol` of that end pose, or the margin
  away sideways;
- any other block keeps a sideways gap of at least the margin or, when it is closer than that at
  rest at an end of the leg (the end stop beside the box at the pick, the neighbours of a cell),
  that gap less `column_tol`. A part touching a block at rest may move away from it at any angle,
  but not slide along it in contact outside its column.

Each sample is checked as if the part had already moved as far as it does to its neighbouring
samples (`SAMPLE_DT_S` apart), so the rule also holds between the samples.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hil.config import Scenario
from hil.geometry import STOP_THICKNESS_M, conveyor_geometry
from hil.planning.pallet import Cell
from hil.units import deg_to_rad, mm_to_m

# Time between the samples a leg is checked at (s).
SAMPLE_DT_S = 1e-3
# Rounding slack (m).
_TOL_M = 1e-9
_UNIT_SQUARE = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])


def rectangles(centre_xy_m, half_size_m, yaw_rad) -> np.ndarray:
    """Corners (..., 4, 2), counter-clockwise, of rectangles centred at (..., 2) turned by yaw (...)."""
    corner = _UNIT_SQUARE * np.asarray(half_size_m, dtype=float)
    c, s = np.cos(yaw_rad)[..., None], np.sin(yaw_rad)[..., None]
    x = c * corner[:, 0] - s * corner[:, 1]
    y = s * corner[:, 0] + c * corner[:, 1]
    return np.stack([x, y], axis=-1) + np.asarray(centre_xy_m, dtype=float)[..., None, :]


def _point_segment_m2(points, a, b) -> np.ndarray:
    """Squared distance (m²) from points to segments a-b (broadcast over the leading axes)."""
    ab = b - a
    ap = points - a
    # Two coordinates written out: numpy's reductions over a length-2 axis cost several times as much.
    t = (ap[..., 0] * ab[..., 0] + ap[..., 1] * ab[..., 1]) / (ab[..., 0] * ab[..., 0] + ab[..., 1] * ab[..., 1])
    t = np.minimum(np.maximum(t, 0.0), 1.0)
    dx, dy = ap[..., 0] - t * ab[..., 0], ap[..., 1] - t * ab[..., 1]
    return dx * dx + dy * dy


def _separated(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """True where two convex quads (..., 4, 2) have a separating axis among their edge normals."""
    separated = np.zeros(np.broadcast_shapes(p.shape, q.shape)[:-2], dtype=bool)
    for polygon in (p, q):
        edge = np.roll(polygon, -1, axis=-2) - polygon
        # Projections of every corner (j) on every edge normal (k): (..., k, j).
        nx, ny = -edge[..., :, None, 1], edge[..., :, None, 0]
        on_p = nx * p[..., None, :, 0] + ny * p[..., None, :, 1]
        on_q = nx * q[..., None, :, 0] + ny * q[..., None, :, 1]
        apart = (_corner_max(on_p) < _corner_min(on_q)) | (_corner_max(on_q) < _corner_min(on_p))
        separated |= apart[..., 0] | apart[..., 1] | apart[..., 2] | apart[..., 3]
    return separated


# Over a quad's four corners (the last axis): numpy's reductions over so short an axis cost several times as much.
def _corner_max(values: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(values[..., 0], values[..., 1]), np.maximum(values[..., 2], values[..., 3]))


def _corner_min(values: np.ndarray) -> np.ndarray:
    return np.minimum(np.minimum(values[..., 0], values[..., 1]), np.minimum(values[..., 2], values[..., 3]))


def quad_gap_m(p, q) -> np.ndarray:
    """Horizontal gap between convex quads (..., 4, 2) and (..., 4, 2); 0 where they overlap."""
    p, q = np.broadcast_arrays(np.asarray(p, dtype=float), np.asarray(q, dtype=float))
    gaps_m2 = [
        _point_segment_m2(a[..., :, None, :], b[..., None, :, :], np.roll(b, -1, axis=-2)[..., None, :, :])
        .min(axis=(-1, -2))
        for a, b in ((p, q), (q, p))
    ]
    return np.where(_separated(p, q), np.sqrt(np.minimum(*gaps_m2)), 0.0)


def disc_gap_m(centre_xy_m, radius_m: float, q) -> np.ndarray:
    """Horizontal gap between discs (centres (..., 2)) and convex quads (..., 4, 2); 0 where they overlap."""
    centre = np.asarray(centre_xy_m, dtype=float)
    q = np.asarray(q, dtype=float)
    edges = np.sqrt(_point_segment_m2(centre[..., None, :], q, np.roll(q, -1, axis=-2)).min(axis=-1))
    edge = np.roll(q, -1, axis=-2) - q
    cross = edge[..., 0] * (centre[..., None, 1] - q[..., 1]) - edge[..., 1] * (centre[..., None, 0] - q[..., 0])
    inside = np.all(cross >= 0.0, axis=-1)
    return np.where(inside, 0.0, np.maximum(edges - radius_m, 0.0))


@dataclass(frozen=True)
class Block:
    """An obstacle: its footprint's corners (4, 2) and its top height (m)."""

    name: str
    corners_m: np.ndarray
    top_z_m: float


@dataclass(frozen=True)
class Part:
    """The lowest moving part: the carried box (`half_size_m`, turning with the tool) or the cup (`radius_m`)."""

    drop_m: float
    half_size_m: tuple[float, float] | None = None
    radius_m: float = 0.0

    def gaps_m(self, xy_m: np.ndarray, yaw_rad: np.ndarray, corners_m: np.ndarray) -> np.ndarray:
        """Horizontal gap to block footprints `corners_m` ((4, 2) or (N, 4, 2)) with the part centred at
        xy (N, 2), turned by yaw (N,)."""
        if self.half_size_m is None:
            return disc_gap_m(xy_m, self.radius_m, corners_m)
        return quad_gap_m(rectangles(xy_m, self.half_size_m, yaw_rad), corners_m)

    @property
    def reach_m(self) -> float:
        """Farthest point of the part from the tool axis."""
        return float(np.hypot(*self.half_size_m)) if self.half_size_m is not None else self.radius_m


@dataclass(frozen=True)
class PartPath:
    """The part sampled along a leg: tool xy (N, 2), part yaw (N,), part bottom (N,), distance from the
    start and end poses (N,) (tool travel plus yaw change times the part's reach), and how far it moves
    sideways (`step_m`) and up or down (`step_z_m`) to either neighbouring sample (N,), so the rule holds
    between samples too."""

    xy_m: np.ndarray
    yaw_rad: np.ndarray
    bottom_z_m: np.ndarray
    from_start_m: np.ndarray
    from_end_m: np.ndarray
    step_m: np.ndarray
    step_z_m: np.ndarray

    @classmethod
    def sampled(cls, xy_m, yaw_rad, bottom_z_m, start_xy_yaw, end_xy_yaw, reach_m: float) -> PartPath:
        """The path of a part whose farthest point is `reach_m` from the tool axis."""
        xy_m, yaw_rad, bottom_z_m = (np.asarray(a, dtype=float) for a in (xy_m, yaw_rad, bottom_z_m))

        def drift_m(end) -> np.ndarray:
            return np.hypot(*(xy_m - np.asarray(end[:2])).T) + np.abs(yaw_rad - end[2]) * reach_m

        def to_neighbours(step: np.ndarray) -> np.ndarray:
            return np.maximum(np.append(step, 0.0), np.insert(step, 0, 0.0))

        moved = np.hypot(*np.diff(xy_m, axis=0).T) + np.abs(np.diff(yaw_rad)) * reach_m
        return cls(xy_m, yaw_rad, bottom_z_m, drift_m(start_xy_yaw), drift_m(end_xy_yaw), to_neighbours(moved),
                   to_neighbours(np.abs(np.diff(bottom_z_m))))


@dataclass(frozen=True)
class Clash:
    """The first sample breaking the rule: which block and when."""

    block: str
    index: int


class ArchRule:
    """The clearance rule of one leg: its part, the blocks near it and what each end of the leg stands on
    (a *support*: the part rests on or above it there) or beside (closer than the margin there)."""

    def __init__(self, part: Part, blocks: Sequence[Block], *, ends_xy_yaw, ends_bottom_z_m, margin_m: float,
                 column_tol_m: float):
        self.part, self.blocks, self.margin_m, self.column_tol_m = part, tuple(blocks), margin_m, column_tol_m
        ends = np.array(ends_xy_yaw, dtype=float)
        bottoms = np.asarray(ends_bottom_z_m, dtype=float)
        corners = np.array([b.corners_m for b in self.blocks]).reshape(-1, 4, 2)
        n = len(corners)
        at_rest = part.gaps_m(np.broadcast_to(ends[:, :2], (n, 2, 2)), np.broadcast_to(ends[:, 2], (n, 2)),
                              corners[:, None]).reshape(-1, 2)
        tops = np.array([b.top_z_m for b in self.blocks])[:, None]
        self._support = np.any((at_rest <= _TOL_M) & (bottoms >= tops - _TOL_M), axis=1)
        closest = at_rest.min(axis=1)
        self._gap_required_m = np.where(closest < margin_m, np.maximum(closest - column_tol_m, 0.0), margin_m)
        self._tops_z_m = tops[:, 0]
        self.highest_z_m = float(self._tops_z_m.max()) + margin_m
        self._corners_m = corners
        self._centres_m = self._corners_m.mean(axis=1)
        self._radii_m = np.linalg.norm(self._corners_m - self._centres_m[:, None], axis=-1).max(axis=1) + part.reach_m

    def gap_table(self, xy_m: np.ndarray, yaw_rad: np.ndarray, slack_m: float = 0.0,
                  bottom_z_m: np.ndarray | None = None) -> np.ndarray:
        """Exact sideways gaps (N, blocks) of the part at N poses, +inf where the bounding circles are farther
        apart than the margin plus `slack_m` (too far to matter) or, given the part's lowest bottom there, where
        it is the margin above the block (high enough not to matter)."""
        gaps = np.full((len(xy_m), len(self.blocks)), np.inf)
        near = (np.linalg.norm(xy_m[:, None, :] - self._centres_m, axis=-1)
                < self._radii_m + self.margin_m + slack_m)
        if bottom_z_m is not None:
            near &= bottom_z_m[:, None] < self._tops_z_m + self.margin_m
        sample, block = np.nonzero(near)
        if sample.size:
            gaps[sample, block] = self.part.gaps_m(xy_m[sample], yaw_rad[sample], self._corners_m[block])
        return gaps

    def first_clash(self, path: PartPath) -> Clash | None:
        """The first sample of `path` that breaks the rule, or None when the whole path keeps it."""
        gaps = self.gap_table(path.xy_m, path.yaw_rad, float(path.step_m.max(initial=0.0)),
                              path.bottom_z_m - path.step_z_m)
        return self.judge(path.bottom_z_m, path.step_z_m, np.minimum(path.from_start_m, path.from_end_m),
                          path.step_m, gaps)

    def judge(self, bottom_z_m, step_z_m, drift_m, step_m, gaps_m) -> Clash | None:
        """The first sample breaking the rule, from the part's bottom (N,), its distance from the nearer end
        pose (N,), how far it moves to its neighbouring samples up or down and sideways (N,), and its gaps
        to the blocks (N, blocks; `gap_table`)."""
        # Each sample stands for the motion to its neighbours: as low, as far out and as close as that gets.
        bottom = bottom_z_m - step_z_m
        tops = self._tops_z_m
        exact = np.asarray(gaps_m)
        sample, block = np.nonzero((bottom[:, None] < tops + self.margin_m - _TOL_M) & np.isfinite(exact))
        if sample.size == 0:
            return None
        exact = exact[sample, block]
        gaps = exact - step_m[sample]
        in_column = (drift_m + step_m <= self.column_tol_m)[sample]
        required = self._gap_required_m[block]
        # Contact is judged on the sample itself: a part moving away from what it touches gains gap.
        touching = (exact <= _TOL_M) & (bottom[sample] < tops[block] - _TOL_M)
        bad = np.where(self._support[block],
                       ~in_column & (gaps < self.margin_m - _TOL_M),  # left straight up until the margin above it
                       ((required > _TOL_M) & (gaps < required - _TOL_M)) | (touching & ~in_column))
        if not bad.any():
            return None
        first = int(np.argmin(np.where(bad, sample, np.iinfo(np.int64).max)))
        return Clash(self.blocks[block[first]].name, int(sample[first]))


@dataclass(frozen=True)
class CellBlocks:
    """The fixed blocks of a scenario's cell and how to make the ones that change box by box."""

    belt: Block
    #: The end stop; None with conveyor tracking (no stop).
    stop: Block | None
    pallet: Block
    belt_far_end_x_m: float
    belt_half_width_m: float
    belt_centre_y_m: float
    box_top_on_belt_z_m: float
    box_half_size_m: tuple[float, float]

    def waiting_boxes(self, pick_x_m: float, clear_m: float) -> Block | None:
        """The belt upstream of a box picked at `pick_x_m`, `clear_m` beyond it; None when nothing is left."""
        start_x = pick_x_m + self.box_half_size_m[0] + max(clear_m, 0.0)
        if start_x >= self.belt_far_end_x_m:
            return None
        centre = ((start_x + self.belt_far_end_x_m) / 2.0, self.belt_centre_y_m)
        half = ((self.belt_far_end_x_m - start_x) / 2.0, self.belt_half_width_m)
        return Block("boxes waiting on the belt", rectangles(centre, half, 0.0), self.box_top_on_belt_z_m)

    def box_at_pick(self, x_m: float, y_m: float, yaw_rad: float) -> Block:
        """The box lying at the pick (what the empty cup comes down onto)."""
        return Block("box at the pick", rectangles((x_m, y_m), self.box_half_size_m, yaw_rad),
                     self.box_top_on_belt_z_m)

    def carrying(self, placed: Sequence[Cell], pick) -> list[Block]:
        """What the box carried from `pick` (a `PickPose`) to the pallet must keep clear of."""
        waiting = self.waiting_boxes(pick.x_m, pick.belt_clear_m)
        return [*self._fixed, *self.placed(placed, self.box_half_size_m), *([waiting] if waiting else [])]

    def returning(self, placed: Sequence[Cell], pick) -> list[Block]:
        """What the empty cup keeps clear of on its way to the box at `pick` (a `PickPose`, None: home)."""
        blocks = [*self._fixed, *self.placed(placed, self.box_half_size_m)]
        if pick is not None:
            waiting = self.waiting_boxes(pick.x_m, pick.belt_clear_m)
            blocks += [self.box_at_pick(pick.x_m, pick.y_m, pick.box_yaw_rad), *([waiting] if waiting else [])]
        return blocks

    @property
    def _fixed(self) -> list[Block]:
        return [self.belt, *([self.stop] if self.stop is not None else []), self.pallet]

    @staticmethod
    def placed(cells: Sequence[Cell], box_half_size_m: tuple[float, float]) -> list[Block]:
        """One block per box already on the pallet."""
        return [Block(f"placed box {c.index}", rectangles(c.centre_m[:2], box_half_size_m, c.box_yaw_rad), c.top_z_m)
                for c in cells]


def cell_blocks(scenario: Scenario) -> CellBlocks:
    """The belt surface, end stop (when there is one) and pallet of `scenario` as blocks."""
    belt = conveyor_geometry(scenario)
    box_x, box_y, box_h = (float(v) for v in mm_to_m(np.array(scenario.boxes.size_mm)))
    half_w = belt.width_m / 2.0
    pallet = scenario.pallet
    pallet_half = tuple(float(v) / 2.0 for v in mm_to_m(np.array(pallet.size_mm)))
    return CellBlocks(
        belt=Block("belt", rectangles((belt.stop_face_x_m + belt.length_m / 2.0, belt.centre_y_m),
                                      (belt.length_m / 2.0, half_w), 0.0), belt.top_z_m),
        stop=Block("end stop", rectangles((belt.stop_face_x_m - STOP_THICKNESS_M / 2.0, belt.centre_y_m),
                                          (STOP_THICKNESS_M / 2.0, half_w), 0.0), belt.stop_top_z_m)
        if belt.has_stop else None,
        pallet=Block("pallet", rectangles((float(mm_to_m(pallet.centre_x_mm)), float(mm_to_m(pallet.centre_y_mm))),
                                          pallet_half, float(deg_to_rad(pallet.yaw_deg))),
                     float(mm_to_m(pallet.top_z_mm))),
        belt_far_end_x_m=belt.far_end_x_m,
        belt_half_width_m=half_w,
        belt_centre_y_m=belt.centre_y_m,
        box_top_on_belt_z_m=belt.top_z_m + box_h,
        box_half_size_m=(box_x / 2.0, box_y / 2.0),
    )


def belt_clear_upstream_m(pick_x_m: float, other_box_xs_m: Sequence[float], frame_edge_x_m: float,
                          box_length_m: float) -> float:
    """How far upstream of a box at `pick_x_m` the belt is seen clear: up to the nearest other box seen
    upstream, else up to the frame's upstream edge less a box length (a box cut by the edge may go
    unseen). 0 when nothing can be said."""
    near_face_m = pick_x_m + box_length_m / 2.0
    upstream = [x - box_length_m / 2.0 for x in other_box_xs_m if x > pick_x_m]
    limit_m = min(upstream) if upstream else frame_edge_x_m - box_length_m
    return max(limit_m - near_face_m, 0.0)
