"""``speedmpc inspect``: checked against hand-written road-load formulas, the top-speed balance and a user's file."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from speedmpc.models import build_vehicle, load_vehicle
from speedmpc.models.constants import AIR_DENSITY, GRAVITY, KMH
from speedmpc.models.performance import inspect_vehicle
from speedmpc.models.vehicle_file import vehicle_path
from speedmpc.mpc.cli import main


@pytest.fixture(scope="module")
def car_performance():
    return inspect_vehicle(build_vehicle(load_vehicle("car")))


def test_road_load_is_aero_drag_plus_rolling_resistance(car_performance):
    p = load_vehicle("car")
    v = car_performance.road_speed[1:]  # rolling resistance fades out at standstill
    fast = v > 5.0
    expected = 0.5 * AIR_DENSITY * p.body.drag_coefficient * p.body.frontal_area * v**2
    expected += p.body.rolling_coefficient * p.body.mass * GRAVITY
    np.testing.assert_allclose(car_performance.road_load[1:][fast], expected[fast], rtol=1e-6)


def test_traction_is_the_full_load_torque_through_the_driveline_below_the_tyre_limit(car_performance):
    p = load_vehicle("car")
    d, r = p.driveline, p.tyres.radius
    top = car_performance.traction[-1]  # top gear: far below the friction limit
    engine_speed = top.speed * d.gear_ratios[-1] * d.final_drive / r
    torque = np.interp(engine_speed, car_performance.engine_speed, car_performance.torque)
    inside = (engine_speed > car_performance.engine_speed[1]) & (engine_speed < car_performance.engine_speed[-2])
    expected = d.efficiency * d.gear_ratios[-1] * d.final_drive * torque / r
    np.testing.assert_allclose(top.force[inside], expected[inside], rtol=2e-3)
    np.testing.assert_allclose(car_performance.power, car_performance.torque * car_performance.engine_speed)


def test_at_top_speed_traction_balances_the_road_load(car_performance):
    gear = car_performance.traction[car_performance.top_speed_gear - 1]
    v = car_performance.top_speed
    traction = np.interp(v, gear.speed, gear.force)
    road = np.interp(v, car_performance.road_speed, car_performance.road_load)
    assert traction == pytest.approx(road, rel=2e-3)
    assert 150 * KMH < v < 300 * KMH


def test_acceleration_times_are_plausible_and_ordered(car_performance):
    assert 3.0 < car_performance.zero_to_100 < 15.0
    assert 2.0 < car_performance.eighty_to_120 < 15.0
    assert all(math.isfinite(x) for x in (car_performance.zero_to_100, car_performance.eighty_to_120))


def test_inspect_a_users_vehicle_file(tmp_path, capsys):
    text = vehicle_path("car").read_text(encoding="utf-8")
    heavier = text.replace("value = 1645.0", "value = 2145.0", 1)
    assert heavier != text
    user = tmp_path / "heavy_car.toml"
    user.write_text(heavier, encoding="utf-8")
    assert main(["inspect", "car", "--out", str(tmp_path / "car")]) == 0
    assert main(["inspect", str(user), "--out", str(tmp_path / "heavy")]) == 0
    out = capsys.readouterr().out
    assert "wrote 4 files" in out
    times = {}
    for name in ("car", "heavy"):
        files = {p.name for p in (tmp_path / name).iterdir()}
        assert files == {"inspect.md", "engine_curve.csv", "traction.csv", "inspect.png", ".speedmpc-outputs.json"}
        row = next(line for line in (tmp_path / name / "inspect.md").read_text().splitlines() if "0-100" in line)
        times[name] = float(row.split("|")[2])
        rows = list(csv.reader(open(tmp_path / name / "traction.csv", encoding="utf-8")))
        assert rows[0] == ["gear", "speed_kmh", "force_N"] and len(rows) > 100
    assert times["heavy"] > times["car"]


def test_inspect_a_bad_vehicle_file_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(vehicle_path("car").read_text(encoding="utf-8").replace("value = 1645.0", "value = -1.0", 1))
    assert main(["inspect", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "body.mass" in err[0] and str(bad) in err[0]
    assert not (tmp_path / "out").exists()
