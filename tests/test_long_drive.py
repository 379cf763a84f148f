"""Long drives in segments: the same samples as one run, metrics accumulated exactly, flat memory; streamed runs."""

import csv
import dataclasses
import math

import numpy as np
import pytest

from speedmpc.benchmarks.memory_soak import repeated_nedc
from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.atomic import MANIFEST
from speedmpc.mpc.cli import main
from speedmpc.mpc.cli.run import with_duration
from speedmpc.mpc.controllers.base import OK, Command
from speedmpc.mpc.controllers.pi.controller import PIController
from speedmpc.mpc.controllers.pi.tuning import tune_pi
from speedmpc.mpc.reporting.runs import series_csv
from speedmpc.mpc.simulation import long_drive, scenario_run
from speedmpc.mpc.simulation.closed_loop import SERIES, SERIES_COLUMNS, run_closed_loop
from speedmpc.mpc.simulation.long_drive import WHOLE_SERIES_METRICS, run_long_drive, run_streamed
from speedmpc.mpc.simulation.metrics import METRIC_NAMES
from speedmpc.mpc.simulation.scenario_run import run_scenario
from speedmpc.scenarios.case import DrivingCase
from speedmpc.scenarios.errors import ScenarioFileError
from speedmpc.scenarios.scenario import load_scenario

pytestmark = [
    pytest.mark.filterwarnings("ignore:stability_margins:UserWarning"),
    pytest.mark.filterwarnings("ignore:Badly conditioned filter coefficients"),
]

KMH = 1.0 / 3.6
EXACT = (
    "rms_speed_error_mps",
    "max_speed_error_mps",
    "rms_accel_mps2",
    "max_accel_mps2",
    "min_accel_mps2",
    "rms_jerk_mps3",
    "comfort_violations",
    "energy_wheel_kwh",
    "fuel_l_per_100km",
    "throttle_activity",
    "brake_activity",
    "fallbacks",
)


@pytest.fixture(scope="module")
def pi_settings(car):
    return tune_pi(car, 50 * KMH, 0.5, 60.0, 0.2).settings


def test_segments_give_the_samples_and_metrics_of_one_uninterrupted_run(car, pi_settings, tmp_path):
    case = DrivingCase(duration=90.0, speed_ref=repeated_nedc(90.0))  # launch, cruise and stop of the ECE-15
    whole = run_closed_loop(car, PIController(car, pi_settings), case)
    path = tmp_path / "series.csv"
    drive = run_long_drive(car, PIController(car, pi_settings), case, segment_s=17.0, series_path=path)
    assert drive.success and len(drive.segments) == 6  # 5 x 17 s + 5 s
    with open(path, encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == list(SERIES_COLUMNS.values()) and len(rows) - 1 == len(whole.t)
    for name in ("t", "s", "v", "a", "jerk", "throttle", "brake", "gear", "fuel_rate"):
        streamed = np.array([float(r[SERIES.index(name)]) for r in rows[1:]])
        np.testing.assert_allclose(streamed, whole.series[name], rtol=1e-5, atol=1e-9, err_msg=name)
    for name in EXACT:
        assert drive.metrics[name] == pytest.approx(whole.metrics[name], rel=1e-12, abs=1e-12), name
    assert drive.metrics["distance_km"] == pytest.approx(np.trapezoid(whole.v, whole.t) / 1e3, rel=1e-12)


def test_downsampled_series_keeps_every_nth_sample(car, pi_settings, tmp_path):
    case = DrivingCase(duration=12.0, speed_ref=repeated_nedc(12.0))
    path = tmp_path / "series.csv"
    run_long_drive(car, PIController(car, pi_settings), case, segment_s=2.6, series_path=path, keep_every=5)
    with open(path, encoding="utf-8") as handle:
        times = [float(r[0]) for r in list(csv.reader(handle))[1:]]
    np.testing.assert_allclose(times, np.arange(0.0, 12.0 + 1e-9, 1.0), atol=1e-9)


@pytest.mark.slow
def test_one_hour_drive_keeps_memory_flat(car, pi_settings, tmp_path):
    case = DrivingCase(duration=3600.0, speed_ref=repeated_nedc(3600.0))
    drive = run_long_drive(
        car, PIController(car, pi_settings), case, segment_s=600.0, series_path=tmp_path / "s.csv", keep_every=5
    )
    assert drive.success and len(drive.segments) == 6
    growth = drive.segments[-1].rss_mb - drive.segments[0].rss_mb
    print(f"\n1 h: wall {drive.segments[-1].wall_s:.0f} s, peak RSS {drive.segments[-1].peak_rss_mb:.1f} MB, "
          f"RSS growth after the first 10 min {growth:.1f} MB")
    assert growth < 10.0
    assert drive.metrics["rms_speed_error_mps"] < 0.5


class TimedPI(PIController):
    """The PI with a solve time that depends on the sample only (so two runs write the same CSV), optionally
    interrupted (``KeyboardInterrupt``, as Ctrl-C) at its ``stop_after``-th step."""

    def __init__(self, model, settings, stop_after=None):
        super().__init__(model, settings)
        self.steps, self.stop_after = 0, stop_after

    def step(self, observation):
        self.steps += 1
        if self.steps == self.stop_after:
            raise KeyboardInterrupt
        command = super().step(observation)
        return dataclasses.replace(command, solve_time=1e-4 * (1 + self.steps % 7))


def test_streamed_run_writes_the_csv_and_metrics_of_the_run_in_memory(car, pi_settings, tmp_path):
    case = DrivingCase(duration=40.0, speed_ref=repeated_nedc(40.0))
    whole = run_closed_loop(car, TimedPI(car, pi_settings), case)
    path = tmp_path / "pi.csv"
    streamed = run_streamed(car, TimedPI(car, pi_settings), case, path, segment_samples=70, figure_points=50)
    assert streamed.success and len(streamed.segments) == 3 and streamed.series_path == path
    assert path.read_text(encoding="utf-8") == series_csv(whole)  # every cell, every sample
    for name in METRIC_NAMES:
        if name in WHOLE_SERIES_METRICS:
            assert math.isnan(streamed.metrics[name]), name
        elif name.startswith("solve_time"):
            assert streamed.metrics[name] == pytest.approx(whole.metrics[name], rel=0.012), name
        else:
            assert streamed.metrics[name] == pytest.approx(whole.metrics[name], rel=1e-12, abs=1e-12), name
    assert streamed.series_every == 5 and len(streamed.t) <= 50  # 201 samples: every 5th for the figures
    np.testing.assert_array_equal(streamed.t, whole.t[::5])
    np.testing.assert_array_equal(streamed.v, whole.v[::5])


def test_interrupted_streamed_run_leaves_no_file(car, pi_settings, tmp_path):
    case = DrivingCase(duration=40.0, speed_ref=repeated_nedc(40.0))
    with pytest.raises(KeyboardInterrupt):
        run_streamed(car, TimedPI(car, pi_settings, stop_after=150), case, tmp_path / "pi.csv", segment_samples=70)
    assert list(tmp_path.iterdir()) == []  # neither the file nor its temporary


def _scenario_file(folder, duration, sample_time=0.2, controllers=("pi",)):
    path = folder / "long_pi.toml"
    tables = "\n".join(f"[controllers.{name}]" for name in controllers)
    path.write_text(
        f'description = "PI on steps"\nvehicle = "car"\nduration = {duration}\nsample_time = {sample_time}\n'
        f"initial_speed_kmh = 80.0\n\n[reference]\nsteps = [[0, 80], [5, 100], [12, 70]]\n\n{tables}\n",
        encoding="utf-8",
    )
    return path


def _without_solve_time(path):
    with open(path, encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    column = rows[0].index("solve_time_s")
    return [row[:column] + row[column + 1 :] for row in rows]


def test_speedmpc_run_streams_a_run_above_the_threshold(monkeypatch, tmp_path, capsys):
    scenario = _scenario_file(tmp_path, 20.0)  # 101 samples
    assert main(["run", str(scenario), "--out", str(tmp_path / "memory")]) == 0
    monkeypatch.setattr(scenario_run, "STREAM_SAMPLES", 99)  # just below the run's 100 sample intervals
    monkeypatch.setattr(long_drive, "SEGMENT_SAMPLES", 30)
    assert main(["run", str(scenario), "--out", str(tmp_path / "streamed")]) == 0
    memory, streamed = tmp_path / "memory", tmp_path / "streamed"
    assert sorted(p.name for p in memory.iterdir()) == sorted(p.name for p in streamed.iterdir())
    assert _without_solve_time(streamed / "pi.csv") == _without_solve_time(memory / "pi.csv")
    rows = {}
    for folder in (memory, streamed):
        with open(folder / "metrics.csv", encoding="utf-8") as handle:
            rows[folder.name] = next(csv.DictReader(handle))
    for name in EXACT + ("deadline_misses",):
        assert float(rows["streamed"][name]) == pytest.approx(float(rows["memory"][name]), rel=2e-6), name
    assert rows["streamed"]["overshoot_mps"] == "" and rows["memory"]["overshoot_mps"] != ""
    summary = (streamed / "summary.md").read_text(encoding="utf-8")
    assert "streamed in 4 segments" in summary and "the figures show every sample" in summary
    assert "overshoot_mps and settling_time_s are not computed" in summary
    assert "streamed in" not in (memory / "summary.md").read_text(encoding="utf-8")


def test_speedmpc_run_interrupted_while_streaming_leaves_no_series_file(monkeypatch, tmp_path, capsys):
    scenario = _scenario_file(tmp_path, 20.0)
    monkeypatch.setattr(scenario_run, "STREAM_SAMPLES", 10)
    steps = []

    def interrupted(self, observation):
        steps.append(observation.t)
        if len(steps) == 60:
            raise KeyboardInterrupt
        return Command(0.2, 0.0, OK)

    monkeypatch.setattr(PIController, "step", interrupted)
    out = tmp_path / "out"
    assert main(["run", str(scenario), "--out", str(out)]) == 130
    assert [p.name for p in out.iterdir()] == [MANIFEST]  # which names pi.csv, so a new run may use the folder
    assert main(["run", str(scenario), "--out", str(out)]) == 0  # uninterrupted now: the folder is reused
    assert len(_without_solve_time(out / "pi.csv")) == 1 + 101
    assert "files already written are complete" in capsys.readouterr().err


def test_long_closed_loops_are_accepted_up_to_a_week(tmp_path):
    week = _scenario_file(tmp_path, 604800.0, sample_time=0.01)  # 60 480 000 samples: streamed
    assert load_scenario(week).case.duration == 604800.0
    with pytest.raises(SpeedmpcError, match=r"\(0, 604800\]"):
        load_scenario(_scenario_file(tmp_path, 604801.0, sample_time=0.01))
    short = load_scenario(_scenario_file(tmp_path, 20.0, sample_time=0.01))
    assert with_duration(short, 604800.0).case.duration == 604800.0
    with pytest.raises(SpeedmpcError, match=r"at most 100000 s \(10,000,000 samples of 0.01 s in memory\)"):
        with_duration(short, 200000.0, streamed=False)


def test_a_baseline_too_long_for_memory_is_refused_before_running(tmp_path):
    scenario = load_scenario(_scenario_file(tmp_path, 604800.0, sample_time=0.01, controllers=("pi", "lpf")))
    with pytest.raises(ScenarioFileError, match="lpf is costed in memory: at most 10,000,000 samples"):
        run_scenario(scenario, series_dir=tmp_path)
    assert [p.name for p in tmp_path.iterdir()] == ["long_pi.toml"]
