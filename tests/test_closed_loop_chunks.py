"""The closed loop's plant, integrated a sample per call, against stepping its commands one step at a time."""

import math

import numpy as np
import pytest

from speedmpc.models.gears import Gearbox
from speedmpc.models.simulate import Plant, Profile
from speedmpc.mpc.controllers.pi.controller import PIController
from speedmpc.mpc.controllers.pi.tuning import tune_pi
from speedmpc.mpc.simulation.closed_loop import PLANT_DT, ClosedLoop, initial_state, run_closed_loop
from speedmpc.scenarios.case import DrivingCase

pytestmark = [
    pytest.mark.filterwarnings("ignore:stability_margins:UserWarning"),
    pytest.mark.filterwarnings("ignore:Badly conditioned filter coefficients"),
]

CASE = DrivingCase(
    50.0,
    Profile((0.0, 12.0, 30.0, 38.0, 50.0), (0.0, 22.0, 22.0, 3.0, 3.0)),  # launch, cruise, brake
    grade=Profile((0.0, 150.0, 300.0), (0.0, math.atan(0.04), math.atan(-0.02))),
    wind=Profile((0.0, 10.0, 20.0), (0.0, 9.0, -3.0)),
)


@pytest.fixture(scope="module")
def pi_settings(car):
    return tune_pi(car, 60 / 3.6, 0.5, 60.0, 0.2).settings


def _replayed_step_by_step(model, result, case):
    """Plant states and gears at the samples when the recorded commands are applied one step per call."""
    x, gear = initial_state(model, case)
    gearbox = Gearbox(model.params, gear, full_load=model.full_load_torque)
    plant = Plant(model, PLANT_DT, "rk", case.grade, case.wind)
    substeps = round(0.2 / PLANT_DT)
    states, gears = [], []
    for k, (throttle, brake) in enumerate(zip(result.series["throttle"], result.series["brake"])):
        states.append(x)
        gears.append(gearbox.gear)
        t = k * 0.2
        for j in range(substeps):
            gearbox.update(x[1], throttle, PLANT_DT)
            x = plant.step(x, throttle, brake, case.payload, gearbox.ratio, gearbox.shift_factor, t + j * PLANT_DT)
            x[1], x[2] = max(x[1], 0.0), min(max(x[2], 0.0), 1.0)
    return np.array(states), np.array(gears)


def test_closed_loop_plant_equals_one_call_per_step(car, pi_settings):
    result = run_closed_loop(car, PIController(car, pi_settings), CASE)
    states, gears = _replayed_step_by_step(car, result, CASE)
    np.testing.assert_array_equal(result.series["gear"], gears)
    assert np.count_nonzero(np.diff(gears)) >= 4  # shifts up on the launch and down while braking
    np.testing.assert_allclose(result.series["s"], states[:, 0], rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(result.series["v"], states[:, 1], rtol=1e-13, atol=1e-12)


def test_splitting_a_sample_into_several_advances_changes_nothing(car, pi_settings):
    whole = run_closed_loop(car, PIController(car, pi_settings), CASE)
    loop = ClosedLoop(car, PIController(car, pi_settings), CASE)
    while not loop.done:
        loop.sample()
        if loop.done:
            break
        for steps in (7, 1, 12):
            loop.advance(steps)
    split = loop.result()
    for key in ("s", "v", "throttle", "brake", "gear"):
        np.testing.assert_array_equal(split.series[key], whole.series[key])
