"""Physics of the plant against hand-written road-load formulas and energy conservation."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from speedmpc.models.constants import AIR_DENSITY, GRAVITY, KMH
from speedmpc.models.simulate import Profile, simulate
from speedmpc.models.trim import cruise_point


def road_load(params, v, grade=0.0, headwind=0.0, payload=0.0):
    """Aero + rolling + grade force [N], written out from docs/physics.md (independent of the model code)."""
    b = params.body
    m = b.mass + payload
    aero = 0.5 * AIR_DENSITY * b.drag_coefficient * b.frontal_area * (v + headwind) * abs(v + headwind)
    return aero + b.rolling_coefficient * m * GRAVITY * math.cos(grade) + m * GRAVITY * math.sin(grade)


def test_named_inputs_and_outputs(car):
    assert car.ode.name_in() == ["x", "u", "d", "overall_ratio", "shift_factor"]
    assert car.ode.name_out() == ["xdot"]
    assert car.ode_smooth.name_in() == ["x", "u", "d"]
    assert "fuel_rate" in car.outputs.name_out() and "gear" in car.outputs_smooth.name_out()


@pytest.mark.parametrize("name", ["car", "truck"])
@pytest.mark.parametrize("speed_kmh, grade_pct, wind", [(50, 0, 0), (90, 0, 5), (120, 0, -3), (70, 2, 0)])
def test_constant_speed_traction_equals_sum_of_resistances(name, speed_kmh, grade_pct, wind, request):
    model = request.getfixturevalue(name)
    v, grade = speed_kmh * KMH, math.atan(grade_pct / 100)
    op = cruise_point(model, v, grade=grade, headwind=wind)
    ratio = model.params.driveline.overall_ratios[op.gear - 1]
    out = dict(
        zip(
            model.outputs.name_out(),
            model.outputs([0, v, op.load], [op.load, 0], [grade, wind, 0], ratio, 1.0, op.gear),
        )
    )
    traction = float(out["traction_force"])
    expected = road_load(model.params, v, grade, wind)
    # the model smooths |v + v_w| with a 0.01 m/s width: 3e-7 relative at 50 km/h
    assert traction == pytest.approx(expected, rel=1e-6)
    assert abs(float(out["acceleration"])) < 1e-9


@pytest.mark.parametrize("name", ["car", "truck"])
def test_coasting_deceleration_equals_road_load_formula(name, request):
    model = request.getfixturevalue(name)
    p = model.params
    gear = p.n_gears
    ratio = p.driveline.gear_ratios[gear - 1] * p.driveline.final_drive
    r, e = p.tyres.radius, p.engine
    m_eff = p.body.mass + p.tyres.wheel_inertia / r**2 + p.driveline.engine_inertia * (ratio / r) ** 2

    def friction(w):
        return e.friction_torque_idle + (e.friction_torque_cutoff - e.friction_torque_idle) * (w - e.idle_speed) / (
            e.cutoff_speed - e.idle_speed
        )

    def decel(v):
        engine_brake = p.driveline.efficiency * ratio * friction(v * ratio / r) / r
        return -(road_load(p, v) + engine_brake) / m_eff

    v0 = 100 * KMH
    run = simulate(model, 10.0, throttle=0.0, speed0=v0, load0=0.0, fixed_gear=gear, method="cvodes", tolerance=1e-12)
    np.testing.assert_allclose(run.a, [decel(v) for v in run.v], rtol=1e-6)
    ref = solve_ivp(lambda t, y: [decel(y[0])], (0, 10.0), [v0], t_eval=run.t, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(run.v, ref.y[0], atol=1e-6)


@pytest.mark.parametrize("name, gear, speed0", [("car", 4, 20.0), ("truck", 10, 15.0)])
def test_energy_balance_over_a_hilly_run(name, gear, speed0, request):
    model = request.getfixturevalue(name)
    p = model.params
    grade = Profile((0.0, 50.0, 300.0, 350.0), (0.0, math.atan(0.04), math.atan(0.04), math.atan(-0.03)))
    wind = Profile((0.0, 10.0), (0.0, 6.0))
    run = simulate(
        model,
        25.0,
        throttle=lambda t: 0.9 if t < 12 else 0.2,
        speed0=speed0,
        load0=0.3,
        fixed_gear=gear,
        grade=grade,
        wind=wind,
        dt=0.005,
        method="rk",
    )
    o, t, v = run.outputs, run.t, run.v
    m_eff = o["effective_mass"]
    assert np.ptp(m_eff) < 1e-4 * m_eff[0]  # coupled driveline throughout: constant inertia
    wheel_work = np.trapezoid(o["traction_force"] * v, t)
    kinetic = 0.5 * m_eff[0] * (v[-1] ** 2 - v[0] ** 2)
    height = np.trapezoid(np.sin(grade(run.s)) * v, t)
    potential = p.body.mass * GRAVITY * height
    losses = np.trapezoid((o["aero_force"] + o["rolling_force"]) * v, t)
    assert abs(wheel_work - (kinetic + potential + losses)) < 0.01 * abs(wheel_work)
    climbed = np.max(np.concatenate([[0.0], np.cumsum(np.sin(grade(run.s[:-1])) * np.diff(run.s))]))
    assert climbed > 5.0  # the run really went over a hill


@pytest.mark.parametrize("name", ["car", "truck"])
def test_starts_from_standstill_and_never_rolls_backwards(name, request):
    model = request.getfixturevalue(name)
    launch = simulate(model, 8.0, throttle=1.0, load0=0.0)
    assert launch.time_to_speed(20 * KMH) < 8.0
    assert np.all(launch.outputs["engine_speed"] >= model.params.engine.idle_speed - 1e-9)
    stop = simulate(model, 20.0, throttle=0.0, brake=lambda t: 0.5, speed0=15.0, load0=0.0)
    assert np.all(stop.v >= 0) and stop.v[-1] < 0.05
    hill = simulate(model, 5.0, throttle=0.0, speed0=0.0, load0=0.0, grade=Profile.constant(math.atan(0.08)))
    assert np.all(hill.v == 0.0) and np.all(hill.s == 0.0)


def test_traction_respects_the_tyre_friction_limit(truck):
    run = simulate(truck, 3.0, throttle=1.0, load0=1.0)
    o = run.outputs
    assert np.all(o["traction_force"] <= o["traction_limit"] + 1e-6)
    # with all 50 % static rear load and load transfer the limit exceeds mu * static rear load
    static = truck.params.tyres.friction_coefficient * 0.5 * truck.params.body.mass * GRAVITY
    assert o["traction_limit"][10] > static


def test_payload_slows_the_truck(truck):
    light = simulate(truck, 40.0, throttle=1.0, load0=0.0, stop_speed=60 * KMH)
    heavy = simulate(truck, 120.0, throttle=1.0, load0=0.0, payload=20000.0, stop_speed=60 * KMH)
    assert heavy.time_to_speed(60 * KMH) > 1.5 * light.time_to_speed(60 * KMH)


def test_fuel_rate_is_idle_at_zero_load_and_grows_with_power(car):
    idle = car.params.fuel.idle_fuel_rate
    ratio = car.params.driveline.overall_ratios[5]
    names = car.outputs.name_out()
    low = dict(zip(names, car.outputs([0, 25, 0.0], [0, 0], [0, 0, 0], ratio, 1.0, 6)))
    high = dict(zip(names, car.outputs([0, 25, 0.8], [0.8, 0], [0, 0, 0], ratio, 1.0, 6)))
    assert float(low["fuel_rate"]) == pytest.approx(idle)
    assert float(high["fuel_rate"]) > 10 * idle


# ---------------------------------------------------------------- driving against the brakes


@pytest.mark.parametrize("mu", [0.1, 0.3, 0.8])
def test_full_brake_decelerates_at_least_as_the_undriven_brakes_for_any_throttle(mu):
    """Where the driven brakes hold the drive torque, the driven tyres cannot push forward."""
    from speedmpc.models.dynamics import OUTPUT_NAMES, build_vehicle  # noqa: PLC0415
    from speedmpc.models.vehicle_file import load_vehicle  # noqa: PLC0415

    p = load_vehicle("car").with_changes(tyres={"friction_coefficient": mu})
    model = build_vehicle(p)
    f = p.tyres.driven_load_fraction
    for gear in range(1, p.n_gears + 1):
        ratio = p.driveline.overall_ratios[gear - 1]
        for load in np.linspace(0.0, 1.0, 11):
            out = dict(zip(OUTPUT_NAMES, model.outputs([0, 10.0, load], [load, 1.0], [0, 0, 0], ratio, 1.0, gear)))
            drive = float(out["engine_torque"]) * p.driveline.efficiency * ratio / p.tyres.radius
            if drive > f * p.brakes.max_force:
                continue  # the engine overpowers the driven brakes (first gear at full load)
            roads = float(out["aero_force"] + out["rolling_force"]) + (1 - f) * float(out["brake_force"])
            heaviest = p.body.mass + p.tyres.wheel_inertia / p.tyres.radius**2 + p.driveline.engine_inertia * (
                ratio / p.tyres.radius
            ) ** 2
            assert float(out["acceleration"]) <= -roads / heaviest + 1e-9, (gear, load)


def test_driving_against_the_brakes_on_ice_does_not_accelerate(car):
    """The car at 10 m/s, full brake, mu = 0.1: no throttle makes it accelerate."""
    from speedmpc.models.dynamics import build_vehicle  # noqa: PLC0415

    p = car.params.with_changes(tyres={"friction_coefficient": 0.1})
    model = build_vehicle(p)
    for gear in (2, 3):
        ratio = p.driveline.overall_ratios[gear - 1]
        accel = [float(model.ode([0, 10.0, x], [x, 1.0], [0, 0, 0], ratio, 1.0)[1]) for x in (0.0, 0.5, 1.0)]
        assert max(accel) < -0.9  # about mu g = 0.98 m/s² (tyres at their limit) plus drag


# ---------------------------------------------------------------- two final drives


def test_two_final_drives_give_each_gears_top_and_engine_speed(car, tmp_path):
    """A dual-clutch car: speed at an engine speed is r w / (i_g i_f) with each gear's own final drive."""
    from speedmpc.models.dynamics import OUTPUT_NAMES, build_vehicle  # noqa: PLC0415
    from speedmpc.models.gears import band_speeds, gearbox_input_speed  # noqa: PLC0415
    from speedmpc.models.trim import top_speed  # noqa: PLC0415

    drives = (2.77,) * 6 + (2.5, 2.5)
    p = car.params.with_changes(driveline={"final_drive": drives})
    model = build_vehicle(p)
    r, g = p.tyres.radius, p.driveline.gear_ratios
    w = 3000 * 2 * np.pi / 60
    for gear in range(1, 9):
        v = r * w / (g[gear - 1] * drives[gear - 1])
        assert gearbox_input_speed(p, v, gear) == pytest.approx(w, rel=1e-12)
        values = model.outputs([0, v, 0.5], [0.5, 0], [0, 0, 0], p.driveline.overall_ratios[gear - 1], 1.0, gear)
        out = dict(zip(OUTPUT_NAMES, values))
        assert float(out["engine_speed"]) == pytest.approx(w, rel=1e-6)
    # the top gear's cut-off speed follows its own final drive: the top speed is where drag meets drive,
    # at most the cut-off road speed r w_cut / (i_8 i_f,8)
    cut_road = r * p.engine.cutoff_speed / (g[-1] * drives[-1])
    top = top_speed(model, 8)
    assert top <= cut_road + 1e-9
    assert top > top_speed(build_vehicle(car.params), 8) * 0.9
    # shift bands use the overall ratio of each gear
    up, down = p.shifting.upshift_speed[0], p.shifting.downshift_speed[0]
    v_down, v_up = band_speeds(p, 0.0)[-1]
    assert v_up == pytest.approx(up * r / (g[6] * 2.5), rel=1e-12)
    assert v_down == pytest.approx(down * r / (g[7] * 2.5), rel=1e-12)
    v_down, v_up = band_speeds(p, 0.0)[6 - p.launch.start_gear]  # 6 -> 7 across the two shafts
    assert v_up == pytest.approx(up * r / (g[5] * 2.77), rel=1e-12)
    assert v_down == pytest.approx(down * r / (g[6] * 2.5), rel=1e-12)


def test_undriven_inertia_share_follows_the_axle_layout(car, truck):
    from speedmpc.models.dynamics import undriven_wheel_inertia  # noqa: PLC0415

    assert undriven_wheel_inertia(car.params) == 0.0  # all-wheel drive
    assert undriven_wheel_inertia(truck.params) == pytest.approx(72.0 / 3, rel=1e-12)  # 2 of 6 wheels
    two_axles = truck.params.with_changes(tyres={"undriven_inertia_fraction": None})
    assert undriven_wheel_inertia(two_axles) == pytest.approx(36.0, rel=1e-12)
