"""``speedmpc sumo``: co-simulate a scenario in SUMO and write its outputs like ``speedmpc run``."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from speedmpc.mpc.atomic import OutputFolder
from speedmpc.mpc.cli.progress import ProgressBar
from speedmpc.mpc.cli.run import duration_seconds, report_failures
from speedmpc.mpc.sumo.cosim import run_cosimulation
from speedmpc.mpc.sumo.outputs import write_cosimulation
from speedmpc.scenarios.scenario import load_scenario


def sumo_command(args) -> int:
    """Co-simulate the scenario in SUMO and write its outputs; return the exit status."""
    duration = duration_seconds(args.duration)
    scenario = load_scenario(args.scenario)
    out = args.out or f"results/sumo/{scenario.name}"
    start = time.perf_counter()
    with OutputFolder(out, "sumo"):
        cosim = run_cosimulation(
            scenario,
            args.controller,
            duration=duration,
            network=args.net,
            sumocfg=args.sumocfg,
            gui=args.gui,
            progress=ProgressBar(f"{scenario.name} in SUMO"),
        )
        case = dataclasses.replace(scenario.case, duration=cosim.agreement["duration_s"])
        ran = dataclasses.replace(scenario, case=case)
        paths = write_cosimulation(out, ran, cosim)
    print((Path(out) / "summary.md").read_text(encoding="utf-8"))
    print(f"wrote {len(paths)} files to {out} in {time.perf_counter() - start:.1f} s")
    return report_failures(cosim.results)
