"""`hil validate SCENARIO`: every pose the scenario needs, checked against reach and joint limits."""

from __future__ import annotations

from rich.table import Table

from hil.cli.common import EXIT_NEGATIVE, EXIT_OK, add_json_option, console, round_deg, round_mm, write_json
from hil.config import load_scenario
from hil.planning.feasibility import CellCheck, FeasibilityReport, check_scenario


def register(subparsers) -> None:
    """Add the `validate` subcommand."""
    parser = subparsers.add_parser(
        "validate",
        help="check every pick/place pose against reach and joint limits",
        description="Check every pose the scenario needs (pick, approach, place, clearance, home) against "
        "reach and joint limits. Exit 0 when all are feasible, 1 otherwise (with a suggested pallet shift).",
    )
    parser.add_argument("scenario", help="scenario TOML file or bundled name (default, smoke, paper)")
    add_json_option(parser)
    parser.set_defaults(handler=run)


def cell_json(check: CellCheck) -> dict:
    """One pallet cell's row, in the documented JSON shape."""
    x, y, _ = check.cell.centre_m
    place = check.grasp.place if check.grasp else None
    return {
        "index": check.cell.index,
        "layer": check.cell.layer,
        "x_mm": round_mm(x),
        "y_mm": round_mm(y),
        "z_mm": round_mm(check.cell.top_z_m),
        "tool_deg": round_deg(place.tool_rad) if place else None,
        "elbow": place.elbow if place else None,
        "joints_deg": [round_deg(q) for q in place.joints_rad] if place else None,
        "margin_deg": round_deg(check.grasp.margin_rad) if check.grasp else None,
        "violations": list(check.violations),
    }


def report_json(name: str, report: FeasibilityReport) -> dict:
    """The whole validation result, in the documented JSON shape."""
    suggestion = None
    if report.suggestion_m is not None:
        suggestion = {"dx_mm": round_mm(report.suggestion_m[0], 1), "dy_mm": round_mm(report.suggestion_m[1], 1)}
    return {
        "scenario": name,
        "feasible": report.feasible,
        "cells": [cell_json(c) for c in report.cells],
        "global_violations": list(report.global_violations),
        "suggestion": suggestion,
    }


def _table(rows: list[dict]) -> Table:
    table = Table(title="Pallet cells (tool pose at place)")
    for column in ("#", "layer", "x mm", "y mm", "z mm", "tool °", "elbow", "θ1 °", "θ2 °", "θ3 °", "margin °", "violations"):
        table.add_column(column, justify="right" if column not in ("elbow", "violations") else "left")
    for row in rows:
        joints = row["joints_deg"] or [None] * 3
        cells = [row["index"], row["layer"], row["x_mm"], row["y_mm"], row["z_mm"], row["tool_deg"], row["elbow"], *joints, row["margin_deg"]]
        text = ["-" if v is None else (f"{v:.1f}" if isinstance(v, float) else str(v)) for v in cells]
        style = "red" if row["violations"] else None
        table.add_row(*text, "; ".join(row["violations"]) or "ok", style=style)
    return table


def run(args) -> int:
    """Validate the scenario and print/write the result."""
    scenario = load_scenario(args.scenario)
    report = check_scenario(scenario)
    data = report_json(scenario.name, report)
    console.print(_table(data["cells"]))
    for problem in report.global_violations:
        console.print(f"[red]{problem}[/red]")
    failing = [c["index"] for c in data["cells"] if c["violations"]]
    if report.feasible:
        console.print(f"[green]feasible[/green]: all {len(data['cells'])} cells reachable with the required margin")
    else:
        console.print(f"[red]infeasible[/red]: cells {', '.join(map(str, failing)) or 'none'} fail")
        if data["suggestion"]:
            s = data["suggestion"]
            console.print(f"suggestion: move the pallet by dx = {s['dx_mm']:+.1f} mm, dy = {s['dy_mm']:+.1f} mm")
        else:
            console.print("no pallet translation within 400 mm makes every cell feasible")
    write_json(args.json, data)
    return EXIT_OK if report.feasible else EXIT_NEGATIVE
