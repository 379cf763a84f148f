"""Nonlinear MPC: comfort, tracking, preview, optimality, solver agreement and fallbacks."""

import math

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from speedmpc.models.constants import KMH
from speedmpc.models.simulate import Profile
from speedmpc.models.trim import acceleration, cruise_point
from speedmpc.mpc.controllers.base import Observation
from speedmpc.mpc.controllers.nmpc.controller import MPCController, MPCSettings, build_problem, compiled_step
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


def _observations(model):
    """Observations at a few states of a step-and-hill drive (start, before, in and after a step)."""
    case = DrivingCase(30.0, STEP, grade=HILL, speed0=80 * KMH)
    out = []
    for t, v, load in ((0.0, 80 * KMH, cruise_point(model, 80 * KMH).load), (3.5, 79 * KMH, 0.6),
                       (5.5, 85 * KMH, 0.9), (20.0, 100 * KMH, 0.3)):
        gear = cruise_point(model, v).gear
        out.append(Observation(t, np.array([10 * t, v, load]), gear, (load, 0.0), case.preview(t, 10 * t, v, 0.2, 20)))
    return out


@pytest.fixture(scope="module")
def converged(car):
    """The SQP step (tight tolerance, cold start) and IPOPT on the same parameters, per instance."""
    settings = MPCSettings(solver="sqp", tolerance=1e-9, max_iter=200)
    problem, step = compiled_step(car, settings)
    reference, bounds = problem.reference_solver(), problem.reference_bounds()
    out = []
    for observation in _observations(car):
        step.reset()
        result = step.step(observation)
        p, plan = step.last_parameters(), step.plan()
        rows = np.array(problem.rows(plan, p)).ravel()
        solution = reference(x0=np.concatenate([plan, np.maximum(rows, 0.0)]), p=p, **bounds)
        out.append((result, p, plan, solution, reference.stats()))
    return problem, out


def test_sqp_equals_ipopt_on_the_same_problem(converged):
    """IPOPT (exact Hessian, explicit slacks) started from the SQP plan: the same applied effort
    (1e-6) at the cruise, before, inside and after a reference step, and never a merit lower than
    the SQP's by more than 1e-6 of it. The whole plan agrees to 1e-3 at the cruise and the
    settled instances; inside the step the problem is not convex, and IPOPT may move the plan's
    later efforts to another local minimum (not a lower one)."""
    problem, runs = converged
    for index, (result, p, plan, solution, stats) in enumerate(runs):
        assert result.status == "Solve_Succeeded" and stats["success"], (result.status, stats["return_status"])
        efforts = np.array(solution["x"]).ravel()[: problem.horizon]
        assert abs(efforts[0] - plan[0]) < 1e-6
        assert problem.merit(plan, p) <= problem.merit(efforts, p) + 1e-6 * max(1.0, problem.merit(plan, p))
        if index in (0, 3):
            assert np.max(np.abs(efforts - plan)) < 1e-3


def test_ipopt_solution_satisfies_the_kkt_conditions(converged):
    """Stationarity of the Lagrangian, from CasADi's derivatives of the problem, with IPOPT's multipliers."""
    problem, runs = converged
    n, m = problem.horizon, problem.n_c
    E, S, P = ca.SX.sym("e", n), ca.SX.sym("s", m), ca.SX.sym("p", problem.layout.size)
    f = ca.sumsqr(problem.residuals(E, P)) + ca.dot(ca.DM(problem.rho1), S) + ca.dot(ca.DM(problem.rho2), S * S)
    g = problem.rows(E, P) - S
    z = ca.vertcat(E, S)
    derivatives = ca.Function("d", [z, P], [ca.gradient(f, z), ca.jacobian(g, z), g])
    bounds = problem.reference_bounds()
    for _, p, _, solution, _ in runs:
        zv, lam_g, lam_x = (np.array(solution[k]).ravel() for k in ("x", "lam_g", "lam_x"))
        grad, jac, gv = (np.array(v) for v in derivatives(zv, p))
        stationarity = grad.ravel() + jac.T @ lam_g + lam_x
        assert np.max(np.abs(stationarity)) < 1e-6 * max(1.0, np.max(np.abs(grad)))
        assert np.all(gv.ravel() <= 1e-8) and np.all(lam_g >= -1e-8)
        assert np.max(np.abs(lam_g * np.minimum(np.abs(gv.ravel()), 1.0))) < 1e-6  # complementarity
        assert np.all(zv >= bounds["lbx"] - 1e-9) and np.all(zv <= bounds["ubx"] + 1e-9)


def test_no_feasible_perturbation_of_the_sqp_plan_lowers_the_merit(converged):
    problem, runs = converged
    rng = np.random.default_rng(7)
    for _, p, plan, _, _ in runs:
        best = problem.merit(plan, p)
        for _ in range(20):
            trial = np.clip(plan + 1e-3 * rng.standard_normal(problem.horizon), -1.0, 1.0)
            assert problem.merit(trial, p) >= best - 1e-9


def test_slacks_are_zero_and_the_plan_is_the_penalty_free_optimum_when_no_limit_binds(car):
    """At a steady cruise no comfort limit is near: the soft rows are strictly satisfied, so their
    slacks max(c, 0) are exactly zero, and the plan equals the optimum of the problem without them."""
    problem, step = compiled_step(car, MPCSettings(solver="sqp", tolerance=1e-10, max_iter=200))
    op = cruise_point(car, 80 * KMH)
    case = DrivingCase(10.0, Profile.constant(82 * KMH), speed0=80 * KMH)
    observation = Observation(0.0, np.array([0.0, 80 * KMH, op.load]), op.gear, (op.load, 0.0),
                              case.preview(0.0, 0.0, 80 * KMH, 0.2, 20))
    assert step.step(observation).status == "Solve_Succeeded"
    p, plan = step.last_parameters(), step.plan()
    rows = np.array(problem.rows(plan, p)).ravel()
    comfort = np.array([kind != "brake" for kind in problem.row_kinds])
    assert np.all(rows[comfort] < 0.0) and np.all(np.maximum(rows, 0.0)[comfort] == 0.0)
    assert np.all(plan > 0.0)  # no brake row binds either
    E = ca.SX.sym("e", problem.horizon)
    free = ca.nlpsol("free", "ipopt", {"x": E, "f": ca.sumsqr(problem.residuals(E, p))},
                     {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-12, "ipopt.sb": "yes"})
    optimum = np.array(free(x0=plan, lbx=-1.0, ubx=1.0)["x"]).ravel()
    assert np.max(np.abs(optimum - plan)) < 1e-5


def test_rti_split_in_prepare_and_feedback_gives_the_step_s_commands(car):
    """Calling speedmpc_prepare then speedmpc_feedback on one workspace gives, bit for bit, the
    commands of speedmpc_step on another fed the same observations."""
    settings = MPCSettings(solver="rti")
    _, whole = compiled_step(car, settings)
    _, split = compiled_step(car, settings)
    whole.reset()
    split.reset()
    for observation in _observations(car):
        one = whole.step(observation)
        split.prepare(observation)
        two = split.feedback(observation)
        assert (two.throttle, two.brake, two.status) == (one.throttle, one.brake, one.status)


def test_the_c_merit_equals_the_problem_s_merit(car):
    """speedmpc_evaluate (C, generated stage map) and SpeedTrackingProblem.merit (CasADi) agree on
    the plans of the step and on perturbed ones."""
    problem, step = compiled_step(car, MPCSettings())
    rng = np.random.default_rng(3)
    for observation in _observations(car):
        step.reset()
        step.step(observation)
        p, plan = step.last_parameters(), step.plan()
        for efforts in (plan, np.clip(plan + 0.2 * rng.standard_normal(plan.size), -1.0, 1.0)):
            value, speeds = step.evaluate(p, efforts)
            assert value == pytest.approx(problem.merit(efforts, p), rel=1e-12, abs=1e-12)
            assert np.allclose(speeds, np.array(problem.rollout(efforts, p)).ravel(), rtol=0, atol=1e-12)


def test_rti_feedback_is_a_small_part_of_the_step_and_tracks(car, car_pi):
    controller = _mpc(car, car_pi, solver="rti")
    outputs = []
    step = controller.compiled.step

    def recording(observation):
        outputs.append(step(observation))
        return outputs[-1]

    controller.compiled.step = recording
    r = run_closed_loop(car, controller, DrivingCase(20.0, STEP, speed0=80 * KMH))
    assert r.metrics["fallbacks"] == 0 and r.metrics["deadline_misses"] == 0
    assert all(o.iterations == 1 for o in outputs)  # one prepared iteration, then the feedback
    feedback = np.median([o.feedback_time for o in outputs])
    prepare = np.median([o.prepare_time for o in outputs])
    assert feedback < prepare / 2
    settled = r.t >= 12.0
    assert np.max(np.abs(r.v[settled] - r.v_ref[settled])) < 0.5


def test_a_capped_solve_applies_its_last_iterate_and_is_counted(car, car_pi):
    """At the iteration cap the last iterate (inside the box, no worse than the warm start) is
    applied with the cap's status: every such sample is counted, none is silent."""
    controller = _mpc(car, car_pi, solver="sqp", max_iter=1, tolerance=1e-12)
    r = run_closed_loop(car, controller, DrivingCase(6.0, STEP, speed0=80 * KMH))
    assert r.success and len(r.t) == 31
    capped = r.solver_status == "Maximum_Iterations_Exceeded"
    assert np.count_nonzero(capped) >= 25 and set(r.solver_status[~capped]) <= {"ok"}
    assert r.metrics["fallbacks"] == 0
    assert np.all((r.throttle >= 0) & (r.throttle <= 1))


def test_a_tiny_time_budget_gives_counted_deadline_misses_and_no_unchecked_command(car, car_pi):
    controller = _mpc(car, car_pi, solver="sqp", deadline_ms=1e-6)
    r = run_closed_loop(car, controller, DrivingCase(4.0, STEP, speed0=80 * KMH))
    assert r.success
    assert r.metrics["deadline_misses"] == len(r.t)
    assert set(r.solver_status) == {"Deadline_Reached"}
    assert r.metrics["fallbacks"] == len(r.t)  # no QP finished: nothing of this step is applied
    assert np.all(r.series["fallback"])


def test_nan_preview_is_rejected_and_falls_back(car, car_pi):
    controller = _mpc(car, car_pi, solver="sqp")
    case = DrivingCase(2.0, Profile((0.0, 1.0), (80 * KMH, math.nan)), speed0=80 * KMH)
    r = run_closed_loop(car, controller, case)
    assert "invalid_input" in set(r.solver_status)
    assert r.metrics["fallbacks"] == np.count_nonzero(r.solver_status == "invalid_input")


@pytest.mark.parametrize("field, value", [("horizon", 0), ("solver", "acados"), ("sample_time", -0.1),
                                          ("w_rate", -1.0), ("deadline_ms", -1.0), ("w_slack_l1", -1.0)])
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


def test_problem_rows_are_linear_in_the_trajectory_and_layout_round_trips(car):
    problem = build_problem(car, MPCSettings(horizon=7))
    layout = problem.layout
    assert layout.size == 2 + 1 + 1 + 1 + 8 + 7 + 7 + 8 + 7 + 1 + 8 + 8 + 1
    p = np.arange(layout.size, dtype=float)
    assert np.array_equal(layout.pack(**layout.unpack(p)), p)
    with pytest.raises(ValueError, match="missing or unknown"):
        layout.pack(x0=[1.0, 2.0])


def test_sqp_on_the_car_steps_drive_needs_no_fallback():
    """Reference steps 80 -> 100 -> 70 -> 90 km/h: the soft comfort limits switch on and off along
    the horizon at every step. No sample falls back; the Gauss-Newton iterations converge linearly
    where the speed error is large, and at most 3 % of the samples end at the iteration cap (their
    last iterate applied and counted)."""
    from speedmpc.models.dynamics import build_vehicle
    from speedmpc.mpc.controllers.registry import mpc_settings
    from speedmpc.scenarios.scenario import load_scenario

    scenario = load_scenario("car_steps")
    model = build_vehicle(scenario.vehicle)
    settings, fallback = mpc_settings(scenario, model)
    assert settings.solver == "sqp"
    controller = MPCController(model, settings, fallback)
    result = run_closed_loop(model, controller, scenario.case)
    assert result.success and result.metrics["fallbacks"] == 0 and controller.failures == 0
    statuses = result.series["solver_status"]
    assert set(statuses) <= {"ok", "Maximum_Iterations_Exceeded"}
    assert np.count_nonzero(statuses != "ok") <= 0.03 * len(statuses)
