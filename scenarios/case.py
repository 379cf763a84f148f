"""What a run drives through: the reference, the road, the wind, the comfort limits, the preview.

A :class:`DrivingCase` is the closed-loop description of a scenario
(:attr:`speedmpc.scenarios.scenario.Scenario.case`); at each sample it gives a
controller the :class:`Preview` of what lies ahead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from speedmpc.models.checks import require_positive
from speedmpc.models.simulate import Profile
from speedmpc.scenarios.lead import LeadTraffic

MAX_SAMPLES = 10_000_000
"""Most samples (``duration / sample_time``) of a run held in memory, which preallocates every
sample's state (about 1.3 GB of series): a closed loop run at once, a costed baseline, an
open-loop run. A longer closed loop runs in segments, streamed to its files
(``speedmpc.mpc.simulation.long_drive``), up to the week of a scenario's duration."""


@dataclass(frozen=True)
class ComfortLimits:
    """Comfort acceleration, deceleration [m/s²] and jerk [m/s³] limits (controller settings)."""

    accel: float
    decel: float
    jerk: float = 2.0

    def __post_init__(self):
        for name in ("accel", "decel", "jerk"):
            require_positive("ComfortLimits", name, getattr(self, name))

    @classmethod
    def car(cls) -> ComfortLimits:
        """SUMO's passenger-car defaults: 2.6 / 4.5 m/s²."""
        return cls(2.6, 4.5, 2.0)

    @classmethod
    def truck(cls) -> ComfortLimits:
        """SUMO's truck defaults: 1.3 / 4.0 m/s²."""
        return cls(1.3, 4.0, 1.0)


@dataclass(frozen=True)
class Preview:
    """What lies ahead, sampled at ``t + k Ts`` for ``k = 0 .. N``.

    Attributes
    ----------
    speed_ref : numpy.ndarray
        Reference speed [m/s], length ``N + 1``.
    grade : numpy.ndarray
        Road grade angle [rad] at the positions the vehicle is predicted to reach if it
        follows the reference speed, length ``N + 1``.
    headwind : numpy.ndarray
        Headwind [m/s], length ``N + 1``.
    speed_limit : numpy.ndarray
        Legal speed limit [m/s] at the predicted positions, length ``N + 1`` (``inf``: none).
    """

    speed_ref: np.ndarray
    grade: np.ndarray
    headwind: np.ndarray
    speed_limit: np.ndarray | None = None

    @property
    def horizon(self) -> int:
        """Number of sample intervals covered (``N``)."""
        return len(self.speed_ref) - 1


@dataclass(frozen=True)
class DrivingCase:
    """What a run drives through: duration, start, road, wind, payload, comfort limits and reference.

    Attributes
    ----------
    duration : float
        Simulated time [s].
    speed_ref : Profile or None
        Reference speed [m/s] over time [s], or over position [m] if ``ref_by_position``;
        ``None`` for open-loop runs (a closed loop needs one).
    grade : Profile
        Grade angle [rad] over position [m].
    wind : Profile
        Headwind [m/s] over time [s].
    payload : float
        Extra mass [kg].
    speed0 : float
        Initial speed [m/s]; the run starts in a settled cruise at it (or at rest).
    position0 : float
        Initial position [m] along the road (grade, zones and limits are by position).
    comfort : ComfortLimits
        Limits the metrics count violations of.
    speed_limit : Profile or None
        Legal speed limit [m/s] over position [m], previewed to controllers.
    ref_by_position : bool
        The reference is a function of position (speed zones), not of time.
    lead : LeadTraffic or None
        Vehicles ahead in the lane and the ego's radar (adaptive cruise control); the
        reference is then the set speed.
    """

    duration: float
    speed_ref: Profile | None
    grade: Profile = field(default_factory=lambda: Profile.constant(0.0))
    wind: Profile = field(default_factory=lambda: Profile.constant(0.0))
    payload: float = 0.0
    speed0: float = 0.0
    comfort: ComfortLimits = field(default_factory=ComfortLimits.car)
    speed_limit: Profile | None = None
    ref_by_position: bool = False
    position0: float = 0.0
    lead: LeadTraffic | None = None

    def reference(self, t: float, s: float) -> float:
        """Reference speed [m/s] at time ``t`` and position ``s``."""
        return float(self.speed_ref(s if self.ref_by_position else t))

    def preview(self, t: float, s: float, v: float, sample_time: float, horizon: int) -> Preview:
        """Reference, grade and wind at ``t + k Ts``; grade at positions reached following the reference."""
        times = t + sample_time * np.arange(horizon + 1)
        if self.ref_by_position:
            # positions reached driving at the reference itself, starting at the measured speed
            positions, ref, speed = np.empty(horizon + 1), np.empty(horizon + 1), v
            positions[0], ref[0] = s, self.speed_ref(s)
            for j in range(1, horizon + 1):
                positions[j] = positions[j - 1] + speed * sample_time
                ref[j] = self.speed_ref(positions[j])
                speed = ref[j]
        else:
            ref = self.speed_ref(times)
            speeds = np.concatenate([[v], ref[1:]])
            positions = s + np.concatenate([[0.0], np.cumsum(0.5 * (speeds[:-1] + speeds[1:]) * sample_time)])
        limit = np.full(horizon + 1, np.inf) if self.speed_limit is None else np.asarray(self.speed_limit(positions))
        return Preview(
            np.asarray(ref, dtype=float), np.asarray(self.grade(positions)), np.asarray(self.wind(times)), limit
        )
