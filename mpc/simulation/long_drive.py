"""Long drives (hours to days) in segments: memory that does not grow with simulated time.

:func:`run_long_drive` runs :func:`speedmpc.mpc.simulation.closed_loop.run_closed_loop` segment by segment,
carrying the plant state, the gearbox and the controller from one segment to the next (the
samples are those of one uninterrupted run), streams the time series to a CSV file
(optionally every ``keep_every``-th sample) and accumulates the metrics sample by sample
in :class:`RunningMetrics`, so only one segment is held in memory. :func:`run_streamed`
gives such a drive as a :class:`StreamedRun`, the :class:`RunResult` ``speedmpc run`` writes
for long runs.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import resource
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from speedmpc.models.checks import is_integer
from speedmpc.models.dynamics import VehicleModel
from speedmpc.mpc.atomic import atomic_path
from speedmpc.mpc.controllers.base import Controller
from speedmpc.mpc.reporting.formats import cell
from speedmpc.mpc.simulation.closed_loop import SERIES_COLUMNS, RunResult, file_columns, run_closed_loop
from speedmpc.mpc.simulation.metrics import COMFORT_TOLERANCE, METRIC_NAMES
from speedmpc.scenarios.case import DrivingCase

SOLVE_TIME_BINS = np.logspace(-7, 1, 801)
"""Bin edges [s] of the solve-time histogram the percentiles are read from (1 % wide bins)."""
WHOLE_SERIES_METRICS = ("overshoot_mps", "settling_time_s")
"""Metrics that need the whole series at once: ``nan`` in :meth:`RunningMetrics.metrics`."""
SEGMENT_SAMPLES = 20_000
"""Samples per segment of :func:`run_streamed` (a few MB of series, and of CSV text, at a time)."""
FIGURE_POINTS = 20_000
"""Most samples per controller :func:`run_streamed` keeps in memory for the figures (every n-th sample)."""


class RunningMetrics:
    """Metrics of :mod:`speedmpc.mpc.simulation.metrics` accumulated over segments in constant memory.

    Sums, counts, extremes and trapezoidal integrals are exact (the same numbers
    :func:`speedmpc.mpc.simulation.metrics.compute_metrics` gives for the whole run); the solve-time median and
    99th percentile are approximate, read from a histogram (:data:`SOLVE_TIME_BINS`, within 1 %);
    overshoot and settling time need the whole series and are not computed
    (:data:`WHOLE_SERIES_METRICS`, ``nan``).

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
        self.violations = self.fallbacks = self.deadline_misses = 0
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
        self.deadline_misses += int(np.count_nonzero(series["deadline_miss"]))
        solve = np.clip(series["solve_time"], SOLVE_TIME_BINS[0], SOLVE_TIME_BINS[-1])
        self.histogram += np.histogram(solve, SOLVE_TIME_BINS)[0]
        self.last = {k: col[-1] for k, col in columns.items()}

    def _percentile_ms(self, q: float) -> float:
        cumulative = np.cumsum(self.histogram)
        index = int(np.searchsorted(cumulative, q / 100 * cumulative[-1]))
        return 1e3 * math.sqrt(SOLVE_TIME_BINS[index] * SOLVE_TIME_BINS[index + 1])

    def metrics(self) -> dict[str, float]:
        """The accumulated metrics: every one of :data:`speedmpc.mpc.simulation.metrics.METRIC_NAMES`, and
        ``distance_km`` and ``duration_s``; those of :data:`WHOLE_SERIES_METRICS` are ``nan``."""
        duration = self.last["t"] - self.first_t if self.samples > 1 else 0.0
        per_second = 1.0 / duration if duration > 0 else math.nan
        distance, fuel = self.sums["distance"], self.sums["fuel"]
        values = {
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
            "deadline_misses": self.deadline_misses,
            **dict.fromkeys(WHOLE_SERIES_METRICS, math.nan),
        }
        return {**{m: values[m] for m in METRIC_NAMES}, "distance_km": distance / 1e3, "duration_s": duration}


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
    series: dict[str, np.ndarray]
    """Every ``series_every``-th sample of the series (those of a :class:`RunResult`; empty if not asked for)."""
    series_every: int | None


@dataclass
class StreamedRun(RunResult):
    """A :class:`RunResult` of a run in segments (:func:`run_streamed`): the whole series is on file.

    ``metrics`` are those of :class:`RunningMetrics`; ``series`` holds every ``series_every``-th
    sample only (for figures); ``series_path`` is the CSV file with every sample.
    """

    series_path: Path | None = None
    series_every: int = 1
    segments: list[SegmentReport] = field(default_factory=list)

    @property
    def note(self) -> str:
        """What differs from a run held in memory, for a summary."""
        every = f"every {self.series_every}th sample" if self.series_every > 1 else "every sample"
        return (
            f"streamed in {len(self.segments)} segments (peak RSS {self.segments[-1].peak_rss_mb:.0f} MB); "
            f"`{self.series_path.name if self.series_path else 'no'}` file holds every sample, the figures show "
            f"{every}; {' and '.join(WHOLE_SERIES_METRICS)} are not computed (they need the whole series), "
            "the solve-time median and p99 are read from a histogram (within 1 %)"
        )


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


def _kept(series: dict[str, np.ndarray], every: int, offset: int) -> dict[str, np.ndarray]:
    """The samples of a segment starting at sample ``offset`` whose index is a multiple of ``every``."""
    return {key: col[(-offset) % every :: every] for key, col in series.items()}


def _write_rows(writer, series: dict[str, np.ndarray], keep_every: int, offset: int) -> None:
    """Write the kept samples as CSV rows, each cell as :func:`speedmpc.mpc.reporting.formats.cell` writes it."""
    columns = file_columns(_kept(series, keep_every, offset)).values()
    cells = [[cell(v) for v in np.asarray(col).tolist()] for col in columns]
    writer.writerows(zip(*cells))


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
    progress: Callable[[int, int], None] | None = None,
    series_every: int | None = None,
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
        atomically (it appears complete, when the drive ends; an exception, e.g. ``KeyboardInterrupt``,
        leaves no file). Each cell is written as in a run held in memory
        (:func:`speedmpc.mpc.reporting.runs.series_csv`).
    keep_every : int
        Write every ``keep_every``-th sample (1: all).
    on_segment : callable, optional
        Called with a :class:`SegmentReport` after every segment.
    progress : callable, optional
        Called as ``progress(done, total)`` every sample, counting the samples of the whole drive.
    series_every : int, optional
        Keep every ``series_every``-th sample in memory (:attr:`LongDriveResult.series`).

    Returns
    -------
    LongDriveResult
    """
    ts = controller.sample_time
    total = int(math.floor(case.duration / ts + 1e-9))
    per_segment = int(round(segment_s / ts))
    kept_every = 1 if series_every is None else series_every
    if per_segment < 1 or not all(is_integer(n) and n >= 1 for n in (keep_every, kept_every)):
        raise ValueError(
            f"run_long_drive: segment_s = {segment_s} s, keep_every = {keep_every!r} and series_every = "
            f"{series_every!r}: each must be >= 1 sample"
        )
    metrics = RunningMetrics(ts, case.comfort.accel, case.comfort.decel, model.params.fuel.density)
    reports, start, wall, done = [], None, time.perf_counter(), 0
    kept: list[dict[str, np.ndarray]] = []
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
                report = (lambda k, _, before=done: progress(before + k, total + 1)) if progress else None
                result = run_closed_loop(
                    model, controller, segment_case, plant_dt, method, report, start=start, final_sample=last
                )
                if metrics.last is not None:  # jerk across the join, as in one uninterrupted run
                    result.series["jerk"][0] = (result.series["a"][0] - metrics.last["a"]) / ts
                metrics.add(result.series)
                if writer:
                    _write_rows(writer, result.series, keep_every, done)
                if series_every is not None:
                    kept.append(_kept(result.series, series_every, done))
                done += samples
                start = result.final
                wall_s = time.perf_counter() - wall
                report = SegmentReport(len(reports) + 1, done * ts, wall_s, peak_rss_mb(), current_rss_mb())
                reports.append(report)
                if on_segment:
                    on_segment(report)
                if not result.success or last:
                    break
    series = {key: np.concatenate([part[key] for part in kept]) for key in kept[0]} if kept else {}
    message = f"simulated {case.duration} s" if result.success else result.message
    return LongDriveResult(
        metrics.metrics(), result.success, result.status, message, reports, target, series, series_every
    )


def run_streamed(
    model: VehicleModel,
    controller: Controller,
    case: DrivingCase,
    series_path: str | Path | None,
    progress: Callable[[int, int], None] | None = None,
    segment_samples: int | None = None,
    figure_points: int = FIGURE_POINTS,
) -> StreamedRun:
    """Run ``controller`` through ``case`` in segments (:func:`run_long_drive`) as a :class:`StreamedRun`.

    Parameters
    ----------
    model, controller, case
        As for :func:`speedmpc.mpc.simulation.closed_loop.run_closed_loop`.
    series_path : str or Path or None
        CSV file every sample is streamed to (atomically), or ``None`` (no file).
    progress : callable, optional
        ``progress(done, total)`` every sample.
    segment_samples : int, optional
        Samples per segment (default :data:`SEGMENT_SAMPLES`).
    figure_points : int
        Most samples kept in memory (:attr:`StreamedRun.series`, every n-th sample).

    Returns
    -------
    StreamedRun
    """
    ts = controller.sample_time
    samples = int(math.floor(case.duration / ts + 1e-9)) + 1
    every = max(1, math.ceil(samples / figure_points))
    drive = run_long_drive(
        model,
        controller,
        case,
        segment_s=(segment_samples or SEGMENT_SAMPLES) * ts,
        series_path=series_path,
        progress=progress,
        series_every=every,
    )
    return StreamedRun(
        controller.name,
        drive.series,
        drive.metrics,
        drive.success,
        drive.status,
        drive.message,
        series_path=drive.series_path,
        series_every=every,
        segments=drive.segments,
    )
