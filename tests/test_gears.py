"""Gear logic: the discrete schedule with hysteresis, no chattering, and the smooth form."""

import casadi as ca
import numpy as np
import pytest

from speedmpc.models.gears import Gearbox, band_speeds, gearbox_input_speed, schedule_gear, shift_speeds, smooth_gear


def _sweep(params, speeds, throttle, gear, dt=0.1):
    box = Gearbox(params, gear)
    gears = []
    for v in speeds:
        box.update(v, throttle, dt)
        gears.append(box.gear)
    return np.array(gears)


@pytest.mark.parametrize("name", ["car", "truck"])
@pytest.mark.parametrize("throttle", [0.0, 0.5, 1.0])
def test_shifts_follow_the_schedule_with_hysteresis(name, throttle, request):
    params = request.getfixturevalue(name).params
    up, down = shift_speeds(params, throttle)
    top = (
        params.engine.cutoff_speed
        * params.tyres.radius
        / (params.driveline.gear_ratios[-1] * params.driveline.final_drive)
    )
    rising = np.linspace(0.1, top, 20000)
    gears_up = _sweep(params, rising, throttle, params.launch.start_gear, dt=10.0)
    for k in np.nonzero(np.diff(gears_up) > 0)[0] + 1:
        # the upshift happens at the first sample whose engine speed in the old gear exceeds up(throttle)
        assert gearbox_input_speed(params, rising[k], gears_up[k - 1]) > up
        assert gearbox_input_speed(params, rising[k - 1], gears_up[k - 1]) <= up
    assert gears_up[-1] == params.n_gears
    falling = rising[::-1]
    gears_down = _sweep(params, falling, throttle, params.n_gears, dt=10.0)
    for k in np.nonzero(np.diff(gears_down) < 0)[0] + 1:
        assert gearbox_input_speed(params, falling[k], gears_down[k - 1]) < down
        assert gearbox_input_speed(params, falling[k - 1], gears_down[k - 1]) >= down
    assert gears_down[-1] == params.launch.start_gear
    # hysteresis: inside each band the gear depends on the direction of travel
    for v_down, v_up in band_speeds(params, throttle):
        inside = (rising > v_down + 1e-6) & (rising < v_up - 1e-6)
        assert np.all(gears_up[inside] < gears_down[::-1][inside])


@pytest.mark.parametrize("name", ["car", "truck"])
def test_no_chattering_around_a_shift_point(name, request):
    params = request.getfixturevalue(name).params
    v_down, v_up = band_speeds(params, 0.5)[0]
    wiggle = v_up * (1.0 - 0.005 * np.cos(np.linspace(0, 40 * np.pi, 4000)))
    gears = _sweep(params, wiggle, 0.5, params.launch.start_gear, dt=0.05)
    assert np.count_nonzero(np.diff(gears)) == 1


def test_min_time_in_gear_and_shift_interruption(truck):
    params = truck.params
    box = Gearbox(params, 3)
    v_fast = band_speeds(params, 1.0)[-1][1] * 1.5  # above every upshift point
    shifts, factors = [], []
    dt = 0.01
    for _ in range(1000):
        before = box.gear
        box.update(v_fast, 1.0, dt)
        factors.append(box.shift_factor)
        if box.gear != before:
            shifts.append(box.time_in_gear)
    steps_between = np.diff(np.nonzero(np.diff([0.0] + factors) < 0)[0])
    assert len(shifts) >= 3
    assert np.all(steps_between * dt >= params.shifting.min_time_in_gear - 1e-9)
    interrupted = np.count_nonzero(np.array(factors[:150]) < 1.0)
    assert interrupted * dt == pytest.approx(params.shifting.shift_duration, abs=dt + 1e-9)


def test_fixed_gear_mode_never_shifts(car):
    box = Gearbox(car.params, 4, fixed=True)
    for v in np.linspace(0, 80, 500):
        box.update(v, 1.0, 1.0)
    assert box.gear == 4 and box.shift_factor == 1.0


@pytest.mark.parametrize("name", ["car", "truck"])
@pytest.mark.parametrize("throttle", [0.1, 0.6, 1.0])
def test_smooth_logic_matches_discrete_ratio_away_from_shift_points(name, throttle, request):
    params = request.getfixturevalue(name).params
    v, u = ca.SX.sym("v"), ca.SX.sym("u")
    ratio_fn = ca.Function("ratio", [v, u], [smooth_gear(params, v, u)[0]])
    bands = band_speeds(params, throttle)
    steps = np.abs(np.diff(params.driveline.overall_ratios))
    top = bands[-1][1] * 1.3
    checked = 0
    for speed in np.linspace(0.2, top, 3000):
        if any(lo - 0.02 * (hi - lo) <= speed <= hi + 0.02 * (hi - lo) for lo, hi in bands):
            continue
        gear = schedule_gear(params, speed, throttle)
        # away from the bands, rising and falling histories agree on this gear
        discrete = params.driveline.overall_ratios[gear - 1]
        assert float(ratio_fn(speed, throttle)) == pytest.approx(discrete, abs=1e-3 * steps.max())
        checked += 1
    assert checked > 1000


def test_gearbox_rejects_an_impossible_gear(car):
    with pytest.raises(ValueError, match="gear = 9"):
        Gearbox(car.params, 9)


def test_anti_hunting_upshift_needs_a_power_reserve_in_the_next_gear(truck):
    params = truck.params
    v = 80 / 3.6
    # gear 11 just past its upshift line at the throttle that holds a 4 % grade
    throttle = 0.37
    up, _ = shift_speeds(params, throttle)
    assert gearbox_input_speed(params, v, 11) > up
    plain = Gearbox(params, 11)
    plain.update(v, throttle, 1.0)
    assert plain.gear == 12  # without the rule the schedule alone upshifts ...
    guarded = Gearbox(params, 11, full_load=truck.full_load_torque)
    guarded.update(v, throttle, 1.0)
    assert guarded.gear == 11  # ... into a gear that would need a kick-down right away
    # at full throttle past the upshift speed the next gear has the power: it shifts
    fast = band_speeds(params, 1.0)[-2][1] * 1.01  # just above the 10 -> 11 upshift speed
    full = Gearbox(params, 10, full_load=truck.full_load_torque)
    full.update(fast, 1.0, 1.0)
    assert full.gear == 11


def _speed_walk(params, rng, steps, dt):
    """Speeds that wander up and down through every shift band, with throttles that jump."""
    d = params.driveline
    top = params.engine.cutoff_speed * params.tyres.radius / (d.gear_ratios[-1] * d.final_drive)
    accel = np.repeat(rng.uniform(-4.0, 4.0, steps // 50 + 1), 50)[:steps]
    speeds = np.clip(np.cumsum(accel * dt) + 0.3 * top, 0.0, 0.95 * top)
    throttles = np.repeat(rng.choice([0.0, 0.3, 0.7, 1.0], steps // 37 + 1), 37)[:steps]
    return speeds, throttles


@pytest.mark.parametrize("name", ["car", "truck"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_replay_equals_step_by_step_updates(name, seed, request):
    model = request.getfixturevalue(name)
    params, dt = model.params, 0.01
    speeds, throttles = _speed_walk(params, np.random.default_rng(seed), 20000, dt)
    start = schedule_gear(params, speeds[0], throttles[0])
    stepwise = Gearbox(params, start, full_load=model.full_load_torque)
    states = []
    for v, u in zip(speeds, throttles):
        stepwise.update(v, u, dt)
        states.append((stepwise.gear, stepwise.shift_factor, stepwise.time_in_gear, stepwise.shift_remaining))
    replayed = Gearbox(params, start, full_load=model.full_load_torque)
    k, calls = 0, 0
    while k < len(speeds):
        before = (replayed.gear, replayed.shift_factor)
        used, changed = replayed.replay(speeds[k : k + 300], throttles[k : k + 300], dt)
        k, calls = k + used, calls + 1
        after = (replayed.gear, replayed.shift_factor, replayed.time_in_gear, replayed.shift_remaining)
        assert after == states[k - 1]  # exactly: the same numbers as step by step
        assert changed == (after[:2] != before)
        if changed:  # and no earlier step of the call changed anything
            assert all(state[:2] == before for state in states[k - used : k - 1])
    shifts = int(np.count_nonzero(np.diff([s[0] for s in states])))
    assert shifts >= 10 and calls > shifts  # the walk shifts often, so the test sees many events


def test_replay_of_a_fixed_gear_box_changes_nothing(car):
    box = Gearbox(car.params, 2, fixed=True)
    assert box.replay(np.linspace(0.0, 60.0, 500), 1.0, 0.01) == (500, False)
    assert box.gear == 2


@pytest.mark.parametrize("name", ["car", "truck"])
def test_quiet_steps_change_nothing_and_reach_the_end_of_a_shift(name, request):
    model = request.getfixturevalue(name)
    params, dt = model.params, 0.01
    speeds, throttles = _speed_walk(params, np.random.default_rng(3), 20000, dt)
    box = Gearbox(params, schedule_gear(params, speeds[0], throttles[0]), full_load=model.full_load_torque)
    before, after, quiet, under_way = [], [], [], []
    for v, u in zip(speeds, throttles):
        before.append((box.gear, box.shift_factor))
        quiet.append(box.quiet_steps(dt))
        under_way.append(box.shift_remaining > 0)
        box.update(v, u, dt)
        after.append((box.gear, box.shift_factor))
    checked_shifts = 0
    for i, q in enumerate(quiet):
        assert all(state == before[i] for state in after[i : i + q])  # nothing changes in the quiet updates
        if under_way[i] and i + q < len(after):  # and the next one ends the torque interruption
            assert after[i + q] == (before[i][0], 1.0)
            checked_shifts += 1
    assert checked_shifts > 100 and max(quiet) > 10


def test_quiet_steps_of_a_fixed_or_settled_gearbox_are_none(car):
    assert Gearbox(car.params, 2, fixed=True).quiet_steps(0.01) == 0
    assert Gearbox(car.params, 2).quiet_steps(0.01) == 0  # never shifted: the minimum time is over
