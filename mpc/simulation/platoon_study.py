"""The platoon part of ``speedmpc acc``: string stability of the ACC controllers, in speedmpc and in SUMO.

Eight cars follow a leader at 72 km/h whose acceleration oscillates by 0.5 m/s² with a period of
:data:`PERIOD` (the set speed 90 km/h), for each time gap of :data:`TIME_GAPS`:

* in speedmpc's own simulation (:func:`speedmpc.mpc.simulation.platoon.run_platoon`), every
  follower with its own plant and its own MPC following the lead, or its own constant-time-gap
  ACC; ``max_gamma`` is :func:`~speedmpc.mpc.simulation.string_stability.measured_gamma` over
  :data:`GAMMA_PERIODS`, and for the constant-time-gap ACC also on the linearised vehicle
  (``max_gamma_linearised``, python-control);
* the same two platoons co-simulated in a running SUMO (:func:`speedmpc.mpc.sumo.platoon.run_platoon_in_sumo`:
  each follower's plant imposed on its SUMO vehicle, its radar reading SUMO, SUMO driving the leader),
  with the ``max_gamma`` of the controller measured in speedmpc;
* SUMO's ACC in a running SUMO (:func:`speedmpc.mpc.sumo.native.run_sumo_acc_platoon`) and the
  same platoon in Python (:func:`~speedmpc.mpc.simulation.platoon.sumo_acc_platoon`), whose
  speeds must be SUMO's; ``max_gamma`` from its exact linear law (python-control) over
  :data:`GAMMA_OMEGAS`.

``amplification`` is the largest ratio of a vehicle's speed oscillation (its component at the
leader's frequency, after :data:`SETTLE`) to the one of the vehicle ahead.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from speedmpc.models.constants import KMH
from speedmpc.models.dynamics import VehicleModel
from speedmpc.mpc.controllers.acc.gap_feedback import STANDSTILL_GAP, GapFeedbackACC, GapFeedbackSettings
from speedmpc.mpc.controllers.lpf.laws import SumoCC
from speedmpc.mpc.controllers.nmpc.controller import MPCController, MPCSettings
from speedmpc.mpc.controllers.pi.tuning import tune_pi
from speedmpc.mpc.simulation.platoon import (
    VEHICLE_LENGTH,
    amplification,
    oscillation_amplitude,
    oscillation_amplitudes,
    run_platoon,
    sumo_acc_platoon,
)
from speedmpc.mpc.simulation.string_stability import gap_feedback_gamma, measured_gamma, sumo_acc_gamma
from speedmpc.scenarios.case import ComfortLimits
from speedmpc.scenarios.lead import LeadVehicle

FOLLOWERS = 8
SPEED = 72.0 * KMH
"""The leader's mean speed [m/s]."""
SET_SPEED = 90.0 * KMH
PERIOD = 12.0
"""Period of the leader's oscillation [s]."""
START = 10.0
"""When the leader's oscillation starts [s]."""
SETTLE = 70.0
"""From when the oscillations are measured [s]."""
DURATION = 130.0
TIME_GAPS = (1.0, 1.5, 2.0)
COMFORT = ComfortLimits(1.8, 3.3, 2.0)
"""The maneuvers' comfort limits, inside the ISO 15622 envelope."""
GAMMA_PERIODS = (2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0, 16.0, 24.0, 32.0, 48.0, 64.0)
"""Periods [s] at which :func:`~speedmpc.mpc.simulation.string_stability.measured_gamma` excites the follower."""
GAMMA_OMEGAS = np.logspace(-2.0, 1.2, 400)
"""Frequencies [rad/s] of the python-control gains."""
SUMO_MIN_GAP = 2.5
"""SUMO's passenger ``minGap`` [m]."""


def leader() -> LeadVehicle:
    """The platoon's leader."""
    return LeadVehicle(0.0, 0.0, SPEED, oscillation=(0.5, PERIOD, START))


def _controllers(model: VehicleModel, kind: str, time_gap: float) -> Callable[[], object]:
    if kind == "acc":
        return lambda: GapFeedbackACC(model, GapFeedbackSettings(time_gap=time_gap, comfort=COMFORT))
    fallback = tune_pi(model, SPEED, 0.5, 60.0, 0.2, comfort=COMFORT).settings
    settings = MPCSettings(follow_lead=True, time_gap=time_gap, comfort=COMFORT)
    return lambda: MPCController(model, settings, fallback)


def speedmpc_rows(model: VehicleModel, progress=print, in_sumo: bool = True) -> list[dict]:
    """The platoon rows of the MPC following the lead and the constant-time-gap ACC: speedmpc's own simulation,
    and with ``in_sumo`` the same platoon co-simulated in SUMO (which raises
    :class:`~speedmpc.mpc.errors.SumoNotAvailableError` without SUMO)."""
    rows = []
    for time_gap in TIME_GAPS:
        for kind in ("mpc", "acc"):
            make = _controllers(model, kind, time_gap)
            def desired(v, time_gap=time_gap):  # both controllers' default standstill gap
                return STANDSTILL_GAP + time_gap * v
            run = run_platoon(model, [make() for _ in range(FOLLOWERS)], leader(), SET_SPEED, DURATION, desired,
                              COMFORT)
            amplitudes = oscillation_amplitudes(run, PERIOD, SETTLE)
            gains = measured_gamma(model, make, GAMMA_PERIODS, SET_SPEED, SPEED, desired, COMFORT)
            row = {"simulation": "speedmpc", "controller": kind, "time_gap_s": time_gap,
                   "amplification": amplification(amplitudes), "max_gamma": float(np.max(gains)),
                   "amplitudes_mps": amplitudes.tolist(), "gamma_periods_s": list(GAMMA_PERIODS),
                   "gamma": gains.tolist(), "gamma_source": "measured on the plant",
                   "fallbacks": int(sum(r.metrics["fallbacks"] for r in run.followers)),
                   "collisions": int(sum(np.any(r.series["gap"] <= 0) for r in run.followers))}
            if kind == "acc":
                lag = model.params.engine.torque_time_constant
                settings = GapFeedbackSettings(time_gap=time_gap, comfort=COMFORT)
                row["max_gamma_linearised"] = float(np.max(gap_feedback_gamma(settings, lag, GAMMA_OMEGAS)))
            progress(f"platoon {kind} T = {time_gap:g} s: amplification {row['amplification']:.3f}, "
                     f"max |Γ| {row['max_gamma']:.3f}")
            rows.append(row)
            if in_sumo:
                rows.append(_in_sumo(model, make, time_gap, desired, row, kind, progress))
    return rows


def _in_sumo(model, make, time_gap, desired, own: dict, kind: str, progress) -> dict:
    """The platoon of ``own`` co-simulated in SUMO."""
    from speedmpc.mpc.sumo.platoon import run_platoon_in_sumo  # the sumo extra

    run = run_platoon_in_sumo(model, [make() for _ in range(FOLLOWERS)], leader(), SET_SPEED, DURATION, desired,
                              COMFORT)
    amplitudes = oscillation_amplitudes(run, PERIOD, SETTLE)
    row = {"simulation": "sumo", "controller": kind, "time_gap_s": time_gap,
           "amplification": amplification(amplitudes), "max_gamma": own["max_gamma"],
           "amplitudes_mps": amplitudes.tolist(), "gamma_source": "measured on the plant (speedmpc)",
           "fallbacks": int(sum(r.metrics["fallbacks"] for r in run.followers)),
           "collisions": int(sum(np.any(r.series["gap"] <= 0) for r in run.followers))}
    progress(f"platoon {kind} in SUMO T = {time_gap:g} s: amplification {row['amplification']:.3f}")
    return row


def _leader_speed(step: float) -> Callable[[float], float]:
    t, v, _ = leader().kinematics(DURATION + 1.0)
    return lambda time: float(np.interp(time + step, t, v))


def sumo_rows(progress=print) -> list[dict]:
    """The platoon rows of SUMO's ACC: in a running SUMO, and in Python (raises
    :class:`~speedmpc.mpc.errors.SumoNotAvailableError` without SUMO)."""
    from speedmpc.mpc.sumo.native import run_sumo_acc_platoon  # the sumo extra

    settings = SumoCC.passenger().with_changes(dt=0.1, lane_speed_limit=36.0)
    rows = []
    for time_gap in TIME_GAPS:
        # the leader's speed after step k is the profile at the end of that step
        speed = _leader_speed(settings.dt)
        sumo = run_sumo_acc_platoon(settings, time_gap, speed, FOLLOWERS, DURATION, SPEED, SET_SPEED,
                                    VEHICLE_LENGTH, SUMO_MIN_GAP)
        t, python = sumo_acc_platoon(settings, time_gap, speed, FOLLOWERS, DURATION, SPEED, SET_SPEED,
                                     VEHICLE_LENGTH, SUMO_MIN_GAP)
        gamma = float(np.max(sumo_acc_gamma(settings, time_gap, GAMMA_OMEGAS)))
        for simulation, speeds in (("sumo", sumo.speeds), ("speedmpc", python)):
            amplitudes = np.array([oscillation_amplitude(t, v, PERIOD, SETTLE) for v in speeds])
            row = {"simulation": simulation, "controller": "sumo_acc", "time_gap_s": time_gap,
                   "amplification": amplification(amplitudes), "max_gamma": gamma,
                   "amplitudes_mps": amplitudes.tolist(), "gamma_source": "python-control, exact linear law"}
            if simulation == "speedmpc":
                row["max_speed_difference_to_sumo_mps"] = float(np.max(np.abs(python - sumo.speeds)))
            rows.append(row)
        progress(f"platoon sumo_acc T = {time_gap:g} s: amplification {rows[-2]['amplification']:.3f} (SUMO), "
                 f"max |Γ| {gamma:.3f}")
    return rows
