"""``speedmpc run`` and ``speedmpc compare``: closed-loop runs of scenarios and the comparison study."""

from __future__ import annotations

import time
from pathlib import Path

from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.cli.progress import ProgressBar
from speedmpc.mpc.reporting.runs import write_compare, write_run
from speedmpc.mpc.simulation.scenario_run import run_scenario
from speedmpc.scenarios.scenario import bundled_scenario_names, load_scenario


def _controllers(text: str | None) -> list[str] | None:
    if text is None:
        return None
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise SpeedmpcError("--controllers: give a comma-separated list such as mpc,pi,lpf")
    return names


def _run(args) -> int:
    scenario = load_scenario(args.scenario)
    out = args.out or f"results/runs/{scenario.name}"
    start = time.perf_counter()
    results = run_scenario(scenario, _controllers(args.controllers), progress=ProgressBar(scenario.name))
    paths = write_run(out, scenario, results)
    print((Path(out) / "summary.md").read_text(encoding="utf-8"))
    print(f"wrote {len(paths)} files to {out} in {time.perf_counter() - start:.1f} s")
    return 0


def _compare(args) -> int:
    names = (
        args.scenarios.split(",")
        if args.scenarios
        else [n for n in bundled_scenario_names() if load_scenario(n).kind == "closed_loop"]
    )
    scenarios = [load_scenario(n) for n in names]
    start = time.perf_counter()
    runs = []
    for index, scenario in enumerate(scenarios, start=1):
        results = run_scenario(
            scenario,
            _controllers(args.controllers),
            progress=ProgressBar(f"[{index}/{len(scenarios)}] {scenario.name}"),
        )
        write_run(Path(args.out) / scenario.name, scenario, results)
        runs.append((scenario, results))
    paths = write_compare(args.out, runs)
    print((Path(args.out) / "compare.md").read_text(encoding="utf-8"))
    print(
        f"wrote {len(paths)} comparison files and {len(runs)} scenario folders to {args.out} "
        f"in {time.perf_counter() - start:.1f} s"
    )
    return 0


def add_command(subparsers) -> None:
    """Add ``run`` and ``compare`` to the ``speedmpc`` sub-commands."""
    run = subparsers.add_parser(
        "run",
        help="run one scenario's controllers and write CSV, metrics, summary and figures",
        description="Run a scenario (bundled name or path to a TOML file): its closed-loop controllers, or its "
        "open-loop thesis runs, and write the outputs atomically.",
    )
    run.add_argument("scenario", help="bundled scenario name (see 'speedmpc list') or path to a scenario file")
    run.add_argument("--controllers", metavar="LIST", help="comma-separated subset, e.g. mpc,pi (default: all)")
    run.add_argument("--out", metavar="DIR", help="output folder (default: results/runs/<scenario>)")
    run.set_defaults(handler=_run)
    compare = subparsers.add_parser(
        "compare",
        help="MPC vs PI vs LPF over the bundled closed-loop scenarios (the headline study)",
        description="Run every bundled closed-loop scenario (car and truck) with MPC, PI and LPF and write one "
        "folder per scenario plus a cross-scenario table and figure.",
    )
    compare.add_argument("--out", default="results/compare", metavar="DIR", help="output folder (default: %(default)s)")
    compare.add_argument(
        "--scenarios", metavar="LIST", help="comma-separated scenario names (default: all closed-loop)"
    )
    compare.add_argument("--controllers", metavar="LIST", help="comma-separated subset (default: all)")
    compare.set_defaults(handler=_compare)
