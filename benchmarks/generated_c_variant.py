"""The generated C controller as an MPC benchmark variant: exported, built, timed in a C loop.

The problem's MPC (with the variant's solver) is exported with :func:`speedmpc.mpc.codegen.export.export_controller`,
built with the export's ``Makefile`` (gcc ``-O2 -fno-math-errno -fno-semantic-interposition``) and
fed the problem's observations by the export's ``speedmpc_replay`` program, which times every
``speedmpc_step`` call in C (``clock_gettime``) on one workspace, so warm starts carry over as in a
controller. Where the C step returns no command (no plan left), the step counts as failed and its command as 0.
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
from pathlib import Path

import numpy as np

from speedmpc.benchmarks.step_problem import VariantRun, VariantUnavailable
from speedmpc.models.simulate import Profile
from speedmpc.mpc.codegen.binding import build_export, replay_in_c
from speedmpc.mpc.codegen.export import export_controller
from speedmpc.scenarios.case import DrivingCase


def run_generated_c(problem, solver: str = "sqp"):
    """Export, build and replay ``problem`` in C; returns a :class:`speedmpc.benchmarks.step_problem.VariantRun`.

    Raises
    ------
    speedmpc.benchmarks.step_problem.VariantUnavailable
        If gcc or make is missing.
    """

    missing = [tool for tool in ("gcc", "make") if shutil.which(tool) is None]
    if missing:
        raise VariantUnavailable(f"the generated C controller needs {' and '.join(missing)} to build")
    settings = dataclasses.replace(problem.settings, solver=solver)
    # the replay uses the controller only; the export's plant and example get a flat road
    case = DrivingCase(1.0, Profile.constant(float(problem.observations[0].state[1])))
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp) / "export"
        export_controller(problem.model, settings, case, directory, f"benchmark N={settings.horizon}")
        build_export(directory)
        replay = replay_in_c(directory, problem.observations, settings.horizon)
    failed = replay["source"] != ""
    commands = np.column_stack([replay["throttle"], replay["brake"]])
    note = (
        f"generated C ({solver}, gcc -O2 -fno-math-errno -fno-semantic-interposition), speedmpc_step timed "
        "in a C loop (speedmpc_replay, clock_gettime); "
        "no PI fallback in C: steps without a command count as failed"
    )
    return VariantRun(replay["step_time"], commands, failed, note)
