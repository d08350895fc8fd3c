"""`hil workspace`: sample joint space, report reach and plot the reachable tool points."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hil.cli.common import EXIT_OK, add_json_option, console, fail, output_file, round_mm, write_json
from hil.cli.kinematics_args import add_urdf_option, geometry_from_args
from hil.config import load_scenario
from hil.kinematics import sample_workspace, workspace_stats
from hil.planning.pallet import pallet_cells
from hil.units import m_to_mm


def register(subparsers) -> None:
    """Add the `workspace` subcommand."""
    parser = subparsers.add_parser(
        "workspace",
        help="sample joint space and report the reach",
        description="Sample each revolute joint at N values over its range (N^3 poses), report reach from "
        "the J1 axis and the X/Y extent, and optionally plot the reachable tool points.",
    )
    parser.add_argument("--samples", type=int, default=36, metavar="N", help="values per joint (default 36)")
    parser.add_argument("--png", type=output_file, default=None, metavar="PATH", help="write a plot of the tool points")
    parser.add_argument("--scenario", default=None, help="mark this scenario's pick point and pallet cells on the plot")
    add_urdf_option(parser)
    add_json_option(parser)
    parser.set_defaults(handler=run)


def _scenario_marks(name: str | None) -> list[tuple[float, float, str]]:
    if name is None:
        return []
    scenario = load_scenario(name)
    marks = [(scenario.conveyor.pick_x_mm, scenario.conveyor.pick_y_mm, "pick")]
    layer_one = [c for c in pallet_cells(scenario) if c.layer == 1]
    return marks + [(float(m_to_mm(c.centre_m[0])), float(m_to_mm(c.centre_m[1])), str(c.index)) for c in layer_one]


def _write_png(path: Path, geometry, points, marks_mm) -> None:
    from hil.plots import workspace_png  # matplotlib: only when a plot is asked for

    try:
        workspace_png(path, m_to_mm(points), base_x_mm=float(m_to_mm(geometry.base_x_m)),
                      max_reach_mm=float(m_to_mm(geometry.max_reach_m)), marks_mm=marks_mm)
    except OSError as exc:  # checked while parsing, but the disk may have changed since
        fail(f"{path}: cannot write PNG ({exc.strerror})")


def run(args) -> int:
    """Sample, report, plot."""
    if not 2 <= args.samples <= 200:
        fail(f"--samples: {args.samples} is outside 2..200")
    marks_mm = _scenario_marks(args.scenario)  # a bad scenario fails before the sampling
    geometry = geometry_from_args(args)
    points = sample_workspace(geometry, args.samples)
    stats = workspace_stats(geometry, points)
    data: dict[str, Any] = {
        "samples": stats.samples,
        "max_reach_mm": round_mm(stats.max_reach_m, 3),
        "min_reach_mm": round_mm(stats.min_reach_m, 3),
        "x_range_mm": [round_mm(v, 3) for v in stats.x_range_m],
        "y_range_mm": [round_mm(v, 3) for v in stats.y_range_m],
        "analytic_max_reach_mm": round_mm(geometry.max_reach_m, 3),
    }
    console.print(f"{stats.samples:,} poses ({args.samples} per revolute joint)")
    console.print(f"reach from the J1 axis: {data['min_reach_mm']:.1f} .. {data['max_reach_mm']:.1f} mm "
                  f"(analytic maximum l1 + l2 + l3 = {data['analytic_max_reach_mm']:.1f} mm)")
    console.print(f"x: {data['x_range_mm'][0]:.1f} .. {data['x_range_mm'][1]:.1f} mm, "
                  f"y: {data['y_range_mm'][0]:.1f} .. {data['y_range_mm'][1]:.1f} mm")
    if args.png:
        _write_png(args.png, geometry, points, marks_mm)
        console.print(f"plot written to {args.png}")
    write_json(args.json, data)
    return EXIT_OK
