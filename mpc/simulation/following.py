"""Car-following metrics of a run with a lead: gaps, time to collision, collisions, the ISO 15622 envelope.

All are computed from the true values at the controller's samples (``gap``, ``lead_speed``,
``lead_accel`` of :data:`speedmpc.mpc.simulation.closed_loop.LEAD_SERIES`, ``nan`` where the
lane ahead is free) and the ego's speed ``v`` and acceleration ``a``.

===========================  ========================================================
name                          definition
===========================  ========================================================
``collisions``                times the gap falls to 0 or below (each contact counted
                              once, from the sample it begins)
``takeover_requests``         times the required deceleration rises above the
                              envelope's deceleration limit at the ego's speed (each
                              such stretch counted once): the driver must take over
``envelope_violations``       samples, outside those stretches, where the acceleration
                              or the 1 s jerk leaves the envelope
``min_gap_m``                 smallest gap
``min_time_gap_s``            smallest ``gap / v`` at samples with ``v >= 1 m/s``
``min_ttc_s``                 smallest time to collision ``gap / (v - v_lead)`` at
                              samples where the ego closes in (``inf``: it never does)
``required_decel_mps2``       largest required deceleration (:func:`required_decel`)
===========================  ========================================================

The envelope (:func:`envelope`) is the one ISO 15622 sets for adaptive cruise control: an
acceleration of at most 4.0 m/s² below 5 m/s and 2.0 m/s² above 20 m/s, a deceleration of at
most 5.0 and 3.5 m/s², and a jerk (the change of acceleration over the last second) of at most
5.0 and 2.5 m/s³, each linear in the speed between 5 and 20 m/s.
"""

from __future__ import annotations

import math

import numpy as np

LOW_SPEED, HIGH_SPEED = 5.0, 20.0
"""Speeds [m/s] between which the envelope's limits change linearly."""
ACCEL_LIMITS = (4.0, 2.0)
"""Largest acceleration [m/s²] below :data:`LOW_SPEED` and above :data:`HIGH_SPEED`."""
DECEL_LIMITS = (5.0, 3.5)
"""Largest deceleration [m/s²] below :data:`LOW_SPEED` and above :data:`HIGH_SPEED`."""
JERK_LIMITS = (5.0, 2.5)
"""Largest jerk [m/s³] (over :data:`JERK_WINDOW`) below :data:`LOW_SPEED` and above :data:`HIGH_SPEED`."""
JERK_WINDOW = 1.0
"""Time over which the jerk is the change of acceleration [s]."""
TIME_GAP_FROM = 1.0
"""Lowest ego speed [m/s] at which the time gap counts."""
FOLLOWING_METRIC_NAMES = (
    "collisions",
    "takeover_requests",
    "envelope_violations",
    "min_gap_m",
    "min_time_gap_s",
    "min_ttc_s",
    "required_decel_mps2",
)
"""The metrics of :func:`following_metrics`, in order."""


def envelope(speed) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ISO 15622's ``(accel, decel, jerk)`` limits [m/s², m/s², m/s³] at ``speed`` [m/s] (see the module docstring)."""
    v = np.asarray(speed, dtype=float)
    return tuple(np.interp(v, (LOW_SPEED, HIGH_SPEED), limits) for limits in (ACCEL_LIMITS, DECEL_LIMITS, JERK_LIMITS))


def _travel(speed, decel, t):
    """Distance covered in time ``t`` from ``speed`` braking at ``decel`` (0: constant speed), held once stopped."""
    with np.errstate(divide="ignore", invalid="ignore"):
        stop = np.where(decel > 0, speed / np.where(decel > 0, decel, 1.0), np.inf)
    held = np.minimum(t, stop)
    return speed * held - 0.5 * decel * held**2


def _min_gap(gap, v, vl, brake, decel):
    """Smallest gap while the ego brakes at ``decel`` (> 0) and the lead at ``brake`` (>= 0), both until they stop.

    On each stretch the relative acceleration is constant, so the smallest gap lies at the start,
    where the speeds meet (before either stops), or where one of them stops.
    """
    ego_stop = v / decel
    with np.errstate(divide="ignore", invalid="ignore"):
        lead_stop = np.where(brake > 0, vl / np.where(brake > 0, brake, 1.0), np.inf)
        meet = np.where(decel != brake, (v - vl) / (decel - brake), 0.0)
    both = np.minimum(ego_stop, lead_stop)
    candidates = [np.zeros_like(gap), np.clip(np.nan_to_num(meet), 0.0, both), ego_stop,
                  np.minimum(lead_stop, ego_stop)]
    return np.min([gap + _travel(vl, brake, t) - _travel(v, decel, t) for t in candidates], axis=0)


def required_decel(gap, speed, lead_speed, lead_accel, iterations: int = 60) -> np.ndarray:
    """The constant deceleration [m/s²] with which the ego just avoids a collision.

    The lead keeps its acceleration ``lead_accel`` until it stops (a positive one counts as 0:
    constant speed); the ego brakes from ``speed`` at a constant ``d`` until it stops. ``d`` is
    the smallest deceleration whose smallest gap is not negative, found by bisection on the
    exact smallest gap (:func:`_min_gap`). For a lead that brakes at ``b`` while the ego closes in,
    it is ``b + (v - v_lead)² / (2 gap)`` if the speeds meet before the lead stops, and
    ``v² / (2 (gap + v_lead² / (2 b)))`` if the lead stops first. 0 where the ego is not faster
    and the lead does not brake; ``inf`` at a gap of 0 or less; ``nan`` without a lead.
    """
    gap, v, vl, al = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (gap, speed, lead_speed, lead_accel)))
    brake = np.maximum(-al, 0.0)
    low, high = np.zeros(gap.shape), np.full(gap.shape, 1e3)
    valid = ~np.isnan(gap) & (gap > 0)
    g, sv, slv, sb = (np.where(valid, x, 1.0) for x in (gap, v, vl, brake))
    for _ in range(iterations):
        middle = 0.5 * (low + high)
        safe = _min_gap(g, sv, slv, sb, middle) >= 0.0
        high, low = np.where(safe, middle, high), np.where(safe, low, middle)
    out = np.where((brake == 0) & (v <= vl), 0.0, high)
    out = np.where(gap <= 0, np.inf, out)
    return np.where(np.isnan(gap), np.nan, out)


def time_to_collision(gap, speed, lead_speed) -> np.ndarray:
    """``gap / (v - v_lead)`` [s] where the ego closes in, ``inf`` elsewhere (``nan`` without a lead)."""
    gap, v, vl = (np.asarray(x, dtype=float) for x in (gap, speed, lead_speed))
    closing = v - vl
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(closing > 0, gap / closing, np.inf)
    return np.where(np.isnan(gap), np.nan, ttc)


def _rising(flags: np.ndarray) -> int:
    """How many stretches of ``True`` the flags hold."""
    flags = np.asarray(flags, dtype=bool)
    return int(np.sum(flags[1:] & ~flags[:-1]) + (flags[0] if flags.size else 0))


def jerk_over_window(t, a, window: float = JERK_WINDOW) -> np.ndarray:
    """``(a(t) - a(t - window)) / window`` at the samples (from the first sample on, over what exists before)."""
    t, a = np.asarray(t, dtype=float), np.asarray(a, dtype=float)
    earlier = np.interp(t - window, t, a, left=a[0])
    span = np.minimum(window, t - t[0])
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(span > 0, (a - earlier) / np.where(span > 0, span, 1.0), 0.0)


def envelope_flags(t, speed, accel) -> np.ndarray:
    """Per sample: the acceleration or the 1 s jerk is outside :func:`envelope` at the speed."""
    a_max, d_max, j_max = envelope(speed)
    accel = np.asarray(accel, dtype=float)
    return (accel > a_max) | (accel < -d_max) | (np.abs(jerk_over_window(t, accel)) > j_max)


def following_metrics(t, speed, accel, gap, lead_speed, lead_accel) -> dict[str, float]:
    """The :data:`FOLLOWING_METRIC_NAMES` of one run (see the module docstring)."""
    t, v, a, gap, vl, al = (np.asarray(x, dtype=float) for x in (t, speed, accel, gap, lead_speed, lead_accel))
    seen = ~np.isnan(gap)
    needed = required_decel(gap, v, vl, al)
    takeover = seen & (needed > envelope(v)[1])
    outside = envelope_flags(t, v, a) & ~takeover
    if not np.any(seen):
        return {"collisions": 0, "takeover_requests": 0, "envelope_violations": int(np.sum(outside)),
                "min_gap_m": math.nan, "min_time_gap_s": math.nan, "min_ttc_s": math.nan,
                "required_decel_mps2": 0.0}
    fast = seen & (v >= TIME_GAP_FROM)
    ttc = time_to_collision(gap, v, vl)[seen]
    return {
        "collisions": _rising(seen & (gap <= 0)),
        "takeover_requests": _rising(takeover),
        "envelope_violations": int(np.sum(outside)),
        "min_gap_m": float(np.min(gap[seen])),
        "min_time_gap_s": float(np.min(gap[fast] / v[fast])) if np.any(fast) else math.nan,
        "min_ttc_s": float(np.min(ttc)),
        "required_decel_mps2": float(np.max(needed[seen])),
    }


def run_following_metrics(series: dict[str, np.ndarray]) -> dict[str, float] | None:
    """:func:`following_metrics` of a run's series, or None for a run without a lead (no ``gap`` series)."""
    if "gap" not in series:
        return None
    return following_metrics(series["t"], series["v"], series["a"], series["gap"], series["lead_speed"],
                             series["lead_accel"])
