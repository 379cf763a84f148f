"""Open-loop simulation of the plant with CasADi integrators and discrete gears.

The plant is integrated on a grid of steps (``dt``): inputs are held over a step
(zero-order hold, sampled at its start), the grade is a function of position and the
headwind a function of time *inside* the integrated right-hand side, the discrete gearbox
shifts between steps, and after every step the speed is clamped to ``>= 0`` and the load
to ``[0, 1]``. Three integrators share that grid:

* ``"cvodes"``: SUNDIALS CVODES through CasADi, the accurate reference (tight tolerances);
* ``"rk"``: CasADi's fixed-step explicit Runge-Kutta (RK4), ``rk_substeps`` per step;
* ``"scipy"``: ``scipy.integrate.solve_ivp`` on the same CasADi right-hand side, used as an
  independent reference in tests and benchmarks.

``compiled=True`` evaluates the ``"rk"`` steps and the model outputs as C built by the system
compiler (:mod:`speedmpc.models.compiled`) instead of in CasADi's virtual machine, several times
faster, after a one-time compile per vehicle and road that is cached on disk. The states are
the same numbers; the outputs come from the compiled steps (each step also evaluates them at
the state it starts from, with the road profiles inside) and equal the virtual machine's to
rounding (1e-15 relative).

:func:`simulate` integrates the steps in chunks (:meth:`Plant.steps`): one integrator call
covers many steps with the gear held. For ``rk`` that is a CasADi ``mapaccum`` of the
clamped one-step integrator; the adaptive methods restart where the inputs change, with one
call per run of steps with unchanged inputs (``cvodes``: an integrator with the step grid
as output grid; ``scipy``: ``solve_ivp`` with ``t_eval`` on the step grid). The gearbox is
then replayed over the chunk's states step by step; at the first step where it changes gear
or shift factor (or the stop condition is met, or a state is not finite) the states after
it are dropped and the next chunk starts there, long enough to reach the first step at which
the gearbox may change again (:meth:`speedmpc.models.gears.Gearbox.quiet_steps`). The result is that
of one integrator call per step: the same gears, and for ``rk`` the same states to rounding;
``cvodes`` and ``scipy`` do not restart at every step, so they agree with a per-step run to
their tolerance.
"""

from __future__ import annotations

import functools
import math
import threading
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from speedmpc.models.compiled import NumpyCall, compile_functions
from speedmpc.models.dynamics import OUTPUT_NAMES, VehicleModel
from speedmpc.models.gears import Gearbox, schedule_gear

METHODS = ("cvodes", "rk", "scipy")
FIRST_CHUNK = 16
"""Fewest steps integrated in one call after a gear change (the chunk length doubles from there)."""
LONGEST_CHUNK = 1024
"""Most steps integrated in one call."""
OUTPUT_BLOCK = 256
"""Samples per call of the compiled outputs."""
_COMPILED: dict[tuple, tuple[weakref.ref, dict[int, ca.Function], ca.Function]] = {}
"""Compiled many-step functions and outputs of this process, by model, dt, RK steps, grade and wind."""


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
        Every model output of :data:`speedmpc.models.dynamics.OUTPUT_NAMES` at the samples.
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


class StepInputs:
    """Throttle and brake of the steps ``0..n``, each evaluated once, in order, and checked.

    Constant inputs are checked once (by :func:`_as_function`) and filled in bulk.
    """

    def __init__(self, throttle, brake, dt: float, n: int):
        self.throttle_fn, self.brake_fn = _as_function(throttle, "throttle"), _as_function(brake, "brake")
        self.dt = dt
        self.constant = None if callable(throttle) or callable(brake) else (float(throttle), float(brake))
        self.values = np.empty((n + 1, 2))
        """Throttle and brake of each step; the first :attr:`count` rows are evaluated."""
        self.count = 0
        self.error: str | None = None

    def throttle(self, k: int) -> float:
        """Throttle of step ``k``; ``ValueError`` if an input of a step up to ``k`` is outside [0, 1]."""
        if self.count <= k:
            self._evaluate_until(k)
        return float(self.values[k, 0])

    def valid_steps(self, k: int, m: int) -> int:
        """How many of the ``m`` steps from ``k`` have valid inputs (the error waits for :meth:`throttle`)."""
        try:
            self.throttle(k + m - 1)
        except ValueError:
            return self.count - k
        return m

    def controls(self, k: int, m: int) -> np.ndarray:
        """``(m, 2)`` throttle and brake of the (evaluated) steps ``k`` to ``k + m - 1`` (a view)."""
        return self.values[k : min(k + m, self.count)]

    def throttle_values(self, k: int, m: int) -> np.ndarray:
        """``(m,)`` throttle of the (evaluated) steps ``k`` to ``k + m - 1`` (a view)."""
        return self.values[k : min(k + m, self.count), 0]

    def _evaluate_until(self, k: int) -> None:
        """Evaluate the steps up to ``k``, in order (constants in bulk); ``ValueError`` at the first invalid one."""
        if self.error is not None:
            raise ValueError(self.error)
        if self.constant is not None:
            self.values[self.count : k + 1] = self.constant
            self.count = k + 1
            return
        throttle_fn, brake_fn, dt = self.throttle_fn, self.brake_fn, self.dt
        rows = []
        try:
            for i in range(self.count, k + 1):
                t = i * dt
                u = (float(throttle_fn(t)), float(brake_fn(t)))
                if not (0.0 <= u[0] <= 1.0 and 0.0 <= u[1] <= 1.0):
                    self.error = (f"simulate: at t = {t:.3f} s throttle = {u[0]!r}, brake = {u[1]!r}: "
                                  "both must lie in [0, 1]")
                    raise ValueError(self.error)
                rows.append(u)
        finally:  # the valid steps are kept, also when an input fails
            if rows:
                self.values[self.count : self.count + len(rows)] = rows
                self.count += len(rows)


def _power_of_two_at_most(m: int) -> int:
    return 1 << (m.bit_length() - 1)


def _power_of_two_at_least(m: int) -> int:
    return 1 << (m - 1).bit_length()


@dataclass(frozen=True)
class Advance:
    """Where :meth:`Plant.advance` stopped.

    Attributes
    ----------
    x : numpy.ndarray
        State after the last step taken.
    steps : int
        Index of the step it stopped at (``n`` when finished).
    status : str
        ``"finished"`` (all steps), ``"stopped"`` (the stop speed was reached) or ``"failed"``.
    message : str
        Why it stopped early (``""`` when finished).
    """

    x: np.ndarray
    steps: int
    status: str
    message: str = ""


class Plant:
    """Integrator of a vehicle on a road over steps of ``dt``, for a chosen method.

    :meth:`step` integrates one step; :meth:`steps` integrates many consecutive steps with
    the gear held, in one call of the integrator.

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
    compiled : bool
        For ``"rk"``: evaluate the steps and the model outputs as C compiled by the system
        compiler (:mod:`speedmpc.models.compiled`, cached on disk) instead of CasADi's virtual machine.
        The states are the same numbers, the outputs the same to rounding; the first use of a
        vehicle and road on a machine compiles (a few seconds).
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
        compiled: bool = False,
    ):
        if method not in METHODS:
            raise ValueError(f"Plant: method = {method!r}: must be one of {list(METHODS)}")
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"Plant: dt = {dt!r}: must be a positive number of seconds")
        if not (isinstance(rk_substeps, int) and rk_substeps >= 1):
            raise ValueError(f"Plant: rk_substeps = {rk_substeps!r}: must be an integer >= 1")
        if compiled and method != "rk":
            raise ValueError(f"Plant: compiled = True needs method = 'rk', got method = {method!r}")
        self.model, self.dt, self.method, self.tolerance = model, dt, method, tolerance
        self.grade = grade or Profile.constant(0.0)
        self.wind = wind or Profile.constant(0.0)
        self._cvodes_options = {"abstol": tolerance, "reltol": tolerance, "max_num_steps": 100000}
        self._chunks: dict[int, ca.Function] = {}
        """Many-step functions by number of steps, built when first needed."""
        self._rk_substeps = rk_substeps
        self.compiled = compiled
        if compiled:
            self._compile(rk_substeps)

    @functools.cached_property
    def _dae(self) -> dict:
        """The plant's ODE with the road inside: ``x``, ``p`` (throttle, brake, payload, gear
        ratio, shift factor, step start time), ``t`` (time in the step) and ``ode``."""
        x, p, tau = ca.SX.sym("x", 3), ca.SX.sym("p", 6), ca.SX.sym("tau")
        d = ca.vertcat(self.grade.symbolic(x[0]), self.wind.symbolic(p[5] + tau), p[2])
        return {"x": x, "p": p, "t": tau, "ode": self.model.ode(x, p[0:2], d, p[3], p[4])}

    @functools.cached_property
    def rhs(self) -> ca.Function:
        """``(t, x, p) -> xdot``: the right-hand side of :attr:`_dae`."""
        dae = self._dae
        return ca.Function("rhs", [dae["t"], dae["x"], dae["p"]], [dae["ode"]], ["t", "x", "p"], ["xdot"])

    @functools.cached_property
    def integrator(self) -> ca.Function | None:
        """The one-step integrator (``"cvodes"`` or ``"rk"``; None for ``"scipy"``), built on first use.

        A compiled plant whose functions this process compiled before needs it only for :meth:`step`.
        """
        if self.method == "cvodes":
            return ca.integrator("plant", "cvodes", self._dae, 0.0, self.dt, self._cvodes_options)
        if self.method == "rk":
            opts = {"number_of_finite_elements": self._rk_substeps, "simplify": True}
            return ca.integrator("plant", "rk", self._dae, 0.0, self.dt, opts)
        return None

    def step(self, x, throttle, brake, payload, ratio, shift_factor, t_start) -> np.ndarray:
        """State after one step of ``dt`` from ``x`` with the inputs held."""
        p = [throttle, brake, payload, ratio, shift_factor, t_start]
        if self.integrator is not None:
            return np.array(self.integrator(x0=x, p=p)["xf"]).ravel()
        return self._solve_ivp(x, p, self.dt)[-1]

    def steps(self, x, controls, payload, ratio, shift_factor, times) -> np.ndarray:
        """States after each of consecutive steps from ``x``, the gear held, clamped after every step.

        Every step holds its own throttle and brake (zero-order hold); after every step the
        speed is clamped to ``>= 0`` and the load to ``[0, 1]``, as :func:`simulate` does.

        Parameters
        ----------
        x : array_like
            State ``[s, v, load]`` at ``times[0]``.
        controls : numpy.ndarray
            ``(m, 2)``: throttle and brake of each step.
        payload, ratio, shift_factor : float
            Extra mass [kg], gearbox ratio and transmitted torque share, held over all steps.
        times : numpy.ndarray
            ``(m,)``: start time [s] of each step, ``dt`` apart.

        Returns
        -------
        numpy.ndarray
            ``(m', 3)`` states at the ends of the first ``m' <= m`` steps. ``"rk"`` (one
            ``mapaccum`` call) returns all of them. ``"cvodes"`` and ``"scipy"`` take one call
            per run of steps with unchanged inputs (``cvodes`` also splits runs into powers of
            two), integrating across the steps of a run, and stop after the first step at
            which a clamp acts. A step whose state is not finite ends the array, with a
            non-finite last row.

        Raises
        ------
        RuntimeError
            If the integrator fails somewhere in the steps.
        """
        controls = np.asarray(controls, dtype=float)
        if self.method == "rk":
            return self._rk_steps(x, controls, payload, ratio, shift_factor, times)[0]
        m = len(controls)
        states, i = np.zeros((m, 3)), 0
        while i < m:  # one call per run of steps with unchanged inputs: the solvers restart at input changes
            j = i + 1
            while j < m and controls[j, 0] == controls[i, 0] and controls[j, 1] == controls[i, 1]:
                j += 1
            p = [controls[i, 0], controls[i, 1], payload, ratio, shift_factor, times[i]]
            x0 = x if i == 0 else states[i - 1]
            if self.method == "cvodes":
                j = i + _power_of_two_at_most(j - i)  # a few grid sizes, so few integrators to build
                run = np.array(self._cvodes_grid(j - i)(x0=x0, p=p)["xf"]).T
            else:
                grid = np.arange(1, j - i + 1) * self.dt
                run = self._solve_ivp(x0, p, grid[-1], grid)
            kept = _clamp_until_first_change(run)
            states[i : i + len(kept)] = kept
            i += len(kept)
            if len(kept) < len(run) or not np.all(np.isfinite(kept[-1])):
                break
        return states[:i]

    def steps_with_outputs(
        self, x, controls, payload, ratio, shift_factor, times, gear
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`steps`, and every model output at the start of each returned step (compiled ``"rk"`` only).

        The compiled steps evaluate the outputs with the state they start from, so that they
        come at almost no extra cost.

        Parameters
        ----------
        x, controls, payload, ratio, shift_factor, times
            As for :meth:`steps`.
        gear : int
            The engaged gear (the ``gear`` output).

        Returns
        -------
        states : numpy.ndarray
            As :meth:`steps` returns them, ``(m', 3)``.
        outputs : numpy.ndarray
            ``(len(OUTPUT_NAMES), m')``: the outputs at the start of each of those steps, in
            the order of :data:`speedmpc.models.dynamics.OUTPUT_NAMES`.
        """
        if not self.compiled:
            raise ValueError("Plant.steps_with_outputs: needs a compiled plant (method 'rk', compiled=True)")
        states, outputs = self._rk_steps(x, np.asarray(controls, dtype=float), payload, ratio, shift_factor, times)
        return states, np.vstack([np.full(len(states), float(gear)), outputs[:, : len(states)]])

    def advance(
        self,
        x,
        gearbox: Gearbox,
        inputs: StepInputs,
        n: int,
        payload: float,
        t0: float = 0.0,
        *,
        start: int = 0,
        first_chunk: int = FIRST_CHUNK,
        power_of_two_chunks: bool = True,
        replay_last: bool = True,
        stop_speed: float | None = None,
        record: Callable | None = None,
    ) -> Advance:
        """Integrate the steps ``start .. n - 1`` of ``inputs`` from ``x``, the gearbox shifting between steps.

        Chunks of steps are integrated with the gear held (:meth:`steps`), the gearbox is
        replayed over their states (:meth:`speedmpc.models.gears.Gearbox.replay`), and at the
        first step where it changes gear or shift factor (or the stop speed is reached, or a
        state is not finite) the states after it are dropped and the next chunk starts there.

        Parameters
        ----------
        x : numpy.ndarray
            State ``[s, v, load]`` at the start.
        gearbox : Gearbox
            Updated in place.
        inputs : StepInputs
            Throttle and brake of each step (and of step ``n``, for the gearbox update after the last).
        n : int
            Index of the step to stop before.
        payload : float
            Extra mass [kg].
        t0 : float
            Time [s] of step 0 (step ``k`` starts at ``t0 + k dt``).
        start : int
            Index of the first step, at which ``x`` is.
        first_chunk : int
            Steps of the first integrator call; the chunks double from there while the gear is
            held, and after a change start again long enough to reach the first step at which the
            gearbox may change next (at least :data:`FIRST_CHUNK`).
        power_of_two_chunks : bool
            Round the chunks of the virtual machine (not compiled) down to powers of two, so that
            few many-step functions are built; a caller whose chunks have few lengths anyway (a
            closed loop's sample) may integrate any length in one call.
        replay_last : bool
            Update the gearbox after the last step too (``False``: the caller updates it later,
            with the input of the step that follows, as a closed loop does at its next sample).
        stop_speed : float, optional
            Stop after the first step whose speed reaches it.
        record : callable, optional
            ``record(k, j, states, outputs, gear, ratio, factor)`` for the steps ``k .. j - 1``
            taken with one held gear: ``states[: j - k]`` are the states after them, ``outputs``
            (compiled plants, else ``None``) the model outputs at their starts; the gearbox
            is already updated after step ``j - 1``.

        Returns
        -------
        Advance
        """
        dt, k, chunk = self.dt, start, first_chunk
        status, message = "finished", ""
        while status == "finished" and k < n:
            m = inputs.valid_steps(k, min(chunk, n - k))
            if power_of_two_chunks and not self.compiled:
                m = _power_of_two_at_most(m)
            gear, ratio, factor = gearbox.gear, gearbox.ratio, gearbox.shift_factor
            chunk_outputs = None
            try:
                times = t0 + np.arange(k, k + m) * dt
                if self.compiled:
                    states, chunk_outputs = self.steps_with_outputs(
                        x, inputs.controls(k, m), payload, ratio, factor, times, gear
                    )
                else:
                    states = self.steps(x, inputs.controls(k, m), payload, ratio, factor, times)
            except RuntimeError as exc:
                if m > 1:
                    chunk = m // 2  # find the failing step by bisection
                    continue
                status, message = "failed", f"integration failed at t = {t0 + k * dt:.3f} s: {exc}"
                break
            finite = len(states) if np.all(np.isfinite(states[-1])) else len(states) - 1
            speeds, stop_at = states[:finite, 1], None  # the gearbox is updated with the speed after each step
            if stop_speed is not None and np.any(speeds >= stop_speed):
                stop_at = int(np.argmax(speeds >= stop_speed)) + 1
                speeds = speeds[:stop_at]
            held_last = not replay_last and len(speeds) > 0 and k + len(speeds) == n
            replayed = speeds[:-1] if held_last else speeds
            valid = inputs.valid_steps(k + 1, len(replayed))
            used, changed = gearbox.replay(replayed[:valid], inputs.throttle_values(k + 1, valid), dt)
            if held_last and not changed and used == len(replayed):
                used = len(speeds)  # the last step, whose gearbox update the caller makes later
            j = k + used
            if used == stop_at:
                status, message, changed = "stopped", f"reached {stop_speed} m/s", False
            elif not changed and used < len(speeds):
                inputs.throttle(j + 1)  # raises the input's error
            elif not changed and finite < len(states):
                status, message = "failed", f"non-finite state at t = {t0 + j * dt + dt:.3f} s"
            if j > k:
                if record is not None:
                    record(k, j, states, chunk_outputs, gear, ratio, factor)
                x = states[j - k - 1]
            if changed:
                # up to the first step the gearbox may change at, as a power of two (one compiled call)
                chunk = min(_power_of_two_at_least(max(FIRST_CHUNK, gearbox.quiet_steps(dt) + 1)), LONGEST_CHUNK)
            elif j - k == m:
                chunk = min(2 * chunk, LONGEST_CHUNK)
            k = j
        return Advance(np.asarray(x), k, status, message)

    def _rk_steps(self, x, controls, payload, ratio, shift_factor, times):
        """States as :meth:`steps` returns them, and the outputs but the gear at the steps' starts (compiled only)."""
        m = len(controls)
        held = np.array([payload, ratio, shift_factor])[:, None] * np.ones(m)
        p = np.vstack([controls.T, held, times])
        outputs = None
        if self.compiled:  # compiled for powers of two: m in binary, the largest part first
            parts, x0 = [], x
            for start, size in _binary_parts(m):
                parts.append(self._chunks[size](x0, p[:, start : start + size]))
                x0 = parts[-1][0][:, -1]
            states = np.hstack([states for states, _, _ in parts]).T
            unclamped = np.concatenate([unclamped.ravel() for _, unclamped, _ in parts])
            outputs = np.hstack([outputs for _, _, outputs in parts])
        else:
            states, unclamped = self._rk_chunk(m)(x, p)
            states, unclamped = np.array(states).T, np.array(unclamped).ravel()
        bad = np.nonzero(~np.isfinite(unclamped))[0]
        if len(bad):
            states = states[: bad[0] + 1]
            states[-1] = np.nan
        return states, outputs

    def evaluate_outputs(self, xs, us, d, ratios, factors, gears) -> dict[str, np.ndarray]:
        """Every model output at samples (columns) of states, inputs, disturbances and gears."""
        n = xs.shape[1]
        columns = [xs, us, d, ratios, factors, gears]
        if not self.compiled:
            evaluated = self.model.outputs.map(n)(*columns)
            return {name: np.array(val).ravel() for name, val in zip(OUTPUT_NAMES, evaluated)}
        padding = -n % OUTPUT_BLOCK  # the last block repeats the last sample
        columns = [np.pad(np.asarray(c, dtype=float), ((0, 0), (0, padding)), mode="edge") for c in columns]
        rows = np.empty((len(OUTPUT_NAMES), n + padding))
        for start in range(0, n, OUTPUT_BLOCK):
            block = slice(start, start + OUTPUT_BLOCK)
            rows[:, block] = np.vstack(_thread_call(self._outputs)(*(c[:, block] for c in columns)))
        return dict(zip(OUTPUT_NAMES, rows[:, :n]))

    def _compile(self, rk_substeps: int) -> None:
        """Replace the many-step functions and the outputs by compiled ones (all chunk sizes a power of two)."""
        key = (id(self.model), self.dt, rk_substeps, self.grade, self.wind)
        model, chunks, outputs = _COMPILED.get(key, (lambda: None, None, None))
        if model() is not self.model:  # (a model that was freed may have left its id to this one)
            sizes = [1 << i for i in range(LONGEST_CHUNK.bit_length())]
            step = self._rk_step_and_outputs()
            steps = [step.mapaccum(f"plant_steps_{m}", m) for m in sizes]  # a mapaccum of 1 keeps its name
            outputs = self.model.outputs.map(f"outputs_{OUTPUT_BLOCK}", "serial", OUTPUT_BLOCK, [], [])
            compiled = compile_functions(steps + [outputs], "plant")
            chunks, outputs = {m: compiled[f.name()] for m, f in zip(sizes, steps)}, compiled[outputs.name()]
            _COMPILED[key] = (weakref.ref(self.model), chunks, outputs)
        self._chunks = _ThreadCalls(chunks)
        self._outputs = outputs

    @functools.cached_property
    def _rk_step(self) -> ca.Function:
        """``(x, p) -> (clamped state after one step, sum of the unclamped state)``, built on first use."""
        x, p = ca.MX.sym("x", 3), ca.MX.sym("p", 6)
        xf = self.integrator(x0=x, p=p)["xf"]
        v, load = xf[1], xf[2]
        clamped = ca.vertcat(xf[0], ca.if_else(v < 0, 0, v), ca.if_else(load < 0, 0, ca.if_else(load > 1, 1, load)))
        # the sum is non-finite exactly when an entry of the unclamped state is (if_else keeps NaN, not inf)
        return ca.Function("plant_step", [x, p], [clamped, ca.sum1(xf)]).expand()

    def _rk_step_and_outputs(self) -> ca.Function:
        """``(x, p) -> (clamped state after one step, sum of the unclamped state, outputs at x but the gear)``."""
        x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 6)
        clamped, total = self._rk_step(x, p)  # an expanded (SX) function
        d = ca.vertcat(self.grade.symbolic(x[0]), self.wind.symbolic(p[5]), p[2])
        outputs = self.model.outputs(x, p[0:2], d, p[3], p[4], 0.0)[1:]  # the gear is the caller's
        # the outputs repeat the first RK stage's subexpressions: shared, they cost ~nothing
        return ca.Function("plant_step_outputs", [x, p], ca.cse([clamped, total, ca.vertcat(*outputs)]))

    def _rk_chunk(self, m: int) -> ca.Function:
        if m not in self._chunks:
            self._chunks[m] = self._rk_step.mapaccum(f"plant_steps_{m}", m)
        return self._chunks[m]

    def _cvodes_grid(self, m: int) -> ca.Function:
        if m not in self._chunks:
            x, tau, p = ca.SX.sym("x", 3), ca.SX.sym("t"), ca.SX.sym("p", 6)
            dae = {"x": x, "p": p, "t": tau, "ode": self.rhs(tau, x, p)}
            grid = [(i + 1) * self.dt for i in range(m)]
            self._chunks[m] = ca.integrator(f"plant_steps_{m}", "cvodes", dae, 0.0, grid, self._cvodes_options)
        return self._chunks[m]

    def _solve_ivp(self, x, p, t_end: float, t_eval=None):
        rhs, held = self.rhs, ca.DM(p)

        def fun(t, y):
            return rhs(t, y, held).full().ravel()

        sol = solve_ivp(
            fun, (0.0, t_end), np.asarray(x, dtype=float), method="DOP853", rtol=self.tolerance,
            atol=self.tolerance, t_eval=t_eval,
        )
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed: {sol.message}")
        return sol.y.T


_THREAD = threading.local()


def _thread_call(function: ca.Function) -> NumpyCall:
    """This thread's :class:`speedmpc.models.compiled.NumpyCall` of a compiled function, made on first use.

    Its buffers serve every plant of the thread (a call fills them and returns new arrays), so
    that a new plant does not set up buffers again; threads do not share them.
    """
    calls = _THREAD.__dict__.setdefault("calls", {})
    call = calls.get(id(function))
    if call is None:  # (the call holds the function, so its id is not reused while the call lives)
        call = calls[id(function)] = NumpyCall(function)
    return call


class _ThreadCalls:
    """The compiled many-step functions by chunk size, each called through :func:`_thread_call`."""

    def __init__(self, functions: dict[int, ca.Function]):
        self.functions = functions

    def __getitem__(self, size: int) -> NumpyCall:
        return _thread_call(self.functions[size])


def _binary_parts(m: int) -> list[tuple[int, int]]:
    """``(start, size)`` of consecutive parts of ``m`` steps, powers of two up to ``LONGEST_CHUNK``, largest first."""
    parts = [(start, LONGEST_CHUNK) for start in range(0, m - m % LONGEST_CHUNK, LONGEST_CHUNK)]
    start = m - m % LONGEST_CHUNK
    for bit in range(LONGEST_CHUNK.bit_length() - 2, -1, -1):
        if m & (1 << bit):
            parts.append((start, 1 << bit))
            start += 1 << bit
    return parts


def _clamp_until_first_change(states: np.ndarray) -> np.ndarray:
    """``states`` up to the first row a clamp changes (clamped) or that is not finite (as is)."""
    v, load = states[:, 1], states[:, 2]
    finite = np.isfinite(states).all(axis=1)
    hits = np.nonzero(~finite | (v < 0) | (load < 0) | (load > 1))[0]
    if not len(hits):
        return states
    states = states[: hits[0] + 1].copy()
    if finite[hits[0]]:
        states[-1, 1] = max(states[-1, 1], 0.0)
        states[-1, 2] = min(max(states[-1, 2], 0.0), 1.0)
    return states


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
    compiled: bool = False,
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
    compiled : bool
        For ``"rk"``: compiled steps and outputs (see :class:`Plant`).

    Returns
    -------
    SimulationResult
    """
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"simulate: duration = {duration!r}: must be a positive number of seconds")
    plant = Plant(model, dt, method, grade, wind, rk_substeps, tolerance, compiled)
    n = int(math.ceil(duration / dt - 1e-9))
    inputs = StepInputs(throttle, brake, dt, n)
    p = model.params
    u0 = inputs.throttle(0)
    if fixed_gear is not None:
        gearbox = Gearbox(p, fixed_gear, fixed=True)
    else:
        gearbox = Gearbox(
            p, gear0 if gear0 is not None else schedule_gear(p, speed0, u0), full_load=model.full_load_torque
        )
    xs = np.zeros((n + 1, 3))
    gears = np.zeros(n + 1, dtype=int)
    ratios = np.zeros(n + 1)
    factors = np.ones(n + 1)
    x = np.array([0.0, speed0, u0 if load0 is None else load0])
    gearbox.update(x[1], inputs.throttle(0), 0.0)
    xs[0], gears[0], ratios[0], factors[0] = x, gearbox.gear, gearbox.ratio, gearbox.shift_factor
    status, message, last = "finished", f"simulated {duration} s", n
    if stop_speed is not None and x[1] >= stop_speed:
        status, message, last = "stopped", f"reached {stop_speed} m/s", 0
    outputs = np.zeros((len(OUTPUT_NAMES), n + 1))
    have_outputs = np.zeros(n + 1, dtype=bool)  # compiled: the samples a used step gave the outputs of

    def record(k, j, states, chunk_outputs, gear, ratio, factor):
        if chunk_outputs is not None:  # the outputs at the samples the used steps start from
            outputs[:, k:j], have_outputs[k:j] = chunk_outputs[:, : j - k], True
        xs[k + 1 : j + 1] = states[: j - k]
        gears[k + 1 : j + 1], ratios[k + 1 : j + 1], factors[k + 1 : j + 1] = gear, ratio, factor
        gears[j], ratios[j], factors[j] = gearbox.gear, gearbox.ratio, gearbox.shift_factor

    if status == "finished":
        run = plant.advance(x, gearbox, inputs, n, payload, stop_speed=stop_speed, record=record)
        status, last = run.status, run.steps
        message = run.message or message
    sl = slice(0, last + 1)
    xs, us, gears, ratios, factors = xs[sl], inputs.controls(0, last + 1), gears[sl], ratios[sl], factors[sl]
    t = np.arange(last + 1) * dt
    outputs, missing = outputs[:, sl], np.nonzero(~have_outputs[sl])[0]  # all samples, unless compiled
    d = np.vstack([plant.grade(xs[missing, 0]), plant.wind(t[missing]), np.full(len(missing), payload)])
    evaluated = plant.evaluate_outputs(
        xs[missing].T, us[missing].T, d, ratios[None, missing], factors[None, missing], gears[None, missing]
    )
    outputs[:, missing] = np.vstack([evaluated[name] for name in OUTPUT_NAMES])
    return SimulationResult(
        t=t,
        s=xs[:, 0],
        v=xs[:, 1],
        load=xs[:, 2],
        throttle=us[:, 0],
        brake=us[:, 1],
        gear=gears,
        outputs=dict(zip(OUTPUT_NAMES, outputs)),
        success=status != "failed",
        status=status,
        message=message,
        method=method,
    )
