"""C² smoothing of measured curves (dyno torque points, torque-converter tables).

A cubic smoothing spline (``scipy.interpolate.make_smoothing_spline``) is fitted to the
points with the strongest smoothing that keeps every point within a stated deviation,
then written as a CasADi SX piecewise polynomial so that the plant simulation, the MPC
and generated C code all evaluate exactly the same curve.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
from scipy.interpolate import PPoly, make_smoothing_spline


@dataclass(frozen=True)
class SmoothCurve:
    """A C² cubic curve through (or near) points, constant outside its range.

    Attributes
    ----------
    breakpoints : numpy.ndarray
        Piece boundaries, increasing; the first and last are the ends of the data.
    coefficients : numpy.ndarray
        Power-basis coefficients, shape ``(4, n_pieces)``, highest power first, in the
        local variable ``x - breakpoints[i]`` (scipy ``PPoly`` convention).
    points_x, points_y : numpy.ndarray
        The data the curve was fitted to.
    max_deviation : float
        Largest ``|curve(x_i) - y_i|`` over the points.
    """

    breakpoints: np.ndarray
    coefficients: np.ndarray
    points_x: np.ndarray
    points_y: np.ndarray
    max_deviation: float

    def __call__(self, x):
        """Evaluate numerically (array in, array out); clamped to the data range."""
        xc = np.clip(np.asarray(x, dtype=float), self.breakpoints[0], self.breakpoints[-1])
        return self._ppoly(xc)

    @cached_property
    def _ppoly(self) -> PPoly:
        """The curve as a scipy ``PPoly``, built once (the gearbox evaluates it at every step)."""
        return PPoly(self.coefficients, self.breakpoints, extrapolate=True)

    def derivative(self, x, order: int = 1):
        """Numerical derivative inside the data range (0 outside)."""
        x = np.asarray(x, dtype=float)
        d = self._ppoly.derivative(order)(x)
        inside = (x >= self.breakpoints[0]) & (x <= self.breakpoints[-1])
        return np.where(inside, d, 0.0)

    def symbolic(self, x: ca.SX, select_piece: bool = False) -> ca.SX:
        """CasADi expression of the curve at ``x`` (clamped to the data range).

        Parameters
        ----------
        x : casadi.SX
        select_piece : bool
            Select the piece's start and coefficients (constants) first and evaluate one cubic,
            instead of evaluating every piece and selecting the value. The value is the same to
            the last bit; derivatives are cheaper (a constant has none to select), plain
            evaluation is dearer.
        """
        b, c = self.breakpoints, self.coefficients
        xc = ca.if_else(x < b[0], b[0], ca.if_else(x > b[-1], b[-1], x))  # inline, where fmin/fmax are calls
        if select_piece:
            start, coeffs = float(b[-2]), [float(k) for k in c[:, -1]]
            for i in range(c.shape[1] - 2, -1, -1):
                inside = xc < b[i + 1]
                start = ca.if_else(inside, float(b[i]), start)
                coeffs = [ca.if_else(inside, float(k), selected) for k, selected in zip(c[:, i], coeffs)]
            return _piece(coeffs, xc - start)
        value = _piece([float(k) for k in c[:, -1]], xc - b[-2])
        for i in range(c.shape[1] - 2, -1, -1):
            value = ca.if_else(xc < b[i + 1], _piece([float(k) for k in c[:, i]], xc - b[i]), value)
        return value


def _piece(coeffs, dx):
    """Horner evaluation of one cubic piece (coefficients highest power first)."""
    value = coeffs[0]
    for k in coeffs[1:]:
        value = value * dx + k
    return value


def fit_smooth_curve(x, y, max_deviation: float, pinned: tuple[int, ...] = ()) -> SmoothCurve:
    """Fit the smoothest C² cubic spline whose deviation from the points stays bounded.

    Parameters
    ----------
    x, y : array_like
        Points, ``x`` strictly increasing, at least 4 of them.
    max_deviation : float
        Largest allowed ``|curve(x_i) - y_i|``; the smoothing is the strongest that
        meets it (an interpolating spline, deviation 0, is the limit).
    pinned : tuple of int
        Indices of points the curve must pass through (given a very large weight),
        e.g. the zero-torque point at the cut-off speed.

    Returns
    -------
    SmoothCurve
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    span = x[-1] - x[0]
    u = (x - x[0]) / span
    weights = np.ones_like(x)
    weights[list(pinned)] = 1e8

    def fit(lam):
        return make_smoothing_spline(u, y, w=weights, lam=lam)

    def deviation(spline):
        return float(np.max(np.abs(spline(u) - y)))

    best = fit(0.0)
    lo, hi = -16.0, 2.0  # log10 of the smoothing parameter on the unit interval
    if deviation(fit(10.0**hi)) <= max_deviation:
        best = fit(10.0**hi)
    else:
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            candidate = fit(10.0**mid)
            if deviation(candidate) <= max_deviation:
                best, lo = candidate, mid
            else:
                hi = mid
    pp = PPoly.from_spline(best)
    keep = np.diff(pp.x) > 0
    starts = pp.x[:-1][keep]
    # Rescale from the unit variable u to x: a_k u^k with u = (x - x0)/span.
    order = pp.c.shape[0] - 1
    scale = np.array([span ** -(order - k) for k in range(order + 1)])[:, None]
    coefficients = pp.c[:, keep] * scale
    breakpoints = np.append(starts, 1.0) * span + x[0]
    breakpoints[-1] = x[-1]
    curve = SmoothCurve(breakpoints, coefficients, x, y, 0.0)
    achieved = float(np.max(np.abs(curve(x) - y)))
    return SmoothCurve(breakpoints, coefficients, x, y, achieved)
