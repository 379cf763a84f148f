"""Closed-loop metrics on synthetic signals whose answers are worked out by hand."""

import math

import numpy as np
import pytest

from speedmpc.mpc.simulation.metrics import METRIC_NAMES, compute_metrics

TS = 0.1
T = np.arange(1001) * TS  # 0 .. 100 s
DENSITY = 745.0


def metrics(**signals):
    """``compute_metrics`` on a quiet 100 s run (cruise at 20 m/s, nothing happening) with overrides."""
    n = len(signals.get("t", T))
    base = {
        "t": T,
        "v": np.full(n, 20.0),
        "v_ref": np.full(n, 20.0),
        "a": np.zeros(n),
        "throttle": np.full(n, 0.3),
        "brake": np.zeros(n),
        "wheel_power": np.zeros(n),
        "fuel_rate": np.zeros(n),
        "solve_time": np.full(n, 1e-3),
        "fallbacks": np.zeros(n, dtype=bool),
    }
    base.update(signals)
    return compute_metrics(**base, comfort_accel=2.6, comfort_decel=4.5, fuel_density=DENSITY)


def step_reference(before, after, at=10.0):
    return np.where(T < at - 1e-9, before, after)


def test_every_metric_is_reported():
    assert set(metrics()) == set(METRIC_NAMES)


def test_rms_and_max_speed_error():
    e = 0.5 * (-1.0) ** np.arange(len(T))  # |e| = 0.5 everywhere ...
    e[500] = -2.0  # ... but one sample
    m = metrics(v=20.0 + e)
    assert m["rms_speed_error_mps"] == pytest.approx(math.sqrt((1000 * 0.25 + 4.0) / 1001), rel=1e-12)
    assert m["max_speed_error_mps"] == pytest.approx(2.0, rel=1e-12)


def test_overshoot_of_a_step_response():
    # step 20 -> 25 m/s at 10 s; speed ramps to 25.8 at 16 s, back to 25 at 20 s
    v = np.interp(T, [0.0, 10.0, 16.0, 20.0], [20.0, 20.0, 25.8, 25.0])
    m = metrics(v=v, v_ref=step_reference(20.0, 25.0))
    assert m["overshoot_mps"] == pytest.approx(0.8, rel=1e-9)


def test_overshoot_of_a_downward_step_is_the_undershoot():
    v = np.interp(T, [0.0, 10.0, 14.0, 18.0], [25.0, 25.0, 19.4, 20.0])
    m = metrics(v=v, v_ref=step_reference(25.0, 20.0))
    assert m["overshoot_mps"] == pytest.approx(0.6, rel=1e-9)


def test_no_overshoot_when_the_speed_never_crosses():
    tau = 4.0
    v = np.where(T < 10.0, 20.0, 25.0 - 5.0 * np.exp(-(T - 10.0) / tau))
    assert metrics(v=v, v_ref=step_reference(20.0, 25.0))["overshoot_mps"] == 0.0


def test_largest_overshoot_over_several_steps():
    # reference 20 | 25 (from 10 s) | 15 (from 50 s): overshoot 0.3 after the first step, 1.2 below after the second
    v_ref = np.select([T < 10.0 - 1e-9, T < 50.0 - 1e-9], [20.0, 25.0], 15.0)
    v = np.interp(T, [0.0, 10.0, 16.0, 20.0, 50.0, 56.0, 60.0], [20.0, 20.0, 25.3, 25.0, 25.0, 13.8, 15.0])
    assert metrics(v=v, v_ref=v_ref)["overshoot_mps"] == pytest.approx(1.2, rel=1e-9)


def test_overshoot_counts_after_a_dip_when_starting_on_the_reference():
    # cruise at the reference, slowed by a hill to 18 m/s, then overshoots to 21.5 m/s on recovery
    v = np.interp(T, [0.0, 30.0, 50.0, 60.0, 80.0], [20.0, 18.0, 20.0, 21.5, 20.0])
    assert metrics(v=v)["overshoot_mps"] == pytest.approx(1.5, rel=1e-9)


def test_settling_time_of_an_exponential():
    tau = 4.0
    v = np.where(T < 10.0, 20.0, 25.0 - 5.0 * np.exp(-(T - 10.0) / tau))
    # band max(2 % of 25, 0.2) = 0.5 m/s is entered for good at 10 + tau ln(10) = 19.21 s: the first
    # sample inside is 19.3 s, 9.3 s after the step
    expected = math.ceil(tau * math.log(10.0) / TS) * TS
    assert expected == pytest.approx(9.3)
    assert metrics(v=v, v_ref=step_reference(20.0, 25.0))["settling_time_s"] == pytest.approx(expected, abs=1e-9)


def test_settling_time_uses_the_absolute_band_at_low_speed():
    # reference 5 m/s: band is 0.2 m/s (2 % would be 0.1); error 1 e^{-t/2} enters it at 2 ln 5 = 3.22 s
    v_ref = np.full(len(T), 5.0)
    v = 5.0 - np.exp(-T / 2.0)
    expected = math.ceil(2.0 * math.log(5.0) / TS) * TS
    assert metrics(v=v, v_ref=v_ref)["settling_time_s"] == pytest.approx(expected, abs=1e-9)


def test_settling_time_is_nan_when_a_stretch_never_settles():
    v = np.where(T > 90.0, 21.0, 20.0)  # drifts out of the 0.4 m/s band at 90 s and stays out
    assert math.isnan(metrics(v=v)["settling_time_s"])


def test_short_stretches_do_not_count_for_settling():
    # a 3 s stretch at 25 m/s that the speed never reaches, then back to 20 m/s
    v_ref = np.where((T >= 10.0 - 1e-9) & (T < 13.0 - 1e-9), 25.0, 20.0)
    assert metrics(v_ref=v_ref)["settling_time_s"] == 0.0


def test_acceleration_and_jerk_of_a_ramp():
    # acceleration ramps 0 -> 1 m/s² over 20..22 s (jerk 0.5 m/s³ over 20 intervals), then holds
    a = np.clip(0.5 * (T - 20.0), 0.0, 1.0)
    m = metrics(a=a)
    assert m["rms_jerk_mps3"] == pytest.approx(math.sqrt(20 * 0.5**2 / 1000), rel=1e-6)
    assert m["max_accel_mps2"] == pytest.approx(1.0)
    assert m["min_accel_mps2"] == pytest.approx(0.0, abs=1e-12)
    assert m["rms_accel_mps2"] == pytest.approx(math.sqrt(np.sum(a**2) / len(a)), rel=1e-12)


def test_comfort_violations_count_samples_beyond_limit_plus_tolerance():
    a = np.zeros(len(T))
    a[[10, 20, 30, 40, 50, 60]] = [2.64, 2.66, -4.54, -4.56, 3.0, -6.0]  # limits 2.6 / 4.5, tolerance 0.05
    m = metrics(a=a)
    assert m["comfort_violations"] == 4
    assert m["min_accel_mps2"] == -6.0


def test_energy_of_a_constant_wheel_power():
    m = metrics(wheel_power=np.full(len(T), 20e3))  # 20 kW for 100 s = 2 MJ
    assert m["energy_wheel_kwh"] == pytest.approx(2e6 / 3.6e6, rel=1e-12)


def test_negative_wheel_power_is_not_energy():
    assert metrics(wheel_power=np.full(len(T), -30e3))["energy_wheel_kwh"] == 0.0


def test_fuel_per_distance_at_constant_rate_and_speed():
    rate, speed = 2e-3, 25.0  # kg/s, m/s
    m = metrics(v=np.full(len(T), speed), v_ref=np.full(len(T), speed), fuel_rate=np.full(len(T), rate))
    litres_per_metre = rate / DENSITY * 1e3 / speed  # 0.2 kg over 2.5 km
    assert m["fuel_l_per_100km"] == pytest.approx(litres_per_metre * 1e5, rel=1e-12)
    assert m["fuel_l_per_100km"] == pytest.approx(10.7383, rel=1e-5)


def test_fuel_per_distance_at_standstill_is_nan():
    zero = np.zeros(len(T))
    assert math.isnan(metrics(v=zero, v_ref=zero, fuel_rate=np.full(len(T), 1e-4))["fuel_l_per_100km"])


def test_throttle_and_brake_activity_are_total_variation_per_second():
    throttle = 0.2 + 0.3 * (np.floor(T / 10.0 + 1e-9) % 2)  # 0.2 / 0.5 alternating every 10 s ...
    throttle[-1] = throttle[-2]  # ... 9 jumps of 0.3 over 100 s
    brake = np.linspace(0.0, 0.8, len(T))  # monotonic: total variation 0.8
    m = metrics(throttle=throttle, brake=brake)
    assert m["throttle_activity"] == pytest.approx(9 * 0.3 / 100.0, rel=1e-9)
    assert m["brake_activity"] == pytest.approx(0.8 / 100.0, rel=1e-9)


def test_solve_time_median_and_p99():
    solve = np.full(len(T), 1e-3)
    solve[-15:-1] = 50e-3  # 14 samples at 50 ms
    solve[-1] = 100e-3  # the single worst one
    # 1001 samples: the 99th percentile lies in the 15 slowest; not the maximum
    m = metrics(solve_time=solve)
    assert m["solve_time_median_ms"] == pytest.approx(1.0)
    assert m["solve_time_p99_ms"] == pytest.approx(50.0)


def test_fallbacks_are_counted():
    fallbacks = np.zeros(len(T), dtype=bool)
    fallbacks[[3, 4, 5, 100, 400, 401, 1000]] = True
    assert metrics(fallbacks=fallbacks)["fallbacks"] == 7


def test_deadline_misses_are_counted_apart_from_fallbacks():
    misses = np.zeros(len(T), dtype=bool)
    misses[[2, 50, 999]] = True
    m = metrics(deadline_misses=misses)
    assert m["deadline_misses"] == 3 and m["fallbacks"] == 0


def test_no_deadline_flags_count_no_misses():
    assert metrics()["deadline_misses"] == 0


def test_deadline_misses_sit_next_to_fallbacks():
    assert METRIC_NAMES.index("deadline_misses") == METRIC_NAMES.index("fallbacks") + 1
