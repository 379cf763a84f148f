"""Plant simulation: CasADi ``cvodes`` and ``rk`` against ``scipy.integrate.solve_ivp``.

A full-throttle 0-to-top-speed run of the production car (150 s, dt = 0.01 s, discrete
gears). Accuracy is the largest speed error against a very tight reference
(``solve_ivp`` DOP853 at rtol = atol = 1e-13). For every method the loosest setting that
meets the target error is found, then timed; the ratio compares wall times at equal
accuracy. Writes ``results/benchmarks/plant.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from models.dynamics import build_vehicle
from models.simulate import simulate
from models.vehicle_file import load_vehicle
from mpc.atomic import write_text

SETTINGS = {
    "rk": [{"rk_substeps": n} for n in (1, 2, 4, 8, 16)],
    "cvodes": [{"tolerance": t} for t in (1e-4, 1e-6, 1e-8, 1e-10, 1e-12)],
    "scipy": [{"tolerance": t} for t in (1e-3, 1e-4, 1e-6, 1e-8, 1e-10, 1e-12)],
}


def _run(model, duration, method, settings):
    start = time.perf_counter()
    result = simulate(model, duration, throttle=1.0, load0=0.0, method=method, **settings)
    return result, time.perf_counter() - start


def run(duration: float, target: float, repeats: int) -> dict:
    """Measure every method at the loosest setting that meets ``target`` [m/s]."""
    model = build_vehicle(load_vehicle("car"))
    reference, ref_time = _run(model, duration, "scipy", {"tolerance": 1e-13})
    rows = {}
    for method, candidates in SETTINGS.items():
        for settings in candidates:
            result, _ = _run(model, duration, method, settings)
            error = float(np.max(np.abs(result.v - reference.v)))
            if error <= target and np.array_equal(result.gear, reference.gear):
                times = [_run(model, duration, method, settings)[1] for _ in range(repeats)]
                rows[method] = {"settings": settings, "max_speed_error_mps": error, "median_s": float(np.median(times))}
                break
        else:
            rows[method] = {"settings": None, "max_speed_error_mps": None, "median_s": None}
    scipy_time = rows["scipy"]["median_s"]
    for row in rows.values():
        row["speedup_vs_scipy"] = scipy_time / row["median_s"] if row["median_s"] and scipy_time else None
    return {
        "benchmark": "plant simulation, car full throttle 0-max",
        "simulated_s": duration,
        "steps": len(reference.t) - 1,
        "target_max_speed_error_mps": target,
        "reference": {"method": "scipy DOP853", "tolerance": 1e-13, "wall_s": ref_time},
        "variants": rows,
        "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine(),
                    "system": platform.platform()},
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=150.0, help="simulated seconds (default %(default)s)")
    parser.add_argument("--target", type=float, default=1e-6, help="max speed error in m/s (default %(default)s)")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats per method (default %(default)s)")
    parser.add_argument("--out", default="results/benchmarks", help="output folder (default %(default)s)")
    args = parser.parse_args(argv)
    report = run(args.duration, args.target, args.repeats)
    write_text(Path(args.out) / "plant.json", json.dumps(report, indent=2) + "\n")
    print(f"{'method':8s} {'settings':24s} {'max |dv| [m/s]':>15s} {'median [s]':>11s} {'vs scipy':>9s}")
    for method, row in report["variants"].items():
        if row["median_s"] is None:
            print(f"{method:8s} target not met")
            continue
        print(f"{method:8s} {json.dumps(row['settings']):24s} {row['max_speed_error_mps']:15.2e} "
              f"{row['median_s']:11.3f} {row['speedup_vs_scipy']:8.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
