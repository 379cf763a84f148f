"""The LPF baseline (docs/lpf_sumo.md) against values worked out by hand from its equations.

Every expected value below is written out from steps 1-5 of docs/lpf_sumo.md (SUMO's CC) or from the
thesis's eqs. 27-30 (ThesisLPF), not computed by the module under test. Where SUMO 1.28
itself differs from the wording of its documentation (found by running it, ``tests/test_sumo_lpf.py``) the
hand computation follows SUMO and says so: the requested speed is floored at 0.001 m/s, the
vType's maxSpeed does not cap a CC vehicle, and the lag's state is the acceleration SUMO
reports, ``(v[k+1] - v[k])/dt``.
"""

import dataclasses
import math

import numpy as np
import pytest

from speedmpc.mpc.controllers.lpf.laws import LpfResult, SumoCC, ThesisLPF, simulate_lpf, sumo_cc_step, thesis_lpf_step

DT = 0.1
ALPHA = DT / (0.5 + DT)  # step 4 of docs/lpf_sumo.md with tauEngine = 0.5 s: 1/6
BETA = DT / (0.3 + DT)  # thesis eq. 29 with γ = 0.3 s: 0.25


def _clamp(x, low, high):
    return min(high, max(low, x))


# --- SUMO CC: hand-computed first steps -------------------------------------------------


def test_step_up_from_standstill_cc_accel_clamps():
    run = simulate_lpf(SumoCC.passenger(), 20.0, 0.3)
    # step 0: v = 0, a_prev = 0; -kp (v - 20) = 20 -> u_cc = min(1.5, 20) = 1.5 (ccAccel clamps)
    # v_req = min(0 + 0.1*1.5, 0 + 2.6*0.1, max(min(13.89, 55.56), max(0, 0 - 4.5*0.1))) = 0.15
    # u = (0.15 - 0)/0.1 = 1.5; a0 = 1.5/6 = 0.25; v1 = 0 + 0.25*0.1 = 0.025
    a0 = ALPHA * 1.5 + (1 - ALPHA) * 0.0
    v1 = 0.0 + a0 * DT
    # step 1: u_cc = 1.5 again, v_req = v1 + 0.15 -> u = 1.5; a1 = 1.5/6 + (5/6)*0.25 = 0.458333...
    a1 = ALPHA * 1.5 + (1 - ALPHA) * a0
    v2 = v1 + a1 * DT
    # step 2: a2 = 1.5/6 + (5/6)*a1 = 0.631944...
    a2 = ALPHA * 1.5 + (1 - ALPHA) * a1
    v3 = v2 + a2 * DT
    assert a0 == pytest.approx(0.25)
    assert a1 == pytest.approx(0.4583333333)
    assert v3 == pytest.approx(0.1340277778)
    np.testing.assert_allclose(run.a, [a0, a1, a2], rtol=1e-12)
    np.testing.assert_allclose(run.v, [0.0, v1, v2, v3], rtol=1e-12)
    np.testing.assert_allclose(run.t, [0.0, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(run.desired, [20.0, 20.0, 20.0])


def test_step_down_cc_decel_clamps():
    settings = SumoCC.passenger(speed_checks=False)
    run = simulate_lpf(settings, 10.0, 0.3, speed0=20.0)
    # step 0: -kp (20 - 10) = -10 -> u_cc = max(-1.5, -10) = -1.5 (ccDecel clamps)
    # v_req = min(20 - 0.15, 20 + 0.26) = 19.85 (no speed checks); u = -1.5
    # a0 = -1.5/6 = -0.25; v1 = 20 - 0.025 = 19.975
    a0 = ALPHA * -1.5
    v1 = 20.0 + a0 * DT
    # step 1: u = -1.5; a1 = -1.5/6 + (5/6)(-0.25) = -0.458333...; v2 = 19.929166...
    a1 = ALPHA * -1.5 + (1 - ALPHA) * a0
    v2 = v1 + a1 * DT
    a2 = ALPHA * -1.5 + (1 - ALPHA) * a1
    v3 = v2 + a2 * DT
    assert v2 == pytest.approx(19.9291666667)
    np.testing.assert_allclose(run.a, [a0, a1, a2], rtol=1e-12)
    np.testing.assert_allclose(run.v, [20.0, v1, v2, v3], rtol=1e-12)


def test_small_error_is_proportional_not_clamped():
    run = simulate_lpf(SumoCC.passenger(lane_speed_limit=30.0), 10.5, 0.2, speed0=10.0)
    # step 0: u_cc = -1*(10 - 10.5) = 0.5 (inside ±1.5); v_req = 10.05; u = 0.5; a0 = 0.5/6
    a0 = ALPHA * 0.5
    v1 = 10.0 + a0 * DT
    # step 1: u_cc = 10.5 - v1 = 0.491666...; a1 = α u_cc + (1-α) a0
    a1 = ALPHA * (10.5 - v1) + (1 - ALPHA) * a0
    v2 = v1 + a1 * DT
    np.testing.assert_allclose(run.a, [a0, a1], rtol=1e-12)
    np.testing.assert_allclose(run.v, [10.0, v1, v2], rtol=1e-12)


def test_vtype_accel_clamps_below_cc_accel():
    # the truck's accel 1.3 m/s² is below ccAccel = 1.5 m/s²
    run = simulate_lpf(SumoCC.truck(), 20.0, 0.3)
    # step 0: u_cc = 1.5; v_req = min(0 + 0.15, 0 + 1.3*0.1) = 0.13 -> u = 1.3
    # a0 = 1.3/6 = 0.216666...; v1 = 0.0216666...
    a0 = ALPHA * 1.3
    v1 = a0 * DT
    # step 1: v_req = min(v1 + 0.15, v1 + 0.13) -> u = 1.3; a1 = 1.3/6 + (5/6)*a0 = 0.397222...
    a1 = ALPHA * 1.3 + (1 - ALPHA) * a0
    v2 = v1 + a1 * DT
    a2 = ALPHA * 1.3 + (1 - ALPHA) * a1
    v3 = v2 + a2 * DT
    assert a1 == pytest.approx(0.3972222222)
    np.testing.assert_allclose(run.a, [a0, a1, a2], rtol=1e-12)
    np.testing.assert_allclose(run.v, [0.0, v1, v2, v3], rtol=1e-12)


def test_lag_output_clamped_to_vtype_accel():
    # a large previous acceleration: α u + (1-α) a_prev exceeds accel, the lag clamps it
    v_next, a = sumo_cc_step(SumoCC.truck(), 0.0, 5.0, 20.0, 13.89)
    # u = 1.3 (as above); α*1.3 + (5/6)*5 = 0.21667 + 4.16667 = 4.38333 -> clamp to accel = 1.3
    raw = ALPHA * 1.3 + (1 - ALPHA) * 5.0
    assert raw == pytest.approx(4.3833333333)
    assert a == pytest.approx(1.3)
    assert v_next == pytest.approx(0.13)


def test_vtype_decel_clamps_the_lag_output():
    # ccDecel 6 > decel 4.5, no lag (tauEngine = 0 -> α = 1), no speed checks
    settings = SumoCC.passenger(cc_decel=6.0, tau_engine=0.0, speed_checks=False)
    assert settings.alpha == 1.0
    run = simulate_lpf(settings, 0.0, 0.2, speed0=20.0)
    # step 0: u_cc = max(-6, -20) = -6; v_req = 19.4; u = -6; a0 = clamp(-6, -4.5, 2.6) = -4.5
    a0 = _clamp(1.0 * -6.0 + 0.0 * 0.0, -4.5, 2.6)
    v1 = 20.0 + a0 * DT
    # step 1: same; v2 = 19.55 - 0.45 = 19.1
    a1 = _clamp(-6.0, -4.5, 2.6)
    v2 = v1 + a1 * DT
    assert (a0, v1, v2) == pytest.approx((-4.5, 19.55, 19.1))
    np.testing.assert_allclose(run.a, [a0, a1], rtol=1e-12)
    np.testing.assert_allclose(run.v, [20.0, v1, v2], rtol=1e-12)


def test_vtype_decel_clamps_with_lag_after_a_few_steps():
    settings = SumoCC.passenger(cc_decel=8.0, speed_checks=False)
    run = simulate_lpf(settings, 0.0, 0.6, speed0=30.0)
    # u = -8 every step (v stays far above 0): a_k = -8/6 + (5/6) a_{k-1}, clamped at -4.5
    a0 = ALPHA * -8.0  # -1.3333
    a1 = ALPHA * -8.0 + (1 - ALPHA) * a0  # -2.4444
    a2 = ALPHA * -8.0 + (1 - ALPHA) * a1  # -3.3704
    a3 = ALPHA * -8.0 + (1 - ALPHA) * a2  # -4.1420
    a4 = max(-4.5, ALPHA * -8.0 + (1 - ALPHA) * a3)  # -4.7850 -> -4.5
    assert ALPHA * -8.0 + (1 - ALPHA) * a3 == pytest.approx(-4.78498, abs=1e-5)
    np.testing.assert_allclose(run.a[:5], [a0, a1, a2, a3, a4], rtol=1e-12)
    assert run.a[5] == pytest.approx(-4.5)


# --- SUMO CC: the two speed modes --------------------------------------------------------


def test_vtype_max_speed_does_not_cap_the_cc():
    # SUMO 1.28 (measured, tests/test_sumo_lpf.py): maxSpeed acts only through
    # MSCFModel::maxNextSpeed, which the CC overrides with v + accel dt. A cap
    # min(laneMaxV, maxSpeed) would hold a car with maxSpeed 20 m/s at 20 m/s.
    settings = SumoCC.passenger(lane_speed_limit=36.11, vtype_max_speed=20.0)
    one = simulate_lpf(settings, 25.0, 0.1, speed0=19.9)
    # u_cc = min(1.5, 25 - 19.9) = 1.5; v_req = min(max(0.001, 20.05), 19.9 + 0.26) = 20.05;
    # cap max(laneMaxV = 36.11, 19.45) = 36.11 does not bind (with min(36.11, 20) = 20 it would)
    u = (20.05 - 19.9) / DT
    assert u == pytest.approx(1.5)
    assert one.a[0] == pytest.approx(ALPHA * u)
    for checks in (True, False):
        long = simulate_lpf(settings.with_changes(speed_checks=checks), 25.0, 60.0)
        assert long.v[-1] == pytest.approx(25.0, abs=1e-6)


def test_speed_modes_differ_when_the_desired_speed_drops():
    # laneMaxV (the previous desired speed) caps the requested speed only with speed checks:
    # at 30 m/s with desired 10 m/s (and laneMaxV = 10 from the step before) the cap is
    # max(10, 30 - 0.45) = 29.55 against the CC's own 30 - 0.15 = 29.85
    settings = SumoCC.passenger(lane_speed_limit=10.0)
    with_checks = simulate_lpf(settings, 10.0, 0.1, speed0=30.0)
    without = simulate_lpf(settings.with_changes(speed_checks=False), 10.0, 0.1, speed0=30.0)
    assert with_checks.a[0] == pytest.approx(ALPHA * -4.5)
    assert without.a[0] == pytest.approx(ALPHA * -1.5)


def test_lane_max_lags_the_desired_speed_by_one_step():
    # cruise at 20 m/s, desired drops to 10 m/s at t = 1 s (step 10)
    def desired(t):
        return 20.0 if t < 1.0 - 1e-9 else 10.0

    checks = simulate_lpf(SumoCC.passenger(lane_speed_limit=20.0), desired, 1.3, speed0=20.0)
    free = simulate_lpf(SumoCC.passenger(lane_speed_limit=20.0, speed_checks=False), desired, 1.3, speed0=20.0)
    np.testing.assert_allclose(checks.v[:11], 20.0)
    np.testing.assert_allclose(checks.a[:10], 0.0)
    # step 10: desired 10 but laneMaxV = 20 (previous desired): cap max(min(20, 55.6), 19.55) = 20
    # does not bind -> v_req = 20 - 0.15, u = -1.5, a10 = -0.25 in both modes
    a10 = ALPHA * -1.5
    v11 = 20.0 + a10 * DT  # 19.975
    # step 11: laneMaxV = 10 now: cap max(min(10, 55.6), 19.975 - 0.45) = 19.525 binds
    u11 = (max(min(10.0, 200 / 3.6), v11 - 4.5 * DT) - v11) / DT  # -4.5
    a11_checks = ALPHA * u11 + (1 - ALPHA) * a10  # -0.958333
    a11_free = ALPHA * -1.5 + (1 - ALPHA) * a10  # -0.458333
    v12_checks = v11 + a11_checks * DT
    # step 12 (checks): cap v12 - 0.45 binds again: u = -4.5
    a12_checks = ALPHA * -4.5 + (1 - ALPHA) * a11_checks  # -1.548611
    assert u11 == pytest.approx(-4.5)
    assert a11_checks == pytest.approx(-0.9583333333)
    assert a12_checks == pytest.approx(-1.5486111111)
    assert checks.a[10] == pytest.approx(a10) and free.a[10] == pytest.approx(a10)
    assert checks.a[11] == pytest.approx(a11_checks)
    assert free.a[11] == pytest.approx(a11_free)
    assert checks.a[12] == pytest.approx(a12_checks)
    assert checks.v[12] == pytest.approx(v12_checks)
    np.testing.assert_allclose(checks.desired[9:12], [20.0, 10.0, 10.0])


def test_first_step_uses_the_lane_speed_limit():
    # the default lane limit (13.89 m/s) is laneMaxV before the first step: a car started at
    # 20 m/s with desired 20 m/s is braked in step 0 (cap max(13.89, 20 - 0.45) = 19.55)
    v1, a0 = sumo_cc_step(SumoCC.passenger(), 20.0, 0.0, 20.0, 13.89)
    assert a0 == pytest.approx(ALPHA * -4.5)
    assert v1 == pytest.approx(20.0 - 0.075)
    run = simulate_lpf(SumoCC.passenger(), 20.0, 0.2, speed0=20.0)
    assert run.a[0] == pytest.approx(ALPHA * -4.5)
    # step 1: laneMaxV = 20 (step 0's desired): cap max(20, ...) = 20; u_cc = 20 - v1 = 0.075
    u1 = min(v1 + DT * (20.0 - v1), v1 + 0.26, max(20.0, v1 - 0.45)) - v1
    assert run.a[1] == pytest.approx(ALPHA * u1 / DT + (1 - ALPHA) * a0)
    # without speed checks nothing happens
    free = simulate_lpf(SumoCC.passenger(speed_checks=False), 20.0, 0.2, speed0=20.0)
    np.testing.assert_allclose(free.a, 0.0)


def test_speed_never_negative():
    # braking hard (a_prev = -4.5) at 0.3 m/s with desired 0
    run = simulate_lpf(SumoCC.passenger(), 0.0, 0.3, speed0=0.3, accel0=-4.5)
    # step 0: u_cc = -(0.3 - 0) = -0.3; v_req = min(max(0.001, 0.27), 0.56) = 0.27; cap
    # max(13.89, max(0, -0.15)) does not bind; u = -0.3; lag -0.3/6 + (5/6)(-4.5) = -3.8;
    # v1 = max(0, 0.3 - 0.38) = 0; SUMO reports (and the lag keeps) (0 - 0.3)/0.1 = -3
    lag0 = ALPHA * -0.3 + (1 - ALPHA) * -4.5
    assert lag0 == pytest.approx(-3.8)
    a0 = (0.0 - 0.3) / DT
    # step 1: v = 0, u_cc = 0; v_req = max(0.001, 0) = 0.001, but laneMaxV = 0 (step 0's
    # desired): cap max(0, max(0, -0.45)) = 0 -> u = 0; lag (5/6)(-3) = -2.5; v2 = 0, a1 = 0
    # step 2: a_prev = 0, u = 0 -> a2 = 0: the car is at rest
    np.testing.assert_allclose(run.a, [a0, 0.0, 0.0], rtol=1e-12)
    np.testing.assert_array_equal(run.v[1:], [0.0, 0.0, 0.0])
    # without speed checks the 0.001 m/s floor of the requested speed (SUMO's NUMERICAL_EPS)
    # is not capped: step 1 u = 0.01, lag 0.01/6 - 2.5 < 0 -> v2 = 0, a1 = 0; step 2
    # u = 0.01, a2 = 0.01/6 -> v3 = 0.001/6: a CC vehicle told to stop creeps at up to 1 mm/s
    free = simulate_lpf(SumoCC.passenger(speed_checks=False), 0.0, 0.3, speed0=0.3, accel0=-4.5)
    np.testing.assert_allclose(free.a[:2], [a0, 0.0], rtol=1e-12)
    assert free.v[3] == pytest.approx(ALPHA * 0.01 * DT, rel=1e-9)
    assert simulate_lpf(SumoCC.passenger(speed_checks=False), 0.0, 30.0).v[-1] == pytest.approx(0.001, rel=1e-6)
    # long runs, both flavours, stopping from speed with a hard previous deceleration
    for settings in (SumoCC.passenger(), SumoCC.truck(speed_checks=False), ThesisLPF.car(), ThesisLPF.truck()):
        long = simulate_lpf(settings, lambda t: 0.0 if t < 20.0 else 5.0, 40.0, speed0=2.0, accel0=-4.0)
        assert np.all(long.v >= 0.0)
        assert long.v[150] <= 0.001
        assert long.v[-1] == pytest.approx(5.0, abs=1e-3)


# --- thesis LPF -------------------------------------------------------------------------


def test_thesis_first_steps_and_filter_order():
    run = simulate_lpf(ThesisLPF.car(), 2.0, 0.3)
    # β = 0.1/(0.3 + 0.1) = 0.25, k = 1
    # n=1: a_des = -(0 - 2) = 2; a = 0.25*2 + 0.75*0 = 0.5; v = 0 + 0.05
    # n=2: a_des = 1.95; a = 0.4875 + 0.375 = 0.8625; v = 0.13625
    # n=3: a_des = 1.86375; a = 0.4659375 + 0.646875 = 1.1128125; v = 0.24753125
    np.testing.assert_allclose(run.a, [0.5, 0.8625, 1.1128125], rtol=1e-12)
    np.testing.assert_allclose(run.v, [0.0, 0.05, 0.13625, 0.24753125], rtol=1e-12)
    # the limit applies to the filter output: with a_des = 25, a = 0.25*25 = 6.25 -> 2.9
    # (a limit on a_des before the filter would give 0.25*2.9 = 0.725)
    v_next, a = thesis_lpf_step(ThesisLPF.car(), 0.0, 0.0, 25.0)
    assert BETA * 25.0 == pytest.approx(6.25)
    assert (v_next, a) == pytest.approx((0.29, 2.9))
    # the truck's ceiling is 1.3 and the car's floor is -7.5
    assert thesis_lpf_step(ThesisLPF.truck(), 0.0, 0.0, 25.0) == pytest.approx((0.13, 1.3))
    assert thesis_lpf_step(ThesisLPF.car(), 40.0, -7.0, 0.0)[1] == pytest.approx(-7.5)


@pytest.mark.parametrize("preset", [ThesisLPF.car, ThesisLPF.truck])
def test_thesis_preset_reaches_the_desired_speed(preset):
    settings = preset()
    assert (settings.dt, settings.gamma, settings.k) == (0.1, 0.3, 1.0)
    run = simulate_lpf(settings, 25.0, 120.0)
    assert run.v[-1] == pytest.approx(25.0, abs=1e-6)
    assert run.a[-1] == pytest.approx(0.0, abs=1e-6)
    assert np.all(run.a <= settings.a_max + 1e-12) and np.all(run.a >= settings.a_min - 1e-12)
    # the thesis's limits: the start runs at the ceiling
    assert run.a[0] == pytest.approx(settings.a_max)


# --- long-run invariants ----------------------------------------------------------------


def _profile(t):
    if t < 60.0:
        return 30.0
    if t < 120.0:
        return 8.0
    return 22.0


@pytest.mark.parametrize(
    "settings",
    [
        SumoCC.passenger(),
        SumoCC.passenger(speed_checks=False),
        SumoCC.truck(),
        SumoCC.truck(speed_checks=False, tau_engine=1.0),
        SumoCC.passenger(cc_accel=4.0, cc_decel=8.0, tau_engine=0.2),
        ThesisLPF.car(),
        ThesisLPF.truck(),
    ],
)
def test_long_run_invariants(settings):
    run = simulate_lpf(settings, _profile, 180.0)
    n = len(run.a)
    assert len(run.t) == len(run.v) == n + 1 == 1801 and len(run.desired) == n
    if isinstance(settings, SumoCC):
        low, high = -settings.decel, settings.accel
    else:
        low, high = settings.a_min, settings.a_max
    assert np.all(run.a >= low - 1e-12) and np.all(run.a <= high + 1e-12)
    assert np.all(run.v >= 0.0)
    np.testing.assert_allclose(run.v[1:], np.maximum(0.0, run.v[:-1] + run.a * settings.dt), rtol=0, atol=1e-12)
    # it tracks each desired speed to within 1 cm/s before the next change
    for t_end, target in ((60.0, 30.0), (120.0, 8.0), (180.0, 22.0)):
        assert run.v[round(t_end / settings.dt)] == pytest.approx(target, abs=1e-2)
    np.testing.assert_array_equal(run.desired, [_profile(t) for t in run.t[:-1]])


def test_simulation_is_the_step_function_iterated():
    settings = SumoCC.passenger(lane_speed_limit=25.0)
    run = simulate_lpf(settings, _profile, 130.0, speed0=3.0, accel0=0.4)
    v, a, lane_max = 3.0, 0.4, 25.0
    for k in range(len(run.a)):
        v, a = sumo_cc_step(settings, v, a, _profile(k * DT), lane_max)
        lane_max = _profile(k * DT)
        assert (v, a) == (run.v[k + 1], run.a[k])


# --- results ----------------------------------------------------------------------------


def test_time_to_speed():
    run = LpfResult(
        t=np.array([0.0, 0.1, 0.2, 0.3]),
        v=np.array([0.0, 1.0, 3.0, 2.0]),
        a=np.array([10.0, 20.0, -10.0]),
        desired=np.full(3, 3.0),
        settings=SumoCC(),
    )
    assert run.time_to_speed(2.0) == pytest.approx(0.15)  # between 1 and 3 m/s
    assert run.time_to_speed(3.0) == pytest.approx(0.2)
    assert run.time_to_speed(0.0) == 0.0
    assert math.isnan(run.time_to_speed(3.5))
    down = simulate_lpf(SumoCC.passenger(speed_checks=False), 10.0, 30.0, speed0=20.0)
    t15 = down.time_to_speed(15.0)
    k = int(np.argmax(down.v <= 15.0))
    assert down.t[k - 1] < t15 <= down.t[k]
    up = simulate_lpf(SumoCC.passenger(), 20.0, 30.0)
    assert 15.0 / 1.5 < up.time_to_speed(15.0) < 11.0  # ccAccel = 1.5 m/s², delayed by the lag


# --- settings ---------------------------------------------------------------------------


def test_presets():
    car, truck = SumoCC.passenger(), SumoCC.truck()
    assert (car.dt, car.kp, car.cc_accel, car.cc_decel, car.tau_engine) == (0.1, 1.0, 1.5, 1.5, 0.5)
    assert (car.accel, car.decel, car.u_min, car.u_max, car.speed_checks) == (2.6, 4.5, -1e6, 1e6, True)
    assert (truck.accel, truck.decel) == (1.3, 4.0)
    assert car.vtype_max_speed == pytest.approx(200 / 3.6) and truck.vtype_max_speed == pytest.approx(130 / 3.6)
    assert car.alpha == pytest.approx(1 / 6)
    assert SumoCC.truck(accel=1.0, speed_checks=False).accel == 1.0
    assert (ThesisLPF.car().a_min, ThesisLPF.car().a_max) == (-7.5, 2.9)
    assert (ThesisLPF.truck().a_min, ThesisLPF.truck().a_max) == (-4.0, 1.3)
    assert ThesisLPF().beta == pytest.approx(0.25)
    with pytest.raises(dataclasses.FrozenInstanceError):
        car.dt = 0.2  # type: ignore[misc]


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: SumoCC(dt=-0.1), "dt"),
        (lambda: SumoCC(dt=0.0), "dt"),
        (lambda: SumoCC.passenger(tau_engine=-0.5), "tau_engine"),
        (lambda: SumoCC.truck(accel=0.0), "accel"),
        (lambda: SumoCC(accel=-1.0), "accel"),
        (lambda: SumoCC(decel=0.0), "decel"),
        (lambda: SumoCC(kp=float("nan")), "kp"),
        (lambda: SumoCC(cc_accel="1.5"), "cc_accel"),
        (lambda: SumoCC(u_min=1.0, u_max=-1.0), "u_max"),
        (lambda: SumoCC(speed_checks="yes"), "speed_checks"),
        (lambda: SumoCC(vtype_max_speed=0.0), "vtype_max_speed"),
        (lambda: SumoCC(lane_speed_limit=-13.89), "lane_speed_limit"),
        (lambda: ThesisLPF(dt=-0.1), "dt"),
        (lambda: ThesisLPF(gamma=-0.3), "gamma"),
        (lambda: ThesisLPF(k=0.0), "k"),
        (lambda: ThesisLPF.car(a_min=1.0), "a_min"),
        (lambda: ThesisLPF.truck(a_max=-1.0), "a_max"),
    ],
)
def test_bad_settings_raise_naming_the_field(make, field):
    with pytest.raises(ValueError, match=rf"^(SumoCC|ThesisLPF): {field} = "):
        make()


def test_unknown_setting_is_rejected():
    with pytest.raises(TypeError, match="tau"):
        SumoCC(tau=0.5)
    with pytest.raises(TypeError, match="beta"):
        ThesisLPF.car(beta=0.2)


def test_bad_simulation_inputs():
    with pytest.raises(ValueError, match="duration"):
        simulate_lpf(SumoCC(), 10.0, 0.0)
    with pytest.raises(ValueError, match="speed0"):
        simulate_lpf(SumoCC(), 10.0, 1.0, speed0=-1.0)
    with pytest.raises(ValueError, match=r"desired_speed at t = 0\.500 s"):
        simulate_lpf(ThesisLPF(), lambda t: 10.0 if t < 0.45 else -1.0, 1.0)
    with pytest.raises(ValueError, match="desired_speed"):
        simulate_lpf(SumoCC(), "fast", 1.0)
    with pytest.raises(ValueError, match="settings"):
        simulate_lpf({"dt": 0.1}, 10.0, 1.0)
