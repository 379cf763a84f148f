"""The dynamic-programming fuel optimum against closed forms, the model it is built on, and grid halving."""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from speedmpc.models.constants import AIR_DENSITY, GRAVITY, KMH
from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.errors import SettingError
from speedmpc.models.gears import Gearbox
from speedmpc.models.vehicle_file import load_vehicle
from speedmpc.mpc.cli import build_parser, main
from speedmpc.mpc.eco.optimum import BackwardRecursion, OptimumSettings, StageCosts, fuel_optimum
from speedmpc.scenarios.routes import load_route, parse_route


def _route(grade_pct: float, length: float):
    return parse_route({"description": "d", "source": "s", "grade": [[0, grade_pct], [length, grade_pct]]})


@pytest.fixture(scope="module")
def truck():
    return build_vehicle(load_vehicle("truck"))


def test_on_a_level_road_without_aero_and_idle_fuel_constant_speed_is_optimal():
    # Fuel per metre is then (F_roll / eta + T_fric(w) i / r) / (eta_i LHV): increasing and convex in the
    # speed, so with the trip time of the set speed the set speed throughout is optimal (Jensen), in a
    # gear held throughout (free gears: the schedule's throttle-dependent bands would break the convexity).
    params = load_vehicle("car").with_changes(body={"drag_coefficient": 0.0}, fuel={"idle_fuel_rate": 0.0})
    model = build_vehicle(params)
    speed, length = 70 * KMH, 3000.0
    optimum = fuel_optimum(model, _route(0.0, length), OptimumSettings(speed, gears="free"))
    assert np.all(optimum.speed == pytest.approx(speed, abs=1e-12))
    assert optimum.trip_time == pytest.approx(length / speed, rel=1e-12)
    gear = int(optimum.gear[0])
    assert np.all(optimum.gear == gear)
    p = params
    ratio = p.driveline.overall_ratios[gear - 1]
    engine = ratio * speed / p.tyres.radius
    e = p.engine
    friction = e.friction_torque_idle + (e.friction_torque_cutoff - e.friction_torque_idle) * (
        engine - e.idle_speed
    ) / (e.cutoff_speed - e.idle_speed)
    rolling = p.body.rolling_coefficient * p.body.mass * GRAVITY
    per_metre = (rolling / p.driveline.efficiency + friction * ratio / p.tyres.radius) / (
        p.fuel.indicated_efficiency * p.fuel.lower_heating_value
    )
    # to the model's smoothing: its engine speed is a softplus max with idle, 2e-6 above i v / r here
    assert optimum.fuel_kg == pytest.approx(per_metre * length, rel=5e-5)
    assert optimum.braking_energy_kwh == 0.0


def test_down_a_steep_grade_it_holds_the_top_of_the_band_and_brakes_what_gravity_gives_beyond_the_road_loads(truck):
    # At idle fuel throughout, fuel per metre is idle / v: the top of the band is optimal. The brakes take
    # the grade force less rolling resistance, aero drag and the engine's drag in the chosen gear.
    p, payload, speed, length = truck.params, 20000.0, 80 * KMH, 2000.0
    theta = math.atan(-0.06)
    settings = OptimumSettings(speed, band=(-0.08, 0.0), payload=payload, gears="free")
    optimum = fuel_optimum(truck, _route(-6.0, length), settings)
    assert np.all(optimum.speed == pytest.approx(speed, abs=1e-12))
    assert np.all(optimum.load == 0.0)
    gear = int(optimum.gear[0])
    assert np.all(optimum.gear == gear)
    mass = p.body.mass + payload
    ratio = p.driveline.overall_ratios[gear - 1]
    engine = ratio * speed / p.tyres.radius
    e = p.engine
    friction = e.friction_torque_idle + (e.friction_torque_cutoff - e.friction_torque_idle) * (
        engine - e.idle_speed
    ) / (e.cutoff_speed - e.idle_speed)
    engine_drag = p.driveline.efficiency * ratio * friction / p.tyres.radius
    aero = 0.5 * AIR_DENSITY * p.body.drag_coefficient * p.body.frontal_area * speed**2
    rolling = p.body.rolling_coefficient * mass * GRAVITY * math.cos(theta)
    brake_force = -mass * GRAVITY * math.sin(theta) - rolling - aero - engine_drag
    assert optimum.braking_energy_kwh == pytest.approx(brake_force * length / 3.6e6, rel=1e-5)
    assert optimum.fuel_kg == pytest.approx(p.fuel.idle_fuel_rate * length / speed, rel=1e-9)
    # the gear whose engine brakes most: the lowest that keeps the engine below cut-off
    lower = p.driveline.overall_ratios[gear - 2] * speed / p.tyres.radius
    assert lower > e.cutoff_speed


def test_every_transition_of_the_optimum_is_what_the_vehicle_model_does(truck):
    route = load_route("truck_hilly_highway")
    payload = 20000.0
    settings = OptimumSettings(80 * KMH, payload=payload, distance_step=100.0, speed_step=0.2)
    optimum = fuel_optimum(truck, route, settings)
    v0, v1 = optimum.speed[:-1], optimum.speed[1:]
    step = np.diff(optimum.position)
    need = (v1**2 - v0**2) / (2 * step)
    grade = route.mean_grade(optimum.position[:-1], optimum.position[1:])
    n = len(step)
    ratio = np.array(truck.params.driveline.overall_ratios)[optimum.gear - 1]
    p = truck.params
    rates, forces = [], []
    for point, speed in enumerate((v0, np.sqrt(0.5 * (v0**2 + v1**2)), v1)):
        load, brake = optimum.load[:, point], optimum.brake[:, point]
        out = truck.outputs(
            np.vstack([np.zeros(n), speed, load]),
            np.vstack([load, brake]),
            np.vstack([grade, np.zeros(n), np.full(n, payload)]),
            ratio[None, :],
            np.ones((1, n)),
            optimum.gear[None, :].astype(float),
        )
        named = {name: np.ravel(np.array(value)) for name, value in zip(truck.output_names, out)}
        assert named["acceleration"] == pytest.approx(need, abs=1e-9)
        assert np.all(named["engine_speed"] >= p.engine.idle_speed)
        assert np.all(named["engine_speed"] <= p.engine.cutoff_speed)
        assert np.all((load >= 0) & (load <= 1)) and np.all(load * brake == 0)
        # a gear the shift schedule holds: inside its hysteresis band at the throttle, none below the start gear
        s = p.shifting
        up = s.upshift_speed[0] + load * (s.upshift_speed[1] - s.upshift_speed[0])
        down = s.downshift_speed[0] + load * (s.downshift_speed[1] - s.downshift_speed[0])
        top, start = optimum.gear == p.n_gears, optimum.gear == p.launch.start_gear
        assert np.all(top | (named["engine_speed"] <= up + 1e-6))
        assert np.all(start | (named["engine_speed"] >= down - 1e-6))
        rates.append(named["fuel_rate"] / speed)
        forces.append(named["brake_force"])
    simpson = step / 6 * (rates[0] + 4 * rates[1] + rates[2])
    assert optimum.fuel == pytest.approx(simpson, rel=1e-9)
    assert optimum.braking_energy == pytest.approx(step / 6 * (forces[0] + 4 * forces[1] + forces[2]), abs=1e-3)
    assert optimum.time == pytest.approx(2 * step / (v0 + v1), rel=1e-12)
    assert optimum.speed[0] == optimum.speed[-1] == pytest.approx(80 * KMH)
    band = (80 * KMH * 0.92 - 1e-9, 80 * KMH * 1.05 + 1e-9)
    assert np.all((optimum.speed >= band[0]) & (optimum.speed <= band[1]))


def test_the_trip_time_is_met_and_a_longer_one_costs_less_fuel(truck):
    route = load_route("truck_hilly_highway")
    fuels = []
    for trip in (1340.0, 1350.0, 1380.0):
        settings = OptimumSettings(80 * KMH, trip_time=trip, payload=20000.0, distance_step=100.0, speed_step=0.2)
        optimum = fuel_optimum(truck, route, settings)
        assert trip - 1.0 <= optimum.trip_time <= trip
        fuels.append(optimum.fuel_kg)
    assert fuels[0] > fuels[1] > fuels[2]
    with pytest.raises(SettingError, match="this fast"):
        fuel_optimum(truck, route, OptimumSettings(80 * KMH, trip_time=1000.0, payload=20000.0, distance_step=200.0))


def test_halving_both_grids_of_twice_the_default_changes_the_truck_s_fuel_by_less_than_0_2_percent(truck):
    route = load_route("truck_hilly_highway")
    default = OptimumSettings(80 * KMH, payload=20000.0)
    settings = replace(default, distance_step=2 * default.distance_step, speed_step=2 * default.speed_step)
    coarse = fuel_optimum(truck, route, settings)
    fine = fuel_optimum(truck, route, settings.halved())
    assert abs(fine.fuel_kg / coarse.fuel_kg - 1.0) < 0.002
    assert abs(fine.trip_time - coarse.trip_time) < 1.0


@pytest.mark.slow
def test_halving_the_default_grids_changes_the_car_s_fuel_by_less_than_0_2_percent():
    # The car's optimum converges slowest (its fuel falls by 0.30 % from 50 m x 0.1 m/s to the default grids).
    car = build_vehicle(load_vehicle("car"))
    settings = OptimumSettings(80 * KMH)
    coarse = fuel_optimum(car, load_route("car_hilly_road"), settings)
    fine = fuel_optimum(car, load_route("car_hilly_road"), settings.halved())
    assert abs(fine.fuel_kg / coarse.fuel_kg - 1.0) < 0.002


def test_the_command_s_default_grids_are_the_optimum_s():
    args = build_parser().parse_args(["optimum", "car_hilly_road"])
    settings = OptimumSettings(1.0)
    assert (float(args.distance_step), float(args.speed_step)) == (settings.distance_step, settings.speed_step)


def test_free_gears_save_at_least_what_the_schedule_allows(truck):
    route = load_route("truck_hilly_highway")
    results = {}
    for gears in ("schedule", "free"):
        settings = OptimumSettings(80 * KMH, payload=20000.0, distance_step=100.0, speed_step=0.2, gears=gears)
        results[gears] = fuel_optimum(truck, route, settings)
    assert results["free"].fuel_kg <= results["schedule"].fuel_kg


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"set_speed": 0.0}, "set_speed"),
        ({"band": (0.1, 0.2)}, "band"),
        ({"speed_step": -1.0}, "speed_step"),
        ({"gears": "manual"}, "gears"),
    ],
)
def test_bad_settings_are_named(change, field):
    arguments = {"set_speed": 20.0, **change}
    with pytest.raises(SettingError, match=f"OptimumSettings: {field}"):
        OptimumSettings(**arguments)


def test_a_band_the_vehicle_cannot_hold_is_named(truck):
    with pytest.raises(SettingError, match="widen the band"):
        fuel_optimum(truck, _route(8.0, 3000.0), OptimumSettings(80 * KMH, band=(-0.02, 0.0), payload=30000.0))


def test_the_command_writes_the_profile_and_its_figures(tmp_path, capsys):
    out = tmp_path / "optimum"
    command = ["optimum", "truck_rolling_highway", "--distance-step", "500", "--speed-step", "0.5", "--out", str(out)]
    assert main([*command, "--check-grid", "--payload-kg", "20000"]) == 0
    summary = json.loads((out / "optimum.json").read_text(encoding="utf-8"))
    assert summary["trip_time_s"] <= summary["trip_time_target_s"] * (1 + 1e-9)
    assert summary["trip_time_target_s"] == pytest.approx(30000.0 / (80 * KMH))
    assert abs(summary["halved_grids"]["fuel_change_pct"]) < 1.0
    rows = list(csv.DictReader(io.StringIO((out / "profile.csv").read_text(encoding="utf-8"))))
    assert len(rows) == 61 and float(rows[-1]["position_m"]) == 30000.0
    assert float(rows[-1]["fuel_kg"]) == pytest.approx(summary["fuel_kg"], rel=1e-5)
    assert (out / "optimum.png").stat().st_size > 10_000
    assert "l/100 km" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--band", "5,8", "--band '5,8': give LOW,HIGH"),
        ("--set-speed-kmh", "fast", "--set-speed-kmh 'fast': must be a number"),
        ("--trip-time", "-3", "--trip-time '-3': must be a number"),
        ("--vehicle", "bus", "no bundled vehicle of that name"),
    ],
)
def test_bad_arguments_of_the_command_end_in_one_line(tmp_path, capsys, option, value, message):
    assert main(["optimum", "truck_flat_highway", option, value, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and err.count("\n") == 0
    assert not (tmp_path / "o").exists()


def test_the_following_gear_shifts_as_the_plant_s_gearbox_does():
    car = build_vehicle(load_vehicle("car"))
    p = car.params
    costs = StageCosts(car, _route(1.0, 1000.0), OptimumSettings(80 * KMH))
    fuel, next_gear = costs.following(3)
    ends = {g: c["load"][..., 2] for g, c in costs._per_gear(3, restrict=False)}
    checked = set()
    for g, load in ends.items():
        for i, j in zip(*np.nonzero(np.isfinite(fuel[g]))):
            gearbox = Gearbox(p, gear=g + 1, full_load=car.full_load_torque)  # long in its gear, no shift under way
            gearbox.update(costs.speeds[j], load[i, j], 0.1)
            assert next_gear[g, i, j] == gearbox.gear - 1
            checked.add(gearbox.gear - g - 1)
    assert checked == {-1, 0, 1}  # downshifts, holds and upshifts all met


def test_the_following_path_is_the_cheapest_of_all_paths_in_one_go_or_in_slices():
    rng = np.random.default_rng(7)
    gears, n, count = 3, 4, 4
    stages = []
    for _ in range(count):
        fuel = rng.uniform(1.0, 2.0, (gears, n, n))
        fuel[rng.uniform(size=fuel.shape) < 0.2] = np.inf
        stages.append((fuel, rng.integers(0, gears, (gears, n, n)).astype(np.int8)))
    step_cost, terminal = rng.uniform(0.0, 0.5, (n, n)), np.array([np.inf, 0.0, 0.3, np.inf])

    def cost(path, gear):
        total = 0.0
        for (fuel, next_gear), i, j in zip(stages, path[:-1], path[1:]):
            total += fuel[gear, i, j] + step_cost[i, j]
            gear = next_gear[gear, i, j]
        return total + terminal[path[-1]]

    whole = BackwardRecursion(stages, step_cost, terminal, following=True)
    whole.advance()
    in_slices = BackwardRecursion(stages, step_cost, terminal, following=True)
    for _ in range(2):
        assert not in_slices.done
        in_slices.advance(2)
    in_slices.advance(2)  # nothing remains
    for start, gear in ((0, 0), (2, 1), (3, 2)):
        cheapest = min(cost((start, *rest), gear) for rest in itertools.product(range(n), repeat=count))
        path = whole.path(start, gear)
        assert cost(tuple(path), gear) == pytest.approx(cheapest, rel=1e-12)
        assert np.array_equal(in_slices.path(start, gear), path)
    with pytest.raises(RuntimeError, match="not yet advanced"):
        BackwardRecursion(stages, step_cost, terminal, following=True).path(0)
