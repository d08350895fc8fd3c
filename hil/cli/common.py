"""Shared pieces of the subcommands: argument types, JSON output, the console, exit codes.

Argument types check values while the command line is parsed, before any work starts: numbers
must be finite (`finite_float`), output paths writable (`output_file`, `output_dir`). A bad
value is one line naming the argument, with exit code 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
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


def finite_float(text: str) -> float:
    """argparse type: a finite number (NaN and infinities are refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number ({text!r})") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number (got {text})")
    return value


def output_file(text: str) -> Path:
    """argparse type: a file path that can be written (missing parent directories will be created)."""
    path = Path(text)
    _raise_unless_writable(path, directory=False)
    return path


def output_dir(text: str) -> Path:
    """argparse type: a directory that files can be written in (created when missing)."""
    path = Path(text)
    _raise_unless_writable(path, directory=True)
    return path


def json_output(text: str) -> Path:
    """argparse type of `--json`: a writable file path, or `-` for standard output."""
    return Path(text) if text == "-" else output_file(text)


def _raise_unless_writable(path: Path, *, directory: bool) -> None:
    problem = unwritable_reason(path, directory=directory)
    if problem is not None:
        raise argparse.ArgumentTypeError(f"cannot write {path} ({problem})")


def unwritable_reason(path: Path, *, directory: bool = False) -> str | None:
    """Why `path` cannot be written as a file (or filled as a directory), or None when it can."""
    try:
        if path.exists() and path.is_dir() != directory:
            return "is a directory" if path.is_dir() else "not a directory"
        folder = path if directory else path.parent
        while not folder.exists():
            folder = folder.parent
        if not folder.is_dir():
            return f"{folder} is not a directory"
        if path.is_file():
            with open(path, "ab"):  # append mode: opens for writing without touching the content
                return None
        # An unnamed temporary file: proves the folder takes new files (os.access does not, e.g. as root
        # in /proc) and leaves nothing behind.
        with tempfile.TemporaryFile(dir=folder):
            return None
    except OSError as exc:
        return exc.strerror or str(exc)


def add_json_option(parser) -> None:
    """The `--json PATH` option every subcommand has (checked writable while parsing)."""
    parser.add_argument("--json", type=json_output, metavar="PATH",
                        help="write the machine-readable result here (- for standard output)")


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
