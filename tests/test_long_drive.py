"""Long drives in segments: the same samples as one run, metrics accumulated exactly, flat memory."""

import csv

import numpy as np
import pytest

from speedmpc.benchmarks.memory_soak import repeated_nedc
from speedmpc.mpc.controllers.pi.controller import PIController
from speedmpc.mpc.controllers.pi.tuning import tune_pi
from speedmpc.mpc.simulation.closed_loop import SERIES, SERIES_COLUMNS, run_closed_loop
from speedmpc.mpc.simulation.long_drive import run_long_drive
from speedmpc.scenarios.case import DrivingCase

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
