"""Vehicles ahead in the ego's lane and the radar that sees them (adaptive cruise control).

A :class:`LeadTraffic` is the traffic of a scenario's ``[lead]`` table: the lead vehicle at
``t = 0`` and any vehicles that cut in later, each a :class:`LeadVehicle` whose speed follows
its own acceleration over time (steps, plus an optional sinusoidal oscillation), held within
``[0, max_speed]``. The ego's closed loop asks a :class:`LeadTracker` (one per run) at every
sample for the true gap to the nearest vehicle ahead (:meth:`LeadTracker.truth`) and for what
the radar reports of it (:meth:`LeadTracker.measure`: range, delay and noise applied).

Kinematics: each vehicle's speed is integrated on a grid of :data:`LEAD_DT` from the time it
appears, ``v_{i+1} = clip(v_i + a(t_i) dt, 0, v_max)`` and its distance with the trapezoid rule
(exact for piecewise-constant acceleration); between grid points both are interpolated
linearly. Gaps are bumper to bumper: the lead's rear to the ego's front. A vehicle's position
is anchored when it first appears: the initial lead at the ego's start plus its initial gap, a
cut-in at the ego's position at the first sample at or after its time plus its gap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LEAD_DT = 0.01
"""Step of the lead vehicles' speed integration [s] (the plant's step)."""
MAX_LEAD_DURATION = 3600.0
"""Longest run with a lead [s] (each vehicle's trajectory is held on the :data:`LEAD_DT` grid)."""


@dataclass(frozen=True)
class LeadMeasurement:
    """What the ego's radar reports of the nearest vehicle ahead.

    Attributes
    ----------
    gap : float
        Bumper-to-bumper distance [m].
    speed : float
        The lead's speed [m/s].
    accel : float
        The lead's acceleration [m/s²] (the backward difference of its speed over one sample).
    """

    gap: float
    speed: float
    accel: float


@dataclass(frozen=True)
class Radar:
    """The ego's range sensor: what it sees of the vehicle ahead, when and how precisely."""

    range: float = 200.0
    """Largest gap reported [m]; a vehicle farther ahead is not seen."""
    gap_noise: float = 0.0
    """Standard deviation of the gap's Gaussian noise [m]."""
    speed_noise: float = 0.0
    """Standard deviation of the lead speed's Gaussian noise [m/s]."""
    delay: float = 0.0
    """Age of a report [s], rounded to whole samples."""
    seed: int = 0
    """Seed of the noise (a run's noise is the same on every rerun)."""


@dataclass(frozen=True)
class LeadVehicle:
    """One vehicle ahead in the ego's lane.

    Attributes
    ----------
    appear : float
        Time it is in the lane from [s] (0: the initial lead; later: a cut-in).
    gap0 : float
        Gap to the ego when it appears [m].
    speed0 : float
        Its speed when it appears [m/s].
    accel_steps : tuple of (float, float)
        ``(time s, acceleration m/s²)``: each acceleration holds from its time on (0 before the first).
    oscillation : tuple of float or None
        ``(amplitude m/s², period s, start s)``: a sinusoidal acceleration added from ``start`` on.
    leave : float
        Time it leaves the lane (a cut-out) [s]; ``inf``: never.
    max_speed : float
        Highest speed it reaches [m/s].
    """

    appear: float
    gap0: float
    speed0: float
    accel_steps: tuple[tuple[float, float], ...] = ()
    oscillation: tuple[float, float, float] | None = None
    leave: float = math.inf
    max_speed: float = 300.0 / 3.6

    def acceleration(self, t: np.ndarray) -> np.ndarray:
        """The acceleration it asks for at times ``t`` (before the speed is held in its range) [m/s²]."""
        t = np.asarray(t, dtype=float)
        a = np.zeros_like(t)
        for start, value in self.accel_steps:
            a = np.where(t >= start, value, a)
        if self.oscillation is not None:
            amplitude, period, start = self.oscillation
            a = a + np.where(t >= start, amplitude * np.sin(2.0 * math.pi * (t - start) / period), 0.0)
        return a

    def kinematics(self, end: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t, v, d)`` on the :data:`LEAD_DT` grid from :attr:`appear` to ``end``: speed and distance travelled."""
        steps = max(1, math.ceil((end - self.appear) / LEAD_DT - 1e-9))
        t = self.appear + LEAD_DT * np.arange(steps + 1)
        a = self.acceleration(t[:-1])
        v = np.empty(steps + 1)
        v[0] = min(max(self.speed0, 0.0), self.max_speed)
        for i in range(steps):
            v[i + 1] = min(max(v[i] + a[i] * LEAD_DT, 0.0), self.max_speed)
        d = np.concatenate([[0.0], np.cumsum(0.5 * (v[:-1] + v[1:]) * LEAD_DT)])
        return t, v, d


@dataclass(frozen=True)
class LeadTraffic:
    """The vehicles ahead of a scenario and the ego's radar (a scenario's ``[lead]`` table)."""

    vehicles: tuple[LeadVehicle, ...]
    radar: Radar = Radar()

    def tracker(self, duration: float, sample_time: float) -> LeadTracker:
        """A fresh :class:`LeadTracker` for one run of ``duration`` at ``sample_time``."""
        return LeadTracker(self, duration, sample_time)


@dataclass(frozen=True)
class LeadTruth:
    """The true state of the nearest vehicle ahead at a sample."""

    gap: float
    """[m]"""
    speed: float
    """[m/s]"""
    accel: float
    """Backward difference of its speed over one sample [m/s²]."""
    vehicle: int
    """Index of the vehicle in :attr:`LeadTraffic.vehicles`."""


class LeadTracker:
    """Where the vehicles ahead are during one run, and what the radar reports (see the module docstring).

    Call :meth:`truth` (or :meth:`measure`, which calls it) once per sample, in order of time.

    Parameters
    ----------
    traffic : LeadTraffic
    duration : float
        Length of the run [s].
    sample_time : float
        The ego controller's sample time [s].
    """

    def __init__(self, traffic: LeadTraffic, duration: float, sample_time: float):
        self.traffic, self.sample_time = traffic, sample_time
        end = duration + sample_time
        self._paths = [vehicle.kinematics(end) for vehicle in traffic.vehicles]
        self._delay = round(traffic.radar.delay / sample_time)
        self.reset()

    def reset(self) -> None:
        """Forget the anchors, the history and the noise state (a new run)."""
        self._anchor: list[float | None] = [None] * len(self.traffic.vehicles)
        self._history: list[LeadTruth | None] = []
        self._rng = np.random.default_rng(self.traffic.radar.seed)

    def _state(self, index: int, t: float) -> tuple[float, float, float]:
        """Distance travelled since it appeared, speed and speed one sample earlier of vehicle ``index`` at ``t``."""
        times, v, d = self._paths[index]
        earlier = max(t - self.sample_time, times[0])
        return float(np.interp(t, times, d)), float(np.interp(t, times, v)), float(np.interp(earlier, times, v))

    def truth(self, t: float, ego_position: float) -> LeadTruth | None:
        """The nearest vehicle ahead at time ``t`` with the ego's front at ``ego_position`` (None: the lane is free)."""
        nearest = None
        for index, vehicle in enumerate(self.traffic.vehicles):
            if t < vehicle.appear - 1e-9 or t >= vehicle.leave - 1e-9:
                continue
            travelled, speed, before = self._state(index, t)
            if self._anchor[index] is None:
                self._anchor[index] = ego_position + vehicle.gap0 - travelled
            gap = self._anchor[index] + travelled - ego_position
            if nearest is None or gap < nearest.gap:
                nearest = LeadTruth(gap, speed, (speed - before) / self.sample_time, index)
        self._history.append(nearest)
        return nearest

    def measure(self, t: float, ego_position: float) -> tuple[LeadTruth | None, LeadMeasurement | None]:
        """The truth now (as :meth:`truth`) and the radar's report: the truth :attr:`Radar.delay` ago, noisy,
        in range."""
        now = self.truth(t, ego_position)
        radar = self.traffic.radar
        index = len(self._history) - 1 - self._delay
        seen = self._history[index] if index >= 0 else None
        gap_noise, speed_noise = self._rng.standard_normal(2)
        if seen is None or seen.gap > radar.range:
            return now, None
        gap = seen.gap + radar.gap_noise * gap_noise
        speed = max(seen.speed + radar.speed_noise * speed_noise, 0.0)
        return now, LeadMeasurement(gap, speed, seen.accel)
