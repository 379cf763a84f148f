"""Closed-loop simulation: a controller at sample time Ts with zero-order hold on the plant.

The plant is the open-loop plant of :mod:`models.simulate` (discrete gears, shift torque
reduction, torque build-up) integrated with ``plant_dt`` steps, finer than the controller's
sample time, so a controller's own (smooth) model is never the plant it controls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from models.dynamics import OUTPUT_NAMES, VehicleModel
from models.gears import Gearbox
from models.simulate import Plant, Profile
from models.trim import cruise_point
from mpc.controller import ComfortLimits, Command, Controller, Observation, Preview
from mpc.metrics import compute_metrics


@dataclass(frozen=True)
class DrivingCase:
    """What a closed-loop run drives through.

    Attributes
    ----------
    duration : float
        Simulated time [s].
    speed_ref : Profile
        Reference speed [m/s] over time [s], or over position [m] if ``ref_by_position``.
    grade : Profile
        Grade angle [rad] over position [m].
    wind : Profile
        Headwind [m/s] over time [s].
    payload : float
        Extra mass [kg].
    speed0 : float
        Initial speed [m/s]; the run starts in a settled cruise at it (or at rest).
    position0 : float
        Initial position [m] along the road (grade, zones and limits are by position).
    comfort : ComfortLimits
        Limits the metrics count violations of.
    speed_limit : Profile or None
        Legal speed limit [m/s] over position [m], previewed to controllers.
    ref_by_position : bool
        The reference is a function of position (speed zones), not of time.
    """

    duration: float
    speed_ref: Profile
    grade: Profile = field(default_factory=lambda: Profile.constant(0.0))
    wind: Profile = field(default_factory=lambda: Profile.constant(0.0))
    payload: float = 0.0
    speed0: float = 0.0
    comfort: ComfortLimits = field(default_factory=ComfortLimits.car)
    speed_limit: Profile | None = None
    ref_by_position: bool = False
    position0: float = 0.0

    def reference(self, t: float, s: float) -> float:
        """Reference speed [m/s] at time ``t`` and position ``s``."""
        return float(self.speed_ref(s if self.ref_by_position else t))

    def preview(self, t: float, s: float, v: float, sample_time: float, horizon: int) -> Preview:
        """Reference, grade and wind at ``t + k Ts``; grade at positions reached following the reference."""
        times = t + sample_time * np.arange(horizon + 1)
        if self.ref_by_position:
            # positions reached driving at the reference itself, starting at the measured speed
            positions, ref, speed = np.empty(horizon + 1), np.empty(horizon + 1), v
            positions[0], ref[0] = s, self.speed_ref(s)
            for j in range(1, horizon + 1):
                positions[j] = positions[j - 1] + speed * sample_time
                ref[j] = self.speed_ref(positions[j])
                speed = ref[j]
        else:
            ref = self.speed_ref(times)
            speeds = np.concatenate([[v], ref[1:]])
            positions = s + np.concatenate([[0.0], np.cumsum(0.5 * (speeds[:-1] + speeds[1:]) * sample_time)])
        limit = np.full(horizon + 1, np.inf) if self.speed_limit is None else np.asarray(self.speed_limit(positions))
        return Preview(
            np.asarray(ref, dtype=float), np.asarray(self.grade(positions)), np.asarray(self.wind(times)), limit
        )


SERIES = (
    "t",
    "s",
    "v",
    "v_ref",
    "a",
    "jerk",
    "throttle",
    "brake",
    "gear",
    "engine_speed",
    "engine_torque",
    "fuel_rate",
    "solve_time",
    "solver_status",
)
"""Time-series columns of a closed-loop result, in CSV order."""


@dataclass
class LoopState:
    """Where a closed-loop run stands at a sample, before the controller acts: to continue it.

    Attributes
    ----------
    k : int
        Index of the sample (time ``k Ts``).
    x : numpy.ndarray
        Plant state ``[s, v, load]``.
    gearbox : Gearbox
        The plant's gearbox, with its shift timers.
    previous : tuple of float
        ``(throttle, brake)`` applied over the last interval.
    """

    k: int
    x: np.ndarray
    gearbox: Gearbox
    previous: tuple[float, float]


@dataclass
class ClosedLoopResult:
    """Time series of one closed-loop run at the controller samples, its metrics and status.

    ``series`` holds :data:`SERIES` (``solver_status`` as strings) plus ``wheel_power``
    and ``fallback``; ``metrics`` holds :data:`mpc.metrics.METRIC_NAMES`. ``final`` is the
    state at the sample after the last one recorded, from which a later segment continues
    (only for a segment run with ``final_sample=False`` that did not fail, else ``None``).
    """

    controller: str
    series: dict[str, np.ndarray]
    metrics: dict[str, float]
    success: bool = True
    status: str = "finished"
    message: str = ""
    final: LoopState | None = None

    def __getattr__(self, name):
        series = self.__dict__.get("series", {})
        if name in series:
            return series[name]
        raise AttributeError(name)


def initial_state(model: VehicleModel, case: DrivingCase) -> tuple[np.ndarray, int]:
    """Settled cruise at the case's initial speed (or rest in the start gear)."""
    s0 = case.position0
    if case.speed0 > 0:
        op = cruise_point(
            model, case.speed0, grade=float(case.grade(s0)), headwind=float(case.wind(0.0)), payload=case.payload
        )
        return np.array([s0, case.speed0, op.load]), op.gear
    return np.array([s0, 0.0, 0.0]), model.params.launch.start_gear


def run_closed_loop(
    model: VehicleModel,
    controller: Controller,
    case: DrivingCase,
    plant_dt: float = 0.01,
    method: str = "rk",
    progress=None,
    start: LoopState | None = None,
    final_sample: bool = True,
) -> ClosedLoopResult:
    """Run ``controller`` on the plant through ``case``.

    Parameters
    ----------
    model : VehicleModel
    controller : Controller
    case : DrivingCase
    plant_dt : float
        Integration step of the plant [s]; the controller's sample time must be a multiple.
    method : str
        Plant integrator (``"rk"`` or ``"cvodes"``).
    progress : callable, optional
        Called as ``progress(done, total)`` every sample.
    start : LoopState, optional
        Continue from this state (the ``final`` of a previous segment) with the controller
        as it is, instead of resetting the controller and starting settled at ``case.speed0``.
    final_sample : bool
        Record the sample at ``case.duration`` (with a controller step). A segment followed
        by another leaves it out (the next segment starts with it); it needs ``case.duration``
        of at least one sample.

    Returns
    -------
    ClosedLoopResult
    """
    ts = controller.sample_time
    substeps = round(ts / plant_dt)
    if substeps < 1 or abs(substeps * plant_dt - ts) > 1e-9 * ts:
        raise ValueError(f"run_closed_loop: sample time {ts} s must be a whole multiple of plant_dt = {plant_dt} s")
    plant = Plant(model, plant_dt, method, case.grade, case.wind)
    if start is None:
        x, gear = initial_state(model, case)
        gearbox = Gearbox(model.params, gear, full_load=model.full_load_torque)
        controller.reset()
        k0, previous = 0, (float(x[2]), 0.0)
    else:
        x, gearbox, k0, previous = start.x.copy(), start.gearbox, start.k, start.previous
    n = int(math.floor(case.duration / ts + 1e-9))
    if n < 1 and not final_sample:
        raise ValueError(f"run_closed_loop: a segment of {case.duration} s is shorter than the sample time {ts} s")
    rows = {
        k: np.zeros(n + 1)
        for k in (
            "t",
            "s",
            "v",
            "load",
            "v_ref",
            "throttle",
            "brake",
            "gear",
            "ratio",
            "shift",
            "solve_time",
            "fallback",
            "grade",
            "wind",
        )
    }
    statuses = []
    status, message, last = "finished", f"simulated {case.duration} s", n if final_sample else n - 1
    for k in range(n + 1):
        t = (k0 + k) * ts
        if k == n and not final_sample:
            break
        preview = case.preview(t, x[0], x[1], ts, controller.horizon)
        command = controller.step(Observation(t, x.copy(), gearbox.gear, previous, preview, case.payload))
        _check_command(command, controller, t)
        for key, value in (
            ("t", t),
            ("s", x[0]),
            ("v", x[1]),
            ("load", x[2]),
            ("v_ref", preview.speed_ref[0]),
            ("throttle", command.throttle),
            ("brake", command.brake),
            ("gear", gearbox.gear),
            ("ratio", gearbox.ratio),
            ("shift", gearbox.shift_factor),
            ("solve_time", command.solve_time),
            ("fallback", bool(command.fallback)),
            ("grade", case.grade(x[0])),
            ("wind", case.wind(t)),
        ):
            rows[key][k] = value
        statuses.append(command.status)
        previous = (command.throttle, command.brake)
        if progress:
            progress(k + 1, n + 1)
        if k == n:
            break
        for j in range(substeps):
            tj = t + j * plant_dt
            gearbox.update(x[1], command.throttle, plant_dt)
            x = plant.step(x, command.throttle, command.brake, case.payload, gearbox.ratio, gearbox.shift_factor, tj)
            x[1] = max(x[1], 0.0)
            x[2] = min(max(x[2], 0.0), 1.0)
        if not np.all(np.isfinite(x)):
            status, message, last = "failed", f"non-finite plant state at t = {t + ts:.2f} s", k
            break
    final = LoopState(k0 + n, x, gearbox, previous) if status != "failed" and not final_sample else None
    rows = {key: val[: last + 1] for key, val in rows.items()}
    statuses = statuses[: last + 1]
    xs = np.vstack([rows["s"], rows["v"], rows["load"]])
    us = np.vstack([rows["throttle"], rows["brake"]])
    d = np.vstack([rows["grade"], rows["wind"], np.full(last + 1, case.payload)])
    out = model.outputs.map(last + 1)(xs, us, d, rows["ratio"][None, :], rows["shift"][None, :], rows["gear"][None, :])
    outputs = {name: np.array(val).ravel() for name, val in zip(OUTPUT_NAMES, out)}
    a = outputs["acceleration"]
    series = {
        "t": rows["t"],
        "s": rows["s"],
        "v": rows["v"],
        "v_ref": rows["v_ref"],
        "a": a,
        "jerk": np.concatenate([[0.0], np.diff(a) / ts]),
        "throttle": rows["throttle"],
        "brake": rows["brake"],
        "gear": rows["gear"].astype(int),
        "engine_speed": outputs["engine_speed"],
        "engine_torque": outputs["engine_torque"],
        "fuel_rate": outputs["fuel_rate"],
        "solve_time": rows["solve_time"],
        "solver_status": np.array(statuses, dtype=object),
        "wheel_power": outputs["wheel_power"],
        "fallback": rows["fallback"].astype(bool),
    }
    metrics = compute_metrics(
        series["t"],
        series["v"],
        series["v_ref"],
        a,
        series["throttle"],
        series["brake"],
        series["wheel_power"],
        series["fuel_rate"],
        series["solve_time"],
        series["fallback"],
        case.comfort.accel,
        case.comfort.decel,
        model.params.fuel.density,
    )
    return ClosedLoopResult(controller.name, series, metrics, status != "failed", status, message, final)


def _check_command(command: Command, controller: Controller, t: float) -> None:
    values = (command.throttle, command.brake)
    if not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in values):
        raise RuntimeError(
            f"{controller.name}: at t = {t:.2f} s returned throttle = {command.throttle!r}, brake = {command.brake!r}; "
            "a controller must return values in [0, 1] (its fallback should have caught a failed solve)"
        )
