"""The WLTC from the optional ``wltp`` package: published distance, a scenario on it, the missing-package message."""

from __future__ import annotations

import dataclasses
import importlib

import numpy as np
import pytest

from speedmpc.models import build_vehicle
from speedmpc.mpc.controllers.registry import build_controller
from speedmpc.mpc.simulation.closed_loop import run_closed_loop
from speedmpc.scenarios import cycles
from speedmpc.scenarios.errors import ScenarioFileError
from speedmpc.scenarios.scenario import load_scenario, parse_scenario

pytest.importorskip("wltp.cycles", reason="the WLTC needs the optional package wltp (pip install 'speedmpc[wltp]')")


def test_class_3b_is_1800_s_and_23_27_km():
    cycle = cycles.wltc("class3b")
    assert cycle.time[-1] == pytest.approx(1800.0)
    assert np.trapezoid(cycle.speed, cycle.time) / 1000 == pytest.approx(23.27, rel=0.01)
    assert cycle.speed.max() * 3.6 == pytest.approx(131.3, abs=0.05)  # the extra-high phase's top speed


def test_every_class_loads_at_1_hz():
    runs = {c: cycles.wltc(c) for c in cycles.WLTC_CLASSES}
    for name, cycle in runs.items():
        assert np.all(np.diff(cycle.time) == 1.0) and cycle.speed[0] == 0.0 and cycle.speed[-1] == 0.0, name
    assert {c: runs[c].time[-1] for c in ("class2", "class3a", "class3b")} == dict.fromkeys(
        ("class2", "class3a", "class3b"), 1800.0
    )
    assert not np.array_equal(runs["class3a"].speed, runs["class3b"].speed)


def test_the_bundled_wltc_scenario_drives_the_cycle():
    scenario = load_scenario("car_wltc")
    case = dataclasses.replace(scenario.case, duration=60.0)
    model = build_vehicle(scenario.vehicle)
    result = run_closed_loop(model, build_controller(scenario, model, "pi"), case)
    assert result.success
    assert np.max(np.abs(result.series["v"] - result.series["v_ref"])) < 1.5  # the PI follows the first minute


def test_without_the_package_the_scenario_names_the_extra_and_the_import_error(monkeypatch):
    real = importlib.import_module

    def missing(name, *args):
        if name.startswith("wltp"):
            raise ModuleNotFoundError("No module named 'wltp'")
        return real(name, *args)

    monkeypatch.setattr(cycles.importlib, "import_module", missing)
    raw = {"description": "w", "vehicle": "car", "duration": 10.0, "reference": {"cycle": "WLTC class3b"},
           "controllers": {"pi": {}}}
    with pytest.raises(ScenarioFileError) as info:
        parse_scenario(raw, "w.toml")
    assert info.value.field == "reference.cycle"
    assert "speedmpc[wltp]" in str(info.value) and "No module named 'wltp'" in str(info.value)
