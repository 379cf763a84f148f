"""``speedmpc eco``: the eco-driving study (PI, tracking MPC, eco MPC and the optimum over the bundled routes)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.atomic import OutputFolder
from speedmpc.mpc.cli.progress import report
from speedmpc.mpc.eco.study import CASES, PARETO_FACTORS, SAMPLE_TIME, TRIP_TIME_TOLERANCE, RouteNotFinished, run_case
from speedmpc.mpc.reporting.eco import write_eco


def eco_command(args) -> int:
    """Run the study's cases (all, or those of ``--routes``) and write its files; return the exit status."""
    names = [case.route for case in CASES]
    chosen = names if not args.routes else [name.strip() for name in args.routes.split(",")]
    for name in chosen:
        if name not in names:
            raise SpeedmpcError(f"--routes: unknown route {name!r}; the study's routes are {names}")
    out = Path(args.out or ("results/eco" if args.fuel_model == "willans" else f"results/eco_{args.fuel_model}"))
    start = time.perf_counter()
    settings = {
        "fuel_model": args.fuel_model,
        "sample_time_s": SAMPLE_TIME,
        "trip_time_tolerance_s": TRIP_TIME_TOLERANCE,
        "pareto_factors": list(PARETO_FACTORS) if not args.no_pareto else [],
    }
    try:
        with OutputFolder(out, "eco"):  # a failure leaves the previous output as it was
            cases = [
                run_case(case, report, pareto=not args.no_pareto, fuel_model=args.fuel_model)
                for case in CASES
                if case.route in chosen
            ]
            paths = write_eco(out, cases, settings)
    except RouteNotFinished as exc:
        print(f"speedmpc: run failed: {exc}", file=sys.stderr)
        return 1
    for case in cases:
        s = case["summary"]
        saved = s["fuel_vs_pi_pct"]
        print(
            f"{s['route']}: PI {s['pi']['fuel_l_per_100km']:.3f}, MPC {s['mpc']['fuel_l_per_100km']:.3f} "
            f"({saved['mpc']:+.2f} %), eco {s['eco']['fuel_l_per_100km']:.3f} ({saved['eco']:+.2f} %), "
            f"DP {s['dp']['fuel_l_per_100km']:.3f} ({saved['dp']:+.2f} %) l/100 km; trip PI "
            f"{s['pi']['trip_time_s']:.1f} s, eco {s['eco']['trip_time_s']:.1f} s; "
            f"eco vs DP {s['eco_vs_dp_pct']:+.2f} %"
        )
    print(f"wrote {len(paths)} files to {out} in {time.perf_counter() - start:.0f} s")
    return 0
