"""`hil fk T1_DEG T2_DEG T3_DEG`: the tool point for joint angles."""

from __future__ import annotations

from typing import cast

import numpy as np

from hil.cli.common import EXIT_NEGATIVE, EXIT_OK, add_json_option, finite_float, write_json
from hil.cli.kinematics_args import add_urdf_option, geometry_from_args, print_solution, solution_json
from hil.kinematics import IkSolution, forward, margin_array, violations
from hil.units import deg_to_rad, mm_to_m


def register(subparsers) -> None:
    """Add the `fk` subcommand."""
    parser = subparsers.add_parser(
        "fk",
        help="forward kinematics for joint angles",
        description="Tool point and yaw for joint angles in degrees. Exit 1 when a joint is outside its limit.",
    )
    for name in ("t1_deg", "t2_deg", "t3_deg"):
        parser.add_argument(name, type=finite_float, metavar=name.upper())
    parser.add_argument("--z-mm", type=finite_float, default=None, help="tool height, checked against the Z stroke")
    add_urdf_option(parser)
    add_json_option(parser)
    parser.set_defaults(handler=run)


def run(args) -> int:
    """Compute, print and write the tool point."""
    geometry = geometry_from_args(args)
    q = deg_to_rad(np.array([args.t1_deg, args.t2_deg, args.t3_deg]))
    x_m, y_m, tool_rad = forward(geometry, q)
    z_joint = None if args.z_mm is None else geometry.z_joint_for_tool_height(mm_to_m(args.z_mm))
    solution = IkSolution(
        joints_rad=cast("tuple[float, float, float]", tuple(float(v) for v in q)),
        tool_rad=float(tool_rad),
        elbow="right" if q[1] < 0 else "left",
        margin_rad=float(margin_array(geometry, q)),
        violations=tuple(violations(geometry, q, z_joint)),
    )
    data = solution_json(geometry, solution, x_m, y_m)
    if args.z_mm is not None:
        data["z_mm"] = args.z_mm
    print_solution(data)
    write_json(args.json, data)
    return EXIT_OK if solution.within_limits else EXIT_NEGATIVE
