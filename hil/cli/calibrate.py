"""`hil calibrate [SCENARIO]`: fit the pixel-to-world map and measure its accuracy.

Without `--points` the circle plate is rendered in the simulated cell, the quadratic map (and a
homography for comparison) is fitted, and both are scored on test boxes at random poses against
pybullet ground truth. With `--points CSV` the measured pairs of a real camera are fitted and the
errors are the fit residuals.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, get_args

import numpy as np
from rich.table import Table

from hil.cli.common import EXIT_NEGATIVE, EXIT_OK, add_json_option, console, fail, output_file, write_json
from hil.config import CalibrationConfig, load_scenario
from hil.units import m_to_mm

if TYPE_CHECKING:
    from hil.vision.calibration import Calibration
    from hil.vision.evaluate import CalibrationResult, ErrorTable

MODELS = get_args(CalibrationConfig.model_fields["model"].annotation)


def register(subparsers) -> None:
    """Add the `calibrate` subcommand."""
    parser = subparsers.add_parser(
        "calibrate",
        help="fit the pixel-to-world map and report its accuracy",
        description="Render the circle plate, fit the quadratic pixel-to-world map (paper's coefficient order "
        "[u², v², u·v, u, v, 1], world in mm) and a homography, and report mean/max/std of |error| in X and Y "
        "on random test boxes against ground truth. With --points, fit measured pairs instead and report the "
        "fit residuals. Exit 0 when the scenario's accuracy goal is met, 1 when not, 2 on bad input.",
    )
    parser.add_argument(
        "scenario", nargs="?", default="default", help="scenario TOML file or bundled name (default: default)"
    )
    parser.add_argument("--points", type=Path, metavar="CSV", help="measured pairs, header u_px,v_px,x_mm,y_mm")
    parser.add_argument("--model", choices=MODELS, help="model to report and save (default: vision.calibration.model)")
    parser.add_argument("--save", type=output_file, metavar="PATH", help="write the fitted coefficients JSON here")
    add_json_option(parser)
    parser.set_defaults(handler=run)


def run(args) -> int:
    """Calibrate, print coefficients and the error table, save and write JSON."""
    # Imported here, not at the top: every `hil` start-up builds all subparsers, and pybullet and OpenCV
    # would slow each command and print pybullet's banner on standard output.
    from hil.vision.calibration import CalibrationError, read_pairs_csv
    from hil.vision.evaluate import Pairs, calibrate, calibrate_pairs

    scenario = load_scenario(args.scenario)
    model = args.model or scenario.vision.calibration.model
    if args.points is not None:
        pixels, world = read_pairs_csv(args.points)
        result = calibrate_pairs(Pairs(pixels, world), model=model)
        source = f"fit residuals, {len(pixels)} pairs"
    else:
        try:
            result = calibrate(scenario, np.random.default_rng(scenario.seed), model=model)
        except CalibrationError as exc:
            console.print(f"[red]calibration failed[/red]: {exc}")
            return EXIT_NEGATIVE
        source = f"{result.errors.points} random test boxes"
    goal = {"mean_mm": scenario.vision.calibration.goal_mean_mm, "max_mm": scenario.vision.calibration.goal_max_mm}
    _print(result, source, **goal)
    if args.save is not None:
        _save(result.calibration, args.save)
    write_json(args.json, result_json(result, **goal))
    return EXIT_OK if result.meets(**goal) else EXIT_NEGATIVE


def result_json(result: CalibrationResult, *, mean_mm: float, max_mm: float) -> dict:
    """The documented JSON: coefficients, fit RMS, test point count, error table, comparison, and the verdict
    against the goal (`mean_mm`, `max_mm`)."""
    data = result.calibration.to_json()
    data |= {"test_points": result.errors.points, "errors_mm": result.errors.to_json()}
    data["compare"] = {
        name: calibration.to_json() | {"errors_mm": errors.to_json()}
        for name, (calibration, errors) in result.compare.items()
    }
    data |= {
        "missed_test_boxes": result.missed_test_boxes,
        "goal_mm": {"mean": mean_mm, "max": max_mm},
        "goal_met": result.meets(mean_mm=mean_mm, max_mm=max_mm),
    }
    return data


def _save(calibration: Calibration, path: Path) -> None:
    try:
        calibration.save(path)
    except OSError as exc:
        fail(f"{path}: cannot write calibration ({exc.strerror})")
    console.print(f"saved {calibration.model} coefficients to {path}")


def _coefficients_table(calibration: Calibration) -> Table:
    from hil.vision.calibration import QUADRATIC_TERMS

    if calibration.model == "quadratic":
        table = Table(title="Quadratic map, pixels to mm")
        for column in ("term", "a (X)", "b (Y)"):
            table.add_column(column, justify="right")
        for term, a, b in zip(QUADRATIC_TERMS, *calibration.coefficients):
            table.add_row(term, f"{a:.9e}", f"{b:.9e}")
        return table
    table = Table(title="Homography, pixels to mm")
    for column in ("H", "col 1", "col 2", "col 3"):
        table.add_column(column, justify="right")
    for index, row in enumerate(calibration.coefficients, start=1):
        table.add_row(f"row {index}", *(f"{value:.9e}" for value in row))
    return table


def _errors_table(rows: Sequence[tuple[str, ErrorTable]], source: str) -> Table:
    table = Table(title=f"|error| in mm, {source}")
    for column in ("model", "X mean", "X max", "X std", "Y mean", "Y max", "Y std"):
        table.add_column(column, justify="right" if column != "model" else "left")
    for name, errors in rows:
        stats = [errors.x.mean_mm, errors.x.max_mm, errors.x.std_mm, errors.y.mean_mm, errors.y.max_mm, errors.y.std_mm]
        table.add_row(name, *(f"{value:.4f}" for value in stats))
    return table


def _print(result: CalibrationResult, source: str, *, mean_mm: float, max_mm: float) -> None:
    calibration = result.calibration
    console.print(_coefficients_table(calibration))
    plane = "" if calibration.plane_z_m is None else f", plane z = {m_to_mm(calibration.plane_z_m):.1f} mm"
    console.print(f"fit RMS {calibration.rms_fit_mm:.4f} mm{plane}")
    rows = [(calibration.model, result.errors)] + [(name, errors) for name, (_, errors) in result.compare.items()]
    console.print(_errors_table(rows, source))
    if result.missed_test_boxes:
        console.print(f"[yellow]{result.missed_test_boxes} test boxes were missed or mislabelled[/yellow]")
    met = result.meets(mean_mm=mean_mm, max_mm=max_mm)
    verdict = "[green]accuracy goal met[/green]" if met else "[red]accuracy goal not met[/red]"
    console.print(f"{verdict}: {calibration.model} mean <= {mean_mm:g} mm and max <= {max_mm:g} mm in X and in Y")

