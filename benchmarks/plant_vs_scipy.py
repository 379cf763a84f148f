"""Plant simulation: CasADi ``cvodes`` and ``rk`` against ``scipy.integrate.solve_ivp``.

Two runs of the production car through :func:`speedmpc.models.simulate.simulate` (dt = 0.01 s,
discrete gears), the same chunked driver for every method: many steps per integrator call
with the gear held, the gearbox replayed over the states in Python, a new call from the
first step where it shifts. ``rk`` takes a chunk in one call of a CasADi ``mapaccum``.
The adaptive methods restart where the inputs change (every 0.2 s in the drive cycle):
``cvodes`` takes one call of an integrator with the step grid as output grid per run of
steps with unchanged inputs, and ``scipy`` gets the same: one ``solve_ivp`` call per run of
steps with unchanged inputs and gear, ``t_eval`` on the step grid, instead of one per step.

* ``full_throttle``: full throttle from standstill to top speed (150 s);
* ``drive_cycle``: a 30-minute drive, the throttle and brake a PI controller applied in
  closed loop over the NEDC repeated to 1800 s, replayed open loop.

``rk_compiled`` is ``rk`` with its steps and outputs compiled to C by the system compiler
(:mod:`speedmpc.models.compiled`); the compiled library is cached on disk, so only a first run on a
machine compiles.

Accuracy is the largest speed error against a very tight reference (``solve_ivp`` DOP853 at
rtol = atol = 1e-13) with the same gear sequence. For every method the loosest setting that
meets the target error is found; that first run (which also builds what later runs reuse,
such as a compiled library) is reported as ``first_run_s``, and ``repeats`` further runs are
timed. The ratio compares median wall times at equal accuracy.
Run as a script it measures the full-throttle run and writes ``results/benchmarks/plant.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from speedmpc.benchmarks.machine import machine_description
from speedmpc.benchmarks.timing import timing_stats
from speedmpc.models.constants import KMH
from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.simulate import Profile, simulate
from speedmpc.models.vehicle_file import load_vehicle
from speedmpc.mpc.atomic import write_text
from speedmpc.mpc.controllers.pi.controller import PIController
from speedmpc.mpc.controllers.pi.tuning import tune_pi
from speedmpc.mpc.simulation.closed_loop import run_closed_loop
from speedmpc.scenarios.case import DrivingCase
from speedmpc.scenarios.cycles import nedc

SETTINGS = {
    "rk": [{"rk_substeps": n} for n in (1, 2, 4, 8, 16)],
    "rk_compiled": [{"rk_substeps": n, "compiled": True} for n in (1, 2, 4, 8, 16)],
    "cvodes": [{"tolerance": t} for t in (1e-4, 1e-6, 1e-8, 1e-10, 1e-12)],
    "scipy": [{"tolerance": t} for t in (1e-3, 1e-4, 1e-6, 1e-8, 1e-10, 1e-12)],
}


REFERENCE_TOLERANCE = 1e-13
"""rtol = atol of the DOP853 reference run."""
CYCLE_SAMPLE_TIME = 0.2
"""Sample time [s] of the PI controller whose commands the drive cycle replays."""


VARIANT_METHODS = {"rk": "rk", "rk_compiled": "rk", "cvodes": "cvodes", "scipy": "scipy"}
"""The :func:`speedmpc.models.simulate.simulate` method of each variant (``rk_compiled``: ``rk``, compiled)."""


def _run(model, duration, variant, settings, inputs):
    start = time.perf_counter()
    result = simulate(model, duration, method=VARIANT_METHODS[variant], **inputs, **settings)
    return result, time.perf_counter() - start


def full_throttle_inputs() -> dict:
    """Keyword arguments of :func:`speedmpc.models.simulate.simulate` for the 0-to-top-speed run."""
    return {"throttle": 1.0, "load0": 0.0}


def drive_cycle_inputs(model, duration: float) -> dict:
    """Throttle and brake of a PI closed loop over the NEDC repeated to ``duration``, as functions of time.

    The PI (tuned at 50 km/h, Ts = 0.2 s) drives the plant (``rk``, dt = 0.01 s) once from
    rest; its commands are held over each sample when replayed.
    """
    cycle = nedc()
    repeats = int(np.ceil(duration / cycle.duration))
    shifted = [cycle.time[:-1] + r * cycle.duration for r in range(repeats)]
    times = np.concatenate(shifted + [[repeats * cycle.duration]])
    speeds = np.concatenate([cycle.speed[:-1]] * repeats + [cycle.speed[-1:]])
    pi = PIController(model, tune_pi(model, 50 * KMH, 0.5, 60.0, CYCLE_SAMPLE_TIME).settings)
    loop = run_closed_loop(model, pi, DrivingCase(duration, Profile(tuple(times), tuple(speeds))))
    throttle, brake = loop.series["throttle"].copy(), loop.series["brake"].copy()
    last = len(throttle) - 1

    def held(values):
        return lambda t: float(values[min(int(t / CYCLE_SAMPLE_TIME + 1e-9), last)])

    return {"throttle": held(throttle), "brake": held(brake), "load0": 0.0}


def run(duration: float, target: float, repeats: int, case: str = "full_throttle", progress=None) -> dict:
    """Measure every method at the loosest setting that meets ``target`` [m/s].

    Parameters
    ----------
    duration : float
        Simulated time [s].
    target : float
        Largest speed error against the reference [m/s] a setting must meet.
    repeats : int
        Timed runs per method, after the run that met the target.
    case : str
        ``"full_throttle"`` or ``"drive_cycle"`` (see module docstring).
    progress : callable, optional
        Called as ``progress(message)`` before each run.
    """
    if case not in CASES:
        raise ValueError(f"run: case = {case!r}: must be one of {list(CASES)}")
    say = progress or (lambda message: None)
    model = build_vehicle(load_vehicle("car"))
    inputs = full_throttle_inputs() if case == "full_throttle" else drive_cycle_inputs(model, duration)
    say(f"plant {case}: reference (DOP853 {REFERENCE_TOLERANCE:g})")
    reference, ref_time = _run(model, duration, "scipy", {"tolerance": REFERENCE_TOLERANCE}, inputs)
    rows = {}
    for variant, candidates in SETTINGS.items():
        for settings in candidates:
            say(f"plant {case}: {variant} {settings}")
            result, first = _run(model, duration, variant, settings, inputs)
            error = float(np.max(np.abs(result.v - reference.v)))
            if error <= target and np.array_equal(result.gear, reference.gear):
                times = [_run(model, duration, variant, settings, inputs)[1] for _ in range(repeats)]
                rows[variant] = {"settings": settings, "max_speed_error_mps": error, "first_run_s": first,
                                 "median_s": float(np.median(times)), "runs": len(times), **timing_stats(times)}
                break
        else:
            rows[variant] = {"settings": None, "max_speed_error_mps": None, "median_s": None, "runs": 0}
    scipy_time = rows["scipy"]["median_s"]
    for row in rows.values():
        row["speedup_vs_scipy"] = scipy_time / row["median_s"] if row["median_s"] and scipy_time else None
    return {
        "benchmark": f"plant simulation, car, {CASES[case]}",
        "simulated_s": duration,
        "steps": len(reference.t) - 1,
        "gear_shifts": int(np.count_nonzero(np.diff(reference.gear))),
        "target_max_speed_error_mps": target,
        "reference": {"method": "scipy DOP853", "tolerance": REFERENCE_TOLERANCE, "wall_s": ref_time},
        "variants": rows,
        "machine": machine_description(),
    }


CASES = {
    "full_throttle": "full throttle 0-max",
    "drive_cycle": "PI commands over the NEDC repeated, replayed open loop",
}


def main(argv=None) -> int:
    """Measure the full-throttle run alone, write ``plant.json`` and print a table (script entry point)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=150.0, help="simulated seconds (default %(default)s)")
    parser.add_argument("--target", type=float, default=1e-6, help="max speed error in m/s (default %(default)s)")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats per method (default %(default)s)")
    parser.add_argument("--out", default="results/benchmarks", help="output folder (default %(default)s)")
    args = parser.parse_args(argv)
    report = run(args.duration, args.target, args.repeats)
    write_text(Path(args.out) / "plant.json", json.dumps(report, indent=2) + "\n")
    print(f"{'method':12s} {'settings':40s} {'max |dv| [m/s]':>15s} {'median [s]':>11s} {'vs scipy':>9s}")
    for method, row in report["variants"].items():
        if row["median_s"] is None:
            print(f"{method:12s} target not met")
            continue
        print(f"{method:12s} {json.dumps(row['settings']):40s} {row['max_speed_error_mps']:15.2e} "
              f"{row['median_s']:11.3f} {row['speedup_vs_scipy']:8.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
