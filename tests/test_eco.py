"""The eco planner, the eco MPC in closed loop, its scenario table and the study's measurements."""

from __future__ import annotations

import math

import numpy as np
import pytest

from speedmpc.models.constants import KMH
from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.errors import SettingError
from speedmpc.models.vehicle_file import load_vehicle
from speedmpc.mpc.cli import main
from speedmpc.mpc.controllers.registry import REGISTRY, check_controller_tables
from speedmpc.mpc.eco.optimum import OptimumSettings, fuel_optimum
from speedmpc.mpc.eco.planner import EcoPlanner, EcoSettings
from speedmpc.mpc.eco.study import (
    CASES,
    TRIP_TIME_TOLERANCE,
    EcoCase,
    RouteNotFinished,
    Trip,
    drive,
    trip_figures,
    tune_time_weight,
)
from speedmpc.mpc.simulation.closed_loop import run_closed_loop
from speedmpc.scenarios.errors import ScenarioFileError
from speedmpc.scenarios.routes import load_route, parse_route
from speedmpc.scenarios.scenario import parse_scenario

SET_SPEED = 80 * KMH
TOP_GEAR = 12
TIME_WEIGHT = 0.0008
"""A time weight near the tuned one of the car's route [kg/s]."""
"""The truck's top gear, engaged at the set speed."""


@pytest.fixture(scope="module")
def truck():
    return build_vehicle(load_vehicle("truck"))


def _route(points):
    return parse_route({"description": "d", "source": "s", "grade": points})


def _scenario(controllers, pieces=((3000, 0),), duration=120.0, payload=20000.0, vehicle="truck"):
    return parse_scenario(
        {
            "description": "eco test",
            "vehicle": vehicle,
            "duration": duration,
            "sample_time": 0.2,
            "initial_speed_kmh": 80.0,
            "payload_kg": payload,
            "reference": {"speed_kmh": 80.0},
            "road": {"pieces": [list(p) for p in pieces]},
            "controllers": controllers,
        },
        "test.toml",
    )


def test_on_a_level_road_the_plan_is_the_set_speed(truck):
    # The default time weight is the one at which the set speed is optimal on a level road.
    planner = EcoPlanner(truck, _route([[0, 0], [6000, 0]]), EcoSettings(), 20000.0)
    positions, speeds = planner.plan(120.0, SET_SPEED, SET_SPEED, TOP_GEAR)
    assert positions[0] == 100.0 and positions[-1] == 100.0 + EcoSettings().lookahead
    grid = speeds[1:]
    assert np.all(np.abs(grid - SET_SPEED) <= 0.5 * EcoSettings().speed_step + 1e-9)


def test_the_plan_matches_the_optimum_over_the_same_road_at_the_same_time_weight(truck):
    # Over a road exactly one look-ahead long, from and to the set speed, the receding plan is the
    # optimum of fuel + λ time (without the acceleration term), whose trip time the optimum's bisection on λ reproduces.
    settings = EcoSettings(lookahead=2000.0, accel_weight=0.0)
    road = _route([[0, 0], [500, 3], [1200, 3], [1300, -3], [2000, -3]])
    planner = EcoPlanner(truck, road, settings, 20000.0)
    positions, speeds = planner.plan(0.0, SET_SPEED, SET_SPEED, TOP_GEAR)
    plan_time = float(np.sum(2 * np.diff(positions) / (speeds[1:] + speeds[:-1])))
    grids = {"distance_step": settings.distance_step, "speed_step": settings.speed_step}
    optimum = fuel_optimum(truck, road, OptimumSettings(SET_SPEED, settings.band, plan_time, payload=20000.0, **grids))
    assert optimum.trip_time <= plan_time + 1e-9
    assert np.max(np.abs(optimum.speed[1:] - speeds[1:])) <= settings.speed_step + 1e-9
    low, high = (SET_SPEED * (1 + b) for b in settings.band)
    assert np.all((speeds[1:] >= low - 1e-9) & (speeds[1:] <= high + 1e-9))
    assert speeds.min() < SET_SPEED - 1.0  # it gives up speed on the climb ...
    assert speeds.max() > SET_SPEED + 0.5  # ... and takes it back on the descent


def test_a_larger_time_weight_plans_a_faster_trip(truck):
    road = _route([[0, 0], [400, 4], [1000, 4], [1100, -4], [2000, -4]])
    times = []
    for weight in (0.002, 0.006, 0.02):
        planner = EcoPlanner(truck, road, EcoSettings(time_weight=weight), 20000.0)
        positions, speeds = planner.plan(0.0, SET_SPEED, SET_SPEED, TOP_GEAR)
        times.append(float(np.sum(2 * np.diff(positions) / (speeds[1:] + speeds[:-1]))))
    assert times[0] > times[1] > times[2]


def test_the_acceleration_weight_smooths_the_plan(truck):
    road = _route([[0, 0], [300, 2], [700, -2], [1100, 2], [1500, -2], [2000, 0]])
    roughness = []
    for accel_weight in (0.0, 0.003, 0.1):
        planner = EcoPlanner(truck, road, EcoSettings(accel_weight=accel_weight), 20000.0)
        _, speeds = planner.plan(0.0, SET_SPEED, SET_SPEED, TOP_GEAR)
        roughness.append(float(np.sum(np.diff(speeds[1:]) ** 2)))
    assert roughness[0] >= roughness[1] >= roughness[2] and roughness[2] < roughness[0]


def test_on_a_flat_road_the_eco_mpc_holds_its_band_and_uses_no_more_fuel_than_the_pi(truck):
    scenario = _scenario({"pi": {}, "eco": {}})
    runs = {
        name: run_closed_loop(truck, REGISTRY[name].build(scenario, truck), scenario.case) for name in ("pi", "eco")
    }
    eco, pi = runs["eco"], runs["pi"]
    assert eco.success and pi.success
    low, high = (SET_SPEED * (1 + b) for b in EcoSettings().band)
    v = eco.series["v"]
    assert low <= v.min() and v.max() <= high
    assert np.max(np.abs(v - SET_SPEED)) < 0.3  # it holds the set speed itself, the optimum there
    length = 0.99 * min(eco.series["s"][-1], pi.series["s"][-1])
    fuel = {name: trip_figures(run, length, scenario, truck) for name, run in runs.items()}
    # no more fuel than the PI, to the ripple of holding a speed (0.05 %)
    assert fuel["eco"]["fuel_kg"] <= fuel["pi"]["fuel_kg"] * 1.0005
    assert fuel["eco"]["trip_time_s"] <= fuel["pi"]["trip_time_s"] * 1.001
    assert eco.metrics["fallbacks"] == 0


@pytest.mark.slow
def test_over_the_car_s_route_a_plan_that_follows_the_shift_schedule_saves_fuel():
    # At 80 km/h the car's schedule holds 6th and 7th at a light throttle but engages 7th only after a lift
    # of the throttle: the plan that chooses the gear assumes 7th where the car is in 6th; the plan that
    # follows the schedule knows the gear it is in and keeps 7th after the descents that engage it.
    case = next(case for case in CASES if case.vehicle == "car")
    route, car = load_route(case.route), build_vehicle(load_vehicle(case.vehicle))
    trips = {
        gears: drive(case, route, car, "eco", {"gears": gears, "time_weight": TIME_WEIGHT})
        for gears in ("schedule", "follow")
    }
    in_seventh = {gears: np.count_nonzero(trip.result.series["gear"] == 7) for gears, trip in trips.items()}
    assert in_seventh["follow"] > 10 * in_seventh["schedule"]
    schedule, follow = trips["schedule"].figures, trips["follow"].figures
    assert follow["fuel_kg"] < 0.99 * schedule["fuel_kg"]
    assert follow["trip_time_s"] <= schedule["trip_time_s"] + 1.0


def test_plans_prepared_ahead_are_the_plans_computed_at_once(truck):
    # The recursion of each stage's plan is advanced over the samples before the stage; completing it at
    # once on entering the stage (a slice of 1 stage a sample is too little) gives the same commands.
    scenario = _scenario({"eco": {}}, ((300, 0), (600, 3), (600, -3), (500, 0)), duration=60.0)
    runs = {}
    for slice_ in ("default", 1):
        controller = REGISTRY["eco"].build(scenario, truck)
        if slice_ != "default":
            controller.preparation_slice = slice_
        runs[slice_] = (controller, run_closed_loop(truck, controller, scenario.case))
    (prepared, ahead), (late, at_once) = runs["default"], runs[1]
    assert prepared.preparation_slice == 4  # 40 stages over the 10 samples a stage takes at 84 km/h
    assert prepared.unprepared_plans == 1  # the run's first
    assert late.unprepared_plans > 20
    for name in ("v", "throttle", "brake", "gear"):
        assert np.array_equal(ahead.series[name], at_once.series[name])
    samples = len(ahead.series["t"])
    assert np.all(ahead.series["solve_time"] >= np.asarray(prepared.feedback_times[:samples]))  # a part of it


def test_over_a_hill_the_eco_mpc_saves_fuel_against_the_pi_at_no_longer_trip_time(truck):
    pieces = ((300, 0), (1000, 4), (200, 0), (1000, -4), (1800, 0))
    scenario = _scenario({"pi": {}, "eco": {}}, pieces, duration=230.0)
    runs = {
        name: run_closed_loop(truck, REGISTRY[name].build(scenario, truck), scenario.case) for name in ("pi", "eco")
    }
    length = 4000.0
    fuel = {name: trip_figures(run, length, scenario, truck) for name, run in runs.items()}
    assert fuel["eco"]["fuel_kg"] < 0.98 * fuel["pi"]["fuel_kg"]
    assert fuel["eco"]["braking_energy_kwh"] < fuel["pi"]["braking_energy_kwh"]
    assert fuel["eco"]["trip_time_s"] <= fuel["pi"]["trip_time_s"] + 3.0


def test_trip_figures_of_a_steady_cruise_are_distance_over_speed_and_rate_times_time(truck):
    scenario = _scenario({"pi": {}})
    run = run_closed_loop(truck, REGISTRY["pi"].build(scenario, truck), scenario.case)
    figures = trip_figures(run, 2000.0, scenario, truck)
    assert figures["trip_time_s"] == pytest.approx(2000.0 / SET_SPEED, rel=1e-3)
    rate = float(np.median(run.series["fuel_rate"]))
    assert figures["fuel_kg"] == pytest.approx(rate * figures["trip_time_s"], rel=2e-3)
    assert figures["braking_energy_kwh"] == 0.0 and figures["shifts"] == 0
    with pytest.raises(RouteNotFinished, match="test.toml: pi did not finish the route"):
        trip_figures(run, 1e6, scenario, truck)


def test_the_time_weight_search_lands_in_the_window_below_the_target():
    # trip time falling with log λ, as it does in closed loop
    def run(weight):
        return Trip(
            {
                "trip_time_s": 1400.0 - 25.0 * math.log(weight / 0.001),
                "fuel_kg": 1.0 + weight,
                "fuel_l_per_100km": 40.0 + weight,
            },
            None,
        )

    target = 1352.3
    weight, trip, tried = tune_time_weight(run, target, 0.02)
    assert target - TRIP_TIME_TOLERANCE <= trip.figures["trip_time_s"] <= target
    assert len(tried) <= 6 and tried[0]["time_weight_kg_per_s"] == 0.02


@pytest.mark.parametrize(
    "table, field, words",
    [
        ({"band_pct": [-8]}, "controllers.eco.band_pct", "[low, high]"),
        ({"band_pct": [2, 5]}, "controllers.eco.band_pct", "band"),
        ({"lookahead_m": 60.0}, "controllers.eco.lookahead_m", "two distance steps"),
        ({"time_weight": -1.0}, "controllers.eco.time_weight", ">= 0"),
        ({"gears": "any"}, "controllers.eco.gears", "schedule"),
        ({"accel_weight": -0.1}, "controllers.eco.accel_weight", ">= 0"),
        ({"lookahead": 2000}, "controllers.eco.lookahead", "unknown setting"),
        ({"w_rate": -1.0}, "controllers.eco.w_rate", ""),
    ],
)
def test_a_bad_eco_table_is_one_line_naming_the_field(table, field, words):
    with pytest.raises(ScenarioFileError) as info:
        check_controller_tables(_scenario({"eco": table}))
    message = str(info.value)
    assert "\n" not in message and "test.toml" in message and field in message and words in message


def test_eco_settings_reject_what_they_cannot_plan_with():
    with pytest.raises(SettingError, match="lookahead"):
        EcoSettings(lookahead=50.0)
    with pytest.raises(SettingError, match="gears"):
        EcoSettings(gears="manual")


def test_eco_cli_rejects_an_unknown_route_in_one_line(capsys, tmp_path):
    assert main(["eco", "--routes", "nowhere", "--out", str(tmp_path / "eco")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nowhere" in err[0] and "truck_hilly_highway" in err[0]
    assert not (tmp_path / "eco").exists()


@pytest.mark.slow
def test_eco_cli_writes_the_study_for_a_route(capsys, tmp_path):
    out = tmp_path / "eco"
    assert main(["eco", "--routes", "truck_flat_highway", "--no-pareto", "--out", str(out)]) == 0
    import json

    study = json.loads((out / "eco.json").read_text())
    case = study["cases"]["truck_flat_highway"]
    for name in ("pi", "mpc", "eco", "dp"):
        for key in ("fuel_l_per_100km", "trip_time_s", "braking_energy_kwh", "shifts", "comfort_violations"):
            assert math.isfinite(case[name][key])
    for key in ("solve_time_median_ms", "solve_time_p99_ms", "deadline_misses"):
        assert math.isfinite(case["eco"][key])
    assert (out / "truck_flat_highway.png").exists()
    assert EcoCase("truck_flat_highway", "truck", SET_SPEED).name == "truck_flat_highway"


def test_a_run_that_does_not_finish_ends_the_command_in_one_line_and_writes_nothing(capsys, tmp_path, monkeypatch):
    import speedmpc.mpc.cli.eco as command

    def failing(case, *args, **kwargs):
        raise RouteNotFinished(f"<eco study: {case.route}>: eco did not finish the route (30000 m): failed at 12 m")

    monkeypatch.setattr(command, "run_case", failing)
    assert main(["eco", "--routes", "truck_flat_highway", "--out", str(tmp_path / "eco")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "did not finish the route" in err[0]
    assert not (tmp_path / "eco").exists()
