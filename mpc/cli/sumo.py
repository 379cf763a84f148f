"""``speedmpc sumo``: co-simulate a scenario in SUMO and write its outputs like ``speedmpc run``."""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.atomic import OutputFolder
from speedmpc.mpc.cli.progress import ProgressBar
from speedmpc.mpc.cli.run import report_failures
from speedmpc.mpc.sumo.cosim import run_cosimulation
from speedmpc.mpc.sumo.outputs import write_cosimulation
from speedmpc.scenarios.scenario import MAX_DURATION, load_scenario


def _sumo(args) -> int:
    if args.duration is not None and not (math.isfinite(args.duration) and 0 < args.duration <= MAX_DURATION):
        raise SpeedmpcError(
            f"--duration {args.duration!r}: must be a positive number of seconds, at most {MAX_DURATION:g} (a week)"
        )
    scenario = load_scenario(args.scenario)
    out = args.out or f"results/sumo/{scenario.name}"
    start = time.perf_counter()
    with OutputFolder(out, "sumo"):
        cosim = run_cosimulation(
            scenario,
            args.controller,
            duration=args.duration,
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


def add_command(subparsers) -> None:
    """Add the ``sumo`` sub-command to the ``speedmpc`` parser."""
    sumo = subparsers.add_parser(
        "sumo",
        help="co-simulate a scenario in SUMO: the speedmpc vehicle among SUMO traffic, beside SUMO's own CC",
        description="Co-simulate a closed-loop scenario in SUMO (needs the extra: pip install -e '.[sumo]'). The "
        "ego vehicle moves each SUMO step as the speedmpc plant and the scenario's controller say; background "
        "traffic follows SUMO's own models; a SUMO-native CC vehicle gets the same desired speed. Outputs as "
        "'speedmpc run', plus sumo_trace.csv and agreement.json.",
    )
    sumo.add_argument("scenario", help="bundled scenario name (see 'speedmpc list') or path to a scenario file")
    sumo.add_argument("--net", metavar="FILE", help="SUMO network with edges 'ego' and 'reference' (default: bundled)")
    sumo.add_argument("--sumocfg", metavar="FILE", help="SUMO configuration (its network and traffic) instead of --net")
    sumo.add_argument("--controller", metavar="NAME", help="mpc or pi (default: the scenario's mpc, else its pi)")
    sumo.add_argument("--duration", type=float, metavar="SECONDS", help="simulated time (default: the scenario's)")
    sumo.add_argument("--gui", action="store_true", help="run sumo-gui instead of headless SUMO (needs a display)")
    sumo.add_argument("--out", metavar="DIR", help="output folder (default: results/sumo/<scenario>)")
    sumo.set_defaults(handler=_sumo)
