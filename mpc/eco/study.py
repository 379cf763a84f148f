"""The eco-driving study: PI, tracking MPC, eco MPC and the dynamic-programming optimum over routes.

For each :class:`EcoCase` (a bundled route, a vehicle, a set speed, a payload) the closed
loops drive the route from its start at the set speed: the PI and the tracking MPC hold the
set speed, the eco MPC (:mod:`speedmpc.mpc.eco.controller`) plans over the road ahead. A run is
measured up to the route's end (:func:`trip_figures`). The eco MPC's time weight is tuned
(:func:`tune_time_weight`, a secant search in ``log λ``) until its trip time is within
:data:`TRIP_TIME_TOLERANCE` below the PI's; the optimum (:class:`speedmpc.mpc.eco.optimum.RouteOptimum`,
its stages computed once per case) is solved for the PI's trip time and for the eco MPC's. A sweep of
time weights around the
tuned one gives the eco MPC's fuel against trip time, next to the optimum's at the same trip
times (the Pareto front).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from speedmpc.models.constants import KMH
from speedmpc.models.dynamics import VehicleModel, build_vehicle
from speedmpc.models.errors import SpeedmpcError
from speedmpc.models.vehicle_file import load_vehicle, with_fuel_model
from speedmpc.mpc.controllers.registry import REGISTRY
from speedmpc.mpc.eco.controller import EcoMPCController
from speedmpc.mpc.eco.optimum import Optimum, OptimumSettings, RouteOptimum
from speedmpc.mpc.eco.planner import EcoSettings
from speedmpc.mpc.simulation.closed_loop import RunResult, result_metrics, run_closed_loop
from speedmpc.mpc.simulation.metrics import COMFORT_TOLERANCE
from speedmpc.scenarios.routes import Route, load_route
from speedmpc.scenarios.scenario import Scenario, parse_scenario


class RouteNotFinished(SpeedmpcError, RuntimeError):
    """A closed loop of the study failed or did not reach the route's end."""


@dataclass(frozen=True)
class EcoCase:
    """One route driven by one vehicle at one set speed.

    Attributes
    ----------
    route, vehicle : str
        Bundled route and vehicle names.
    set_speed : float
        [m/s].
    payload : float
        [kg].
    planner_gears : str
        The eco planner's gear model (:attr:`speedmpc.mpc.eco.planner.EcoSettings.gears`).
    """

    route: str
    vehicle: str
    set_speed: float
    payload: float = 0.0
    planner_gears: str = "schedule"

    @property
    def name(self) -> str:
        """``<route>`` (each bundled route is driven by one vehicle)."""
        return self.route


CASES = (
    EcoCase("truck_hilly_highway", "truck", 80.0 * KMH, 20000.0),
    EcoCase("truck_rolling_highway", "truck", 80.0 * KMH, 20000.0),
    EcoCase("truck_flat_highway", "truck", 80.0 * KMH, 20000.0),
    EcoCase("car_hilly_road", "car", 80.0 * KMH, 0.0, planner_gears="follow"),
)
"""The study's cases: the truck (20 t payload) on the three highways, the car on its road. The car's planner
follows its shift schedule: at 80 km/h its schedule holds 6th, 7th and 8th gear at a light throttle but
engages 7th only after a lift of the throttle above 75.9 km/h, so a plan that chooses the gear plans in
one the car is not in (docs/eco.md)."""
SAMPLE_TIME = 0.2
"""Controller sample time [s]."""
TRIP_TIME_TOLERANCE = 1.0
"""The eco MPC's tuned trip time lies in ``[T_PI - TRIP_TIME_TOLERANCE, T_PI]`` [s]."""
TUNING_RUNS = 6
"""Most closed loops the time-weight search runs."""
PARETO_FACTORS = (0.8, 0.9, 0.95, 1.05, 1.1, 1.25)
"""Time weights of the Pareto sweep, as multiples of the tuned one."""


@dataclass
class Trip:
    """A closed loop measured up to the route's end.

    Attributes
    ----------
    figures : dict
        ``fuel_l_per_100km``, ``fuel_kg``, ``trip_time_s``, ``braking_energy_kwh``, ``shifts``,
        ``comfort_violations``, ``fallbacks``, ``deadline_misses``, ``solve_time_median_ms``,
        ``solve_time_p99_ms``, ``solve_time_max_ms``.
    result : RunResult
        The whole run.
    """

    figures: dict
    result: RunResult


def case_scenario(case: EcoCase, route: Route, controllers: dict[str, dict], fuel_model: str = "willans") -> Scenario:
    """The closed-loop scenario of a case: the route from its start, at the set speed, long enough to finish it,
    the vehicle with ``fuel_model`` (:data:`speedmpc.models.params.FUEL_MODELS`)."""
    band_low = EcoSettings().band[0]
    duration = math.ceil(route.length / (case.set_speed * (1.0 + band_low)) + 30.0)
    raw = {
        "description": f"{case.vehicle} over {case.route} at {case.set_speed / KMH:g} km/h",
        "vehicle": case.vehicle,
        "duration": float(duration),
        "sample_time": SAMPLE_TIME,
        "initial_speed_kmh": case.set_speed / KMH,
        "payload_kg": case.payload,
        "reference": {"speed_kmh": case.set_speed / KMH},
        "road": {"route": case.route},
        "controllers": controllers,
    }
    scenario = parse_scenario(raw, f"<eco study: {case.name}>")
    return replace(scenario, vehicle=with_fuel_model(scenario.vehicle, fuel_model))


def trip_figures(result: RunResult, length: float, scenario: Scenario, model: VehicleModel) -> dict:
    """The figures of a run up to the first sample at or past ``length`` [m] (fuel and time interpolated there).

    Raises
    ------
    RouteNotFinished
        If the run failed or did not reach the route's end.
    """
    series = result.series
    s, t = series["s"], series["t"]
    if not result.success or s[-1] < length:
        raise RouteNotFinished(
            f"{scenario.path}: {result.controller} did not finish the route ({length:g} m): "
            f"{result.status} at {s[-1]:.0f} m {result.message}".strip()
        )
    end = int(np.searchsorted(s, length))
    fraction = (length - s[end - 1]) / (s[end] - s[end - 1])
    cut = {key: np.asarray(value)[: end + 1] for key, value in series.items()}
    dt = np.diff(cut["t"])

    def integral(rate: np.ndarray) -> float:
        pieces = 0.5 * (rate[1:] + rate[:-1]) * dt
        return float(pieces[:-1].sum() + fraction * pieces[-1])

    fuel = integral(cut["fuel_rate"])
    metrics = result_metrics(cut, scenario.case, model)
    return {
        "fuel_l_per_100km": fuel / model.params.fuel.density * 1e3 / (length / 1e5),
        "fuel_kg": fuel,
        "trip_time_s": float(t[end - 1] + fraction * (t[end] - t[end - 1])),
        "braking_energy_kwh": max(integral(cut["brake_power"]), 0.0) / 3.6e6,
        "shifts": int(np.count_nonzero(np.diff(cut["gear"]))),
        "comfort_violations": metrics["comfort_violations"],
        "fallbacks": metrics["fallbacks"],
        "deadline_misses": metrics["deadline_misses"],
        "solve_time_median_ms": metrics["solve_time_median_ms"],
        "solve_time_p99_ms": metrics["solve_time_p99_ms"],
        "solve_time_max_ms": 1e3 * float(np.max(cut["solve_time"])),
    }


def drive(case: EcoCase, route: Route, model: VehicleModel, name: str, settings: dict | None = None) -> Trip:
    """One closed loop of controller ``name`` (``"pi"``, ``"mpc"`` or ``"eco"``, with its table ``settings``)
    on ``model`` (whose fuel model the scenario's vehicle takes)."""
    scenario = case_scenario(case, route, {name: dict(settings or {}), "pi": {}}, model.params.fuel.model)
    controller = REGISTRY[name].build(scenario, model)
    result = run_closed_loop(model, controller, scenario.case)
    figures = trip_figures(result, route.length, scenario, model)
    if isinstance(controller, EcoMPCController):
        samples = len(result.series["t"])
        planning = 1e3 * np.asarray(controller.plan_times[:samples])
        feedback = 1e3 * np.asarray(controller.feedback_times[:samples])
        figures["unprepared_plans"] = controller.unprepared_plans
        figures["plan_time_max_ms"] = float(planning.max())
        figures["feedback_median_ms"] = float(np.median(feedback))
        figures["feedback_p99_ms"] = float(np.percentile(feedback, 99))
        figures["feedback_max_ms"] = float(feedback.max())
    return Trip(figures, result)


def optimum_figures(optimum: Optimum, comfort_accel: float, comfort_decel: float) -> dict:
    """The study's figures of a dynamic-programming optimum (comfort violations counted per stage)."""
    v, ds = optimum.speed, np.diff(optimum.position)
    accel = (v[1:] ** 2 - v[:-1] ** 2) / (2.0 * ds)
    violations = (accel > comfort_accel + COMFORT_TOLERANCE) | (accel < -comfort_decel - COMFORT_TOLERANCE)
    return {
        "fuel_l_per_100km": optimum.fuel_l_per_100km,
        "fuel_kg": optimum.fuel_kg,
        "trip_time_s": optimum.trip_time,
        "trip_time_target_s": optimum.trip_time_target,
        "braking_energy_kwh": optimum.braking_energy_kwh,
        "shifts": optimum.shifts,
        "comfort_violations": int(np.count_nonzero(violations)),
        "time_weight_kg_per_s": optimum.time_weight,
    }


def tune_time_weight(
    run: Callable[[float], Trip], target: float, first: float, report: Callable[[str], None] | None = None
) -> tuple[float, Trip, list[dict]]:
    """The time weight whose closed loop finishes in ``[target - TRIP_TIME_TOLERANCE, target]`` [s].

    A secant search on the trip time over ``log λ`` from ``first`` (bracketing once it has
    runs on both sides), at most :data:`TUNING_RUNS` runs. Returns the weight, its run and
    every run tried (``time_weight_kg_per_s``, ``trip_time_s``, ``fuel_l_per_100km``); if no run
    lands in the window, the fastest run no slower than ``target``, or else the fastest run.
    """
    aim = target - 0.5 * TRIP_TIME_TOLERANCE
    tried: list[tuple[float, Trip]] = []
    weight = first
    for _ in range(TUNING_RUNS):
        trip = run(weight)
        tried.append((weight, trip))
        time_taken = trip.figures["trip_time_s"]
        if report:
            report(f"  time weight {weight:.5f} kg/s: trip {time_taken:.1f} s (PI {target:.1f} s)")
        if target - TRIP_TIME_TOLERANCE <= time_taken <= target:
            break
        weight = _next_weight(tried, aim)
    inside = [(w, t) for w, t in tried if target - TRIP_TIME_TOLERANCE <= t.figures["trip_time_s"] <= target]
    in_time = [(w, t) for w, t in tried if t.figures["trip_time_s"] <= target]
    pool = inside or in_time or tried
    chosen = min(pool, key=lambda wt: wt[1].figures["fuel_kg"] if (inside or in_time) else wt[1].figures["trip_time_s"])
    runs = [
        {
            "time_weight_kg_per_s": w,
            "trip_time_s": t.figures["trip_time_s"],
            "fuel_l_per_100km": t.figures["fuel_l_per_100km"],
        }
        for w, t in tried
    ]
    return chosen[0], chosen[1], runs


def _next_weight(tried: list[tuple[float, Trip]], aim: float) -> float:
    points = sorted((math.log(w), t.figures["trip_time_s"]) for w, t in tried)
    slower = [p for p in points if p[1] > aim]
    faster = [p for p in points if p[1] <= aim]
    if slower and faster:  # bracketed: interpolate between the closest runs on either side
        (x0, y0), (x1, y1) = max(slower, key=lambda p: p[0]), min(faster, key=lambda p: p[0])
        return math.exp(x0 + (aim - y0) * (x1 - x0) / (y1 - y0)) if y1 != y0 else math.exp(0.5 * (x0 + x1))
    x, y = points[-1] if slower else points[0]
    if len(points) >= 2:  # one side only: secant through the two runs nearest the aim, at most a factor 4
        (xa, ya), (xb, yb) = sorted(points, key=lambda p: abs(p[1] - aim))[:2]
        if ya != yb and xa != xb:
            step = (aim - ya) * (xb - xa) / (yb - ya)
            return math.exp(xa + float(np.clip(step, -math.log(4.0), math.log(4.0))))
    return math.exp(x + (math.log(2.0) if slower else -math.log(2.0)))


def run_case(
    case: EcoCase, report: Callable[[str], None] | None = None, pareto: bool = True, fuel_model: str = "willans"
) -> dict:
    """Every run of one case with the vehicle's ``fuel_model``; returns its entry of ``eco.json`` and the series
    and profiles for its figures.

    Returns
    -------
    dict
        ``summary`` (the JSON entry), ``runs`` (``pi``, ``mpc``, ``eco`` :class:`RunResult`),
        ``optimum`` (the :class:`Optimum` at the eco MPC's trip time) and ``route``.
    """
    say = report or (lambda _: None)
    route = load_route(case.route)
    params = with_fuel_model(load_vehicle(case.vehicle), fuel_model)
    model = build_vehicle(params)
    say(f"{case.name}: {params.name}, {route.length / 1000:.1f} km at {case.set_speed / KMH:g} km/h")
    pi = drive(case, route, model, "pi")
    say(f"  PI: {pi.figures['fuel_l_per_100km']:.3f} l/100 km, trip {pi.figures['trip_time_s']:.1f} s")
    mpc = drive(case, route, model, "mpc")
    say(f"  MPC: {mpc.figures['fuel_l_per_100km']:.3f} l/100 km, trip {mpc.figures['trip_time_s']:.1f} s")
    target = pi.figures["trip_time_s"]
    base = OptimumSettings(case.set_speed, EcoSettings().band, target, payload=case.payload)
    optimum = RouteOptimum(model, route, base)
    dp = optimum.solve(target)
    say(f"  optimum at the PI's trip time: {dp.fuel_l_per_100km:.3f} l/100 km, weight {dp.time_weight:.5f} kg/s")

    def eco_run(weight: float) -> Trip:
        return drive(case, route, model, "eco", {"time_weight": weight, "gears": case.planner_gears})

    weight, eco, tuning = tune_time_weight(eco_run, target, dp.time_weight, say)
    eco_time = eco.figures["trip_time_s"]
    at_eco = optimum.solve(eco_time)
    comfort = case_scenario(case, route, {"pi": {}}, fuel_model).case.comfort
    summary = {
        "route": case.route,
        "vehicle": case.vehicle,
        "vehicle_name": params.name,
        "route_length_km": route.length / 1000.0,
        "set_speed_kmh": case.set_speed / KMH,
        "payload_kg": case.payload,
        "fuel_model": fuel_model,
        "band_pct": [100.0 * b for b in base.band],
        "planner_gears": case.planner_gears,
        "pi": pi.figures,
        "mpc": mpc.figures,
        "eco": {**eco.figures, "time_weight_kg_per_s": weight},
        "dp": optimum_figures(dp, comfort.accel, comfort.decel),
        "dp_at_eco_trip_time": optimum_figures(at_eco, comfort.accel, comfort.decel),
        "fuel_vs_pi_pct": {
            name: 100.0 * (entry.figures["fuel_kg"] / pi.figures["fuel_kg"] - 1.0)
            for name, entry in (("mpc", mpc), ("eco", eco))
        }
        | {"dp": 100.0 * (dp.fuel_kg / pi.figures["fuel_kg"] - 1.0)},
        "eco_vs_dp_pct": 100.0 * (eco.figures["fuel_kg"] / at_eco.fuel_kg - 1.0),
        "tuning": tuning,
    }
    if pareto:
        summary["pareto"] = _pareto(optimum, weight, tuning, eco_run, say)
    return {
        "summary": summary,
        "runs": {"pi": pi.result, "mpc": mpc.result, "eco": eco.result},
        "optimum": at_eco,
        "route": route,
    }


def _pareto(optimum: RouteOptimum, weight, tuning, eco_run, say) -> list[dict]:
    """Eco runs over :data:`PARETO_FACTORS` (and the tuning's), each with the optimum at its trip time."""
    points = {round(entry["time_weight_kg_per_s"], 12): entry for entry in tuning}
    for factor in PARETO_FACTORS:
        w = weight * factor
        trip = eco_run(w)
        say(f"  Pareto: time weight {w:.5f} kg/s: trip {trip.figures['trip_time_s']:.1f} s")
        points[round(w, 12)] = {
            "time_weight_kg_per_s": w,
            "trip_time_s": trip.figures["trip_time_s"],
            "fuel_l_per_100km": trip.figures["fuel_l_per_100km"],
        }
    out = []
    for entry in sorted(points.values(), key=lambda e: e["trip_time_s"]):
        try:
            dp_fuel = optimum.solve(entry["trip_time_s"]).fuel_l_per_100km
        except ValueError:  # a trip time faster than any profile inside the band
            dp_fuel = math.nan
        out.append({**entry, "dp_fuel_l_per_100km": dp_fuel})
    return out
