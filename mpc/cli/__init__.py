"""The ``speedmpc`` command line: one module per command, each adding itself with ``add_command``.

Commands of other installed packages join through the entry-point group
``speedmpc.commands`` (an ``add_command(subparsers)`` function each; the benchmarks add
``bench`` this way). Bad input ends with one line ``speedmpc: error: ...`` and exit status 2,
never a traceback; results are written atomically.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points

from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.cli import calibrate, export_c, inspect, listing, run, sumo, sweep, validate

COMMANDS = (listing, run, validate, inspect, calibrate, export_c, sumo, sweep)
"""The command modules of this package, in the order of ``speedmpc --help``."""
ENTRY_POINT_GROUP = "speedmpc.commands"
"""Entry-point group of commands added by other packages."""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command."""
    parser = argparse.ArgumentParser(
        prog="speedmpc",
        description="Closed-loop vehicle speed-control studies on a CasADi longitudinal model.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in COMMANDS:
        module.add_command(subparsers)
    for entry in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        entry.load()(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``speedmpc`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except SpeedmpcError as exc:
        print(f"speedmpc: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("speedmpc: interrupted; files already written are complete", file=sys.stderr)
        return 130

