"""The MPC step benchmark's problem and what a variant returns for it."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from speedmpc.models.dynamics import VehicleModel
from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.controllers.base import Observation
from speedmpc.mpc.controllers.nmpc.controller import MPCSettings, build_problem
from speedmpc.mpc.controllers.pi.controller import PISettings

ITERATION_CAP_STATUS = "Maximum_Iterations_Exceeded"
"""The status (of IPOPT and of the project's C step alike) of a solve that reached its iteration cap."""


@dataclass(frozen=True)
class StepProblem:
    """One MPC benchmark problem: the OCP set-up and the observations every variant is fed.

    Attributes
    ----------
    model : VehicleModel
    settings : MPCSettings
        Horizon, weights and constraints; ``solver`` (and the IPOPT reference's iteration cap) is
        each variant's own choice.
    fallback : PISettings
        The PI fallback of the speedmpc controllers.
    observations : tuple of Observation
        The recorded observations, one per sample.
    reference_commands : numpy.ndarray
        ``(steps, 2)`` throttle and brake the reference variant applied.
    reference_failed : numpy.ndarray
        Boolean per step: the reference variant did not apply its own solution there.
    """

    model: VehicleModel
    settings: MPCSettings
    fallback: PISettings
    observations: tuple[Observation, ...]
    reference_commands: np.ndarray
    reference_failed: np.ndarray

    @property
    def steps(self) -> int:
        """Number of samples (MPC steps) in the replay."""
        return len(self.observations)


@dataclass
class VariantRun:
    """What one variant did on a :class:`StepProblem`.

    Attributes
    ----------
    solve_times : numpy.ndarray
        Wall time of each step [s].
    commands : numpy.ndarray
        ``(steps, 2)`` applied throttle and brake.
    failed : numpy.ndarray
        Boolean per step: the step's own solution was not applied (failed or rejected solve).
    note : str
        How the variant was timed or set up, for the report.
    status : numpy.ndarray, optional
        The solver's status name of each step; a step that ended at its iteration cap is
        :data:`ITERATION_CAP_STATUS`.
    deadline_missed : numpy.ndarray, optional
        Boolean per step: the step ran out of its time budget.
    fallback : numpy.ndarray, optional
        Per step what was applied instead of the step's own solution (``""`` for nothing, else
        e.g. ``"shifted_plan"``, ``"pi"``, or ``"none"`` where no command was returned).
    feedback_times : numpy.ndarray, optional
        A real-time iteration's feedback phase of each step [s].
    checks : dict
        Further figures of the variant for the report (e.g. a check against a reference).
    """

    solve_times: np.ndarray
    commands: np.ndarray
    failed: np.ndarray
    note: str = ""
    status: np.ndarray | None = None
    deadline_missed: np.ndarray | None = None
    fallback: np.ndarray | None = None
    feedback_times: np.ndarray | None = None
    checks: dict = field(default_factory=dict)


class VariantUnavailable(SpeedmpcError):
    """A variant cannot run on this machine (e.g. an optional package is missing); the message says why."""


def ipopt_plan_differences(problem: StepProblem, parameters: Sequence[np.ndarray], plans: Sequence[np.ndarray],
                           steps, guess: Callable[[int, np.ndarray], np.ndarray],
                           usable: Sequence[bool] | None = None) -> dict[int, float]:
    """Largest effort difference between a variant's plans and the project's IPOPT reference at ``steps``.

    The reference (:meth:`~speedmpc.mpc.controllers.nmpc.problem.SpeedTrackingProblem.reference_solver`)
    solves each step's parameter vector ``parameters[step]`` from ``guess(step, parameters[step])``;
    a step where it does not succeed, or where ``usable[step]`` is false, maps to NaN.
    """
    ocp = build_problem(problem.model, problem.settings)
    solver = ocp.reference_solver()
    differences = {}
    for step in steps:
        params = parameters[step]
        efforts, stats = ocp.solve_reference(solver, params, guess(step, params))
        solved = stats["success"] and (usable is None or usable[step])
        differences[int(step)] = float(np.max(np.abs(efforts - plans[step]))) if solved else math.nan
    return differences
