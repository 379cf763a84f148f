"""PI speed controller: anti-windup on a hill, tuning margins, the linearised plant, the force map."""

import math
from dataclasses import replace

import control
import numpy as np
import pytest

from speedmpc.models.simulate import Profile
from speedmpc.models.trim import cruise_point
from speedmpc.mpc.controllers.pi.controller import ForceMap, PIController, PISettings
from speedmpc.mpc.controllers.pi.tuning import linearise, tune_pi
from speedmpc.mpc.simulation.closed_loop import run_closed_loop
from speedmpc.scenarios.case import ComfortLimits, DrivingCase
from speedmpc.scenarios.cycles import nedc

pytestmark = [
    pytest.mark.filterwarnings("ignore:stability_margins:UserWarning"),
    pytest.mark.filterwarnings("ignore:Badly conditioned filter coefficients"),
]

KMH = 1.0 / 3.6

# ---------------------------------------------------------------------------------------------
# 1. Anti-windup: a loaded truck at 80 km/h on a 7 % hill it can only climb at about 56 km/h
# ---------------------------------------------------------------------------------------------

HILL_START, HILL_LENGTH, HILL_RAMP = 300.0, 700.0, 20.0
HILL_END = HILL_START + 2 * HILL_RAMP + HILL_LENGTH
HILL_GRADE = math.atan(0.07)
HILL_PAYLOAD = 25000.0  # kg: a loaded semi-trailer; the solo tractor would climb 7 % at 120 km/h
HILL_SPEED = 80.0 * KMH


@pytest.fixture(scope="module")
def hill_runs(truck):
    """The same tuned PI with each anti-windup mode, over the hill and 60 s of flat road after it."""
    tuning = tune_pi(truck, HILL_SPEED, 0.5, 60.0, 0.1)
    grade = Profile(
        (HILL_START, HILL_START + HILL_RAMP, HILL_END - HILL_RAMP, HILL_END), (0.0, HILL_GRADE, HILL_GRADE, 0.0)
    )
    case = DrivingCase(
        duration=120.0,
        speed_ref=Profile.constant(HILL_SPEED),
        grade=grade,
        payload=HILL_PAYLOAD,
        speed0=HILL_SPEED,
        comfort=ComfortLimits.truck(),
    )
    runs = {}
    for mode in ("back_calculation", "conditional", "none"):
        settings = replace(tuning.settings, anti_windup=mode)
        runs[mode] = run_closed_loop(truck, PIController(truck, settings), case)
    return runs


def overshoot_after_crest(result):
    after = result.s >= HILL_END
    assert np.count_nonzero(after) > 400, "the run must continue well past the crest"
    return float(np.max(result.v[after] - result.v_ref[after]))


def test_hill_saturates_the_throttle(hill_runs):
    for mode, r in hill_runs.items():
        assert r.success, mode
        saturated = np.count_nonzero(r.throttle == 1.0)
        assert saturated * 0.1 > 20.0, f"{mode}: throttle at 1 for only {saturated} samples"
        # the hill really is too steep: the truck loses far more than a PI error's worth of speed
        assert np.min(r.v) < HILL_SPEED - 5.0, mode
        assert np.all(r.throttle[(r.s > HILL_START + 150) & (r.s < HILL_END - HILL_RAMP)] == 1.0), mode


def test_without_anti_windup_the_integrator_winds_up(hill_runs):
    assert overshoot_after_crest(hill_runs["none"]) > 3.0


@pytest.mark.parametrize("mode", ["back_calculation", "conditional"])
def test_anti_windup_cuts_the_overshoot_after_the_crest(hill_runs, mode):
    wound = overshoot_after_crest(hill_runs["none"])
    protected = overshoot_after_crest(hill_runs[mode])
    assert protected < wound / 3.0, f"{mode}: {protected:.2f} m/s vs {wound:.2f} m/s without anti-windup"
    assert protected < 1.0
    # and it then holds the reference: the last 20 s within 0.3 m/s
    r = hill_runs[mode]
    assert np.max(np.abs(r.v - r.v_ref)[r.t >= 100.0]) < 0.3


# ---------------------------------------------------------------------------------------------
# 2. Tuning and the linearised plant
# ---------------------------------------------------------------------------------------------

OPERATING_POINTS = [("car", 15.0), ("car", 25.0), ("truck", 15.0), ("truck", 25.0)]
REQUESTS = [(0.5, 60.0), (0.3, 55.0)]


def vehicle(request, name):
    return request.getfixturevalue(name)


@pytest.mark.parametrize("crossover, phase_margin", REQUESTS)
@pytest.mark.parametrize("name, speed", OPERATING_POINTS)
def test_tuning_reports_python_control_margins(request, name, speed, crossover, phase_margin):
    model = vehicle(request, name)
    tuning = tune_pi(model, speed, crossover, phase_margin, 0.1)
    gm, pm, _, _, wgc, _ = control.stability_margins(tuning.loop)
    assert tuning.crossover == pytest.approx(wgc, rel=1e-6)
    assert tuning.phase_margin == pytest.approx(pm, rel=1e-6)
    assert tuning.gain_margin == pytest.approx(gm, rel=1e-6)
    # achieved close to requested (the design is on the continuous loop with a Ts/2 delay)
    assert abs(tuning.phase_margin - phase_margin) < 3.0
    assert tuning.crossover == pytest.approx(crossover, rel=0.1)


@pytest.mark.parametrize("name, speed", OPERATING_POINTS)
def test_tuned_loop_frequency_response(request, name, speed):
    """Margins checked on the loop's own polynomials, without python-control's margin code."""
    model = vehicle(request, name)
    ts = 0.1
    tuning = tune_pi(model, speed, 0.5, 60.0, ts)
    num, den = (np.asarray(p[0][0], dtype=float) for p in control.tfdata(tuning.loop))

    def loop(w):
        z = np.exp(1j * w * ts)
        return np.polyval(num, z) / np.polyval(den, z)

    at_crossover = loop(tuning.crossover)
    assert abs(at_crossover) == pytest.approx(1.0, rel=1e-6)
    assert 180.0 + math.degrees(np.angle(at_crossover)) == pytest.approx(tuning.phase_margin, abs=1e-4)
    # the loop is also the PI the controller runs: C(z) = kp (1 + Ts/Ti / (z - 1))
    s = tuning.settings
    plant_d = control.sample_system(control.ss2tf(tuning.plant), ts, method="zoh")
    z = np.exp(1j * 0.7 * ts)
    pi = s.kp * (1.0 + ts / s.ti / (z - 1.0))
    assert loop(0.7) == pytest.approx(pi * complex(control.evalfr(plant_d, z)), rel=1e-6)
    # and the closed loop is stable
    assert np.max(np.abs(np.roots(np.polyadd(den, num)))) < 1.0


@pytest.mark.parametrize("name, speed", OPERATING_POINTS)
def test_linearisation_matches_finite_differences(request, name, speed):
    model = vehicle(request, name)
    op = cruise_point(model, speed)
    ratio = model.params.driveline.overall_ratios[op.gear - 1]

    def rates(z):  # z = (v, load, throttle) -> (dv/dt, dload/dt)
        x = [0.0, z[0], z[1]]
        return np.array(model.ode(x, [z[2], 0.0], [op.grade, op.headwind, op.payload], ratio, 1.0)).ravel()[1:3]

    z0 = np.array([op.speed, op.load, op.load])
    jac = np.zeros((2, 3))
    for i, h in enumerate((1e-3, 1e-5, 1e-5)):
        dz = np.zeros(3)
        dz[i] = h
        jac[:, i] = (rates(z0 + dz) - rates(z0 - dz)) / (2 * h)
    lin = linearise(model, op)
    np.testing.assert_allclose(np.asarray(lin.A), jac[:, :2], rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(np.asarray(lin.B), jac[:, 2:], rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(np.asarray(lin.C), [[1.0, 0.0]])
    # the engine-load lag: dload/dt = (throttle - load) / tau
    tau = model.params.engine.torque_time_constant
    assert lin.A[1, 1] == pytest.approx(-1.0 / tau, rel=1e-9)
    assert lin.B[1, 0] == pytest.approx(1.0 / tau, rel=1e-9)




@pytest.mark.parametrize(
    "name, speed",
    [
        ("car", 15.0),
        ("car", 25.0),
        ("truck", 15.0),
        ("truck", 25.0),
    ],
)
def test_linearised_throttle_gain_is_the_force_range(request, name, speed):
    """Static gain throttle -> acceleration (engine load settled) = (F1 - F0) / m_eff."""
    model = vehicle(request, name)
    op = cruise_point(model, speed)
    lin = linearise(model, op)
    a, b = np.asarray(lin.A), np.asarray(lin.B)
    settled_load_per_throttle = b[1, 0] / -a[1, 1]
    gain = a[0, 1] * settled_load_per_throttle + b[0, 0]
    f0, f1, m_eff = ForceMap(model).force_range(speed, op.gear)
    assert gain == pytest.approx((f1 - f0) / m_eff, rel=1e-4)
    # the force-input plant of the tuning then accelerates by 1/m_eff per newton
    plant = tune_pi(model, speed).plant
    pa, pb = np.asarray(plant.A), np.asarray(plant.B)
    assert pa[0, 1] * pb[1, 0] / -pa[1, 1] + pb[0, 0] == pytest.approx(1.0 / m_eff, rel=1e-4)


# ---------------------------------------------------------------------------------------------
# 3. Rejected requests and settings
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("crossover, phase_margin", [(20.0, 89.0), (5.0, 80.0)])
def test_infeasible_tuning_request_raises(car, crossover, phase_margin):
    with pytest.raises(ValueError, match=r"tune_pi: a PI cannot reach .*phase margin"):
        tune_pi(car, 25.0, crossover, phase_margin, 0.1)


def test_too_low_crossover_raises_a_clear_error(car):
    with pytest.raises(ValueError, match=r"tune_pi:.*phase margin"):
        tune_pi(car, 25.0, 0.001, 60.0, 0.1)


@pytest.mark.parametrize(
    "crossover, phase_margin, field", [(0.0, 60.0, "crossover"), (-1.0, 60.0, "crossover"), (0.5, 90.0, "phase_margin")]
)
def test_out_of_range_tuning_request_raises(car, crossover, phase_margin, field):
    with pytest.raises(ValueError, match=field):
        tune_pi(car, 25.0, crossover, phase_margin, 0.1)


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"kp": 0.0}, "kp"),
        ({"kp": -100.0}, "kp"),
        ({"kp": math.nan}, "kp"),
        ({"ti": 0.0}, "ti"),
        ({"ti": math.inf}, "ti"),
        ({"sample_time": -0.1}, "sample_time"),
        ({"anti_windup": "clamping"}, "anti_windup"),
        ({"tracking_time": 0.0}, "tracking_time"),
    ],
)
def test_bad_pi_settings_raise_naming_the_field(changes, field):
    fields = {"kp": 1000.0, "ti": 10.0, **changes}
    with pytest.raises(ValueError, match=rf"PISettings: {field} = "):
        PISettings(**fields)


# ---------------------------------------------------------------------------------------------
# 4. Force map
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name, speed", [("car", 25.0), ("truck", 15.0)])
def test_force_map_command_inverts_the_affine_map(request, name, speed):
    model = vehicle(request, name)
    fmap = ForceMap(model)
    f0, f1, _ = fmap.force_range(speed, cruise_point(model, speed).gear)
    brake_max = model.params.brakes.max_force
    assert f0 < 0 < f1  # engine drag at closed throttle
    for u in (0.0, 0.1, 0.37, 0.8, 1.0):
        throttle, brake, achieved = fmap.command(f0 + u * (f1 - f0), f0, f1)
        assert throttle == pytest.approx(u, abs=1e-12) and brake == 0.0
        assert achieved == pytest.approx(f0 + u * (f1 - f0), rel=1e-12)
    throttle, brake, achieved = fmap.command(0.0, f0, f1)  # coasting without force needs some throttle
    assert throttle == pytest.approx(-f0 / (f1 - f0)) and brake == 0.0 and achieved == pytest.approx(0.0, abs=1e-9)
    for b in (0.05, 0.5, 1.0):
        throttle, brake, achieved = fmap.command(f0 - b * brake_max, f0, f1)
        assert throttle == 0.0 and brake == pytest.approx(b, rel=1e-12)
        assert achieved == pytest.approx(f0 - b * brake_max, rel=1e-12)
    # beyond the range: saturated, and the achieved force says so
    assert fmap.command(f1 + 5000.0, f0, f1) == pytest.approx((1.0, 0.0, f1))
    assert fmap.command(f0 - 3 * brake_max, f0, f1) == pytest.approx((0.0, 1.0, f0 - brake_max))


def model_wheel_force(model, speed, gear, throttle, brake):
    """Traction minus brake force from the model, engine load settled at the throttle."""
    names = model.outputs.name_out()
    ratio = model.params.driveline.overall_ratios[gear - 1]
    out = dict(zip(names, model.outputs([0.0, speed, throttle], [throttle, brake], [0.0, 0.0, 0.0], ratio, 1.0, gear)))
    return float(out["traction_force"]) - float(out["brake_force"])


@pytest.mark.parametrize(
    "name, speed",
    [
        ("truck", 25.0),
        ("car", 25.0),
    ],
)
def test_force_map_achieves_its_force_on_the_model(request, name, speed):
    """The throttle or brake the map returns gives the model (settled) the force the map reports."""
    model = vehicle(request, name)
    fmap = ForceMap(model)
    gear = cruise_point(model, speed).gear
    f0, f1, _ = fmap.force_range(speed, gear)
    requests = list(np.linspace(f0, f1, 9)) + [f0 - 0.1 * model.params.brakes.max_force, f0 - 5000.0]
    for force in requests:
        throttle, brake, achieved = fmap.command(force, f0, f1, fmap.brake_range(speed, gear))
        assert model_wheel_force(model, speed, gear, throttle, brake) == pytest.approx(achieved, abs=1e-3 * (f1 - f0))


def test_force_map_brake_saturates_at_the_tyre_limit(car):
    fmap = ForceMap(car)
    gear = cruise_point(car, 25.0).gear
    f0, f1, _ = fmap.force_range(25.0, gear)
    throttle, brake, achieved = fmap.command(f0 - 16000.0, f0, f1, fmap.brake_range(25.0, gear))
    assert brake == 1.0  # 16 kN is beyond the tyre limit (12.9 kN): the pedal saturates
    assert model_wheel_force(car, 25.0, gear, throttle, brake) == pytest.approx(achieved, rel=0.01)


# ---------------------------------------------------------------------------------------------
# Standstill hold: the first stops of the NEDC, on a 3 % downhill so that the brake must hold
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("grade", [0.0, -math.atan(0.03)])
def test_pi_holds_the_vehicle_at_rest_at_the_nedc_stops(car, grade):
    cycle = nedc()
    reference = Profile(tuple(cycle.time), tuple(cycle.speed))
    case = DrivingCase(duration=120.0, speed_ref=reference, grade=Profile.constant(grade), comfort=ComfortLimits.car())
    tuning = tune_pi(car, 50 * KMH, 0.5, 60.0, 0.2)
    run = run_closed_loop(car, PIController(car, tuning.settings), case)
    t, v, v_ref = run.series["t"], run.series["v"], run.series["v_ref"]
    at_rest = v_ref <= 0
    starts = t[at_rest & ~np.concatenate([[False], at_rest[:-1]])]
    since = np.array([ti - starts[starts <= ti].max() if r else -1.0 for ti, r in zip(t, at_rest)])
    held = since > 3.0
    assert len(starts) >= 3 and np.count_nonzero(held) > 50, "the run must hold several stops"
    assert np.max(v[held]) <= 0.05
    # away from the stops the PI still tracks: the error stays small while the reference moves
    assert np.sqrt(np.mean((v_ref - v)[~at_rest] ** 2)) < 0.3
