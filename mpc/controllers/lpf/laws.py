"""The LPF baseline: SUMO's first-order-lag cruise control (``CC`` model), see docs/lpf_sumo.md.

A pure *kinematic* reference model: it knows no vehicle forces, mass, grade or wind, only
a speed, a lagged acceleration and their limits. Two flavours share one simulation loop:

* :class:`SumoCC`: what SUMO 1.28 actually does with ``carFollowModel="CC"`` and the
  cruise controller switched on (steps 1-5 of docs/lpf_sumo.md), in both speed-mode variants
  (SUMO's default speed checks, or ``setSpeedMode(id, 0)``), with presets for SUMO's
  passenger and truck vTypes; one step is :func:`sumo_cc_step`. It is verified against a
  running SUMO 1.28 (``tests/test_sumo_lpf.py``, through :mod:`speedmpc.mpc.sumo.native`) to within
  1e-9 m/s; three details where SUMO differs from the wording of its documentation are in
  :func:`sumo_cc_step`.
* :class:`ThesisLPF`: the thesis's LPF (§3.3, eqs. 27-30) with its parameter set
  (Δt = 0.1 s, γ = 0.3 s, k = 1, car [-7.5, 2.9] m/s², truck [-4, 1.3] m/s²); one step is
  :func:`thesis_lpf_step`.

:func:`simulate_lpf` runs either flavour against a constant or time-varying desired speed.

Indexing (both flavours). Step ``k`` runs from ``t[k] = k·dt`` to ``t[k+1]``: it reads the
speed ``v[k]``, the previous acceleration ``a[k-1]`` (``accel0`` before the first step) and
the desired speed ``desired[k]``, and produces the acceleration ``a[k]`` applied over the
step and ``v[k+1] = max(0, v[k] + a[k]·dt)``. In the thesis's notation (eqs. 28 and 30)
``a[k]`` is its ``a[n]`` and ``v[k+1]`` its ``v[n]`` with ``n = k + 1``.

Relation to SUMO's timing (docs/lpf_sumo.md). :func:`simulate_lpf` simulates from the first
*controlled* step, i.e. ``k = 0`` is the first step in which the CC law acts and the vehicle
may move. In SUMO:

* a vehicle inserted with ``departSpeed="0"`` stands still during its insertion step. If
  SUMO reports it first at time ``T0`` (speed 0, acceleration 0), its first controlled step
  is ``T0 → T0 + dt``; so SUMO's speed at ``T0 + k·dt`` is ``v[k]`` (with ``speed0 = 0``,
  ``accel0 = 0``) and the acceleration SUMO reports at ``T0 + (k+1)·dt`` is ``a[k]``.
  The insertion step is *not* part of the returned series.
* a ``carFollowModel.ccds`` change acts from the next step: a value written through TraCI
  after SUMO has reported the sample at ``t[k]`` is used by step ``k`` (``t[k] → t[k+1]``)
  and first shows in ``v[k+1]``. ``desired_speed(t[k])`` here is exactly that value, the
  desired speed *in force during* step ``k``.
* ``laneMaxV`` of step ``k`` is ``desired[k-1]`` (SUMO's CC sets the speed factor to
  ``ccDesiredSpeed / lane speed limit`` at the end of every step); for the first controlled
  step it is the lane speed limit (assuming the vType's speed factor is 1, ``speedDev=0``).
  To start in the middle of a SUMO run, set ``lane_speed_limit`` to the desired speed of
  the step before.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from speedmpc.models.checks import is_real, require, require_flag, require_nonnegative, require_positive
from speedmpc.models.constants import KMH

PASSENGER_MAX_SPEED = 200.0 * KMH
"""SUMO's default ``maxSpeed`` of vClass ``passenger`` [m/s] (200 km/h)."""

TRUCK_MAX_SPEED = 130.0 * KMH
"""SUMO's default ``maxSpeed`` of vClass ``truck`` [m/s] (130 km/h)."""

DEFAULT_LANE_SPEED = 13.89
"""netconvert's default lane speed limit [m/s] (``--default.speed``, 50 km/h)."""

SUMO_NUMERICAL_EPS = 0.001
"""SUMO's ``NUMERICAL_EPS`` [m/s]: the floor of a CC vehicle's requested speed (see :func:`sumo_cc_step`)."""


def _check(owner: str, name: str, value, ok: bool, allowed: str) -> None:
    require(owner, name, value, is_real(value) and not math.isnan(value) and ok, allowed)


def _positive(owner: str, name: str, value, unit: str) -> None:
    require_positive(owner, name, value, f"must be a positive finite number [{unit}]")


def _clamp(x: float, low: float, high: float) -> float:
    return min(high, max(low, x))


@dataclass(frozen=True)
class SumoCC:
    """Settings of SUMO's cruise control with its first-order-lag engine (docs/lpf_sumo.md).

    Defaults are SUMO 1.28's (``MSCFModel_CC`` and the passenger vType); use
    :meth:`passenger` or :meth:`truck` for the vClass presets. Every field is validated;
    a bad value raises ``ValueError`` naming the field.
    """

    dt: float = 0.1
    """Simulation step length [s] (SUMO's ``--step-length``)."""
    kp: float = 1.0
    """Gain of the CC law ``u_cc = -kp (v - ccDesiredSpeed)`` [1/s] (vType attribute ``kp``)."""
    cc_accel: float = 1.5
    """Upper limit of the CC law's acceleration ``ccAccel`` [m/s²]."""
    cc_decel: float = 1.5
    """Deceleration limit of the CC law ``ccDecel`` [m/s²], positive."""
    accel: float = 2.6
    """vType ``accel`` [m/s²]: caps the requested speed and the lagged acceleration."""
    decel: float = 4.5
    """vType ``decel`` [m/s²], positive: floors the lagged acceleration and the speed checks."""
    tau_engine: float = 0.5
    """Time constant of the first-order-lag engine ``tauEngine`` [s] (0: no lag)."""
    u_min: float = -1e6
    """Lower clip of the controller acceleration ``uMin`` [m/s²]."""
    u_max: float = 1e6
    """Upper clip of the controller acceleration ``uMax`` [m/s²]."""
    speed_checks: bool = True
    """``True``: SUMO's default speed mode (lane and vType speed caps apply);
    ``False``: ``setSpeedMode(id, 0)`` (speed-mode bit 0 cleared, no such cap)."""
    vtype_max_speed: float = PASSENGER_MAX_SPEED
    """vType ``maxSpeed`` [m/s] (passenger 200 km/h, truck 130 km/h). SUMO 1.28's CC does not
    cap the speed by it (see :func:`sumo_cc_step`); it limits the departure speed only."""
    lane_speed_limit: float = DEFAULT_LANE_SPEED
    """Speed limit of the lane [m/s]: ``laneMaxV`` before the first controlled step (0, as after
    a desired speed of 0, holds a vehicle at rest)."""

    def __post_init__(self):
        owner = "SumoCC"
        _positive(owner, "dt", self.dt, "s")
        _positive(owner, "kp", self.kp, "1/s")
        _positive(owner, "cc_accel", self.cc_accel, "m/s²")
        _positive(owner, "cc_decel", self.cc_decel, "m/s² (a deceleration, given as a positive number)")
        _positive(owner, "accel", self.accel, "m/s²")
        _positive(owner, "decel", self.decel, "m/s² (a deceleration, given as a positive number)")
        _check(
            owner,
            "tau_engine",
            self.tau_engine,
            is_real(self.tau_engine) and 0 <= self.tau_engine < math.inf,
            "must be a finite number of seconds >= 0",
        )
        _check(owner, "u_min", self.u_min, True, "must be a number [m/s²]")
        _check(
            owner,
            "u_max",
            self.u_max,
            is_real(self.u_max) and is_real(self.u_min) and self.u_max > self.u_min,
            f"must be a number [m/s²] greater than u_min = {self.u_min!r}",
        )
        require_flag(owner, "speed_checks", self.speed_checks, "must be True or False")
        _positive(owner, "vtype_max_speed", self.vtype_max_speed, "m/s")
        require_nonnegative(
            owner, "lane_speed_limit", self.lane_speed_limit, "must be a finite number >= 0 [m/s] (0: a lane at rest)"
        )

    @property
    def alpha(self) -> float:
        """Lag coefficient ``α = dt / (tauEngine + dt)`` [-]."""
        return self.dt / (self.tau_engine + self.dt)

    @classmethod
    def passenger(cls, **changes) -> SumoCC:
        """SUMO's defaults for a passenger-car vType (accel 2.6, decel 4.5 m/s², 200 km/h).

        Parameters
        ----------
        **changes
            Fields to override, e.g. ``SumoCC.passenger(speed_checks=False)``.
        """
        return cls(**{"accel": 2.6, "decel": 4.5, "vtype_max_speed": PASSENGER_MAX_SPEED, **changes})

    @classmethod
    def truck(cls, **changes) -> SumoCC:
        """SUMO's defaults for a truck vType (accel 1.3, decel 4.0 m/s², 130 km/h).

        Parameters
        ----------
        **changes
            Fields to override, e.g. ``SumoCC.truck(tau_engine=1.0)``.
        """
        return cls(**{"accel": 1.3, "decel": 4.0, "vtype_max_speed": TRUCK_MAX_SPEED, **changes})

    def with_changes(self, **changes) -> SumoCC:
        """Return a validated copy with some fields replaced."""
        return replace(self, **changes)


@dataclass(frozen=True)
class ThesisLPF:
    """Settings of the thesis's LPF (thesis §3.3, eqs. 27-30) and its parameter set.

    ``a_des = -k (v - v_des)`` (eq. 27, disturbance ζ = 0), ``a[n] = β a_des[n] + (1-β) a[n-1]``
    (eq. 28), ``β = Δt / (γ + Δt)`` (eq. 29), ``v[n] = v[n-1] + a[n] Δt`` (eq. 30), with the
    acceleration of the vehicle limited to ``[a_min, a_max]``. Defaults are the thesis's
    runs (Δt = 0.1 s, γ = 0.3 s, car limits); see :meth:`car` and :meth:`truck`.
    """

    dt: float = 0.1
    """Time step Δt [s] (thesis runs: 0.1 s; SUMO's default quoted there: 0.01 s)."""
    gamma: float = 0.3
    """Filter time constant γ [s] (thesis runs: 0.3 s; SUMO's default quoted there: 0.5 s)."""
    k: float = 1.0
    """Cruise-control gain k [1/s]: 1, "set to 1 by default" (thesis §3.3, eq. 27)."""
    a_min: float = -7.5
    """Floor of the acceleration [m/s²], negative (thesis car: -7.5, truck: -4)."""
    a_max: float = 2.9
    """Ceiling of the acceleration [m/s²], positive (thesis car: 2.9, truck: 1.3)."""

    def __post_init__(self):
        owner = "ThesisLPF"
        _positive(owner, "dt", self.dt, "s")
        _check(
            owner,
            "gamma",
            self.gamma,
            is_real(self.gamma) and 0 <= self.gamma < math.inf,
            "must be a finite number of seconds >= 0",
        )
        _positive(owner, "k", self.k, "1/s")
        _check(
            owner,
            "a_min",
            self.a_min,
            is_real(self.a_min) and -math.inf < self.a_min < 0,
            "must be a finite negative number [m/s²]",
        )
        _check(
            owner,
            "a_max",
            self.a_max,
            is_real(self.a_max) and 0 < self.a_max < math.inf,
            "must be a finite positive number [m/s²]",
        )

    @property
    def beta(self) -> float:
        """Filter coefficient ``β = Δt / (γ + Δt)`` [-] (thesis eq. 29)."""
        return self.dt / (self.gamma + self.dt)

    @classmethod
    def car(cls, **changes) -> ThesisLPF:
        """The thesis's passenger-car limits, ``a ∈ [-7.5, 2.9]`` m/s²."""
        return cls(**{"a_min": -7.5, "a_max": 2.9, **changes})

    @classmethod
    def truck(cls, **changes) -> ThesisLPF:
        """The thesis's truck limits, ``a ∈ [-4, 1.3]`` m/s²."""
        return cls(**{"a_min": -4.0, "a_max": 1.3, **changes})

    def with_changes(self, **changes) -> ThesisLPF:
        """Return a validated copy with some fields replaced."""
        return replace(self, **changes)


def sumo_cc_step(settings: SumoCC, v: float, a_prev: float, desired: float, lane_max: float) -> tuple[float, float]:
    """One step of SUMO's CC with the first-order-lag engine, steps 1-5 of docs/lpf_sumo.md as SUMO 1.28 runs them.

    Three details differ from the wording of SUMO's documentation; each was found by running SUMO 1.28 side by
    side (``tests/test_sumo_lpf.py``) and traced in SUMO's source:

    * the requested speed is floored at :data:`SUMO_NUMERICAL_EPS` (0.001 m/s) before the
      caps: on the last edge of its route ``MSVehicle::planMoveInternal`` takes
      ``MAX2(NUMERICAL_EPS, freeSpeed)``, and the CC's ``freeSpeed`` is ``max(0, v + dt·u_cc)``.
      Without speed checks a CC vehicle told to stop therefore creeps at about 1 mm/s; with
      them ``laneMaxV = 0`` brings it to rest;
    * the vType's ``maxSpeed`` does not cap the speed: it acts only through
      ``MSCFModel::maxNextSpeed``, which ``MSCFModel_CC`` overrides with ``v + accel·dt``
      (a cap ``min(laneMaxV, maxSpeed)`` would hold it there; SUMO 1.28 drives a CC vehicle with
      ``maxSpeed = 20`` at a desired 25 m/s);
    * the lag's state is the acceleration SUMO reports, ``(v_{k+1} - v_k)/dt``
      (``FirstOrderLagModel::getRealAcceleration`` is given ``veh->getAcceleration()``), which
      differs from the lag's output where the speed is floored at 0.

    Parameters
    ----------
    settings : SumoCC
    v : float
        Speed at the start of the step [m/s], ``>= 0``.
    a_prev : float
        Acceleration of the previous step as SUMO reports it, the lag's state [m/s²].
    desired : float
        ``ccDesiredSpeed`` in force during this step [m/s].
    lane_max : float
        ``laneMaxV`` [m/s]: the previous step's desired speed (the lane speed limit before
        the first step). Used only when ``settings.speed_checks`` is true.

    Returns
    -------
    v_next : float
        Speed at the end of the step [m/s].
    a : float
        Acceleration over the step as SUMO reports it, ``(v_next - v)/dt``: the lag's output
        unless the speed was floored at 0; the lag's next state [m/s²].
    """
    s = settings
    dt = s.dt
    # Step 1 (docs/lpf_sumo.md): CC law, u_cc = min(ccAccel, max(-ccDecel, -kp (v - ccDesiredSpeed))).
    u_cc = min(s.cc_accel, max(-s.cc_decel, -s.kp * (v - desired)))
    # Step 2: requested speed v + dt·u_cc (the CC's _v floors it at 0, planMoveInternal
    # at NUMERICAL_EPS), capped by v + accel·dt (the CC's maxNextSpeed) and, with speed checks
    # (SUMO's default speed mode), by max(laneMaxV, max(0, v - decel·dt)).
    return _engine_step(s, v, a_prev, max(SUMO_NUMERICAL_EPS, max(0.0, v + dt * u_cc)), lane_max)


def _engine_step(s: SumoCC, v: float, a_prev: float, requested: float, lane_max: float) -> tuple[float, float]:
    """Steps 2-5 of docs/lpf_sumo.md from the law's requested speed: caps, clip, lag engine, floor."""
    dt = s.dt
    v_req = min(requested, v + s.accel * dt)
    if s.speed_checks:
        v_req = min(v_req, max(lane_max, max(0.0, v - s.decel * dt)))
    # Step 3: controller acceleration u = (v_req - v)/dt, clipped to [uMin, uMax].
    u = _clamp((v_req - v) / dt, s.u_min, s.u_max)
    # Step 4: first-order lag, a_k = clamp(α u + (1-α) a_{k-1}, -decel, accel).
    alpha = s.alpha
    a = _clamp(alpha * u + (1.0 - alpha) * a_prev, -s.decel, s.accel)
    # Step 5: v_{k+1} = max(0, v_k + a_k dt); SUMO then reports (v_{k+1} - v_k)/dt.
    v_next = max(0.0, v + a * dt)
    return v_next, (v_next - v) / dt


@dataclass(frozen=True)
class SumoACC:
    """The ACC settings of SUMO's CC model beside its :class:`SumoCC` ones (docs/acc.md)."""

    headway: float = 1.5
    """``ccAccHeadwayTime`` h [s] (TraCI ``ccaht``)."""
    lam: float = 0.1
    """The vType's ``lambda`` [1/s]: the gain on the spacing error."""
    min_gap: float = 2.5
    """The vType's ``minGap`` [m] (SUMO's passenger default): SUMO's gap is the bumper gap less it."""

    def __post_init__(self):
        for name, unit in (("headway", "s"), ("lam", "1/s")):
            _positive("SumoACC", name, getattr(self, name), unit)
        _check("SumoACC", "min_gap", self.min_gap, is_real(self.min_gap) and 0 <= self.min_gap < math.inf,
               "must be a finite number of metres >= 0")


SUMO_ACC_RANGE = 250.0
"""Gap [m] beyond which SUMO's CC model applies its cruise law alone (``MSCFModel_CC::_v``)."""
SUMO_ACC_SPACING = 2.0
"""Net standstill gap [m] of SUMO's ACC law (hard-coded in ``MSCFModel_CC::_acc``)."""


def sumo_acc_step(settings: SumoCC, acc: SumoACC, v: float, a_prev: float, desired: float, lane_max: float,
                  gap: float, lead_speed: float) -> tuple[float, float]:
    """One step of SUMO's CC model with its ACC active (``ccac = 1``), as SUMO 1.28 runs it.

    The controller's acceleration is the lower of the cruise law ``u_cc`` (as in
    :func:`sumo_cc_step`) and the ACC law ::

        u_acc = -(v - v_lead + λ (h v + 2 - gap)) / h

    (``h = acc.headway``, ``λ = acc.lam``), the cruise law alone beyond
    :data:`SUMO_ACC_RANGE`; it requests ``max(0, v + u dt)``. The rest is :func:`sumo_cc_step`'s:
    the cap ``v + accel dt``, with speed checks the lane cap, the clip to ``[uMin, uMax]``, the
    first-order-lag engine and the floor at 0. Unlike the cruise law alone, the request is not
    floored at :data:`SUMO_NUMERICAL_EPS`: with a leader, SUMO takes the lower of the leader's
    ``followSpeed`` (not floored) and the floored ``freeSpeed``, which here are the same law.

    Parameters
    ----------
    settings : SumoCC
    acc : SumoACC
        Headway and ``lambda`` (the caller subtracts ``acc.min_gap`` for ``gap``).
    v, a_prev, desired, lane_max : float
        As in :func:`sumo_cc_step`.
    gap : float
        SUMO's gap to the leader [m]: its back less the ego's front less the ego's ``minGap``.
    lead_speed : float
        The leader's speed at the start of the step [m/s].

    Returns
    -------
    v_next, a : float
        As in :func:`sumo_cc_step`.
    """
    s, h = settings, acc.headway
    u_cc = min(s.cc_accel, max(-s.cc_decel, -s.kp * (v - desired)))
    u_acc = -(v - lead_speed + acc.lam * (-gap + h * v + SUMO_ACC_SPACING)) / h
    u_law = u_cc if (gap > SUMO_ACC_RANGE or u_cc < u_acc) else u_acc
    return _engine_step(s, v, a_prev, max(0.0, v + s.dt * u_law), lane_max)


def thesis_lpf_step(settings: ThesisLPF, v: float, a_prev: float, desired: float) -> tuple[float, float]:
    """One step of the thesis's LPF (thesis §3.3, eqs. 27-30).

    The limit ``[a_min, a_max]`` applies *after* the filter, to ``a[n]``: the thesis limits
    "the acceleration of the vehicle at any point" (§3.3, after eq. 30), which is the
    filter output integrated in eq. 30; the limited value is also the filter's state
    ``a[n-1]`` of the next step (as SUMO's lag clamp does). ``a_des`` uses the speed at the
    start of the step, ``v[n-1]`` (eq. 27 leaves the index open; ``v[n]`` would be implicit).
    The speed is floored at 0 (not in the thesis).

    Parameters
    ----------
    settings : ThesisLPF
    v : float
        Speed at the start of the step, ``v[n-1]`` [m/s].
    a_prev : float
        Previous acceleration ``a[n-1]`` [m/s²].
    desired : float
        Desired speed ``v_des`` [m/s].

    Returns
    -------
    v_next : float
        ``v[n]`` [m/s].
    a : float
        ``a[n]`` [m/s²], applied over the step.
    """
    s = settings
    # Thesis eq. 27 (ζ = 0): a_des = -k (v - v_des).
    a_des = -s.k * (v - desired)
    # Thesis eqs. 28-29, then the limit a ∈ [a_min, a_max] on the filter output.
    beta = s.beta
    a = _clamp(beta * a_des + (1.0 - beta) * a_prev, s.a_min, s.a_max)
    # Thesis eq. 30, speed kept >= 0.
    v_next = max(0.0, v + a * s.dt)
    return v_next, a


@dataclass
class LpfResult:
    """Time series of one LPF run.

    Attributes
    ----------
    t : numpy.ndarray
        Sample times [s], ``t[k] = k·dt``, ``n + 1`` values for ``n`` steps; ``t[0]`` is the
        start of the first controlled step.
    v : numpy.ndarray
        Speed [m/s] at ``t`` (``v[0] = speed0``), ``n + 1`` values.
    a : numpy.ndarray
        Acceleration [m/s²] applied over step ``k`` (``t[k] → t[k+1]``), ``n`` values. For
        the thesis's LPF the filter output, so ``v[k+1] = max(0, v[k] + a[k]·dt)`` (they
        differ only where the speed is floored at 0); for :class:`SumoCC` the acceleration
        SUMO reports, ``(v[k+1] - v[k])/dt`` (see :func:`sumo_cc_step`).
    desired : numpy.ndarray
        Desired speed [m/s] used in step ``k``, ``n`` values.
    settings : SumoCC or ThesisLPF
        The settings of the run.
    """

    t: np.ndarray
    v: np.ndarray
    a: np.ndarray
    desired: np.ndarray
    settings: SumoCC | ThesisLPF
    s: np.ndarray | None = None
    """Position [m] at ``t`` (trapezoidal integral of ``v`` from ``position0``)."""

    def time_to_speed(self, speed: float) -> float:
        """Time [s] at which the speed first reaches ``speed``, from either side.

        The first crossing is interpolated linearly between samples; ``t[0]`` if the run
        starts at ``speed``; ``nan`` if the speed never reaches it.
        """
        diff = np.asarray(self.v, dtype=float) - float(speed)
        if diff[0] == 0.0:
            return float(self.t[0])
        crossed = np.nonzero(np.sign(diff) != np.sign(diff[0]))[0]
        if len(crossed) == 0:
            return math.nan
        k = crossed[0]
        t0, t1, d0, d1 = self.t[k - 1], self.t[k], diff[k - 1], diff[k]
        return float(t0 + d0 * (t1 - t0) / (d0 - d1))


def _desired_function(desired_speed) -> Callable[[float], float]:
    if callable(desired_speed):
        return desired_speed
    if is_real(desired_speed):
        constant = float(desired_speed)
        return lambda t: constant
    raise ValueError(
        f"simulate_lpf: desired_speed = {desired_speed!r}: must be a speed [m/s] or a function of time [s]"
    )


def simulate_lpf(
    settings: SumoCC | ThesisLPF,
    desired_speed: float | Callable[[float], float],
    duration: float,
    speed0: float = 0.0,
    accel0: float = 0.0,
    position0: float = 0.0,
    by_position: bool = False,
) -> LpfResult:
    """Simulate the LPF cruise control from its first controlled step.

    Step ``k`` (``t[k] = k·dt → t[k+1]``) uses ``desired_speed(t[k])``, the speed ``v[k]``
    and the previous acceleration (``accel0`` for ``k = 0``); for :class:`SumoCC` its
    ``laneMaxV`` is the previous step's desired speed, and ``settings.lane_speed_limit``
    for ``k = 0``. The run does *not* include SUMO's insertion step: for a vehicle inserted
    with ``departSpeed=0`` and first reported at SUMO time ``T0``, SUMO's speed at
    ``T0 + k·dt`` is ``v[k]``; a desired speed set through TraCI after the sample at
    ``t[k]`` acts from step ``k`` on (see the module docstring).

    Parameters
    ----------
    settings : SumoCC or ThesisLPF
    desired_speed : float or callable
        Desired speed [m/s], constant or a function of time [s] evaluated at the start of
        every step; values must be finite and ``>= 0``.
    duration : float
        Simulated time [s]; ``ceil(duration / dt)`` steps are taken.
    speed0 : float
        Speed at ``t = 0`` [m/s], ``>= 0``.
    accel0 : float
        Acceleration of the step before the first one (initial state of the lag) [m/s²].
    position0 : float
        Position at ``t = 0`` [m].
    by_position : bool
        Call ``desired_speed(t, s)`` with the LPF's own position (speed zones) instead of
        ``desired_speed(t)``.

    Returns
    -------
    LpfResult
    """
    if isinstance(settings, SumoCC):
        is_sumo = True
    elif isinstance(settings, ThesisLPF):
        is_sumo = False
    else:
        raise ValueError(f"simulate_lpf: settings = {settings!r}: must be a SumoCC or a ThesisLPF")
    _check(
        "simulate_lpf",
        "duration",
        duration,
        is_real(duration) and 0 < duration < math.inf,
        "must be a positive finite number of seconds",
    )
    _check(
        "simulate_lpf",
        "speed0",
        speed0,
        is_real(speed0) and 0 <= speed0 < math.inf,
        "must be a finite speed >= 0 [m/s]",
    )
    _check("simulate_lpf", "accel0", accel0, is_real(accel0) and math.isfinite(accel0), "must be finite [m/s²]")
    desired_fn = _desired_function(desired_speed)
    dt = settings.dt
    n = int(math.ceil(duration / dt - 1e-9))
    t = np.arange(n + 1) * dt
    v = np.zeros(n + 1)
    a = np.zeros(n)
    desired = np.zeros(n)
    v[0] = float(speed0)
    pos = np.zeros(n + 1)
    pos[0] = float(position0)
    a_prev = float(accel0)
    lane_max = settings.lane_speed_limit if is_sumo else math.nan
    for k in range(n):
        d = desired_fn(float(t[k]), float(pos[k])) if by_position else desired_fn(float(t[k]))
        if not (is_real(d) and math.isfinite(d) and d >= 0):
            raise ValueError(
                f"simulate_lpf: desired_speed at t = {t[k]:.3f} s is {d!r}: must be a finite speed >= 0 [m/s]"
            )
        d = float(d)
        if is_sumo:
            v[k + 1], a[k] = sumo_cc_step(settings, v[k], a_prev, d, lane_max)
            lane_max = d  # laneMaxV of the next step: this step's desired speed
        else:
            v[k + 1], a[k] = thesis_lpf_step(settings, v[k], a_prev, d)
        desired[k] = d
        a_prev = a[k]
        pos[k + 1] = pos[k] + 0.5 * (v[k] + v[k + 1]) * dt
    return LpfResult(t=t, v=v, a=a, desired=desired, settings=settings, s=pos)


__all__ = [
    "LpfResult",
    "SumoCC",
    "ThesisLPF",
    "simulate_lpf",
    "sumo_cc_step",
    "thesis_lpf_step",
]
