"""A platoon: followers in one lane behind an oscillating leader, each with its own controller and plant.

:func:`run_platoon` steps one :class:`~speedmpc.mpc.simulation.closed_loop.ClosedLoop` per follower
in lockstep: at every sample each follower's radar (:class:`PredecessorRadar`) sees the vehicle
directly ahead as it is at that sample (the first follower sees the leader, a
:class:`~speedmpc.scenarios.lead.LeadVehicle`), then every plant advances over the sample. The
followers start settled at the leader's speed, each at its controller's desired gap.

String stability is measured as the growth of the leader's speed oscillation along the platoon
(:func:`oscillation_amplitudes`, :func:`amplification`): a platoon is string-stable if no
follower's oscillation is larger than the one of the vehicle ahead of it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from speedmpc.models.dynamics import VehicleModel
from speedmpc.models.simulate import Profile
from speedmpc.mpc.controllers.base import Controller
from speedmpc.mpc.controllers.lpf.laws import SUMO_ACC_SPACING, SumoACC, SumoCC, sumo_acc_step
from speedmpc.mpc.simulation.closed_loop import ClosedLoop, RunResult
from speedmpc.scenarios.case import ComfortLimits, DrivingCase
from speedmpc.scenarios.lead import LeadMeasurement, LeadTraffic, LeadTruth, LeadVehicle

VEHICLE_LENGTH = 4.8
"""Length [m] of a follower (assumed: a mid-size car; the gaps are bumper to bumper)."""


class PredecessorRadar:
    """The radar of a follower that sees the follower ahead (a :class:`ClosedLoop`): its gap, speed and acceleration.

    It answers :meth:`measure` as :class:`~speedmpc.scenarios.lead.LeadTracker` does, without delay or noise.
    """

    def __init__(self, ahead: ClosedLoop, length: float, sample_time: float):
        self.ahead, self.length, self.sample_time = ahead, length, sample_time
        self._speed_before: float | None = None

    def measure(self, t: float, ego_position: float) -> tuple[LeadTruth, LeadMeasurement]:
        """The vehicle ahead now, as truth and as the report (the same: no delay, no noise)."""
        position, speed = float(self.ahead.x[0]), float(self.ahead.x[1])
        before = speed if self._speed_before is None else self._speed_before
        self._speed_before = speed
        truth = LeadTruth(position - self.length - ego_position, speed, (speed - before) / self.sample_time, -1)
        return truth, LeadMeasurement(truth.gap, truth.speed, truth.accel)


@dataclass
class PlatoonRun:
    """What :func:`run_platoon` returns: the leader's speed and each follower's run, in platoon order."""

    t: np.ndarray
    leader_speed: np.ndarray
    followers: list[RunResult]


def run_platoon(model: VehicleModel, controllers: list[Controller], leader: LeadVehicle, set_speed: float,
                duration: float, desired_gap, comfort: ComfortLimits | None = None,
                length: float = VEHICLE_LENGTH) -> PlatoonRun:
    """Run the followers ``controllers`` (one per vehicle, in order) behind ``leader`` for ``duration``.

    Parameters
    ----------
    model : VehicleModel
        Every follower's vehicle.
    controllers : list of Controller
        The followers' controllers, the first right behind the leader.
    leader : LeadVehicle
        The platoon's leader; its ``gap0`` is the first follower's initial gap.
    set_speed : float
        Every follower's set speed [m/s].
    duration : float
        [s]
    desired_gap : callable
        ``desired_gap(speed)`` [m]: the initial gaps, at the leader's initial speed.
    comfort : ComfortLimits, optional
        The runs' comfort limits (default: the car's).
    length : float
        Each vehicle's length [m] (the leader's too).
    """
    comfort = comfort or ComfortLimits.car()
    gap = float(desired_gap(leader.speed0))
    n = len(controllers)
    loops = []
    for i, controller in enumerate(controllers):
        first = i == 0  # sees the leader, through the case's lead; the others see the follower ahead
        case = DrivingCase(duration, Profile.constant(set_speed), speed0=leader.speed0, comfort=comfort,
                           position0=(n - 1 - i) * (gap + length),
                           lead=LeadTraffic((dataclasses.replace(leader, gap0=gap),)) if first else None)
        radar = None if first else PredecessorRadar(loops[-1], length, controller.sample_time)
        loops.append(ClosedLoop(model, controller, case, radar=radar))
    while not loops[0].done:
        for loop in loops:
            loop.sample()
        if loops[0].done:
            break
        for loop in loops:
            loop.advance()
    results = [loop.result() for loop in loops]
    first = results[0].series
    return PlatoonRun(first["t"], first["lead_speed"], results)


def oscillation_amplitude(t, speed, period: float, settle: float) -> float:
    """Amplitude [m/s] of the speed's component at the leader's ``period``, over whole periods after ``settle``.

    The Fourier coefficient at that frequency (the speed's projection on its sine and cosine),
    so that ripples at other frequencies (gear shifts, the start) do not count.
    """
    t, speed = np.asarray(t, dtype=float), np.asarray(speed, dtype=float)
    periods = np.floor((t[-1] - settle) / period + 1e-9)
    if periods < 1:
        raise ValueError(f"oscillation_amplitude: fewer than one period of {period:g} s after {settle:g} s")
    window = (t >= t[-1] - periods * period - 1e-9)
    tw, vw = t[window][:-1], speed[window][:-1]  # a whole number of periods, the end left out
    phase = 2.0 * np.pi * tw / period
    return float(2.0 * abs(np.mean((vw - np.mean(vw)) * np.exp(-1j * phase))))


def oscillation_amplitudes(run: PlatoonRun, period: float, settle: float) -> np.ndarray:
    """:func:`oscillation_amplitude` of the leader, then of each follower."""
    speeds = [run.leader_speed] + [r.series["v"] for r in run.followers]
    return np.array([oscillation_amplitude(run.t, v, period, settle) for v in speeds])


def amplification(amplitudes: np.ndarray) -> float:
    """The largest ratio of a vehicle's oscillation to the one of the vehicle ahead (<= 1: string-stable)."""
    amplitudes = np.asarray(amplitudes, dtype=float)
    return float(np.max(amplitudes[1:] / amplitudes[:-1]))


def sumo_acc_platoon(settings: SumoCC, headway: float, leader_speed, followers: int, duration: float,
                     speed0: float, desired: float, length: float, min_gap: float) -> tuple[np.ndarray, np.ndarray]:
    """SUMO's ACC platoon in Python (:func:`speedmpc.mpc.controllers.lpf.laws.sumo_acc_step`), as SUMO steps it.

    The leader's speed after step ``k`` is ``leader_speed(k dt)``; every vehicle plans from the states
    at the start of the step and moves by ``x += v_next dt``. The start and arguments are those of
    :func:`speedmpc.mpc.sumo.native.run_sumo_acc_platoon`. Returns ``(t, speeds)``, the speeds
    ``(followers + 1, n + 1)`` with the leader in row 0.
    """
    dt = settings.dt
    n = int(np.ceil(duration / dt - 1e-9))
    acc = SumoACC(headway, min_gap=min_gap)
    spacing = min_gap + SUMO_ACC_SPACING + headway * speed0 + length
    x = np.array([(followers - i) * spacing + length for i in range(followers + 1)])
    v, a = np.full(followers + 1, speed0), np.zeros(followers + 1)
    lane_max = np.full(followers + 1, settings.lane_speed_limit)
    speeds = np.zeros((followers + 1, n + 1))
    speeds[:, 0] = v
    for k in range(n):
        gaps = x[:-1] - length - x[1:] - min_gap
        new_v = v.copy()
        new_v[0] = leader_speed(k * dt)
        for i in range(1, followers + 1):
            new_v[i], a[i] = sumo_acc_step(settings, acc, v[i], a[i], desired, lane_max[i], gaps[i - 1], v[i - 1])
        lane_max[1:] = desired
        v = new_v
        x = x + v * dt
        speeds[:, k + 1] = v
    return np.arange(n + 1) * dt, speeds
