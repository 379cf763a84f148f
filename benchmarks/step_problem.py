"""The MPC step benchmark's problem and what a variant returns for it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from speedmpc.models.dynamics import VehicleModel
from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.controllers.base import Observation
from speedmpc.mpc.controllers.nmpc.controller import MPCSettings
from speedmpc.mpc.controllers.pi.controller import PISettings


@dataclass(frozen=True)
class StepProblem:
    """One MPC benchmark problem: the OCP set-up and the observations every variant is fed.

    Attributes
    ----------
    model : VehicleModel
    settings : MPCSettings
        Horizon, weights and constraints; ``solver`` is each variant's own choice.
    fallback : PISettings
        The PI fallback of the speedmpc controllers.
    observations : tuple of Observation
        The recorded observations, one per sample.
    reference_commands : numpy.ndarray
        ``(steps, 2)`` throttle and brake the reference variant applied.
    """

    model: VehicleModel
    settings: MPCSettings
    fallback: PISettings
    observations: tuple[Observation, ...]
    reference_commands: np.ndarray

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
        Boolean per step: the solver did not return a usable solution.
    note : str
        How the variant was timed or set up, for the report.
    """

    solve_times: np.ndarray
    commands: np.ndarray
    failed: np.ndarray
    note: str = ""


class VariantUnavailable(SpeedmpcError):
    """A variant cannot run on this machine (e.g. an optional package is missing); the message says why."""
