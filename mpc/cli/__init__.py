"""The ``speedmpc`` command line: one module per command, its arguments in :mod:`speedmpc.mpc.cli.commands`.

Building the parser is light (``speedmpc --help`` loads neither CasADi nor SciPy nor
matplotlib); a command's module is imported when it runs. Commands of other installed
packages join through the entry-point group ``speedmpc.commands`` (an
``add_command(subparsers)`` function each; the benchmarks add ``bench`` this way). Bad input
ends with one line ``speedmpc: error: ...`` and exit status 2, never a traceback; results are
written atomically.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points

from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.atomic import shown
from speedmpc.mpc.cli import commands, signals
from speedmpc.mpc.cli.progress import finish_line

ENTRY_POINT_GROUP = "speedmpc.commands"
"""Entry-point group of commands added by other packages."""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command."""
    parser = argparse.ArgumentParser(
        prog="speedmpc",
        description="Closed-loop vehicle speed-control studies on a CasADi longitudinal model.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    commands.add_commands(subparsers)
    for entry in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        entry.load()(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``speedmpc`` console script; returns the exit status.

    Bad input and unusable output folders: one line, status 2. A run that failed: one line
    per failed run (from the command), status 1. SIGINT and SIGTERM stop the command at the
    next sample with one line, status 130 and 143; files already written are complete.
    """
    with signals.handled():
        try:
            args = build_parser().parse_args(argv)
            status = args.handler(args)
        except SpeedmpcError as exc:
            if signals.received() is None:
                return _fail(f"speedmpc: error: {exc}", 2)
            status = None
        except OSError as exc:
            if signals.received() is None:
                where = f"{shown(exc.filename)}: " if exc.filename else ""
                return _fail(f"speedmpc: error: {where}{exc.strerror or exc}", 2)
            status = None
        except (KeyboardInterrupt, signals.Terminated):
            status = None
        except Exception:
            if signals.received() is None:
                raise
            status = None  # native code turned the signal into its own error
        if status is not None and signals.received() is None:
            return status
        signal = signals.received()
        return _fail(
            f"speedmpc: {signals.NAMES.get(signal, 'interrupted')}; files already written are complete",
            signals.exit_status(signal),
        )


def _fail(line: str, status: int) -> int:
    signals.quiet()
    finish_line()
    print(line, file=sys.stderr, flush=True)
    return status
