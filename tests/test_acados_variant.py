"""The acados variants: the stage-wise statement reproduces the project's objective; acados replays the benchmark."""

import numpy as np
import pytest

from speedmpc.benchmarks.acados_process import STAGE_PARAMETERS, AugmentedOCP
from speedmpc.benchmarks.acados_variant import (
    ACADOS_VARIANTS,
    check_points,
    project_one_step,
    reference_agreement,
    run_acados,
)
from speedmpc.benchmarks.step_problem import VariantUnavailable
from speedmpc.mpc.controllers.nmpc.controller import MPCSettings, build_problem
from speedmpc.mpc.controllers.nmpc.problem import JERK_FROM, NO_LEAD_GAP, NO_LIMIT


def random_parameters(problem, rng, speed_limit: bool) -> np.ndarray:
    """A parameter vector near a cruise: references, grades and limits that make the soft rows bind."""
    n = problem.horizon
    v0 = rng.uniform(5.0, 30.0)
    return problem.layout.pack(
        x0=[v0, rng.uniform(0.0, 1.0)],
        effort_prev=rng.uniform(-1.0, 1.0),
        payload=rng.uniform(0.0, 400.0),
        gear=rng.integers(1, problem.model.params.n_gears + 1),
        v_ref=v0 + rng.uniform(-8.0, 8.0, n + 1),
        grade=rng.uniform(-0.05, 0.05, n),
        wind=rng.uniform(-5.0, 5.0, n),
        v_lim=v0 + rng.uniform(-3.0, 3.0, n + 1) if speed_limit else NO_LIMIT,
        schedule=rng.uniform(0.0, 1.0, n),
        gap0=NO_LEAD_GAP,  # the benchmark's OCP follows no lead
        v_lead=v0,
        gap_allowance=0.0,
        accel_hold=0.0,
    )


@pytest.mark.parametrize("speed_limit", [False, True])
def test_augmented_statement_reproduces_the_objective(car, speed_limit):
    problem = build_problem(car, MPCSettings(horizon=8, speed_limit=speed_limit))
    formulation = AugmentedOCP(problem)
    rng = np.random.default_rng(3)
    for _ in range(20):
        params = random_parameters(problem, rng, speed_limit)
        efforts = rng.uniform(-1.0, 1.0, problem.horizon)
        merit = problem.merit(efforts, params)
        assert formulation.objective(efforts, params) == pytest.approx(merit, rel=1e-12, abs=1e-9)


def test_augmented_rows_are_read_from_the_problem(car):
    settings = MPCSettings(horizon=6, w_brake=0.3, w_slack=7.0, w_slack_l1=11.0)
    formulation = AugmentedOCP(build_problem(car, settings))
    comfort = settings.comfort
    assert formulation.lh_e == pytest.approx([-comfort.decel, -comfort.jerk])
    assert formulation.uh_e == pytest.approx([comfort.accel, comfort.jerk])
    assert list(formulation.zl) == [11.0, 11.0, 0.3] and list(formulation.Zu) == [14.0, 14.0, 0.0]
    assert formulation.W_0[0, 0] == 0.0 and formulation.W_e[0, 0] == 2.0 * settings.w_speed


def test_stage_parameters_follow_the_layout(car):
    problem = build_problem(car, MPCSettings(horizon=5))
    formulation = AugmentedOCP(problem)
    params = random_parameters(problem, np.random.default_rng(1), False)
    block = problem.layout.unpack(params)
    stage = formulation.stage_parameters(params)
    column = {name: i for i, name in enumerate(STAGE_PARAMETERS)}
    assert stage.shape == (6, len(STAGE_PARAMETERS))
    assert np.array_equal(stage[:5, column["grade"]], block["grade"]) and stage[5, column["grade"]] == 0.0
    assert np.array_equal(stage[:, column["v_ref"]], block["v_ref"])
    assert list(stage[:, column["jerk_on"]]) == [float(k > JERK_FROM) for k in range(6)]
    x0 = formulation.initial_state(params)
    assert list(x0) == [block["x0"][0], block["x0"][1], block["effort_prev"][0], block["x0"][0], 0.0]


def test_one_step_check_points_evaluate_the_project_stage(car):
    problem = build_problem(car, MPCSettings(horizon=4))
    formulation = AugmentedOCP(problem)
    params = np.stack([random_parameters(problem, np.random.default_rng(s), False) for s in range(3)])
    points = check_points(formulation, params)
    values = project_one_step(formulation, points)
    # the augmented model's own dynamics (project CasADi) are the stage function in [v, load]
    own = np.array([np.array(formulation._functions["f"](x, u, p)).ravel() for x, u, p in
                    zip(points["x"], points["u"], points["p"])])
    assert np.max(np.abs(own[:, :2] - values)) <= 1e-14 * np.max(np.abs(values))


@pytest.mark.bench
def test_acados_variants_replay_the_benchmark(car):
    from speedmpc.benchmarks.mpc_step import build_problem as benchmark_problem

    problem = benchmark_problem(car, 20, 4.0)
    try:
        run = run_acados(problem, "sqp")
    except VariantUnavailable as exc:
        pytest.skip(str(exc))
    assert run.one_step_difference <= 1e-13
    assert not run.variant.failed.any() and run.iteration_cap_hits == 0
    assert np.max(np.abs(run.variant.commands - problem.reference_commands)) <= 1e-3
    assert max(reference_agreement(problem, run, [0, problem.steps // 2, problem.steps - 1]).values()) <= 1e-4
    rti = ACADOS_VARIANTS["acados_rti"](problem)
    assert rti.commands.shape == (problem.steps, 2) and np.all(rti.solve_times > 0)
