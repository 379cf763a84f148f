"""The MPC's optimal control problem set up in do-mpc, solved with do-mpc's default IPOPT options.

The problem is :class:`speedmpc.mpc.controllers.nmpc.problem.SpeedTrackingProblem` (built by
:func:`speedmpc.mpc.controllers.nmpc.controller.build_problem`), stated stage-wise as do-mpc
requires. What is identical: the one-step map (a ``discrete`` do-mpc model whose step is the
problem's own ``stage`` function), the horizon, the parameter vector of each solve (built by the
project's C step from the observation,
:meth:`~speedmpc.mpc.controllers.nmpc.compiled_step.CompiledStep.parameters`), every
cost term and weight, every soft row with its exact L1 (``rho1``) and quadratic (``rho2``)
weight, and the bounds ``-1 ≤ e ≤ 1``.

The stage-wise statement (do-mpc's costs and constraints see one stage ``(x_k, z_k, u_k)`` at a
time, and no constraint reaches the last state):

* states ``x = [v, load, a_prev]`` with ``a_prev`` the acceleration over the previous interval;
  algebraic states ``z = [v_next, load_next]``, the stage map of ``(v, load)`` under the effort
  (the model's algebraic equation), so that the rows of interval ``k`` are rows of stage ``k``;
  the dynamics are ``v⁺ = v_next``, ``load⁺ = load_next``, ``a_prev⁺ = (v_next - v) / Ts``;
* inputs ``u = [e, s_accel, s_decel, s_jerk_up, s_jerk_down, (s_speed_limit), s_brake]``: the
  effort and one explicit slack per soft row of the stage, bounded below by 0;
* the soft rows as do-mpc nonlinear constraints ``c - s ≤ 0``: the acceleration
  ``(v_next - v)/Ts - a_max``, the deceleration ``-(v_next - v)/Ts - d_max``, the jerk
  ``±jerk_on · ((v_next - v)/Ts - a_prev)/Ts - j_max`` (``jerk_on = 0`` before
  :data:`~speedmpc.mpc.controllers.nmpc.problem.JERK_FROM`), the speed limit
  ``v_next - v_lim,k+1`` if enabled, and the brake row ``-e`` (L1 weight ``w_brake``);
* stage cost ``track_on · w_speed (v - v_ref)² + Σ rho1 s + rho2 s²`` (``track_on = 0`` at stage
  0, whose speed is no decision), terminal cost ``w_speed (v_N - v_ref,N)²``, and the effort
  rate as do-mpc's ``rterm`` (``w_rate (e_k - e_{k-1})²`` with ``e_{-1}`` the effort applied last,
  do-mpc's ``u_prev``);
* the engine-load states bounded by :data:`LOAD_BOUNDS`, which no rollout meets (the problem has
  no such bound: single shooting never leaves the physical region);
* the stage parameters as do-mpc time-varying parameters (:data:`STAGE_PARAMETERS`).

At a solution the slacks are ``max(c, 0)``, so the optimum is the problem's; the NLP has one
more state, two algebraic states and 5 or 6 slacks per stage. Solver options are do-mpc's
defaults (IPOPT with MUMPS, tolerance 1e-8, no ``expand``, warm start from the previous
solution) with only the output silenced (``supress_ipopt_output``). :func:`reference_agreement`
checks that the converged plans equal the project's IPOPT reference
(:meth:`~speedmpc.mpc.controllers.nmpc.problem.SpeedTrackingProblem.reference_solver`) on the
same parameter vectors.
"""

from __future__ import annotations

import dataclasses
import time
import warnings

import casadi as ca
import numpy as np

from speedmpc.benchmarks.step_problem import StepProblem, VariantRun, VariantUnavailable, ipopt_plan_differences
from speedmpc.mpc.controllers.nmpc.controller import compiled_step
from speedmpc.mpc.controllers.nmpc.problem import JERK_FROM, ParameterLayout, SpeedTrackingProblem

INSTALL_HINT = "do-mpc is not installed: pip install -e '.[bench]'"
STAGE_PARAMETERS = ("v_ref", "grade", "wind", "payload", "gear", "schedule", "v_lim_next", "jerk_on", "track_on")
"""do-mpc's time-varying parameters of one stage."""
LOAD_BOUNDS = (0.0, 1.5)
"""Bounds of the engine-load states: its physical range [0, 1] loosened (the predicted load's target
reaches 1.0001 at full effort), so that no rollout meets them and the optimum stays the problem's.
Without them IPOPT's iterates leave the physical region on the way and a warm-started solve takes
about ten times the iterations."""
CHECK_STEPS = 8
"""Steps of the replay (spread over it) at which the plans are checked against the IPOPT reference."""


def do_mpc_available() -> bool:
    """Whether do-mpc can be imported here."""
    try:
        _import_do_mpc()
    except VariantUnavailable:
        return False
    return True


def _import_do_mpc():
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # do-mpc warns about its optional extras
            import do_mpc
    except ImportError as exc:
        raise VariantUnavailable(INSTALL_HINT) from exc
    return do_mpc


def _row_value(problem: SpeedTrackingProblem, kind: str, values: np.ndarray) -> float:
    """The one value that all of the problem's soft rows of ``kind`` share in ``values``."""
    chosen = np.asarray(values, dtype=float)[[i for i, k in enumerate(problem.row_kinds) if k == kind]]
    if chosen.size == 0 or np.ptp(chosen) != 0.0:
        raise ValueError(f"DoMPCSpeedTracker: the problem's {kind!r} rows do not share one value ({chosen})")
    return float(chosen[0])


class DoMPCSpeedTracker:
    """The MPC's problem as a do-mpc ``MPC`` (see the module docstring).

    The limits and slack weights are read from the problem's soft rows (their offsets, ``rho1``
    and ``rho2``), the least-squares weights from its ``weights``.

    Parameters
    ----------
    problem : SpeedTrackingProblem
    """

    def __init__(self, problem: SpeedTrackingProblem):
        do_mpc = _import_do_mpc()
        self.problem, self.n = problem, problem.horizon
        ts, w = problem.sample_time, problem.weights
        offset = np.asarray(problem.row_offset, dtype=float).ravel()
        limit = {kind: -_row_value(problem, kind, offset) for kind in ("accel", "decel", "jerk")}
        self.kinds = ("accel", "decel", "jerk_up", "jerk_down", "speed_limit", "brake")
        if "speed_limit" not in problem.row_kinds:
            self.kinds = tuple(kind for kind in self.kinds if kind != "speed_limit")

        model = do_mpc.model.Model("discrete", "SX")
        v, load = model.set_variable("_x", "v"), model.set_variable("_x", "load")
        model.set_variable("_x", "a_prev")
        v_next, load_next = model.set_variable("_z", "v_next"), model.set_variable("_z", "load_next")
        e = model.set_variable("_u", "e")
        for kind in self.kinds:
            model.set_variable("_u", f"s_{kind}")
        q = {name: model.set_variable("_tvp", name) for name in STAGE_PARAMETERS}
        xf = problem.stage(ca.vertcat(v, load), e, ca.vertcat(q["grade"], q["wind"], q["payload"]),
                           ca.vertcat(q["schedule"], q["gear"]))[0]
        model.set_alg("stage", ca.vertcat(v_next, load_next) - xf)
        model.set_rhs("v", v_next)
        model.set_rhs("load", load_next)
        model.set_rhs("a_prev", (v_next - v) / ts)
        model.setup()
        # the rows and costs are stated on the set-up model's variables
        v, a_prev, v_next = model.x["v"], model.x["a_prev"], model.z["v_next"]
        e = model.u["e"]
        slack = {kind: model.u[f"s_{kind}"] for kind in self.kinds}
        q = {name: model.tvp[name] for name in STAGE_PARAMETERS}
        acceleration = (v_next - v) / ts
        jerk = q["jerk_on"] * (acceleration - a_prev) / ts
        rows = {
            "accel": acceleration - limit["accel"],
            "decel": -acceleration - limit["decel"],
            "jerk_up": jerk - limit["jerk"],
            "jerk_down": -jerk - limit["jerk"],
            "speed_limit": v_next - q["v_lim_next"],
            "brake": -e,
        }
        weight_kind = {"jerk_up": "jerk", "jerk_down": "jerk"}
        slack_cost = 0.0
        for kind in self.kinds:
            rho1 = _row_value(problem, weight_kind.get(kind, kind), problem.rho1)
            rho2 = _row_value(problem, weight_kind.get(kind, kind), problem.rho2)
            slack_cost += rho1 * slack[kind] + rho2 * slack[kind] ** 2
        tracking = w.w_speed * (v - q["v_ref"]) ** 2

        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = self.n
        mpc.settings.t_step = ts
        mpc.settings.supress_ipopt_output()
        mpc.set_objective(mterm=tracking, lterm=q["track_on"] * tracking + slack_cost)
        mpc.set_rterm(e=w.w_rate)
        for bound, value in zip(("lower", "upper"), LOAD_BOUNDS):
            mpc.bounds[bound, "_x", "load"] = value
            mpc.bounds[bound, "_z", "load_next"] = value
        mpc.bounds["lower", "_u", "e"] = -1.0
        mpc.bounds["upper", "_u", "e"] = 1.0
        for kind in self.kinds:
            mpc.bounds["lower", "_u", f"s_{kind}"] = 0.0
            mpc.set_nl_cons(kind, rows[kind] - slack[kind], ub=0.0)
        self.template = mpc.get_tvp_template()
        mpc.set_tvp_fun(lambda t_now: self.template)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # do-mpc's own checks call numpy on CasADi symbols
            mpc.setup()
        self.mpc = mpc
        self.started = False

    def set_parameters(self, params: np.ndarray) -> None:
        """Fill the time-varying parameters of all ``N + 1`` stages from the problem's parameter vector."""
        n = self.n
        block = self.problem.layout.unpack(np.asarray(params, dtype=float))
        stage = np.arange(n + 1)

        def per_interval(values):  # intervals 0 .. N-1; stage N has none (its value is unused)
            return np.append(values, values[-1])

        columns = {
            "v_ref": block["v_ref"],
            "grade": per_interval(block["grade"]),
            "wind": per_interval(block["wind"]),
            "payload": np.full(n + 1, block["payload"][0]),
            "gear": np.full(n + 1, block["gear"][0]),
            "schedule": per_interval(block["schedule"]),
            "v_lim_next": per_interval(block["v_lim"][1:]),
            "jerk_on": ((stage >= JERK_FROM) & (stage < n)).astype(float),
            "track_on": (stage >= 1).astype(float),
        }
        table = np.column_stack([columns[name] for name in STAGE_PARAMETERS])
        self.template.master = ca.DM(table.ravel())

    def step(self, params: np.ndarray) -> tuple[float, bool, str, float]:
        """One ``make_step`` on a parameter vector; returns ``(e0, success, IPOPT status, wall time)``.

        The first call starts from the state and the effort held (do-mpc's ``set_initial_guess``);
        later calls warm-start from do-mpc's previous solution, as do-mpc does by default. Only
        ``make_step`` is timed.
        """
        block = self.problem.layout.unpack(np.asarray(params, dtype=float))
        x0 = np.array([block["x0"][0], block["x0"][1], 0.0]).reshape(3, 1)
        u_prev = np.zeros((len(self.kinds) + 1, 1))
        u_prev[0] = block["effort_prev"][0]
        self.set_parameters(params)
        self.mpc.u0 = u_prev
        if not self.started:
            self.mpc.x0 = x0
            self.mpc.z0 = x0[:2]
            self.mpc.set_initial_guess()
            self.started = True
        start = time.perf_counter()
        u0 = self.mpc.make_step(x0)
        elapsed = time.perf_counter() - start
        stats = self.mpc.solver_stats
        return float(np.asarray(u0).ravel()[0]), bool(stats.get("success", False)), str(stats["return_status"]), \
            elapsed

    def plan(self) -> np.ndarray:
        """The efforts of the last solution over the horizon."""
        return np.array([float(uk[0]) for uk in self.mpc.opt_x_num_unscaled["_u", :, 0]])


@dataclasses.dataclass
class DoMPCReplay:
    """What :func:`replay_do_mpc` recorded.

    Attributes
    ----------
    variant : VariantRun
    plans : numpy.ndarray
        ``(steps, N)`` the efforts of each step's solution.
    parameters : numpy.ndarray
        ``(steps, n_p)`` the parameter vector of each solve.
    """

    variant: VariantRun
    plans: np.ndarray
    parameters: np.ndarray


def replay_do_mpc(problem: StepProblem) -> DoMPCReplay:
    """Replay ``problem`` with do-mpc; the timed part is ``MPC.make_step`` only.

    Each step's parameters are those the project's C step builds from the observation. A failed
    solve (IPOPT not ``success``) is counted; do-mpc applies its iterate regardless, and that is
    what is recorded.
    """
    ocp, step = compiled_step(problem.model, dataclasses.replace(problem.settings, solver="sqp"))
    tracker = DoMPCSpeedTracker(ocp)
    times, commands, failed, statuses, plans, parameters = [], [], [], [], [], []
    for observation in problem.observations:
        params = step.parameters(observation)
        e0, success, status, elapsed = tracker.step(params)
        e0 = float(np.clip(e0, -1.0, 1.0))
        times.append(elapsed)
        commands.append((max(e0, 0.0), max(-e0, 0.0)))
        failed.append(not success)
        statuses.append(status)
        plans.append(tracker.plan())
        parameters.append(params)
    variant = VariantRun(np.array(times), np.array(commands), np.array(failed),
                         "do_mpc MPC.make_step only (parameter filling outside the timed part)",
                         status=np.array(statuses))
    return DoMPCReplay(variant, np.array(plans), np.array(parameters))


def reference_agreement(problem: StepProblem, replay: DoMPCReplay, steps) -> dict[int, float]:
    """Largest effort difference between do-mpc's plan and the project's IPOPT reference at ``steps``.

    The reference (:meth:`SpeedTrackingProblem.reference_solver`, tolerance 1e-10) solves each
    step's parameter vector from the efforts do-mpc started from (its previous solution, or the
    effort held before the first): the problem is not convex, and a different start can end in a
    different local minimum. A step where the reference or do-mpc did not succeed maps to NaN.
    """
    slot = ParameterLayout(problem.settings.horizon).slice("effort_prev")

    def guess(step, params):
        return replay.plans[step - 1] if step > 0 else np.full(problem.settings.horizon, params[slot][0])

    return ipopt_plan_differences(problem, replay.parameters, replay.plans, steps, guess, ~replay.variant.failed)


def run_do_mpc(problem: StepProblem) -> VariantRun:
    """The do-mpc variant: :func:`replay_do_mpc`, with the plans checked against the IPOPT reference.

    The check (:func:`reference_agreement` at :data:`CHECK_STEPS` steps spread over the replay)
    is reported as ``max_effort_difference_vs_reference_ipopt`` in the variant's checks.
    """
    replay = replay_do_mpc(problem)
    steps = np.unique(np.linspace(0, problem.steps - 1, min(CHECK_STEPS, problem.steps)).astype(int))
    agreement = reference_agreement(problem, replay, steps)
    values = [value for value in agreement.values() if np.isfinite(value)]
    replay.variant.checks = {
        "max_effort_difference_vs_reference_ipopt": max(values) if values else None,
        "reference_check_steps": [step for step, value in agreement.items() if np.isfinite(value)],
    }
    return replay.variant
