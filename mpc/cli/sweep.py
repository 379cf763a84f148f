"""The ``speedmpc sweep`` sub-command: run a study resumably and write its aggregate results."""

from __future__ import annotations

import time

from speedmpc.mpc.cli.progress import ProgressBar
from speedmpc.mpc.controllers.registry import check_controller_tables
from speedmpc.mpc.reporting.sweep import write_aggregate
from speedmpc.mpc.sweeps.runner import run_sweep
from speedmpc.scenarios.study import load_study

DEFAULT_OUT = "results/sweeps"


def _sweep(args) -> int:
    study = load_study(args.study, check_scenario=check_controller_tables)
    out = args.out or f"{DEFAULT_OUT}/{study.name}"
    start = time.perf_counter()
    workers = 2 if args.workers is None else args.workers
    store, summary = run_sweep(study, out, workers=workers, scheduler=args.scheduler, progress=ProgressBar("sweep"))
    counts: dict[str, int] = {}
    for entry in store.entries.values():
        counts[entry["status"]] = counts.get(entry["status"], 0) + 1
    paths = write_aggregate(out, study.name, study.description, store.records(), study.parameter_names, counts)
    print(
        f"{summary.total} runs: {summary.skipped} already finished (skipped), {summary.finished} finished now, "
        f"{summary.failed} failed (re-run on the next invocation)"
    )
    print(f"wrote {len(paths)} aggregate files to {out} in {time.perf_counter() - start:.1f} s")
    return 1 if summary.failed else 0


def add_command(subparsers) -> None:
    """Add ``sweep`` to the ``speedmpc`` sub-commands."""
    sweep = subparsers.add_parser(
        "sweep",
        help="run a study (grid / Monte-Carlo over a base scenario) resumably, locally or on Dask",
        description="Run every run of a study file (its format: the study-file reference in the documentation) "
        "that is not yet "
        "finished in the output folder, store each atomically under a hash of its parameters, and write "
        "aggregate.csv, aggregate.md and summary.png. Running the same command again resumes the sweep. "
        "Exit status 1 if a run failed (it runs again next time), 2 for bad input.",
    )
    sweep.add_argument("study", help="bundled study name or path to a study file")
    sweep.add_argument("--out", metavar="DIR", help=f"results folder (default: {DEFAULT_OUT}/<study>)")
    engine = sweep.add_mutually_exclusive_group()
    engine.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: 2)")
    engine.add_argument(
        "--scheduler", metavar="ADDRESS", help="address of a dask.distributed scheduler, e.g. tcp://host:8786"
    )
    sweep.set_defaults(handler=_sweep)
