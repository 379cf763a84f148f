"""The controller registry: one entry per controller table a scenario file may have."""

import pytest

from speedmpc.models import build_vehicle
from speedmpc.mpc.controllers.nmpc.controller import MPCController
from speedmpc.mpc.controllers.pi.controller import PIController
from speedmpc.mpc.controllers.registry import FEEDBACK_CONTROLLERS, REGISTRY, build_controller, check_controller_tables
from speedmpc.scenarios.errors import ScenarioFileError
from speedmpc.scenarios.scenario import CONTROLLERS, bundled_scenario_names, load_scenario, parse_scenario


def test_registry_has_exactly_the_controller_tables_of_the_file_format():
    assert tuple(REGISTRY) == CONTROLLERS
    assert FEEDBACK_CONTROLLERS == ("mpc", "pi", "eco", "acc")
    assert all(entry.name == name for name, entry in REGISTRY.items())
    assert all((entry.build is None) != (entry.run_baseline is None) for entry in REGISTRY.values())


def test_every_bundled_scenario_passes_the_controller_check():
    for name in bundled_scenario_names():
        check_controller_tables(load_scenario(name))


def test_build_controller_builds_the_feedback_controllers_only():
    scenario = load_scenario("car_steps")
    model = build_vehicle(scenario.vehicle)
    assert isinstance(build_controller(scenario, model, "pi"), PIController)
    assert isinstance(build_controller(scenario, model, "mpc"), MPCController)
    with pytest.raises(ValueError, match=r"name = 'lpf': must be one of \['mpc', 'pi', 'eco', 'acc'\]"):
        build_controller(scenario, model, "lpf")


@pytest.mark.parametrize("table, field, allowed", [
    ({"mpc": {"horizon": 0}}, "controllers.mpc.horizon", "must be an integer >= 1"),
    ({"mpc": {"horizn": 10}}, "controllers.mpc.horizn", "unknown setting"),
    ({"pi": {"phase_margin": 95.0}}, "controllers.pi.phase_margin", None),
    ({"lpf": {"tau_engine": -1.0}}, "controllers.lpf.tau_engine", "must be a finite number of seconds >= 0"),
])
def test_a_bad_setting_names_its_field(table, field, allowed):
    raw = {
        "description": "check", "vehicle": "car", "duration": 10.0, "sample_time": 0.2,
        "reference": {"speed_kmh": 50.0}, "controllers": table,
    }
    scenario = parse_scenario(raw, "check.toml")
    with pytest.raises(ScenarioFileError) as info:
        check_controller_tables(scenario)
        build_controller(scenario, build_vehicle(scenario.vehicle), "pi")
    assert info.value.field == field
    if allowed:
        assert info.value.allowed.startswith(allowed)
