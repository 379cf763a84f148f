"""The MPC as C: export a scenario's ``sqp`` MPC and plant, build them, run the C closed loop.

``export_c`` writes the C sources of the bundled ``car_steps`` scenario (its MPC uses the
``sqp`` solver) into ``--out``/car_steps (default ``results/examples/export_c_loop``; the
export folder is replaced as a whole), ``build_export`` runs its ``Makefile`` (needs ``make``
and a C compiler) and ``run_example`` runs the closed-loop example program, which writes
``trajectory.csv``. The script prints the example's summary and the trajectory's first lines::

    python examples/export_c_loop.py [--quick] [--out DIR]
"""

import argparse
from pathlib import Path

from speedmpc.mpc.codegen.binding import build_export, run_example
from speedmpc.mpc.codegen.export import export_c
from speedmpc.scenarios.scenario import load_scenario, parse_scenario


def main(argv=None):
    """Parse the command line (``argv``, default ``sys.argv``), run the example; return the exit status."""
    parser = argparse.ArgumentParser(description="Export car_steps' MPC as C, build it and run its closed loop.")
    parser.add_argument("--out", default="results/examples/export_c_loop", help="output folder")
    parser.add_argument("--quick", action="store_true", help="20 s of closed loop with an MPC horizon of 10")
    args = parser.parse_args(argv)

    scenario = load_scenario("car_steps")
    if args.quick:
        raw = {**scenario.raw, "duration": 20.0, "controllers": {"mpc": {"solver": "sqp", "horizon": 10}}}
        scenario = parse_scenario(raw, scenario.path)
    exported = export_c(scenario, Path(args.out) / scenario.name)
    print(f"exported {len(exported.files)} files to {exported.directory} (horizon {exported.settings.horizon}, "
          f"at most {exported.settings.max_iter} SQP iterations per step)")  # fmt: skip
    build_export(exported.directory)
    print(run_example(exported.directory))
    lines = (exported.directory / "trajectory.csv").read_text(encoding="utf-8").splitlines()
    print(f"trajectory.csv ({len(lines) - 1} samples), first lines:")
    print("\n".join(lines[:6]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
