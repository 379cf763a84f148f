"""Platoons and string stability: the measured amplitude, the python-control gains against independent
simulations, SUMO's ACC platoon in Python against a running SUMO, and the platoon simulation's gaps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.vehicle_file import load_vehicle
from speedmpc.mpc.controllers.acc.gap_feedback import GapFeedbackACC, GapFeedbackSettings
from speedmpc.mpc.controllers.lpf.laws import SumoCC
from speedmpc.mpc.simulation.platoon import (
    amplification,
    oscillation_amplitude,
    oscillation_amplitudes,
    run_platoon,
    sumo_acc_platoon,
)
from speedmpc.mpc.simulation.string_stability import gap_feedback_gamma, omegas_of, sumo_acc_gamma
from speedmpc.scenarios.case import ComfortLimits
from speedmpc.scenarios.lead import LeadVehicle

SUMO = SumoCC(dt=0.1, lane_speed_limit=36.0)


def _leader_speed(period=12.0, amplitude=0.5):
    return lambda t: 20.0 + amplitude * period / (2 * math.pi) * (1 - math.cos(2 * math.pi * t / period))


def test_oscillation_amplitude_ignores_other_frequencies():
    t = np.arange(0.0, 120.0, 0.1)
    v = 20.0 + 0.7 * np.sin(2 * np.pi * t / 12.0 + 0.3) + 0.4 * np.sin(2 * np.pi * t / 5.0)
    # 5 s is no whole fraction of the 84 s window's 12 s periods: its leak stays below 1 %
    assert oscillation_amplitude(t, v, 12.0, 30.0) == pytest.approx(0.7, rel=1e-2)
    assert oscillation_amplitude(t, v - 0.4 * np.sin(2 * np.pi * t / 5.0), 12.0, 30.0) == pytest.approx(0.7, abs=1e-9)


def test_sumo_acc_gamma_equals_the_python_platoon():
    # Γ from python-control against the amplitude ratio of the simulated SUMO law, first follower
    for headway in (1.0, 1.5):
        t, speeds = sumo_acc_platoon(SUMO, headway, _leader_speed(), 1, 150.0, 20.0, 30.0, 4.8, 2.5)
        ratio = oscillation_amplitude(t, speeds[1], 12.0, 60.0) / oscillation_amplitude(t, speeds[0], 12.0, 60.0)
        assert float(sumo_acc_gamma(SUMO, headway, omegas_of([12.0]))[0]) == pytest.approx(ratio, rel=1e-3)


def test_gap_feedback_gamma_against_a_fine_time_simulation():
    settings, lag, period = GapFeedbackSettings(time_gap=1.0), 0.6, 12.0
    dt, ts = 1e-3, settings.sample_time
    t = np.arange(0.0, 200.0, dt)
    v_pred = 20.0 + np.sin(2 * np.pi * t / period)
    gap, v, a, u = 5.0 + settings.time_gap * 20.0, 20.0, 0.0, 0.0
    hold = round(ts / dt)
    speeds = np.empty_like(t)
    for k in range(t.size):
        if k % hold == 0:  # the law sampled and held
            u = settings.k_gap * (gap - settings.standstill_gap - settings.time_gap * v) + settings.k_speed * (
                v_pred[k] - v)
        speeds[k] = v
        gap += dt * (v_pred[k] - v)
        v += dt * a
        a += dt * (u - a) / lag
    ratio = oscillation_amplitude(t, speeds, period, 100.0) / oscillation_amplitude(t, v_pred, period, 100.0)
    assert float(gap_feedback_gamma(settings, lag, omegas_of([period]))[0]) == pytest.approx(ratio, rel=1e-3)


def test_sumo_acc_platoon_equals_a_running_sumo():
    pytest.importorskip("libsumo", reason="SUMO is not installed: pip install -e '.[sumo]'")
    from speedmpc.mpc.sumo.native import run_sumo_acc_platoon

    for headway in (1.0, 1.5):
        sumo = run_sumo_acc_platoon(SUMO, headway, _leader_speed(), 8, 80.0, 20.0, 30.0, 4.8, 2.5)
        _, python = sumo_acc_platoon(SUMO, headway, _leader_speed(), 8, 80.0, 20.0, 30.0, 4.8, 2.5)
        assert np.max(np.abs(python - sumo.speeds)) <= 1e-9


def test_platoon_gaps_and_the_time_gap_ACC_string_stability():
    model = build_vehicle(load_vehicle("car"))
    comfort = ComfortLimits(1.8, 3.3, 2.0)
    leader = LeadVehicle(0.0, 0.0, 20.0, oscillation=(0.5, 12.0, 10.0))
    results = {}
    for time_gap in (1.0, 2.0):
        controllers = [GapFeedbackACC(model, GapFeedbackSettings(time_gap=time_gap, comfort=comfort)) for _ in range(4)]
        run = run_platoon(model, controllers, leader, 25.0, 70.0, lambda v, t=time_gap: 5.0 + t * v, comfort)
        results[time_gap] = amplification(oscillation_amplitudes(run, 12.0, 34.0))
        # each follower's gap is the vehicle ahead's front less its length less the follower's front
        for ahead, behind in zip(run.followers[:-1], run.followers[1:]):
            np.testing.assert_allclose(behind.series["gap"], ahead.series["s"] - 4.8 - behind.series["s"], atol=1e-9)
        assert all(np.min(r.series["gap"]) > 20.0 for r in run.followers)
    # the linearised law is string-unstable at 1 s and stable at 2 s: so is the platoon on the plant
    assert results[1.0] > 1.05 and results[2.0] < 1.0


def test_the_platoon_co_simulated_in_sumo_is_speedmpc_s_platoon():
    pytest.importorskip("libsumo", reason="SUMO is not installed: pip install -e '.[sumo]'")
    from speedmpc.mpc.sumo.platoon import run_platoon_in_sumo

    model = build_vehicle(load_vehicle("car"))
    comfort = ComfortLimits(1.8, 3.3, 2.0)
    leader = LeadVehicle(0.0, 0.0, 20.0, oscillation=(0.5, 12.0, 10.0))

    def followers():
        return [GapFeedbackACC(model, GapFeedbackSettings(time_gap=1.0, comfort=comfort)) for _ in range(3)]

    own = run_platoon(model, followers(), leader, 25.0, 60.0, lambda v: 5.0 + v, comfort)
    sumo = run_platoon_in_sumo(model, followers(), leader, 25.0, 60.0, lambda v: 5.0 + v, comfort)
    np.testing.assert_array_equal(sumo.leader_speed, own.leader_speed)  # SUMO drives the leader's profile
    # the followers differ only by the leader's position (SUMO's Euler update against the trapezoid): centimetres
    for a, b in zip(own.followers, sumo.followers):
        assert np.nanmax(np.abs(a.series["gap"] - b.series["gap"])) < 0.1
        assert np.max(np.abs(a.series["v"] - b.series["v"])) < 0.05
    np.testing.assert_allclose(oscillation_amplitudes(sumo, 12.0, 30.0), oscillation_amplitudes(own, 12.0, 30.0),
                               rtol=0.01)
