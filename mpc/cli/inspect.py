"""``speedmpc inspect``: a vehicle's acceleration times, top speed, engine curves and traction per gear."""

from __future__ import annotations

import time
from pathlib import Path

from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.performance import inspect_vehicle
from speedmpc.models.vehicle_file import load_vehicle
from speedmpc.mpc.atomic import OutputFolder
from speedmpc.mpc.reporting.inspection import write_inspection


def inspect_command(args) -> int:
    """Inspect one vehicle and write its files; return the exit status."""
    params = load_vehicle(args.vehicle)
    out = Path(args.out or f"results/inspect/{Path(params.source_file).stem}")
    start = time.perf_counter()
    perf = inspect_vehicle(build_vehicle(params))
    with OutputFolder(out, "inspect"):
        paths = write_inspection(out, perf, params.source_file)
    print((out / "inspect.md").read_text(encoding="utf-8"))
    print(f"wrote {len(paths)} files to {out} in {time.perf_counter() - start:.1f} s")
    return 0
