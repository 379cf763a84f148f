"""Steady-state operating points from the model's own force balance.

Used to start runs in a settled cruise, to find the top speed, and later to linearise
the plant for controller tuning.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from speedmpc.models.dynamics import VehicleModel
from speedmpc.models.gears import gearbox_input_speed, schedule_gear, shift_speeds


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
        [0.0, speed, load], [load, brake], [grade, headwind, payload], p.driveline.overall_ratios[gear - 1], 1.0
    )
    return float(xdot[1])


def cruise_point(
    model: VehicleModel, speed: float, grade: float = 0.0, headwind: float = 0.0, payload: float = 0.0
) -> OperatingPoint:
    """Throttle and gear that hold ``speed`` [m/s] steady, the gear being the schedule's.

    The settled throttle depends on the gear and the shift speeds on the throttle; the gear
    returned is the highest one in which the discrete gearbox stays at its own settled
    throttle (engine speed between the downshift and upshift speeds), else the highest
    band-centre fixed point of the schedule, else the highest gear that holds the speed.

    Raises
    ------
    ValueError
        If no gear can hold the speed at full throttle, or the vehicle accelerates at zero
        throttle in every gear (a descent that needs the brake).
    """
    params = model.params
    loads = {}
    for gear in range(params.launch.start_gear, params.n_gears + 1):

        def residual(load, gear=gear):
            return acceleration(model, speed, load, gear, 0.0, grade, headwind, payload)

        if residual(1.0) >= 0 and residual(0.0) <= 0:
            loads[gear] = brentq(residual, 0.0, 1.0, xtol=1e-12)
    if not loads:
        top = acceleration(model, speed, 0.0, params.n_gears, 0.0, grade, headwind, payload)
        what = "is exceeded even at zero throttle (needs braking)" if top > 0 else "cannot be held at full throttle"
        raise ValueError(f"cruise_point: {speed * 3.6:.1f} km/h {what} in any gear")
    held = [g for g, load in loads.items() if _gearbox_holds(params, speed, load, g)]
    consistent = [g for g, load in loads.items() if schedule_gear(params, speed, load) == g]
    gear = max(held or consistent or loads)
    return OperatingPoint(speed, loads[gear], gear, grade, headwind, payload)


def _gearbox_holds(params, speed: float, load: float, gear: int) -> bool:
    up, down = shift_speeds(params, load)
    engine = gearbox_input_speed(params, speed, gear)
    can_up = gear < params.n_gears
    can_down = gear > params.launch.start_gear
    return not (can_up and engine > up) and not (can_down and engine < down)


def top_speed(model: VehicleModel, gear: int, grade: float = 0.0, headwind: float = 0.0, payload: float = 0.0) -> float:
    """Highest speed [m/s] at which full throttle in ``gear`` still gives a >= 0."""
    p = model.params
    v_cut = p.engine.cutoff_speed * p.tyres.radius / p.driveline.overall_ratios[gear - 1]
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
