"""``speedmpc acc``: every bundled ACC maneuver with its controllers (the MPC following the lead, the
constant-time-gap ACC), scored on collisions, takeover requests and the ISO 15622 envelope."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.errors import SpeedmpcError
from speedmpc.models.vehicle_file import load_vehicle
from speedmpc.mpc.atomic import OutputFolder
from speedmpc.mpc.errors import SumoNotAvailableError
from speedmpc.mpc.reporting.acc import write_acc
from speedmpc.mpc.simulation import platoon_study
from speedmpc.mpc.simulation.scenario_run import run_scenario
from speedmpc.scenarios.scenario import bundled_maneuver_names, load_scenario


class ManeuverFailed(SpeedmpcError):
    """A maneuver's run did not finish (the plant failed); the study's earlier output is kept."""


def acc_command(args) -> int:
    """Run the maneuvers (all, or those of ``--maneuvers``) and write the study's files; return the exit status."""
    names = bundled_maneuver_names()
    chosen = names if not args.maneuvers else [name.strip() for name in args.maneuvers.split(",")]
    for name in chosen:
        if name not in names:
            raise SpeedmpcError(f"--maneuvers: unknown maneuver {name!r}; the bundled ones are {names}")
    out = Path(args.out)
    start = time.perf_counter()
    maneuvers = []
    try:
        with OutputFolder(out, "acc"):  # a failure leaves the previous output as it was
            for name in chosen:
                scenario = load_scenario(name)
                results = run_scenario(scenario)
                failed = [f"{name}/{c}: {r.message}" for c, r in results.items() if not r.success]
                if failed:
                    raise ManeuverFailed("; ".join(failed))
                maneuvers.append((name, scenario.description, results))
                print(f"{name}: " + "; ".join(f"{c} {int(r.metrics['fallbacks'])} fallbacks"
                                              for c, r in results.items()), flush=True)
            platoon = []
            if not args.no_platoon:
                model = build_vehicle(load_vehicle("car"))
                def show(message):
                    print(message, flush=True)

                try:
                    platoon = platoon_study.speedmpc_rows(model, progress=show)
                    platoon += platoon_study.sumo_rows(progress=show)
                except SumoNotAvailableError as exc:  # the sumo extra is missing: speedmpc's own platoon only
                    print(f"speedmpc: the SUMO platoons are skipped: {exc}", file=sys.stderr)
                    platoon = platoon_study.speedmpc_rows(model, progress=show, in_sumo=False)
            paths = write_acc(out, maneuvers, {"maneuvers": chosen}, platoon)
    except ManeuverFailed as exc:
        print(f"speedmpc: run failed: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {len(paths)} files to {out} in {time.perf_counter() - start:.0f} s")
    return 0
