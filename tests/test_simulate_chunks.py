"""Chunked simulation against the plant stepped one integrator call per step.

:func:`speedmpc.models.simulate.simulate` integrates many steps per call with the gear held and
replays the gearbox over them; the reference here is the loop it replaces, written out with
:meth:`Plant.step` and :class:`Gearbox`: one call per step, the gearbox updated between
steps, the clamps after every step.
"""

import math

import numpy as np
import pytest

from speedmpc.models.gears import Gearbox, schedule_gear
from speedmpc.models.simulate import Plant, Profile, simulate

DT = 0.01
HILLS = Profile((0.0, 80.0, 200.0, 260.0), (0.0, math.atan(0.05), math.atan(0.05), math.atan(-0.04)))
GUST = Profile((0.0, 4.0, 6.0, 9.0), (0.0, 0.0, 12.0, -4.0))


def _launch_hill(t):
    return 1.0 if t < 9.0 else 0.35


def _launch_hill_brake(t):
    return 0.3 if t > 12.5 else 0.0


def _stop_and_go(t):
    return 1.0 if t < 7.0 else (0.0 if t < 15.0 else 0.6)


def _stop_and_go_brake(t):
    return 0.7 if 8.0 <= t < 15.0 else 0.0


CASES = {
    "launch_hill": dict(duration=14.0, throttle=_launch_hill, brake=_launch_hill_brake, grade=HILLS, wind=GUST),
    "stop_and_go": dict(duration=22.0, throttle=_stop_and_go, brake=_stop_and_go_brake),
}


def _stepwise(model, duration, throttle, brake, grade=None, wind=None, method="rk", stop_speed=None, **settings):
    """States, gears, shift factors and failure message of the loop with one integrator call per step."""
    plant = Plant(model, DT, method, grade, wind, **settings)
    gearbox = Gearbox(model.params, schedule_gear(model.params, 0.0, throttle(0.0)), full_load=model.full_load_torque)
    n = round(duration / DT)
    x, xs, gears, factors = np.array([0.0, 0.0, 0.0]), [], [], []
    for k in range(n + 1):
        t = k * DT
        gearbox.update(x[1], throttle(t), DT if k else 0.0)
        xs.append(x)
        gears.append(gearbox.gear)
        factors.append(gearbox.shift_factor)
        if (stop_speed is not None and x[1] >= stop_speed) or k == n:
            break
        try:
            x = plant.step(x, throttle(t), brake(t), 0.0, gearbox.ratio, gearbox.shift_factor, t)
        except RuntimeError:
            return np.array(xs), np.array(gears), np.array(factors), f"integration failed at t = {t:.3f} s"
        if not np.all(np.isfinite(x)):
            return np.array(xs), np.array(gears), np.array(factors), f"non-finite state at t = {t + DT:.3f} s"
        x[1] = max(x[1], 0.0)
        x[2] = min(max(x[2], 0.0), 1.0)
    return np.array(xs), np.array(gears), np.array(factors), None


def _states(run):
    return np.column_stack([run.s, run.v, run.load])


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("vehicle", ["car", "truck"])
@pytest.mark.parametrize("case", list(CASES))
def test_chunked_rk_equals_the_stepwise_loop(request, vehicle, case, compiled):
    model = request.getfixturevalue(vehicle)
    kwargs = CASES[case]
    run = simulate(model, **kwargs, load0=0.0, method="rk", compiled=compiled)
    xs, gears, factors, failure = _stepwise(model, **kwargs)
    assert run.status == "finished" and failure is None
    np.testing.assert_array_equal(run.gear, gears)
    assert np.count_nonzero(np.diff(gears)) >= 3  # there were gear decisions to reproduce
    assert np.count_nonzero(factors < 1.0) > 0  # and shifts with reduced torque, which the states reflect
    np.testing.assert_allclose(_states(run), xs, rtol=1e-13, atol=1e-12)


def test_chunked_stop_and_go_reaches_standstill_and_downshifts(car):
    run = simulate(car, **CASES["stop_and_go"], load0=0.0)
    stopped = (run.t > 13.0) & (run.t < 15.0)
    assert np.all(run.v[stopped] < 1e-3)  # the brake held the car at rest (the speed clamp's region)
    assert np.any(np.diff(run.gear) < 0) and np.any(np.diff(run.gear[run.t > 15.0]) > 0)


@pytest.mark.parametrize("method", ["cvodes", "scipy"])
def test_chunked_adaptive_methods_follow_the_stepwise_loop(car, method):
    # across steps the adaptive methods do not restart, so they agree to their tolerance, not to rounding
    kwargs = CASES["launch_hill"]
    run = simulate(car, **kwargs, load0=0.0, method=method, tolerance=1e-12)
    xs, gears, _, _ = _stepwise(car, **kwargs, method="cvodes", tolerance=1e-12)
    np.testing.assert_array_equal(run.gear, gears)
    assert np.max(np.abs(run.v - xs[:, 1])) < 1e-7
    assert np.max(np.abs(run.s - xs[:, 0])) < 1e-6


def test_chunked_run_stops_at_the_same_step(car):
    run = simulate(car, 30.0, throttle=1.0, load0=0.0, stop_speed=22.0)
    xs, gears, _, _ = _stepwise(car, 30.0, lambda t: 1.0, lambda t: 0.0, stop_speed=22.0)
    assert run.status == "stopped" and len(run.t) == len(xs)
    np.testing.assert_allclose(_states(run), xs, rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("method", ["rk", "rk_compiled", "cvodes"])
def test_non_finite_state_ends_the_run_where_the_stepwise_loop_does(car, method):
    broken = Profile((0.0, 30.0, 31.0), (0.0, 0.0, math.nan))  # grade undefined beyond 30 m
    compiled, method = method == "rk_compiled", method.removesuffix("_compiled")
    run = simulate(car, 10.0, throttle=1.0, load0=0.0, grade=broken, method=method, compiled=compiled)
    xs, gears, _, failure = _stepwise(car, 10.0, lambda t: 1.0, lambda t: 0.0, grade=broken, method=method)
    assert failure is not None and run.status == "failed" and not run.success
    assert run.message.split(":")[0] == failure  # (the integrator's own message follows the colon)
    assert len(run.t) == len(xs) and np.all(np.isfinite(_states(run)))
    np.testing.assert_allclose(_states(run), xs, rtol=1e-9, atol=1e-9)


def test_bad_input_is_reported_at_its_step_and_not_after_a_stop(car):
    def throttle(t):
        return 1.0 if t < 5.0 else 1.5

    with pytest.raises(ValueError, match=r"at t = 5\.000 s throttle = 1\.5"):
        simulate(car, 10.0, throttle=throttle, load0=0.0)
    run = simulate(car, 10.0, throttle=throttle, load0=0.0, stop_speed=10.0)  # 10 m/s before 5 s
    assert run.status == "stopped" and run.t[-1] < 5.0


def test_integration_failure_is_located_at_its_step(car, monkeypatch):
    good = simulate(car, 6.0, throttle=1.0, load0=0.0)
    steps = Plant.steps

    def failing_at_3s(self, x, controls, payload, ratio, shift_factor, times):
        if times[0] <= 3.0 + 1e-9 < times[-1] + self.dt:
            raise RuntimeError("integrator failed")
        return steps(self, x, controls, payload, ratio, shift_factor, times)

    monkeypatch.setattr(Plant, "steps", failing_at_3s)
    run = simulate(car, 6.0, throttle=1.0, load0=0.0)
    assert run.status == "failed" and run.message == "integration failed at t = 3.000 s: integrator failed"
    assert run.t[-1] == pytest.approx(3.0)
    np.testing.assert_array_equal(_states(run), _states(good)[: len(run.t)])
    np.testing.assert_array_equal(run.gear, good.gear[: len(run.t)])


@pytest.mark.parametrize("method", ["rk", "cvodes", "scipy"])
def test_steps_clamp_after_every_step(car, method):
    # the load starts below 0 and rises: the clamp acts after the first step only
    plant = Plant(car, DT, method, tolerance=1e-12)
    x0 = np.array([0.0, 10.0, -0.2])
    controls = np.tile([0.5, 0.0], (8, 1))
    states = plant.steps(x0, controls, 0.0, 3.0, 1.0, np.arange(8) * DT)
    x, expected = x0, []
    for j, (throttle, brake) in enumerate(controls):
        x = plant.step(x, throttle, brake, 0.0, 3.0, 1.0, j * DT)
        x[1], x[2] = max(x[1], 0.0), min(max(x[2], 0.0), 1.0)
        expected.append(x)
    assert states[0, 2] == 0.0
    # rk clamps inside its chunk; the adaptive methods stop after the step a clamp acted on
    assert len(states) == (8 if method == "rk" else 1)
    np.testing.assert_allclose(states, expected[: len(states)], rtol=1e-10, atol=1e-10)
