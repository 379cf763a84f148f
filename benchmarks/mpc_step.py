"""MPC step time: every solver on the same problem, fed the same observations.

The problem is the MPC's optimal control problem
(:class:`speedmpc.mpc.controllers.nmpc.problem.SpeedTrackingProblem`, default
:class:`speedmpc.mpc.controllers.nmpc.controller.MPCSettings` except the horizon) on a closed loop
of reference steps. A *reference variant* (the IPOPT reference, ``solver="ipopt"``, with the
iteration cap :data:`REFERENCE_MAX_ITER` so that it converges at every step) drives the plant once
and every observation it saw is recorded; then every variant is replayed open loop on that
observation sequence (:func:`run_variants`), so that each solves exactly the problems the others
solve, and its applied commands are compared with the recorded, converged ones and with those of
the exported C SQP step (:data:`C_REFERENCE_VARIANT`).

The Python controller (``solver="sqp"`` or ``"rti"``) and the C export run one implementation of
the step, so their commands must be identical: :data:`SAME_STEP` pairs them, and the report says
whether they are.

A variant is a callable ``variant(problem: StepProblem) -> VariantRun`` registered in
:data:`VARIANTS` (see :func:`register_variant`); it returns one wall time per step, the command it
applied at each step, which steps failed and, where it reports them, the solver's statuses, deadline
misses, fallbacks and feedback times. A variant that cannot run here raises
:class:`VariantUnavailable` with the reason.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from speedmpc.benchmarks.acados_variant import ACADOS_VARIANTS
from speedmpc.benchmarks.do_mpc_variant import run_do_mpc
from speedmpc.benchmarks.generated_c_variant import run_generated_c
from speedmpc.benchmarks.step_problem import ITERATION_CAP_STATUS, StepProblem, VariantRun, VariantUnavailable
from speedmpc.benchmarks.timing import timing_stats
from speedmpc.models.constants import KMH
from speedmpc.models.dynamics import VehicleModel
from speedmpc.models.simulate import Profile
from speedmpc.mpc.controllers.base import OK, Command, Controller, Fallback, Observation
from speedmpc.mpc.controllers.nmpc.controller import MPCController, MPCSettings
from speedmpc.mpc.controllers.pi.tuning import tune_pi
from speedmpc.mpc.simulation.closed_loop import run_closed_loop
from speedmpc.scenarios.case import DrivingCase

BASELINE_VARIANT = "do_mpc"
"""The variant speed-ups are measured against; it is run first and again after all others."""
REFERENCE_VARIANT = "speedmpc_ipopt"
"""The variant whose closed loop is recorded and whose commands the others are checked against."""
C_REFERENCE_VARIANT = "speedmpc_sqp_c"
"""The variant whose commands every variant is also compared with (``max_command_difference_vs_sqp_c``)."""
REFERENCE_MAX_ITER = 200
"""Iteration cap of the IPOPT reference (the settings' default, 30, is the SQP's cap; IPOPT on the
single-shooting problem with tolerance 1e-10 takes 15-40 iterations per step of the drive)."""
COMMAND_TOLERANCE = 1e-2
"""Largest difference in throttle or brake [-] (fraction of full scale) between a variant's
applied command and the reference variant's, at any step where both solved, for the variant
to count as giving the same answer."""
STEPS_CASE = ((0.0, 80.0), (10.0, 100.0), (40.0, 70.0), (70.0, 90.0))
"""Reference steps ``(time s, speed km/h)`` of the benchmark drive (the car_steps scenario)."""
SAME_STEP = {"speedmpc_sqp_c": "speedmpc_sqp", "speedmpc_rti_c": "speedmpc_rti"}
"""C replays and the Python controller running the same step: their commands must be identical."""
OWN_COMMAND = (str(Fallback.NONE), str(Fallback.SHIFTED_PLAN))
"""Fallback values of a step whose command the MPC step itself returned (its plan, or its previous plan shifted)."""


class RecordingController(Controller):
    """Wraps a controller and records every observation it is given and every command it returns.

    Parameters
    ----------
    inner : Controller
    """

    def __init__(self, inner: Controller):
        super().__init__(inner.sample_time, inner.horizon)
        self.inner, self.name = inner, inner.name
        self.observations: list[Observation] = []
        self.commands: list[Command] = []

    def reset(self) -> None:
        self.inner.reset()
        self.observations, self.commands = [], []

    def step(self, observation: Observation) -> Command:
        command = self.inner.step(observation)
        self.observations.append(observation)
        self.commands.append(command)
        return command


def benchmark_case(duration: float) -> DrivingCase:
    """The benchmark drive: the car_steps reference steps on a flat road, from a cruise at 80 km/h."""
    times = [t for t, _ in STEPS_CASE]
    speeds = [v * KMH for _, v in STEPS_CASE]
    # steps as a piecewise-linear profile with 10 ms edges
    x, y = [times[0]], [speeds[0]]
    for t, v in zip(times[1:], speeds[1:]):
        x += [t, t + 0.01]
        y += [y[-1], v]
    return DrivingCase(duration, Profile(tuple(x), tuple(y)), speed0=speeds[0])


def reference_settings(settings: MPCSettings) -> MPCSettings:
    """The settings of the IPOPT reference: ``solver="ipopt"`` with :data:`REFERENCE_MAX_ITER`."""
    return dataclasses.replace(settings, solver="ipopt", max_iter=REFERENCE_MAX_ITER)


def build_problem(model: VehicleModel, horizon: int, duration: float) -> StepProblem:
    """Record the reference variant's closed loop on :func:`benchmark_case` and return the problem.

    Parameters
    ----------
    model : VehicleModel
    horizon : int
        Shooting intervals N.
    duration : float
        Length of the closed loop [s] (``duration / 0.2 + 1`` steps).
    """
    # the variants run with a time budget of one sample time: a step longer than that is a miss
    settings = MPCSettings(horizon=horizon, deadline_ms=1e3 * MPCSettings().sample_time)
    fallback = tune_pi(model, 80 * KMH, 0.5, 60.0, settings.sample_time, comfort=settings.comfort).settings
    recorder = RecordingController(MPCController(model, reference_settings(settings), fallback))
    run_closed_loop(model, recorder, benchmark_case(duration))
    commands = np.array([[c.throttle, c.brake] for c in recorder.commands])
    failed = np.array([c.status != OK for c in recorder.commands])
    return StepProblem(model, settings, fallback, tuple(recorder.observations), commands, failed)


def speedmpc_variant(solver: str) -> Callable[[StepProblem], VariantRun]:
    """A variant running :class:`~speedmpc.mpc.controllers.nmpc.controller.MPCController` with ``solver``.

    Each ``step`` call is timed: everything the controller does per sample (for ``sqp`` and
    ``rti`` the compiled C step with its reference shaping, parameters, warm start, solve and
    checks, called through ctypes; for ``ipopt`` the reference of :func:`reference_settings`),
    and the PI fallback where it takes over. The statuses, deadline flags and feedback times are
    the step's own (:attr:`MPCController.last_output`).
    """

    def run(problem: StepProblem) -> VariantRun:
        settings = dataclasses.replace(problem.settings, solver=solver)
        if solver == "ipopt":
            settings = reference_settings(settings)
        controller = MPCController(problem.model, settings, problem.fallback)
        controller.reset()
        times, commands, failed, outputs, fallbacks = [], [], [], [], []
        for observation in problem.observations:
            start = time.perf_counter()
            command = controller.step(observation)
            times.append(time.perf_counter() - start)
            commands.append((command.throttle, command.brake))
            failed.append(command.status != OK)
            fallbacks.append(str(command.fallback))
            outputs.append(controller.last_output)
        feedback = np.array([out.feedback_time for out in outputs]) if solver == "rti" else None
        return VariantRun(np.array(times), np.array(commands), np.array(failed),
                          f"MPCController.step, solver={solver!r}, wall time per call",
                          status=np.array([out.status for out in outputs]),
                          deadline_missed=np.array([out.deadline_missed for out in outputs]),
                          fallback=np.array(fallbacks), feedback_times=feedback)

    return run


def generated_c_variant(solver: str) -> Callable[[StepProblem], VariantRun]:
    """The exported C step with ``solver`` replayed and timed in C (:mod:`speedmpc.benchmarks.generated_c_variant`)."""

    def run(problem: StepProblem) -> VariantRun:
        return run_generated_c(problem, solver)

    return run


VARIANTS: dict[str, Callable[[StepProblem], VariantRun]] = {
    "do_mpc": run_do_mpc,
    "speedmpc_ipopt": speedmpc_variant("ipopt"),
    "speedmpc_sqp": speedmpc_variant("sqp"),
    "speedmpc_rti": speedmpc_variant("rti"),
    "speedmpc_sqp_c": generated_c_variant("sqp"),
    "speedmpc_rti_c": generated_c_variant("rti"),
    **ACADOS_VARIANTS,
}
"""The MPC variants measured, in report order. ``do_mpc`` is the baseline of the speed-ups."""


def register_variant(name: str, variant: Callable[[StepProblem], VariantRun]) -> None:
    """Add (or replace) a variant measured by :func:`run_variants`."""
    if not callable(variant):
        raise TypeError(f"register_variant: {name!r} must be a callable taking a StepProblem")
    VARIANTS[name] = variant


def _difference(run: VariantRun, commands: np.ndarray, failed: np.ndarray) -> np.ndarray:
    """Command differences of ``run`` to ``commands`` at the steps where neither failed."""
    both = ~(run.failed | failed)
    return np.abs(run.commands - commands)[both]


def _row(problem: StepProblem, run: VariantRun, c_reference: VariantRun | None) -> dict:
    """One variant's row of :func:`run_variants` (without the speed-up)."""
    difference = _difference(run, problem.reference_commands, problem.reference_failed)
    worst = float(difference.max()) if difference.size else None
    row = {
        **timing_stats(run.solve_times),
        "steps": problem.steps,
        "failed_solves": int(np.sum(run.failed)),
        "compared_steps": int(difference.shape[0]),
        "max_command_difference": worst,
        "p99_command_difference": float(np.percentile(difference, 99)) if difference.size else None,
        "agrees": worst is not None and worst <= COMMAND_TOLERANCE,
        "max_command_difference_vs_sqp_c": None,
        "iteration_cap_hits": None if run.status is None else int(np.sum(run.status == ITERATION_CAP_STATUS)),
        "deadline_misses": None if run.deadline_missed is None else int(np.sum(run.deadline_missed)),
        "fallbacks": None if run.fallback is None else int(np.sum(run.fallback != "")),
        "note": run.note,
    }
    if c_reference is not None:
        to_c = _difference(run, c_reference.commands, c_reference.failed)
        row["max_command_difference_vs_sqp_c"] = float(to_c.max()) if to_c.size else None
    if run.feedback_times is not None:
        row["feedback_median_ms"] = float(np.median(1e3 * np.asarray(run.feedback_times)))
    return {**row, **run.checks}


def same_step(c_run: VariantRun, python_run: VariantRun) -> dict:
    """Whether a C replay and the Python controller on the same step returned identical commands.

    Compared are the steps where the step itself returned a command (:data:`OWN_COMMAND`: its plan
    or its shifted plan); elsewhere the Python controller applies its PI fallback and the C step
    none. Identical means: the same such steps, bit-identical commands there, the same failed steps.
    """
    own_c, own_python = np.isin(c_run.fallback, OWN_COMMAND), np.isin(python_run.fallback, OWN_COMMAND)
    both = own_c & own_python
    difference = np.abs(c_run.commands - python_run.commands)[both]
    return {
        "max_difference_to_same_step": float(difference.max()) if difference.size else None,
        "identical_commands": bool(np.array_equal(own_c, own_python) and not np.any(difference)
                                   and np.array_equal(c_run.failed, python_run.failed)),
    }


def run_variants(problem: StepProblem, names=None, progress=None) -> dict:
    """Replay ``problem`` with each variant; timing, failures and agreement with the reference.

    Parameters
    ----------
    problem : StepProblem
    names : sequence of str, optional
        Variants to run (default: all of :data:`VARIANTS`).
    progress : callable, optional
        Called as ``progress(message)`` before each variant.

    Returns
    -------
    dict
        Per variant: the timing statistics, ``steps``, ``failed_solves``, the largest command
        difference to the reference variant's recorded commands over steps where neither failed
        (``max_command_difference``, ``p99_command_difference``, ``compared_steps``), ``agrees``
        (within :data:`COMMAND_TOLERANCE`), the largest difference to :data:`C_REFERENCE_VARIANT`
        (``max_command_difference_vs_sqp_c``, if it ran), ``iteration_cap_hits`` (steps with
        status ``Maximum_Iterations_Exceeded``), ``deadline_misses``, ``fallbacks`` (each None
        where the variant does not report it), ``feedback_median_ms`` (RTI variants),
        ``speedup_vs_do_mpc`` (ratio of medians), ``note`` and the variant's own checks; or
        ``skipped`` with the reason. A C variant of :data:`SAME_STEP` has ``same_step_as``,
        ``max_difference_to_same_step`` and ``identical_commands`` (:func:`same_step`). The
        baseline (:data:`BASELINE_VARIANT`) is replayed a second time after the other variants,
        so that a machine whose speed drifts during the run shows it: its row has the median of
        each pass (``median_ms_passes``), its statistics pool both passes, and
        ``same_commands_both_passes`` checks that the second pass repeated the first.
    """
    names = list(VARIANTS) if names is None else list(names)
    rows, runs = {}, {}
    for name in names:
        if name not in VARIANTS:
            raise ValueError(f"run_variants: unknown variant {name!r}; known: {list(VARIANTS)}")
        if progress:
            progress(f"MPC N={problem.settings.horizon}: {name} ({problem.steps} steps)")
        try:
            runs[name] = VARIANTS[name](problem)
        except VariantUnavailable as exc:
            rows[name] = {"skipped": str(exc)}
    first_pass = runs.get(BASELINE_VARIANT)
    if first_pass is not None:
        if progress:
            progress(f"MPC N={problem.settings.horizon}: {BASELINE_VARIANT} again ({problem.steps} steps)")
        second_pass = VARIANTS[BASELINE_VARIANT](problem)
        runs[BASELINE_VARIANT] = dataclasses.replace(
            first_pass, solve_times=np.concatenate([first_pass.solve_times, second_pass.solve_times])
        )
    for name, run in runs.items():
        if run.commands.shape != (problem.steps, 2):
            raise ValueError(f"variant {name!r} returned commands of shape {run.commands.shape}")
        rows[name] = _row(problem, run, runs.get(C_REFERENCE_VARIANT))
    if first_pass is not None:
        rows[BASELINE_VARIANT]["median_ms_passes"] = [
            float(np.median(1e3 * np.asarray(run.solve_times))) for run in (first_pass, second_pass)
        ]
        rows[BASELINE_VARIANT]["same_commands_both_passes"] = bool(
            np.array_equal(first_pass.commands, second_pass.commands)
            and np.array_equal(first_pass.failed, second_pass.failed)
        )
    for name, python_name in SAME_STEP.items():
        if name in runs and python_name in runs:
            rows[name] = {**rows[name], "same_step_as": python_name, **same_step(runs[name], runs[python_name])}
    baseline = rows.get(BASELINE_VARIANT, {}).get("median_ms")
    for row in rows.values():
        if "median_ms" in row:
            row["speedup_vs_do_mpc"] = baseline / row["median_ms"] if baseline else None
    return {name: rows[name] for name in names}
