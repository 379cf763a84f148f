"""The fuel-optimal speed profile over a whole route by dynamic programming: the bound eco-driving is measured against.

The route is cut into stages of ``distance_step``; at the stage ends the speed takes values
on a grid of ``speed_step`` inside the speed band (and under the route's limits). Between two
grid speeds the vehicle accelerates uniformly over the stage; the required acceleration is
met, in each gear whose engine speed lies between idle and cut-off, by the engine load or, if
even a closed throttle is too much, by the brakes. Fuel rate, acceleration and brake force
come from the vehicle model's own CasADi ``outputs`` function at the stage's mean grade: at a
fixed speed the model is affine in the load and in the brake pedal (engine load = throttle,
the steady state of the torque lag), so two evaluations per gear give the load and the fuel
rate of any required acceleration. A stage's fuel ``∫ rate / v ds`` and braking energy are
integrated by Simpson's rule at its start, middle and end speeds, its time is exact
(``2 Δs / (v_i + v_j)``). The gear is a decision of each stage (free shifts, no
interruption), which makes the result a bound for a vehicle that follows its shift schedule.

The trip time is met by the Lagrange multiplier of time: for a weight ``λ`` [kg/s] the
recursion minimises ``fuel + λ · time``; bisection on ``λ`` finds the most economical profile
no slower than the target trip time (Hellström et al., Control Engineering Practice 17(2),
2009, use the same device).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from speedmpc.models.compiled import NumpyCall, compile_functions
from speedmpc.models.constants import GRAVITY
from speedmpc.models.dynamics import VehicleModel
from speedmpc.models.errors import SettingError
from speedmpc.scenarios.routes import Route

BRAKE_PROBE = 0.1
"""Brake pedal at which the model's brake force is sampled (inside its linear range) [-]."""
BISECTION_STEPS = 60
"""Bisection steps on the time weight (its bracket shrinks by 2^-60)."""
TIME_TOLERANCE = 1e-9
"""Relative excess over the trip-time target still counted as meeting it (rounding of the stage times)."""


@dataclass(frozen=True)
class OptimumSettings:
    """What the optimum is asked for.

    Attributes
    ----------
    set_speed : float
        Set speed [m/s]: the speed at the start and at the end of the route, and the centre of the band.
    band : tuple of float
        Speed band around the set speed as fractions, ``(-0.08, 0.05)``: -8 % / +5 %.
    trip_time : float or None
        Longest trip time [s]; ``None``: the route's length at the set speed.
    distance_step : float
        Stage length [m].
    speed_step : float
        Speed grid step [m/s].
    payload : float
        Payload [kg].
    headwind : float
        Constant headwind [m/s].
    """

    set_speed: float
    band: tuple[float, float] = (-0.08, 0.05)
    trip_time: float | None = None
    distance_step: float = 50.0
    speed_step: float = 0.1
    payload: float = 0.0
    headwind: float = 0.0

    def __post_init__(self):
        checks = (
            ("set_speed", self.set_speed > 0.0, "must be > 0 m/s"),
            ("band", -1.0 < self.band[0] <= 0.0 <= self.band[1], "must be (low, high) with -1 < low <= 0 <= high"),
            ("trip_time", self.trip_time is None or self.trip_time > 0.0, "must be > 0 s"),
            ("distance_step", self.distance_step > 0.0, "must be > 0 m"),
            ("speed_step", self.speed_step > 0.0, "must be > 0 m/s"),
            ("payload", self.payload >= 0.0, "must be >= 0 kg"),
        )
        for name, ok, allowed in checks:
            value = getattr(self, name)
            if not ok or not all(math.isfinite(v) for v in np.ravel(value if value is not None else 0.0)):
                raise SettingError("OptimumSettings", name, value, allowed)

    def halved(self) -> OptimumSettings:
        """The same problem on grids of half the steps (for the grid-convergence check)."""
        return OptimumSettings(
            self.set_speed,
            self.band,
            self.trip_time,
            0.5 * self.distance_step,
            0.5 * self.speed_step,
            self.payload,
            self.headwind,
        )


@dataclass(frozen=True)
class Optimum:
    """A fuel-optimal profile over a route.

    Attributes
    ----------
    position : numpy.ndarray
        Stage ends [m], length ``K + 1``.
    speed : numpy.ndarray
        Speed at the stage ends [m/s].
    gear : numpy.ndarray
        Gear number of each stage (1 = first), length ``K``.
    load : numpy.ndarray
        Engine load (= throttle) [-] at the start, middle and end of each stage, ``(K, 3)``.
    brake : numpy.ndarray
        Brake pedal [-] at the start, middle and end of each stage, ``(K, 3)``.
    fuel : numpy.ndarray
        Fuel burnt in each stage [kg].
    time : numpy.ndarray
        Time taken by each stage [s].
    braking_energy : numpy.ndarray
        Energy the service brakes take in each stage [J].
    time_weight : float
        The multiplier ``λ`` of trip time [kg/s] the profile minimises ``fuel + λ time`` for.
    trip_time_target : float
        The longest trip time asked for [s].
    settings : OptimumSettings
    fuel_density : float
        [kg/m³], for :attr:`fuel_l_per_100km`.
    """

    position: np.ndarray
    speed: np.ndarray
    gear: np.ndarray
    load: np.ndarray
    brake: np.ndarray
    fuel: np.ndarray
    time: np.ndarray
    braking_energy: np.ndarray
    time_weight: float
    trip_time_target: float
    settings: OptimumSettings
    fuel_density: float

    @property
    def trip_time(self) -> float:
        """Trip time [s]."""
        return float(self.time.sum())

    @property
    def fuel_kg(self) -> float:
        """Fuel burnt over the route [kg]."""
        return float(self.fuel.sum())

    @property
    def fuel_l_per_100km(self) -> float:
        """Fuel per distance [l/100 km]."""
        return self.fuel_kg / self.fuel_density * 1e3 / (self.position[-1] / 1e5)

    @property
    def braking_energy_kwh(self) -> float:
        """Energy the service brakes take over the route [kWh]."""
        return float(self.braking_energy.sum()) / 3.6e6

    @property
    def shifts(self) -> int:
        """Gear changes along the route."""
        return int(np.count_nonzero(np.diff(self.gear)))


@dataclass(frozen=True)
class _Stages:
    """Every transition of every stage ``(K, n, n)``: fuel [kg] (inf where infeasible), gear index, braking
    energy [J], and ``(K, n, n, 3)`` load and brake at the stage's start, middle and end; the time [s] of a
    transition ``(n, n)``, alike in every stage (equal stages)."""

    position: np.ndarray
    speeds: np.ndarray
    fuel: np.ndarray
    time: np.ndarray
    gear: np.ndarray
    load: np.ndarray
    brake: np.ndarray
    braking_energy: np.ndarray


def fuel_optimum(model: VehicleModel, route: Route, settings: OptimumSettings) -> Optimum:
    """The fuel-optimal profile over ``route`` no slower than the trip-time target.

    Parameters
    ----------
    model : VehicleModel
    route : Route
    settings : OptimumSettings

    Returns
    -------
    Optimum

    Raises
    ------
    SettingError
        If no profile inside the band and the limits drives the route (the band is too narrow for
        the vehicle's climbing power, say) or none reaches the trip-time target.
    """
    stages = _stage_costs(model, route, settings)
    target = settings.trip_time if settings.trip_time is not None else route.length / settings.set_speed
    start = end = _grid_index(stages.speeds, settings.set_speed)
    slowest = _solve(stages, 0.0, start, end)
    if slowest is None:
        raise SettingError(
            "fuel_optimum",
            "band",
            settings.band,
            f"no speed profile inside the band drives route '{route.name}' (the vehicle cannot hold the band's "
            "lowest speed on a climb, or a limit lies below the band); widen the band",
        )
    if _trip_time(stages, slowest) <= target * (1 + TIME_TOLERANCE):
        return _optimum(model, stages, slowest, 0.0, target, settings)
    low, high = 0.0, 1e-4
    fastest = _solve(stages, high, start, end)
    while _trip_time(stages, fastest) > target * (1 + TIME_TOLERANCE):
        if high > 1e6:
            raise SettingError(
                "fuel_optimum",
                "trip_time",
                target,
                f"no profile inside the band drives route '{route.name}' this fast "
                f"(fastest {_trip_time(stages, fastest):.1f} s)",
            )
        low, high = high, 4.0 * high
        fastest = _solve(stages, high, start, end)
    for _ in range(BISECTION_STEPS):
        middle = 0.5 * (low + high)
        path = _solve(stages, middle, start, end)
        if _trip_time(stages, path) <= target * (1 + TIME_TOLERANCE):
            high, fastest = middle, path
        else:
            low = middle
    return _optimum(model, stages, fastest, high, target, settings)


def _grid_index(speeds: np.ndarray, speed: float) -> int:
    return int(np.argmin(np.abs(speeds - speed)))


def _speed_grid(settings: OptimumSettings) -> np.ndarray:
    """Grid speeds inside the band, the set speed on the grid."""
    v, step = settings.set_speed, settings.speed_step
    below = int(math.floor(-settings.band[0] * v / step + 1e-9))
    above = int(math.floor(settings.band[1] * v / step + 1e-9))
    return v + step * np.arange(-below, above + 1)


def _stage_costs(model: VehicleModel, route: Route, settings: OptimumSettings) -> _Stages:
    p = model.params
    speeds = _speed_grid(settings)
    n = len(speeds)
    count = max(1, int(round(route.length / settings.distance_step)))
    position = np.linspace(0.0, route.length, count + 1)
    step = route.length / count
    grade = route.mean_grade(position[:-1], position[1:])
    # A speed at a stage end must respect the limit there and on both stages it joins.
    limit = route.limit_at(position)
    lowest = np.minimum(limit, np.minimum(np.append(limit[1:], np.inf), np.insert(limit[:-1], 0, np.inf)))
    allowed = speeds[None, :] <= lowest[:, None] + 1e-9

    # The three points of Simpson's rule over a stage's distance: its start, its middle (where a
    # uniform acceleration has reached sqrt((v_i^2 + v_j^2) / 2)) and its end.
    middle = np.sqrt(0.5 * (speeds[:, None] ** 2 + speeds[None, :] ** 2))
    sampled_speeds, inverse = np.unique(np.concatenate([speeds, middle.ravel()]), return_inverse=True)
    at_points = (
        np.broadcast_to(inverse[:n, None], (n, n)),
        inverse[n:].reshape(n, n),
        np.broadcast_to(inverse[None, :n], (n, n)),
    )
    point_speeds = (speeds[:, None], middle, speeds[None, :])
    ratios = np.asarray(p.driveline.overall_ratios)
    engine = np.outer(sampled_speeds, ratios) / p.tyres.radius
    usable = (engine >= p.engine.idle_speed) & (engine <= p.engine.cutoff_speed)
    if not usable.any():
        raise SettingError("fuel_optimum", "set_speed", settings.set_speed, "no gear holds the engine speed there")
    velocity, gear_index = np.nonzero(usable)

    evaluate = _affine_model(model, settings, sampled_speeds[velocity], ratios[gear_index], gear_index + 1)
    shape = (count, n, n)
    best = {"fuel": np.full(shape, np.inf), "gear": np.zeros(shape, dtype=np.int8), "braking_energy": np.zeros(shape)}
    for name in ("load", "brake"):
        best[name] = np.zeros((*shape, 3))
    need = (speeds[None, :] ** 2 - speeds[:, None] ** 2) / (2.0 * step)  # uniform over the stage
    time = 2.0 * step / (speeds[:, None] + speeds[None, :])
    weights = (step / 6.0, 4.0 * step / 6.0, step / 6.0)
    gravity_normal = (p.body.mass + settings.payload) * GRAVITY * np.cos(grade)
    # The pedal's force is linear up to the tyres' limit; the DP stays well inside it.
    reach = np.minimum(1.0, 0.9 * p.tyres.friction_coefficient * gravity_normal / p.brakes.max_force)
    for k in range(count):
        sampled = evaluate(grade[k])
        for g in np.unique(gear_index):
            rows = gear_index == g
            columns = []
            for value in sampled:
                column = np.full(len(sampled_speeds), np.nan)
                column[velocity[rows]] = value[rows]
                columns.append(column)
            fuel = np.zeros((n, n))
            braking_energy = np.zeros((n, n))
            loads, brakes = [], []
            for at, v, weight in zip(at_points, point_speeds, weights):
                a0, a1, ab, f0, f1, fb = (column[at] for column in columns)
                with np.errstate(invalid="ignore", divide="ignore"):
                    load = (need - a0) / (a1 - a0)
                    brake = BRAKE_PROBE * (a0 - need) / (a0 - ab)
                driving = (load >= 0.0) & (load <= 1.0)
                braking = (load < 0.0) & (brake <= reach[k])
                rate = np.where(driving, f0 + load * (f1 - f0), np.where(braking, f0, np.inf))
                fuel += weight * rate / v
                braking_energy += weight * np.where(braking, fb * brake / BRAKE_PROBE, 0.0)
                loads.append(np.where(driving, load, 0.0))
                brakes.append(np.where(braking, brake, 0.0))
            # The least fuel; between equal fuel (idling, braking) the gear whose engine brakes most.
            current = best["fuel"][k]
            with np.errstate(invalid="ignore"):
                tie = np.isfinite(fuel) & (np.abs(fuel - current) <= 1e-12 * np.abs(fuel))
            better = (fuel < current) & ~tie | tie & (braking_energy < best["braking_energy"][k])
            best["fuel"][k] = np.where(better, fuel, current)
            best["gear"][k] = np.where(better, g, best["gear"][k])
            best["braking_energy"][k] = np.where(better, braking_energy, best["braking_energy"][k])
            best["load"][k] = np.where(better[..., None], np.stack(loads, axis=-1), best["load"][k])
            best["brake"][k] = np.where(better[..., None], np.stack(brakes, axis=-1), best["brake"][k])
        best["fuel"][k][~allowed[k], :] = np.inf
        best["fuel"][k][:, ~allowed[k + 1]] = np.inf
    return _Stages(
        position, speeds, best["fuel"], time, best["gear"], best["load"], best["brake"], best["braking_energy"]
    )


def _affine_model(model: VehicleModel, settings: OptimumSettings, speed, ratio, gear):
    """``evaluate(grade)``: the model at the points ``(speed, ratio, gear)`` at closed and full load and at the
    brake probe, compiled to C once and mapped over the points.

    ``evaluate`` returns accelerations ``a0, a1, ab`` [m/s²], fuel rates ``f0, f1`` [kg/s] and
    the brake force at the probe ``fb`` [N] (at load 0), each an array over the points.
    """
    names = model.output_names
    v, r, g, grade = (ca.SX.sym(name) for name in ("speed", "ratio", "gear", "grade"))
    d = ca.vertcat(grade, settings.headwind, settings.payload)
    picked = []
    for load, brake, outputs in (
        (0.0, 0.0, ("acceleration", "fuel_rate")),
        (1.0, 0.0, ("acceleration", "fuel_rate")),
        (0.0, BRAKE_PROBE, ("acceleration", "brake_force")),
    ):
        values = model.outputs(ca.vertcat(0.0, v, load), ca.vertcat(load, brake), d, r, 1.0, g)
        picked += [values[names.index(name)] for name in outputs]
    a0, f0, a1, f1, ab, fb = picked
    samples = ca.Function("dp_stage_samples", [v, r, g, grade], [ca.vertcat(a0, a1, ab, f0, f1, fb)])
    compiled = compile_functions([samples], "dp_stage_samples")["dp_stage_samples"]
    mapped = NumpyCall(compiled.map(len(speed)))
    fixed = (
        np.asarray(speed, dtype=float)[None, :],
        np.asarray(ratio, dtype=float)[None, :],
        np.asarray(gear, dtype=float)[None, :],
    )

    def evaluate(stage_grade: float):
        (result,) = mapped(*fixed, np.full((1, len(speed)), stage_grade))
        return tuple(result)

    return evaluate


def _solve(stages: _Stages, weight: float, start: int, end: int) -> np.ndarray | None:
    """Grid-speed indices at the stage ends of the path minimising ``fuel + weight · time``; ``None`` if none."""
    count, n = stages.fuel.shape[0], stages.fuel.shape[1]
    cost_to_go = np.full(n, np.inf)
    cost_to_go[end] = 0.0
    policy = np.zeros((count, n), dtype=np.int32)
    for k in range(count - 1, -1, -1):
        total = stages.fuel[k] + weight * stages.time + cost_to_go[None, :]
        policy[k] = np.argmin(total, axis=1)
        cost_to_go = total[np.arange(n), policy[k]]
    if not np.isfinite(cost_to_go[start]):
        return None
    path = np.empty(count + 1, dtype=np.int32)
    path[0] = start
    for k in range(count):
        path[k + 1] = policy[k, path[k]]
    return path


def _trip_time(stages: _Stages, path: np.ndarray) -> float:
    return float(np.sum(stages.time[path[:-1], path[1:]]))


def _optimum(model, stages: _Stages, path, weight: float, target: float, settings: OptimumSettings) -> Optimum:
    k = np.arange(len(path) - 1)
    i, j = path[:-1], path[1:]
    return Optimum(
        position=stages.position,
        speed=stages.speeds[path],
        gear=stages.gear[k, i, j].astype(int) + 1,
        load=stages.load[k, i, j],
        brake=stages.brake[k, i, j],
        fuel=stages.fuel[k, i, j],
        time=stages.time[i, j],
        braking_energy=stages.braking_energy[k, i, j],
        time_weight=weight,
        trip_time_target=target,
        settings=settings,
        fuel_density=model.params.fuel.density,
    )
