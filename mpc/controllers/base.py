"""The one interface every speed controller implements.

A controller runs at its sample time ``Ts`` with zero-order hold on the plant. At each
sample the closed loop hands it an :class:`Observation` (the measured state, the engaged
gear, the command it applied last, and a :class:`Preview` of the reference speed, grade and
headwind over its horizon) and applies the :class:`Command` it returns until the next
sample.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from speedmpc.models.checks import require_integer, require_positive
from speedmpc.scenarios.case import Preview
from speedmpc.scenarios.lead import LeadMeasurement

OK = "ok"
""":attr:`Command.status` of a command from the controller's primary law; any other status is a failure."""


class Fallback(StrEnum):
    """What was applied instead of the primary law's command (:attr:`Command.fallback`)."""

    NONE = ""
    """Nothing: the primary law's command."""
    SHIFTED_PLAN = "shifted_plan"
    """The previous successful plan of a predictive controller, shifted by one sample."""
    PI = "pi"
    """The controller's PI fallback."""
    ACC = "acc"
    """A lead-following MPC's fallback: the constant-time-gap ACC."""


@dataclass(frozen=True)
class Observation:
    """What a controller sees at one sample.

    Attributes
    ----------
    t : float
        Time [s].
    state : numpy.ndarray
        Measured plant state ``[s, v, load]`` (position [m], speed [m/s], engine load [-]).
    gear : int
        Engaged gear (1-based).
    previous : tuple of float
        ``(throttle, brake)`` applied over the last sample interval.
    preview : Preview
    payload : float
        Payload mass [kg].
    lead : LeadMeasurement or None
        The radar's report of the vehicle ahead (None: none seen, or a scenario without traffic).
    """

    t: float
    state: np.ndarray
    gear: int
    previous: tuple[float, float]
    preview: Preview
    payload: float = 0.0
    lead: LeadMeasurement | None = None

    @property
    def speed(self) -> float:
        """Measured speed [m/s]."""
        return float(self.state[1])


@dataclass(frozen=True)
class Command:
    """A controller's output for one sample interval, with how it was obtained.

    Attributes
    ----------
    throttle, brake : float
        Both in [0, 1].
    status : str
        :data:`OK`, or the solver's status when it failed (then ``fallback`` names what was
        applied instead).
    solve_time : float
        Wall time of the controller's computation [s].
    iterations : int
        Solver iterations (0 for controllers without a solver).
    fallback : Fallback
        What was applied instead of the primary law's command, if anything.
    deadline_missed : bool
        A predictive controller's step hit its time budget (its computation was cut short).
    """

    throttle: float
    brake: float
    status: str = OK
    solve_time: float = 0.0
    iterations: int = 0
    fallback: Fallback = Fallback.NONE
    deadline_missed: bool = False


class Controller(ABC):
    """A speed controller with a fixed sample time and preview horizon."""

    name: str = "controller"

    def __init__(self, sample_time: float, horizon: int = 0):
        owner = type(self).__name__
        require_positive(owner, "sample_time", sample_time, "must be a positive number of seconds")
        require_integer(owner, "horizon", horizon, 0)
        self.sample_time = float(sample_time)
        self.horizon = horizon

    def reset(self) -> None:  # noqa: B027 - stateless controllers need not override it
        """Forget all internal state (integrators, warm starts) before a new run."""

    @abstractmethod
    def step(self, observation: Observation) -> Command:
        """The command to hold over the next sample interval."""


def split_effort(effort: float) -> tuple[float, float]:
    """Map a signed effort in [-1, 1] to ``(throttle, brake)``: positive drives, negative brakes."""
    e = float(np.clip(effort, -1.0, 1.0))
    return (e, 0.0) if e >= 0 else (0.0, -e)
