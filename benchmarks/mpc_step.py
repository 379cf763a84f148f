"""MPC step time: every solver on the same problem, fed the same observations.

The problem is the project's car speed-tracking OCP (:class:`speedmpc.mpc.controllers.nmpc.controller.SpeedTrackingOCP`,
default :class:`speedmpc.mpc.controllers.nmpc.controller.MPCSettings` except the horizon) on a closed loop of reference
steps. A *reference variant* (speedmpc IPOPT) drives the plant once and every observation
it saw is recorded; then every variant is replayed open loop on that observation sequence
(:func:`run_variants`), so that each solves exactly the problems the others solve, and its
applied commands are compared with the recorded ones.

A variant is a callable ``variant(problem: StepProblem) -> VariantRun`` registered in
:data:`VARIANTS` (see :func:`register_variant`); it returns one wall time per step, the
command it applied at each step and how many of its solves failed. A variant that cannot
run here raises :class:`VariantUnavailable` with the reason.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from speedmpc.benchmarks.do_mpc_variant import run_do_mpc
from speedmpc.benchmarks.generated_c_variant import run_generated_c
from speedmpc.benchmarks.step_problem import StepProblem, VariantRun, VariantUnavailable
from speedmpc.benchmarks.timing import timing_stats
from speedmpc.models.constants import KMH
from speedmpc.models.dynamics import VehicleModel
from speedmpc.models.simulate import Profile
from speedmpc.mpc.controllers.base import OK, Command, Controller, Observation
from speedmpc.mpc.controllers.nmpc.controller import MPCController, MPCSettings
from speedmpc.mpc.controllers.pi.tuning import tune_pi
from speedmpc.mpc.simulation.closed_loop import run_closed_loop
from speedmpc.scenarios.case import DrivingCase

BASELINE_VARIANT = "do_mpc"
"""The variant speed-ups are measured against; it is run first and again after all others."""
REFERENCE_VARIANT = "speedmpc_ipopt"
"""The variant whose closed loop is recorded and whose commands the others are checked against."""
COMMAND_TOLERANCE = 1e-2
"""Largest difference in throttle or brake [-] (fraction of full scale) between a variant's
applied command and the reference variant's, at any step where both solved, for the variant
to count as giving the same answer."""
STEPS_CASE = ((0.0, 80.0), (10.0, 100.0), (40.0, 70.0), (70.0, 90.0))
"""Reference steps ``(time s, speed km/h)`` of the benchmark drive (the car_steps scenario)."""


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
    settings = MPCSettings(horizon=horizon, solver="ipopt")
    fallback = tune_pi(model, 80 * KMH, 0.5, 60.0, settings.sample_time, comfort=settings.comfort).settings
    recorder = RecordingController(MPCController(model, settings, fallback))
    run_closed_loop(model, recorder, benchmark_case(duration))
    commands = np.array([[c.throttle, c.brake] for c in recorder.commands])
    return StepProblem(model, settings, fallback, tuple(recorder.observations), commands)


def speedmpc_variant(solver: str, symbolic: str = "SX") -> Callable[[StepProblem], VariantRun]:
    """A variant running :class:`~speedmpc.mpc.controllers.nmpc.controller.MPCController` with ``solver``.

    Each ``step`` call is timed.

    The time includes everything the controller does per sample (reference shaping,
    parameters, warm start, the solve, status and bound checks). ``symbolic="MX"`` is the
    form the C export is generated from (the in-process twin of the generated C).
    """

    def run(problem: StepProblem) -> VariantRun:
        settings = dataclasses.replace(problem.settings, solver=solver)
        controller = MPCController(problem.model, settings, problem.fallback, symbolic)
        controller.reset()
        times, commands, failed = [], [], []
        for observation in problem.observations:
            start = time.perf_counter()
            command = controller.step(observation)
            times.append(time.perf_counter() - start)
            commands.append((command.throttle, command.brake))
            failed.append(command.status != OK)
        return VariantRun(np.array(times), np.array(commands), np.array(failed),
                          f"MPCController.step, solver={solver!r}, {symbolic} NLP, wall time per call")

    return run


def generated_c_variant(problem: StepProblem) -> VariantRun:
    """The generated C SQP controller timed in a C loop (see :mod:`speedmpc.benchmarks.generated_c_variant`)."""
    return run_generated_c(problem, "sqp")


VARIANTS: dict[str, Callable[[StepProblem], VariantRun]] = {
    "do_mpc": run_do_mpc,
    "speedmpc_ipopt": speedmpc_variant("ipopt"),
    "speedmpc_sqp": speedmpc_variant("sqp"),
    "speedmpc_rti": speedmpc_variant("rti"),
    "speedmpc_sqp_mx": speedmpc_variant("sqp", "MX"),
    "speedmpc_c": generated_c_variant,
}
"""The MPC variants measured, in report order. ``do_mpc`` is the baseline of the speed-ups."""
TWINS = {"speedmpc_c": "speedmpc_sqp_mx"}
"""Variants that run the same algorithm on the same functions: their commands must agree to rounding."""


def register_variant(name: str, variant: Callable[[StepProblem], VariantRun]) -> None:
    """Add (or replace) a variant measured by :func:`run_variants`."""
    if not callable(variant):
        raise TypeError(f"register_variant: {name!r} must be a callable taking a StepProblem")
    VARIANTS[name] = variant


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
        difference to the reference variant over steps where neither failed
        (``max_command_difference``), ``agrees`` (within :data:`COMMAND_TOLERANCE`),
        ``speedup_vs_do_mpc`` (ratio of medians) and ``note``; or ``skipped`` with the reason.
        The baseline (:data:`BASELINE_VARIANT`) is replayed a second time after the other
        variants, so that a machine whose speed drifts during the run shows it: its row has
        the median of each pass (``median_ms_passes``), its statistics pool both passes, and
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
    reference = runs.get(REFERENCE_VARIANT)
    reference_failed = reference.failed if reference is not None else np.zeros(problem.steps, dtype=bool)
    for name, run in runs.items():
        if run.commands.shape != (problem.steps, 2):
            raise ValueError(f"variant {name!r} returned commands of shape {run.commands.shape}")
        both = ~(run.failed | reference_failed)
        difference = np.abs(run.commands - problem.reference_commands)[both]
        worst = float(difference.max()) if difference.size else None
        rows[name] = {
            **timing_stats(run.solve_times),
            "steps": problem.steps,
            "failed_solves": int(np.sum(run.failed)),
            "compared_steps": int(np.sum(both)),
            "max_command_difference": worst,
            "p99_command_difference": float(np.percentile(difference, 99)) if difference.size else None,
            "agrees": worst is not None and worst <= COMMAND_TOLERANCE,
            "note": run.note,
        }
    if first_pass is not None:
        rows[BASELINE_VARIANT]["median_ms_passes"] = [
            float(np.median(1e3 * np.asarray(run.solve_times))) for run in (first_pass, second_pass)
        ]
        rows[BASELINE_VARIANT]["same_commands_both_passes"] = bool(
            np.array_equal(first_pass.commands, second_pass.commands)
            and np.array_equal(first_pass.failed, second_pass.failed)
        )
    for name, twin in TWINS.items():
        if name in runs and twin in runs:
            difference = np.abs(runs[name].commands - runs[twin].commands)
            rows[name]["twin"] = twin
            rows[name]["max_difference_to_twin"] = float(difference.max())
            rows[name]["same_failures_as_twin"] = bool(np.array_equal(runs[name].failed, runs[twin].failed))
    baseline = rows.get("do_mpc", {}).get("median_ms")
    for row in rows.values():
        if "median_ms" in row:
            row["speedup_vs_do_mpc"] = baseline / row["median_ms"] if baseline else None
    return {name: rows[name] for name in names}
