"""The `hil` command: one subcommand per module, each with `register(subparsers)`.

Exit codes: 0 success, 1 negative verdict (infeasible, unstable, failed run), 2 bad input.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from hil import __version__
from hil.cli.common import EXIT_OK, console, fail
from hil.errors import ConfigError

# Subcommand modules in help order; each defines `register(subparsers)`.
COMMANDS = ("validate", "ik", "fk", "workspace", "stack", "plan", "calibrate", "run", "sweep", "plc-emulator")


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line with exit code 2 (its default code too)."""

    def error(self, message):
        # No usage block: one line naming the argument, and `--help` has the rest.
        fail(f"{self.prog}: {message}; see {self.prog} --help")


def build_parser() -> argparse.ArgumentParser:
    """The full `hil` argument parser."""
    parser = _Parser(prog="hil", description="SCARA palletizing hardware-in-the-loop testbed.")
    parser.add_argument("--version", action="version", version=f"hil {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    subparsers.required = True
    for name in COMMANDS:
        importlib.import_module(f"hil.cli.{name.replace('-', '_')}").register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the `hil` command; returns the exit code."""
    args = build_parser().parse_args(argv)
    if str(getattr(args, "json", "")) == "-":
        console.file = sys.stderr  # keep standard output pure JSON
    try:
        return int(args.handler(args))
    except ConfigError as exc:
        return fail(str(exc))
    except KeyboardInterrupt:
        print("hil: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        sys.stderr.close()  # output piped into `head` and friends: not an error
        return EXIT_OK
