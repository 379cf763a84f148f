"""The CasADi model equals a straightforward NumPy/SciPy evaluation of its formulas.

The symbolic model is written for speed (logistic steps from one exponential, one
exponential shared by the engine-speed softplus and the coupling step, ``max`` as
``(z + |z|) / 2``). The reference here is written the plain way: piecewise curves by
``scipy.interpolate.PPoly``, steps as ``(1 + tanh(z / 2)) / 2``, softplus as
``numpy.logaddexp``, the gear logic as a sum of tanh steps. Both must agree to rounding at
many points over the whole operating range.
"""

import casadi as ca
import numpy as np
import pytest
from scipy.interpolate import PPoly
from scipy.special import expit

from speedmpc.models.constants import AIR_DENSITY, GRAVITY
from speedmpc.models.dynamics import OUTPUT_NAMES, PREDICTION_SHIFT_WIDTH, STANDSTILL_SPEED
from speedmpc.models.gears import BAND_SHARPNESS, band_speeds
from speedmpc.models.smoothing import smooth_max_and_step, smooth_step, softplus, softplus_and_step

VEHICLES = ["car", "thesis_car", "truck"]
CURVE_TOLERANCE = 1e-14
"""Largest |symbolic - piecewise| of a curve, as a share of its largest |value|."""
MODEL_TOLERANCE = 1e-12
"""Largest |model - reference| of every model function, as a share of |reference| plus the
largest |reference| of that output over the test points (the floor for values crossing zero)."""


def _curve_function(curve):
    x = ca.SX.sym("x")
    return ca.Function("curve", [x], [curve.symbolic(x)])


def _piecewise(curve, x):
    b = curve.breakpoints
    return PPoly(curve.coefficients, b)(np.clip(x, b[0], b[-1]))


def _curve_points(curve):
    b = curve.breakpoints
    inner = np.concatenate([np.linspace(lo, hi, 200) for lo, hi in zip(b[:-1], b[1:])])
    span = b[-1] - b[0]
    return np.concatenate([inner, b, b[0] - [span, 1e-9], b[-1] + [1e-9, span]])


def _assert_curve_matches(curve):
    x = _curve_points(curve)
    symbolic = np.array(_curve_function(curve).map(x.size)(x)).ravel()
    reference = _piecewise(curve, x)
    assert np.max(np.abs(symbolic - reference)) <= CURVE_TOLERANCE * np.max(np.abs(reference))


@pytest.mark.parametrize("name", VEHICLES)
def test_symbolic_curves_equal_piecewise_evaluation(name, request):
    model = request.getfixturevalue(name)
    _assert_curve_matches(model.torque_curve)
    if model.converter_curve is not None:
        _assert_curve_matches(model.converter_curve)


def _step(z):
    return 0.5 * (1.0 + np.tanh(0.5 * z))


def _softplus(z):
    return np.logaddexp(0.0, z)


def _smooth_gear(p, speed, throttle, engaged=None, min_width=0.0):
    ratios = p.driveline.overall_ratios
    k0 = p.launch.start_gear
    ratio, gear = np.full_like(speed, ratios[k0 - 1]), np.full_like(speed, float(k0))
    for j, (v_down, v_up) in enumerate(band_speeds(p, throttle)):
        k = k0 + j
        centre = 0.5 * (v_down + v_up) if engaged is None else np.where(engaged <= k, v_up, v_down)
        width = np.maximum((v_up - v_down) / BAND_SHARPNESS, min_width * 0.5 * (v_up + v_down))
        step = 0.5 * (1.0 + np.tanh((speed - centre) / width))
        ratio, gear = ratio + (ratios[k] - ratios[k - 1]) * step, gear + step
    return ratio, gear


def _reference(model, x, u, d, ratio, shift):
    """The model's forces, the plain way; arrays of points in, dict of arrays out."""
    p = model.params
    body, tyres, dl, eng, lau = p.body, p.tyres, p.driveline, p.engine, p.launch
    v, load = x[1], x[2]
    throttle, brake = u
    grade, headwind, payload = d
    mass, r = body.mass + payload, tyres.radius
    overall = ratio
    input_speed = v * overall / r
    lock_speed = lau.launch_speed * r / dl.overall_ratios[lau.start_gear - 1]
    launching = 1.0 - _step((v - 1.2 * lock_speed) / (0.05 * lock_speed))
    launch_speed = eng.idle_speed + launching * throttle * (lau.launch_speed - eng.idle_speed)
    slip_width = 0.05 * eng.idle_speed
    engine_speed = launch_speed + slip_width * _softplus((input_speed - launch_speed) / slip_width)
    coupled = _step((input_speed - launch_speed) / slip_width)
    full_load = np.where(engine_speed < eng.cutoff_speed, _piecewise(model.torque_curve, engine_speed), 0.0)
    friction = eng.friction_torque_idle + (eng.friction_torque_cutoff - eng.friction_torque_idle) * (
        engine_speed - eng.idle_speed) / (eng.cutoff_speed - eng.idle_speed)
    engine_torque = load * full_load - (1.0 - load) * coupled * friction
    torque_ratio = 1.0
    if model.converter_curve is not None:
        torque_ratio = coupled + (1.0 - coupled) * _piecewise(model.converter_curve, input_speed / engine_speed)
    drive = shift * dl.efficiency * overall * torque_ratio * engine_torque / r
    normal = mass * GRAVITY * np.cos(grade)
    air = v + headwind
    aero = 0.5 * AIR_DENSITY * body.drag_coefficient * body.frontal_area * air * np.sqrt(air**2 + 1e-4)
    fade = np.tanh(v / STANDSTILL_SPEED)
    rolling = body.rolling_coefficient * normal * fade
    grade_force = mass * GRAVITY * np.sin(grade)
    transfer = {"all": 0.0, "rear": 1.0, "front": -1.0}[tyres.driven_axle] * body.cg_height / body.wheelbase
    mu = tyres.friction_coefficient
    limit = np.maximum(mu * (tyres.driven_load_fraction * normal - transfer * (aero + rolling + grade_force))
                       / (1.0 - mu * transfer), 0.0)
    width = 0.01 * mu * body.mass * GRAVITY
    braking = brake * p.brakes.max_force
    held = braking - width * _softplus((braking - mu * normal) / width)
    brake_force = held * fade
    excess = tyres.driven_load_fraction * (braking - held) * fade  # the driven clamp beyond the tyres
    absorbed_width = 0.01 * excess + 1e-9 * width  # it acts against the drive on the same wheels
    absorbed = np.maximum(excess - absorbed_width * _softplus((excess - np.maximum(drive, 0.0)) / absorbed_width), 0.0)
    resistance = aero + rolling + grade_force + brake_force
    grip_mass = mass + tyres.wheel_inertia / r**2 + coupled * dl.engine_inertia * (overall / r) ** 2
    undriven = tyres.undriven_inertia_share * tyres.wheel_inertia
    vehicle_mass = mass + undriven / r**2
    grip = (drive - absorbed - resistance) / grip_mass
    slip = (limit - aero - rolling - grade_force - (1.0 - tyres.driven_load_fraction) * brake_force) / vehicle_mass
    accel_width = width / vehicle_mass
    accel = grip - accel_width * _softplus((grip - slip) / accel_width)
    traction = vehicle_mass * accel + resistance
    accel = np.where((v <= 0) & (accel < 0), 0.0, accel)
    fuel_power = load * (full_load + friction) * engine_speed / p.fuel.indicated_efficiency
    return {
        "xdot": np.vstack([v, accel, (shift * throttle - load) / eng.torque_time_constant]),
        "engine_speed": engine_speed, "engine_torque": engine_torque, "traction_force": traction,
        "traction_limit": limit, "aero_force": aero, "rolling_force": rolling, "grade_force": grade_force,
        "brake_force": brake_force, "wheel_power": traction * v,
        "fuel_rate": fuel_power / p.fuel.lower_heating_value + p.fuel.idle_fuel_rate,
        "acceleration": accel, "effective_mass": vehicle_mass,
    }


def _points(model, n=600):
    """Test points over the operating range, with the launch, standstill and shift regions dense."""
    p = model.params
    rng = np.random.default_rng(11)
    top = 1.1 * p.engine.cutoff_speed * p.tyres.radius / (p.driveline.gear_ratios[-1] * p.driveline.final_drive)
    lock = p.launch.launch_speed * p.tyres.radius / (p.driveline.gear_ratios[p.launch.start_gear - 1]
                                                      * p.driveline.final_drive)
    throttle = rng.uniform(0.0, 1.0, n)
    centres = np.array([0.5 * (a + b) for a, b in band_speeds(p, 0.5)])
    speed = np.concatenate([
        rng.uniform(0.0, top, n // 3), rng.uniform(0.0, 0.3, n // 6), rng.uniform(0.5, 2.0, n // 6) * lock,
        rng.choice(centres, n - n // 3 - 2 * (n // 6)) * rng.uniform(0.97, 1.03, n - n // 3 - 2 * (n // 6)),
    ])
    speed[:5] = [0.0, 0.0, 1e-3, -1e-3, top]
    x = np.vstack([np.zeros(n), speed, rng.uniform(0.0, 1.0, n)])
    u = np.vstack([throttle, np.where(rng.uniform(size=n) < 0.7, 0.0, rng.uniform(0.0, 1.0, n))])
    d = np.vstack([rng.uniform(-0.1, 0.1, n), rng.uniform(-10.0, 15.0, n), rng.uniform(0.0, 0.3, n) * p.body.mass])
    return x, u, d


def _assert_close(actual, reference, what):
    actual, reference = np.asarray(actual, dtype=float), np.asarray(reference, dtype=float)
    floor = np.max(np.abs(reference), axis=-1, keepdims=True)
    error = np.abs(actual - reference) / (np.abs(reference) + floor)
    assert np.all(np.isfinite(actual)), what
    assert np.max(error) <= MODEL_TOLERANCE, f"{what}: {np.max(error):.2e}"


def _check_outputs(values, reference, label):
    for name, value in zip(OUTPUT_NAMES[1:], values[1:]):
        _assert_close(np.array(value).ravel(), reference[name], f"{label} {name}")


@pytest.mark.parametrize("name", VEHICLES)
def test_discrete_gear_model_equals_reference(name, request):
    model = request.getfixturevalue(name)
    x, u, d = _points(model)
    n = x.shape[1]
    ratios = np.array(model.params.driveline.overall_ratios)
    gear = np.random.default_rng(5).integers(1, len(ratios) + 1, n)
    shift = np.where(np.arange(n) % 4 == 0, model.params.shifting.shift_torque_factor, 1.0)
    reference = _reference(model, x, u, d, ratios[gear - 1], shift)
    _assert_close(model.ode.map(n)(x, u, d, ratios[gear - 1], shift), reference["xdot"], "ode")
    _check_outputs(model.outputs.map(n)(x, u, d, ratios[gear - 1], shift, gear), reference, "outputs")


@pytest.mark.parametrize("name", VEHICLES)
def test_smooth_gear_model_equals_reference(name, request):
    model = request.getfixturevalue(name)
    x, u, d = _points(model)
    n = x.shape[1]
    ratio, gear = _smooth_gear(model.params, x[1], u[0])
    reference = _reference(model, x, u, d, ratio, 1.0)
    _assert_close(model.ode_smooth.map(n)(x, u, d), reference["xdot"], "ode_smooth")
    values = model.outputs_smooth.map(n)(x, u, d)
    _assert_close(np.array(values[0]).ravel(), gear, "outputs_smooth gear")
    _check_outputs(values, reference, "outputs_smooth")


@pytest.mark.parametrize("name", VEHICLES)
def test_prediction_model_equals_reference(name, request):
    model = request.getfixturevalue(name)
    p = model.params
    x, u, d = _points(model)
    n = x.shape[1]
    rng = np.random.default_rng(7)
    schedule = rng.uniform(0.0, 1.0, n)
    engaged = rng.integers(p.launch.start_gear, p.n_gears + 1, n).astype(float)
    ratio, gear = _smooth_gear(p, x[1], schedule, engaged, PREDICTION_SHIFT_WIDTH)
    reference = _reference(model, x, u, d, ratio, 1.0)
    _assert_close(model.ode_predict.map(n)(x, u, d, schedule, engaged), reference["xdot"], "ode_predict")
    values = model.outputs_predict.map(n)(x, u, d, schedule, engaged)
    _assert_close(np.array(values[0]).ravel(), gear, "outputs_predict gear")
    _check_outputs(values, reference, "outputs_predict")


def test_smooth_functions_and_their_derivatives_stay_finite_for_extreme_arguments():
    z = ca.SX.sym("z")
    values = ca.vertcat(smooth_step(z), softplus(z), *softplus_and_step(z), *smooth_max_and_step(z, 1.0, 0.5))
    f = ca.Function("f", [z], [values, ca.jacobian(values, z)])
    points = np.array([-1e300, -1e4, -800.0, -40.0, -1e-3, 0.0, 1e-3, 40.0, 800.0, 1e4])
    value, slope = (np.array(v) for v in f.map(points.size)(points))
    assert np.all(np.isfinite(slope))
    assert np.all(np.isfinite(value[:, 1:]))  # softplus of -1e300 is 0, of 1e4 is 1e4
    np.testing.assert_allclose(value[0], expit(points), rtol=1e-15, atol=1e-300)  # (1 + tanh) / 2 cancels
    np.testing.assert_allclose(value[1], _softplus(points), rtol=1e-15, atol=1e-300)
