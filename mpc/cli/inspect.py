"""``speedmpc inspect``: a vehicle's acceleration times, top speed, engine curves and traction per gear."""

from __future__ import annotations

import time
from pathlib import Path

from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.performance import inspect_vehicle
from speedmpc.models.vehicle_file import load_vehicle
from speedmpc.mpc.atomic import OutputFolder
from speedmpc.mpc.reporting.inspection import write_inspection


def _inspect(args) -> int:
    params = load_vehicle(args.vehicle)
    out = Path(args.out or f"results/inspect/{Path(params.source_file).stem}")
    start = time.perf_counter()
    perf = inspect_vehicle(build_vehicle(params))
    with OutputFolder(out, "inspect"):
        paths = write_inspection(out, perf, params.source_file)
    print((out / "inspect.md").read_text(encoding="utf-8"))
    print(f"wrote {len(paths)} files to {out} in {time.perf_counter() - start:.1f} s")
    return 0


def add_command(subparsers) -> None:
    """Add ``inspect`` to the ``speedmpc`` sub-commands."""
    inspect = subparsers.add_parser(
        "inspect",
        help="a vehicle's 0-100 and 80-120 km/h times, top speed, engine curves and traction per gear",
        description="Inspect a vehicle (bundled name or path to a vehicle file): full-throttle acceleration "
        "times, top speed, the smoothed torque and power curves with the file's points, and the full-load "
        "traction of every gear against the road load; writes inspect.md, engine_curve.csv, traction.csv and "
        "inspect.png. The output folder must be new, empty or an earlier output of 'speedmpc inspect'.",
    )
    inspect.add_argument("vehicle", help="bundled vehicle name (see 'speedmpc list') or path to a vehicle file")
    inspect.add_argument("--out", metavar="DIR", help="output folder (default: results/inspect/<vehicle file name>)")
    inspect.set_defaults(handler=_inspect)
