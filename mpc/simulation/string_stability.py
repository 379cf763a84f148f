"""String-stability gain ``|Γ(jω)|``: how a follower's speed answers its predecessor's at each frequency.

``Γ = V / V_pred``. A platoon is string-stable where ``|Γ(jω)| ≤ 1`` at every frequency.

* :func:`sumo_acc_gamma`: SUMO's ACC (:func:`speedmpc.mpc.controllers.lpf.laws.sumo_acc_step` while
  following, no limit active) is linear, so ``Γ(z)`` follows exactly from its law, its
  first-order-lag engine and SUMO's Euler update, built with python-control.
* :func:`gap_feedback_gamma`: the constant-time-gap ACC on a vehicle linearised as a first-order
  lag from the requested to the achieved acceleration (the engine's torque time constant), the
  sample and hold as a delay of half a sample (python-control).
* :func:`measured_gamma`: any controller on the full plant, by sinusoidal excitation: one
  follower behind a leader whose acceleration oscillates at each period, ``|Γ|`` the ratio of the
  speeds' components at that frequency after the start has settled.
"""

from __future__ import annotations

import math

import control
import numpy as np

from speedmpc.models.dynamics import VehicleModel
from speedmpc.mpc.controllers.acc.gap_feedback import GapFeedbackSettings
from speedmpc.mpc.controllers.lpf.laws import SumoCC
from speedmpc.mpc.simulation.platoon import oscillation_amplitude, run_platoon
from speedmpc.scenarios.case import ComfortLimits
from speedmpc.scenarios.lead import LeadVehicle

EXCITATION = 1.0
"""Amplitude of the leader's speed oscillation [m/s] in :func:`measured_gamma` (its acceleration's is
``2π EXCITATION / period``), small enough to keep every speed below the set speed."""


def _gain(system: control.TransferFunction, omegas) -> np.ndarray:
    """``|G|`` at ``omegas`` [rad/s] (for a discrete-time system at ``e^{jω dt}``)."""
    return control.frequency_response(system, np.asarray(omegas, dtype=float)).magnitude.ravel()


def sumo_acc_gamma(settings: SumoCC, headway: float, omegas, lam: float = 0.1) -> np.ndarray:
    """``|Γ|`` of SUMO's ACC at ``omegas`` [rad/s] (see the module docstring)."""
    dt, alpha = settings.dt, settings.alpha
    z = control.tf([1, 0], [1], dt)
    travel = dt * z / (z - 1)  # the gap: x_{k+1} = x_k + dt v_{k+1} for both vehicles
    engine = dt * alpha * z / (z - (1 - alpha))  # (z - 1) V = dt A, A the lagged controller acceleration
    # u = -(v - v_p + λ (-gap + h v + 2)) / h with gap = travel (v_p - v); the 2 m is no small signal
    gain = engine / headway
    gamma = gain * (1 + lam * travel) / ((z - 1) + gain * (1 + lam * travel + lam * headway))
    return _gain(control.minreal(gamma, verbose=False), omegas)


def gap_feedback_gamma(settings: GapFeedbackSettings, lag: float, omegas) -> np.ndarray:
    """``|Γ|`` of the constant-time-gap ACC on a first-order-lag vehicle (time constant ``lag`` [s]) at ``omegas``.

    The law's sample and hold is the delay ``Ts / 2`` (a third-order Padé approximation), so that
    the continuous predecessor speed enters the gap as it does on the road.
    """
    s = settings
    delay = control.tf(*control.pade(s.sample_time / 2.0, 3))
    p = control.tf([1, 0], [1])
    loop = delay / (lag * p + 1)  # from the requested to the achieved acceleration
    # a = loop (k_gap (gap - T v) + k_speed (v_pred - v)), gap = (v_pred - v) / p, v = a / p
    gamma = loop * (s.k_gap / p + s.k_speed) / (p + loop * (s.k_gap / p + s.k_gap * s.time_gap + s.k_speed))
    return _gain(gamma, omegas)


def measured_gamma(model: VehicleModel, make_controller, periods, set_speed: float, speed: float,
                   desired_gap, comfort: ComfortLimits, settle_periods: float = 4.0,
                   periods_measured: int = 4) -> np.ndarray:
    """``|Γ|`` measured at each of ``periods`` [s] by one follower (``make_controller()``) on the plant.

    The leader cruises at ``speed`` with its speed oscillating by :data:`EXCITATION` from 10 s on;
    the follower's and the leader's speed components at that frequency are compared over
    ``periods_measured`` periods after ``settle_periods`` periods.
    """
    gains = []
    for period in periods:
        leader = LeadVehicle(0.0, 0.0, speed, oscillation=(2.0 * math.pi * EXCITATION / period, period, 10.0))
        settle = 10.0 + settle_periods * period
        run = run_platoon(model, [make_controller()], leader, set_speed, settle + periods_measured * period,
                          desired_gap, comfort)
        follower = run.followers[0].series["v"]
        gains.append(oscillation_amplitude(run.t, follower, period, settle)
                     / oscillation_amplitude(run.t, run.leader_speed, period, settle))
    return np.array(gains)


def omegas_of(periods) -> np.ndarray:
    """Angular frequencies [rad/s] of periods [s]."""
    return 2.0 * math.pi / np.asarray(periods, dtype=float)
