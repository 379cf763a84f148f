"""``speedmpc export-c``: C code of a scenario's MPC and plant, optionally built and run."""

from __future__ import annotations

import shlex
from pathlib import Path

from speedmpc.mpc.cli.progress import report
from speedmpc.mpc.codegen.binding import build_export, run_example
from speedmpc.mpc.codegen.export import export_c
from speedmpc.scenarios.scenario import load_scenario


def export_c_command(args) -> int:
    """Export (and optionally build and run) the C code; return the exit status."""
    scenario = load_scenario(args.scenario)
    out = Path(args.out or f"build/c/{scenario.name}")
    exported = export_c(scenario, out)
    s = exported.settings
    print(
        f"wrote {len(exported.files)} files to {out}: MPC of {scenario.name} ({s.solver}, N = {s.horizon}, "
        f"Ts = {s.sample_time:g} s, at most {s.rti_iterations if s.solver == 'rti' else s.max_iter} SQP iterations "
        f"per step, time budget {f'{s.deadline_ms:g} ms' if s.deadline_ms > 0 else 'none'})"
    )
    if not args.build:
        print(f"build and run the closed-loop example with: make -C {shlex.quote(str(out))} run")
        return 0
    report(f"building {out} with make (the generated solver takes about half a minute)")
    build_export(out)
    print(run_example(out))
    print(f"trajectory written to {out / 'trajectory.csv'}")
    return 0
