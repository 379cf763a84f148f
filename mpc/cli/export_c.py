"""``speedmpc export-c``: C code of a scenario's MPC and plant, optionally built and run."""

from __future__ import annotations

import shlex
from pathlib import Path

from speedmpc.mpc.cli.progress import report
from speedmpc.mpc.codegen.binding import build_export, run_example
from speedmpc.mpc.codegen.export import export_c
from speedmpc.scenarios.scenario import load_scenario


def _export_c(args) -> int:
    scenario = load_scenario(args.scenario)
    out = Path(args.out or f"build/c/{scenario.name}")
    exported = export_c(scenario, out)
    s = exported.settings
    print(
        f"wrote {len(exported.files)} files to {out}: MPC of {scenario.name} ({s.solver}, N = {s.horizon}, "
        f"Ts = {s.sample_time:g} s, at most {exported.iteration_cap} SQP iterations per step)"
    )
    if not args.build:
        print(f"build and run the closed-loop example with: make -C {shlex.quote(str(out))} run")
        return 0
    report(f"building {out} with make (the generated solver takes about half a minute)")
    build_export(out)
    print(run_example(out))
    print(f"trajectory written to {out / 'trajectory.csv'}")
    return 0


def add_command(subparsers) -> None:
    """Add ``export-c`` to the ``speedmpc`` sub-commands."""
    export = subparsers.add_parser(
        "export-c",
        help="generate self-contained C code of a scenario's MPC and plant",
        description="Generate C sources (CasADi code generation; libc and libm only at run time) of the "
        "scenario's MPC step, its plant and an example closed loop, with a Makefile and a README. The output "
        "folder must be new, empty or an earlier export (its files are replaced, nothing else is touched).",
    )
    export.add_argument("scenario", help="bundled scenario name or path to a scenario file with an sqp or rti MPC")
    export.add_argument("--out", metavar="DIR", help="output folder (default: build/c/<scenario>)")
    export.add_argument("--build", action="store_true", help="also build it with make and run the example")
    export.set_defaults(handler=_export_c)
