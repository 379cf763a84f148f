"""A long simulated drive: the NEDC repeated for hours, run in one-hour segments.

The production car with the PI controller (or the MPC) follows the NEDC back to back on a
flat road (plant RK4 at 0.01 s, controller at 0.2 s) for ``--hours``; the series is
streamed to a CSV file (one row per second) and the metrics are accumulated
(:mod:`speedmpc.mpc.simulation.long_drive`). After every simulated hour the script prints and records the wall
time and the process's peak and current resident set size, which must not grow with
simulated time. Writes ``results/benchmarks/long_drive.json``.

    python -m speedmpc.benchmarks.memory_soak --hours 24
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
from dataclasses import asdict
from pathlib import Path

import numpy as np

from speedmpc.models.constants import KMH
from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.simulate import Profile
from speedmpc.models.vehicle_file import load_vehicle
from speedmpc.mpc.atomic import write_text
from speedmpc.mpc.controllers.nmpc.controller import MPCController, MPCSettings
from speedmpc.mpc.controllers.pi.controller import PIController
from speedmpc.mpc.controllers.pi.tuning import tune_pi
from speedmpc.mpc.simulation.long_drive import peak_rss_mb, run_long_drive
from speedmpc.scenarios.case import DrivingCase
from speedmpc.scenarios.cycles import nedc

SAMPLE_TIME = 0.2
PLANT_DT = 0.01


def repeated_nedc(duration: float) -> Profile:
    """The NEDC speed [m/s] over time, repeated back to back to cover ``duration`` [s]."""
    cycle = nedc()
    repeats = int(np.ceil(duration / cycle.duration)) + 1
    times = np.concatenate([cycle.time[(1 if i else 0) :] + i * cycle.duration for i in range(repeats)])
    speeds = np.concatenate([cycle.speed[(1 if i else 0) :] for i in range(repeats)])
    return Profile(tuple(times), tuple(speeds))


def run(hours: float, controller_name: str = "pi", segment_s: float = 3600.0, series_path=None, report=print):
    """Drive ``hours`` of repeated NEDC and return the measurements as a dict."""
    model = build_vehicle(load_vehicle("car"))
    duration = hours * 3600.0
    case = DrivingCase(duration=duration, speed_ref=repeated_nedc(duration))
    pi = tune_pi(model, 50 * KMH, 0.5, 60.0, SAMPLE_TIME, comfort=case.comfort).settings
    if controller_name == "pi":
        controller = PIController(model, pi)
    else:
        controller = MPCController(model, MPCSettings(sample_time=SAMPLE_TIME, solver="sqp"), pi)
    rss_start = peak_rss_mb()

    def on_segment(segment):
        report(
            f"{segment.simulated_s / 3600:6.2f} h simulated in {segment.wall_s:8.1f} s wall; "
            f"peak RSS {segment.peak_rss_mb:7.1f} MB, current {segment.rss_mb:7.1f} MB"
        )

    result = run_long_drive(
        model, controller, case, segment_s, PLANT_DT, series_path=series_path, keep_every=5, on_segment=on_segment
    )
    rows = sum(1 for _ in open(result.series_path, encoding="utf-8")) - 1 if result.series_path else 0
    return {
        "what": "car, NEDC repeated back to back on a flat road, plant RK4 dt 0.01 s, controller Ts 0.2 s",
        "controller": controller_name,
        "hours": hours,
        "segment_s": segment_s,
        "plant_steps": int(round(duration / PLANT_DT)),
        "success": result.success,
        "status": result.status,
        "peak_rss_before_mb": rss_start,
        "segments": [asdict(s) for s in result.segments],
        "metrics": result.metrics,
        "series_rows_written": rows,
        "machine": f"{platform.machine()}, {platform.python_implementation()} {platform.python_version()}",
    }


def main() -> None:
    """Run the drive, print a line per segment and write ``results/benchmarks/long_drive.json``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=24.0)
    parser.add_argument("--controller", choices=("pi", "mpc"), default="pi")
    parser.add_argument("--out", default="results/benchmarks/long_drive.json")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        measured = run(args.hours, args.controller, series_path=Path(folder) / "series.csv")
    write_text(args.out, json.dumps(measured, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
