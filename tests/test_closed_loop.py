"""Closed-loop runs: PI steady state against the force balance, result layout, checks, preview."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from speedmpc.models.constants import AIR_DENSITY, GRAVITY
from speedmpc.models.simulate import Profile
from speedmpc.models.trim import acceleration, cruise_point
from speedmpc.mpc.controllers.base import Command, Controller
from speedmpc.mpc.controllers.pi.controller import PIController
from speedmpc.mpc.controllers.pi.tuning import tune_pi
from speedmpc.mpc.simulation.closed_loop import SERIES, run_closed_loop
from speedmpc.mpc.simulation.metrics import METRIC_NAMES
from speedmpc.scenarios.case import DrivingCase

pytestmark = [
    pytest.mark.filterwarnings("ignore:stability_margins:UserWarning"),
    pytest.mark.filterwarnings("ignore:Badly conditioned filter coefficients"),
]

KMH = 1.0 / 3.6


class Hold(Controller):
    """Holds the command of the last sample (initially the settled engine load), recording what it sees."""

    name = "hold"

    def __init__(self, sample_time=0.1, horizon=0):
        super().__init__(sample_time, horizon)
        self.observations = []

    def reset(self):
        self.observations = []

    def step(self, observation):
        self.observations.append(observation)
        throttle, brake = observation.previous
        return Command(throttle, brake)


class Fixed(Controller):
    """Returns the same (possibly invalid) command at every sample."""

    name = "fixed"

    def __init__(self, throttle, brake, sample_time=0.1):
        super().__init__(sample_time, 0)
        self.command = Command(throttle, brake)

    def step(self, observation):
        return self.command


# ---------------------------------------------------------------------------------------------
# 5. Steady state of the PI loop
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name, v_ref, speed0", [("car", 90.0 * KMH, 70.0 * KMH), ("truck", 80.0 * KMH, 65.0 * KMH)])
def test_pi_settles_on_the_force_balance(request, name, v_ref, speed0):
    model = request.getfixturevalue(name)
    tuning = tune_pi(model, v_ref, 0.5, 60.0, 0.1)
    case = DrivingCase(duration=80.0, speed_ref=Profile.constant(v_ref), speed0=speed0)
    r = run_closed_loop(model, PIController(model, tuning.settings), case)
    assert r.success and r.status == "finished"
    settled = r.t >= 60.0
    assert np.max(np.abs(r.v[settled] - v_ref)) < 0.05
    assert np.all(r.brake[settled] == 0.0)

    # the force balance in the gear the loop settled in (hysteresis may hold a lower gear
    # than the one cruise_point prefers): the throttle at which acceleration is zero
    gear = int(r.gear[-1])
    assert np.all(r.gear[settled] == gear)
    load = brentq(lambda u: acceleration(model, v_ref, u, gear), 0.0, 1.0, xtol=1e-12)
    np.testing.assert_allclose(r.throttle[settled], load, atol=1e-3)
    if gear == cruise_point(model, v_ref).gear:
        assert cruise_point(model, v_ref).load == pytest.approx(load, abs=1e-9)

    body = model.params.body
    v = r.v[settled]
    road_load = 0.5 * AIR_DENSITY * body.drag_coefficient * body.frontal_area * v**2
    road_load += body.rolling_coefficient * body.mass * GRAVITY
    traction = r.wheel_power[settled] / v
    np.testing.assert_allclose(traction, road_load, rtol=5e-3)
    # the metrics agree that the run settled
    assert math.isfinite(r.metrics["settling_time_s"]) and r.metrics["settling_time_s"] < 60.0
    assert r.metrics["fallbacks"] == 0 and r.metrics["brake_activity"] == 0.0


@pytest.mark.parametrize(
    "name, speed",
    [
        ("car", 90.0 * KMH),
        ("truck", 80.0 * KMH),
        ("car", 100.0 * KMH),
        ("truck", 70.0 * KMH),
    ],
)
def test_run_starts_in_a_settled_cruise(request, name, speed):
    model = request.getfixturevalue(name)
    case = DrivingCase(duration=2.0, speed_ref=Profile.constant(speed), speed0=speed)
    r = run_closed_loop(model, Hold(), case)
    assert r.v[0] == speed
    assert np.max(np.abs(r.a)) < 1e-6
    assert np.max(np.abs(r.v - speed)) < 1e-5


# ---------------------------------------------------------------------------------------------
# 6. Result layout and input checks
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ramp_run(car):
    """Car accelerating from 15 m/s along a reference that ramps from 15 to 20 m/s over 5..10 s."""
    case = DrivingCase(duration=12.05, speed_ref=Profile((5.0, 10.0), (15.0, 20.0)), speed0=15.0)
    tuning = tune_pi(car, 17.5, 0.5, 60.0, 0.2)
    return case, run_closed_loop(car, PIController(car, tuning.settings), case)


def test_result_has_every_series_with_equal_lengths(ramp_run):
    case, r = ramp_run
    n = math.floor(case.duration / 0.2) + 1
    assert n == 61
    for name in (*SERIES, "wheel_power", "fallback"):
        assert name in r.series, name
        assert len(r.series[name]) == n, name
        assert getattr(r, name) is r.series[name]
    with pytest.raises(AttributeError):
        r.no_such_series  # noqa: B018
    assert set(r.metrics) == set(METRIC_NAMES)
    assert r.controller == "pi"
    assert all(s == "ok" for s in r.solver_status)


def test_result_time_base_and_reference(ramp_run):
    case, r = ramp_run
    np.testing.assert_allclose(np.diff(r.t), 0.2, rtol=1e-9)
    assert r.t[0] == 0.0 and r.t[-1] == pytest.approx(12.0)
    np.testing.assert_allclose(r.v_ref, case.speed_ref(r.t), rtol=1e-12)
    assert r.v_ref[0] == 15.0 and r.v_ref[-1] == 20.0
    assert r.v[0] == 15.0 and r.s[0] == 0.0
    # position is the integral of the speed (trapezoid over 0.2 s agrees to well under a metre)
    s_trapezoid = np.concatenate([[0.0], np.cumsum(0.5 * (r.v[1:] + r.v[:-1]) * 0.2)])
    np.testing.assert_allclose(r.s, s_trapezoid, atol=0.05)
    # recorded jerk is the difference of the recorded acceleration
    np.testing.assert_allclose(r.jerk[1:], np.diff(r.a) / 0.2, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "throttle, brake", [(math.nan, 0.0), (0.0, math.nan), (1.5, 0.0), (0.2, -0.1), (0.0, math.inf), (-1e-3, 0.0)]
)
def test_invalid_command_raises(car, throttle, brake):
    case = DrivingCase(duration=1.0, speed_ref=Profile.constant(20.0), speed0=20.0)
    with pytest.raises(RuntimeError, match=r"fixed: at t = 0\.00 s .*\[0, 1\]"):
        run_closed_loop(car, Fixed(throttle, brake), case)


@pytest.mark.parametrize("sample_time, plant_dt", [(0.15, 0.1), (0.105, 0.01), (0.005, 0.01)])
def test_sample_time_must_be_a_multiple_of_plant_dt(car, sample_time, plant_dt):
    case = DrivingCase(duration=1.0, speed_ref=Profile.constant(20.0), speed0=20.0)
    with pytest.raises(ValueError, match="multiple of plant_dt"):
        run_closed_loop(car, Hold(sample_time), case, plant_dt=plant_dt)


def test_valid_sample_time_multiple_runs(car):
    case = DrivingCase(duration=1.0, speed_ref=Profile.constant(20.0), speed0=20.0)
    r = run_closed_loop(car, Hold(0.3), case, plant_dt=0.1)
    np.testing.assert_allclose(r.t, [0.0, 0.3, 0.6, 0.9])


# ---------------------------------------------------------------------------------------------
# 7. Preview
# ---------------------------------------------------------------------------------------------

GRADE = math.atan(0.05)


def preview_case():
    return DrivingCase(
        duration=10.0,
        speed_ref=Profile((0.0, 20.0), (10.0, 30.0)),  # v_ref = 10 + t (t in 0..20 s)
        grade=Profile((99.0, 100.0), (0.0, GRADE)),  # 0 -> 5 % between 99 and 100 m
        wind=Profile((0.0, 10.0), (0.0, 5.0)),  # headwind 0.5 t
        speed_limit=Profile((0.0, 120.0), (30.0, 20.0)),
    )


def test_preview_positions_follow_the_reference_from_the_measured_speed():
    # at t = 0 s, s = 90 m, measured 8 m/s, Ts = 1 s, N = 4: reference 10, 11, 12, 13, 14 m/s;
    # trapezoidal distances 0.5 (8 + 11), 0.5 (11 + 12), ... -> positions 90, 99.5, 111, 123.5, 137
    p = preview_case().preview(0.0, 90.0, 8.0, 1.0, 4)
    assert p.horizon == 4
    np.testing.assert_allclose(p.speed_ref, [10.0, 11.0, 12.0, 13.0, 14.0])
    np.testing.assert_allclose(p.grade, [0.0, 0.5 * GRADE, GRADE, GRADE, GRADE], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(p.headwind, [0.0, 0.5, 1.0, 1.5, 2.0])
    # limit 30 -> 20 m/s over 0..120 m, 20 beyond
    np.testing.assert_allclose(p.speed_limit, [22.5, 30.0 - 99.5 / 12.0, 20.75, 20.0, 20.0])


def test_preview_at_a_later_time_and_without_speed_limit():
    case = DrivingCase(
        duration=10.0, speed_ref=Profile((0.0, 20.0), (10.0, 30.0)), grade=Profile((99.0, 100.0), (0.0, GRADE))
    )
    # t = 2.5 s, s = 95 m, 12 m/s, Ts = 0.5 s, N = 3: reference 12.5, 13, 13.5, 14 m/s;
    # positions 95, 95 + 0.25 (12 + 13) = 101.25, + 0.25 (13 + 13.5) = 107.875, + 0.25 (13.5 + 14) = 114.75
    p = case.preview(2.5, 95.0, 12.0, 0.5, 3)
    np.testing.assert_allclose(p.speed_ref, [12.5, 13.0, 13.5, 14.0])
    np.testing.assert_allclose(p.grade, [0.0, GRADE, GRADE, GRADE])
    assert np.all(np.isinf(p.speed_limit)) and len(p.speed_limit) == 4
    np.testing.assert_allclose(p.headwind, 0.0)
    # horizon 0: just the present
    p0 = case.preview(2.5, 99.5, 12.0, 0.5, 0)
    assert p0.horizon == 0 and p0.grade == pytest.approx([0.5 * GRADE])


def test_controller_receives_the_case_preview(car):
    case = DrivingCase(
        duration=3.0,
        speed_ref=Profile.constant(20.0),
        grade=Profile((30.0, 31.0), (0.0, GRADE)),
        speed0=20.0,
    )
    controller = Hold(0.5, horizon=6)
    run_closed_loop(car, controller, case)
    assert len(controller.observations) == 7
    for obs in controller.observations:
        # reference 20 m/s: positions s + 10 m per sample (first one from the measured speed)
        s, v = obs.state[0], obs.state[1]
        positions = s + 0.25 * (v + 20.0) + 10.0 * np.arange(-1, 6)
        positions[0] = s
        np.testing.assert_allclose(obs.preview.grade, np.interp(positions, [30.0, 31.0], [0.0, GRADE]), atol=1e-12)
        assert obs.preview.horizon == 6
        np.testing.assert_allclose(obs.preview.speed_ref, 20.0)


def test_run_starts_at_the_initial_position(car):
    from speedmpc.mpc.controllers.lpf.costing import run_lpf
    from speedmpc.mpc.controllers.lpf.laws import SumoCC

    grade = Profile((0.0, 400.0, 410.0), (0.0, 0.0, math.atan(0.04)))
    case = DrivingCase(duration=2.0, speed_ref=Profile.constant(20.0), grade=grade, speed0=20.0, position0=500.0)
    tuning = tune_pi(car, 20.0, 0.5, 60.0, 0.1)
    r = run_closed_loop(car, PIController(car, tuning.settings), case)
    assert r.s[0] == 500.0 and r.s[-1] > 535.0
    # it starts in a settled cruise on the 4 % grade at that position, not on the flat start
    assert abs(r.a[0]) < 1e-6
    lpf = run_lpf(car, case, SumoCC.passenger())
    assert lpf.series["s"][0] == 500.0


def test_a_plant_that_goes_non_finite_ends_the_run_as_failed(car):
    """A headwind that grows without bound after 1 s: the run stops there, marked failed, with finite metrics."""
    wind = Profile((0.0, 1.0, 1.05), (0.0, 0.0, 1e200))
    case = DrivingCase(3.0, Profile.constant(10.0), wind=wind, speed0=10.0)
    result = run_closed_loop(car, Hold(), case)
    assert not result.success and result.status == "failed"
    assert result.message.startswith("the plant failed: non-finite state at t = 1.0")
    assert result.series["t"][-1] == pytest.approx(1.0)  # the sample whose interval failed is the last one kept
    assert all(math.isfinite(result.metrics[m]) for m in ("rms_speed_error_mps", "fuel_l_per_100km"))
