"""The ``speedmpc bench`` sub-command: all benchmarks against peers in one run."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path


def _bench(args) -> int:
    from speedmpc.benchmarks.harness import FULL, QUICK, run_all, write_report  # heavy: only when it runs

    config = QUICK if args.quick else FULL
    if args.mpc_duration is not None:
        config = dataclasses.replace(config, mpc_duration=args.mpc_duration)
    start = time.perf_counter()
    report = run_all(config, progress=lambda message: print(message, file=sys.stderr, flush=True))
    paths = write_report(report, args.out)
    print((Path(args.out) / "bench.md").read_text(encoding="utf-8"))
    print(f"wrote {len(paths)} files to {args.out} in {time.perf_counter() - start:.1f} s")
    return 0


def _drive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 1.0 <= value <= 100.0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a number of seconds in [1, 100]")
    return value


def add_command(subparsers) -> None:
    """Add ``bench [--quick] [--out DIR]`` to the ``speedmpc`` sub-command parsers."""
    bench = subparsers.add_parser(
        "bench",
        help="benchmarks against peers: MPC step vs do-mpc, plant vs scipy, batch throughput",
        description="Measure, in one run on this machine, MPC step times of do-mpc and the speedmpc solvers on "
        "the same problem, plant simulation against scipy at equal accuracy and batch throughput; write "
        "bench.json and bench.md. do-mpc comes with the 'bench' extra: pip install -e '.[bench]'.",
    )
    bench.add_argument("--quick", action="store_true", help="a short run for development (do-mpc skipped if absent)")
    bench.add_argument(
        "--mpc-duration",
        type=_drive_seconds,
        metavar="SECONDS",
        help="length of the MPC benchmark drive (default: 100 s, 20 s with --quick)",
    )
    bench.add_argument(
        "--out", default="results/benchmarks", metavar="DIR", help="output folder (default: %(default)s)"
    )
    bench.set_defaults(handler=_bench)
