"""Arguments and JSON shared by `hil ik` and `hil fk`."""

from __future__ import annotations

from pathlib import Path

from hil.cli.common import console, round_deg, round_mm
from hil.kinematics import IkSolution, ScaraGeometry, load_geometry
from hil.paths import robot_urdf


def add_urdf_option(parser) -> None:
    """`--urdf PATH`, defaulting to the bundled SCARA."""
    parser.add_argument("--urdf", type=Path, default=None, help="robot URDF (default: the bundled scara.urdf)")


def geometry_from_args(args) -> ScaraGeometry:
    """The arm geometry named by `--urdf`."""
    return load_geometry((args.urdf or robot_urdf()).resolve())


def solution_json(geometry: ScaraGeometry, solution: IkSolution, x_m: float, y_m: float) -> dict:
    """The shared `ik`/`fk` JSON shape."""
    return {
        "joints_deg": [round_deg(q, 6) for q in solution.joints_rad],
        "x_mm": round_mm(x_m, 6),
        "y_mm": round_mm(y_m, 6),
        "tool_deg": round_deg(solution.tool_rad, 6),
        "elbow": solution.elbow,
        "within_limits": solution.within_limits,
        "violations": list(solution.violations),
    }


def print_solution(data: dict) -> None:
    """One readable line per fact."""
    joints = ", ".join(f"{v:.3f}" for v in data["joints_deg"])
    console.print(f"joints (θ1, θ2, θ3): [{joints}] deg   elbow: {data['elbow']}")
    console.print(f"tool point: x = {data['x_mm']:.3f} mm, y = {data['y_mm']:.3f} mm, yaw = {data['tool_deg']:.3f} deg")
    if data["within_limits"]:
        console.print("[green]within joint limits[/green]")
    for violation in data["violations"]:
        console.print(f"[red]limit violated[/red]: {violation}")
