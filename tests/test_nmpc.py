"""Nonlinear MPC: comfort, tracking, preview, optimality, solver agreement and fallbacks."""

import math

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from speedmpc.models.constants import KMH
from speedmpc.models.simulate import Profile
from speedmpc.models.trim import acceleration, cruise_point
from speedmpc.mpc.controllers.nmpc.controller import MPCController, MPCSettings, SpeedTrackingOCP
from speedmpc.mpc.controllers.pi.controller import PIController
from speedmpc.mpc.controllers.pi.tuning import tune_pi
from speedmpc.mpc.simulation.closed_loop import run_closed_loop
from speedmpc.scenarios.case import ComfortLimits, DrivingCase

COMFORT_TOLERANCE = 0.1
"""m/s²: the soft comfort limits are penalties, and the plant's discrete gears are not the
MPC's smooth model; this is how far the plant's acceleration may exceed them."""

STEP = Profile((0.0, 5.0, 5.01), (80 * KMH, 80 * KMH, 100 * KMH))
HILL_START = 400.0
HILL = Profile((0.0, HILL_START, HILL_START + 10.0, 900.0, 960.0),
               (0.0, 0.0, math.atan(0.05), math.atan(0.05), 0.0))


@pytest.fixture(scope="module")
def car_pi(car):
    return tune_pi(car, 80 * KMH, crossover=0.5, phase_margin=60.0, sample_time=0.2).settings


def _mpc(model, fallback, **settings):
    return MPCController(model, MPCSettings(**settings), fallback)


def test_speed_step_respects_comfort_and_tracks(car, car_pi):
    case = DrivingCase(30.0, STEP, speed0=80 * KMH)
    r = run_closed_loop(car, _mpc(car, car_pi, solver="sqp"), case)
    assert r.metrics["fallbacks"] == 0
    comfort = MPCSettings().comfort
    assert np.all(r.a <= comfort.accel + COMFORT_TOLERANCE)
    assert np.all(r.a >= -comfort.decel - COMFORT_TOLERANCE)
    settled = r.t >= 15.0
    assert np.max(np.abs(r.v[settled] - r.v_ref[settled])) < 0.3  # m/s, 10 s after the step
    assert r.v.max() < 100 * KMH + 1.0  # no large overshoot


@pytest.fixture(scope="module")
def hill_runs(car, car_pi):
    case = DrivingCase(70.0, Profile.constant(80 * KMH), grade=HILL, speed0=80 * KMH)
    runs = {
        "preview": run_closed_loop(car, _mpc(car, car_pi, solver="sqp"), case),
        "no_preview": run_closed_loop(car, _mpc(car, car_pi, solver="sqp", grade_preview=False), case),
        "pi": run_closed_loop(car, PIController(car, tune_pi(car, 80 * KMH, sample_time=0.1).settings), case),
    }
    return case, runs


def test_hill_preview_tracks_better_than_pi(hill_runs):
    _, runs = hill_runs
    assert runs["preview"].metrics["fallbacks"] == 0
    assert runs["preview"].metrics["rms_speed_error_mps"] < runs["pi"].metrics["rms_speed_error_mps"]
    assert runs["preview"].metrics["rms_speed_error_mps"] < runs["no_preview"].metrics["rms_speed_error_mps"]
    assert runs["preview"].metrics["max_speed_error_mps"] < 1.0


def test_preview_reacts_before_the_grade_starts(hill_runs, car):
    case, runs = hill_runs
    cruise = cruise_point(car, 80 * KMH).load
    for label, expect_early in (("preview", True), ("no_preview", False)):
        r = runs[label]
        t_grade = np.interp(HILL_START, r.s, r.t)
        before = (r.t > t_grade - 2.0) & (r.t < t_grade - 0.2)
        rise = np.max(r.throttle[before]) - cruise
        if expect_early:
            assert rise > 0.05, f"{label}: throttle rose only {rise:.3f} before the grade"
        else:
            assert abs(rise) < 1e-3, f"{label}: throttle moved {rise:.3f} before the grade"


def test_flat_road_settles_at_the_force_balance(car, car_pi):
    case = DrivingCase(40.0, Profile.constant(90 * KMH), speed0=80 * KMH)
    r = run_closed_loop(car, _mpc(car, car_pi, solver="sqp"), case)
    settled = r.t >= 30.0
    assert np.max(np.abs(r.v[settled] - 90 * KMH)) < 0.02
    gear = int(r.gear[-1])
    assert np.all(r.gear[settled] == gear)
    load = brentq(lambda u: acceleration(car, 90 * KMH, u, gear), 0.0, 1.0, xtol=1e-12)
    np.testing.assert_allclose(r.throttle[settled], load, atol=2e-3)


def _instances(model):
    """OCP parameter vectors at a few states of a step-and-hill drive."""
    case = DrivingCase(30.0, STEP, grade=HILL, speed0=80 * KMH)
    op = cruise_point(model, 80 * KMH)
    out = []
    for t, v, load in ((0.0, 80 * KMH, op.load), (3.5, 79 * KMH, 0.6), (5.5, 85 * KMH, 0.9), (20.0, 100 * KMH, 0.3)):
        gear = cruise_point(model, v).gear
        out.append((np.array([v, load]), np.array([load, 0.0]), gear, case.preview(t, 10 * t, v, 0.2, 20)))
    return out


def _parameters(ocp, x0, u0, gear, preview):
    return ocp.parameters(x0, u0, 0.0, gear, preview, np.full(ocp.settings.horizon, u0[0]))


def test_ipopt_solution_satisfies_kkt_conditions(car):
    ocp = SpeedTrackingOCP(car, MPCSettings(solver="ipopt", tolerance=1e-8, shape_reference=False))
    w, p = ca.SX.sym("w", ocp.n_w), ca.SX.sym("p", ocp.n_p)
    nlp = ca.Function("nlp", [ocp.nlp["x"], ocp.nlp["p"]], [ocp.nlp["f"], ocp.nlp["g"]])
    f, g = nlp(w, p)
    derivatives = ca.Function("derivatives", [w, p], [ca.gradient(f, w), ca.jacobian(g, w), g])
    for x0, u0, gear, preview in _instances(car):
        params = _parameters(ocp, x0, u0, gear, preview)
        sol = ocp.solve(params, ocp.initial_guess(params, x0, u0))
        assert sol.success, sol.status
        grad, jac, gval = (np.array(v) for v in derivatives(sol.raw["w"], params))
        lam_g, lam_x = sol.raw["lam_g"], sol.raw["lam_x"]
        stationarity = grad.ravel() + jac.T @ lam_g + lam_x
        assert np.max(np.abs(stationarity)) < 1e-5 * max(1.0, np.max(np.abs(grad)))
        assert np.max(np.abs(gval.ravel() - ocp.bounds["lbg"])) < 1e-8  # shooting gaps closed
        lbx, ubx, wv = ocp.bounds["lbx"], ocp.bounds["ubx"], sol.raw["w"]
        assert np.all(wv >= lbx - 1e-8) and np.all(wv <= ubx + 1e-8)
        # complementarity: multiplier times distance to its bound vanishes
        distance = np.minimum(np.abs(wv - lbx), np.abs(wv - ubx))
        assert np.max(np.abs(lam_x) * np.minimum(distance, 1.0)) < 1e-6


def test_ipopt_and_sqp_give_the_same_commands(car):
    ipopt = SpeedTrackingOCP(car, MPCSettings(solver="ipopt", tolerance=1e-10, shape_reference=False))
    sqp = SpeedTrackingOCP(car, MPCSettings(solver="sqp", tolerance=1e-8, dual_tolerance=1e-6, max_iter=200,
                                            shape_reference=False))
    for x0, u0, gear, preview in _instances(car):
        params = _parameters(ipopt, x0, u0, gear, preview)
        a = ipopt.solve(params, ipopt.initial_guess(params, x0, u0))
        b = sqp.solve(params, sqp.initial_guess(params, x0, u0))
        # at 1e-10 IPOPT works at the limit of double precision on these problems: rounding-level
        # changes of the model decide whether it meets the tolerance or stops on a search
        # direction below machine precision; the agreement below is what is tested
        assert b.success and (a.success or a.status == "Search_Direction_Becomes_Too_Small"), (a.status, b.status)
        assert np.max(np.abs(a.inputs - b.inputs)) < 1e-4
        assert a.raw["f"] == pytest.approx(b.raw["f"], rel=1e-6, abs=1e-7)


def test_rti_stays_within_its_iteration_caps_and_tracks(car, car_pi):
    controller = _mpc(car, car_pi, solver="rti", rti_iterations=3, qp_max_iter=100)
    counts = []
    solve = controller.ocp.solve

    def counting(*args):
        solution = solve(*args)
        counts.append(solution.iterations)
        return solution

    controller.ocp.solve = counting
    r = run_closed_loop(car, controller, DrivingCase(20.0, STEP, speed0=80 * KMH))
    assert r.metrics["fallbacks"] <= 0.1 * len(r.t)  # unusable iterates are replaced and counted
    assert r.metrics["fallbacks"] == sum(status != "ok" for status in r.solver_status)
    assert max(counts) <= 3
    settled = r.t >= 12.0
    assert np.max(np.abs(r.v[settled] - r.v_ref[settled])) < 0.5


def test_forced_solver_failure_falls_back_and_is_counted(car, car_pi):
    controller = _mpc(car, car_pi, solver="ipopt", max_iter=1)  # IPOPT cannot converge in 1 iteration
    case = DrivingCase(6.0, STEP, speed0=80 * KMH)
    r = run_closed_loop(car, controller, case)
    assert r.success and len(r.t) == 31
    assert r.metrics["fallbacks"] == len(r.t)
    assert set(r.solver_status) == {"Maximum_Iterations_Exceeded"}
    assert np.all((r.throttle >= 0) & (r.throttle <= 1))


def _failing_after(controller, first_failure, failures):
    """Make the controller's solver fail (status checked, plan kept) on a window of calls."""
    solve = controller.ocp.solve
    calls = {"n": 0}

    def failing(params, guess, lam_x=None, lam_g=None):
        calls["n"] += 1
        solution = solve(params, guess, lam_x, lam_g)
        if first_failure <= calls["n"] < first_failure + failures:
            solution.success, solution.status = False, "Injected_Failure"
        return solution

    controller.ocp.solve = failing


def test_failure_window_uses_shifted_plan_then_pi(car, car_pi):
    controller = _mpc(car, car_pi, solver="sqp", horizon=10)
    _failing_after(controller, 5, 20)
    commands = []
    step = controller.step

    def recording(observation):
        command = step(observation)
        commands.append(command)
        return command

    controller.step = recording
    r = run_closed_loop(car, controller, DrivingCase(8.0, STEP, speed0=80 * KMH))
    assert r.success and len(r.t) == 41
    assert np.count_nonzero(r.series["fallback"]) == r.metrics["fallbacks"] == 20
    assert list(r.solver_status[4:24]) == ["Injected_Failure"] * 20
    assert np.all(r.solver_status[24:] == "ok")
    kinds = [c.fallback for c in commands[4:24]]
    assert kinds == ["shifted_plan"] * 9 + ["pi"] * 11  # the plan covers N - 1 more samples
    # the shifted plan applies the inputs the last good plan had for those samples
    assert all(0.0 <= c.throttle <= 1.0 and 0.0 <= c.brake <= 1.0 for c in commands)


def test_nan_preview_is_rejected_and_falls_back(car, car_pi):
    controller = _mpc(car, car_pi, solver="sqp")
    case = DrivingCase(2.0, Profile((0.0, 1.0), (80 * KMH, math.nan)), speed0=80 * KMH)
    r = run_closed_loop(car, controller, case)
    assert "invalid_input" in set(r.solver_status)
    assert r.metrics["fallbacks"] == np.count_nonzero(r.solver_status == "invalid_input")


@pytest.mark.parametrize("field, value", [("horizon", 0), ("solver", "acados"), ("sample_time", -0.1),
                                          ("w_rate", -1.0), ("dual_tolerance", 0.0)])
def test_bad_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"MPCSettings: {field} = "):
        MPCSettings(**{field: value})


def test_comfort_limits_reject_non_positive_values():
    with pytest.raises(ValueError, match="ComfortLimits: decel = -1"):
        ComfortLimits(2.0, -1.0)


def test_speed_limit_constraint_holds_the_limit(car, car_pi):
    limit = Profile((0.0, 150.0), (200 * KMH, 90 * KMH))  # a 90 km/h zone from 150 m on
    case = DrivingCase(25.0, Profile.constant(100 * KMH), speed0=100 * KMH, speed_limit=limit)
    limited = run_closed_loop(car, _mpc(car, car_pi, solver="sqp", speed_limit=True), case)
    free = run_closed_loop(car, _mpc(car, car_pi, solver="sqp"), case)
    in_zone = limited.s > 250.0  # well inside the zone
    assert np.max(limited.v[in_zone]) < 90 * KMH + 0.2
    assert np.min(free.v[free.s > 250.0]) > 99 * KMH  # without the constraint it ignores the zone
    # it slows down before the zone starts: the limit is previewed along the horizon
    assert np.interp(150.0, limited.s, limited.v) < 90 * KMH + 0.5


def test_energy_term_trades_tracking_for_fuel(car, car_pi):
    case = DrivingCase(50.0, Profile.constant(80 * KMH), grade=HILL, speed0=80 * KMH)
    plain = run_closed_loop(car, _mpc(car, car_pi, solver="sqp"), case)
    frugal = run_closed_loop(car, _mpc(car, car_pi, solver="sqp", w_fuel=2e4), case)
    assert frugal.metrics["fuel_l_per_100km"] < plain.metrics["fuel_l_per_100km"]
    assert frugal.metrics["rms_speed_error_mps"] > plain.metrics["rms_speed_error_mps"]


def test_rti_rejects_an_iterate_from_a_failed_qp(car):
    # one QP iteration cannot solve the QP: the capped SQP returns an iterate outside the
    # input bounds, which must be reported as a failure, not applied
    ocp = SpeedTrackingOCP(car, MPCSettings(solver="rti", qp_max_iter=1))
    x0, u0, gear, preview = _instances(car)[1]
    params = _parameters(ocp, x0, u0, gear, preview)
    solution = ocp.solve(params, ocp.initial_guess(params, x0, u0))
    assert not solution.success and solution.status == "Unusable_Iterate"


def test_sqp_converges_at_every_sample_of_the_car_steps_drive():
    """Reference steps 80 -> 100 -> 70 -> 90 km/h: the soft comfort limits switch on and off along
    the horizon at every step. With too few line-search trials the Gauss-Newton iterates cycled
    there to the iteration cap (5 of 501 samples with 3 trials); every sample must now converge."""
    from speedmpc.models.dynamics import build_vehicle
    from speedmpc.mpc.controllers.registry import mpc_settings
    from speedmpc.scenarios.scenario import load_scenario

    scenario = load_scenario("car_steps")
    model = build_vehicle(scenario.vehicle)
    settings, fallback = mpc_settings(scenario, model)
    assert settings.solver == "sqp"
    controller = MPCController(model, settings, fallback)
    result = run_closed_loop(model, controller, scenario.case)
    assert result.success
    assert set(result.series["solver_status"]) == {"ok"}
    assert controller.failures == 0
