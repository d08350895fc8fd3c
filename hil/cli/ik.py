"""`hil ik X_MM Y_MM`: joint angles for a tool point."""

from __future__ import annotations

from hil.cli.common import EXIT_NEGATIVE, EXIT_OK, add_json_option, console, finite_float, write_json
from hil.cli.kinematics_args import add_urdf_option, geometry_from_args, print_solution, solution_json
from hil.errors import UnreachableError
from hil.kinematics import solve
from hil.units import deg_to_rad, mm_to_m


def register(subparsers) -> None:
    """Add the `ik` subcommand."""
    parser = subparsers.add_parser(
        "ik",
        help="inverse kinematics for a tool point",
        description="Joint angles that put the tool point at (X, Y) mm in the robot frame. Without --tool-deg "
        "the tool yaw (and elbow) with the largest joint-limit margin is chosen. Exit 1 when the answer breaks "
        "a joint limit or the point is out of reach.",
    )
    parser.add_argument("x_mm", type=finite_float, metavar="X_MM")
    parser.add_argument("y_mm", type=finite_float, metavar="Y_MM")
    parser.add_argument("--tool-deg", type=finite_float, default=None, help="tool yaw (default: chosen for margin)")
    parser.add_argument("--elbow", choices=("left", "right"), default=None, help="left: θ2 > 0, right: θ2 < 0")
    add_urdf_option(parser)
    add_json_option(parser)
    parser.set_defaults(handler=run)


def run(args) -> int:
    """Solve, print and write the answer."""
    geometry = geometry_from_args(args)
    x_m, y_m = mm_to_m(args.x_mm), mm_to_m(args.y_mm)
    tool_rad = None if args.tool_deg is None else deg_to_rad(args.tool_deg)
    try:
        solution = solve(geometry, x_m, y_m, tool_rad, args.elbow or "auto")
    except UnreachableError as exc:
        console.print(f"[red]out of reach[/red]: {exc}")
        write_json(
            args.json,
            {
                "joints_deg": None,
                "x_mm": args.x_mm,
                "y_mm": args.y_mm,
                "tool_deg": args.tool_deg,
                "elbow": args.elbow,
                "within_limits": False,
                "violations": [f"out of reach: {exc}"],
            },
        )
        return EXIT_NEGATIVE
    data = solution_json(geometry, solution, x_m, y_m)
    print_solution(data)
    write_json(args.json, data)
    return EXIT_OK if solution.within_limits else EXIT_NEGATIVE
