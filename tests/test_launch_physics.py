"""Traction at the tyres' limit: the slipping driven wheels free the vehicle of the engine's inertia.

The expected accelerations are derived here by hand from the vehicle parameters (docs/physics.md,
Traction and Motion): with grip ``a = (F_e - R) / (m + J_w/r² + J_e (i_g i_f / r)²)``; at the
limit ``a = (μ N_driven - R) / (m + J_w,undriven / r²)``.
"""

import math
import re
from importlib.resources import files

import numpy as np
import pytest

from speedmpc.models.constants import KMH
from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.simulate import simulate
from speedmpc.models.vehicle_file import load_vehicle

G, RHO = 9.81, 1.225
GOLF = {
    "mass": "1300.0",
    "frontal_area": "2.19",
    "drag_coefficient": "0.29",
    "wheelbase": "2.637",
    "cg_height": "0.55",
    "radius": "0.3045",
    "wheel_inertia": "3.6",
    "driven_axle": '"front"',
    "driven_load_fraction": "0.61",
    "gear_ratios": "[3.765, 2.273, 1.531, 1.122, 0.855, 0.692, 0.578]",
    "final_drive": "4.437",
    "engine_inertia": "0.15",
    "curve_speeds": "[800, 1000, 1500, 2000, 2500, 3000, 3500, 5000, 6000, 6300, 6500]",
    "curve_torques": "[140, 170, 250, 250, 250, 250, 250, 210, 175, 120, 0]",
    "device": '"clutch"',
    "launch_speed": "2500",
    "upshift_speed": "[1600, 6000]",
    "downshift_speed": "[900, 3300]",
    "max_force": "14000.0",
}
"""A Golf VII 1.4 TSI-like car (FWD, 7-speed dual-clutch ratios, 250 N·m 1500-3500 rpm, 110 kW)."""


@pytest.fixture(scope="module")
def golf(tmp_path_factory):
    """The bundled car turned into a front-driven compact with a dry-clutch launch."""
    lines = []
    for line in files("speedmpc.models").joinpath("vehicles", "car.toml").read_text().splitlines():
        key = line.split("=", 1)[0].strip()
        if key in ("speed_ratio", "torque_ratio"):
            continue  # torque-converter tables, not allowed with a clutch
        if key in GOLF:
            line = re.sub(r'value = (\[[^\]]*\]|"[^"]*"|[^,]+)', "value = " + GOLF[key], line, count=1)
        lines.append(line)
    path = tmp_path_factory.mktemp("golf") / "golf.toml"
    path.write_text("\n".join(lines) + "\n")
    return build_vehicle(load_vehicle(str(path)))


def _outputs(model, speed, gear, load=1.0, brake=0.0):
    p = model.params
    ratio = p.driveline.overall_ratios[gear - 1]
    values = model.outputs([0.0, speed, load], [load, brake], [0.0, 0.0, 0.0], ratio, 1.0, gear)
    return {n: float(v) for n, v in zip(model.outputs.name_out(), values)}


def _road_loads(p, speed):
    aero = 0.5 * RHO * p.body.drag_coefficient * p.body.frontal_area * speed * math.sqrt(speed**2 + 1e-4)
    rolling = p.body.rolling_coefficient * p.body.mass * G * math.tanh(speed / 0.05)
    return aero, rolling


def test_golf_file_is_front_driven(golf):
    p = golf.params
    assert (p.tyres.driven_axle, p.launch.device, p.body.mass, p.n_gears) == ("front", "clutch", 1300.0, 7)


def test_acceleration_at_the_tyre_limit_by_hand(golf):
    p = golf.params
    speed = 10.0  # first gear, clutch closed, the engine at 3000 rpm: far more torque than the tyres pass
    o = _outputs(golf, speed, 1)
    aero, rolling = _road_loads(p, speed)
    kappa = -p.body.cg_height / p.body.wheelbase  # front drive: load moves off the driven axle
    mu = p.tyres.friction_coefficient
    limit = mu * (p.tyres.driven_load_fraction * p.body.mass * G - kappa * (aero + rolling)) / (1 - mu * kappa)
    vehicle_mass = p.body.mass + 0.5 * p.tyres.wheel_inertia / p.tyres.radius**2  # the rear wheels roll undriven
    expected = (limit - aero - rolling) / vehicle_mass
    assert o["acceleration"] == pytest.approx(expected, rel=1e-9)
    assert o["traction_force"] == pytest.approx(limit, rel=1e-9)
    assert o["traction_limit"] == pytest.approx(limit, rel=1e-12)
    assert o["effective_mass"] == pytest.approx(vehicle_mass, rel=1e-9)  # the smooth blend is exponentially close
    # with grip it would have been more: the engine really exceeds the tyres here
    overall = p.driveline.gear_ratios[0] * p.driveline.final_drive / p.tyres.radius
    drive = p.driveline.efficiency * overall * o["engine_torque"]
    grip_mass = p.body.mass + p.tyres.wheel_inertia / p.tyres.radius**2 + p.driveline.engine_inertia * overall**2
    assert (drive - aero - rolling) / grip_mass > 1.1 * expected


def test_all_wheel_drive_at_the_limit_accelerates_the_bare_mass(car):
    p = car.params
    speed = 8.0
    o = _outputs(car, speed, 1)
    aero, rolling = _road_loads(p, speed)
    expected = (p.tyres.friction_coefficient * p.body.mass * G - aero - rolling) / p.body.mass
    assert o["acceleration"] == pytest.approx(expected, rel=1e-6)  # 0.8 m/s² past the smoothed corner


@pytest.mark.parametrize("gear", [4, 5, 7])
def test_below_the_limit_the_engine_inertia_loads_the_vehicle(golf, gear):
    p = golf.params
    speed = 25.0
    o = _outputs(golf, speed, gear)
    aero, rolling = _road_loads(p, speed)
    overall = p.driveline.gear_ratios[gear - 1] * p.driveline.final_drive / p.tyres.radius
    drive = p.driveline.efficiency * overall * o["engine_torque"]
    grip_mass = p.body.mass + p.tyres.wheel_inertia / p.tyres.radius**2 + p.driveline.engine_inertia * overall**2
    assert drive < 0.8 * o["traction_limit"]
    assert o["acceleration"] == pytest.approx((drive - aero - rolling) / grip_mass, rel=1e-9)
    # the force at the road: what accelerates the vehicle and the undriven wheels against the road loads
    road = o["effective_mass"] * o["acceleration"] + aero + rolling
    assert o["traction_force"] == pytest.approx(road, rel=1e-9)
    assert o["traction_force"] < drive


def test_full_braking_is_unchanged_by_the_engine_inertia(truck):
    p = truck.params
    speed, gear = 3.0, 2  # a low gear with the clutch closed: 12.6 t of reflected engine inertia
    o = _outputs(truck, speed, gear, load=0.0, brake=1.0)
    aero, rolling = _road_loads(p, speed)
    overall = p.driveline.gear_ratios[gear - 1] * p.driveline.final_drive / p.tyres.radius
    drive = p.driveline.efficiency * overall * o["engine_torque"]
    grip_mass = p.body.mass + p.tyres.wheel_inertia / p.tyres.radius**2 + p.driveline.engine_inertia * overall**2
    assert o["brake_force"] > 0.99 * p.tyres.friction_coefficient * p.body.mass * G  # at the tyres' limit
    assert o["acceleration"] == pytest.approx((drive - aero - rolling - o["brake_force"]) / grip_mass, rel=1e-9)


@pytest.mark.parametrize("name", ["golf", "car", "truck"])
def test_outputs_are_one_force_balance(name, request):
    model = request.getfixturevalue(name)
    rng = np.random.default_rng(3)
    for _ in range(40):
        gear = int(rng.integers(model.params.launch.start_gear, model.params.n_gears + 1))
        o = _outputs(model, rng.uniform(0.5, 40.0), gear, load=rng.uniform(), brake=rng.choice([0.0, rng.uniform()]))
        resistance = o["aero_force"] + o["rolling_force"] + o["grade_force"] + o["brake_force"]
        assert o["acceleration"] == pytest.approx((o["traction_force"] - resistance) / o["effective_mass"], rel=1e-9,
                                                  abs=1e-9)
        if o["brake_force"] == 0.0:
            assert o["traction_force"] <= o["traction_limit"] + 1e-6


@pytest.mark.parametrize("name", ["golf", "car"])
def test_a_lower_gear_accelerates_at_least_as_hard_where_it_is_traction_limited(name, request):
    model = request.getfixturevalue(name)
    for speed in np.linspace(25, 35, 3) * KMH:  # first gear below its cut-off
        first, second = _outputs(model, speed, 1), _outputs(model, speed, 2)
        assert first["traction_force"] == pytest.approx(first["traction_limit"], rel=1e-3)  # first gear at the limit
        assert first["acceleration"] >= second["acceleration"] - 1e-9


def test_acceleration_does_not_drop_when_the_clutch_closes(golf):
    p = golf.params
    run = simulate(golf, 15.0, throttle=1.0, load0=0.0, stop_speed=100 * KMH)
    o = run.outputs
    first = o["gear"] == 1
    closed = np.flatnonzero(first & (o["engine_speed"] > p.launch.launch_speed * 1.02))
    assert closed.size, "the clutch closes in first gear"
    k = closed[0]  # the clutch has just closed
    before = o["acceleration"][k - int(0.2 / (run.t[1] - run.t[0]))]  # slipping, load built up
    after = o["acceleration"][k:closed[-1] + 1]  # first gear with the clutch closed
    assert o["traction_force"][k] == pytest.approx(o["traction_limit"][k], rel=1e-3)
    assert np.all(after >= before - 0.05)
    assert run.time_to_speed(100 * KMH) < 9.2
