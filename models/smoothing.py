"""Smooth stand-ins for max, min and steps, written for cheap and overflow-free evaluation.

Each is a CasADi expression built from at most one ``exp`` (and one ``log1p``), with no
library call for ``max``; the values equal the textbook forms to rounding and neither they
nor their derivatives overflow for any finite argument.
"""

from __future__ import annotations

import casadi as ca

STEP_FLOOR = -700.0
"""Argument below which :func:`smooth_step` is held (its value there is below 1e-304)."""


def positive_part(z):
    """``max(z, 0)``, exactly, as ``(z + |z|) / 2``: inline arithmetic where ``fmax`` is a library call."""
    return 0.5 * (z + ca.fabs(z))


def smooth_step(z):
    """Logistic step ``1 / (1 + exp(-z)) = (1 + tanh(z / 2)) / 2``: the derivative of :func:`softplus`.

    The argument is limited at :data:`STEP_FLOOR`, where the step is below 1e-304, so that
    ``exp(-z)`` and with it the derivative ``exp(-z) / (1 + exp(-z))²`` never overflow.
    """
    return 1.0 / (1.0 + ca.exp(-ca.if_else(z < STEP_FLOOR, STEP_FLOOR, z)))


def softplus(z):
    """``log(1 + exp(z))``, written so that it neither overflows nor loses precision."""
    return positive_part(z) + ca.log1p(ca.exp(-ca.fabs(z)))


def softplus_and_step(z):
    """``softplus(z)`` and ``smooth_step(z)`` from one exponential (they share ``exp(-|z|)``)."""
    tail = ca.exp(-ca.fabs(z))
    return positive_part(z) + ca.log1p(tail), ca.if_else(z >= 0, 1.0, tail) / (1.0 + tail)


def smooth_max_and_step(a, b, width):
    """C∞ maximum of ``a`` and ``b`` and its slope in ``a``, from one exponential.

    The maximum exceeds ``max(a, b)`` by at most ``width · ln 2``, exponentially less away
    from ``a = b``; the slope is ``smooth_step((a - b) / width)``.
    """
    excess, step = softplus_and_step((a - b) * (1.0 / width))
    return b + width * excess, step


def smooth_min(a, b, width):
    """C∞ minimum: below ``min(a, b)`` by at most ``width · ln 2``, exponentially less away from ``a = b``."""
    return a - width * softplus((a - b) * (1.0 / width))
