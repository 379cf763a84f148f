"""The MPC step over a grid of settings: other horizons and every weight scaled by 0.1 and 10.

Short runs of car_steps (its first reference step) and truck_hill (onto the 4 % climb): no
sample may fall back or drive against the brakes (the runs have no time budget: step times
are the benchmark's business). The full grid is slow; the default suite runs its corners on
car_steps.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from speedmpc.models.dynamics import build_vehicle
from speedmpc.mpc.controllers.nmpc.controller import MPCController
from speedmpc.mpc.controllers.registry import mpc_settings
from speedmpc.mpc.simulation.closed_loop import run_closed_loop
from speedmpc.scenarios.scenario import load_scenario

DURATIONS = {"car_steps": 20.0, "truck_hill": 60.0}
"""Seconds run of each scenario: through car_steps' first step, and onto truck_hill's climb."""
WEIGHTS = ("w_speed", "w_rate", "w_brake", "w_slack", "w_slack_l1")
GRID = [{"horizon": n} for n in (10, 30, 50)] + [
    {name: factor} for name in WEIGHTS for factor in (0.1, 10.0)
]
"""Settings changed from the scenario's: a horizon, or one weight's factor."""
CORNERS = [{"horizon": 10}, {"horizon": 50}, {"w_rate": 0.1}, {"w_slack": 10.0}]


@pytest.fixture(scope="module")
def scenarios():
    loaded = {}
    for name in DURATIONS:
        scenario = load_scenario(name)
        loaded[name] = (scenario, build_vehicle(scenario.vehicle))
    return loaded


def _run(scenarios, name: str, change: dict):
    scenario, model = scenarios[name]
    settings, fallback = mpc_settings(scenario, model)
    replaced = {key: (value if key == "horizon" else getattr(settings, key) * value) for key, value in change.items()}
    controller = MPCController(model, dataclasses.replace(settings, **replaced), fallback)
    return run_closed_loop(model, controller, dataclasses.replace(scenario.case, duration=DURATIONS[name]))


def _check(result):
    assert result.success
    assert result.metrics["fallbacks"] == 0
    assert result.metrics["deadline_misses"] == 0
    assert not np.any((result.throttle > 0) & (result.brake > 0))


@pytest.mark.parametrize("change", CORNERS, ids=lambda c: ",".join(f"{k}={v:g}" for k, v in c.items()))
def test_corners_of_the_settings_grid_on_car_steps(scenarios, change):
    _check(_run(scenarios, "car_steps", change))


@pytest.mark.slow
@pytest.mark.parametrize("name", list(DURATIONS))
@pytest.mark.parametrize("change", GRID, ids=lambda c: ",".join(f"{k}={v:g}" for k, v in c.items()))
def test_the_settings_grid(scenarios, name, change):
    _check(_run(scenarios, name, change))
