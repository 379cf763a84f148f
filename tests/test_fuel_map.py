"""The BSFC fuel model: the model's fuel rate against an independent interpolation of the file's map,
below the map, the bundled maps' construction, bad map fields, and the optimum on the map."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from speedmpc.models.bsfc_design import DESIGNS, design_map
from speedmpc.models.constants import KMH, RPM
from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.errors import VehicleFileError
from speedmpc.models.vehicle_file import load_vehicle, parse_vehicle, with_fuel_model
from speedmpc.mpc.eco.optimum import OptimumSettings, fuel_optimum
from speedmpc.scenarios.routes import parse_route

VEHICLES = Path(__file__).resolve().parent.parent / "models" / "vehicles"
G_PER_KWH_IN_KG_PER_J = 1e-3 / 3.6e6


def _raw(name):
    return tomllib.loads((VEHICLES / f"{name}.toml").read_text(encoding="utf-8"))


def _outputs(model, speed, load, gear):
    p = model.params
    n = len(speed)
    out = model.outputs(
        np.vstack([np.zeros(n), speed, load]),
        np.vstack([load, np.zeros(n)]),
        np.zeros((3, n)),
        np.full((1, n), p.driveline.overall_ratios[gear - 1]),
        np.ones((1, n)),
        np.full((1, n), float(gear)),
    )
    return {name: np.ravel(np.array(value)) for name, value in zip(model.output_names, out)}


@pytest.mark.parametrize("name", ["truck", "car"])
def test_on_the_map_the_fuel_rate_is_the_files_bsfc_times_brake_power(name):
    params = with_fuel_model(load_vehicle(name), "bsfc_map")
    model = build_vehicle(params)
    fuel = _raw(name)["fuel"]
    speeds = np.array(fuel["bsfc_speeds"]["value"], dtype=float) * RPM
    torques = np.array(fuel["bsfc_torques"]["value"], dtype=float)
    table = np.array(fuel["bsfc"]["value"], dtype=float) * G_PER_KWH_IN_KG_PER_J
    reference = RegularGridInterpolator((speeds, torques), table)
    rng = np.random.default_rng(3)
    gear = params.n_gears - 2
    ratio = params.driveline.overall_ratios[gear - 1]
    # engine speeds from the map's second row up: well above idle, where the clutch is closed
    speed = rng.uniform(speeds[1], 0.95 * speeds[-1], 200) * params.tyres.radius / ratio
    load = rng.uniform(0.3, 1.0, 200)
    out = _outputs(model, speed, load, gear)
    # the brake torque the engine makes at this load: indicated (load x (full load + friction)) less friction
    w, e = out["engine_speed"], params.engine
    friction = e.friction_torque_idle + (e.friction_torque_cutoff - e.friction_torque_idle) * (w - e.idle_speed) / (
        e.cutoff_speed - e.idle_speed
    )
    torque = load * (np.ravel(np.array(model.full_load_torque(w))) + friction) - friction
    on_map = (torque >= torques[0]) & (w <= speeds[-1]) & (w >= speeds[0])
    assert on_map.sum() > 100
    expected = reference(np.column_stack([w[on_map], np.minimum(torque[on_map], torques[-1])]))
    assert out["fuel_rate"][on_map] == pytest.approx(expected * torque[on_map] * w[on_map], rel=1e-9)


def test_below_the_map_the_fuel_rate_runs_linearly_to_the_idle_flow_at_zero_load():
    params = with_fuel_model(load_vehicle("truck"), "bsfc_map")
    model = build_vehicle(params)
    gear = params.n_gears
    speed = np.full(5, 80 * KMH)
    out = _outputs(model, speed, np.array([0.0, 0.01, 0.02, 0.03, 0.04]), gear)
    assert out["fuel_rate"][0] == pytest.approx(params.fuel.idle_fuel_rate, rel=1e-12)
    below = out["engine_torque"] < params.fuel.bsfc_torques[0]
    assert below.sum() >= 3
    rates = out["fuel_rate"][below]
    assert np.allclose(np.diff(rates, 2), 0.0, atol=1e-12)  # equal load steps, equal fuel steps
    assert np.all(np.diff(rates) > 0)


def test_the_willans_line_stays_the_default_of_the_bundled_vehicles():
    for name in ("truck", "car"):
        params = load_vehicle(name)
        assert params.fuel.model == "willans" and params.fuel.bsfc is not None


@pytest.mark.parametrize("name", sorted(DESIGNS))
def test_the_shipped_maps_are_the_reconstruction(name):
    params = load_vehicle(name)
    shipped = np.array(_raw(name)["fuel"]["bsfc"]["value"])
    assert np.array_equal(shipped, design_map(params, DESIGNS[name]))
    assert shipped.min() == DESIGNS[name].minimum_bsfc
    assert params.provenance["fuel.bsfc"].basis == "reconstructed"


def _with_fuel(name, **fields):
    raw = _raw(name)
    for key, value in fields.items():
        if value is None:
            raw["fuel"].pop(key, None)
        else:
            raw["fuel"][key] = {**raw["fuel"].get(key, {"basis": "assumed", "source": "test"}), "value": value}
    return raw


@pytest.mark.parametrize(
    "fields, field, words",
    [
        ({"bsfc": [[200.0, 210.0], [205.0]]}, "fuel.bsfc", "rows of equal length"),
        ({"bsfc": [[200.0] * 10] * 3}, "fuel.bsfc", "one row per fuel.bsfc_speeds entry (9)"),
        ({"bsfc": [[50.0] * 10] * 9}, "fuel.bsfc", "[100, 2000]"),
        ({"bsfc": [200, 210]}, "fuel.bsfc", "list of rows"),
        ({"bsfc_torques": [0, 400, 700, 1000, 1300, 1600, 1900, 2200, 2500, 2800]}, "fuel.bsfc_torques", "0.001"),
        ({"bsfc": None}, "fuel.bsfc", "with the other BSFC map fields"),
        ({"model": "map"}, "fuel.model", "willans"),
    ],
)
def test_a_bad_map_is_one_line_naming_the_field(fields, field, words):
    raw = _with_fuel("truck", **fields)
    if "model" in fields:
        raw["fuel"]["model"] = {"value": fields["model"], "basis": "assumed", "source": "test"}
    with pytest.raises(VehicleFileError) as info:
        parse_vehicle(raw, "bad.toml")
    message = str(info.value)
    assert "\n" not in message and "bad.toml" in message and field in message and words in message


def test_the_map_model_needs_a_map():
    raw = _raw("car_thesis_engine")
    raw["fuel"]["model"] = {"value": "bsfc_map", "basis": "assumed", "source": "test"}
    with pytest.raises(VehicleFileError, match="fuel.bsfc_speeds.*required with model = 'bsfc_map'"):
        parse_vehicle(raw, "thesis.toml")
    with pytest.raises(VehicleFileError, match="fuel.model.*needs the file's BSFC map"):
        with_fuel_model(load_vehicle("car_thesis_engine"), "bsfc_map")


def test_the_optimum_on_the_map_is_what_the_model_burns_along_it():
    # On a map the fuel rate is not affine in the load: the stages interpolate it between sampled loads.
    params = with_fuel_model(load_vehicle("truck"), "bsfc_map")
    model = build_vehicle(params)
    route = parse_route(
        {
            "description": "rolling",
            "source": "test",
            "grade": [[0, 0], [1000, 2], [2500, 2], [3000, -2], [4500, -2], [5000, 1], [6000, 0]],
        }
    )
    payload = 20000.0
    optimum = fuel_optimum(
        model, route, OptimumSettings(80 * KMH, payload=payload, distance_step=100.0, speed_step=0.1)
    )
    v0, v1 = optimum.speed[:-1], optimum.speed[1:]
    step = np.diff(optimum.position)
    grade = route.mean_grade(optimum.position[:-1], optimum.position[1:])
    n = len(step)
    ratio = np.array(params.driveline.overall_ratios)[optimum.gear - 1]
    rates = []
    for point, speed in enumerate((v0, np.sqrt(0.5 * (v0**2 + v1**2)), v1)):
        load, brake = optimum.load[:, point], optimum.brake[:, point]
        out = model.outputs(
            np.vstack([np.zeros(n), speed, load]),
            np.vstack([load, brake]),
            np.vstack([grade, np.zeros(n), np.full(n, payload)]),
            ratio[None, :],
            np.ones((1, n)),
            optimum.gear[None, :].astype(float),
        )
        rates.append(np.ravel(np.array(out[model.output_names.index("fuel_rate")])) / speed)
    simpson = step / 6 * (rates[0] + 4 * rates[1] + rates[2])
    # stage by stage, to the interpolation between the sampled loads
    assert optimum.fuel == pytest.approx(simpson, rel=1.5e-2)
    assert optimum.fuel_kg == pytest.approx(simpson.sum(), rel=1e-3)
