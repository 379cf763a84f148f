"""speedmpc.mpc.controllers.lpf.laws against a running SUMO 1.28 (libsumo, headless): SUMO's CC step by step.

Each case runs one real SUMO CC vehicle (:func:`speedmpc.mpc.sumo.native.run_sumo_cc`) and the
project's LPF (:func:`speedmpc.mpc.controllers.lpf.laws.simulate_lpf`) with the same settings and desired-speed
profile, in both speed modes, and requires the speeds to agree to 1e-9 m/s at every step
(measured: they agree exactly, 0.0 m/s, in every case). Skipped, with the reason, when the
optional extra ``sumo`` is not installed.
"""

import numpy as np
import pytest

pytest.importorskip("libsumo", reason="SUMO is not installed: pip install -e '.[sumo]' (eclipse-sumo, libsumo 1.28)")

from speedmpc.mpc.controllers.lpf.laws import SumoCC, simulate_lpf  # noqa: E402
from speedmpc.mpc.sumo.native import ROAD_LENGTH, run_sumo_cc  # noqa: E402

TOLERANCE = 1e-9  # m/s


def steps(*points):
    """A step profile: ``points`` are (time s, speed m/s); each speed holds from its time on."""

    def desired(t):
        value = points[0][1]
        for t0, v in points:
            if t >= t0 - 1e-9:
                value = v
        return value

    return desired


LANE = 36.11  # the bundled lane's speed limit [m/s]

CASES = {
    # name: (settings, desired speed, duration s, departure speed m/s)
    "step_up_tau_0.5": (SumoCC.passenger(lane_speed_limit=LANE), 20.0, 30.0, 0.0),
    "step_up_tau_1.0": (SumoCC.passenger(lane_speed_limit=LANE, tau_engine=1.0), 20.0, 30.0, 0.0),
    "step_down_tau_0.5": (SumoCC.passenger(lane_speed_limit=25.0), steps((0, 25.0), (5, 10.0)), 30.0, 25.0),
    "step_down_tau_1.0": (
        SumoCC.passenger(lane_speed_limit=25.0, tau_engine=1.0),
        steps((0, 25.0), (5, 10.0)),
        30.0,
        25.0,
    ),
    "truck_up_and_down": (
        SumoCC.truck(lane_speed_limit=LANE),
        steps((0, 15.0), (20, 30.0), (50, 5.0), (80, 20.0)),
        110.0,
        0.0,
    ),
    "cc_accel_decel_clamp": (
        SumoCC.passenger(lane_speed_limit=LANE, cc_accel=0.8, cc_decel=0.6),
        steps((0, 20.0), (40, 5.0)),
        80.0,
        0.0,
    ),
    "vtype_accel_decel_clamp": (
        SumoCC.passenger(lane_speed_limit=LANE, cc_accel=4.0, cc_decel=8.0, accel=2.0, decel=3.0),
        steps((0, 25.0), (20, 2.0)),
        40.0,
        0.0,
    ),
    "lane_max_cap_on_a_drop": (
        SumoCC.passenger(lane_speed_limit=30.0),
        steps((0, 30.0), (3, 8.0)),
        20.0,
        30.0,
    ),
    "lane_limit_before_first_step": (SumoCC.passenger(lane_speed_limit=20.0), 10.0, 10.0, 20.0),
    "vtype_max_speed_below_desired": (SumoCC.passenger(lane_speed_limit=LANE, vtype_max_speed=20.0), 25.0, 40.0, 0.0),
    "no_lag_tau_0": (
        SumoCC.passenger(lane_speed_limit=LANE, tau_engine=0.0, cc_decel=6.0),
        steps((0, 20.0), (20, 0.0)),
        40.0,
        0.0,
    ),
    "stop_and_go_hard_braking": (
        SumoCC.passenger(lane_speed_limit=LANE, cc_decel=8.0, decel=7.5, tau_engine=0.8),
        steps((0, 15.0), (15, 0.0), (25, 6.0)),
        40.0,
        0.0,
    ),
    "high_gain_kp_15": (
        SumoCC.passenger(lane_speed_limit=LANE, kp=15.0, cc_accel=3.0, cc_decel=6.0, decel=6.0),
        steps((0, 5.0), (10, 0.0)),
        20.0,
        0.0,
    ),
    "u_min_u_max_clip": (
        SumoCC.passenger(lane_speed_limit=LANE, u_max=0.5, u_min=-0.7),
        steps((0, 20.0), (40, 8.0)),
        60.0,
        0.0,
    ),
    "step_length_0.2": (SumoCC.passenger(lane_speed_limit=LANE, dt=0.2), steps((0, 20.0), (20, 8.0)), 40.0, 0.0),
    "step_length_0.05": (SumoCC.passenger(lane_speed_limit=LANE, dt=0.05), steps((0, 20.0), (20, 8.0)), 40.0, 0.0),
}


@pytest.mark.parametrize("speed_checks", [True, False], ids=["default_speed_mode", "speed_mode_0"])
@pytest.mark.parametrize("name", list(CASES))
def test_lpf_equals_real_sumo(name, speed_checks):
    base, desired, duration, speed0 = CASES[name]
    settings = base.with_changes(speed_checks=speed_checks)
    sumo = run_sumo_cc(settings, desired, duration, speed0=speed0)
    lpf = simulate_lpf(settings, desired, duration, speed0=speed0)
    assert len(sumo.v) == len(lpf.v) == round(duration / settings.dt) + 1
    np.testing.assert_array_equal(sumo.desired, lpf.desired)
    dv = np.max(np.abs(sumo.v - lpf.v))
    assert dv <= TOLERANCE, f"{name}: max |Δv| = {dv:.3e} m/s"
    np.testing.assert_allclose(sumo.a, lpf.a, rtol=0, atol=TOLERANCE / settings.dt)
    assert sumo.v[0] == speed0


def test_the_cases_exercise_what_they_name():
    # the clamps and caps the cases are named after actually bind in SUMO's run
    cc = CASES["cc_accel_decel_clamp"][0].with_changes(speed_checks=False)
    run = run_sumo_cc(cc, CASES["cc_accel_decel_clamp"][1], 80.0)
    assert np.isclose(run.controller_accel.max(), 0.8) and np.isclose(run.controller_accel.min(), -0.6)
    vt = CASES["vtype_accel_decel_clamp"][0].with_changes(speed_checks=False)
    run = run_sumo_cc(vt, CASES["vtype_accel_decel_clamp"][1], 40.0)
    assert np.isclose(run.a.max(), 2.0) and np.isclose(run.a.min(), -3.0)
    lane = CASES["lane_max_cap_on_a_drop"][0]
    with_cap = run_sumo_cc(lane, CASES["lane_max_cap_on_a_drop"][1], 20.0, speed0=30.0)
    without = run_sumo_cc(lane.with_changes(speed_checks=False), CASES["lane_max_cap_on_a_drop"][1], 20.0, speed0=30.0)
    # the drop's first step still has laneMaxV = 30 (ccDecel = 1.5 acts); from the next one on
    # the cap max(laneMaxV = 8, v - decel dt) lies below the CC's v - ccDecel dt and binds
    # with speed checks: u = -decel = -4.5, the car brakes three times harder than its CC asks
    assert np.count_nonzero(np.isclose(with_cap.controller_accel, -4.5)) > 10
    assert without.controller_accel.min() == pytest.approx(-1.5)  # ccDecel only
    fast = run_sumo_cc(CASES["vtype_max_speed_below_desired"][0], 25.0, 40.0)
    assert fast.v[-1] == pytest.approx(25.0, abs=1e-3)  # SUMO's CC ignores the vType's maxSpeed = 20
    assert fast.s[-1] < ROAD_LENGTH


def test_sumo_cc_refuses_a_departure_faster_than_the_lane():
    with pytest.raises(ValueError, match="speed0"):
        run_sumo_cc(SumoCC.passenger(lane_speed_limit=10.0), 10.0, 1.0, speed0=12.0)


def test_bundled_network_is_what_netconvert_makes(tmp_path):
    # the committed road.net.xml is netconvert's output for the committed node and edge files
    # (the generated header comment carries a date and paths, so it is left out)
    from speedmpc.mpc.sumo.native import build_network, bundled_network

    def body(path):
        text = path.read_text(encoding="utf-8")
        return text[text.index("<net ") :]

    assert body(build_network(tmp_path)) == body(bundled_network())
