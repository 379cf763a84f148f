"""Integrators against a tight scipy reference of the same right-hand side; convergence order."""

import math

import numpy as np
import pytest

from speedmpc.models.constants import KMH
from speedmpc.models.simulate import Plant, Profile, simulate

HILLS = Profile((0.0, 80.0, 200.0, 260.0), (0.0, math.atan(0.05), math.atan(0.05), math.atan(-0.04)))
GUST = Profile((0.0, 4.0, 6.0, 9.0), (0.0, 0.0, 12.0, -4.0))


def _throttle(t):
    return 1.0 if t < 9.0 else 0.35


def _run(model, method, **kwargs):
    return simulate(
        model,
        14.0,
        throttle=_throttle,
        brake=lambda t: 0.3 if t > 12.5 else 0.0,
        load0=0.0,
        grade=HILLS,
        wind=GUST,
        method=method,
        **kwargs,
    )


@pytest.fixture(scope="module", params=["car", "truck"])
def reference(request):
    model = request.getfixturevalue(request.param)
    return model, _run(model, "scipy", tolerance=1e-12)


@pytest.mark.parametrize("method, kwargs", [("cvodes", {"tolerance": 1e-12}), ("rk", {})])
def test_casadi_integrators_match_scipy_reference(reference, method, kwargs):
    model, ref = reference
    run = _run(model, method, **kwargs)
    assert run.success and ref.success
    np.testing.assert_array_equal(run.gear, ref.gear)  # same discrete decisions ...
    assert len(np.unique(ref.gear)) >= 3  # ... and there were shifts to decide
    assert np.max(np.abs(run.v - ref.v)) < 1e-6
    assert np.max(np.abs(run.s - ref.s)) < 1e-5


def test_rk_converges_with_fourth_order(car):
    # a smooth stretch (coupled driveline, fixed gear, constant grade and wind): the measured
    # order is the method's, not reduced by kinks of piecewise-linear profiles
    kwargs = dict(
        throttle=0.9,
        speed0=60 * KMH,
        load0=0.2,
        fixed_gear=4,
        grade=Profile.constant(0.03),
        wind=Profile.constant(4.0),
        dt=0.1,
    )
    ref = simulate(car, 6.0, method="scipy", tolerance=1e-13, **kwargs)
    errors = [np.max(np.abs(simulate(car, 6.0, method="rk", rk_substeps=n, **kwargs).v - ref.v)) for n in (1, 2, 4)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 3.6) & (orders < 4.4)), (errors, orders)


def test_headwind_acts_inside_the_step(car):
    # a wind ramp inside one long step: integrating it inside the RHS differs from holding it
    ramp = Profile((0.0, 1.0), (0.0, 30.0))
    held = simulate(car, 1.0, throttle=0.3, speed0=30.0, dt=1.0, wind=Profile.constant(0.0), fixed_gear=6)
    ramped = simulate(car, 1.0, throttle=0.3, speed0=30.0, dt=1.0, wind=ramp, fixed_gear=6)
    assert ramped.v[-1] < held.v[-1] - 0.05


def test_result_reports_stop_and_time_to_speed(car):
    run = simulate(car, 60.0, throttle=1.0, load0=0.0, stop_speed=100 * KMH)
    assert run.status == "stopped" and run.success
    assert run.v[-1] >= 100 * KMH > run.v[-2]
    t = run.time_to_speed(100 * KMH)
    assert run.t[-2] < t <= run.t[-1]
    assert math.isnan(run.time_to_speed(400 * KMH))
    assert set(run.outputs) >= {
        "gear",
        "engine_speed",
        "engine_torque",
        "traction_force",
        "aero_force",
        "rolling_force",
        "grade_force",
        "brake_force",
        "wheel_power",
        "fuel_rate",
    }


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(throttle=1.5), "throttle = 1.5"),
        (dict(throttle=lambda t: -0.1), "both must lie in"),
        (dict(duration=-1.0), "duration"),
        (dict(method="euler"), "method = 'euler'"),
        (dict(dt=0.0), "dt = 0.0"),
    ],
)
def test_bad_arguments_get_clear_errors(car, kwargs, match):
    args = dict(duration=1.0) | kwargs
    with pytest.raises(ValueError, match=match):
        simulate(car, **args)


def test_profile_is_constant_beyond_its_ends():
    import casadi as ca

    p = Profile((0.0, 10.0), (1.0, 3.0))
    s = ca.SX.sym("s")
    f = ca.Function("f", [s], [p.symbolic(s)])
    assert [float(f(x)) for x in (-5.0, 5.0, 50.0)] == [1.0, 2.0, 3.0]
    np.testing.assert_allclose(p([-5.0, 5.0, 50.0]), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="strictly increasing"):
        Profile((0.0, 0.0), (1.0, 2.0))


def test_plant_step_methods_agree_on_one_step(car):
    x = np.array([0.0, 20.0, 0.5])
    steps = [
        Plant(car, 0.05, m, tolerance=1e-12).step(x, 0.5, 0.0, 0.0, 1.457, 1.0, 0.0) for m in ("cvodes", "rk", "scipy")
    ]
    np.testing.assert_allclose(steps[0], steps[2], atol=1e-10)
    np.testing.assert_allclose(steps[1], steps[2], atol=1e-8)
