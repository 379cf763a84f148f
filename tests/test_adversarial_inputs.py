"""Adversarial inputs: in-range and out-of-range values, odd bytes, odd files and huge sizes.

Every case writes its files into ``tmp_path`` and either runs correctly or ends in one
:class:`~speedmpc.models.errors.SpeedmpcError` line naming the file (or option), the field,
the value and what is allowed; the command line prints it as ``speedmpc: error: ...`` and
exits with status 2. Nothing may raise anything else, allocate without bound or block.
"""

from __future__ import annotations

import copy
import os
import re
import tomllib
from importlib import resources

import numpy as np
import pytest

from speedmpc.models.constants import KMH
from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.errors import InputFileError, SettingError, SpeedmpcError, VehicleFileError
from speedmpc.models.files import MAX_INPUT_BYTES, read_input_text, read_toml
from speedmpc.models.simulate import Profile
from speedmpc.models.vehicle_file import SCHEMA, load_vehicle, parse_vehicle
from speedmpc.mpc.cli import main
from speedmpc.mpc.controllers.nmpc.controller import MAX_HORIZON, MPCSettings
from speedmpc.mpc.controllers.pi.controller import PIController, PISettings
from speedmpc.mpc.simulation.closed_loop import ClosedLoop
from speedmpc.mpc.simulation.scenario_run import run_scenario
from speedmpc.scenarios.case import MAX_SAMPLES, DrivingCase
from speedmpc.scenarios.cycles import load_cycle_csv
from speedmpc.scenarios.errors import ScenarioFileError
from speedmpc.scenarios.scenario import dumps, load_scenario
from speedmpc.scenarios.study import load_study

CAR = tomllib.loads((resources.files("speedmpc.models") / "vehicles" / "car.toml").read_text(encoding="utf-8"))
BASE = {
    "description": "adversarial",
    "vehicle": "car",
    "duration": 2.0,
    "initial_speed_kmh": 80.0,
    "reference": {"speed_kmh": 80.0},
    "controllers": {"pi": {}},
}
CSV_BASE = "time_s,speed_kmh\n0,0\n1,10\n2,20\n"


def _changed(base: dict, changes: dict) -> dict:
    """A deep copy of ``base`` with dotted keys set (``None``: removed)."""
    raw = copy.deepcopy(base)
    for dotted, value in changes.items():
        node, keys = raw, dotted.split(".")
        for key in keys[:-1]:
            node = node.setdefault(key, {})
        if value is None:
            node.pop(keys[-1], None)
        else:
            node[keys[-1]] = value
    return raw


def _scenario(tmp_path, name="s.toml", **changes) -> str:
    path = tmp_path / name
    path.write_text(dumps(_changed(BASE, changes)), encoding="utf-8")
    return str(path)


def _cli(args, capsys) -> tuple[int, list[str]]:
    """Run the command line in-process: exit status and the lines it wrote to stderr."""
    code = main(args)
    return code, capsys.readouterr().err.strip().splitlines()


def _assert_one_line(capsys, args, *fragments) -> str:
    code, lines = _cli(args, capsys)
    assert code == 2, lines
    assert len(lines) == 1, lines
    line = lines[0]
    assert line.startswith("speedmpc: error: "), line
    for fragment in fragments:
        assert fragment in line, (fragment, line)
    return line


# --- scenario files: values outside the documented bounds, durations and sizes ---------------

SCENARIO_CASES = [
    ("shorter-than-a-sample", {"duration": 0.05}, "duration", "at least one sample_time"),
    ("half-a-sample", {"duration": 0.1, "sample_time": 0.2}, "duration", "at least one sample_time"),
    ("week-at-10ms", {"duration": 604800.0, "sample_time": 0.01}, "duration", "samples per run"),
    ("ten-days", {"duration": 864000.0}, "duration", "must lie in"),
    ("duration-1e12", {"duration": 1e12}, "duration", "must lie in"),
    ("sample-not-multiple", {"sample_time": 0.015}, "sample_time", "multiple of the plant step"),
    ("sample-huge", {"sample_time": 100.0}, "sample_time", "must lie in"),
    ("speed0-301", {"initial_speed_kmh": 301.0}, "initial_speed_kmh", "must lie in"),
    ("speed0-negative", {"initial_speed_kmh": -1.0}, "initial_speed_kmh", "must lie in"),
    ("position-1e8", {"initial_position_m": 1e8}, "initial_position_m", "must lie in"),
    ("payload-1e6", {"payload_kg": 1e6}, "payload_kg", "must lie in"),
    ("payload-negative", {"payload_kg": -5.0}, "payload_kg", "must lie in"),
    ("limit-zone-1e300", {"speed_limit": {"zones": [[1e300, 80]]}}, "speed_limit.zones[0]", "must lie in [0, 1e+07]"),
    ("limit-zone-speed-0", {"speed_limit": {"zones": [[0, 0]]}}, "speed_limit.zones[0]", "must lie in [1, 300]"),
    (
        "ref-zone-1e8",
        {"reference": {"zones": [[0, 50], [1e8, 80]]}},
        "reference.zones[1]",
        "must lie in [0, 1e+07]",
    ),
    ("ref-steps-time-1e9", {"reference": {"steps": [[0, 50], [1e9, 80]]}}, "reference.steps[1]", "must lie in"),
    ("ref-ramps-time-1e300", {"reference": {"ramps": [[0, 50], [1e300, 80]]}}, "reference.ramps[1]", "must lie in"),
    ("ref-speed-301", {"reference": {"speed_kmh": 301.0}}, "reference.speed_kmh", "must lie in"),
    ("ref-steps-speed-1e6", {"reference": {"steps": [[0, 1e6]]}}, "reference.steps[0]", "must lie in [0, 300]"),
    ("grade-distance-1e8", {"road": {"grade": [[0, 0], [1e8, 5]]}}, "road.grade[1]", "must lie in [0, 1e+07]"),
    ("grade-31", {"road": {"grade": [[0, 31]]}}, "road.grade[0]", "must lie in [-30, 30]"),
    ("pieces-too-long", {"road": {"pieces": [[6e6, 1], [6e6, 2]]}}, "road.pieces", "at most 1e+07 m"),
    ("pieces-grade-1e3", {"road": {"pieces": [[100, 1e3]]}}, "road.pieces[0]", "must lie in [-30, 30]"),
    ("wind-time-1e9", {"wind": {"headwind": [[0, 0], [1e9, 5]]}}, "wind.headwind[1]", "must lie in"),
    ("wind-61", {"wind": {"headwind": [[0, 61]]}}, "wind.headwind[0]", "must lie in [-60, 60]"),
    ("headwind-mps-1e3", {"wind": {"headwind_mps": 1e3}}, "wind.headwind_mps", "must lie in"),
    ("comfort-accel-0", {"comfort": {"accel": 0.0}}, "comfort.accel", "must lie in"),
    ("comfort-jerk-1e9", {"comfort": {"jerk": 1e9}}, "comfort.jerk", "must lie in"),
    ("horizon-10000", {"controllers": {"mpc": {"horizon": 10000}}}, "controllers.mpc.horizon", "[1, 500]"),
    ("horizon-501", {"controllers": {"mpc": {"horizon": 501}}}, "controllers.mpc.horizon", "[1, 500]"),
    ("substeps-1e6", {"controllers": {"mpc": {"substeps": 10**6}}}, "controllers.mpc.substeps", "[1, 20]"),
]


def _check_tables(path):
    """Load a scenario and check its controller tables, as ``speedmpc run`` does before running."""
    from speedmpc.mpc.controllers.registry import check_controller_tables

    check_controller_tables(load_scenario(path))


@pytest.mark.parametrize("changes, field, allowed", [c[1:] for c in SCENARIO_CASES], ids=[c[0] for c in SCENARIO_CASES])
def test_scenario_value_is_refused_naming_file_and_field(tmp_path, changes, field, allowed):
    path = _scenario(tmp_path, **changes)
    with pytest.raises(ScenarioFileError) as info:
        _check_tables(path)
    assert info.value.path == path
    assert info.value.field == field
    assert allowed in str(info.value)


@pytest.mark.parametrize(
    "changes, field, allowed",
    [c[1:] for c in SCENARIO_CASES[:6] + SCENARIO_CASES[12:14] + SCENARIO_CASES[28:29]],
    ids=[c[0] for c in SCENARIO_CASES[:6] + SCENARIO_CASES[12:14] + SCENARIO_CASES[28:29]],
)
def test_scenario_value_is_one_cli_line(tmp_path, capsys, changes, field, allowed):
    path = _scenario(tmp_path, **changes)
    _assert_one_line(capsys, ["run", path, "--out", str(tmp_path / "out")], path, f"'{field}'", allowed)
    assert not (tmp_path / "out").exists()


def test_one_sample_duration_runs_one_sample(tmp_path):
    path = _scenario(tmp_path, duration=0.2)
    result = run_scenario(load_scenario(path))["pi"]
    assert result.success
    assert list(result.t) == [0.0, 0.2]
    assert result.s[1] > result.s[0]  # the plant advanced


def test_open_loop_duration_below_a_plant_step_is_refused(tmp_path):
    path = tmp_path / "open.toml"
    raw = tomllib.loads(
        (resources.files("speedmpc.scenarios") / "files" / "thesis_car_full_throttle.toml").read_text(encoding="utf-8")
    )
    raw["duration"] = 0.001
    path.write_text(dumps(raw), encoding="utf-8")
    with pytest.raises(ScenarioFileError, match="one plant step"):
        load_scenario(path)


def test_controllers_for_an_open_loop_scenario_are_refused(tmp_path, capsys):
    out = tmp_path / "out"
    line = _assert_one_line(
        capsys, ["run", "thesis_car_full_throttle", "--controllers", "foo,bar", "--out", str(out)], "'kind'"
    )
    assert "'open_loop'" in line and "no controllers" in line and "foo" in line
    assert not out.exists()


def test_open_loop_run_without_controllers_still_runs():
    results = run_scenario(load_scenario("thesis_car_full_throttle"))
    assert set(results) == {"full"}


def test_cycle_repeated_beyond_the_sample_limit_is_refused(tmp_path):
    rows = "\n".join(f"{t},{10 + t % 5}" for t in range(20001))
    (tmp_path / "long.csv").write_text("time_s,speed_kmh\n" + rows + "\n", encoding="utf-8")
    path = _scenario(tmp_path, reference={"cycle": "long.csv", "repeat": 1000}, duration=100.0)
    with pytest.raises(ScenarioFileError) as info:
        load_scenario(path)
    assert info.value.field == "reference.repeat" and "at most" in str(info.value)


# --- start and tuning points the vehicle cannot reach (in range, but physically impossible) ---

START_CASES = [
    ("grade-minus-30-pi", {"road": {"grade": [[0, -30], [1000, -30]]}}, "pi", "-30 % grade"),
    ("grade-minus-30-lpf", {"road": {"grade": [[0, -30], [1000, -30]]}}, "lpf", "-30 % grade"),
    ("payload-1e5-pi", {"payload_kg": 1e5}, "pi", "100000 kg payload"),
    ("payload-1e5-lpf", {"payload_kg": 1e5}, "lpf", "100000 kg payload"),
    ("start-300-lpf", {"initial_speed_kmh": 300.0, "reference": {"speed_kmh": 100.0}}, "lpf", "300"),
    ("start-300-mpc", {"initial_speed_kmh": 300.0, "reference": {"speed_kmh": 100.0}}, "mpc", "300"),
    (
        "grade-30-uphill-200-pi",
        {"road": {"grade": [[0, 30], [1000, 30]]}, "initial_speed_kmh": 200.0, "reference": {"speed_kmh": 200.0}},
        "pi",
        "30 % grade",
    ),
]


@pytest.mark.parametrize("changes, controller, fragment", [c[1:] for c in START_CASES], ids=[c[0] for c in START_CASES])
def test_start_without_a_steady_cruise_is_one_line(tmp_path, capsys, changes, controller, fragment):
    changes = {**changes, "controllers": {controller: {}}}
    path = _scenario(tmp_path, **changes)
    line = _assert_one_line(
        capsys, ["run", path, "--out", str(tmp_path / "out")], path, "'initial_speed_kmh'", "steady cruise", fragment
    )
    assert "start at another speed" in line


@pytest.mark.parametrize("changes", [{"road": {"grade": [[0, -30]]}}, {"payload_kg": 1e5}], ids=["grade", "payload"])
def test_same_hard_case_from_rest_runs(tmp_path, changes):
    path = _scenario(tmp_path, initial_speed_kmh=0.0, controllers={"pi": {}, "lpf": {}}, **changes)
    results = run_scenario(load_scenario(path))
    for result in results.values():
        assert result.success
        assert np.all(np.isfinite(result.v)) and np.all(result.v >= 0)


def test_unreachable_default_pi_tuning_point_names_the_vehicle(tmp_path, capsys):
    path = _scenario(tmp_path, initial_speed_kmh=0.0, reference={"speed_kmh": 300.0})
    line = _assert_one_line(capsys, ["run", path, "--out", str(tmp_path / "out")], "'vehicle'", "tune_speed_kmh")
    assert "300 km/h" in line and "steady cruise" in line


def test_unreachable_given_pi_tuning_point_names_the_setting(tmp_path, capsys):
    path = _scenario(tmp_path, initial_speed_kmh=0.0, controllers={"pi": {"tune_speed_kmh": 290.0}})
    _assert_one_line(capsys, ["run", path, "--out", str(tmp_path / "out")], "'controllers.pi.tune_speed_kmh'", "290")


def test_mpc_fallback_tuning_point_names_the_vehicle(tmp_path):
    path = _scenario(tmp_path, initial_speed_kmh=0.0, reference={"speed_kmh": 300.0}, controllers={"mpc": {}})
    with pytest.raises(ScenarioFileError) as info:
        run_scenario(load_scenario(path))
    assert info.value.field == "vehicle"


# --- the LPF with references of 0 -------------------------------------------------------------


@pytest.mark.parametrize("speed0", [0.0, 50.0], ids=["from-rest", "from-50"])
def test_lpf_with_zero_reference_runs(tmp_path, speed0):
    path = _scenario(tmp_path, initial_speed_kmh=speed0, reference={"speed_kmh": 0.0}, controllers={"lpf": {}})
    result = run_scenario(load_scenario(path))["lpf"]
    assert result.success
    assert result.v[0] == pytest.approx(speed0 * KMH)
    assert np.all(np.diff(result.v) <= 1e-12)  # never faster than it started
    if speed0 == 0:
        assert np.all(result.v == 0)


def test_lpf_with_all_zero_cycle_runs(tmp_path):
    (tmp_path / "zero.csv").write_text("time_s,speed_kmh\n0,0\n1,0\n2,0\n", encoding="utf-8")
    path = _scenario(tmp_path, initial_speed_kmh=0.0, reference={"cycle": "zero.csv"}, controllers={"lpf": {}})
    result = run_scenario(load_scenario(path))["lpf"]
    assert result.success and np.all(result.v == 0)


def test_lpf_lane_limit_unchanged_for_a_positive_reference(tmp_path):
    path = _scenario(tmp_path, initial_speed_kmh=0.0, reference={"steps": [[0, 0], [1, 60]]}, controllers={"lpf": {}})
    result = run_scenario(load_scenario(path))["lpf"]
    assert result.v[-1] > 0


# --- vehicle files: every number has physical bounds -----------------------------------------

VEHICLE_CASES = [
    ("body.mass", 1e-9),
    ("body.mass", 1e9),
    ("body.frontal_area", 1e6),
    ("body.drag_coefficient", 100.0),
    ("body.rolling_coefficient", 5.0),
    ("body.wheelbase", 1e5),
    ("body.cg_height", 1e3),
    ("tyres.radius", 100.0),
    ("tyres.radius", 1e-9),
    ("tyres.friction_coefficient", 100.0),
    ("tyres.wheel_inertia", 1e9),
    ("driveline.gear_ratios", [1e6, 1.0]),
    ("driveline.final_drive", 1e6),
    ("driveline.efficiency", 1e-9),
    ("driveline.engine_inertia", 1e6),
    ("engine.curve_speeds", [x * 1e4 for x in CAR["engine"]["curve_speeds"]["value"]]),
    ("engine.curve_torques", [x * 1e6 for x in CAR["engine"]["curve_torques"]["value"]]),
    ("engine.reconstructed_from_speed", 1e9),
    ("engine.max_fit_deviation", 1e9),
    ("engine.idle_speed", 1e-9),
    ("engine.cutoff_speed", 1e9),
    ("engine.friction_torque_idle", 1e9),
    ("engine.friction_torque_cutoff", 1e9),
    ("engine.torque_time_constant", 1e-9),
    ("launch.launch_speed", 1e9),
    ("launch.torque_ratio", [x * 1e3 for x in CAR["launch"]["torque_ratio"]["value"]]),
    ("launch.start_gear", 10**6),
    ("shifting.upshift_speed", [1800, 6e6]),
    ("shifting.downshift_speed", [1000, 3.3e6]),
    ("shifting.shift_duration", 1e6),
    ("shifting.min_time_in_gear", 1e9),
    ("brakes.max_force", 1e12),
    ("fuel.lower_heating_value", 1e303),
    ("fuel.lower_heating_value", 1.0),
    ("fuel.density", 1e300),
    ("fuel.density", 1e-9),
    ("fuel.indicated_efficiency", 1e-9),
    ("fuel.idle_fuel_rate", 1e3),
]


def _vehicle(field: str, value) -> dict:
    raw = copy.deepcopy(CAR)
    section, key = field.split(".")
    entry = raw[section][key]
    entry["value"] = value
    entry.pop("range", None)
    if entry.get("basis") == "calibrated":
        entry["basis"] = "assumed"
    return raw


@pytest.mark.parametrize(
    "field, value", VEHICLE_CASES, ids=[f"{f}={v if not isinstance(v, list) else 'list'}" for f, v in VEHICLE_CASES]
)
def test_vehicle_value_beyond_its_physical_bounds_is_refused(tmp_path, field, value):
    path = tmp_path / "v.toml"
    path.write_text(dumps(_vehicle(field, value)), encoding="utf-8")
    with pytest.raises(VehicleFileError) as info:
        load_vehicle(path)
    assert info.value.field == field
    assert info.value.path == str(path)
    assert re.search(r"must (all )?lie in [\[(]", str(info.value)), str(info.value)


def test_every_vehicle_number_documents_both_bounds():
    for section, fields in SCHEMA.items():
        for key, spec in fields.items():
            if spec.kind in ("number", "numbers", "integer"):
                assert re.search(r"[\[(]-?[\d.e+]+, [\d.e+]+\]", spec.allowed_text), (section, key, spec.allowed_text)


@pytest.mark.parametrize("field, value", [("body.mass", 1e-9), ("fuel.density", 1e300), ("tyres.radius", 100.0)])
def test_bad_vehicle_is_blamed_on_the_vehicle_not_the_pi(tmp_path, capsys, field, value):
    (tmp_path / "v.toml").write_text(dumps(_vehicle(field, value)), encoding="utf-8")
    path = _scenario(tmp_path, vehicle="v.toml")
    line = _assert_one_line(capsys, ["run", path, "--out", str(tmp_path / "out")], "'vehicle'", f"'{field}'")
    assert "controllers.pi" not in line


def test_bundled_vehicles_are_inside_the_bounds():
    for name in ("car", "car_thesis_engine", "truck"):
        assert load_vehicle(name).name


def test_bounds_allow_an_in_range_heavy_vehicle():
    raw = _vehicle("body.mass", 150e3)
    assert parse_vehicle(raw).body.mass == 150e3


# --- cycle CSV files: strict numbers, UTF-8, sizes -------------------------------------------

CSV_CASES = [
    ("underscore", "time_s,speed_kmh\n0,0\n1,8_0\n", "row 3"),
    ("hex", "time_s,speed_kmh\n0,0\n1,0x50\n", "row 3"),
    ("nan", "time_s,speed_kmh\n0,0\n1,nan\n", "row 3"),
    ("inf", "time_s,speed_kmh\n0,0\n1,inf\n", "row 3"),
    ("infinity", "time_s,speed_kmh\n0,0\n1,-Infinity\n", "row 3"),
    ("words", "time_s,speed_kmh\n0,0\n1,eighty\n", "row 3"),
    ("arabic-digits", "time_s,speed_kmh\n0,0\n1,\u0668\u0660\n", "row 3"),
    ("full-width-digits", "time_s,speed_kmh\n0,0\n1,\uff18\uff10\n", "row 3"),
    ("empty-cell", "time_s,speed_kmh\n0,0\n1,\n", "row 3"),
    ("overflow", "time_s,speed_kmh\n0,0\n1,1e999\n", "values"),
    ("speed-1e6", "time_s,speed_kmh\n0,0\n1,1e6\n", "speed_kmh"),
    ("grade-1e3", "time_s,speed_kmh,grade_pct\n0,0,0\n1,10,1e3\n", "grade_pct"),
    ("time-back", "time_s,speed_kmh\n0,0\n1,10\n1,20\n", "row 4"),
    ("one-row", "time_s,speed_kmh\n0,0\n", ""),
    ("no-header", "0,0\n1,10\n", "header"),
    ("empty", "", ""),
]


@pytest.mark.parametrize("text, field", [c[1:] for c in CSV_CASES], ids=[c[0] for c in CSV_CASES])
def test_bad_cycle_csv_is_refused_naming_file_and_field(tmp_path, text, field):
    path = tmp_path / "c.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InputFileError) as info:
        load_cycle_csv(path)
    assert info.value.path == str(path) and info.value.field == field
    assert info.value.kind == "cycle file"


def test_strict_numbers_still_accept_decimal_forms(tmp_path):
    path = tmp_path / "c.csv"
    path.write_text("time_s,speed_kmh\n0, 0\n1.5,+8.0e1\n2.,.5\n", encoding="utf-8")
    cycle = load_cycle_csv(path)
    assert list(cycle.time) == [0.0, 1.5, 2.0]
    assert cycle.speed * 3.6 == pytest.approx([0.0, 80.0, 0.5])


def test_underscore_cycle_value_is_one_cli_line(tmp_path, capsys):
    (tmp_path / "c.csv").write_text("time_s,speed_kmh\n0,0\n1,8_0\n2,0\n", encoding="utf-8")
    path = _scenario(tmp_path, reference={"cycle": "c.csv"}, initial_speed_kmh=0.0)
    _assert_one_line(capsys, ["run", path, "--out", str(tmp_path / "out")], "c.csv", "'row 3'", "'1,8_0'")


# --- bytes and files: UTF-8, size limits, devices, pipes, folders ------------------------------


def _latin1_case(tmp_path, kind):
    """A file of ``kind`` with one Latin-1 byte, and the command that reads it."""
    if kind == "cycle":
        (tmp_path / "c.csv").write_bytes(b"time_s,speed_kmh\n0,0\n1,\xe90\n2,0\n")
        return "c.csv", ["run", _scenario(tmp_path, reference={"cycle": "c.csv"}, initial_speed_kmh=0.0)]
    if kind == "scenario":
        path = tmp_path / "s.toml"
        path.write_bytes(dumps(BASE).replace("adversarial", "adversari\xe9l").encode("latin-1"))
        return "s.toml", ["run", str(path)]
    if kind == "vehicle":
        (tmp_path / "v.toml").write_bytes(dumps(CAR).replace("Volvo", "Volv\xf6").encode("latin-1"))
        return "v.toml", ["run", _scenario(tmp_path, vehicle="v.toml")]
    path = tmp_path / "study.toml"
    path.write_bytes(b'description = "\xe9tude"\ncontrollers = ["pi"]\n')
    return "study.toml", ["sweep", str(path)]


@pytest.mark.parametrize("kind", ["cycle", "scenario", "vehicle", "study"])
def test_latin1_byte_is_one_line_with_its_position(tmp_path, capsys, kind):
    name, args = _latin1_case(tmp_path, kind)
    line = _assert_one_line(capsys, [*args, "--out", str(tmp_path / "out")], name, "(the file must be UTF-8)")
    assert re.search(r"byte \d+ \(0x[0-9a-f]{2}\)", line), line


@pytest.mark.parametrize("kind", ["cycle", "scenario"])
def test_file_over_the_size_limit_is_refused_before_reading(tmp_path, kind):
    path = tmp_path / ("big.csv" if kind == "cycle" else "big.toml")
    with open(path, "wb") as handle:  # sparse: the size is checked, not the content read
        handle.truncate(MAX_INPUT_BYTES + 1)
    with pytest.raises(InputFileError, match="must be at most 10485760 bytes") as info:
        load_cycle_csv(path) if kind == "cycle" else load_scenario(path)
    assert info.value.path == str(path)


def test_file_at_the_size_limit_is_read(tmp_path):
    path = tmp_path / "edge.toml"
    text = 'description = "x"\n'
    path.write_text(text + "#" * (MAX_INPUT_BYTES - len(text) - 1) + "\n", encoding="utf-8")
    assert read_toml(path, InputFileError) == {"description": "x"}


@pytest.mark.parametrize("target", ["/dev/urandom", "/dev/zero", "folder"])
def test_non_regular_scenario_file_is_one_line(tmp_path, capsys, target):
    if target == "folder":
        target = str(tmp_path / "folder.toml")
        os.mkdir(target)
    _assert_one_line(capsys, ["run", target], target, "not a regular file")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
@pytest.mark.parametrize("kind", ["scenario", "cycle"])
def test_fifo_is_refused_without_blocking(tmp_path, capsys, kind):
    fifo = tmp_path / ("pipe.csv" if kind == "cycle" else "pipe.toml")
    os.mkfifo(fifo)  # opening it for reading would block: the file must be refused before
    if kind == "cycle":
        args = ["run", _scenario(tmp_path, reference={"cycle": "pipe.csv"}, initial_speed_kmh=0.0)]
    else:
        args = ["run", str(fifo)]
    _assert_one_line(capsys, args, "pipe.", "not a regular file")


def test_read_input_text_names_the_kind():
    with pytest.raises(InputFileError) as info:
        read_input_text("/dev/null", InputFileError, "cycle file")
    assert info.value.kind == "cycle file" and "/dev/null" in str(info.value)


def test_missing_file_is_still_file_not_found(tmp_path):
    with pytest.raises(ScenarioFileError, match="file not found"):
        load_scenario(tmp_path / "absent.toml")


# --- unbounded sizes: horizon, study grids, closed-loop samples, SUMO duration ----------------


def test_horizon_bound_is_documented_and_enforced():
    assert MPCSettings(horizon=MAX_HORIZON).horizon == MAX_HORIZON
    with pytest.raises(SettingError) as info:
        MPCSettings(horizon=MAX_HORIZON + 1)
    assert info.value.field == "horizon" and "[1, 500]" in str(info.value)


def test_study_with_a_huge_horizon_is_reported(tmp_path, capsys):
    path = tmp_path / "study.toml"
    path.write_text(
        'description = "x"\ncontrollers = ["mpc"]\nduration = 10.0\n[[part]]\nscenario = "car_steps"\n'
        'grid = { "mpc.horizon" = [100000000] }\n',
        encoding="utf-8",
    )
    _assert_one_line(
        capsys, ["sweep", str(path), "--out", str(tmp_path / "out")], "study.toml", "controllers.mpc.horizon", "500"
    )


def test_study_loader_alone_accepts_only_what_the_settings_accept(tmp_path):
    from speedmpc.mpc.controllers.registry import check_controller_tables

    path = tmp_path / "study.toml"
    path.write_text(
        'description = "x"\ncontrollers = ["mpc"]\n[[part]]\nscenario = "car_steps"\n'
        'grid = { "mpc.horizon" = [10, 501] }\n',
        encoding="utf-8",
    )
    with pytest.raises(SpeedmpcError, match=r"horizon.*\[1, 500\]"):
        load_study(path, check_scenario=check_controller_tables)


@pytest.mark.parametrize("duration", [1e12, 604800.0 * 2])
def test_closed_loop_refuses_too_many_samples_before_allocating(car_model, duration):
    case = DrivingCase(duration=duration, speed_ref=Profile.constant(0.0))
    controller = PIController(car_model, PISettings(kp=1.0, ti=1.0, sample_time=0.01))
    with pytest.raises(SettingError) as info:
        ClosedLoop(car_model, controller, case)
    assert info.value.field == "duration" and f"{MAX_SAMPLES:,}" in str(info.value) and "0.01" in str(info.value)


@pytest.mark.parametrize("duration", ["1e12", "inf", "nan", "0", "-5", "604801"])
def test_sumo_duration_is_bounded(capsys, duration):
    _assert_one_line(capsys, ["sumo", "car_steps", f"--duration={duration}"], "--duration", "at most 604800")


# --- nothing raises anything but SpeedmpcError ------------------------------------------------


def test_no_refused_case_raises_anything_else(tmp_path):
    """Every refusal above, through the loaders, is a SpeedmpcError and nothing else."""
    calls = []
    for i, (_, changes, _, _) in enumerate(SCENARIO_CASES):
        path = _scenario(tmp_path, f"s{i}.toml", **changes)
        calls.append(lambda p=path: _check_tables(p))
    for i, (field, value) in enumerate(VEHICLE_CASES):
        path = tmp_path / f"v{i}.toml"
        path.write_text(dumps(_vehicle(field, value)), encoding="utf-8")
        calls.append(lambda p=path: load_vehicle(p))
    for i, (_, text, _) in enumerate(CSV_CASES):
        path = tmp_path / f"c{i}.csv"
        path.write_text(text, encoding="utf-8")
        calls.append(lambda p=path: load_cycle_csv(p))
    for call in calls:
        try:
            call()
        except SpeedmpcError as exc:
            assert "\n" not in str(exc)
        except Exception as exc:  # noqa: BLE001 - the point of the test
            pytest.fail(f"{type(exc).__name__} instead of a SpeedmpcError: {exc}")
        else:
            pytest.fail("a refused case was accepted")


@pytest.fixture(scope="module")
def car_model():
    return build_vehicle(load_vehicle("car"))
