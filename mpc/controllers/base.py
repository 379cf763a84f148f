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

import numpy as np

from speedmpc.scenarios.case import Preview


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
    """

    t: float
    state: np.ndarray
    gear: int
    previous: tuple[float, float]
    preview: Preview
    payload: float = 0.0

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
        ``"ok"``, or the solver's status when it failed (then ``fallback`` names what was
        applied instead).
    solve_time : float
        Wall time of the controller's computation [s].
    iterations : int
        Solver iterations (0 for controllers without a solver).
    fallback : str
        ``""`` when the primary law was applied, else ``"shifted_plan"`` or ``"pi"``.
    """

    throttle: float
    brake: float
    status: str = "ok"
    solve_time: float = 0.0
    iterations: int = 0
    fallback: str = ""


class Controller(ABC):
    """A speed controller with a fixed sample time and preview horizon."""

    name: str = "controller"

    def __init__(self, sample_time: float, horizon: int = 0):
        if not (sample_time > 0 and np.isfinite(sample_time)):
            raise ValueError(
                f"{type(self).__name__}: sample_time = {sample_time!r}: must be a positive number of seconds"
            )
        if not (isinstance(horizon, int) and horizon >= 0):
            raise ValueError(f"{type(self).__name__}: horizon = {horizon!r}: must be an integer >= 0")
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
