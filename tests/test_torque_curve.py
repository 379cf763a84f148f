"""Smoothed torque curve: C² continuity at every knot, the deviation bound, zero past cut-off."""

import casadi as ca
import numpy as np
import pytest

from speedmpc.models.smooth_curve import fit_smooth_curve


def _symbolic_derivatives(curve):
    x = ca.SX.sym("x")
    y = curve.symbolic(x)
    dy = ca.jacobian(y, x)
    return ca.Function("curve", [x], [y, dy, ca.jacobian(dy, x)])


@pytest.mark.parametrize("name", ["car", "thesis_car", "truck"])
def test_value_slope_and_curvature_continuous_at_every_knot(name, request):
    model = request.getfixturevalue(name)
    curve = model.torque_curve
    f = _symbolic_derivatives(curve)
    eps = 1e-7
    for knot in curve.breakpoints[1:-1]:
        left = [float(v) for v in f(knot - eps)]
        right = [float(v) for v in f(knot + eps)]
        assert abs(left[0] - right[0]) < 1e-3  # N m, over 2e-7 rad/s
        assert abs(left[1] - right[1]) < 1e-3 * max(1.0, abs(left[1]))
        assert abs(left[2] - right[2]) < 1e-2 * max(1.0, abs(left[2]))


@pytest.mark.parametrize("name", ["car", "thesis_car", "truck"])
def test_selected_piece_form_equals_scipy_and_the_default_form(name, request):
    """Both symbolic forms give scipy's PPoly value, and the same value and slope to the last bit."""
    model = request.getfixturevalue(name)
    curves = [model.torque_curve] + ([model.converter_curve] if model.converter_curve is not None else [])
    x = ca.SX.sym("x")
    for curve in curves:
        forms = []
        for select_piece in (False, True):
            y = curve.symbolic(x, select_piece)
            forms.append(ca.Function("curve", [x], [y, ca.jacobian(y, x)]).map(4001))
        lo, hi = curve.breakpoints[0], curve.breakpoints[-1]
        knots = curve.breakpoints
        spread = np.linspace(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), 4001 - 2 * len(knots))
        grid = np.concatenate([spread, knots, np.nextafter(knots, -np.inf)])
        (value, slope), (value_selected, slope_selected) = ([np.array(v).ravel() for v in f(grid)] for f in forms)
        assert np.array_equal(value, value_selected) and np.array_equal(slope, slope_selected)
        scale = np.max(np.abs(curve.points_y))
        assert np.max(np.abs(value - curve(grid))) <= 1e-12 * scale


@pytest.mark.parametrize("name", ["car", "thesis_car", "truck"])
def test_deviation_bound_holds_and_is_reported(name, request):
    model = request.getfixturevalue(name)
    e = model.params.engine
    f = _symbolic_derivatives(model.torque_curve)
    values = np.array([float(f(w)[0]) for w in e.curve_speeds])
    deviation = np.max(np.abs(values - np.array(e.curve_torques)))
    assert deviation <= e.max_fit_deviation + 1e-9
    assert deviation == pytest.approx(model.torque_curve.max_deviation, abs=1e-9)


@pytest.mark.parametrize("name", ["car", "thesis_car", "truck"])
def test_zero_torque_at_and_above_cutoff(name, request):
    model = request.getfixturevalue(name)
    cut = model.params.engine.cutoff_speed
    assert model.full_load_torque(cut) == pytest.approx(0.0, abs=1e-6)
    assert np.all(model.full_load_torque(np.linspace(cut, 2 * cut, 20)) == 0.0)
    # The CasADi model sees the same: zero full-load torque above the cut-off.
    p = model.params
    ratio = p.driveline.overall_ratios[0]
    v_over = 1.05 * cut * p.tyres.radius / ratio
    out = model.outputs([0, v_over, 1.0], [1.0, 0.0], [0, 0, 0], ratio, 1.0, 1)
    assert float(out[2]) <= 0.0  # only closed-throttle drag could remain, none at full load


def test_interpolates_when_tolerance_is_tiny():
    x = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    y = np.array([0.0, 2.0, 3.0, 2.5, 1.0, 0.0])
    curve = fit_smooth_curve(x, y, 1e-9)
    assert curve.max_deviation <= 1e-8
    np.testing.assert_allclose(curve(x), y, atol=1e-8)


def test_smooths_a_step_within_the_bound():
    x = np.linspace(0.0, 10.0, 11)
    y = np.where(x < 5, 100.0, 50.0)
    curve = fit_smooth_curve(x, y, 5.0)
    assert curve.max_deviation <= 5.0 + 1e-9
    # smoothing really happened: an interpolant of a step overshoots, this one stays in range
    fine = np.linspace(0, 10, 1001)
    assert curve(fine).max() < 106.0 and curve(fine).min() > 44.0
