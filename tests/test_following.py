"""Lead vehicles, the radar, car-following metrics (ISO 15622 envelope) and the constant-time-gap ACC."""

from __future__ import annotations

import math

import numpy as np
import pytest

from speedmpc.models.dynamics import build_vehicle
from speedmpc.mpc.controllers.registry import REGISTRY, build_controller, check_controller_tables
from speedmpc.mpc.simulation.closed_loop import run_closed_loop
from speedmpc.mpc.simulation.following import (
    envelope,
    envelope_flags,
    following_metrics,
    required_decel,
    run_following_metrics,
    time_to_collision,
)
from speedmpc.scenarios.errors import ScenarioFileError
from speedmpc.scenarios.lead import LEAD_DT, LeadTraffic, LeadVehicle, Radar
from speedmpc.scenarios.scenario import bundled_maneuver_names, load_scenario, parse_scenario

# --- required deceleration, time to collision, envelope: against hand-computed cases -------------


@pytest.mark.parametrize(
    ("gap", "v", "v_lead", "a_lead", "expected"),
    [
        (25.0, 20.0, 10.0, 0.0, 100.0 / 50.0),  # constant lead: (v - vl)^2 / (2 gap)
        (50.0, 30.0, 20.0, -1.0, 1.0 + 100.0 / 100.0),  # speeds meet at 10 s, before the lead stops (20 s)
        (10.0, 20.0, 20.0, -3.0, 400.0 / (2.0 * (10.0 + 400.0 / 6.0))),  # the lead stops first
        (20.0, 30.0, 10.0, -8.0, 900.0 / (2.0 * (20.0 + 100.0 / 16.0))),  # the lead stops at 1.25 s, first
        (5.0, 10.0, 12.0, 0.0, 0.0),  # the ego is slower and the lead does not brake
        (30.0, 15.0, 15.0, 2.0, 0.0),  # an accelerating lead counts as constant speed
    ],
)
def test_required_decel_hand_computed(gap, v, v_lead, a_lead, expected):
    assert float(required_decel(gap, v, v_lead, a_lead)) == pytest.approx(expected, rel=1e-9)


def test_required_decel_just_avoids_contact():
    # braking at the required deceleration leaves a gap of 0 at its smallest; 1 % less closes it
    gap, v, vl, al = 40.0, 25.0, 15.0, -4.0
    d = float(required_decel(gap, v, vl, al))
    t = np.linspace(0.0, 20.0, 200_001)

    def smallest_gap(decel):
        ego = np.where(t < v / decel, v * t - 0.5 * decel * t**2, v**2 / (2 * decel))
        lead = np.where(t < vl / -al, vl * t + 0.5 * al * t**2, vl**2 / (2 * -al))
        return np.min(gap + lead - ego)

    assert smallest_gap(d) == pytest.approx(0.0, abs=1e-6)
    assert smallest_gap(0.99 * d) < -1e-3


def test_required_decel_edges():
    assert math.isinf(float(required_decel(0.0, 10.0, 5.0, 0.0)))
    assert math.isnan(float(required_decel(math.nan, 10.0, 5.0, 0.0)))


def test_time_to_collision():
    assert float(time_to_collision(30.0, 25.0, 15.0)) == pytest.approx(3.0)
    assert math.isinf(float(time_to_collision(30.0, 15.0, 25.0)))


def test_envelope_iso_15622_values():
    accel, decel, jerk = envelope([0.0, 5.0, 12.5, 20.0, 40.0])
    np.testing.assert_allclose(accel, [4.0, 4.0, 3.0, 2.0, 2.0])
    np.testing.assert_allclose(decel, [5.0, 5.0, 4.25, 3.5, 3.5])
    np.testing.assert_allclose(jerk, [5.0, 5.0, 3.75, 2.5, 2.5])


@pytest.mark.parametrize("margin, violations", [(-1e-6, 0), (1e-6, 1)])
def test_envelope_flags_just_pass_and_just_fail(margin, violations):
    # one sample at the deceleration limit (plus or minus a hair), reached by a 1 s ramp below the jerk limit
    t = np.arange(0.0, 10.0, 0.2)
    v = np.full(t.size, 25.0)
    a = np.zeros(t.size)
    a[25:] = -(3.5 + margin)  # a step of 3.5 m/s^2 is above the jerk limit: spread it over 2 s
    a[15:25] = np.linspace(0.0, -3.5, 12)[1:-1] * (1 + margin / 3.5)
    flags = envelope_flags(t, v, a)
    assert int(np.sum(flags[25:26])) == violations


def test_jerk_over_one_second_just_pass_and_just_fail():
    t = np.arange(0.0, 6.0, 0.1)
    v = np.full(t.size, 30.0)
    for rate, expected in ((2.5 - 1e-9, 0), (2.5 + 1e-9, 1)):
        a = np.clip(-rate * (t - 1.0), -3.0, 0.0)  # a ramp at `rate` m/s^3 from 1 s on
        assert bool(np.any(envelope_flags(t, v, a))) == bool(expected)


def test_following_metrics_count_contacts_and_takeovers():
    t = np.arange(0.0, 3.0, 0.5)
    gap = np.array([10.0, 0.5, -0.1, 2.0, -0.5, np.nan])
    v, vl, al = np.full(6, 20.0), np.full(6, 15.0), np.zeros(6)
    m = following_metrics(t, v, np.zeros(6), gap, vl, al)
    assert m["collisions"] == 2
    assert m["min_gap_m"] == pytest.approx(-0.5)
    assert m["min_time_gap_s"] == pytest.approx(-0.5 / 20.0)
    # required deceleration 25/20 = 1.25 at 10 m (inside), 25 at 0.5 m (outside): one request from there on
    assert m["takeover_requests"] == 1
    assert m["min_ttc_s"] == pytest.approx(-0.1)


# --- lead kinematics and the radar ----------------------------------------------------------------


def test_lead_braking_to_a_stop_is_exact():
    lead = LeadVehicle(0.0, 50.0, 20.0, ((5.0, -3.0),))
    t, v, d = lead.kinematics(20.0)
    stop = 5.0 + 20.0 / 3.0
    np.testing.assert_allclose(np.interp([5.0, 8.0, 19.0], t, v), [20.0, 11.0, 0.0], atol=1e-9)
    # the stop falls inside a grid step: there the speed is off by at most that step's change
    assert float(np.interp(stop, t, v)) == pytest.approx(0.0, abs=3.0 * LEAD_DT)
    assert d[-1] == pytest.approx(100.0 + 400.0 / 6.0, abs=1e-3)


def test_lead_oscillation_against_its_integral():
    amplitude, period = 0.5, 12.0
    lead = LeadVehicle(0.0, 50.0, 20.0, oscillation=(amplitude, period, 0.0))
    t, v, _ = lead.kinematics(36.0)
    exact = 20.0 + amplitude * period / (2 * math.pi) * (1 - np.cos(2 * math.pi * t / period))
    assert np.max(np.abs(v - exact)) < amplitude * LEAD_DT  # first-order integration of a bounded acceleration


def test_tracker_gap_cut_in_cut_out_delay_and_range():
    traffic = LeadTraffic(
        (LeadVehicle(0.0, 40.0, 10.0, leave=3.0), LeadVehicle(2.0, 15.0, 5.0)), Radar(range=30.0, delay=0.4)
    )
    tracker = traffic.tracker(5.0, 0.2)
    reports = []
    for k in range(21):
        t = 0.2 * k
        ego = 10.0 * t  # the ego drives at 10 m/s
        truth, seen = tracker.measure(t, ego)
        reports.append((truth, seen))
    first, _ = reports[0]
    assert first.gap == pytest.approx(40.0) and first.vehicle == 0
    assert reports[0][1] is None  # 40 m: out of the 30 m range
    at_cut_in, _ = reports[10]  # t = 2 s: the cut-in 15 m ahead is now the nearest
    assert at_cut_in.vehicle == 1 and at_cut_in.gap == pytest.approx(15.0)
    assert reports[12][1].gap == pytest.approx(15.0)  # reported 0.4 s (two samples) late
    after = reports[20][0]  # t = 4 s: the first lead has left; the cut-in closes at 5 m/s
    assert after.vehicle == 1 and after.gap == pytest.approx(15.0 - 5.0 * 2.0)


def test_radar_noise_is_seeded():
    traffic = LeadTraffic((LeadVehicle(0.0, 40.0, 10.0),), Radar(gap_noise=0.5, speed_noise=0.1, seed=3))

    def gaps():
        tracker = traffic.tracker(2.0, 0.2)
        return [tracker.measure(0.2 * k, 10.0 * 0.2 * k)[1].gap for k in range(10)]

    first, second = gaps(), gaps()
    assert first == second and np.std(np.array(first) - 40.0) > 0.1


# --- scenario files --------------------------------------------------------------------------------

BASE = {
    "description": "lead",
    "vehicle": "car",
    "duration": 20.0,
    "initial_speed_kmh": 72.0,
    "reference": {"speed_kmh": 90.0},
    "controllers": {"acc": {}},
}


@pytest.mark.parametrize(
    ("lead", "field"),
    [
        ({}, "lead.initial_gap_m"),
        ({"initial_gap_m": -5}, "lead.initial_gap_m"),
        ({"initial_gap_m": 30, "accel": [[5, -30]]}, "lead.accel[0]"),
        ({"initial_gap_m": 30, "accel": [[5, -3], [2, 0]]}, "lead.accel[1]"),
        ({"initial_gap_m": 30, "oscillation": [0.5, 12]}, "lead.oscillation"),
        ({"initial_gap_m": 30, "cut_ins": [[5, 10]]}, "lead.cut_ins[0]"),
        ({"initial_gap_m": 30, "cut_ins": [[5, 10, 50], [4, 10, 50]]}, "lead.cut_ins[1]"),
        ({"initial_gap_m": 30, "radar": {"delay_s": -1}}, "lead.radar.delay_s"),
        ({"initial_gap_m": 30, "radar": {"seed": 1.5}}, "lead.radar.seed"),
        ({"initial_gap_m": 30, "speed": 3}, "lead.speed"),
    ],
)
def test_malformed_lead_one_clear_line(lead, field):
    with pytest.raises(ScenarioFileError) as info:
        parse_scenario({**BASE, "lead": lead}, "x.toml")
    message = str(info.value)
    assert field in message and "x.toml" in message and "\n" not in message


def test_lead_run_length_is_capped():
    with pytest.raises(ScenarioFileError, match="duration"):
        parse_scenario({**BASE, "duration": 7200.0, "lead": {"initial_gap_m": 30}}, "x.toml")


def test_acc_needs_a_lead():
    scenario = parse_scenario(BASE, "x.toml")
    with pytest.raises(ScenarioFileError, match=r"controllers\.acc.*\[lead\]"):
        check_controller_tables(scenario)


def test_bundled_maneuvers_load():
    names = bundled_maneuver_names()
    assert {"acc_approach_stopped", "acc_lead_brake_5", "acc_cut_in", "acc_cut_out"} <= set(names)
    for name in names:
        scenario = load_scenario(name)
        assert scenario.case.lead is not None
        check_controller_tables(scenario)


# --- closed loop -----------------------------------------------------------------------------------


def _run(name, controller="acc"):
    scenario = load_scenario(name)
    model = build_vehicle(scenario.vehicle)
    return scenario, run_closed_loop(model, build_controller(scenario, model, controller), scenario.case)


def test_gap_series_is_the_lead_position_less_the_ego_position():
    scenario, result = _run("acc_lead_brake_3")
    s = result.series
    # the lead brakes at 3 m/s^2 from 20 m/s at 10 s: its position in closed form
    t = s["t"]
    braking = np.clip(t - 10.0, 0.0, 20.0 / 3.0)
    lead = 35.0 + 20.0 * np.minimum(t, 10.0) + 20.0 * braking - 1.5 * braking**2
    np.testing.assert_allclose(s["gap"] + s["s"] - scenario.case.position0, lead, atol=0.03)


def test_acc_follows_without_collision_and_inside_the_envelope():
    for name in ("acc_lead_brake_3", "acc_cut_in", "acc_approach_stopped"):
        _, result = _run(name)
        m = run_following_metrics(result.series)
        assert m["collisions"] == 0 and m["min_gap_m"] > 2.0, name
        assert m["envelope_violations"] == 0, name


def test_acc_settles_at_its_time_gap():
    scenario, result = _run("acc_lead_brake_3")
    s = result.series
    settings = build_controller(scenario, build_vehicle(scenario.vehicle), "acc").settings
    before = (s["t"] > 7.0) & (s["t"] < 10.0)
    desired = settings.standstill_gap + settings.time_gap * s["v"][before]
    np.testing.assert_allclose(s["gap"][before], desired, atol=0.5)


def test_a_cruise_controller_that_ignores_the_lead_counts_the_collision():
    scenario = parse_scenario(
        {**BASE, "lead": {"initial_gap_m": 60.0, "initial_speed_kmh": 0.0}, "controllers": {"pi": {}}}, "x.toml"
    )
    model = build_vehicle(scenario.vehicle)
    result = run_closed_loop(model, build_controller(scenario, model, "pi"), scenario.case)
    m = run_following_metrics(result.series)
    assert m["collisions"] == 1 and m["min_gap_m"] < 0
    assert m["takeover_requests"] >= 1


def test_free_road_runs_have_no_lead_series():
    scenario = load_scenario("car_steps")
    model = build_vehicle(scenario.vehicle)
    result = run_closed_loop(model, build_controller(scenario, model, "pi"), scenario.case)
    assert "gap" not in result.series and run_following_metrics(result.series) is None


def test_sumo_acc_behind_the_lead_moves_as_sumo_and_settles_at_its_gap():
    scenario = load_scenario("acc_grade_up")  # a lead at a constant 72 km/h (SUMO's ACC knows no grade)
    model = build_vehicle(scenario.vehicle)
    result = REGISTRY["sumo_acc"].run_baseline(scenario, model, scenario.case)
    s = result.series
    dt = s["t"][1] - s["t"][0]
    np.testing.assert_allclose(np.diff(s["s"]), s["v"][1:] * dt, atol=1e-9)  # SUMO's Euler update
    late = s["t"] > 30.0  # settled from the 35 m start (the spacing error decays with lambda = 0.1 1/s)
    np.testing.assert_allclose(s["gap"][late], 2.5 + 2.0 + 1.5 * s["v"][late], atol=0.05)
    assert run_following_metrics(s)["collisions"] == 0


def test_sumo_acc_needs_a_lead():
    scenario = parse_scenario({**BASE, "controllers": {"sumo_acc": {}}}, "x.toml")
    with pytest.raises(ScenarioFileError, match=r"controllers\.sumo_acc.*\[lead\]"):
        check_controller_tables(scenario)
