"""Co-simulation in SUMO: the speedmpc car and its controller driving among SUMO traffic.

``run_cosimulation`` drives the bundled ``car_steps`` scenario's ego vehicle inside a running
SUMO (headless ``libsumo``) with the chosen controller, beside SUMO's own CC vehicle given
the same desired speed; ``write_cosimulation`` writes the run outputs plus ``sumo_trace.csv``
and ``agreement.json`` into ``--out`` (default ``results/examples/sumo_cosim``). Needs the
optional extra (``pip install -e '.[sumo]'``); without it the script prints one line
``sumo_cosim: error: ...`` and exits with status 2::

    python examples/sumo_cosim.py [--quick] [--controller {pi,mpc}] [--out DIR]
"""

import argparse
import dataclasses
import sys
from pathlib import Path

from speedmpc.mpc.errors import SumoNotAvailableError
from speedmpc.mpc.sumo.cosim import run_cosimulation
from speedmpc.mpc.sumo.outputs import write_cosimulation
from speedmpc.scenarios.scenario import load_scenario


def main(argv=None):
    """Parse the command line (``argv``, default ``sys.argv``), run the example; return the exit status."""
    parser = argparse.ArgumentParser(description="Co-simulate car_steps in SUMO and write its outputs.")
    parser.add_argument("--out", default="results/examples/sumo_cosim", help="output folder")
    parser.add_argument("--quick", action="store_true", help="the first 15 s only")
    parser.add_argument("--controller", choices=("pi", "mpc"), default="pi", help="controller of the ego")
    args = parser.parse_args(argv)

    scenario = load_scenario("car_steps")
    try:
        cosim = run_cosimulation(scenario, args.controller, duration=15.0 if args.quick else None)
    except SumoNotAvailableError as exc:
        print(f"sumo_cosim: error: {exc}", file=sys.stderr)
        return 2
    agreement = cosim.agreement
    ran = dataclasses.replace(scenario, case=dataclasses.replace(scenario.case, duration=agreement["duration_s"]))
    paths = write_cosimulation(args.out, ran, cosim)
    print((Path(args.out) / "summary.md").read_text(encoding="utf-8"))
    print(f"ego speed SUMO vs plant, largest difference: {agreement['ego_max_abs_dv_sumo_vs_plant_mps']:.2e} m/s")
    print(f"wrote {len(paths)} files to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
