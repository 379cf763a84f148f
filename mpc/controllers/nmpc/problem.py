"""The MPC's optimal control problem, defined once: sizes, parameters, costs, soft constraints.

One MPC step solves, over ``N`` samples of ``Ts``, for the signed efforts ``e_k ∈ [-1, 1]``
(``k = 0 .. N-1``; the applied throttle is ``max(e, 0)``, the brake ``max(-e, 0)``, so the two
are never both positive)::

    min  Σ_r r(y)²  +  Σ_i ρ1_i s_i + ρ2_i s_i²
    s.t. c_i(y) ≤ s_i,  s_i ≥ 0,  -1 ≤ e_k ≤ 1,

where ``y = [v_0 .. v_N, e_0 .. e_{N-1}, p]`` holds the predicted speeds, the efforts and the
parameters ``p`` (:data:`PARAMETER_BLOCKS`). The speeds come from the rollout of the states
``x = [v, load]`` from the measured ``x_0`` through :attr:`SpeedTrackingProblem.stage` (``M``
RK4 steps of the model's smooth-gear prediction, anchored at the engaged gear, shift speeds at
the throttle applied last, so that ``p`` follows from the measurement alone and every solver of a
step solves the same problem). Every residual ``r`` and every soft row ``c`` is *linear* in
``y`` (the nonlinearity is the rollout alone), so they are stored as constant sparse matrices
that the C step applies to the rollout and its sensitivities:

* residuals: ``√w_speed (v_{k+1} - v_ref,k+1)`` and ``√w_rate (e_k - e_{k-1})`` (``e_{-1}`` the
  effort applied last);
* soft rows with the exact L1 weight ``w_slack_l1`` and the quadratic weight ``w_slack``: the
  comfort acceleration ``(v_{k+1} - v_k)/Ts ≤ a_max`` and deceleration ``≥ -d_max``, the jerk
  ``|Δa/Ts| ≤ j_max`` within the plan, and, if enabled, the speed limit ``v_{k+1} ≤ v_lim,k+1``;
* the brake's linear cost ``w_brake · max(-e_k, 0)`` as the soft row ``-e_k ≤ 0`` with L1
  weight ``w_brake`` (coasting is preferred to braking);
* following a lead vehicle (:class:`GapRows`, optional): the gap over the plan is linear in
  ``y``, ``gap_k = gap_0 + Ts Σ_{j<k} ((v_lead,j + v_lead,j+1) - (v_j + v_{j+1})) / 2`` with the
  measured gap and the predicted lead speeds in ``p``; the desired gap
  ``s0 + T v_k - gap_k - δ_k ≤ 0`` (``δ_k`` a measured shortfall allowed to close linearly over
  the recovery time, plus a few centimetres at rest) with its own weights, and the safe gap
  ``f (s0 + T v_k - δ_k) - gap_k ≤ 0`` with weights that outweigh the comfort rows; the brake
  pedal's deceleration ``-e_k F_brake / m + g θ_k ≤`` :data:`PEDAL_DECEL` with the comfort weights
  (the interval's mean deceleration hides a stop inside it); and the jerk of the first interval against the
  acceleration the effort applied last would give (a parameter, so that braking starts smoothly).

The slacks are exactly ``max(c_i, 0)`` at a solution, so the problem is the unconstrained-in-
``s`` minimisation of the merit ``φ(e) = Σ r² + Σ ρ1 max(c, 0) + ρ2 max(c, 0)²`` over the box;
the C step's line search descends it. This module also emits what the C step is compiled
with (:meth:`SpeedTrackingProblem.c_config`, :meth:`SpeedTrackingProblem.c_data`,
:meth:`SpeedTrackingProblem.generated_functions`) and the in-Python reference, IPOPT on the
same problem with explicit slacks (:meth:`SpeedTrackingProblem.reference_solver`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from speedmpc.models.constants import GRAVITY
from speedmpc.models.dynamics import VehicleModel
from speedmpc.mpc.simulation.following import DECEL_LIMITS


@dataclass(frozen=True)
class Block:
    """A named part of a vector: its name, its length ``per_interval N + extra``, and what it holds."""

    name: str
    per_interval: int
    extra: int
    doc: str

    def size(self, horizon: int) -> int:
        """The block's length for a horizon ``N``."""
        return self.per_interval * horizon + self.extra


PARAMETER_BLOCKS = (
    Block("x0", 0, 2, "state at which the plan starts: speed [m/s], engine load [-]"),
    Block("effort_prev", 0, 1, "effort applied over the last sample [-]"),
    Block("payload", 0, 1, "payload [kg]"),
    Block("gear", 0, 1, "engaged gear"),
    Block("v_ref", 1, 1, "shaped reference speed at t + k Ts [m/s]"),
    Block("grade", 1, 0, "grade angle over each interval [rad]"),
    Block("wind", 1, 0, "headwind over each interval [m/s]"),
    Block("v_lim", 1, 1, "speed limit at t + k Ts [m/s] (1000: none)"),
    Block("schedule", 1, 0, "throttle at which the shift speeds of each interval are taken (the last applied) [-]"),
    Block("gap0", 0, 1, "measured gap to the lead vehicle [m] (NO_LEAD_GAP: none)"),
    Block("v_lead", 1, 1, "predicted lead speed at t + k Ts [m/s]"),
    Block("gap_allowance", 1, 1, "shortfall of the desired gap allowed at t + k Ts [m] (more at rest)"),
    Block("accel_hold", 0, 1, "acceleration over the next interval under the effort applied last [m/s²]"),
)
"""The parameter vector ``p`` of one step, in order."""

EFFORT_SPLIT_WIDTH = 0.02
"""Width [-] over which the prediction rounds the corner of the effort's split into throttle and brake
(at zero effort it predicts 0.01 of each; the applied command splits exactly)."""
JERK_FROM = 1
"""First interval whose jerk against the one before is a soft row. The first intervals'
accelerations follow mostly from the measured state (the engine load lags the throttle), so a
jerk row between them would weigh a prediction error of a few cm/s (amplified by 1/Ts²) that no
effort can remove."""
PEDAL_DECEL = 0.8 * DECEL_LIMITS[0]
"""Deceleration [m/s²] the brake pedal may ask for while following: 0.8 of ISO 15622's limit below
5 m/s (5.0 m/s², so 4.0). The comfort rows bound each interval's mean deceleration, and a stop inside an
interval hides the pedal's from it: without this row, behind a lead braking at 5 m/s² to a stop, the
car decelerated at 5.5 m/s² in its last 0.2 s."""
NO_LIMIT = 1e3
"""Speed limit [m/s] that stands for none in ``p``."""
NO_LEAD_GAP = 1e4
"""Gap [m] that stands for no lead vehicle in ``p`` (the gap rows stay inactive over any plan)."""


@dataclass(frozen=True)
class GapRows:
    """The lead-following rows of :class:`SpeedTrackingProblem` (see the module docstring)."""

    time_gap: float
    """T [s] of the desired gap ``s0 + T v``."""
    standstill_gap: float
    """s0 [m]."""
    safe_fraction: float
    """f: the safe gap's share of the desired gap."""
    w_gap: float
    """Quadratic weight of a desired-gap shortfall [1/m²]."""
    w_gap_l1: float
    """Linear (exact-penalty) weight of a desired-gap shortfall [1/m]."""
    w_safe: float
    """Quadratic weight of a safe-gap shortfall [1/m²]."""
    w_safe_l1: float
    """Linear weight of a safe-gap shortfall [1/m]."""


class ParameterLayout:
    """Offsets of the named blocks of the parameter vector for a horizon: the one definition of it.

    Parameters
    ----------
    horizon : int
        N.
    """

    def __init__(self, horizon: int):
        self.horizon = horizon
        self.offsets: dict[str, int] = {}
        self.sizes: dict[str, int] = {}
        offset = 0
        for block in PARAMETER_BLOCKS:
            self.offsets[block.name] = offset
            self.sizes[block.name] = block.size(horizon)
            offset += self.sizes[block.name]
        self.size = offset

    def slice(self, name: str) -> slice:
        """Where block ``name`` lies in ``p``."""
        return slice(self.offsets[name], self.offsets[name] + self.sizes[name])

    def pack(self, **values) -> np.ndarray:
        """The parameter vector from one value (or array) per block."""
        missing = set(self.offsets) ^ set(values)
        if missing:
            raise ValueError(f"ParameterLayout.pack: blocks {sorted(missing)} missing or unknown")
        p = np.empty(self.size)
        for name, value in values.items():
            p[self.slice(name)] = np.broadcast_to(np.asarray(value, dtype=float), (self.sizes[name],))
        return p

    def unpack(self, p: np.ndarray) -> dict[str, np.ndarray]:
        """The blocks of a parameter vector."""
        return {name: np.asarray(p[self.slice(name)]) for name in self.offsets}

    def c_defines(self) -> list[str]:
        """``#define SPEEDMPC_P_<NAME>`` offset and ``_SIZE`` lines for the C step."""
        lines = [f"#define SPEEDMPC_N_P {self.size}"]
        for block in PARAMETER_BLOCKS:
            key = block.name.upper()
            lines.append(f"#define SPEEDMPC_P_{key} {self.offsets[block.name]}  /* {block.doc} */")
            lines.append(f"#define SPEEDMPC_P_{key}_SIZE {self.sizes[block.name]}")
        return lines


@dataclass(frozen=True)
class Weights:
    """The cost weights of :class:`SpeedTrackingProblem` (see the module docstring)."""

    w_speed: float
    w_rate: float
    w_brake: float
    w_slack: float
    w_slack_l1: float


class SpeedTrackingProblem:
    """The OCP of one MPC step for a vehicle, a horizon and weights (see the module docstring).

    Parameters
    ----------
    model : VehicleModel
    horizon, substeps : int
        N and the RK4 steps per interval M.
    sample_time : float
        Ts [s].
    weights : Weights
    accel, decel, jerk : float
        Comfort limits [m/s², m/s², m/s³].
    speed_limit : bool
        Whether the speed-limit rows are part of the problem.
    gap : GapRows or None
        The lead-following rows, if the MPC follows a lead vehicle.
    """

    def __init__(self, model: VehicleModel, horizon: int, substeps: int, sample_time: float, weights: Weights,
                 accel: float, decel: float, jerk: float, speed_limit: bool, gap: GapRows | None = None):
        self.model, self.horizon, self.sample_time, self.weights = model, horizon, sample_time, weights
        self.layout = ParameterLayout(horizon)
        n, ts = horizon, sample_time
        self.stage = _stage_function(model, ts, substeps)
        self.n_y = (n + 1) + n + self.layout.size

        V, E, P = ca.SX.sym("v", n + 1), ca.SX.sym("e", n), ca.SX.sym("p", self.layout.size)
        block = {name: P[self.layout.slice(name)] for name in self.layout.offsets}
        residuals = [math.sqrt(weights.w_speed) * (V[k + 1] - block["v_ref"][k + 1]) for k in range(n)]
        residuals += [math.sqrt(weights.w_rate) * (E[k] - (block["effort_prev"][0] if k == 0 else E[k - 1]))
                      for k in range(n)]
        rows, l1, l2, kinds = [], [], [], []

        def soft(expression, kind, rho1, rho2):
            rows.append(expression)
            l1.append(rho1)
            l2.append(rho2)
            kinds.append(kind)

        rate = [(V[k + 1] - V[k]) / ts for k in range(n)]  # acceleration over each interval
        for k in range(n):
            soft(rate[k] - accel, "accel", weights.w_slack_l1, weights.w_slack)
            soft(-rate[k] - decel, "decel", weights.w_slack_l1, weights.w_slack)
        for k in range(JERK_FROM, n):
            jerk_k = (rate[k] - rate[k - 1]) / ts
            soft(jerk_k - jerk, "jerk", weights.w_slack_l1, weights.w_slack)
            soft(-jerk_k - jerk, "jerk", weights.w_slack_l1, weights.w_slack)
        if speed_limit:
            for k in range(n):
                soft(V[k + 1] - block["v_lim"][k + 1], "speed_limit", weights.w_slack_l1, weights.w_slack)
        if gap is not None:
            lead, gap_k = block["v_lead"], block["gap0"][0]
            for k in range(n):
                gap_k = gap_k + ts * ((lead[k] + lead[k + 1]) - (V[k] + V[k + 1])) / 2
                desired = gap.standstill_gap + gap.time_gap * V[k + 1]
                allowance = block["gap_allowance"][k + 1]
                soft(desired - gap_k - allowance, "gap", gap.w_gap_l1, gap.w_gap)
                soft(gap.safe_fraction * (desired - allowance) - gap_k, "safe_gap", gap.w_safe_l1, gap.w_safe)
            # the deceleration the brake pedal asks for (a stop inside an interval hides it from the
            # interval's mean): full brake force on the empty vehicle, plus the grade (small angle)
            pedal = model.params.brakes.max_force / model.params.body.mass
            for k in range(n):
                soft(-pedal * E[k] + GRAVITY * block["grade"][k] - PEDAL_DECEL, "brake_decel", weights.w_slack_l1,
                     weights.w_slack)
            # following, the brakes' instant response must not jerk: the first interval against the
            # acceleration the effort applied last would give
            jerk_0 = (rate[0] - block["accel_hold"][0]) / ts
            soft(jerk_0 - jerk, "jerk", weights.w_slack_l1, weights.w_slack)
            soft(-jerk_0 - jerk, "jerk", weights.w_slack_l1, weights.w_slack)
        for k in range(n):
            soft(-E[k], "brake", weights.w_brake, 0.0)
        y = ca.vertcat(V, E, P)
        self.residual_matrix, self.residual_offset = _linear_map(ca.vertcat(*residuals), y)
        self.row_matrix, self.row_offset = _linear_map(ca.vertcat(*rows), y)
        self.rho1, self.rho2 = np.array(l1), np.array(l2)
        self.row_kinds = tuple(kinds)
        self.n_r, self.n_c = len(residuals), len(rows)
        self._symbols = (V, E, P)
        self.rollout = self._rollout_function()

    # --- evaluations in Python (reference, tests) ---------------------------------------------

    def _rollout_function(self) -> ca.Function:
        n = self.horizon
        E, P = ca.SX.sym("e", n), ca.SX.sym("p", self.layout.size)
        block = {name: P[self.layout.slice(name)] for name in self.layout.offsets}
        x = block["x0"]
        speeds = [x[0]]
        for k in range(n):
            d = ca.vertcat(block["grade"][k], block["wind"][k], block["payload"][0])
            x = self.stage(x, E[k], d, ca.vertcat(block["schedule"][k], block["gear"][0]))[0]
            speeds.append(x[0])
        return ca.Function("rollout", [E, P], [ca.vertcat(*speeds)], ["e", "p"], ["v"])

    def trajectory_vector(self, efforts, params):
        """``y = [v, e, p]`` of efforts and parameters (numbers or CasADi expressions)."""
        return ca.vertcat(self.rollout(efforts, params), efforts, params)

    def residuals(self, efforts, params):
        """Least-squares residuals ``r(y)``."""
        return ca.mtimes(self.residual_matrix, self.trajectory_vector(efforts, params)) + self.residual_offset

    def rows(self, efforts, params):
        """Soft rows ``c(y)`` (satisfied where ``≤ 0``)."""
        return ca.mtimes(self.row_matrix, self.trajectory_vector(efforts, params)) + self.row_offset

    def merit(self, efforts, params) -> float:
        """``φ(e)``: the objective with the slacks at their optimum ``max(c, 0)``."""
        r = np.array(self.residuals(efforts, params)).ravel()
        c = np.maximum(np.array(self.rows(efforts, params)).ravel(), 0.0)
        return float(r @ r + self.rho1 @ c + self.rho2 @ (c * c))

    def reference_solver(self, tolerance: float = 1e-10, max_iter: int = 500) -> ca.Function:
        """IPOPT on the problem with explicit slacks: ``solver(x0=[e; s], p=p, lbx, ubx, lbg, ubg)``.

        Use :meth:`reference_bounds` for the bounds. The Hessian is exact.
        """
        n = self.horizon
        E, S, P = ca.SX.sym("e", n), ca.SX.sym("s", self.n_c), ca.SX.sym("p", self.layout.size)
        r = self.residuals(E, P)
        c = self.rows(E, P)
        f = ca.sumsqr(r) + ca.dot(ca.DM(self.rho1), S) + ca.dot(ca.DM(self.rho2), S * S)
        nlp = {"x": ca.vertcat(E, S), "p": P, "f": f, "g": c - S}
        # bound_relax_factor 0: the slacks stay >= 0 exactly, so the objective is the merit
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": tolerance, "ipopt.max_iter": max_iter,
                "ipopt.sb": "yes", "ipopt.acceptable_iter": 0, "ipopt.bound_relax_factor": 0.0}
        return ca.nlpsol("mpc_reference", "ipopt", nlp, opts)

    def solve_reference(self, solver: ca.Function, params, guess) -> tuple[np.ndarray, dict]:
        """Solve :meth:`reference_solver` on ``params`` from the efforts ``guess`` (slacks at ``max(c, 0)``).

        Returns the efforts and the solver's statistics (``success``, ``return_status``, ``iter_count``).
        """
        guess = np.asarray(guess, dtype=float)
        slacks = np.maximum(np.array(self.rows(guess, params)).ravel(), 0.0)
        result = solver(x0=np.concatenate([guess, slacks]), p=params, **self.reference_bounds())
        return np.array(result["x"]).ravel()[: self.horizon], solver.stats()

    def reference_bounds(self) -> dict[str, np.ndarray]:
        """Bounds of :meth:`reference_solver`: efforts in [-1, 1], slacks ≥ 0, rows ≤ slacks."""
        n = self.horizon
        return {
            "lbx": np.concatenate([-np.ones(n), np.zeros(self.n_c)]),
            "ubx": np.concatenate([np.ones(n), np.full(self.n_c, np.inf)]),
            "lbg": np.full(self.n_c, -np.inf),
            "ubg": np.zeros(self.n_c),
        }

    # --- what the C step is compiled with ------------------------------------------------------

    def generated_functions(self) -> list[ca.Function]:
        """The functions the C step calls: the stage map with its Jacobians, and without them."""
        inputs = self.stage.sx_in()
        value = ca.Function("speedmpc_stage_value", inputs, self.stage.call(inputs)[:1], self.stage.name_in(), ["xf"],
                            {"cse": True})
        return [_renamed("speedmpc_stage", self.stage), value]

    def c_config(self) -> list[str]:
        """``#define`` lines of the problem's sizes and layout."""
        return [
            f"#define SPEEDMPC_HORIZON {self.horizon}",
            f"#define SPEEDMPC_N_R {self.n_r}  /* least-squares residuals */",
            f"#define SPEEDMPC_N_C {self.n_c}  /* soft rows */",
            f"#define SPEEDMPC_N_Y {self.n_y}  /* y = [v (N+1), e (N), p] */",
            f"#define SPEEDMPC_NNZ_R {self.residual_matrix.nnz()}",
            f"#define SPEEDMPC_NNZ_C {self.row_matrix.nnz()}",
            *self.layout.c_defines(),
        ]

    def c_data(self) -> dict[str, tuple[str, list]]:
        """The constant arrays of the C step: the linear maps in compressed rows and the weights."""
        data = {}
        for prefix, matrix, offset in (("r", self.residual_matrix, self.residual_offset),
                                       ("c", self.row_matrix, self.row_offset)):
            row_start, column, value = _compressed_rows(matrix)
            data[f"speedmpc_{prefix}_row_start"] = ("int", row_start)
            data[f"speedmpc_{prefix}_column"] = ("int", column)
            data[f"speedmpc_{prefix}_value"] = ("double", value)
            data[f"speedmpc_{prefix}_offset"] = ("double", list(np.asarray(offset).ravel()))
        data["speedmpc_rho1"] = ("double", list(self.rho1))
        data["speedmpc_rho2"] = ("double", list(self.rho2))
        return data


def _stage_function(model: VehicleModel, ts: float, substeps: int) -> ca.Function:
    """``stage(x, e, d, schedule) -> (xf, A, B)``: one interval of M RK4 steps and its Jacobians."""
    x, e = ca.SX.sym("x", 2), ca.SX.sym("e")
    d, schedule = ca.SX.sym("d", 3), ca.SX.sym("schedule", 2)
    # the split max(e, 0), max(-e, 0) with its corner rounded over EFFORT_SPLIT_WIDTH: the
    # linearisation then sees both pedals near coasting instead of a kink
    rounded = ca.sqrt(e * e + EFFORT_SPLIT_WIDTH**2)
    u = ca.vertcat(0.5 * (rounded + e), 0.5 * (rounded - e))
    f = model.ode_predict(ca.vertcat(0.0, x), u, d, schedule[0], schedule[1])[1:3]
    h = ts / substeps
    xk = x
    for _ in range(substeps):
        k1 = ca.substitute(f, x, xk)
        k2 = ca.substitute(f, x, xk + h / 2 * k1)
        k3 = ca.substitute(f, x, xk + h / 2 * k2)
        k4 = ca.substitute(f, x, xk + h * k3)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    jacobians = [ca.densify(ca.jacobian(xk, x)), ca.densify(ca.jacobian(xk, e))]
    return ca.Function("stage", [x, e, d, schedule], [xk, *jacobians],
                       ["x", "e", "d", "schedule"], ["xf", "A", "B"], {"cse": True})


def _linear_map(expression: ca.SX, y: ca.SX) -> tuple[ca.DM, np.ndarray]:
    """``(J, b)`` with ``expression = J y + b``; raises if the expression is not affine in ``y``."""
    jacobian = ca.jacobian(expression, y)
    if ca.depends_on(jacobian, y):
        raise ValueError("SpeedTrackingProblem: a residual or soft row is not linear in y")
    J = ca.DM(ca.evalf(jacobian))
    b = np.array(ca.evalf(ca.substitute(expression, y, ca.DM.zeros(y.numel())))).ravel()
    return J, b


def _compressed_rows(matrix: ca.DM) -> tuple[list[int], list[int], list[float]]:
    transposed = matrix.T  # CasADi stores columns: the columns of the transpose are the rows
    sparsity = transposed.sparsity()
    return list(sparsity.colind()), list(sparsity.row()), list(np.array(transposed.nonzeros(), dtype=float))


def _renamed(name: str, function: ca.Function) -> ca.Function:
    inputs = function.sx_in()
    return ca.Function(name, inputs, function.call(inputs), function.name_in(), function.name_out(), {"cse": True})
