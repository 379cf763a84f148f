"""Scenario files: bundled scenarios, round trips, short closed-loop runs, drive cycles, bad input."""

import copy
import math
import re
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from speedmpc.models.constants import KMH
from speedmpc.models.errors import InputFileError
from speedmpc.mpc.cli import main
from speedmpc.mpc.simulation.scenario_run import run_scenario
from speedmpc.scenarios.cycles import load_cycle_csv, nedc
from speedmpc.scenarios.errors import ScenarioFileError
from speedmpc.scenarios.scenario import bundled_scenario_names, dumps, load_scenario, parse_scenario

EXPECTED_SCENARIOS = {
    "thesis_car_full_throttle",
    "thesis_truck_full_throttle",
    "thesis_car_ranged",
    "thesis_truck_ranged",
    "car_steps",
    "truck_steps",
    "car_hill",
    "truck_hill",
    "truck_rolling_hills",
    "car_headwind_gust",
    "car_speed_zones",
    "car_nedc",
}


def _bundled_text(name: str) -> str:
    return (resources.files("speedmpc.scenarios") / "files" / f"{name}.toml").read_text(encoding="utf-8")


def _closed_loop_names() -> list[str]:
    names = []
    for name in bundled_scenario_names():
        if tomllib.loads(_bundled_text(name)).get("kind", "closed_loop") == "closed_loop":
            names.append(name)
    return names


# --------------------------------------------------------------------------- 1. bundled scenarios


def test_bundled_scenarios_include_the_study_set():
    assert EXPECTED_SCENARIOS <= set(bundled_scenario_names())


@pytest.mark.parametrize("name", bundled_scenario_names())
def test_every_bundled_scenario_loads_with_a_one_line_description(name):
    scenario = load_scenario(name)
    assert scenario.name == name
    assert scenario.description.strip()
    assert "\n" not in scenario.description
    assert scenario.kind in ("closed_loop", "open_loop")
    assert scenario.case.duration > 0
    if scenario.kind == "closed_loop":
        assert scenario.case.speed_ref is not None and scenario.controllers
    else:
        assert scenario.open_loop is not None and scenario.case.speed_ref is None


# --------------------------------------------------------------------------- 2. round trip


@pytest.mark.parametrize("name", bundled_scenario_names())
def test_dumps_round_trips_every_bundled_scenario(name):
    scenario = load_scenario(name)
    text = dumps(scenario.raw)
    again = parse_scenario(tomllib.loads(text), scenario.path)
    assert again == scenario
    assert again.raw == scenario.raw
    assert dumps(tomllib.loads(text)) == text
    assert dumps(again.raw) == text


# --------------------------------------------------------------------------- 3. short closed-loop runs

SHORT_DURATION = {"car_nedc": 30.0, "car_steps": 14.0, "car_headwind_gust": 14.0}
"""Shortened durations [s]: the car's first step and the gust are included, and on the NEDC the car moves.
(truck_steps stays at 6 s: as its first step enters the horizon the sqp MPC hits its iteration limit for
about 25 samples, which is counted as fallbacks by design and would dominate a short run.)"""


def _short(name: str, duration: float | None = None):
    scenario = load_scenario(name)
    raw = copy.deepcopy(scenario.raw)
    raw["duration"] = duration if duration is not None else SHORT_DURATION.get(name, 6.0)
    return parse_scenario(raw, scenario.path)


@pytest.mark.parametrize("name", _closed_loop_names())
def test_short_version_of_each_closed_loop_scenario_runs(name):
    scenario = _short(name)
    controllers = list(scenario.controllers)
    results = run_scenario(scenario)
    assert list(results) == controllers
    for controller, result in results.items():
        assert result.success, (controller, result.status, result.message)
        rms = result.metrics["rms_speed_error_mps"]
        v_ref = np.asarray(result.series["v_ref"], dtype=float)
        span = max(np.max(v_ref), scenario.case.speed0) - min(np.min(v_ref), scenario.case.speed0)
        assert math.isfinite(rms) and rms <= span + 1.0, (controller, rms)  # tracks; never diverges
        assert abs(result.series["t"][-1] - scenario.case.duration) < scenario.sample_time + 1e-9
    mpc = results["mpc"]
    steps = len(mpc.series["t"])
    assert mpc.metrics["fallbacks"] <= max(2, 0.1 * steps), mpc.metrics["fallbacks"]
    if name == "car_nedc":
        assert max(np.max(r.series["v"]) for r in results.values()) > 10 * KMH


# --------------------------------------------------------------------------- 4. NEDC

ECE15_BREAKPOINTS = [
    (0, 0),
    (11, 0),
    (15, 15),
    (23, 15),
    (25, 10),
    (28, 0),
    (49, 0),
    (54, 15),
    (56, 15),
    (61, 32),
    (85, 32),
    (93, 10),
    (96, 0),
    (117, 0),
    (122, 15),
    (124, 15),
    (133, 35),
    (135, 35),
    (143, 50),
    (155, 50),
    (163, 35),
    (176, 35),
    (178, 35),
    (185, 10),
    (188, 0),
    (195, 0),
]
EUDC_BREAKPOINTS = [
    (0, 0),
    (20, 0),
    (25, 15),
    (27, 15),
    (36, 35),
    (38, 35),
    (46, 50),
    (48, 50),
    (61, 70),
    (111, 70),
    (119, 50),
    (188, 50),
    (201, 70),
    (251, 70),
    (286, 100),
    (316, 100),
    (336, 120),
    (346, 120),
    (362, 80),
    (370, 50),
    (380, 0),
    (400, 0),
]
"""NEDC breakpoints of docs/cycles.md (typed again here, independent of speedmpc.scenarios.cycles)."""


def _nedc_breakpoints():
    points = [(t + 195 * i, v) for i in range(4) for t, v in ECE15_BREAKPOINTS]
    points += [(t + 780, v) for t, v in EUDC_BREAKPOINTS]
    return points


def test_nedc_duration_distance_and_top_speed():
    cycle = nedc()
    assert cycle.time[0] == 0.0 and cycle.duration == pytest.approx(1180.0)
    assert np.all(np.diff(cycle.time) > 0)
    # hand check: one ECE-15 is 3666 km/h*s = 1018.3 m, the EUDC 25037.5 km/h*s = 6954.9 m -> 11028 m
    assert cycle.distance == pytest.approx(11007.0, rel=0.01)
    assert cycle.distance == pytest.approx((4 * 3666.0 + 25037.5) / 3.6, abs=1.0)
    assert np.max(cycle.speed) / KMH == pytest.approx(120.0)


@pytest.mark.parametrize(
    "t, kmh",
    [
        (61, 32),
        (85, 32),
        (195 + 143, 50),
        (390 + 133, 35),
        (780 + 111, 70),
        (780 + 316, 100),
        (780 + 336, 120),
        (780 + 346, 120),
        (1180, 0),
    ],
)
def test_nedc_speed_at_breakpoints(t, kmh):
    cycle = nedc()
    assert np.interp(t, cycle.time, cycle.speed) / KMH == pytest.approx(kmh, abs=1e-9)
    assert load_scenario("car_nedc").case.speed_ref(float(t)) / KMH == pytest.approx(kmh, abs=1e-9)


def test_nedc_follows_every_breakpoint():
    cycle = nedc()
    t_bp, v_bp = np.array(_nedc_breakpoints(), dtype=float).T
    assert np.allclose(np.interp(t_bp, cycle.time, cycle.speed) / KMH, v_bp, atol=1e-9)
    # and nothing else in between: the cycle is linear between the breakpoints
    t_fine = np.arange(0.0, 1180.0, 0.5)
    assert np.allclose(np.interp(t_fine, cycle.time, cycle.speed) / KMH, np.interp(t_fine, t_bp, v_bp), atol=1e-9)


def test_nedc_scenario_reference_and_repeat(tmp_path):
    scenario = load_scenario("car_nedc")
    assert scenario.case.duration == pytest.approx(1180.0)
    raw = copy.deepcopy(scenario.raw)
    raw["reference"]["repeat"] = 2
    raw["duration"] = 2360.0
    twice = parse_scenario(raw, scenario.path)
    assert twice.case.speed_ref(1180.0 + 61.0) / KMH == pytest.approx(32.0)
    assert twice.case.speed_ref(1180.0 + 780.0 + 336.0) / KMH == pytest.approx(120.0)


# --------------------------------------------------------------------------- 5. user cycle CSV

GOOD_CSV = "time_s,speed_kmh,grade_pct\n0,0,0\n10,36,1\n30,72,2\n40,72,-1\n"


def _cycle_scenario(folder: Path, cycle: str, road: str = "") -> Path:
    path = folder / "user_cycle.toml"
    path.write_text(
        f'description = "user cycle"\nvehicle = "car"\nduration = 40.0\n\n[reference]\ncycle = "{cycle}"\n{road}\n'
        "[controllers.pi]\n",
        encoding="utf-8",
    )
    return path


def test_user_cycle_csv_relative_to_the_scenario_file(tmp_path, monkeypatch):
    scenarios = tmp_path / "scenarios"
    scenarios.mkdir()
    (scenarios / "my.csv").write_text(GOOD_CSV, encoding="utf-8")
    path = _cycle_scenario(scenarios, "my.csv")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    scenario = load_scenario(path)
    for t, kmh in ((0.0, 0.0), (10.0, 36.0), (20.0, 54.0), (30.0, 72.0), (40.0, 72.0)):
        assert scenario.case.speed_ref(t) / KMH == pytest.approx(kmh)
    # the grade column is by distance: 0-10 s covers 50 m at 1 %, 10-30 s 300 m more at 2 %
    assert scenario.case.grade(50.0) == pytest.approx(math.atan(0.01))
    assert scenario.case.grade(350.0) == pytest.approx(math.atan(0.02))

    cycle = load_cycle_csv(scenarios / "my.csv")
    assert cycle.duration == 40.0 and cycle.distance == pytest.approx(50.0 + 300.0 + 200.0)


def test_user_cycle_csv_without_grade_and_with_a_road(tmp_path):
    (tmp_path / "flat.csv").write_text("time_s,speed_kmh\n5,0\n15,36\n", encoding="utf-8")
    scenario = load_scenario(_cycle_scenario(tmp_path, "flat.csv", "[road]\ngrade = [[0, 0], [100, 3]]\n"))
    assert scenario.case.speed_ref(5.0) / KMH == pytest.approx(18.0)  # times shifted to start at 0
    assert scenario.case.grade(100.0) == pytest.approx(math.atan(0.03))
    cycle = load_cycle_csv(tmp_path / "flat.csv")
    assert cycle.grade is None and cycle.time[0] == 0.0


def test_cycle_csv_with_grade_and_a_road_is_refused(tmp_path):
    (tmp_path / "my.csv").write_text(GOOD_CSV, encoding="utf-8")
    path = _cycle_scenario(tmp_path, "my.csv", "[road]\ngrade = [[0, 0], [100, 3]]\n")
    with pytest.raises(ScenarioFileError) as info:
        load_scenario(path)
    assert info.value.field == "road" and str(path) in str(info.value)


BAD_CSV = {
    "bad_header": "time,speed\n0,0\n1,1\n",
    "non_increasing_time": "time_s,speed_kmh\n0,0\n5,10\n5,20\n",
    "decreasing_time": "time_s,speed_kmh\n0,0\n5,10\n4,20\n",
    "non_numeric": "time_s,speed_kmh\n0,0\n5,fast\n",
    "negative_speed": "time_s,speed_kmh\n0,0\n5,-3\n",
    "too_fast": "time_s,speed_kmh\n0,0\n5,301\n",
    "grade_above_30": "time_s,speed_kmh,grade_pct\n0,0,0\n5,10,31\n",
    "wrong_column_count": "time_s,speed_kmh\n0,0\n5,10,2\n",
    "one_row": "time_s,speed_kmh\n0,0\n",
    "empty": "",
    "nan": "time_s,speed_kmh\n0,0\n5,nan\n",
}


@pytest.mark.parametrize("case", sorted(BAD_CSV))
def test_bad_cycle_csv_raises_naming_the_file(case, tmp_path):
    csv_path = tmp_path / f"{case}.csv"
    csv_path.write_text(BAD_CSV[case], encoding="utf-8")
    with pytest.raises(InputFileError) as info:
        load_cycle_csv(csv_path)
    assert info.value.path == str(csv_path) and str(csv_path) in str(info.value)
    assert "cycle file" in str(info.value)
    with pytest.raises(InputFileError) as info:
        load_scenario(_cycle_scenario(tmp_path, csv_path.name))
    assert str(csv_path) in str(info.value)


def test_missing_cycle_csv_raises_naming_the_file(tmp_path):
    with pytest.raises(InputFileError) as info:
        load_scenario(_cycle_scenario(tmp_path, "absent.csv"))
    assert str(tmp_path / "absent.csv") in str(info.value)


def test_bad_cycle_csv_through_the_cli(tmp_path, capsys):
    (tmp_path / "bad.csv").write_text(BAD_CSV["negative_speed"], encoding="utf-8")
    path = _cycle_scenario(tmp_path, "bad.csv")
    out = tmp_path / "o"
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("speedmpc: error: cycle file") and err.count("\n") == 1 and "bad.csv" in err
    assert not out.exists()


# --------------------------------------------------------------------------- 6. malformed scenarios


def _sub(old: str, new: str, count: int = 1):
    """An edit replacing ``old`` (which must occur in the text) by ``new``."""

    def edit(text, folder):
        assert old in text, f"the base scenario no longer contains {old!r}"
        return text.replace(old, new, count)

    return edit


def _drop_line(start: str):
    def edit(text, folder):
        lines = text.splitlines(keepends=True)
        kept = [line for line in lines if not line.startswith(start)]
        assert len(kept) == len(lines) - 1, f"the base scenario has no single line starting {start!r}"
        return "".join(kept)

    return edit


def _append(extra: str):
    return lambda text, folder: text + "\n" + extra + "\n"


def _drop_controllers(replacement: str = ""):
    def edit(text, folder):
        head, found, _ = text.partition("[controllers.")
        assert found, "the base scenario has no controller tables"
        return head + replacement

    return edit


def _bad_vehicle_file(text, folder):
    (folder / "broken_vehicle.toml").write_text("name = 'x'\n[body\n", encoding="utf-8")
    return _sub('vehicle = "car"', 'vehicle = "broken_vehicle.toml"')(text, folder)


STEPS_LINE = "steps = [[0, 80], [10, 100], [40, 70], [70, 90]]"
RANGES_LINE = "ranges_kmh = [[30, 50], [50, 80], [70, 120]]"

# (id, base bundled scenario, edit, expected dotted field)
LOAD_CASES = [
    ("malformed_toml", "car_steps", _sub("[reference]", "[reference"), ""),
    ("unknown_top_level_key", "car_steps", lambda t, f: 'colour = "red"\n' + t, "colour"),
    ("missing_description", "car_steps", _drop_line("description"), "description"),
    (
        "empty_description",
        "car_steps",
        lambda t, f: re.sub(r'^description = ".*"$', 'description = " "', t, flags=re.M),
        "description",
    ),
    ("missing_vehicle", "car_steps", _drop_line("vehicle"), "vehicle"),
    ("unknown_vehicle_name", "car_steps", _sub('vehicle = "car"', 'vehicle = "bus"'), "vehicle"),
    ("missing_vehicle_file", "car_steps", _sub('vehicle = "car"', 'vehicle = "absent.toml"'), "vehicle"),
    ("bad_vehicle_file", "car_steps", _bad_vehicle_file, "vehicle"),
    ("bad_kind", "car_steps", _sub('vehicle = "car"', 'vehicle = "car"\nkind = "hybrid"'), "kind"),
    ("zero_duration", "car_steps", _sub("duration = 100.0", "duration = 0.0"), "duration"),
    ("negative_duration", "car_steps", _sub("duration = 100.0", "duration = -5.0"), "duration"),
    ("missing_duration", "car_steps", _drop_line("duration"), "duration"),
    ("text_duration", "car_steps", _sub("duration = 100.0", 'duration = "long"'), "duration"),
    ("sample_time_not_multiple", "car_steps", _sub("sample_time = 0.2", "sample_time = 0.015"), "sample_time"),
    ("sample_time_too_large", "car_steps", _sub("sample_time = 0.2", "sample_time = 10.0"), "sample_time"),
    (
        "negative_initial_speed",
        "car_steps",
        _sub("initial_speed_kmh = 80.0", "initial_speed_kmh = -5.0"),
        "initial_speed_kmh",
    ),
    ("negative_payload", "car_steps", _sub("sample_time = 0.2", "sample_time = 0.2\npayload_kg = -1.0"), "payload_kg"),
    ("reference_missing", "car_steps", _sub(f"[reference]\n{STEPS_LINE}\n", ""), "reference"),
    ("reference_not_a_table", "car_steps", _sub(f"[reference]\n{STEPS_LINE}\n", 'reference = "fast"\n'), "reference"),
    ("two_reference_types", "car_steps", _sub("[reference]", "[reference]\nspeed_kmh = 80.0"), "reference"),
    ("unknown_reference_key", "car_steps", _sub("[reference]", "[reference]\nfoo = 1"), "reference.foo"),
    (
        "steps_not_increasing",
        "car_steps",
        _sub(STEPS_LINE, "steps = [[0, 80], [10, 100], [10, 70]]"),
        "reference.steps[2]",
    ),
    ("steps_not_pairs", "car_steps", _sub(STEPS_LINE, "steps = [[0, 80], [10]]"), "reference.steps[1]"),
    ("steps_empty", "car_steps", _sub(STEPS_LINE, "steps = []"), "reference.steps"),
    ("speed_out_of_range", "car_steps", _sub(STEPS_LINE, "steps = [[0, 80], [10, 400]]"), "reference.steps[1]"),
    ("negative_reference_speed", "car_steps", _sub(STEPS_LINE, "speed_kmh = -1.0"), "reference.speed_kmh"),
    ("repeat_without_cycle", "car_steps", _sub("[reference]", "[reference]\nrepeat = 2"), "reference.repeat"),
    ("repeat_zero", "car_steps", _sub(STEPS_LINE, 'cycle = "NEDC"\nrepeat = 0'), "reference.repeat"),
    ("unknown_cycle_name", "car_steps", _sub(STEPS_LINE, 'cycle = "FTP75"'), "reference.cycle"),
    ("bad_wltc_class", "car_steps", _sub(STEPS_LINE, 'cycle = "WLTC class9"'), "reference.cycle"),
    ("grade_above_30", "car_steps", _append("[road]\ngrade = [[0, 0], [100, 31]]"), "road.grade[1]"),
    ("grade_and_pieces", "car_steps", _append("[road]\ngrade = [[0, 0]]\npieces = [[100, 1]]"), "road"),
    ("piece_zero_length", "car_steps", _append("[road]\npieces = [[100, 0], [0, 2]]"), "road.pieces"),
    ("unknown_road_key", "car_steps", _append("[road]\nslope = 2"), "road.slope"),
    ("bad_headwind_pair", "car_steps", _append("[wind]\nheadwind = [[0, 0], [10]]"), "wind.headwind[1]"),
    ("headwind_time_not_increasing", "car_steps", _append("[wind]\nheadwind = [[5, 0], [1, 3]]"), "wind.headwind[1]"),
    ("speed_limit_zero", "car_steps", _append("[speed_limit]\nzones = [[0, 0]]"), "speed_limit.zones[0]"),
    ("comfort_accel_zero", "car_steps", _append("[comfort]\naccel = 0.0"), "comfort.accel"),
    ("comfort_decel_negative", "car_steps", _append("[comfort]\ndecel = -1.0"), "comfort.decel"),
    ("unknown_comfort_key", "car_steps", _append("[comfort]\nsnap = 1.0"), "comfort.snap"),
    ("controllers_missing", "car_steps", _drop_controllers(), "controllers"),
    ("controllers_empty", "car_steps", _drop_controllers("[controllers]\n"), "controllers"),
    ("unknown_controller_name", "car_steps", _append("[controllers.fuzzy]"), "controllers.fuzzy"),
    ("controller_not_a_table", "car_steps", _drop_controllers("[controllers]\nmpc = 1\n"), "controllers.mpc"),
    ("open_loop_in_closed_loop", "car_steps", _append("[open_loop]\nthrottle = 1.0"), "open_loop"),
    (
        "ranged_to_not_above_from",
        "thesis_car_ranged",
        _sub(RANGES_LINE, "ranges_kmh = [[30, 50], [50, 50]]"),
        "open_loop.ranges_kmh[1]",
    ),
    ("reference_in_open_loop", "thesis_car_ranged", _append("[reference]\nspeed_kmh = 50.0"), "reference"),
    ("open_loop_missing", "thesis_car_ranged", _sub(f"[open_loop]\nthrottle = 0.8\n{RANGES_LINE}", ""), "open_loop"),
    ("open_loop_zero_throttle", "thesis_car_ranged", _sub("throttle = 0.8", "throttle = 0.0"), "open_loop.throttle"),
    (
        "open_loop_ranges_and_desired",
        "thesis_car_ranged",
        _sub(RANGES_LINE, RANGES_LINE + "\nlpf_desired_kmh = 100"),
        "open_loop.lpf_desired_kmh",
    ),
    (
        "open_loop_missing_desired",
        "thesis_car_full_throttle",
        _drop_line("lpf_desired_kmh"),
        "open_loop.lpf_desired_kmh",
    ),
]
assert len(LOAD_CASES) >= 20

# Controller settings are checked by mpc/controllers/registry.py when the scenario runs (very short scenarios).
RUN_CASES = [
    ("unknown_mpc_setting", _sub('solver = "sqp"', 'solver = "sqp"\nfoo = 1'), "controllers.mpc.foo"),
    ("fixed_mpc_setting", _sub('solver = "sqp"', 'solver = "sqp"\nsample_time = 0.1'), "controllers.mpc.sample_time"),
    ("bad_mpc_solver", _sub('solver = "sqp"', 'solver = "acados"'), "controllers.mpc.solver"),
    ("unknown_pi_setting", _sub("[controllers.pi]", "[controllers.pi]\nbar = 1"), "controllers.pi.bar"),
    ("bad_lpf_model", _sub("[controllers.lpf]", '[controllers.lpf]\nmodel = "x"'), "controllers.lpf.model"),
    ("unknown_lpf_setting", _sub("[controllers.lpf]", "[controllers.lpf]\nfoo = 1"), "controllers.lpf.foo"),
]


def _write_case(folder: Path, base: str, edit, name: str = "bad.toml", short: bool = False) -> Path:
    text = _bundled_text(base)
    if short:
        text = _sub("duration = 100.0", "duration = 0.4")(text, folder)
    path = folder / name
    path.write_text(edit(text, folder), encoding="utf-8")
    return path


def _check_error(exc: ScenarioFileError, path: Path, field: str) -> None:
    assert exc.field == field
    message = str(exc)
    assert exc.path == str(path)
    assert message.startswith(f"scenario file '{path}': ")
    assert (f"field '{field}'" if field else "file") in message
    assert "\n" not in message


@pytest.mark.parametrize("base", ["car_steps", "thesis_car_ranged", "thesis_car_full_throttle"])
def test_base_texts_of_the_malformed_cases_are_valid(base, tmp_path):
    load_scenario(_write_case(tmp_path, base, lambda text, folder: text))


def test_short_base_of_the_run_cases_runs(tmp_path):
    results = run_scenario(load_scenario(_write_case(tmp_path, "car_steps", lambda t, f: t, short=True)))
    assert set(results) == {"mpc", "pi", "lpf"} and all(r.success for r in results.values())


@pytest.mark.parametrize("case_id, base, edit, field", LOAD_CASES, ids=[c[0] for c in LOAD_CASES])
def test_malformed_scenario_raises_naming_file_and_field(case_id, base, edit, field, tmp_path):
    path = _write_case(tmp_path, base, edit)
    with pytest.raises(ScenarioFileError) as info:
        load_scenario(path)
    _check_error(info.value, path, field)


def test_malformed_toml_message_says_so(tmp_path):
    path = _write_case(tmp_path, "car_steps", _sub("[reference]", "[reference"))
    with pytest.raises(ScenarioFileError, match="is not valid TOML"):
        load_scenario(path)


def test_missing_scenario_file_and_unknown_bundled_name(tmp_path):
    with pytest.raises(ScenarioFileError, match="file not found"):
        load_scenario(tmp_path / "absent.toml")
    with pytest.raises(ScenarioFileError, match="no bundled scenario of that name"):
        load_scenario("no_such_scenario")


@pytest.mark.parametrize("case_id, edit, field", RUN_CASES, ids=[c[0] for c in RUN_CASES])
def test_bad_controller_setting_raises_at_run_time(case_id, edit, field, tmp_path):
    path = _write_case(tmp_path, "car_steps", edit, short=True)
    scenario = load_scenario(path)
    with pytest.raises(ScenarioFileError) as info:
        run_scenario(scenario)
    _check_error(info.value, path, field)
    if case_id == "bad_mpc_solver":
        assert "'controllers.mpc.solver' = 'acados'" in str(info.value) and "sqp" in str(info.value)



# (id, controller, setting line) of values a scenario file must not get away with
UNCHECKED_SETTINGS = [
    ("mpc_horizon_bool", "mpc", "horizon = true"),
    ("mpc_speed_limit_text", "mpc", 'speed_limit = "no"'),
    ("mpc_grade_preview_text", "mpc", 'grade_preview = "no"'),
    ("mpc_line_search_negative", "mpc", "line_search_iterations = -1"),
    ("pi_feedforward_text", "pi", 'feedforward = "no"'),
]


@pytest.mark.parametrize("case_id, controller, line", UNCHECKED_SETTINGS, ids=[c[0] for c in UNCHECKED_SETTINGS])
def test_badly_typed_controller_setting_raises_at_run_time(case_id, controller, line, tmp_path):
    header = f"[controllers.{controller}]"
    path = _write_case(tmp_path, "car_steps", _sub(header, f"{header}\n{line}"), short=True)
    with pytest.raises(ScenarioFileError) as info:
        run_scenario(load_scenario(path), [controller])
    key = line.split(" = ")[0]
    assert info.value.field == f"controllers.{controller}.{key}"
    assert str(path) in str(info.value) and key in str(info.value)


def test_cli_run_with_boolean_mpc_horizon_prints_one_error_line(tmp_path, capsys):
    path = _write_case(tmp_path, "car_steps", _sub('solver = "sqp"', 'solver = "sqp"\nhorizon = true'), short=True)
    out = tmp_path / "o"
    assert main(["run", str(path), "--controllers", "mpc", "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith("speedmpc: error:") and "Traceback" not in captured.err
    assert not out.exists()


def test_unknown_or_unconfigured_controller_requested(tmp_path):
    path = _write_case(tmp_path, "car_steps", _sub("[controllers.lpf]\n", ""), short=True)
    scenario = load_scenario(path)
    with pytest.raises(ScenarioFileError) as info:
        run_scenario(scenario, ["fuzzy"])
    _check_error(info.value, path, "controllers")
    with pytest.raises(ScenarioFileError, match="not configured") as info:
        run_scenario(scenario, ["lpf"])
    _check_error(info.value, path, "controllers")


# --------------------------------------------------------------------------- 7. malformed scenarios via the CLI


def _check_cli_error(capsys, path: Path, field: str, out: Path, only_line: bool = True) -> None:
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    errors = [line for line in lines if line.startswith("speedmpc: error:")]
    assert len(errors) == 1, captured.err
    assert errors[0] == lines[-1] and captured.err.endswith("\n")
    assert "Traceback" not in captured.err and "Traceback" not in captured.out
    assert str(path) in errors[0] and ((f"field '{field}'" if field else "file") in errors[0])
    if only_line:
        assert len(lines) == 1 and captured.out == ""
    assert not out.exists()


@pytest.mark.parametrize("case_id, base, edit, field", LOAD_CASES, ids=[c[0] for c in LOAD_CASES])
def test_cli_run_of_malformed_scenario_prints_one_error_line(case_id, base, edit, field, tmp_path, capsys):
    path = _write_case(tmp_path, base, edit)
    out = tmp_path / "o"
    assert main(["run", str(path), "--out", str(out)]) == 2
    _check_cli_error(capsys, path, field, out)


@pytest.mark.parametrize("case_id, edit, field", RUN_CASES, ids=[c[0] for c in RUN_CASES])
def test_cli_run_with_bad_controller_setting_prints_one_error_line(case_id, edit, field, tmp_path, capsys):
    path = _write_case(tmp_path, "car_steps", edit, short=True)
    out = tmp_path / "o"
    assert main(["run", str(path), "--out", str(out)]) == 2
    # controllers before the bad one have run and drawn their progress bars on stderr
    _check_cli_error(capsys, path, field, out, only_line=False)
