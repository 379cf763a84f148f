"""Closed-loop performance metrics: one number per quantity and run, documented here.

All metrics are computed from the samples at the controller's sample times ``t_k``
(spacing ``Ts``); ``e_k = v_k - v_ref,k`` is the speed error.

===========================  ========================================================
name                          definition
===========================  ========================================================
``rms_speed_error_mps``       ``sqrt(mean(e_k²))``
``max_speed_error_mps``       ``max |e_k|``
``overshoot_mps``             largest excursion past the reference, in each stretch of
                              constant reference, after the speed first crosses it from
                              the side of its first error (0 if it never crosses)
``settling_time_s``           longest time, over stretches of constant reference that
                              last at least 5 s, from the stretch's start until ``|e|``
                              stays within ``max(2 % of v_ref, 0.2 m/s)``; ``nan`` if a
                              stretch never settles
``rms_accel_mps2``            ``sqrt(mean(a_k²))`` of the plant acceleration
``max_accel_mps2``            ``max a_k``
``min_accel_mps2``            ``min a_k`` (strongest deceleration, negative)
``rms_jerk_mps3``             ``sqrt(mean(j_k²))``, ``j_k = (a_k - a_{k-1}) / Ts``
``comfort_violations``        samples with ``a_k > a_max + 0.05`` or ``a_k < -d_max - 0.05``
                              (the comfort limits of the run, m/s²)
``energy_wheel_kwh``          positive wheel work ``∫ max(F_t v, 0) dt`` in kWh
``fuel_l_per_100km``          fuel burnt (``∫ fuel rate dt`` / density) per distance
``throttle_activity``         total variation of the throttle per second, ``Σ|Δu| / T``
``brake_activity``            total variation of the brake per second
``solve_time_median_ms``      median controller computation time per sample
``solve_time_p99_ms``         99th percentile of the computation time per sample
``fallbacks``                 samples at which a fallback command was applied
``deadline_misses``           samples at which a predictive controller's step hit its
                              time budget (``Command.deadline_missed``)
===========================  ========================================================

A run that did not finish (the plant failed, or the series holds a non-finite speed,
acceleration or time) has no metrics: every one is ``nan`` (:func:`reported_metrics`, and
:func:`compute_metrics` on a broken series); a non-finite reference makes the tracking
metrics ``nan``.
"""

from __future__ import annotations

import math

import numpy as np

from speedmpc.mpc.controllers.base import OK

METRIC_NAMES = (
    "rms_speed_error_mps",
    "max_speed_error_mps",
    "overshoot_mps",
    "settling_time_s",
    "rms_accel_mps2",
    "max_accel_mps2",
    "min_accel_mps2",
    "rms_jerk_mps3",
    "comfort_violations",
    "energy_wheel_kwh",
    "fuel_l_per_100km",
    "throttle_activity",
    "brake_activity",
    "solve_time_median_ms",
    "solve_time_p99_ms",
    "fallbacks",
    "deadline_misses",
)
COMFORT_TOLERANCE = 0.05
"""Acceleration [m/s²] by which a comfort limit may be exceeded before it counts as violated."""
MIN_SETTLING_STRETCH = 5.0
"""Shortest stretch of constant reference [s] that counts for the settling time."""
FINISHED = "finished"
"""Status of a run that reached its end; the metrics of any other status are ``nan``."""


def no_metrics() -> dict[str, float]:
    """Every metric ``nan``: the metrics of a run that did not finish."""
    return dict.fromkeys(METRIC_NAMES, math.nan)


def reported_metrics(metrics: dict[str, float], status: str) -> dict[str, float]:
    """The metrics to report for a run with ``status``: its own if it finished, else :func:`no_metrics`."""
    return {m: metrics[m] for m in METRIC_NAMES} if status == FINISHED else no_metrics()


def _stretches(v_ref: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges ``[start, end)`` over which the reference is constant."""
    changes = np.nonzero(np.abs(np.diff(v_ref)) > 1e-9)[0] + 1
    bounds = np.concatenate([[0], changes, [len(v_ref)]])
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b - a >= 2]


def overshoot(v: np.ndarray, v_ref: np.ndarray) -> float:
    """Largest excursion past the reference after crossing it, over constant stretches.

    The side a stretch approaches from is that of its first error larger than 1 mm/s (a
    stretch that starts on the reference and is pushed off it by a disturbance counts from
    there); the overshoot is the largest error on the other side after the first crossing.
    """
    worst = 0.0
    for a, b in _stretches(v_ref):
        e = v[a:b] - v_ref[a:b]
        away = np.nonzero(np.abs(e) > 1e-3)[0]
        if len(away) == 0:
            continue
        side = np.sign(e[away[0]])
        crossed = np.nonzero(side * e[away[0] :] < 0)[0]
        if len(crossed):
            worst = max(worst, float(np.max(-side * e[away[0] + crossed[0] :])))
    return worst


def settling_time(t: np.ndarray, v: np.ndarray, v_ref: np.ndarray) -> float:
    """Longest time to settle within the band over stretches of constant reference."""
    worst = 0.0
    for a, b in _stretches(v_ref):
        if t[b - 1] - t[a] < MIN_SETTLING_STRETCH:
            continue
        band = max(0.02 * abs(v_ref[a]), 0.2)
        outside = np.nonzero(np.abs(v[a:b] - v_ref[a:b]) > band)[0]
        if len(outside) == 0:
            continue
        last = outside[-1]
        if last == b - a - 1:
            return math.nan
        worst = max(worst, float(t[a + last + 1] - t[a]))
    return worst


def compute_metrics(
    t,
    v,
    v_ref,
    a,
    throttle,
    brake,
    wheel_power,
    fuel_rate,
    solve_time,
    fallbacks,
    comfort_accel: float,
    comfort_decel: float,
    fuel_density: float,
    deadline_misses=None,
) -> dict[str, float]:
    """All :data:`METRIC_NAMES` of one run from its sampled series (SI units in, see table).

    ``fallbacks`` and ``deadline_misses`` are per-sample flags; no ``deadline_misses`` (a
    controller without a time budget) counts none.
    """
    t, v, v_ref, a = (np.asarray(x, dtype=float) for x in (t, v, v_ref, a))
    if len(t) == 0 or not all(np.all(np.isfinite(x)) for x in (t, v, a)):
        return no_metrics()  # the plant's series is broken; a non-finite reference only spoils the tracking metrics
    e = v - v_ref
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    ts = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    jerk = np.diff(a) / ts if len(a) > 1 else np.zeros(1)
    distance = float(np.trapezoid(v, t)) if len(t) > 1 else 0.0
    fuel_kg = float(np.trapezoid(fuel_rate, t)) if len(t) > 1 else 0.0
    solve_ms = 1e3 * np.asarray(solve_time, dtype=float)
    per_second = 1.0 / duration if duration > 0 else math.nan
    return {
        "rms_speed_error_mps": float(np.sqrt(np.mean(e**2))),
        "max_speed_error_mps": float(np.max(np.abs(e))),
        "overshoot_mps": overshoot(v, v_ref),
        "settling_time_s": settling_time(t, v, v_ref),
        "rms_accel_mps2": float(np.sqrt(np.mean(a**2))),
        "max_accel_mps2": float(np.max(a)),
        "min_accel_mps2": float(np.min(a)),
        "rms_jerk_mps3": float(np.sqrt(np.mean(jerk**2))),
        "comfort_violations": int(
            np.count_nonzero((a > comfort_accel + COMFORT_TOLERANCE) | (a < -comfort_decel - COMFORT_TOLERANCE))
        ),
        "energy_wheel_kwh": float(np.trapezoid(np.maximum(wheel_power, 0.0), t)) / 3.6e6 if len(t) > 1 else 0.0,
        "fuel_l_per_100km": (fuel_kg / fuel_density * 1e3) / (distance / 1e5) if distance > 0 else math.nan,
        "throttle_activity": float(np.sum(np.abs(np.diff(throttle)))) * per_second,
        "brake_activity": float(np.sum(np.abs(np.diff(brake)))) * per_second,
        "solve_time_median_ms": float(np.median(solve_ms)),
        "solve_time_p99_ms": float(np.percentile(solve_ms, 99)),
        "fallbacks": int(np.count_nonzero(fallbacks)),
        "deadline_misses": 0 if deadline_misses is None else int(np.count_nonzero(deadline_misses)),
    }


def failure_counts(statuses, fallbacks) -> dict[str, int]:
    """Samples whose status was not ``ok``, counted by status, plus ``fallback_applied``.

    For the MPC each status is a kind of solver failure (e.g. ``Maximum_Iterations_Exceeded``,
    ``Deadline_Reached``, ``invalid_input`` for non-finite inputs); such a sample applied a
    fallback, or the MPC's last iterate of a capped or late solve; ``fallback_applied`` counts
    the samples with a fallback command.
    """
    statuses = np.asarray(statuses, dtype=object)
    kinds, counts = np.unique(statuses[statuses != OK].astype(str), return_counts=True)
    out = {str(kind): int(count) for kind, count in zip(kinds, counts)}
    out["fallback_applied"] = int(np.count_nonzero(np.asarray(fallbacks, dtype=bool)))
    return out
