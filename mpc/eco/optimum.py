"""The fuel-optimal speed profile over a whole route by dynamic programming: the bound eco-driving is measured against.

The route is cut into stages of ``distance_step``; at the stage ends the speed takes values
on a grid of ``speed_step`` inside the speed band (and under the route's limits). Between two
grid speeds the vehicle accelerates uniformly over the stage; the required acceleration is
met, in each gear whose engine speed lies between idle and cut-off, by the engine load or, if
even a closed throttle is too much, by the brakes. Fuel rate, acceleration and brake force
come from the vehicle model's own CasADi ``outputs`` function at the stage's mean grade: at a
fixed speed the model is affine in the load and in the brake pedal (engine load = throttle,
the steady state of the torque lag), so two evaluations per gear give the load and the fuel
rate of any required acceleration (a BSFC map's fuel rate is not affine in the load: it is
sampled at the loads :data:`MAP_LOADS` and interpolated linearly between them). A stage's
fuel ``∫ rate / v ds`` and braking energy are integrated by Simpson's rule at its start,
middle and end speeds, its time is exact (``2 Δs / (v_i + v_j)``). The gear is a decision of each stage (free shifts, no
interruption), among the gears the vehicle's shift schedule holds at that speed and throttle
(or, with ``gears="free"``, among all), which makes the result a bound for a vehicle that
follows its schedule.

The trip time is met by the Lagrange multiplier of time: for a weight ``λ`` [kg/s] the
recursion minimises ``fuel + λ · time``; bisection on ``λ`` finds the most economical profile
no slower than the target trip time (Hellström et al., Control Engineering Practice 17(2),
2009, use the same device).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from speedmpc.models.compiled import NumpyCall, compile_functions
from speedmpc.models.constants import GRAVITY
from speedmpc.models.dynamics import VehicleModel
from speedmpc.models.errors import SettingError
from speedmpc.models.gears import scheduled_shifts, shift_speeds
from speedmpc.scenarios.routes import Route

BRAKE_PROBE = 0.1
"""Brake pedal at which the model's brake force is sampled (inside its linear range) [-]."""
MAP_LOADS = np.concatenate([np.linspace(0.0, 0.2, 21), np.linspace(0.2, 1.0, 17)[1:]])
"""Engine loads at which a stage samples the fuel rate of a BSFC map: every 0.01 up to 0.2, where the
rate bends at the map's lowest torque, every 0.05 above."""
BISECTION_STEPS = 60
"""Bisection steps on the time weight (its bracket shrinks by 2^-60)."""
GEAR_CHOICES = ("schedule", "free")
"""How the optimum chooses the gear of a stage (:attr:`OptimumSettings.gears`)."""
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
    gears : str
        ``"schedule"``: in each stage a gear the vehicle's shift schedule holds there (its engine
        speed inside the hysteresis band at the stage's throttle); ``"free"``: any gear between
        idle and cut-off.
    """

    set_speed: float
    band: tuple[float, float] = (-0.08, 0.05)
    trip_time: float | None = None
    distance_step: float = 25.0
    speed_step: float = 0.05
    payload: float = 0.0
    headwind: float = 0.0
    gears: str = "schedule"

    def __post_init__(self):
        if self.gears not in GEAR_CHOICES:
            raise SettingError("OptimumSettings", "gears", self.gears, f"must be one of {list(GEAR_CHOICES)}")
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
        return replace(self, distance_step=0.5 * self.distance_step, speed_step=0.5 * self.speed_step)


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


def fuel_optimum(model: VehicleModel, route: Route, settings: OptimumSettings) -> Optimum:
    """The fuel-optimal profile over ``route`` no slower than the trip-time target
    (:meth:`RouteOptimum.solve` of ``settings.trip_time``).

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
    return RouteOptimum(model, route, settings).solve(settings.trip_time)


class RouteOptimum:
    """The optimum of one route, vehicle, band and grid for any trip time: the stages computed once.

    Parameters
    ----------
    model : VehicleModel
    route : Route
    settings : OptimumSettings
        Its ``trip_time`` is not used: :meth:`solve` takes one.
    """

    def __init__(self, model: VehicleModel, route: Route, settings: OptimumSettings):
        self.model, self.route, self.settings = model, route, settings
        self._stages = _stage_costs(model, route, settings)

    def solve(self, trip_time: float | None) -> Optimum:
        """The fuel-optimal profile no slower than ``trip_time`` [s] (``None``: the route's length at the set speed).

        Raises
        ------
        SettingError
            As :func:`fuel_optimum`.
        """
        model, route, stages = self.model, self.route, self._stages
        settings = replace(self.settings, trip_time=trip_time)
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


class StageCosts:
    """The transitions between grid speeds over the stages of a road, each stage computed when first asked for.

    Stage ``k`` runs from ``k Δs`` to ``(k + 1) Δs``. A transition ``i -> j`` accelerates uniformly
    from grid speed ``i`` to ``j``; its fuel [kg] is ``inf`` where no gear, load or brake gives it
    or where a speed limit forbids either end.

    Parameters
    ----------
    model : VehicleModel
    route : Route
        The road (its grade and limits); a stage may run beyond its end only if the route is long enough.
    settings : OptimumSettings
        The band, the grids, the payload, the headwind and the gear choice.
    step : float, optional
        Stage length Δs [m]; default ``settings.distance_step``.

    Attributes
    ----------
    speeds : numpy.ndarray
        The grid speeds [m/s], the set speed among them.
    time : numpy.ndarray
        Time [s] of each transition ``(n, n)``, alike in every stage.
    acceleration : numpy.ndarray
        Uniform acceleration [m/s²] of each transition ``(n, n)``, alike in every stage.
    """

    def __init__(self, model: VehicleModel, route: Route, settings: OptimumSettings, step: float | None = None):
        p = model.params
        self.params, self.route, self.settings = p, route, settings
        self._full_load = model.full_load_torque
        self.step = float(settings.distance_step if step is None else step)
        self.speeds = speeds = _speed_grid(settings)
        n = len(speeds)
        # The three points of Simpson's rule over a stage's distance: its start, its middle (where a
        # uniform acceleration has reached sqrt((v_i^2 + v_j^2) / 2)) and its end.
        middle = np.sqrt(0.5 * (speeds[:, None] ** 2 + speeds[None, :] ** 2))
        sampled_speeds, inverse = np.unique(np.concatenate([speeds, middle.ravel()]), return_inverse=True)
        self._at_points = (
            np.broadcast_to(inverse[:n, None], (n, n)),
            inverse[n:].reshape(n, n),
            np.broadcast_to(inverse[None, :n], (n, n)),
        )
        self._point_speeds = (speeds[:, None], middle, speeds[None, :])
        self._ratios = ratios = np.asarray(p.driveline.overall_ratios)
        engine = np.outer(sampled_speeds, ratios) / p.tyres.radius
        usable = (engine >= p.engine.idle_speed) & (engine <= p.engine.cutoff_speed)
        if not usable.any():
            raise SettingError("fuel_optimum", "set_speed", settings.set_speed, "no gear holds the engine speed there")
        self._velocity, self._gear_index = np.nonzero(usable)
        self._n_sampled = len(sampled_speeds)
        self._fuel_loads = fuel_loads(model)
        self._evaluate = _affine_model(
            model, settings, sampled_speeds[self._velocity], ratios[self._gear_index], self._gear_index + 1
        )
        self.acceleration = (speeds[None, :] ** 2 - speeds[:, None] ** 2) / (2.0 * self.step)  # uniform over the stage
        self.time = 2.0 * self.step / (speeds[:, None] + speeds[None, :])
        self._weights = (self.step / 6.0, 4.0 * self.step / 6.0, self.step / 6.0)
        self._cache: dict[int, dict[str, np.ndarray]] = {}
        self._following: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def stage(self, k: int) -> dict[str, np.ndarray]:
        """Stage ``k``'s transitions: ``fuel``, ``gear`` (index), ``braking_energy`` [J] ``(n, n)``, and ``load``
        and ``brake`` at the stage's start, middle and end ``(n, n, 3)``."""
        if k not in self._cache:
            self._cache[k] = self._best_gear(k)
        return self._cache[k]

    def following(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Stage ``k`` in each gear, the gear a state that follows the shift schedule.

        Returns
        -------
        fuel : numpy.ndarray
            ``(G, n, n)``: the fuel [kg] of each transition in each gear (0-based, all ``G`` gears of the
            vehicle; ``inf`` where that gear cannot drive it), whatever the schedule would hold.
        next_gear : numpy.ndarray
            ``(G, n, n)``: the gear (0-based) of the next stage: one up where the engine speed at the stage's
            end lies above the schedule's upshift speed at the throttle there, one down where it lies below
            the downshift speed, else the same, with the gearbox's anti-hunting check
            (:func:`speedmpc.models.gears.scheduled_shifts`). Not modelled: its minimum time in gear and
            the shift's torque interruption.
        """
        if k not in self._following:
            p, n = self.params, len(self.speeds)
            gears = np.arange(p.n_gears)
            fuel = np.full((p.n_gears, n, n), np.inf)
            next_gear = np.broadcast_to(gears[:, None, None], fuel.shape).astype(np.int8)
            for g, costs in self._per_gear(k, restrict=False):
                fuel[g] = costs["fuel"]
                shift = scheduled_shifts(p, g + 1, self.speeds[None, :], costs["load"][..., 2], self._full_load)
                next_gear[g] = g + shift
            self._following[k] = (fuel, next_gear)
        return self._following[k]

    def _best_gear(self, k: int) -> dict[str, np.ndarray]:
        """Stage ``k`` with the gear a decision: in each transition the least fuel over the allowed gears."""
        n = len(self.speeds)
        best = {"fuel": np.full((n, n), np.inf), "gear": np.zeros((n, n), dtype=np.int8)}
        best["braking_energy"] = np.zeros((n, n))
        best["load"], best["brake"] = np.zeros((n, n, 3)), np.zeros((n, n, 3))
        for g, costs in self._per_gear(k, restrict=self.settings.gears == "schedule"):
            fuel, braking_energy = costs["fuel"], costs["braking_energy"]
            # The least fuel; between equal fuel (idling, braking) the gear whose engine brakes most.
            current = best["fuel"]
            with np.errstate(invalid="ignore"):
                tie = np.isfinite(fuel) & (np.abs(fuel - current) <= 1e-12 * np.abs(fuel))
            better = (fuel < current) & ~tie | tie & (braking_energy < best["braking_energy"])
            best["fuel"] = np.where(better, fuel, current)
            best["gear"] = np.where(better, g, best["gear"])
            best["braking_energy"] = np.where(better, braking_energy, best["braking_energy"])
            best["load"] = np.where(better[..., None], costs["load"], best["load"])
            best["brake"] = np.where(better[..., None], costs["brake"], best["brake"])
        return best

    def _per_gear(self, k: int, restrict: bool):
        """Stage ``k``'s transitions in each usable gear: yields ``(g, costs)``, ``g`` 0-based and ``costs`` with
        ``fuel``, ``braking_energy`` ``(n, n)`` and ``load``, ``brake`` ``(n, n, 3)``; with ``restrict``,
        only where the shift schedule holds the gear (``inf`` fuel elsewhere)."""
        p, settings, n = self.params, self.settings, len(self.speeds)
        ends = self.step * np.array([k - 1, k, k + 1, k + 2], dtype=float)
        grade = float(self.route.mean_grade(ends[1], ends[2]))
        # A speed at a stage end must respect the limit there and on both stages it joins.
        limit = self.route.limit_at(np.clip(ends, 0.0, None))
        limit[0] = limit[0] if k > 0 else math.inf
        start_limit, end_limit = min(limit[0], limit[1], limit[2]), min(limit[1], limit[2], limit[3])
        normal = (p.body.mass + settings.payload) * GRAVITY * math.cos(grade)
        # The pedal's force is linear up to the tyres' limit; the DP stays well inside it.
        reach = min(1.0, 0.9 * p.tyres.friction_coefficient * normal / p.brakes.max_force)
        sampled = self._evaluate(grade)
        for g in np.unique(self._gear_index):
            rows = self._gear_index == g
            columns = []
            for value in sampled:
                column = np.full(self._n_sampled, np.nan)
                column[self._velocity[rows]] = value[rows]
                columns.append(column)
            fuel, braking_energy = np.zeros((n, n)), np.zeros((n, n))
            loads, brakes = [], []
            for at, v, weight in zip(self._at_points, self._point_speeds, self._weights):
                a0, a1, ab, fb, *fuel_at = (column[at] for column in columns)
                f0 = fuel_at[0]
                with np.errstate(invalid="ignore", divide="ignore"):
                    load = (self.acceleration - a0) / (a1 - a0)
                    brake = BRAKE_PROBE * (a0 - self.acceleration) / (a0 - ab)
                driving = (load >= 0.0) & (load <= 1.0)
                braking = (load < 0.0) & (brake <= reach)
                if restrict:
                    engine = self._ratios[g] * v / p.tyres.radius
                    held = _schedule_holds(p, g + 1, engine, np.where(driving, load, 0.0))
                    driving &= held
                    braking &= held
                rate = np.where(driving, _at_load(self._fuel_loads, fuel_at, load), np.where(braking, f0, np.inf))
                fuel += weight * rate / v
                braking_energy += weight * np.where(braking, fb * brake / BRAKE_PROBE, 0.0)
                loads.append(np.where(driving, load, 0.0))
                brakes.append(np.where(braking, brake, 0.0))
            fuel[self.speeds > start_limit + 1e-9, :] = np.inf
            fuel[:, self.speeds > end_limit + 1e-9] = np.inf
            yield (
                g,
                {
                    "fuel": fuel,
                    "braking_energy": braking_energy,
                    "load": np.stack(loads, axis=-1),
                    "brake": np.stack(brakes, axis=-1),
                },
            )


@dataclass(frozen=True)
class _Stages:
    """All stages of a route stacked: ``fuel``, ``gear``, ``braking_energy`` ``(K, n, n)``, ``load`` and
    ``brake`` ``(K, n, n, 3)``; the transition ``time`` ``(n, n)``."""

    position: np.ndarray
    speeds: np.ndarray
    fuel: np.ndarray
    time: np.ndarray
    gear: np.ndarray
    load: np.ndarray
    brake: np.ndarray
    braking_energy: np.ndarray


def _stage_costs(model: VehicleModel, route: Route, settings: OptimumSettings) -> _Stages:
    count = max(1, int(round(route.length / settings.distance_step)))
    costs = StageCosts(model, route, settings, route.length / count)
    stages = [costs.stage(k) for k in range(count)]
    stacked = {name: np.stack([stage[name] for stage in stages]) for name in stages[0]}
    return _Stages(
        np.linspace(0.0, route.length, count + 1),
        costs.speeds,
        stacked["fuel"],
        costs.time,
        stacked["gear"],
        stacked["load"],
        stacked["brake"],
        stacked["braking_energy"],
    )


def _schedule_holds(params, gear: int, engine_speed, throttle):
    """Whether the shift schedule holds ``gear`` at an engine speed and throttle: inside its hysteresis band."""
    up, down = shift_speeds(params, throttle)
    above = gear == params.launch.start_gear or engine_speed >= down
    below = gear == params.n_gears or engine_speed <= up
    return (gear >= params.launch.start_gear) & above & below


def fuel_loads(model: VehicleModel) -> np.ndarray:
    """Engine loads at which the stages sample the fuel rate: closed and full for the Willans line (affine in
    the load), :data:`MAP_LOADS` for a BSFC map (piecewise linear between them)."""
    return np.array([0.0, 1.0]) if model.params.fuel.model == "willans" else MAP_LOADS


def _at_load(loads: np.ndarray, fuel_at: list[np.ndarray], load: np.ndarray) -> np.ndarray:
    """The fuel rate at ``load`` interpolated linearly between the samples ``fuel_at`` at ``loads``."""
    held = np.clip(np.nan_to_num(load), 0.0, 1.0)
    index = np.clip(np.searchsorted(loads, held, side="right") - 1, 0, len(loads) - 2)
    stacked = np.stack(fuel_at)
    low = np.take_along_axis(stacked, index[None], axis=0)[0]
    high = np.take_along_axis(stacked, index[None] + 1, axis=0)[0]
    return low + (held - loads[index]) / (loads[index + 1] - loads[index]) * (high - low)


def _affine_model(model: VehicleModel, settings: OptimumSettings, speed, ratio, gear):
    """``evaluate(grade)``: the model at the points ``(speed, ratio, gear)`` at closed and full load, at the
    brake probe and at the fuel loads, compiled to C once and mapped over the points.

    ``evaluate`` returns accelerations ``a0, a1, ab`` [m/s²], the brake force at the probe ``fb`` [N]
    (at load 0), and the fuel rates [kg/s] at :func:`fuel_loads`, each an array over the points.
    """
    names = model.output_names
    v, r, g, grade = (ca.SX.sym(name) for name in ("speed", "ratio", "gear", "grade"))
    d = ca.vertcat(grade, settings.headwind, settings.payload)

    def output(load: float, brake: float, name: str):
        values = model.outputs(ca.vertcat(0.0, v, load), ca.vertcat(load, brake), d, r, 1.0, g)
        return values[names.index(name)]

    a0, a1 = output(0.0, 0.0, "acceleration"), output(1.0, 0.0, "acceleration")
    ab, fb = output(0.0, BRAKE_PROBE, "acceleration"), output(0.0, BRAKE_PROBE, "brake_force")
    fuel = [output(float(load), 0.0, "fuel_rate") for load in fuel_loads(model)]
    samples = ca.Function("dp_stage_samples", [v, r, g, grade], [ca.vertcat(a0, a1, ab, fb, *fuel)])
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
    terminal = np.full(stages.fuel.shape[1], np.inf)
    terminal[end] = 0.0
    return best_path(stages.fuel, weight * stages.time, start, terminal)


class BackwardRecursion:
    """The backward recursion of ``Σ_k (fuel[k] + step_cost)`` plus a terminal cost, a few stages at a time.

    Computed from the last stage back (:meth:`advance`); once :attr:`done`, :meth:`path` gives the
    cheapest path from any start. Splitting :meth:`advance` over several calls gives the same
    numbers as one call.

    Parameters
    ----------
    stages : sequence
        Each stage's transition fuel ``(n, n)`` (``inf`` where impossible), or with the gear a state
        that follows the shift schedule, its ``(fuel, next_gear)`` ``(G, n, n)``
        (:meth:`StageCosts.following`).
    step_cost : numpy.ndarray
        The cost ``(n, n)`` added to every stage's transitions (e.g. ``λ · time``).
    terminal : numpy.ndarray
        Cost ``(n,)`` of each last speed (``inf`` where not allowed), alike in every gear.
    following : bool
        Whether the stages are ``(fuel, next_gear)`` pairs.
    """

    def __init__(self, stages, step_cost: np.ndarray, terminal: np.ndarray, following: bool = False):
        self.stages, self.step_cost, self.following = stages, step_cost, following
        self.remaining = len(stages)
        gears = stages[0][0].shape[0] if following else None
        self.cost_to_go = np.broadcast_to(terminal, (gears, len(terminal))) if following else terminal
        self._policy: list[np.ndarray] = []

    @property
    def done(self) -> bool:
        """Whether every stage is in."""
        return self.remaining == 0

    def advance(self, count: int | None = None) -> None:
        """Take ``count`` more stages in (all that remain if ``None``)."""
        steps = self.remaining if count is None else min(count, self.remaining)
        for _ in range(steps):
            self.remaining -= 1
            stage = self.stages[self.remaining]
            if self.following:
                fuel, next_gear = stage
                ends = np.arange(fuel.shape[2])[None, None, :]
                total = fuel + self.step_cost[None] + self.cost_to_go[next_gear, ends]
                choice = np.argmin(total, axis=2)
                self.cost_to_go = np.take_along_axis(total, choice[..., None], axis=2)[..., 0]
            else:
                total = stage + self.step_cost + self.cost_to_go[None, :]
                choice = np.argmin(total, axis=1)
                self.cost_to_go = total[np.arange(len(choice)), choice]
            self._policy.append(choice)

    def path(self, start: int, gear: int = 0) -> np.ndarray | None:
        """Grid-speed indices at the stage ends of the cheapest path from grid speed ``start`` (and, following
        the schedule, from ``gear``, 0-based); ``None`` if every such path costs ``inf``.

        Raises
        ------
        RuntimeError
            If the recursion is not :attr:`done`.
        """
        if not self.done:
            raise RuntimeError(f"BackwardRecursion.path: {self.remaining} stages not yet advanced")
        if not np.isfinite(self.cost_to_go[gear, start] if self.following else self.cost_to_go[start]):
            return None
        path = np.empty(len(self.stages) + 1, dtype=np.int32)
        path[0] = start
        for k, choice in enumerate(reversed(self._policy)):
            if self.following:
                path[k + 1] = choice[gear, path[k]]
                gear = self.stages[k][1][gear, path[k], path[k + 1]]
            else:
                path[k + 1] = choice[path[k]]
        return path


def best_path(fuel, step_cost: np.ndarray, start: int, terminal: np.ndarray) -> np.ndarray | None:
    """Grid-speed indices at the stage ends minimising ``Σ_k (fuel[k] + step_cost)`` plus ``terminal`` at the end
    (:class:`BackwardRecursion` in one go); ``None`` if every path from ``start`` costs ``inf``."""
    recursion = BackwardRecursion(fuel, step_cost, terminal)
    recursion.advance()
    return recursion.path(start)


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
