"""Nonlinear MPC for speed tracking, built from the same CasADi vehicle model.

Transcription: multiple shooting over ``N`` intervals of the sample time ``Ts``, each
integrated with ``M`` RK4 steps of the smooth-gear model anchored at the engaged gear
(``VehicleModel.ode_predict``, shift speeds at the previous plan's throttle, so the gear is
not a function of the decision variables) on the states ``[v, load]`` (position is not
needed: the grade comes as a preview sampled along the horizon). Decision variables:
states and inputs ``[throttle, brake]`` (hard bounds [0, 1]); the only constraints are the
initial state and the shooting gaps, so the SQP's QPs have simple bounds only (an
active-set QP solver then neither cycles nor stalls on degenerate inequality sets).

Cost: ``Σ w_v (v_k - v_ref,k)²`` + input-rate penalty ``Σ w_du |u_k - u_{k-1}|²`` (from the
applied command) + ``w_brake Σ brake_k`` + ``w_overlap Σ (throttle_k brake_k)²`` + optional
energy term ``w_fuel Σ fuel_k Ts``
+ soft-constraint penalty ``w_slack Σ max(0, violation)²``.
Soft constraints are exterior quadratic penalties on the violation: comfort acceleration
``-d_max ≤ (v_{k+1} - v_k)/Ts ≤ a_max``, jerk ``|Δa/Ts| ≤ j_max`` and, optionally, the
speed limit ``v_k ≤ v_lim,k``.

Solvers (:class:`MPCSettings.solver`): ``"ipopt"`` (exact Hessian); ``"sqp"`` and ``"rti"``
(Gauss-Newton SQP with the code-generable ``qrqp`` QP solver, so every QP is convex and line
searches see descent directions). The SQP is driven one iteration at a time: each iteration is
one call of CasADi's ``sqpmethod`` limited to a single iteration (QP plus line search), and the
loop stops after at least one iteration when the KKT residuals (:attr:`SpeedTrackingOCP.kkt`, the same primal and dual
infeasibility ``sqpmethod`` tests) are below the tolerances or at the iteration cap
(``max_iter`` for ``"sqp"``, ``rti_iterations`` for ``"rti"``). That loop is what the exported
C controller (:mod:`speedmpc.mpc.codegen.export`) runs too, so status and iteration count mean the same in
both. The solver status is always checked: a failed solve is never applied. The fallback is
the previous successful plan shifted by one sample (while it lasts), then a PI controller;
each use is counted and reported in the command. A solve at rest with a higher reference ahead
starts from a launch guess (:data:`LAUNCH_THROTTLE`) instead of the previous plan.

The NLP is built from SX (fully expanded, fastest in-process) or from MX (calls of the
interval function, compact when generated as C): the same expressions in both forms.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from speedmpc.models.checks import (
    require,
    require_choice,
    require_flag,
    require_integer,
    require_nonnegative,
    require_positive,
)
from speedmpc.models.dynamics import VehicleModel
from speedmpc.mpc.controllers.base import OK, Command, Controller, Fallback, Observation
from speedmpc.mpc.controllers.pi.controller import PIController, PISettings
from speedmpc.scenarios.case import ComfortLimits

SOLVERS = ("ipopt", "sqp", "rti")
SYMBOLICS = ("SX", "MX")
REFERENCE_SHAPING = 0.9
"""Share of the comfort limits the shaped reference accelerates and brakes with."""
RTI_GAP_TOLERANCE = 1e-3
"""Largest shooting gap [m/s or load] an RTI iterate may leave to be applied."""
LAUNCH_SPEED = 0.1
"""Measured speed [m/s] below which, with a higher reference ahead, a solve starts from a launch guess."""
LAUNCH_THROTTLE = 0.3
"""Throttle of the launch guess. At rest the model's standstill clamp (no deceleration below zero
speed) leaves the prediction without a throttle gradient at zero throttle, so a guess of zero
throttle is a stationary point the SQP cannot leave."""
HESSIAN_REGULARISATION = 1e-4
"""Added to the Gauss-Newton Hessian's diagonal so that every QP is strictly convex."""
MAX_HORIZON = 500
"""Longest horizon N: the problem and its derivatives grow with it (N = 10 000 needs about 10 GB)."""
MAX_SUBSTEPS = 20
"""Most RK4 steps per interval M (the problem grows with N M as with N)."""


@dataclass(frozen=True)
class MPCSettings:
    """Horizon, weights, constraints and solver of :class:`MPCController`."""

    sample_time: float = 0.2
    """Ts [s]."""
    horizon: int = 20
    """Number of shooting intervals N, at most 500 (:data:`MAX_HORIZON`)."""
    substeps: int = 1
    """RK4 steps per interval M, at most 20 (:data:`MAX_SUBSTEPS`)."""
    w_speed: float = 1.0
    """Weight of the squared speed error [1/(m/s)²]."""
    w_rate: float = 2.0
    """Weight of the squared input change per sample."""
    w_brake: float = 0.05
    """Linear weight of brake use (prefers coasting over braking)."""
    w_overlap: float = 100.0
    """Weight of ``(throttle · brake)²``: driving against the brakes wastes energy."""
    w_fuel: float = 0.0
    """Weight of the fuel burnt [1/kg] (energy term, off by default)."""
    w_slack: float = 1e4
    """Weight of the squared violations of the soft constraints."""
    comfort: ComfortLimits = field(default_factory=ComfortLimits.car)
    """Soft comfort acceleration, deceleration and jerk limits."""
    speed_limit: bool = False
    """Enforce the previewed speed limit as a soft constraint."""
    shape_reference: bool = True
    """Track the previewed reference rate-limited to the comfort limits (braking begins ahead of
    a drop): the optimum then has small residuals, which the Gauss-Newton SQP needs to converge
    fast; without it a reference step inside the horizon is tracked as a step."""
    grade_preview: bool = True
    """Use the previewed grade; if False the MPC assumes today's grade over the horizon."""
    solver: str = "ipopt"
    """``ipopt``, ``sqp`` or ``rti``."""
    max_iter: int = 100
    """Iteration limit of IPOPT and SQP."""
    rti_iterations: int = 3
    """SQP iterations per sample in ``rti`` mode."""
    line_search_iterations: int = 8
    """Line-search iterations of the SQP paths (0: full steps). When the merit function has not
    decreased after the last one the step is taken anyway, so too few let the Gauss-Newton
    iterates cycle where a soft constraint's penalty switches on (on the 501 steps of the
    benchmark drive, 3 left 6 at the iteration cap at N = 20; 8 leave none at N = 20 and 2 at
    N = 50, where 12 leave none but 18 samples of the NEDC study fail instead of 2)."""
    qp_max_iter: int = 200
    """Iteration cap of the QP solver in ``sqp`` and ``rti`` mode (an active-set solver may
    need one iteration per bound that becomes active)."""
    tolerance: float = 1e-6
    """Optimality tolerance of IPOPT and primal tolerance of the SQP."""
    dual_tolerance: float = 1e-4
    """Dual-infeasibility tolerance of the SQP (its Gauss-Newton steps converge linearly)."""

    def __post_init__(self):
        owner = "MPCSettings"
        for name in ("sample_time", "w_speed", "tolerance", "dual_tolerance"):
            require_positive(owner, name, getattr(self, name))
        for name in ("w_rate", "w_brake", "w_overlap", "w_fuel", "w_slack"):
            require_nonnegative(owner, name, getattr(self, name))
        for name in ("horizon", "substeps", "max_iter", "qp_max_iter", "rti_iterations", "line_search_iterations"):
            require_integer(owner, name, getattr(self, name), 0 if name == "line_search_iterations" else 1)
        require(
            owner,
            "horizon",
            self.horizon,
            self.horizon <= MAX_HORIZON,
            f"must be an integer in [1, {MAX_HORIZON}] (the problem grows with the horizon)",
        )
        require(
            owner,
            "substeps",
            self.substeps,
            self.substeps <= MAX_SUBSTEPS,
            f"must be an integer in [1, {MAX_SUBSTEPS}]",
        )
        for name in ("speed_limit", "grade_preview", "shape_reference"):
            require_flag(owner, name, getattr(self, name))
        require(owner, "comfort", self.comfort, isinstance(self.comfort, ComfortLimits), "must be a ComfortLimits")
        require_choice(owner, "solver", self.solver, SOLVERS)


@dataclass
class MPCSolution:
    """One solve: success, status, plan and solver statistics."""

    success: bool
    status: str
    states: np.ndarray
    inputs: np.ndarray
    iterations: int
    solve_time: float
    raw: dict = field(default_factory=dict, repr=False)


def shape_reference(speed: float, reference: np.ndarray, sample_time: float, accel: float, decel: float) -> np.ndarray:
    """Rate-limit a previewed reference: reachable from ``speed`` and braking ahead of drops.

    A backward pass lowers each sample so that later drops are reached with at most
    ``decel``; a forward pass from the measured speed then limits acceleration to ``accel``
    and deceleration to ``decel`` per ``sample_time``. Non-finite input is returned unchanged.
    """
    shaped = np.array(reference, dtype=float)
    if not (np.all(np.isfinite(shaped)) and np.isfinite(speed)):
        return shaped  # left for the controller's input check to reject
    for k in range(len(shaped) - 2, -1, -1):
        shaped[k] = min(shaped[k], shaped[k + 1] + decel * sample_time)
    shaped[0] = speed
    for k in range(1, len(shaped)):
        shaped[k] = min(max(shaped[k], shaped[k - 1] - decel * sample_time), shaped[k - 1] + accel * sample_time)
    return shaped


class SpeedTrackingOCP:
    """The optimal control problem of one MPC step and its solver (see module docstring).

    Parameters
    ----------
    model : VehicleModel
    settings : MPCSettings
    symbolic : str
        ``"SX"`` (expanded NLP, fastest in Python) or ``"MX"`` (the form exported as C).
    """

    def __init__(self, model: VehicleModel, settings: MPCSettings, symbolic: str = "SX"):
        if symbolic not in SYMBOLICS:
            raise ValueError(f"SpeedTrackingOCP: symbolic = {symbolic!r}: must be one of {list(SYMBOLICS)}")
        self.model, self.settings, self.symbolic = model, settings, symbolic
        sym = ca.SX.sym if symbolic == "SX" else ca.MX.sym
        n, ts, m = settings.horizon, settings.sample_time, settings.substeps
        x = ca.SX.sym("x", 2)  # v, load
        u = ca.SX.sym("u", 2)
        d = ca.SX.sym("d", 3)
        schedule = ca.SX.sym("schedule", 2)  # throttle the shift speeds are taken at, engaged gear
        full = ca.vertcat(0.0, x)
        f = model.ode_predict(full, u, d, schedule[0], schedule[1])[1:3]
        fuel = model.outputs_predict(full, u, d, schedule[0], schedule[1])[model.output_names.index("fuel_rate")]
        h = ts / m
        xk = x
        for _ in range(m):
            k1 = ca.substitute(f, x, xk)
            k2 = ca.substitute(f, x, xk + h / 2 * k1)
            k3 = ca.substitute(f, x, xk + h / 2 * k2)
            k4 = ca.substitute(f, x, xk + h * k3)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        # In the MX form the derivatives of the interval calls come from the interval's own SX
        # Jacobian times the seeds, not from directional derivatives through the RK4 stages:
        # jac_penalty = 0 always takes that route (the C step's N = 20 median about 15 % lower).
        # cse: the stages and the fuel output repeat subexpressions, evaluated once when shared.
        derivatives = {"jac_penalty": 0, "cse": True, "der_options": {"cse": True}}
        self.interval = ca.Function(
            "interval", [x, u, d, schedule], [xk, fuel], ["x", "u", "d", "schedule"], ["xf", "fuel_rate"], derivatives
        )
        # without the energy term the NLP needs the end state only: a function without the fuel
        # output spares its evaluation and its derivatives in every Jacobian and gradient
        shooting = self.interval
        if settings.w_fuel == 0:
            shooting = ca.Function("shooting", [x, u, d, schedule], [xk, 0], ["x", "u", "d", "schedule"],
                                   ["xf", "fuel_rate"], derivatives)

        # parameters: x0 (2), u_prev (2), payload, gear, v_ref (N+1), grade (N), wind (N), v_lim (N+1),
        # schedule throttle (N): the throttle of the previous plan, at which the shift speeds are taken
        X = sym("X", 2, n + 1)
        U = sym("U", 2, n)
        x0 = sym("x0", 2)
        u_prev = sym("u_prev", 2)
        payload = sym("payload")
        gear = sym("gear")
        v_ref = sym("v_ref", n + 1)
        grade = sym("grade", n)
        wind = sym("wind", n)
        v_lim = sym("v_lim", n + 1)
        schedule_throttle = sym("schedule_throttle", n)
        c = settings.comfort
        weight = math.sqrt(settings.w_slack)

        def excess(value, limit):
            return weight * ca.fmax(value - limit, 0.0)

        residuals = []  # least-squares part of the cost: sum of squares
        cost = 0  # the rest: linear terms
        g = [X[:, 0] - x0]
        accel_before = None
        for k in range(n):
            dk = ca.vertcat(grade[k], wind[k], payload)
            xf, fuel_k = shooting(X[:, k], U[:, k], dk, ca.vertcat(schedule_throttle[k], gear))
            g.append(X[:, k + 1] - xf)
            accel = (X[0, k + 1] - X[0, k]) / ts
            # jerk within the plan only: tying it to the measured acceleration would make the
            # MPC keep braking after a deceleration it did not command (a gear-shift interruption)
            jerk = 0.0 if accel_before is None else (accel - accel_before) / ts
            accel_before = accel
            previous = u_prev if k == 0 else U[:, k - 1]
            residuals += [
                math.sqrt(settings.w_speed) * (X[0, k + 1] - v_ref[k + 1]),
                math.sqrt(settings.w_rate) * (U[:, k] - previous),
                math.sqrt(settings.w_overlap) * U[0, k] * U[1, k],
                excess(accel, c.accel),
                excess(-accel, c.decel),
                excess(jerk, c.jerk),
                excess(-jerk, c.jerk),
            ]
            if settings.speed_limit:
                residuals.append(excess(X[0, k + 1], v_lim[k + 1]))
            cost += settings.w_brake * U[1, k]
            cost += settings.w_fuel * fuel_k * ts
        residual = ca.vertcat(*residuals)
        cost += ca.sumsqr(residual)
        self.n_x, self.n_u = 2 * (n + 1), 2 * n
        w = ca.vertcat(ca.vec(X), ca.vec(U))
        p = ca.vertcat(x0, u_prev, payload, gear, v_ref, grade, wind, v_lim, schedule_throttle)
        self.n_w, self.n_p = w.numel(), p.numel()
        # speed >= 0, inputs in [0, 1]; no bounds on the load: its dynamics keep it in [0, 1],
        # and redundant bounds that touch at full throttle make the QPs degenerate
        lbw = np.concatenate([np.tile([0.0, -np.inf], n + 1), np.zeros(2 * n)])
        ubw = np.concatenate([np.full(2 * (n + 1), np.inf), np.ones(2 * n)])
        n_g = 2 * (n + 1)
        self.bounds = {"lbx": lbw, "ubx": ubw, "lbg": np.zeros(n_g), "ubg": np.zeros(n_g)}
        self.nlp = {"x": w, "p": p, "f": cost, "g": ca.vertcat(*g)}
        self.objective = ca.Function("objective", [w, p], [cost], ["x", "p"], ["f"])
        # Gauss-Newton Hessian of the Lagrangian for the SQP paths: 2 J'J of the least-squares
        # residuals, positive semi-definite by construction (constraint curvature and the
        # fuel term's curvature are left out), so every QP is convex.
        lam_f, lam_g = sym("lam_f"), sym("lam_g", self.nlp["g"].numel())
        jac_r = ca.jacobian(residual, w)
        self.gauss_newton = ca.Function(
            "gauss_newton_hessian",
            [w, p, lam_f, lam_g],
            [lam_f * (2 * ca.mtimes(jac_r.T, jac_r) + HESSIAN_REGULARISATION * ca.DM.eye(w.numel()))],
            ["x", "p", "lam_f", "lam_g"],
            ["hess_gamma_x_x"],
        )
        # KKT residuals as sqpmethod measures them: largest bound or constraint violation, and
        # the infinity norm of the gradient of the Lagrangian
        lam_x = sym("lam_x", self.n_w)
        lbw_, ubw_ = ca.DM(lbw), ca.DM(ubw)
        z = ca.vertcat(w, self.nlp["g"])
        lbz, ubz = ca.vertcat(lbw_, ca.DM.zeros(n_g)), ca.vertcat(ubw_, ca.DM.zeros(n_g))
        # one reverse sweep through the intervals (cheaper than the constraint Jacobian)
        gradient = ca.gradient(cost + ca.dot(lam_g, self.nlp["g"]), w) + lam_x
        # fmax and the infinity norm skip NaN, so a NaN anywhere shows in the sum instead
        self.kkt = ca.Function(
            "kkt",
            [w, p, lam_x, lam_g],
            [ca.mmax(ca.fmax(ca.fmax(lbz - z, z - ubz), 0.0)), ca.norm_inf(gradient), ca.sum1(z) + ca.sum1(gradient)],
            ["x", "p", "lam_x", "lam_g"],
            ["pr_inf", "du_inf", "sum"],
        )
        self.solver = self._build_solver()

    def _build_solver(self):
        s = self.settings
        if s.solver == "ipopt":
            opts = {
                "ipopt.print_level": 0,
                "print_time": False,
                "ipopt.max_iter": s.max_iter,
                "ipopt.tol": s.tolerance,
                "ipopt.compl_inf_tol": max(s.tolerance, 1e-12),
                "ipopt.sb": "yes",
                "ipopt.warm_start_init_point": "yes",
                "ipopt.mu_init": 1e-3,
            }
            return ca.nlpsol("mpc", "ipopt", self.nlp, opts)
        qp = {
            "max_iter": s.qp_max_iter,
            "print_iter": False,
            "print_header": False,
            "print_info": False,
            "error_on_fail": False,
        }
        # one iteration per call, never stopping early by itself: the loop in solve() decides
        opts = {
            "qpsol": "qrqp",
            "qpsol_options": qp,
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "print_time": False,
            "hess_lag": self.gauss_newton,
            "error_on_fail": False,
            "max_iter": 1,
            "max_iter_ls": s.line_search_iterations,
            "calc_lam_p": False,  # parameter multipliers are not used: skips a gradient evaluation
            "tol_pr": 0.0,
            "tol_du": 0.0,
        }
        return ca.nlpsol("sqp_iteration", "sqpmethod", self.nlp, opts)

    @property
    def iteration_cap(self) -> int:
        """Most iterations one solve may take."""
        s = self.settings
        return s.rti_iterations if s.solver == "rti" else s.max_iter

    def parameters(self, x0, u_prev, payload, gear, preview, schedule_throttle) -> np.ndarray:
        """The parameter vector for one solve (preview arrays trimmed to the horizon)."""
        n = self.settings.horizon
        grade = np.asarray(preview.grade[:n], dtype=float)
        if not self.settings.grade_preview:
            grade = np.full(n, grade[0])
        limit = np.full(n + 1, np.inf) if preview.speed_limit is None else np.asarray(preview.speed_limit)[: n + 1]
        reference = np.asarray(preview.speed_ref[: n + 1], dtype=float)
        if self.settings.shape_reference:
            c = self.settings.comfort
            reference = shape_reference(
                x0[0],
                np.minimum(reference, limit) if self.settings.speed_limit else reference,
                self.settings.sample_time,
                REFERENCE_SHAPING * c.accel,
                REFERENCE_SHAPING * c.decel,
            )
        return np.concatenate(
            [
                x0,
                u_prev,
                [payload, gear],
                reference,
                grade,
                preview.headwind[:n],
                np.minimum(limit, 1e3),
                schedule_throttle,
            ]
        )

    def solve(self, params: np.ndarray, guess: np.ndarray, lam_x=None, lam_g=None) -> MPCSolution:
        """Solve once from a guess; status checked, nothing assumed about success."""
        start = time.perf_counter()
        method = self._solve_ipopt if self.settings.solver == "ipopt" else self._solve_sqp
        (w, lam_x, lam_g), status, iterations, accepted, (primal, dual) = method(params, guess, lam_x, lam_g)
        elapsed = time.perf_counter() - start
        finite = bool(np.all(np.isfinite(w)))
        # whatever the solver reports, an iterate is used only if it is finite and inside its
        # bounds (a failed QP step inside an SQP can leave inputs outside them)
        in_bounds = finite and np.all(w >= self.bounds["lbx"] - 1e-6) and np.all(w <= self.bounds["ubx"] + 1e-6)
        # a capped RTI solve ends "Maximum_Iterations_Exceeded" by design; it is accepted only
        # if its shooting gaps (and bound violations) are also below RTI_GAP_TOLERANCE
        closed = self.settings.solver != "rti" or primal <= RTI_GAP_TOLERANCE
        success = bool(accepted and in_bounds and closed)
        if accepted and not success:
            status = "Unusable_Iterate"
        n = self.settings.horizon
        states = w[: self.n_x].reshape(n + 1, 2).T
        inputs = w[self.n_x : self.n_x + self.n_u].reshape(n, 2).T
        raw = {
            "w": w,
            "lam_x": lam_x,
            "lam_g": lam_g,
            "f": float(self.objective(w, params)) if finite else math.nan,
            "primal_infeasibility": primal,
            "dual_infeasibility": dual,
        }
        return MPCSolution(success, status, states, inputs, iterations, elapsed, raw)

    def _solve_ipopt(self, params, guess, lam_x, lam_g):
        args = dict(self.bounds, x0=guess, p=params)
        if lam_x is not None:
            args.update(lam_x0=lam_x, lam_g0=lam_g)
        out = self.solver(**args)
        stats = self.solver.stats()
        w, lam_x, lam_g = (np.array(out[key]).ravel() for key in ("x", "lam_x", "lam_g"))
        status = str(stats.get("return_status", "unknown"))
        residuals = self._residuals(w, params, lam_x, lam_g)
        return (w, lam_x, lam_g), status, int(stats.get("iter_count", 0)), bool(stats.get("success", False)), residuals

    def _residuals(self, w, params, lam_x, lam_g) -> tuple[float, float]:
        """Primal and dual infeasibility of an iterate; both NaN if anything in it is not finite."""
        primal, dual, total = (float(value) for value in self.kkt(w, params, lam_x, lam_g))
        return (primal, dual) if math.isfinite(total) else (math.nan, math.nan)

    def _solve_sqp(self, params, guess, lam_x, lam_g):
        s = self.settings
        w = np.asarray(guess, dtype=float)
        lam_x = np.zeros(self.n_w) if lam_x is None else np.asarray(lam_x, dtype=float)
        lam_g = np.zeros(len(self.bounds["lbg"])) if lam_g is None else np.asarray(lam_g, dtype=float)
        iterations = 0
        while True:
            # at least one iteration: a warm start is never already optimal for new measurements,
            # so testing it first would only cost a KKT evaluation
            out = self.solver(**self.bounds, x0=w, p=params, lam_x0=lam_x, lam_g0=lam_g)
            iterations += 1
            w, lam_x, lam_g = (np.array(out[key]).ravel() for key in ("x", "lam_x", "lam_g"))
            primal, dual = residuals = self._residuals(w, params, lam_x, lam_g)
            iterate = (w, lam_x, lam_g)
            if not (math.isfinite(primal) and math.isfinite(dual)):
                return iterate, "Non_Finite_Iterate", iterations, False, residuals
            if primal < s.tolerance and dual < s.dual_tolerance:
                return iterate, "Solve_Succeeded", iterations, True, residuals
            if iterations == self.iteration_cap:
                return iterate, "Maximum_Iterations_Exceeded", iterations, s.solver == "rti", residuals

    def initial_guess(self, params: np.ndarray, x0, u0) -> np.ndarray:
        """A cold-start guess: the input held and the states rolled out through the model.

        A dynamically consistent guess keeps the first QP well scaled (a guess that jumps
        with the reference would start with huge comfort-penalty gradients).
        """
        n = self.settings.horizon
        grade, wind, payload, gear, schedule = self._disturbances(params)
        states = [np.asarray(x0, dtype=float)]
        for k in range(n):
            xf, _ = self.interval(states[-1], u0, [grade[k], wind[k], payload], [schedule[k], gear])
            states.append(np.array(xf).ravel())
        return np.concatenate([np.ravel(states), np.tile(u0, n)])

    def _disturbances(self, params: np.ndarray):
        n = self.settings.horizon
        payload, gear = params[4], params[5]
        grade = params[6 + n + 1 : 6 + 2 * n + 1]
        wind = params[6 + 2 * n + 1 : 6 + 3 * n + 1]
        schedule = params[-n:]
        return grade, wind, payload, gear, schedule


class MPCController(Controller):
    """Nonlinear MPC with warm start, status checks and a counted fallback.

    Parameters
    ----------
    model : VehicleModel
    settings : MPCSettings
    fallback : PISettings
        Settings of the PI controller that takes over when no plan is left.
    symbolic : str
        Form of the NLP: ``"SX"`` (fastest in Python) or ``"MX"`` (the form :mod:`speedmpc.mpc.codegen.export`
        generates C from, so that this controller is the exact twin of the exported one).
    """

    name = "mpc"

    def __init__(self, model: VehicleModel, settings: MPCSettings, fallback: PISettings, symbolic: str = "SX"):
        super().__init__(settings.sample_time, settings.horizon)
        self.model, self.settings = model, settings
        self.ocp = SpeedTrackingOCP(model, settings, symbolic)
        self.fallback_pi = PIController(model, fallback)
        self.reset()

    def reset(self) -> None:
        self.last: MPCSolution | None = None
        self.plan_age = 0
        self.fallback_pi.reset()
        self.failures = 0

    def _warm_start(self) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        raw = self.last.raw
        n, nx, nu = self.settings.horizon, self.ocp.n_x, self.ocp.n_u
        w = raw["w"].copy()
        states = w[:nx].reshape(n + 1, 2)
        inputs = w[nx : nx + nu].reshape(n, 2)
        states = np.vstack([states[1:], states[-1:]])
        inputs = np.vstack([inputs[1:], inputs[-1:]])
        w[:nx], w[nx : nx + nu] = states.ravel(), inputs.ravel()
        return w, raw["lam_x"], raw["lam_g"]

    def step(self, observation: Observation) -> Command:
        start = time.perf_counter()
        x0 = np.asarray(observation.state[1:3], dtype=float)
        n = self.settings.horizon
        if self.last is not None and self.last.success:
            schedule = np.concatenate([self.last.inputs[0, 1:], self.last.inputs[0, -1:]])
        else:
            schedule = np.full(n, observation.previous[0])
        params = self.ocp.parameters(
            x0,
            np.asarray(observation.previous, dtype=float),
            observation.payload,
            observation.gear,
            observation.preview,
            schedule,
        )
        reference = params[6 : 6 + n + 1]
        if x0[0] < LAUNCH_SPEED and np.max(reference) > LAUNCH_SPEED:
            guess, lam_x, lam_g = self.ocp.initial_guess(params, x0, np.array([LAUNCH_THROTTLE, 0.0])), None, None
        elif self.last is not None and self.last.success:
            guess, lam_x, lam_g = self._warm_start()
            guess[:2] = x0
        else:
            guess, lam_x, lam_g = self.ocp.initial_guess(params, x0, np.asarray(observation.previous)), None, None
        solution = self.ocp.solve(params, guess, lam_x, lam_g) if np.all(np.isfinite(params)) else None
        elapsed = time.perf_counter() - start
        if solution is not None and solution.success:
            self.last, self.plan_age = solution, 0
            self.fallback_pi.integral = 0.0
            throttle, brake = np.clip(solution.inputs[:, 0], 0.0, 1.0)
            return Command(float(throttle), float(brake), OK, elapsed, solution.iterations)
        self.failures += 1
        status = "invalid_input" if solution is None else solution.status
        iterations = 0 if solution is None else solution.iterations
        self.plan_age += 1
        if self.last is not None and self.last.success and self.plan_age < self.settings.horizon:
            throttle, brake = np.clip(self.last.inputs[:, self.plan_age], 0.0, 1.0)
            return Command(float(throttle), float(brake), status, elapsed, iterations, Fallback.SHIFTED_PLAN)
        self.last = None
        pi = self.fallback_pi.step(observation)
        return Command(pi.throttle, pi.brake, status, time.perf_counter() - start, iterations, Fallback.PI)
