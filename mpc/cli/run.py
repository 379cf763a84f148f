"""``speedmpc run`` and ``speedmpc compare``: closed-loop runs of scenarios and the comparison study."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.atomic import OutputFolder, shown
from speedmpc.mpc.cli import signals
from speedmpc.mpc.cli.progress import ProgressBar, finish_line
from speedmpc.mpc.reporting.runs import failures, write_compare, write_run
from speedmpc.mpc.simulation.scenario_run import run_scenario
from speedmpc.scenarios.scenario import bundled_scenario_names, load_scenario

COMPARE_FILES = ("compare.csv", "compare.md", "compare.png")
"""Files ``compare`` writes beside the scenario folders."""


def names_list(text: str | None, option: str, example: str) -> list[str] | None:
    """The names of a comma-separated option (``None`` if not given); one line if empty or with an empty item."""
    if text is None:
        return None
    names = [n.strip() for n in text.split(",")]
    if not any(names):
        raise SpeedmpcError(f"{option} {text!r}: give a comma-separated list such as {example}")
    if not all(names):
        raise SpeedmpcError(f"{option} {text!r}: has an empty item; give a comma-separated list such as {example}")
    return names


def _controllers(text: str | None) -> list[str] | None:
    names = names_list(text, "--controllers", "mpc,pi,lpf")
    if names is not None and len(set(names)) != len(names):
        raise SpeedmpcError(f"--controllers {text!r}: names a controller twice")
    return names


def report_failures(results: dict, scenario: str | None = None) -> int:
    """One line on stderr per closed-loop run that did not finish; return the exit status (1 if any, else 0)."""
    failed = failures(results)
    for controller, message in failed.items():
        finish_line()
        where = f"{scenario} {controller}" if scenario else controller
        print(f"speedmpc: run failed: {where}: {message}", file=sys.stderr, flush=True)
    return 1 if failed else 0


def _run(args) -> int:
    scenario = load_scenario(args.scenario)
    controllers = _controllers(args.controllers)
    out = args.out or f"results/runs/{scenario.name}"
    start = time.perf_counter()
    with OutputFolder(out, "run"):
        results = run_scenario(scenario, controllers, progress=ProgressBar(scenario.name))
        signals.check()  # a signal that native code turned into a failed run
        paths = write_run(out, scenario, results)
    print((Path(out) / "summary.md").read_text(encoding="utf-8"))
    print(f"wrote {len(paths)} files to {out} in {time.perf_counter() - start:.1f} s")
    return 0 if scenario.kind == "open_loop" else report_failures(results)


def _scenarios(text: str | None) -> list:
    names = names_list(text, "--scenarios", "car_steps,truck_hill")
    if names is None:
        names = [n for n in bundled_scenario_names() if load_scenario(n).kind == "closed_loop"]
    scenarios = [load_scenario(n) for n in names]
    seen: dict[str, str] = {}
    for name, scenario in zip(names, scenarios):
        if scenario.name in seen:
            raise SpeedmpcError(
                f"--scenarios: {shown(seen[scenario.name])} and {shown(name)} are both named {scenario.name!r} "
                "and would share one folder; rename one of the files"
            )
        if scenario.kind != "closed_loop":
            raise SpeedmpcError(f"--scenarios: {shown(name)} is an open-loop scenario; compare runs closed-loop ones")
        if scenario.name in COMPARE_FILES:
            raise SpeedmpcError(f"--scenarios: {shown(name)}: a scenario named {scenario.name!r} clashes with a file")
        seen[scenario.name] = name
    return scenarios


def _compare(args) -> int:
    scenarios = _scenarios(args.scenarios)
    controllers = _controllers(args.controllers)
    start = time.perf_counter()
    runs = []
    status = 0
    with OutputFolder(args.out, "compare"):
        for index, scenario in enumerate(scenarios, start=1):
            results = run_scenario(
                scenario, controllers, progress=ProgressBar(f"[{index}/{len(scenarios)}] {scenario.name}")
            )
            signals.check()
            write_run(Path(args.out) / scenario.name, scenario, results)
            runs.append((scenario, results))
        paths = write_compare(args.out, runs)
    print((Path(args.out) / "compare.md").read_text(encoding="utf-8"))
    print(
        f"wrote {len(paths)} comparison files and {len(runs)} scenario folders to {args.out} "
        f"in {time.perf_counter() - start:.1f} s"
    )
    for scenario, results in runs:
        status = max(status, report_failures(results, scenario.name))
    return status


def add_command(subparsers) -> None:
    """Add ``run`` and ``compare`` to the ``speedmpc`` sub-commands."""
    run = subparsers.add_parser(
        "run",
        help="run one scenario's controllers and write CSV, metrics, summary and figures",
        description="Run a scenario (bundled name or path to a TOML file): its closed-loop controllers, or its "
        "open-loop thesis runs, and write the outputs atomically. The output folder must be new, empty or an "
        "earlier output of 'speedmpc run'. Exit status 1 if a run failed (one line each), 2 for bad input.",
    )
    run.add_argument("scenario", help="bundled scenario name (see 'speedmpc list') or path to a scenario file")
    run.add_argument("--controllers", metavar="LIST", help="comma-separated subset, e.g. mpc,pi (default: all)")
    run.add_argument("--out", metavar="DIR", help="output folder (default: results/runs/<scenario>)")
    run.set_defaults(handler=_run)
    compare = subparsers.add_parser(
        "compare",
        help="MPC vs PI vs LPF over the bundled closed-loop scenarios (the headline study)",
        description="Run every bundled closed-loop scenario (car and truck) with MPC, PI and LPF and write one "
        "folder per scenario plus a cross-scenario table and figure. The output folder must be new, empty or an "
        "earlier output of 'speedmpc compare'. Exit status 1 if a run failed (one line each), 2 for bad input.",
    )
    compare.add_argument("--out", default="results/compare", metavar="DIR", help="output folder (default: %(default)s)")
    compare.add_argument(
        "--scenarios", metavar="LIST", help="comma-separated scenario names (default: all closed-loop)"
    )
    compare.add_argument("--controllers", metavar="LIST", help="comma-separated subset (default: all)")
    compare.set_defaults(handler=_compare)
