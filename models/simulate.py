"""Open-loop simulation of the plant with CasADi integrators and discrete gears.

The plant is integrated step by step (``dt``): inputs are held over a step (zero-order
hold, sampled at its start), the grade is a function of position and the headwind a
function of time *inside* the integrated right-hand side, and the discrete gearbox shifts
between steps. Three steppers share that loop:

* ``"cvodes"``: SUNDIALS CVODES through CasADi, the accurate reference (tight tolerances);
* ``"rk"``: CasADi's fixed-step explicit Runge-Kutta (RK4), ``rk_substeps`` per step;
* ``"scipy"``: ``scipy.integrate.solve_ivp`` on the same CasADi right-hand side, used as an
  independent reference in tests and benchmarks.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from models.dynamics import OUTPUT_NAMES, VehicleModel
from models.gears import Gearbox, schedule_gear

METHODS = ("cvodes", "rk", "scipy")


@dataclass(frozen=True)
class Profile:
    """A piecewise-linear profile ``y(x)``, constant beyond its ends.

    Parameters
    ----------
    x : sequence of float
        Strictly increasing abscissae (position [m] for grade, time [s] for wind).
    y : sequence of float
        Values (grade angle [rad], headwind [m/s]).
    """

    x: tuple[float, ...]
    y: tuple[float, ...]

    def __post_init__(self):
        if len(self.x) != len(self.y) or len(self.x) < 1:
            raise ValueError(f"Profile: x and y must have the same length >= 1, got {len(self.x)} and {len(self.y)}")
        if any(b <= a for a, b in zip(self.x, self.x[1:])):
            raise ValueError(f"Profile: x must be strictly increasing, got {list(self.x)}")

    @classmethod
    def constant(cls, value: float) -> Profile:
        """A profile that is ``value`` everywhere."""
        return cls((0.0,), (float(value),))

    def symbolic(self, arg):
        """CasADi expression of the profile at ``arg``."""
        if len(self.x) == 1:
            return self.y[0] + 0.0 * arg
        clamped = ca.fmin(ca.fmax(arg, self.x[0]), self.x[-1])  # pw_lin alone extrapolates linearly
        return ca.pw_lin(clamped, ca.DM(self.x), ca.DM(self.y))

    def __call__(self, arg):
        """Numerical value(s) at ``arg``."""
        return np.interp(arg, self.x, self.y)


@dataclass
class SimulationResult:
    """Time series of one open-loop run, sampled at the start of every step.

    Attributes
    ----------
    t, s, v, load, throttle, brake, gear : numpy.ndarray
        Time [s], position [m], speed [m/s], engine load [-], inputs [-], engaged gear.
    outputs : dict of numpy.ndarray
        Every model output of :data:`models.dynamics.OUTPUT_NAMES` at the samples.
    success : bool
    status : str
        ``"finished"``, ``"stopped"`` (the stop condition was met) or ``"failed"``.
    message : str
    method : str
    """

    t: np.ndarray
    s: np.ndarray
    v: np.ndarray
    load: np.ndarray
    throttle: np.ndarray
    brake: np.ndarray
    gear: np.ndarray
    outputs: dict[str, np.ndarray] = field(default_factory=dict)
    success: bool = True
    status: str = "finished"
    message: str = ""
    method: str = ""

    @property
    def a(self) -> np.ndarray:
        """Acceleration [m/s²] at the samples."""
        return self.outputs["acceleration"]

    def time_to_speed(self, speed: float, start_speed: float | None = None) -> float:
        """Time [s] from reaching ``start_speed`` (default: the start) to first reaching ``speed``.

        Crossings are interpolated linearly between samples; ``nan`` if never reached.
        """
        t_end = _crossing_time(self.t, self.v, speed)
        t_start = self.t[0] if start_speed is None else _crossing_time(self.t, self.v, start_speed)
        return t_end - t_start


def _crossing_time(t, v, speed):
    if v[0] >= speed:
        return float(t[0])
    above = np.nonzero(v >= speed)[0]
    if len(above) == 0:
        return math.nan
    k = above[0]
    return float(t[k - 1] + (speed - v[k - 1]) * (t[k] - t[k - 1]) / (v[k] - v[k - 1]))


def _as_function(value, name: str) -> Callable[[float], float]:
    if callable(value):
        return value
    if isinstance(value, (int, float)) and 0.0 <= value <= 1.0:
        constant = float(value)
        return lambda t: constant
    raise ValueError(f"simulate: {name} = {value!r}: must be a number in [0, 1] or a function of time")


class Plant:
    """One-step integrator of a vehicle on a road, for a chosen method.

    Parameters
    ----------
    model : VehicleModel
    dt : float
        Step length [s].
    method : str
        ``"cvodes"``, ``"rk"`` or ``"scipy"``.
    grade : Profile
        Grade angle [rad] over position [m].
    wind : Profile
        Headwind [m/s] over time [s].
    rk_substeps : int
        RK4 steps per ``dt`` for ``"rk"``.
    tolerance : float
        Relative and absolute tolerance for ``"cvodes"`` and ``"scipy"``.
    """

    def __init__(
        self,
        model: VehicleModel,
        dt: float,
        method: str = "rk",
        grade: Profile | None = None,
        wind: Profile | None = None,
        rk_substeps: int = 4,
        tolerance: float = 1e-10,
    ):
        if method not in METHODS:
            raise ValueError(f"Plant: method = {method!r}: must be one of {list(METHODS)}")
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"Plant: dt = {dt!r}: must be a positive number of seconds")
        if not (isinstance(rk_substeps, int) and rk_substeps >= 1):
            raise ValueError(f"Plant: rk_substeps = {rk_substeps!r}: must be an integer >= 1")
        self.model, self.dt, self.method, self.tolerance = model, dt, method, tolerance
        self.grade = grade or Profile.constant(0.0)
        self.wind = wind or Profile.constant(0.0)
        x = ca.SX.sym("x", 3)
        p = ca.SX.sym("p", 6)  # throttle, brake, payload, gear ratio, shift factor, step start time
        tau = ca.SX.sym("tau")
        d = ca.vertcat(self.grade.symbolic(x[0]), self.wind.symbolic(p[5] + tau), p[2])
        rhs = model.ode(x, p[0:2], d, p[3], p[4])
        self.rhs = ca.Function("rhs", [tau, x, p], [rhs], ["t", "x", "p"], ["xdot"])
        dae = {"x": x, "p": p, "t": tau, "ode": rhs}
        if method == "cvodes":
            opts = {"abstol": tolerance, "reltol": tolerance, "max_num_steps": 100000}
            self.integrator = ca.integrator("plant", "cvodes", dae, 0.0, dt, opts)
        elif method == "rk":
            opts = {"number_of_finite_elements": rk_substeps, "simplify": True}
            self.integrator = ca.integrator("plant", "rk", dae, 0.0, dt, opts)
        else:
            self.integrator = None

    def step(self, x, throttle, brake, payload, ratio, shift_factor, t_start) -> np.ndarray:
        """State after one step of ``dt`` from ``x`` with the inputs held."""
        p = [throttle, brake, payload, ratio, shift_factor, t_start]
        if self.integrator is not None:
            return np.array(self.integrator(x0=x, p=p)["xf"]).ravel()
        rhs = self.rhs

        def fun(t, y):
            return np.array(rhs(t, y, p)).ravel()

        sol = solve_ivp(
            fun, (0.0, self.dt), np.asarray(x, dtype=float), method="DOP853", rtol=self.tolerance, atol=self.tolerance
        )
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed: {sol.message}")
        return sol.y[:, -1]


def simulate(
    model: VehicleModel,
    duration: float,
    throttle=1.0,
    brake=0.0,
    *,
    speed0: float = 0.0,
    load0: float | None = None,
    gear0: int | None = None,
    fixed_gear: int | None = None,
    grade: Profile | None = None,
    wind: Profile | None = None,
    payload: float = 0.0,
    dt: float = 0.01,
    method: str = "rk",
    rk_substeps: int = 4,
    tolerance: float = 1e-10,
    stop_speed: float | None = None,
) -> SimulationResult:
    """Simulate the vehicle open loop.

    Parameters
    ----------
    model : VehicleModel
    duration : float
        Simulated time [s].
    throttle, brake : float or callable
        Constant in [0, 1], or a function of time [s] returning one.
    speed0 : float
        Initial speed [m/s].
    load0 : float, optional
        Initial engine load; default the initial throttle (a settled engine).
    gear0 : int, optional
        Initial gear; default the schedule's gear at ``speed0`` and the initial throttle.
    fixed_gear : int, optional
        Drive in this gear throughout (fixed-gear mode).
    grade, wind : Profile, optional
        Grade angle [rad] over position [m]; headwind [m/s] over time [s]. Default 0.
    payload : float
        Extra mass [kg].
    dt : float
        Step length [s]; inputs and gears change only between steps.
    method : str
        ``"cvodes"``, ``"rk"`` or ``"scipy"`` (see module docstring).
    rk_substeps, tolerance
        Accuracy settings of the ``"rk"`` and of the adaptive methods.
    stop_speed : float, optional
        Stop early once the speed reaches this value [m/s].

    Returns
    -------
    SimulationResult
    """
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"simulate: duration = {duration!r}: must be a positive number of seconds")
    throttle_fn, brake_fn = _as_function(throttle, "throttle"), _as_function(brake, "brake")
    plant = Plant(model, dt, method, grade, wind, rk_substeps, tolerance)
    p = model.params
    u0 = float(throttle_fn(0.0))
    if fixed_gear is not None:
        gearbox = Gearbox(p, fixed_gear, fixed=True)
    else:
        gearbox = Gearbox(
            p, gear0 if gear0 is not None else schedule_gear(p, speed0, u0), full_load=model.full_load_torque
        )
    n = int(math.ceil(duration / dt - 1e-9))
    xs = np.zeros((n + 1, 3))
    us = np.zeros((n + 1, 2))
    gears = np.zeros(n + 1, dtype=int)
    ratios = np.zeros(n + 1)
    factors = np.ones(n + 1)
    x = np.array([0.0, speed0, u0 if load0 is None else load0])
    status, message, last = "finished", f"simulated {duration} s", n
    for k in range(n + 1):
        t = k * dt
        u = (float(throttle_fn(t)), float(brake_fn(t)))
        if not (0.0 <= u[0] <= 1.0 and 0.0 <= u[1] <= 1.0):
            raise ValueError(
                f"simulate: at t = {t:.3f} s throttle = {u[0]!r}, brake = {u[1]!r}: both must lie in [0, 1]"
            )
        gearbox.update(x[1], u[0], dt if k else 0.0)
        xs[k], us[k], gears[k], ratios[k], factors[k] = x, u, gearbox.gear, gearbox.ratio, gearbox.shift_factor
        if stop_speed is not None and x[1] >= stop_speed:
            status, message, last = "stopped", f"reached {stop_speed} m/s", k
            break
        if k == n:
            break
        try:
            x = plant.step(x, u[0], u[1], payload, gearbox.ratio, gearbox.shift_factor, t)
        except RuntimeError as exc:
            status, message, last = "failed", f"integration failed at t = {t:.3f} s: {exc}", k
            break
        if not np.all(np.isfinite(x)):
            status, message, last = "failed", f"non-finite state at t = {t + dt:.3f} s", k
            break
        x[1] = max(x[1], 0.0)
        x[2] = min(max(x[2], 0.0), 1.0)
    sl = slice(0, last + 1)
    xs, us, gears, ratios, factors = xs[sl], us[sl], gears[sl], ratios[sl], factors[sl]
    t = np.arange(last + 1) * dt
    grades = plant.grade(xs[:, 0])
    winds = plant.wind(t)
    d = np.vstack([grades, winds, np.full_like(t, payload)])
    evaluated = model.outputs.map(len(t))(xs.T, us.T, d, ratios[None, :], factors[None, :], gears[None, :])
    outputs = {name: np.array(val).ravel() for name, val in zip(OUTPUT_NAMES, evaluated)}
    return SimulationResult(
        t=t,
        s=xs[:, 0],
        v=xs[:, 1],
        load=xs[:, 2],
        throttle=us[:, 0],
        brake=us[:, 1],
        gear=gears,
        outputs=outputs,
        success=status != "failed",
        status=status,
        message=message,
        method=method,
    )
