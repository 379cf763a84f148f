"""The exported C controller as an MPC benchmark variant: exported, built, replayed and timed in C.

The problem's MPC (with the variant's solver, ``sqp`` or ``rti``) is exported with
:func:`speedmpc.mpc.codegen.export.export_controller` (the same step sources the Python controller
compiles), built with the export's ``Makefile`` (gcc ``-O2 -fno-math-errno -fno-semantic-interposition``)
and fed the problem's observations by the export's ``speedmpc_replay`` program, which times every
``speedmpc_step`` call in C (``clock_gettime``) on one workspace, so warm starts carry over as in a
controller; in RTI mode the step's feedback phase is timed apart (``feedback_time``). The C step has
no PI fallback: where it returns no command (source ``none``) the step counts as failed and its
command is the replay's (0).
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
from pathlib import Path

import numpy as np

from speedmpc.benchmarks.step_problem import StepProblem, VariantRun, VariantUnavailable
from speedmpc.models.simulate import Profile
from speedmpc.mpc.codegen.binding import build_export, replay_in_c
from speedmpc.mpc.codegen.export import export_controller
from speedmpc.mpc.controllers.nmpc.interface import APPLIED_STATUSES
from speedmpc.scenarios.case import DrivingCase


def run_generated_c(problem: StepProblem, solver: str) -> VariantRun:
    """Export, build and replay ``problem`` in C with ``solver`` (``"sqp"`` or ``"rti"``).

    A step failed unless its command is the plan's with an applied status
    (:data:`~speedmpc.mpc.controllers.nmpc.interface.APPLIED_STATUSES`), as in the Python controller;
    its fallback is ``""`` (the plan), ``"shifted_plan"`` or ``"none"``.

    Raises
    ------
    speedmpc.benchmarks.step_problem.VariantUnavailable
        If gcc or make is missing.
    """
    missing = [tool for tool in ("gcc", "make") if shutil.which(tool) is None]
    if missing:
        raise VariantUnavailable(f"the exported C controller needs {' and '.join(missing)} to build")
    settings = dataclasses.replace(problem.settings, solver=solver)
    # the replay uses the controller only; the export's plant and example get a flat road
    case = DrivingCase(1.0, Profile.constant(float(problem.observations[0].state[1])))
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp) / "export"
        export_controller(problem.model, settings, case, directory, f"benchmark N={settings.horizon}")
        build_export(directory)
        replay = replay_in_c(directory, problem.observations, settings.horizon)
    source = replay["source"]
    failed = (source != "plan") | ~np.isin(replay["status"], APPLIED_STATUSES)
    commands = np.column_stack([replay["throttle"], replay["brake"]])
    note = (
        f"exported C ({solver}, gcc -O2 -fno-math-errno -fno-semantic-interposition), speedmpc_step timed "
        "in a C loop (speedmpc_replay, clock_gettime); no PI fallback in C: steps without a command count as "
        "failed"
    )
    return VariantRun(replay["step_time"], commands, failed, note, status=replay["status"],
                      deadline_missed=replay["deadline_missed"], fallback=np.where(source == "plan", "", source),
                      feedback_times=replay["feedback_time"] if solver == "rti" else None)
