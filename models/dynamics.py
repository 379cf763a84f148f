"""The longitudinal vehicle model, written once in CasADi (docs/physics.md).

State ``x = [s, v, load]``: position [m], speed [m/s] and the engine load fraction that
the throttle demand builds up through a first-order lag (turbo lag).
Inputs ``u = [throttle, brake]``, both in [0, 1].
Disturbances ``d = [grade, headwind, payload]``: road grade angle θ [rad], headwind
speed [m/s] (positive against the vehicle) and payload mass [kg].

Forces, per driven vehicle (SI units):

* engine speed ``ω_e = smax(ω_in, ω_launch(throttle))`` where ``ω_in = i v / r`` with the
  overall ratio ``i = i_g i_f`` of the engaged gear (gearbox ratio times that gear's final drive)
  (``smax``/``smin`` are softplus-smoothed max/min, exact to rounding away from the corner):
  floored at idle, held at the launch speed while the launch device slips during a start
  (torque converter with the thesis's torque-ratio table for the car, clutch for the
  truck; closed above 1.2x the speed at which the start gear reaches the launch speed);
* engine torque ``T_e = load · T_max(ω_e) − (1 − load) · c · T_fric(ω_e)`` with the
  smoothed full-load curve ``T_max`` (0 above cut-off) and closed-throttle drag
  ``T_fric`` acting only through a coupled driveline (``c = ∂ω_e/∂ω_in``);
* drive force ``F_e = σ η i TR T_e / r``; ``σ`` is the shift torque factor, ``TR``
  the converter torque ratio; tyre limit ``F_lim = μ N_driven``, ``N_driven`` with load transfer;
* aero ``F_a = ½ ρ C_d A (v + v_w)|v + v_w|``; rolling ``F_r = C_r m g cos θ · tanh(v/v₀)``;
  grade ``F_g = m g sin θ``; brake ``F_b = smin(brake · F_b,max, μ m g cos θ) · tanh(v/v₀)``;
  the converter's lock-up clutch makes ``TR = 1`` once the driveline is coupled;
* ``dv/dt = smin(a_grip, a_slip)``: with grip ``a_grip = (F_e − R)/m_eff``,
  ``m_eff = m + J_w/r² + c J_e (i / r)²``, ``R = F_a + F_r + F_g + F_b``; with the driven
  tyres slipping ``a_slip = (F_lim − F_a − F_r − F_g − (1 − f) F_b)/m_v``,
  ``m_v = m + J_w,undriven/r²`` (the engine and the driven wheels no longer load the vehicle;
  the driven wheels' brake share ``f`` is held by the slipping tyres);
  ``ds/dt = v``, ``dload/dt = (σ · throttle − load)/τ``; a vehicle at rest does not roll back;
* outputs: traction force ``m_v dv/dt + R``, the force the tyres pass to the road, and
  effective mass ``m_v``, the mass it accelerates.

Corrections to the thesis (docs/physics.md), applied here:

1. Thesis Eq. 20 multiplies traction by the number of driven wheels; engine torque is
   split among the driven wheels, not multiplied, so the factor is dropped.
2. Thesis Eq. 16 adds a "friction force" ``μ m g sin θ`` that double-counts the grade;
   μ only limits traction (and braking) here.
3. The thesis clamps vehicle acceleration to SUMO's comfort limits; those are controller
   settings, not physics, and do not appear in the plant.
4. The thesis drives the truck from standstill in one fixed gear (0.78); the truck here
   has the real 12-speed I-Shift, 0.79 being its top gear.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from speedmpc.models.constants import AIR_DENSITY, GRAVITY
from speedmpc.models.fuel_map import map_fuel_rate
from speedmpc.models.gears import smooth_gear
from speedmpc.models.params import VehicleParams
from speedmpc.models.smooth_curve import SmoothCurve, fit_smooth_curve
from speedmpc.models.smoothing import positive_part, smooth_max_and_step, smooth_min, smooth_step

STATE_NAMES = ("s", "v", "load")
INPUT_NAMES = ("throttle", "brake")
DISTURBANCE_NAMES = ("grade", "headwind", "payload")
OUTPUT_NAMES = (
    "gear",
    "engine_speed",
    "engine_torque",
    "traction_force",
    "traction_limit",
    "aero_force",
    "rolling_force",
    "grade_force",
    "brake_force",
    "wheel_power",
    "fuel_rate",
    "acceleration",
    "effective_mass",
)
STANDSTILL_SPEED = 0.05
"""Speed scale [m/s] over which rolling resistance and brake force fade in at standstill."""
PREDICTION_SHIFT_WIDTH = 0.03
"""Smallest width of a gear step in ``ode_predict``, as a share of its road speed."""
TC_FIT_DEVIATION = 0.01
"""Largest deviation of the smoothed torque-converter curve from its table [-]."""


@dataclass(frozen=True)
class VehicleModel:
    """A vehicle's symbolic model: named CasADi functions and the curves behind them.

    Attributes
    ----------
    params : VehicleParams
    torque_curve : SmoothCurve
        Smoothed full-load torque [N·m] over engine speed [rad/s].
    converter_curve : SmoothCurve or None
        Smoothed torque ratio over speed ratio, for a torque-converter launch.
    ode : casadi.Function
        ``(x, u, d, overall_ratio, shift_factor) -> xdot``: the plant with a discrete gear,
        ``overall_ratio`` being that gear's gearbox ratio times its final drive
        (:attr:`speedmpc.models.params.Driveline.overall_ratios`).
    outputs : casadi.Function
        ``(x, u, d, overall_ratio, shift_factor, gear_number) -> OUTPUT_NAMES``.
    ode_smooth : casadi.Function
        ``(x, u, d) -> xdot`` with the smooth symbolic gear logic (for optimisation).
    outputs_smooth : casadi.Function
        ``(x, u, d) -> OUTPUT_NAMES`` with the smooth gear logic (``gear`` fractional).
    ode_predict : casadi.Function
        ``(x, u, d, schedule_throttle, engaged_gear) -> xdot``: smooth gear logic anchored
        at the engaged gear, shift speeds at a given throttle (how a controller predicts the
        plant without making the gear a function of its own decision variables).
    outputs_predict : casadi.Function
        ``(x, u, d, schedule_throttle, engaged_gear) -> OUTPUT_NAMES``, likewise.
    """

    params: VehicleParams
    torque_curve: SmoothCurve
    converter_curve: SmoothCurve | None
    ode: ca.Function
    outputs: ca.Function
    ode_smooth: ca.Function
    outputs_smooth: ca.Function
    ode_predict: ca.Function
    outputs_predict: ca.Function
    state_names: tuple[str, ...] = STATE_NAMES
    input_names: tuple[str, ...] = INPUT_NAMES
    disturbance_names: tuple[str, ...] = DISTURBANCE_NAMES
    output_names: tuple[str, ...] = OUTPUT_NAMES

    def full_load_torque(self, engine_speed):
        """Numerical full-load torque [N·m] at engine speeds [rad/s] (0 above cut-off)."""
        w = np.asarray(engine_speed, dtype=float)
        return np.where(w < self.params.engine.cutoff_speed, self.torque_curve(w), 0.0)


def fit_torque_curve(params: VehicleParams) -> SmoothCurve:
    """Smoothed full-load curve, pinned to 0 N·m at the cut-off speed."""
    e = params.engine
    return fit_smooth_curve(e.curve_speeds, e.curve_torques, e.max_fit_deviation, pinned=(len(e.curve_speeds) - 1,))


def undriven_wheel_inertia(params: VehicleParams) -> float:
    """Inertia of the undriven wheels [kg·m²]: ``tyres.undriven_inertia_fraction`` of all wheels'.

    Without that field: none with all-wheel drive, else half (alike wheels on two axles, one
    driven); a vehicle with more undriven wheels (a truck's front and tag axles) states its share.
    """
    return params.tyres.undriven_inertia_share * params.tyres.wheel_inertia


def _forces(
    p: VehicleParams, torque: SmoothCurve, converter: SmoothCurve | None, x, u, d, overall, shift_factor,
    select_piece: bool = False,
):
    """All model quantities as CasADi expressions; returns ``(xdot, outputs_dict)``.

    ``overall`` is the overall ratio of the engaged gear (gearbox times final drive).

    ``select_piece`` is passed to :meth:`SmoothCurve.symbolic` (the form that is cheaper to
    differentiate, the same values).
    """
    body, tyres, dl, eng, lau = p.body, p.tyres, p.driveline, p.engine, p.launch
    v, load = x[1], x[2]
    throttle, brake = u[0], u[1]
    grade, headwind, payload = d[0], d[1], d[2]
    mass = body.mass + payload
    r = tyres.radius

    input_speed = v * overall * (1.0 / r)
    # The launch device slips only while the vehicle starts: above the road speed at which
    # the start gear reaches the launch speed it is closed (clutch engaged, converter locked
    # up), and a lugging engine in a high gear is floored at idle only.
    lock_speed = lau.launch_speed * r / dl.overall_ratios[lau.start_gear - 1]
    launching = smooth_step((1.2 * lock_speed - v) * (1.0 / (0.05 * lock_speed)))
    launch_speed = eng.idle_speed + launching * throttle * (lau.launch_speed - eng.idle_speed)
    slip_width = 0.05 * eng.idle_speed
    engine_speed, coupled = smooth_max_and_step(input_speed, launch_speed, slip_width)

    full_load = ca.if_else(engine_speed < eng.cutoff_speed, torque.symbolic(engine_speed, select_piece), 0.0)
    friction_slope = (eng.friction_torque_cutoff - eng.friction_torque_idle) / (eng.cutoff_speed - eng.idle_speed)
    friction = eng.friction_torque_idle + friction_slope * (engine_speed - eng.idle_speed)
    engine_torque = load * full_load - (1.0 - load) * coupled * friction
    if converter is not None:
        # The lock-up clutch closes once the converter stops slipping: ratio 1 when coupled.
        torque_ratio = coupled + (1.0 - coupled) * converter.symbolic(input_speed / engine_speed, select_piece)
    else:
        torque_ratio = 1.0
    drive_force = shift_factor * (dl.efficiency / r) * overall * torque_ratio * engine_torque

    normal = mass * GRAVITY * ca.cos(grade)
    air_speed = v + headwind
    aero = 0.5 * AIR_DENSITY * body.drag_coefficient * body.frontal_area * air_speed * ca.sqrt(air_speed**2 + 1e-4)
    fade = 2.0 * smooth_step(2.0 * v / STANDSTILL_SPEED) - 1.0  # tanh(v / v₀)
    rolling = body.rolling_coefficient * normal * fade
    grade_force = mass * GRAVITY * ca.sin(grade)
    transfer = {"all": 0.0, "rear": body.cg_height / body.wheelbase, "front": -body.cg_height / body.wheelbase}[
        tyres.driven_axle
    ]
    mu = tyres.friction_coefficient
    # Driven-axle load with the load transfer of the acceleration that the limit itself gives.
    static_driven = tyres.driven_load_fraction * normal
    limit = positive_part(mu * (static_driven - transfer * (aero + rolling + grade_force)) / (1.0 - mu * transfer))
    force_width = 0.01 * mu * body.mass * GRAVITY
    clamp = brake * p.brakes.max_force
    held = smooth_min(clamp, mu * normal, force_width)
    brake_force = held * fade
    # The brakes act with the static load shares. The part of the driven wheels' brake torque
    # beyond what their tyres pass to the road does not vanish: it acts against the drive
    # torque on the same wheels and absorbs up to all of it (the wheels then stay locked).
    # Exactly zero unless the pedal asks for more than the tyres give (relative smoothing).
    driven_excess = tyres.driven_load_fraction * (clamp - held) * fade
    absorbed = positive_part(
        smooth_min(driven_excess, positive_part(drive_force), 0.01 * driven_excess + 1e-9 * force_width)
    )

    # With grip the drive force accelerates the vehicle, all wheels and the coupled engine;
    # with the driven tyres at their limit they slip, and the engine and the driven wheels no
    # longer load the vehicle: the limit accelerates the vehicle and the undriven wheels.
    resistance = aero + rolling + grade_force + brake_force
    grip_mass = mass + tyres.wheel_inertia / r**2 + coupled * dl.engine_inertia * (overall / r) ** 2
    vehicle_mass = mass + undriven_wheel_inertia(p) / r**2
    grip_accel = (drive_force - absorbed - resistance) / grip_mass
    # Slipping (spinning) driven wheels pass the limit forward whatever their brakes hold:
    # this branch is the smaller one only when the drive exceeds the driven brakes and the limit.
    undriven_brake = (1.0 - tyres.driven_load_fraction) * brake_force
    slip_accel = (limit - aero - rolling - grade_force - undriven_brake) / vehicle_mass
    accel = smooth_min(grip_accel, slip_accel, force_width / vehicle_mass)
    traction = vehicle_mass * accel + resistance
    accel = ca.if_else(ca.logic_and(v <= 0, accel < 0), 0.0, accel)
    load_rate = (shift_factor * throttle - load) * (1.0 / eng.torque_time_constant)
    xdot = ca.vertcat(v, accel, load_rate)

    indicated_torque = load * (full_load + friction)
    if p.fuel.model == "bsfc_map":
        fuel_rate = map_fuel_rate(p.fuel, engine_speed, indicated_torque, friction)
    else:
        fuel_rate = indicated_torque * engine_speed / p.fuel.indicated_efficiency / p.fuel.lower_heating_value
        fuel_rate += p.fuel.idle_fuel_rate
    outputs = {
        "engine_speed": engine_speed,
        "engine_torque": engine_torque,
        "traction_force": traction,
        "traction_limit": limit,
        "aero_force": aero,
        "rolling_force": rolling,
        "grade_force": grade_force,
        "brake_force": brake_force,
        "wheel_power": traction * v,
        "fuel_rate": fuel_rate,
        "acceleration": accel,
        "effective_mass": vehicle_mass,
    }
    return xdot, outputs


def build_vehicle(params: VehicleParams) -> VehicleModel:
    """Build the CasADi model of a vehicle and check it at a test point.

    Parameters
    ----------
    params : VehicleParams

    Returns
    -------
    VehicleModel
    """
    torque = fit_torque_curve(params)
    converter = None
    if params.launch.device == "torque_converter":
        converter = fit_smooth_curve(params.launch.speed_ratio, params.launch.torque_ratio, TC_FIT_DEVIATION)

    x = ca.SX.sym("x", len(STATE_NAMES))
    u = ca.SX.sym("u", len(INPUT_NAMES))
    d = ca.SX.sym("d", len(DISTURBANCE_NAMES))
    ratio = ca.SX.sym("overall_ratio")
    shift = ca.SX.sym("shift_factor")
    gear = ca.SX.sym("gear")

    xdot, out = _forces(params, torque, converter, x, u, d, ratio, shift)
    ode = ca.Function(
        "ode", [x, u, d, ratio, shift], [xdot], ["x", "u", "d", "overall_ratio", "shift_factor"], ["xdot"]
    )
    outputs = ca.Function(
        "outputs",
        [x, u, d, ratio, shift, gear],
        [gear] + [out[k] for k in OUTPUT_NAMES[1:]],
        ["x", "u", "d", "overall_ratio", "shift_factor", "gear_number"],
        list(OUTPUT_NAMES),
    )
    ode_smooth, outputs_smooth = _smooth_functions(
        params, torque, converter, "smooth", [x, u, d], ["x", "u", "d"], smooth_gear(params, x[1], u[0])
    )
    schedule_throttle, engaged = ca.SX.sym("schedule_throttle"), ca.SX.sym("engaged_gear")
    ode_predict, outputs_predict = _smooth_functions(
        params,
        torque,
        converter,
        "predict",
        [x, u, d, schedule_throttle, engaged],
        ["x", "u", "d", "schedule_throttle", "engaged_gear"],
        smooth_gear(params, x[1], schedule_throttle, engaged, PREDICTION_SHIFT_WIDTH),
        select_piece=True,  # the controller differentiates this form
    )
    model = VehicleModel(
        params, torque, converter, ode, outputs, ode_smooth, outputs_smooth, ode_predict, outputs_predict
    )
    _check_test_point(model)
    return model


def _smooth_functions(params, torque, converter, suffix, inputs, names, gear_logic, select_piece=False):
    """``ode_<suffix>`` and ``outputs_<suffix>`` with a smooth gear logic ``(ratio, gear)``."""
    x, u, d = inputs[0], inputs[1], inputs[2]
    ratio, gear_number = gear_logic
    xdot, out = _forces(params, torque, converter, x, u, d, ratio, 1.0, select_piece)
    ode = ca.Function(f"ode_{suffix}", inputs, [xdot], names, ["xdot"])
    outputs = ca.Function(
        f"outputs_{suffix}", inputs, [gear_number] + [out[k] for k in OUTPUT_NAMES[1:]], names, list(OUTPUT_NAMES)
    )
    return ode, outputs


def _check_test_point(model: VehicleModel) -> None:
    """Evaluate the model once at 20 m/s, half throttle, and insist on finite numbers."""
    p = model.params
    x0 = [0.0, 20.0, 0.5]
    u0 = [0.5, 0.0]
    d0 = [0.0, 0.0, 0.0]
    values = [
        model.ode(x0, u0, d0, p.driveline.overall_ratios[-1], 1.0),
        model.ode_smooth(x0, u0, d0),
        model.ode_predict(x0, u0, d0, 0.5, p.n_gears),
    ]
    if not all(np.all(np.isfinite(np.array(v))) for v in values):
        raise ValueError(f"build_vehicle: model of '{p.name}' gives non-finite values at a test point")
