"""The run outputs: CSV columns with units, grade, fallback and deadline columns, figures and colours."""

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest
from matplotlib.ticker import MaxNLocator

from speedmpc.mpc.controllers.base import Command, Controller, Fallback
from speedmpc.mpc.reporting.formats import COLORS, PALETTE, controller_colors
from speedmpc.mpc.reporting.runs import has_road_profile, run_figures, series_csv, write_compare, write_run
from speedmpc.mpc.simulation.closed_loop import SERIES, SERIES_COLUMNS, run_closed_loop
from speedmpc.mpc.simulation.metrics import METRIC_NAMES
from speedmpc.mpc.simulation.scenario_run import run_scenario
from speedmpc.scenarios.scenario import load_scenario

UNITS = ("_s", "_m", "_mps", "_mps2", "_mps3", "_pct", "_radps", "_nm", "_kgps")
UNITLESS = {"throttle", "brake", "gear", "solver_status", "fallback", "deadline_miss"}


class Flagging(Controller):
    """Constant throttle; every third step reports a missed deadline, every fifth a fallback."""

    name = "flagging"

    def __init__(self):
        super().__init__(0.2)
        self.k = 0

    def reset(self) -> None:
        self.k = 0

    def step(self, observation) -> Command:
        k, self.k = self.k, self.k + 1
        fallback = Fallback.PI if k % 5 == 0 else Fallback.NONE
        return Command(0.3, 0.0, fallback=fallback, deadline_missed=k % 3 == 0)


def _read(text: str) -> list[dict]:
    return list(csv.DictReader(text.splitlines()))


@pytest.fixture(scope="module")
def hill():
    """car_hill cut to 40 s (the climb starts at 1 km, about 32 s in) with PI and LPF."""
    scenario = load_scenario("car_hill")
    scenario = dataclasses.replace(scenario, case=dataclasses.replace(scenario.case, duration=40.0))
    return scenario, run_scenario(scenario, ["pi", "lpf"])


def test_every_column_names_its_unit():
    for key, column in SERIES_COLUMNS.items():
        assert column in UNITLESS or column.endswith(UNITS), column
        assert column.startswith(key)
    assert list(SERIES) == list(SERIES_COLUMNS)
    assert {"t_s", "v_mps", "v_ref_mps", "grade_pct", "fallback", "deadline_miss"} <= set(SERIES_COLUMNS.values())


def test_csv_of_every_controller_has_the_grade_in_percent_on_one_time_base(hill):
    scenario, results = hill
    for name, result in results.items():
        rows = _read(series_csv(result))
        assert list(rows[0]) == list(SERIES_COLUMNS.values())
        t = np.array([float(r["t_s"]) for r in rows])
        np.testing.assert_allclose(t, result.series["t"], atol=1e-9)
        s = np.array([float(r["s_m"]) for r in rows])
        grade = np.array([float(r["grade_pct"]) for r in rows])
        expected = 100 * np.tan(scenario.case.grade(s))
        np.testing.assert_allclose(grade, expected, rtol=1e-5, atol=1e-3, err_msg=name)
        assert grade.max() == pytest.approx(5.0, abs=1e-3)  # the 5 % climb is reached
        assert {r["fallback"] for r in rows} <= {"0", "1"} and {r["deadline_miss"] for r in rows} == {"0"}


def test_fallback_and_deadline_miss_columns_and_metrics(car):
    scenario = load_scenario("car_steps")
    case = dataclasses.replace(scenario.case, duration=2.8)
    result = run_closed_loop(car, Flagging(), case)
    rows = _read(series_csv(result))
    k = np.arange(len(rows))
    assert [int(r["deadline_miss"]) for r in rows] == list((k % 3 == 0).astype(int))
    assert [int(r["fallback"]) for r in rows] == list((k % 5 == 0).astype(int))
    assert result.metrics["deadline_misses"] == int(np.count_nonzero(k % 3 == 0)) == 5
    assert result.metrics["fallbacks"] == 3


def test_command_has_no_missed_deadline_by_default():
    assert Command(0.1, 0.0).deadline_missed is False


def test_compare_csv_has_fallbacks_and_deadline_misses(hill, tmp_path):
    scenario, results = hill
    write_compare(tmp_path, [(scenario, results)])
    with open(tmp_path / "compare.csv", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert {"fallbacks", "deadline_misses"} <= set(rows[0]) and [r["deadline_misses"] for r in rows] == ["0", "0"]
    markdown = (tmp_path / "compare.md").read_text(encoding="utf-8")
    assert "| fallbacks | deadline_misses |" in markdown


def test_run_files_have_the_new_columns(hill, tmp_path):
    scenario, results = hill
    write_run(tmp_path, scenario, results)
    with open(Path(tmp_path) / "metrics.csv", encoding="utf-8") as handle:
        header = next(csv.reader(handle))
    assert header == ["controller", *METRIC_NAMES, "status"] and "deadline_misses" in header
    with open(Path(tmp_path) / "pi.csv", encoding="utf-8") as handle:
        assert next(csv.reader(handle)) == list(SERIES_COLUMNS.values())


def test_a_road_profile_adds_a_grade_panel(hill):
    scenario, results = hill
    assert has_road_profile(scenario)
    speed = run_figures(scenario, results)["speed.png"]
    assert len(speed.axes) == 2 and "grade" in speed.axes[1].get_ylabel()
    flat = load_scenario("car_steps")
    assert not has_road_profile(flat)
    flat_results = {"pi": results["pi"]}
    assert len(run_figures(flat, flat_results)["speed.png"].axes) == 1


def test_gear_ticks_are_integers_and_axes_fit_the_signals(hill):
    scenario, results = hill
    figs = run_figures(scenario, results)
    gear_axis = figs["gear.png"].axes[0]
    assert isinstance(gear_axis.yaxis.get_major_locator(), MaxNLocator)
    assert all(float(t).is_integer() for t in gear_axis.get_yticks())
    low, high = figs["acceleration.png"].axes[0].get_ylim()
    a = np.concatenate([r.series["a"] for r in results.values()])
    assert low <= a.min() and high >= a.max()
    assert high < scenario.case.comfort.accel and low > -scenario.case.comfort.decel  # limits do not set the range
    brake_axis = figs["throttle_brake.png"].axes[1]
    brake = np.concatenate([r.series["brake"] for r in results.values()])
    assert brake_axis.get_ylim()[1] == pytest.approx(brake.max() + 0.1 * max(brake.max(), 0.01))


def test_user_named_controllers_get_distinct_colours():
    names = ["mpc", "pi", "lpf", "mine", "yours", *(f"c{i}" for i in range(40))]
    colors = controller_colors(names)
    assert len(set(colors.values())) == len(names)
    assert [colors[n] for n in ("mpc", "pi", "lpf")] == [COLORS[n] for n in ("mpc", "pi", "lpf")]
    assert [colors["mine"], colors["yours"]] == list(PALETTE[:2])


def test_figures_of_user_named_controllers_use_distinct_colours(hill):
    scenario, results = hill
    renamed = {name: results[key] for name, key in (("pi", "pi"), ("a", "lpf"), ("b", "pi"), ("c", "lpf"))}
    lines = run_figures(scenario, renamed)["acceleration.png"].axes[0].get_lines()
    colours = [line.get_color() for line in lines if line.get_label() in renamed]
    assert len(colours) == 4 and len(set(colours)) == 4
