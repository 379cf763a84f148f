"""A small sweep: a study file over payload, PI vs MPC, run resumably and aggregated.

The script writes ``small_sweep.toml`` (the bundled ``car_steps`` scenario over two payloads,
PI and MPC: 4 runs) into ``--out`` (default ``results/examples/small_sweep``), loads it with
every run's controller tables checked (``check_controller_tables``), runs it with
``run_sweep`` (the results store is ``--out`` itself: running again skips finished runs),
writes ``aggregate.csv``, ``aggregate.md`` and ``summary.png`` with ``write_aggregate`` and
prints the aggregate table::

    python examples/small_sweep.py [--quick] [--workers N] [--out DIR]
"""

import argparse
from pathlib import Path

from speedmpc.mpc.controllers.registry import check_controller_tables
from speedmpc.mpc.reporting.sweep import write_aggregate
from speedmpc.mpc.sweeps.runner import run_sweep
from speedmpc.scenarios.study import load_study

STUDY = """\
description = "Car: payload on reference steps, PI vs MPC"
controllers = ["pi", "mpc"]
duration = {duration}

[[part]]
scenario = "car_steps"
# a grid of one value sets a controller setting for every run
grid = {{ payload_kg = [0, 500], mpc.horizon = [{horizon}] }}
"""


def main(argv=None):
    """Parse the command line (``argv``, default ``sys.argv``), run the example; return the exit status."""
    parser = argparse.ArgumentParser(description="Run a 4-run study and print its aggregate table.")
    parser.add_argument("--out", default="results/examples/small_sweep", help="study file and results store")
    parser.add_argument("--quick", action="store_true", help="15 s runs")
    parser.add_argument("--workers", type=int, default=2, help="local worker processes (default: 2)")
    args = parser.parse_args(argv)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    duration, horizon = (15.0, 20) if args.quick else (60.0, 20)
    path = out / "small_sweep.toml"
    path.write_text(STUDY.format(duration=duration, horizon=horizon), encoding="utf-8")

    study = load_study(path, check_scenario=check_controller_tables)
    store, summary = run_sweep(study, str(out), workers=args.workers)
    print(f"{summary.total} runs: {summary.skipped} skipped, {summary.finished} finished, {summary.failed} failed")
    counts = {}
    for entry in store.entries.values():
        counts[entry["status"]] = counts.get(entry["status"], 0) + 1
    write_aggregate(out, study.name, study.description, store.records(), study.parameter_names, counts)
    table = [line for line in (out / "aggregate.md").read_text(encoding="utf-8").splitlines() if line.startswith("|")]
    print("\n".join(table))
    return 1 if summary.failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
