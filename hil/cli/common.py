"""Shared pieces of the subcommands: JSON output, the console, exit codes."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

from rich.console import Console

EXIT_OK = 0
EXIT_NEGATIVE = 1
EXIT_BAD_INPUT = 2

# Wide enough for the cell tables when output is piped to a file or a CI log.
console = Console(highlight=False, width=None if sys.stdout.isatty() else 200)


def fail(message: str) -> int:
    """Print a one-line error and exit with the bad-input code."""
    print(f"hil: error: {message}", file=sys.stderr)
    raise SystemExit(EXIT_BAD_INPUT)


def add_json_option(parser) -> None:
    """The `--json PATH` option every subcommand has."""
    parser.add_argument("--json", type=Path, metavar="PATH", help="write the machine-readable result here")


def write_json(path: Path | None, data: dict[str, Any]) -> None:
    """Write `data` as JSON to `path` (when given); `-` means standard output."""
    if path is None:
        return
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    if str(path) == "-":
        sys.stdout.write(text)
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        fail(f"{path}: cannot write JSON ({exc.strerror})")


def round_mm(value_m: float, digits: int = 3) -> float:
    """Metres to millimetres, rounded for output."""
    return round(float(value_m) * 1000.0, digits)


def round_deg(value_rad: float, digits: int = 3) -> float:
    """Radians to degrees, rounded for output."""
    return round(math.degrees(float(value_rad)), digits)
