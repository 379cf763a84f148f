"""Summary statistics of measured wall times."""

from __future__ import annotations

import numpy as np


def timing_stats(seconds) -> dict:
    """``median_ms``, ``p99_ms`` and ``max_ms`` of wall times given in seconds."""
    ms = 1e3 * np.asarray(seconds, dtype=float)
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(np.max(ms))}
