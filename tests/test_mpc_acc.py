"""The MPC following a lead vehicle (``follow_lead``): its parameters, its rows, one implementation in C and
Python, agreement with IPOPT, and the maneuvers."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from recording import RecordingMPC

from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.trim import cruise_point
from speedmpc.mpc.cli import main
from speedmpc.mpc.codegen.binding import build_export, replay_in_c
from speedmpc.mpc.codegen.export import export_c
from speedmpc.mpc.controllers.base import OK, Observation
from speedmpc.mpc.controllers.nmpc.controller import STANDSTILL_GAP_TOLERANCE, MPCController
from speedmpc.mpc.controllers.nmpc.problem import PEDAL_DECEL
from speedmpc.mpc.controllers.registry import build_controller, mpc_settings
from speedmpc.mpc.simulation.closed_loop import run_closed_loop
from speedmpc.mpc.simulation.following import run_following_metrics
from speedmpc.scenarios.lead import LeadMeasurement
from speedmpc.scenarios.scenario import bundled_maneuver_names, load_scenario, parse_scenario


def _maneuver(name: str, **mpc):
    scenario = load_scenario(name)
    raw = dict(scenario.raw)
    raw["controllers"] = {"mpc": {**raw["controllers"]["mpc"], **mpc}}
    return parse_scenario(raw, scenario.path)


def _observation(scenario, model, gap: float, lead_speed: float, lead_accel: float, speed: float = 20.0):
    op = cruise_point(model, speed)
    preview = scenario.case.preview(0.0, 0.0, speed, 0.2, 20)
    return Observation(0.0, np.array([0.0, speed, op.load]), op.gear, (op.load, 0.0), preview, 0.0,
                       LeadMeasurement(gap, lead_speed, lead_accel))


def test_lead_parameters_against_their_definition():
    scenario = _maneuver("acc_lead_brake_3")
    model = build_vehicle(scenario.vehicle)
    settings, fallback = mpc_settings(scenario, model)
    controller = MPCController(model, settings, fallback)
    observation = _observation(scenario, model, gap=25.0, lead_speed=18.0, lead_accel=-2.0)
    p = controller.problem.layout.unpack(controller.compiled.parameters(observation))
    ts, n = settings.sample_time, settings.horizon
    # the lead's speed: its acceleration decays with exp(-t / tau), the speed held at 0 and above
    speed, expected = 18.0, [18.0]
    for k in range(n):
        speed = max(speed + ts * -2.0 * math.exp(-k * ts / settings.lead_accel_decay), 0.0)
        expected.append(speed)
    np.testing.assert_allclose(p["v_lead"], expected, rtol=1e-12)
    assert p["gap0"][0] == 25.0
    shortfall = settings.standstill_gap + settings.time_gap * 20.0 - 25.0
    travelled = np.concatenate([[0.0], np.cumsum(0.5 * ts * (np.array(expected[:-1]) + expected[1:]))])
    linear = shortfall * np.clip(1.0 - np.arange(n + 1) * ts / settings.gap_recovery_time, 0.0, None)
    np.testing.assert_allclose(p["gap_allowance"], np.maximum(linear, np.maximum(shortfall - travelled, 0.0)),
                               atol=1e-12)
    # the reference: the set speed, at most the lead's speed less the shortfall opened over the recovery time,
    # then rate-limited to 0.9 of the comfort limits from the measured speed (the documented shaping)
    ref = np.minimum(scenario.case.speed_ref(0.0), np.array(expected) - shortfall / settings.gap_recovery_time)
    up, down = 0.9 * settings.comfort.accel * ts, 0.9 * settings.comfort.decel * ts
    for k in range(n - 1, -1, -1):
        ref[k] = min(ref[k], ref[k + 1] + down)
    ref[0] = 20.0
    for k in range(1, n + 1):
        ref[k] = min(max(ref[k], ref[k - 1] - down), ref[k - 1] + up)
    np.testing.assert_allclose(p["v_ref"], ref, atol=1e-12)
    # the acceleration under the effort applied last: one stage of the prediction in Python
    x = np.array(controller.problem.stage(observation.state[1:], p["effort_prev"][0],
                                          [p["grade"][0], p["wind"][0], 0.0], [p["schedule"][0], p["gear"][0]])[0])
    assert p["accel_hold"][0] == pytest.approx((float(x.ravel()[0]) - 20.0) / ts, abs=1e-9)


def test_without_a_lead_the_gap_rows_stay_inactive():
    scenario = load_scenario("car_steps")
    model = build_vehicle(scenario.vehicle)
    settings, fallback = mpc_settings(scenario, model)
    case = dataclasses.replace(scenario.case, duration=20.0)
    follower = RecordingMPC(model, dataclasses.replace(settings, follow_lead=True), fallback)
    following = run_closed_loop(model, follower, case)
    assert following.metrics["fallbacks"] == 0 and following.metrics["rms_speed_error_mps"] < 3.0
    kinds = np.array(follower.problem.row_kinds)
    for observation, _ in follower.log[::10]:
        follower.compiled.step(observation)
        p, plan = follower.compiled.last_parameters(), follower.compiled.plan()
        rows = np.array(follower.problem.rows(plan, p)).ravel()
        assert np.all(rows[np.isin(kinds, ("gap", "safe_gap"))] < -1e3)  # slack exactly 0


@pytest.fixture(scope="module")
def cut_in(tmp_path_factory):
    scenario = _maneuver("acc_cut_in")
    model = build_vehicle(scenario.vehicle)
    settings, fallback = mpc_settings(scenario, model)
    python = RecordingMPC(model, settings, fallback)
    result = run_closed_loop(model, python, scenario.case)
    return scenario, model, settings, fallback, python, result, tmp_path_factory


def test_the_c_export_follows_as_the_python_controller(cut_in):
    scenario, _, settings, _, python, _, tmp = cut_in
    directory = tmp.mktemp("acc_export") / "acc"
    export_c(scenario, directory)
    build_export(directory, "all")
    log = python.log
    replay = replay_in_c(directory, [o for o, _ in log], settings.horizon)
    commands = np.array([[c.throttle, c.brake] for _, c in log])
    assert all(c.fallback == "" for _, c in log)
    assert np.array_equal(np.column_stack([replay["throttle"], replay["brake"]]), commands)


def test_the_step_equals_ipopt_while_following(cut_in):
    scenario, model, settings, fallback, python, _, _ = cut_in
    ipopt = MPCController(model, dataclasses.replace(settings, solver="ipopt", max_iter=200), fallback)
    ipopt.reset()
    worst = 0.0
    for observation, command in python.log[40:75]:  # the cut-in at 10 s and the following seconds
        reference = ipopt.step(observation)
        assert reference.status == "ok"
        worst = max(worst, abs((reference.throttle - reference.brake) - (command.throttle - command.brake)))
    assert worst < 1e-3, worst


def test_cut_in_is_followed_at_the_desired_gap(cut_in):
    _, _, settings, _, _, result, _ = cut_in
    s = result.series
    late = s["t"] > 35.0
    np.testing.assert_allclose(s["gap"][late], settings.standstill_gap + settings.time_gap * s["v"][late], atol=0.5)


@pytest.mark.parametrize("name", bundled_maneuver_names())
def test_every_maneuver_without_collision_or_fallback(name):
    scenario = load_scenario(name)
    model = build_vehicle(scenario.vehicle)
    result = run_closed_loop(model, build_controller(scenario, model, "mpc"), scenario.case)
    metrics = run_following_metrics(result.series)
    assert metrics["collisions"] == 0 and metrics["min_gap_m"] > 2.0, metrics
    assert result.metrics["fallbacks"] == 0 and result.metrics["deadline_misses"] == 0
    # the SQP converges at most samples (at rest behind a stopped lead it ran to its cap at 162 of 226)
    capped = np.count_nonzero(result.series["solver_status"] != OK)
    assert capped <= 0.15 * len(result.series["t"]), capped


def test_at_rest_the_gap_allowance_has_the_standstill_tolerance():
    scenario = _maneuver("acc_lead_brake_5")
    model = build_vehicle(scenario.vehicle)
    settings, fallback = mpc_settings(scenario, model)
    controller = MPCController(model, settings, fallback)
    preview = scenario.case.preview(30.0, 300.0, 0.0, 0.2, settings.horizon)
    for speed, tolerance in ((0.0, STANDSTILL_GAP_TOLERANCE), (0.5, 0.0)):
        observation = Observation(30.0, np.array([300.0, speed, 0.0]), 1, (0.0, 0.2), preview, 0.0,
                                  LeadMeasurement(2.2, 0.0, 0.0))
        p = controller.problem.layout.unpack(controller.compiled.parameters(observation))
        # behind the stopped lead the shortfall stays allowed (its travel cannot open the gap); at rest
        # the tolerance for the prediction's creep comes on top
        shortfall = settings.standstill_gap + settings.time_gap * speed - 2.2
        np.testing.assert_allclose(p["gap_allowance"], shortfall + tolerance, rtol=1e-12)


def test_brake_rows_against_their_definition():
    scenario = _maneuver("acc_grade_down")
    model = build_vehicle(scenario.vehicle)
    settings, fallback = mpc_settings(scenario, model)
    problem = MPCController(model, settings, fallback).problem
    n = settings.horizon
    rng = np.random.default_rng(3)
    efforts = rng.uniform(-1.0, 1.0, n)
    p = np.zeros(problem.layout.size)
    layout = problem.layout
    p[layout.slice("grade")] = rng.uniform(-0.1, 0.1, n)
    p[layout.slice("x0")] = [15.0, 0.2]
    rows = np.array(problem.rows(efforts, p)).ravel()
    brake = np.array([kind == "brake_decel" for kind in problem.row_kinds])
    pedal = model.params.brakes.max_force / model.params.body.mass
    expected = -pedal * efforts + 9.81 * p[layout.slice("grade")] - PEDAL_DECEL
    np.testing.assert_allclose(rows[brake], expected, rtol=1e-12, atol=1e-12)


def test_acc_cli_rejects_an_unknown_maneuver_in_one_line(capsys, tmp_path):
    assert main(["acc", "--maneuvers", "nowhere", "--out", str(tmp_path / "acc")]) == 2
    err = capsys.readouterr().err.strip()
    assert "nowhere" in err and "\n" not in err and not (tmp_path / "acc").exists()


def test_acc_cli_writes_the_study(capsys, tmp_path):
    out = tmp_path / "acc"
    assert main(["acc", "--maneuvers", "acc_cut_in", "--no-platoon", "--out", str(out)]) == 0
    study = json.loads((out / "acc.json").read_text())
    rows = study["maneuvers"]["acc_cut_in"]["controllers"]
    assert set(rows) == {"mpc", "acc", "sumo_acc"}
    for row in rows.values():
        assert {"collisions", "takeover_requests", "envelope_violations", "min_gap_m", "min_time_gap_s",
                "min_ttc_s", "required_decel_mps2", "fallbacks", "not_ok_samples"} <= set(row)
        assert row["collisions"] == 0
    assert (out / "acc_cut_in.png").stat().st_size > 0 and "acc_cut_in" in (out / "acc.md").read_text()
