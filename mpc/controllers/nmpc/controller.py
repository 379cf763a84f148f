"""Nonlinear MPC for speed tracking: settings, the compiled step, the IPOPT reference, the fallback.

The problem is :class:`speedmpc.mpc.controllers.nmpc.problem.SpeedTrackingProblem` (signed
effort, soft comfort, jerk and speed-limit constraints with exact L1 and quadratic slack
penalties, the brake's linear cost). Solvers (:attr:`MPCSettings.solver`):

* ``"sqp"``: the compiled C step (:mod:`speedmpc.mpc.controllers.nmpc.compiled_step`), a
  Gauss-Newton SQP with one linearisation per iteration, the condensed QP solved by the step's
  interior-point solver, a backtracking line search on the exact-penalty merit, iterated until
  the step's infinity norm is below ``tolerance`` (at most ``max_iter`` iterations);
* ``"rti"``: the same step as a real-time iteration: ``rti_iterations`` linearisations and QPs
  at the state predicted for the sample (the preparation), then the QP solution's first-order
  change for the measured state (the feedback);
* ``"ipopt"``: the in-Python reference, IPOPT on the same problem with explicit slacks (exact
  Hessian), with the parameters built by the C step.

The status of every solve is checked; a failed solve is never applied. The fallback is the
previous successful plan shifted by one sample (while it lasts), then a PI controller; each use
is counted, and a step that ran out of its time budget (``deadline_ms``) is flagged in the
command.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from speedmpc.models.checks import (
    is_real,
    require,
    require_choice,
    require_flag,
    require_integer,
    require_nonnegative,
    require_positive,
)
from speedmpc.models.dynamics import VehicleModel
from speedmpc.mpc.controllers.acc.gap_feedback import STANDSTILL_GAP, TIME_GAP, GapFeedbackACC, GapFeedbackSettings
from speedmpc.mpc.controllers.base import OK, Command, Controller, Fallback, Observation, split_effort
from speedmpc.mpc.controllers.nmpc.compiled_step import CompiledStep, StepOutput
from speedmpc.mpc.controllers.nmpc.interface import APPLIED_STATUSES
from speedmpc.mpc.controllers.nmpc.problem import NO_LEAD_GAP, NO_LIMIT, GapRows, SpeedTrackingProblem, Weights
from speedmpc.mpc.controllers.nmpc.step_library import build_step_library
from speedmpc.mpc.controllers.pi.controller import PIController, PISettings
from speedmpc.scenarios.case import ComfortLimits

SOLVERS = ("ipopt", "sqp", "rti")
REFERENCE_SHAPING = 0.9
"""Share of the comfort limits the shaped reference accelerates and brakes with."""
LAUNCH_SPEED = 0.1
"""Measured speed [m/s] below which, with a higher reference ahead, a solve starts from a launch guess."""
STANDSTILL_GAP_TOLERANCE = 0.05
"""Shortfall [m] of the desired gap allowed on top of the measured one while the car is at rest
(below :data:`LAUNCH_SPEED`). At rest the prediction creeps by millimetres over the plan (brake
force and rolling resistance fade in with the speed, and the rounded pedal split keeps a little
throttle); without the tolerance the gap rows weighed that creep at full weight and the SQP ran to
its iteration cap at 162 of 226 samples at rest behind a stopped lead (acc_lead_brake_5). Only at
rest: as a dead band while moving it kept a small oscillation alive along a platoon."""
LAUNCH_EFFORT = 0.3
"""Effort of the launch guess. At rest the model's standstill clamp (no deceleration below zero
speed) leaves the prediction without a gradient at zero effort on an uphill grade, so a guess
of zero effort can be a stationary point the SQP cannot leave."""
HESSIAN_REGULARISATION = 1e-4
"""Added to the Gauss-Newton Hessian's diagonal so that every QP is strictly convex."""
QP_TOLERANCE = 1e-8
"""Stationarity and complementarity tolerance of the step's interior-point QP solver."""
MAX_HORIZON = 500
"""Longest horizon N: the problem and its derivatives grow with it."""
MAX_SUBSTEPS = 20
"""Most RK4 steps per interval M (the problem grows with N M as with N)."""


@dataclass(frozen=True)
class MPCSettings:
    """Horizon, weights, constraints and solver of :class:`MPCController`."""

    sample_time: float = 0.2
    """Ts [s]."""
    horizon: int = 20
    """Number of intervals N, at most 500 (:data:`MAX_HORIZON`)."""
    substeps: int = 1
    """RK4 steps per interval M, at most 20 (:data:`MAX_SUBSTEPS`)."""
    w_speed: float = 1.0
    """Weight of the squared speed error [1/(m/s)²]."""
    w_rate: float = 2.0
    """Weight of the squared effort change per sample."""
    w_brake: float = 0.05
    """Linear weight of brake use (prefers coasting over braking)."""
    w_slack: float = 1e4
    """Quadratic weight of the soft constraints' violations."""
    w_slack_l1: float = 1e3
    """Linear (exact-penalty) weight of the soft constraints' violations."""
    comfort: ComfortLimits = field(default_factory=ComfortLimits.car)
    """Soft comfort acceleration, deceleration and jerk limits."""
    speed_limit: bool = False
    """Enforce the previewed speed limit as a soft constraint."""
    shape_reference: bool = True
    """Track the previewed reference rate-limited to the comfort limits (braking begins ahead of
    a drop); without it a reference step inside the horizon is tracked as a step."""
    grade_preview: bool = True
    """Use the previewed grade; if False the MPC assumes today's grade over the horizon."""
    solver: str = "sqp"
    """``sqp``, ``rti`` (the compiled step) or ``ipopt`` (the reference)."""
    max_iter: int = 30
    """Iteration cap of the SQP (and of IPOPT)."""
    rti_iterations: int = 1
    """Linearisations (and QPs) per sample in ``rti`` mode, all in the preparation."""
    line_search_iterations: int = 8
    """Halvings of the step the line search tries before it takes the shortest."""
    qp_max_iter: int = 50
    """Iteration cap of the interior-point QP solver."""
    tolerance: float = 1e-6
    """SQP: the largest effort change of a converged step (or a predicted merit decrease below its
    square, relative to ``1 + merit``); IPOPT: its tolerance."""
    follow_lead: bool = False
    """Follow the radar's lead vehicle (adaptive cruise control): the desired and the safe gap as
    soft rows over the plan, the lead's speed predicted from its measured speed and acceleration."""
    time_gap: float = TIME_GAP
    """Time gap T of the desired gap ``s0 + T v`` [s]."""
    standstill_gap: float = STANDSTILL_GAP
    """Standstill gap s0 of the desired gap [m]."""
    safe_gap_fraction: float = 0.5
    """The safe gap's share of the desired gap [-]."""
    gap_recovery_time: float = 5.0
    """Time over which a measured shortfall of the desired gap (after a cut-in) may close [s]."""
    lead_accel_decay: float = 1.5
    """Time constant [s] with which the lead's measured acceleration decays over the prediction."""
    w_gap: float = 1.0
    """Quadratic weight of a desired-gap shortfall [1/m²]."""
    w_gap_l1: float = 1e3
    """Linear (exact-penalty) weight of a desired-gap shortfall [1/m]."""
    w_safe: float = 1e5
    """Quadratic weight of a safe-gap shortfall [1/m²]."""
    w_safe_l1: float = 1e4
    """Linear weight of a safe-gap shortfall [1/m] (above the comfort rows': safety first)."""
    deadline_ms: float = 0.0
    """Time budget of one step [ms]; 0: none (the default, so that a simulation's results do not
    depend on the machine's speed). A step that runs out of it returns its last accepted iterate
    or falls back, and is counted as a deadline miss."""

    def __post_init__(self):
        owner = "MPCSettings"
        for name in ("sample_time", "w_speed", "tolerance"):
            require_positive(owner, name, getattr(self, name))
        for name in ("time_gap", "gap_recovery_time", "lead_accel_decay"):
            require_positive(owner, name, getattr(self, name))
        for name in ("w_rate", "w_brake", "w_slack", "w_slack_l1", "deadline_ms", "standstill_gap", "w_gap",
                     "w_gap_l1", "w_safe", "w_safe_l1"):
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
        require(owner, "safe_gap_fraction", self.safe_gap_fraction,
                is_real(self.safe_gap_fraction) and 0.0 <= self.safe_gap_fraction <= 1.0, "must be a number in [0, 1]")
        for name in ("speed_limit", "grade_preview", "shape_reference", "follow_lead"):
            require_flag(owner, name, getattr(self, name))
        require(owner, "comfort", self.comfort, isinstance(self.comfort, ComfortLimits), "must be a ComfortLimits")
        require_choice(owner, "solver", self.solver, SOLVERS)

    @property
    def deadline(self) -> float:
        """The step's time budget [s] (``inf``: none)."""
        return self.deadline_ms * 1e-3 if self.deadline_ms > 0 else math.inf


def build_problem(model: VehicleModel, settings: MPCSettings) -> SpeedTrackingProblem:
    """The optimal control problem of an MPC's settings."""
    c = settings.comfort
    weights = Weights(settings.w_speed, settings.w_rate, settings.w_brake, settings.w_slack, settings.w_slack_l1)
    s = settings
    gap = GapRows(s.time_gap, s.standstill_gap, s.safe_gap_fraction, s.w_gap, s.w_gap_l1, s.w_safe,
                  s.w_safe_l1) if s.follow_lead else None
    return SpeedTrackingProblem(model, settings.horizon, settings.substeps, settings.sample_time, weights,
                                c.accel, c.decel, c.jerk, settings.speed_limit, gap)


def step_settings(model: VehicleModel, settings: MPCSettings) -> dict[str, float | int]:
    """The ``SPEEDMPC_<KEY>`` settings the C step is compiled with."""
    c = settings.comfort
    return {
        "SAMPLE_TIME": settings.sample_time,
        "RTI": int(settings.solver == "rti"),
        "RTI_ITERATIONS": settings.rti_iterations,
        "MAX_ITER": settings.max_iter,
        "TOLERANCE": settings.tolerance,
        "LINE_SEARCH_ITERATIONS": settings.line_search_iterations,
        "QP_MAX_ITER": settings.qp_max_iter,
        "QP_TOLERANCE": QP_TOLERANCE,
        "DEADLINE": settings.deadline_ms * 1e-3,  # 0: none
        "GRADE_PREVIEW": int(settings.grade_preview),
        "SPEED_LIMIT": int(settings.speed_limit),
        "SHAPE_REFERENCE": int(settings.shape_reference),
        "SHAPING_ACCEL": REFERENCE_SHAPING * c.accel,
        "SHAPING_DECEL": REFERENCE_SHAPING * c.decel,
        "LAUNCH_SPEED": LAUNCH_SPEED,
        "STANDSTILL_GAP_TOLERANCE": STANDSTILL_GAP_TOLERANCE,
        "LAUNCH_EFFORT": LAUNCH_EFFORT,
        "HESSIAN_REGULARISATION": HESSIAN_REGULARISATION,
        "N_GEARS": model.params.n_gears,
        "NO_LIMIT": NO_LIMIT,
        "FOLLOW_LEAD": int(settings.follow_lead),
        "TIME_GAP": settings.time_gap,
        "STANDSTILL_GAP": settings.standstill_gap,
        "GAP_RECOVERY_TIME": settings.gap_recovery_time,
        "LEAD_ACCEL_DECAY": settings.lead_accel_decay,
        "NO_LEAD_GAP": NO_LEAD_GAP,
    }


def compiled_step(model: VehicleModel, settings: MPCSettings) -> tuple[SpeedTrackingProblem, CompiledStep]:
    """The problem of an MPC's settings and a workspace of its compiled step."""
    problem = build_problem(model, settings)
    library = build_step_library(problem, step_settings(model, settings))
    return problem, CompiledStep(library, settings.horizon, problem.layout.size)


class MPCController(Controller):
    """Nonlinear MPC: the compiled step (or the IPOPT reference), status checks and a counted fallback.

    Parameters
    ----------
    model : VehicleModel
    settings : MPCSettings
    fallback : PISettings
        Settings of the PI controller that takes over when no plan is left. With
        ``settings.follow_lead`` the constant-time-gap ACC at the MPC's gap policy
        (:class:`~speedmpc.mpc.controllers.acc.gap_feedback.GapFeedbackACC`) takes over instead, at
        once, without the shifted plan: neither a cruise controller nor a stale plan looks at the lead.
    """

    name = "mpc"

    def __init__(self, model: VehicleModel, settings: MPCSettings, fallback: PISettings):
        super().__init__(settings.sample_time, settings.horizon)
        self.model, self.settings = model, settings
        self.problem, self.compiled = compiled_step(model, settings)
        reference = settings.solver == "ipopt"
        self.reference = self.problem.reference_solver(max_iter=settings.max_iter) if reference else None
        self.fallback_pi = PIController(model, fallback)
        self.fallback_acc = GapFeedbackACC(model, GapFeedbackSettings(
            settings.sample_time, settings.time_gap, settings.standstill_gap, comfort=settings.comfort,
        )) if settings.follow_lead else None
        self.last_output: StepOutput | None = None
        self.reset()

    def reset(self) -> None:
        self.compiled.reset()
        self.fallback_pi.reset()
        if self.fallback_acc is not None:
            self.fallback_acc.reset()
        self.plan: np.ndarray | None = None
        self.plan_age = 0
        self.failures = 0

    def step(self, observation: Observation) -> Command:
        start = time.perf_counter()
        out = self.compiled.step(observation) if self.reference is None else self._reference_step(observation)
        self.last_output = out
        elapsed = time.perf_counter() - start
        status = OK if out.source == "plan" and out.status in APPLIED_STATUSES else out.status
        if out.source == "plan":
            self.fallback_pi.integral = 0.0
            if self.fallback_acc is not None:
                self.fallback_acc.reset()  # a take-over starts from its own law
            return Command(out.throttle, out.brake, status, elapsed, out.iterations, Fallback.NONE,
                           deadline_missed=out.deadline_missed)
        self.failures += 1
        if self.fallback_acc is not None:
            acc = self.fallback_acc.step(observation)
            return Command(acc.throttle, acc.brake, status, time.perf_counter() - start, out.iterations,
                           Fallback.ACC, deadline_missed=out.deadline_missed)
        if out.source == "shifted_plan":
            return Command(out.throttle, out.brake, status, elapsed, out.iterations, Fallback.SHIFTED_PLAN,
                           deadline_missed=out.deadline_missed)
        pi = self.fallback_pi.step(observation)
        return Command(pi.throttle, pi.brake, status, time.perf_counter() - start, out.iterations, Fallback.PI,
                       deadline_missed=out.deadline_missed)

    def _reference_step(self, observation: Observation) -> StepOutput:
        """One step solved by IPOPT on the parameters the C step builds, with the same fallback."""
        start = time.perf_counter()
        n = self.settings.horizon
        x0 = observation.state[1:3]
        effort_prev = observation.previous[0] - observation.previous[1]
        if self.plan is not None:
            guess = np.concatenate([self.plan[1:], self.plan[-1:]])
        else:
            guess = np.full(n, effort_prev)
        params = self.compiled.parameters(observation)
        reference = params[self.problem.layout.slice("v_ref")]
        if x0[0] < LAUNCH_SPEED and np.max(reference) > LAUNCH_SPEED:
            guess = np.full(n, LAUNCH_EFFORT)
        solved, status, iterations = False, "invalid_input", 0
        if np.all(np.isfinite(params)) and np.all(np.isfinite(np.array(self.problem.rows(guess, params)))):
            efforts, stats = self.problem.solve_reference(self.reference, params, guess)
            iterations = int(stats.get("iter_count", 0))
            solved = bool(stats.get("success", False)) and bool(np.all(np.isfinite(efforts)))
            status = "Solve_Succeeded" if solved else str(stats.get("return_status", "unknown"))
        elapsed = time.perf_counter() - start
        deadline_missed = elapsed > self.settings.deadline
        if solved:
            self.plan, self.plan_age = np.clip(efforts, -1.0, 1.0), 0
            merit = self.problem.merit(self.plan, params)
            return StepOutput(*split_effort(self.plan[0]), status, "plan", iterations, 0, deadline_missed, 0,
                              math.nan, merit, 0.0, elapsed)
        self.plan_age += 1
        if self.plan is not None and self.plan_age < n:
            return StepOutput(*split_effort(self.plan[self.plan_age]), status, "shifted_plan", iterations, 0,
                              deadline_missed, 0, math.nan, math.nan, 0.0, elapsed)
        self.plan = None
        return StepOutput(0.0, 0.0, status, "none", iterations, 0, deadline_missed, 0, math.nan, math.nan, 0.0, elapsed)

