"""Steady-state operating points from the model's own force balance.

Used to start runs in a settled cruise, to find the top speed, and later to linearise
the plant for controller tuning.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from models.dynamics import VehicleModel
from models.gears import schedule_gear


@dataclass(frozen=True)
class OperatingPoint:
    """A settled cruise: speed [m/s], engine load (= throttle) [-], gear, disturbances."""

    speed: float
    load: float
    gear: int
    grade: float = 0.0
    headwind: float = 0.0
    payload: float = 0.0


def acceleration(
    model: VehicleModel,
    speed: float,
    load: float,
    gear: int,
    brake: float = 0.0,
    grade: float = 0.0,
    headwind: float = 0.0,
    payload: float = 0.0,
) -> float:
    """Acceleration [m/s²] at a speed with the engine settled at ``load`` (throttle = load)."""
    p = model.params
    xdot = model.ode(
        [0.0, speed, load], [load, brake], [grade, headwind, payload], p.driveline.gear_ratios[gear - 1], 1.0
    )
    return float(xdot[1])


def cruise_point(
    model: VehicleModel, speed: float, grade: float = 0.0, headwind: float = 0.0, payload: float = 0.0
) -> OperatingPoint:
    """Throttle and gear that hold ``speed`` [m/s] steady, the gear being the schedule's.

    Raises
    ------
    ValueError
        If even full throttle cannot hold the speed, or the vehicle accelerates at zero
        throttle (a descent that needs the brake).
    """
    gear = schedule_gear(model.params, speed, 0.3)
    for _ in range(5):

        def residual(load, gear=gear):
            return acceleration(model, speed, load, gear, 0.0, grade, headwind, payload)

        if residual(1.0) < 0:
            raise ValueError(f"cruise_point: {speed * 3.6:.1f} km/h cannot be held at full throttle in gear {gear}")
        if residual(0.0) > 0:
            raise ValueError(f"cruise_point: {speed * 3.6:.1f} km/h is exceeded even at zero throttle (needs braking)")
        load = brentq(residual, 0.0, 1.0, xtol=1e-12)
        new_gear = schedule_gear(model.params, speed, load)
        if new_gear == gear:
            break
        gear = new_gear
    return OperatingPoint(speed, load, gear, grade, headwind, payload)


def top_speed(model: VehicleModel, gear: int, grade: float = 0.0, headwind: float = 0.0, payload: float = 0.0) -> float:
    """Highest speed [m/s] at which full throttle in ``gear`` still gives a >= 0."""
    p = model.params
    d = p.driveline
    v_cut = p.engine.cutoff_speed * p.tyres.radius / (d.gear_ratios[gear - 1] * d.final_drive)
    speeds = np.linspace(1.0, v_cut, 400)
    acc = np.array([acceleration(model, v, 1.0, gear, 0.0, grade, headwind, payload) for v in speeds])
    negative = np.nonzero(acc < 0)[0]
    if len(negative) == 0:
        return float(v_cut)
    k = negative[0]
    if k == 0:
        return 0.0
    return float(
        brentq(
            lambda v: acceleration(model, v, 1.0, gear, 0.0, grade, headwind, payload),
            speeds[k - 1],
            speeds[k],
            xtol=1e-10,
        )
    )
