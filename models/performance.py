"""A vehicle's performance at a glance: acceleration times, top speed, engine curves, traction per gear.

:func:`inspect_vehicle` runs on any vehicle (a bundled one or a user's file), unlike the
validation (:mod:`speedmpc.models.validation`), which compares the bundled vehicles with
published figures. The acceleration times come from the same runs the validation makes:
0-100 km/h at full throttle from standstill with the engine load starting from zero, and
80-120 km/h at full throttle from a settled cruise at 80 km/h (the shift schedule may kick
down). The top speed is the highest speed at which full throttle in some gear still
accelerates on a flat road.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from speedmpc.models.constants import KMH
from speedmpc.models.dynamics import OUTPUT_NAMES, VehicleModel
from speedmpc.models.simulate import simulate
from speedmpc.models.trim import cruise_point, top_speed

FULL_THROTTLE_DURATION = 120.0
"""Longest acceleration run [s]; a vehicle that has not reached the target speed by then gets ``nan``."""
CURVE_POINTS = 200
"""Points of the sampled curves (engine curves, traction per gear, road load)."""


@dataclass(frozen=True)
class TractionCurve:
    """Full-load traction of one gear over road speed.

    Attributes
    ----------
    gear : int
    speed : numpy.ndarray
        Road speeds [m/s] at which the engine turns from the full-throttle launch speed (the
        launch device closed) to the cut-off in this gear.
    force : numpy.ndarray
        Traction force [N] at full load: the engine's full-load torque through the gear,
        final drive and driveline efficiency, limited by tyre friction on a flat road.
    """

    gear: int
    speed: np.ndarray
    force: np.ndarray


@dataclass(frozen=True)
class VehiclePerformance:
    """What :func:`inspect_vehicle` measures (SI units; ``nan`` where a figure is not reached).

    Attributes
    ----------
    name : str
    zero_to_100 : float
        0-100 km/h at full throttle from standstill [s].
    eighty_to_120 : float
        80-120 km/h at full throttle from a settled cruise at 80 km/h [s].
    top_speed : float
        Highest speed [m/s] at which full throttle still accelerates on a flat road.
    top_speed_gear : int
        The gear of that top speed.
    curve_speeds, curve_torques : numpy.ndarray
        The vehicle file's full-load points (engine speed [rad/s], torque [N·m]).
    engine_speed : numpy.ndarray
        Engine speeds [rad/s] from idle to the cut-off at which the curves are sampled.
    torque, power : numpy.ndarray
        Smoothed full-load torque [N·m] and power [W] there.
    traction : tuple of TractionCurve
        One per gear.
    road_speed, road_load : numpy.ndarray
        Road speeds [m/s] and the road load [N] there (aerodynamic drag and rolling
        resistance, flat road, no wind): where a gear's traction exceeds it, the vehicle can
        accelerate.
    """

    name: str
    zero_to_100: float
    eighty_to_120: float
    top_speed: float
    top_speed_gear: int
    curve_speeds: np.ndarray
    curve_torques: np.ndarray
    engine_speed: np.ndarray
    torque: np.ndarray
    power: np.ndarray
    traction: tuple[TractionCurve, ...]
    road_speed: np.ndarray
    road_load: np.ndarray


def _full_load_outputs(model: VehicleModel, speeds: np.ndarray, gear: int) -> dict[str, np.ndarray]:
    """The model outputs at full load in ``gear`` at constant road speeds on a flat road."""
    n = len(speeds)
    ratio = model.params.driveline.overall_ratios[gear - 1]
    x = np.vstack([np.zeros(n), speeds, np.ones(n)])
    u = np.vstack([np.ones(n), np.zeros(n)])
    out = model.outputs.map(n)(x, u, np.zeros((3, n)), np.full((1, n), ratio), np.ones((1, n)), np.full((1, n), gear))
    return {name: np.array(value).ravel() for name, value in zip(OUTPUT_NAMES, out)}


def inspect_vehicle(model: VehicleModel) -> VehiclePerformance:
    """Acceleration times, top speed, engine curves and traction per gear of a vehicle (module docstring)."""
    p = model.params
    launch = simulate(model, FULL_THROTTLE_DURATION, throttle=1.0, load0=0.0, stop_speed=100 * KMH)
    cruise = cruise_point(model, 80 * KMH)
    elastic = simulate(
        model,
        FULL_THROTTLE_DURATION,
        throttle=1.0,
        speed0=80 * KMH,
        load0=cruise.load,
        gear0=cruise.gear,
        stop_speed=120 * KMH,
    )
    tops = [top_speed(model, gear) for gear in range(1, p.n_gears + 1)]
    best = int(np.argmax(tops))
    e, d, r = p.engine, p.driveline, p.tyres.radius
    engine_speed = np.linspace(e.idle_speed, e.cutoff_speed, CURVE_POINTS)
    torque = model.full_load_torque(engine_speed)
    traction = []
    for gear in range(1, p.n_gears + 1):
        per_speed = r / d.overall_ratios[gear - 1]
        lowest = max(e.idle_speed, p.launch.launch_speed)
        speeds = np.linspace(lowest * per_speed, e.cutoff_speed * per_speed, CURVE_POINTS)
        # the engine's full-load torque at the wheels, limited by the tyres (launch device closed, no shift)
        wheel = d.efficiency * d.overall_ratios[gear - 1] * model.full_load_torque(speeds / per_speed) / r
        limit = _full_load_outputs(model, speeds, gear)["traction_limit"]
        traction.append(TractionCurve(gear, speeds, np.minimum(wheel, limit)))
    road_speed = np.linspace(0.0, max(c.speed[-1] for c in traction), CURVE_POINTS)
    loads = _full_load_outputs(model, road_speed, p.n_gears)
    return VehiclePerformance(
        name=p.name,
        zero_to_100=launch.time_to_speed(100 * KMH),
        eighty_to_120=elastic.time_to_speed(120 * KMH),
        top_speed=tops[best],
        top_speed_gear=best + 1,
        curve_speeds=np.asarray(e.curve_speeds, dtype=float),
        curve_torques=np.asarray(e.curve_torques, dtype=float),
        engine_speed=engine_speed,
        torque=torque,
        power=torque * engine_speed,
        traction=tuple(traction),
        road_speed=road_speed,
        road_load=loads["aero_force"] + loads["rolling_force"],
    )
