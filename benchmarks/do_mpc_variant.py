"""The speed-tracking OCP set up in do-mpc, solved with do-mpc's default IPOPT options.

What is identical to :class:`speedmpc.mpc.controllers.nmpc.controller.SpeedTrackingOCP`: the one-step
map (a ``discrete``
do-mpc model whose right-hand side is the OCP's own ``interval`` function, RK4 over the
sample time of the smooth-gear model anchored at the engaged gear), the horizon, the
parameters of each solve (shaped reference, grade and wind preview, payload, engaged gear
and shift-schedule throttle, all from ``SpeedTrackingOCP.parameters``), every cost term and
weight, and the bounds (speed >= 0, throttle and brake in [0, 1]).

What differs is how do-mpc states such a problem: its stage cost sees only the state at the
start of a stage, so the acceleration of the previous interval and of the one before are
carried as two extra states (``a1``, ``a2``), and the comfort acceleration and jerk penalties
are switched on per stage (off where the OCP has no such term) by time-varying parameters;
the speed error of the last state is do-mpc's terminal cost; the input-rate penalty is
do-mpc's ``rterm``. The optimum is the same; the NLP has 2 more states per stage. Solver
options are do-mpc's defaults (IPOPT with MUMPS, tolerance 1e-8, no ``expand``, warm start
from the previous solution) with only the output silenced (``supress_ipopt_output``).
"""

from __future__ import annotations

import time
import warnings

import casadi as ca
import numpy as np

from speedmpc.benchmarks.step_problem import StepProblem, VariantRun, VariantUnavailable
from speedmpc.mpc.controllers.nmpc.controller import SpeedTrackingOCP

INSTALL_HINT = "do-mpc is not installed: pip install -e '.[bench]'"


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


class DoMPCSpeedTracker:
    """The speed-tracking OCP as a do-mpc ``MPC`` (see module docstring).

    Parameters
    ----------
    ocp : SpeedTrackingOCP
        Supplies the one-step map, the weights and the parameter vector of each solve.
    """

    def __init__(self, ocp: SpeedTrackingOCP):
        do_mpc = _import_do_mpc()
        s = ocp.settings
        if s.w_fuel != 0.0 or s.speed_limit:
            raise ValueError("DoMPCSpeedTracker: only the default cost (no fuel term, no speed limit) is transcribed")
        self.ocp, self.n = ocp, s.horizon
        ts, c = s.sample_time, s.comfort
        model = do_mpc.model.Model("discrete", "SX")
        v, load = model.set_variable("_x", "v"), model.set_variable("_x", "load")
        a1, a2 = model.set_variable("_x", "a1"), model.set_variable("_x", "a2")
        throttle, brake = model.set_variable("_u", "throttle"), model.set_variable("_u", "brake")
        names = ("v_ref", "grade", "wind", "payload", "gear", "schedule", "accel_on", "jerk_on")
        tvp = {name: model.set_variable("_tvp", name) for name in names}
        xf, _ = ocp.interval(
            ca.vertcat(v, load),
            ca.vertcat(throttle, brake),
            ca.vertcat(tvp["grade"], tvp["wind"], tvp["payload"]),
            ca.vertcat(tvp["schedule"], tvp["gear"]),
        )
        model.set_rhs("v", xf[0])
        model.set_rhs("load", xf[1])
        model.set_rhs("a1", (xf[0] - v) / ts)
        model.set_rhs("a2", a1)
        model.setup()

        def excess2(value, limit):
            return s.w_slack * ca.fmax(value - limit, 0.0) ** 2

        jerk = (a1 - a2) / ts
        comfort = tvp["accel_on"] * (excess2(a1, c.accel) + excess2(-a1, c.decel)) + tvp["jerk_on"] * (
            excess2(jerk, c.jerk) + excess2(-jerk, c.jerk)
        )
        tracking = s.w_speed * (v - tvp["v_ref"]) ** 2
        lterm = tracking + comfort + s.w_overlap * (throttle * brake) ** 2 + s.w_brake * brake
        mterm = tracking + comfort

        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = self.n
        mpc.settings.t_step = ts
        mpc.settings.supress_ipopt_output()
        mpc.set_objective(mterm=mterm, lterm=lterm)
        mpc.set_rterm(throttle=s.w_rate, brake=s.w_rate)
        mpc.bounds["lower", "_x", "v"] = 0.0
        for name in ("throttle", "brake"):
            mpc.bounds["lower", "_u", name] = 0.0
            mpc.bounds["upper", "_u", name] = 1.0
        self.template = mpc.get_tvp_template()
        mpc.set_tvp_fun(lambda t_now: self.template)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # do-mpc's own checks call numpy on CasADi symbols
            mpc.setup()
        self.mpc, self.model = mpc, model
        self.names = names
        self.started = False
        self.plan = None

    def set_parameters(self, params: np.ndarray) -> None:
        """Fill the time-varying parameters of all ``N + 1`` stages from the OCP's parameter vector."""
        n = self.n
        payload, gear = params[4], params[5]
        v_ref = params[6 : 6 + n + 1]
        grade = np.append(params[6 + n + 1 : 6 + 2 * n + 1], params[6 + 2 * n])
        wind = np.append(params[6 + 2 * n + 1 : 6 + 3 * n + 1], params[6 + 3 * n])
        schedule = np.append(params[-n:], params[-1])
        stage = np.arange(n + 1)
        columns = {
            "v_ref": v_ref,
            "grade": grade,
            "wind": wind,
            "payload": np.full(n + 1, payload),
            "gear": np.full(n + 1, gear),
            "schedule": schedule,
            "accel_on": (stage >= 1).astype(float),  # acceleration of interval k is a1 at stage k+1
            "jerk_on": (stage >= 2).astype(float),  # jerk within the plan: intervals 1..N-1
        }
        table = np.column_stack([columns[name] for name in self.names])
        self.template.master = ca.DM(table.ravel())

    def step(self, x0: np.ndarray, u_prev: np.ndarray):
        """One ``make_step`` from state ``[v, load]``; returns ``(u0, success, wall time)``.

        The first call starts from the state and input held (do-mpc's ``set_initial_guess``);
        later calls warm-start from do-mpc's previous solution, as do-mpc does by default.
        """
        full = np.array([x0[0], x0[1], 0.0, 0.0])
        self.mpc.u0 = np.asarray(u_prev, dtype=float).reshape(2, 1)
        if not self.started:
            self.mpc.x0 = full
            self.mpc.set_initial_guess()
            self.started = True
        start = time.perf_counter()
        u0 = self.mpc.make_step(full.reshape(4, 1))
        elapsed = time.perf_counter() - start
        success = bool(self.mpc.solver_stats.get("success", False))
        return np.asarray(u0, dtype=float).ravel(), success, elapsed

    def planned_throttle(self) -> np.ndarray:
        """The throttle of the last solution over the horizon."""
        u = self.mpc.opt_x_num_unscaled["_u", :, 0]
        return np.array([float(uk[0]) for uk in u])


def run_do_mpc(problem: StepProblem) -> VariantRun:
    """Replay ``problem`` with do-mpc; the timed part is ``MPC.make_step`` only.

    The shift-schedule throttle follows the previous successful plan shifted by one sample,
    as in :class:`speedmpc.mpc.controllers.nmpc.controller.MPCController`. A failed solve (IPOPT not
    ``success``) is counted;
    do-mpc applies its iterate regardless, and that is what is recorded.
    """
    ocp = SpeedTrackingOCP(problem.model, problem.settings)
    tracker = DoMPCSpeedTracker(ocp)
    n = problem.settings.horizon
    times, commands, failed = [], [], []
    schedule = None
    for observation in problem.observations:
        x0 = np.asarray(observation.state[1:3], dtype=float)
        u_prev = np.asarray(observation.previous, dtype=float)
        if schedule is None:
            schedule = np.full(n, u_prev[0])
        params = ocp.parameters(x0, u_prev, observation.payload, observation.gear, observation.preview, schedule)
        tracker.set_parameters(params)
        u0, success, elapsed = tracker.step(x0, u_prev)
        times.append(elapsed)
        commands.append(np.clip(u0, 0.0, 1.0))
        failed.append(not success)
        if success:
            planned = tracker.planned_throttle()
            schedule = np.concatenate([planned[1:], planned[-1:]])
        else:
            schedule = np.full(n, u_prev[0])
    return VariantRun(np.array(times), np.array(commands), np.array(failed),
                      "do_mpc MPC.make_step only (parameter filling outside the timed part)")
