"""Long drives (hours to days) in segments: memory that does not grow with simulated time.

:func:`run_long_drive` runs :func:`speedmpc.mpc.simulation.closed_loop.run_closed_loop` segment by segment,
carrying the plant state, the gearbox and the controller from one segment to the next (the
samples are those of one uninterrupted run), streams the time series to a CSV file
(optionally every ``keep_every``-th sample) and accumulates the metrics sample by sample
in :class:`RunningMetrics`, so only one segment is held in memory.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import resource
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from speedmpc.models.checks import is_integer
from speedmpc.models.dynamics import VehicleModel
from speedmpc.mpc.atomic import atomic_path
from speedmpc.mpc.controllers.base import Controller
from speedmpc.mpc.simulation.closed_loop import SERIES_COLUMNS, file_columns, run_closed_loop
from speedmpc.mpc.simulation.metrics import COMFORT_TOLERANCE
from speedmpc.scenarios.case import DrivingCase

SOLVE_TIME_BINS = np.logspace(-7, 1, 801)
"""Bin edges [s] of the solve-time histogram the percentiles are read from (1 % wide bins)."""


class RunningMetrics:
    """Metrics of :mod:`speedmpc.mpc.simulation.metrics` accumulated over segments in constant memory.

    Sums, extremes and trapezoidal integrals are exact (the same numbers
    :func:`speedmpc.mpc.simulation.metrics.compute_metrics` gives for the whole run); the solve-time median and
    99th percentile are read from a histogram (:data:`SOLVE_TIME_BINS`, within 1 %);
    overshoot and settling time need the whole series and are not computed.

    Parameters
    ----------
    sample_time : float
    comfort_accel, comfort_decel : float
        Comfort limits [m/s²] whose violations are counted.
    fuel_density : float
        [kg/m³].
    """

    def __init__(self, sample_time: float, comfort_accel: float, comfort_decel: float, fuel_density: float):
        self.ts, self.accel, self.decel, self.density = sample_time, comfort_accel, comfort_decel, fuel_density
        self.samples = 0
        self.sums = dict.fromkeys(("e2", "a2", "jerk2", "energy", "fuel", "distance", "throttle", "brake"), 0.0)
        self.max_error, self.max_a, self.min_a = 0.0, -math.inf, math.inf
        self.violations = self.fallbacks = 0
        self.histogram = np.zeros(len(SOLVE_TIME_BINS) - 1, dtype=np.int64)
        self.first_t = self.last = None

    def add(self, series: dict[str, np.ndarray]) -> None:
        """Add the samples of one segment (the series of a :class:`RunResult`)."""
        t, v, a = series["t"], series["v"], series["a"]
        e = v - series["v_ref"]
        power = np.maximum(series["wheel_power"], 0.0)
        columns = {"t": t, "v": v, "a": a, "power": power, "fuel": series["fuel_rate"]}
        columns.update(throttle=series["throttle"], brake=series["brake"])
        if self.last is not None:  # join the previous segment's last sample for differences and integrals
            columns = {k: np.concatenate([[self.last[k]], col]) for k, col in columns.items()}
        else:
            self.first_t = float(t[0])
        dt = np.diff(columns["t"])

        def trapezoid(y):
            return float(np.sum(0.5 * (y[1:] + y[:-1]) * dt))

        self.samples += len(t)
        self.sums["e2"] += float(np.sum(e**2))
        self.sums["a2"] += float(np.sum(a**2))
        self.sums["jerk2"] += float(np.sum((np.diff(columns["a"]) / self.ts) ** 2))
        self.sums["energy"] += trapezoid(columns["power"])
        self.sums["fuel"] += trapezoid(columns["fuel"])
        self.sums["distance"] += trapezoid(columns["v"])
        self.sums["throttle"] += float(np.sum(np.abs(np.diff(columns["throttle"]))))
        self.sums["brake"] += float(np.sum(np.abs(np.diff(columns["brake"]))))
        self.max_error = max(self.max_error, float(np.max(np.abs(e))))
        self.max_a, self.min_a = max(self.max_a, float(np.max(a))), min(self.min_a, float(np.min(a)))
        self.violations += int(
            np.count_nonzero((a > self.accel + COMFORT_TOLERANCE) | (a < -self.decel - COMFORT_TOLERANCE))
        )
        self.fallbacks += int(np.count_nonzero(series["fallback"]))
        solve = np.clip(series["solve_time"], SOLVE_TIME_BINS[0], SOLVE_TIME_BINS[-1])
        self.histogram += np.histogram(solve, SOLVE_TIME_BINS)[0]
        self.last = {k: col[-1] for k, col in columns.items()}

    def _percentile_ms(self, q: float) -> float:
        cumulative = np.cumsum(self.histogram)
        index = int(np.searchsorted(cumulative, q / 100 * cumulative[-1]))
        return 1e3 * math.sqrt(SOLVE_TIME_BINS[index] * SOLVE_TIME_BINS[index + 1])

    def metrics(self) -> dict[str, float]:
        """The accumulated metrics (names of :data:`speedmpc.mpc.simulation.metrics.METRIC_NAMES` where they apply)."""
        duration = self.last["t"] - self.first_t if self.samples > 1 else 0.0
        per_second = 1.0 / duration if duration > 0 else math.nan
        distance, fuel = self.sums["distance"], self.sums["fuel"]
        return {
            "rms_speed_error_mps": math.sqrt(self.sums["e2"] / self.samples),
            "max_speed_error_mps": self.max_error,
            "rms_accel_mps2": math.sqrt(self.sums["a2"] / self.samples),
            "max_accel_mps2": self.max_a,
            "min_accel_mps2": self.min_a,
            "rms_jerk_mps3": math.sqrt(self.sums["jerk2"] / max(self.samples - 1, 1)),
            "comfort_violations": self.violations,
            "energy_wheel_kwh": self.sums["energy"] / 3.6e6,
            "fuel_l_per_100km": (fuel / self.density * 1e3) / (distance / 1e5) if distance > 0 else math.nan,
            "throttle_activity": self.sums["throttle"] * per_second,
            "brake_activity": self.sums["brake"] * per_second,
            "solve_time_median_ms": self._percentile_ms(50),
            "solve_time_p99_ms": self._percentile_ms(99),
            "fallbacks": self.fallbacks,
            "distance_km": distance / 1e3,
            "duration_s": duration,
        }


@dataclass(frozen=True)
class SegmentReport:
    """Progress after one segment: simulated and wall time, memory."""

    segment: int
    simulated_s: float
    wall_s: float
    peak_rss_mb: float
    """Peak resident set size of this process so far (``getrusage``), MB."""
    rss_mb: float
    """Current resident set size, MB."""


@dataclass(frozen=True)
class LongDriveResult:
    """Accumulated metrics and status of a long drive, and where its series went."""

    metrics: dict[str, float]
    success: bool
    status: str
    message: str
    segments: list[SegmentReport]
    series_path: Path | None


def current_rss_mb() -> float:
    """Current resident set size of this process [MB] (Linux ``/proc``; ``nan`` elsewhere)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return math.nan
    return pages * resource.getpagesize() / 1e6


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far [MB] (``ru_maxrss`` is in KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6


def _write_rows(writer, series: dict[str, np.ndarray], keep_every: int, offset: int) -> None:
    columns = list(file_columns(series).values())
    for k in range((-offset) % keep_every, len(columns[0]), keep_every):
        writer.writerow([f"{col[k]:.6g}" if isinstance(col[k], float) else col[k] for col in columns])


def run_long_drive(
    model: VehicleModel,
    controller: Controller,
    case: DrivingCase,
    segment_s: float = 3600.0,
    plant_dt: float = 0.01,
    method: str = "rk",
    series_path: str | Path | None = None,
    keep_every: int = 1,
    on_segment: Callable[[SegmentReport], None] | None = None,
) -> LongDriveResult:
    """Run ``case`` (its whole ``duration``) in segments of ``segment_s``.

    Parameters
    ----------
    model, controller, case, plant_dt, method
        As for :func:`speedmpc.mpc.simulation.closed_loop.run_closed_loop`.
    segment_s : float
        Simulated time per segment [s] (a whole number of samples).
    series_path : str or Path, optional
        CSV file (columns :data:`speedmpc.mpc.simulation.closed_loop.SERIES_COLUMNS`) the series is streamed to; written
        atomically (it appears complete, when the drive ends).
    keep_every : int
        Write every ``keep_every``-th sample (1: all).
    on_segment : callable, optional
        Called with a :class:`SegmentReport` after every segment.

    Returns
    -------
    LongDriveResult
    """
    ts = controller.sample_time
    total = int(math.floor(case.duration / ts + 1e-9))
    per_segment = int(round(segment_s / ts))
    if per_segment < 1 or not is_integer(keep_every) or keep_every < 1:
        raise ValueError(
            f"run_long_drive: segment_s = {segment_s} s and keep_every = {keep_every!r}: both must be >= 1 sample"
        )
    metrics = RunningMetrics(ts, case.comfort.accel, case.comfort.decel, model.params.fuel.density)
    reports, start, wall, done = [], None, time.perf_counter(), 0
    target = Path(series_path) if series_path is not None else None
    with atomic_path(target) if target is not None else nullcontext() as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") if tmp is not None else nullcontext() as handle:
            writer = csv.writer(handle, lineterminator="\n") if handle else None
            if writer:
                writer.writerow(SERIES_COLUMNS.values())
            while True:
                samples = min(per_segment, total - done)
                last = done + samples >= total
                segment_case = dataclasses.replace(case, duration=samples * ts)
                result = run_closed_loop(
                    model, controller, segment_case, plant_dt, method, start=start, final_sample=last
                )
                if metrics.last is not None:  # jerk across the join, as in one uninterrupted run
                    result.series["jerk"][0] = (result.series["a"][0] - metrics.last["a"]) / ts
                metrics.add(result.series)
                if writer:
                    _write_rows(writer, result.series, keep_every, done)
                done += samples
                start = result.final
                wall_s = time.perf_counter() - wall
                report = SegmentReport(len(reports) + 1, done * ts, wall_s, peak_rss_mb(), current_rss_mb())
                reports.append(report)
                if on_segment:
                    on_segment(report)
                if not result.success or last:
                    break
    return LongDriveResult(metrics.metrics(), result.success, result.status, result.message, reports, target)
