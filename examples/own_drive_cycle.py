"""Your own drive cycle: a CSV of speed (and grade) over time, a scenario that drives it, PI vs MPC.

The script writes ``my_cycle.csv`` (columns ``time_s,speed_kmh,grade_pct``: two urban
stretches, uphill and downhill) and ``my_cycle.toml`` next to it (``reference.cycle =
"my_cycle.csv"``, a path relative to the scenario file; the grade column replaces a
``[road]`` table), loads the scenario, runs its PI and MPC with ``run_scenario``, prints their
metrics and writes the run outputs into ``--out`` (default ``results/examples/own_drive_cycle``)::

    python examples/own_drive_cycle.py [--quick] [--out DIR]
"""

import argparse
from pathlib import Path

from speedmpc.mpc.reporting.runs import write_run
from speedmpc.mpc.simulation.scenario_run import run_scenario
from speedmpc.scenarios.scenario import load_scenario

CYCLE = [  # time s, speed km/h, grade % (at the position reached at that time)
    (0, 0, 0), (5, 0, 0), (15, 40, 0), (35, 40, 3), (45, 60, 3), (70, 60, 0),
    (80, 30, 0), (95, 30, -3), (105, 0, 0), (110, 0, 0),
]  # fmt: skip
SCENARIO = """\
description = "Car on its own drive cycle: 0 -> 40 -> 60 -> 30 -> 0 km/h over a hill"
vehicle = "car"
duration = {duration}
sample_time = 0.2
initial_speed_kmh = 0.0

[reference]
cycle = "my_cycle.csv"

[controllers.mpc]
solver = "sqp"
horizon = {horizon}

[controllers.pi]
"""
METRICS = ("rms_speed_error_mps", "max_speed_error_mps", "rms_jerk_mps3", "fuel_l_per_100km", "comfort_violations")


def main(argv=None):
    """Parse the command line (``argv``, default ``sys.argv``), run the example; return the exit status."""
    parser = argparse.ArgumentParser(description="PI and MPC on a drive cycle of your own.")
    parser.add_argument("--out", default="results/examples/own_drive_cycle", help="output folder")
    parser.add_argument("--quick", action="store_true", help="the first 30 s with an MPC horizon of 10")
    args = parser.parse_args(argv)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = "".join(f"{t},{v},{g}\n" for t, v, g in CYCLE)
    (out / "my_cycle.csv").write_text("time_s,speed_kmh,grade_pct\n" + rows, encoding="utf-8")
    duration, horizon = (30.0, 10) if args.quick else (float(CYCLE[-1][0]), 20)
    path = out / "my_cycle.toml"
    path.write_text(SCENARIO.format(duration=duration, horizon=horizon), encoding="utf-8")

    scenario = load_scenario(path)
    results = run_scenario(scenario)
    print(f"{'metric':<24}" + "".join(f"{name:>10}" for name in results))
    for metric in METRICS:
        print(f"{metric:<24}" + "".join(f"{r.metrics[metric]:>10.3f}" for r in results.values()))
    paths = write_run(out, scenario, results)
    print(f"wrote {len(paths)} files to {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
