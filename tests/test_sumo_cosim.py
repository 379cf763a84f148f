"""SUMO co-simulation: the ego inside a running SUMO follows the speedmpc closed loop exactly.

The reference is an independent run of :func:`speedmpc.mpc.simulation.closed_loop.run_closed_loop` on the same
scenario and controller (no SUMO involved); SUMO's own CC vehicle is checked against
:func:`speedmpc.mpc.controllers.lpf.laws.simulate_lpf`. Skipped, with the reason, without the ``sumo`` extra.
"""

import dataclasses
import json

import numpy as np
import pytest

pytest.importorskip("libsumo", reason="SUMO is not installed: pip install -e '.[sumo]' (eclipse-sumo, libsumo 1.28)")

from speedmpc.models.dynamics import build_vehicle  # noqa: E402
from speedmpc.mpc.cli import main  # noqa: E402
from speedmpc.mpc.controllers.registry import build_controller
from speedmpc.mpc.simulation.closed_loop import run_closed_loop  # noqa: E402
from speedmpc.mpc.sumo.cosim import EGO_START, run_cosimulation  # noqa: E402
from speedmpc.scenarios.scenario import load_scenario  # noqa: E402

SPEED_TOLERANCE = 1e-6  # m/s
POSITION_TOLERANCE = 1e-6  # m


@pytest.fixture(scope="module", params=[("car_steps", "pi", 20.0), ("truck_steps", "mpc", 16.0)], ids=lambda p: p[0])
def cosim_and_closed_loop(request):
    name, controller, duration = request.param
    scenario = load_scenario(name)
    cosim = run_cosimulation(scenario, controller, duration=duration)
    model = build_vehicle(scenario.vehicle)
    case = dataclasses.replace(scenario.case, duration=duration)
    closed = run_closed_loop(model, build_controller(scenario, model, controller), case)
    return scenario, controller, cosim, closed


def test_ego_in_sumo_equals_the_closed_loop(cosim_and_closed_loop):
    _, controller, cosim, closed = cosim_and_closed_loop
    ego = cosim.results[controller]
    assert len(ego.series["t"]) == len(closed.series["t"])
    np.testing.assert_allclose(ego.series["t"], closed.series["t"], rtol=0, atol=1e-9)
    assert np.max(np.abs(ego.series["v"] - closed.series["v"])) <= SPEED_TOLERANCE
    assert np.max(np.abs(ego.series["s"] - closed.series["s"])) <= POSITION_TOLERANCE
    np.testing.assert_array_equal(ego.series["throttle"], closed.series["throttle"])
    assert closed.series["v"].max() - closed.series["v"].min() > 1.0  # the run is not a trivial cruise


def test_every_sumo_step_follows_the_plant(cosim_and_closed_loop):
    _, _, cosim, _ = cosim_and_closed_loop
    tr, agreement = cosim.trace, cosim.agreement
    assert np.max(np.abs(tr["ego_v_sumo"] - tr["ego_v_plant"])) <= SPEED_TOLERANCE
    assert np.max(np.abs(tr["ego_s_sumo"] - tr["ego_s_plant"])) <= POSITION_TOLERANCE
    assert agreement["ego_max_abs_dv_sumo_vs_plant_mps"] <= SPEED_TOLERANCE
    # SUMO's reported acceleration is its own finite difference of the imposed speeds
    np.testing.assert_allclose(tr["ego_a_sumo"][1:], np.diff(tr["ego_v_sumo"]) / 0.1, atol=1e-9)


def test_sumo_cc_reference_equals_models_lpf(cosim_and_closed_loop):
    scenario, _, cosim, _ = cosim_and_closed_loop
    tr = cosim.trace
    assert np.max(np.abs(tr["reference_v_sumo"] - tr["reference_v_lpf"])) <= 1e-9
    assert cosim.agreement["reference_steps_with_a_leader_within_250m"] == 0
    # it was given the scenario's desired speed, step by step
    desired = [scenario.case.speed_ref(t) for t in tr["t"][:-1]]
    np.testing.assert_allclose(tr["reference_desired"][:-1], desired)
    assert "sumo_cc" in cosim.results and cosim.results["sumo_cc"].series["v"][0] == scenario.case.speed0


def test_background_traffic_follows_sumo_models(cosim_and_closed_loop):
    _, _, cosim, _ = cosim_and_closed_loop
    tr = cosim.trace
    assert np.nanmax(tr["background_count"]) == 4
    gaps = tr["follower_gap"][np.isfinite(tr["follower_gap"])]
    assert len(gaps) > 0 and np.all(gaps > 0)  # behind the ego, never colliding
    assert np.nanmax(tr["background_mean_speed"]) > 20.0  # SUMO drives them (inserted at the lane's speed)


def test_cli_sumo_writes_run_outputs(tmp_path, capsys):
    out = tmp_path / "cosim"
    assert main(["sumo", "car_steps", "--controller", "pi", "--duration", "4", "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    for file in ("pi.csv", "sumo_cc.csv", "metrics.csv", "metrics.json", "summary.md", "speed.png",
                 "sumo_trace.csv", "agreement.json"):  # fmt: skip
        assert file in names
    agreement = json.loads((out / "agreement.json").read_text())
    assert agreement["ego_max_abs_dv_sumo_vs_plant_mps"] <= SPEED_TOLERANCE and agreement["sumo_steps"] == 40
    header = (out / "sumo_trace.csv").read_text().splitlines()[0]
    assert header.startswith("t,ego_v_sumo,ego_v_plant")
    assert "## SUMO co-simulation" in (out / "summary.md").read_text()
    assert "wrote" in capsys.readouterr().out


def _one_line_error(capsys, *fragments):
    err = capsys.readouterr().err
    assert err.startswith("speedmpc: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for fragment in fragments:
        assert fragment in err, err


@pytest.mark.parametrize(
    "args, fragments",
    [
        (["--net", "no_such.net.xml"], ["--net 'no_such.net.xml': no such file"]),
        (["--sumocfg", "no_such.sumocfg"], ["no such file"]),
        (["--net", "a.xml", "--sumocfg", "b.xml"], ["give at most one"]),
        (["--controller", "lpf"], ["choose one of ['mpc', 'pi', 'eco', 'acc']"]),
        (["--duration", "-3"], ["--duration", "positive"]),
        (["--duration", "100000"], ["needs about", "are 25000 m long"]),
    ],
)
def test_cli_sumo_bad_arguments(args, fragments, tmp_path, capsys):
    assert main(["sumo", "car_steps", *args, "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, *fragments)
    assert not (tmp_path / "o").exists()


def test_cli_sumo_network_without_the_edges(tmp_path, capsys):
    net = tmp_path / "other.net.xml"
    net.write_text('<net><edge id="a"/><edge id="reference"/></net>')
    assert main(["sumo", "car_steps", "--net", str(net), "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "has no edge 'ego'")


def test_cli_sumo_unknown_scenario(tmp_path, capsys):
    assert main(["sumo", "no_such_scenario", "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "no bundled scenario")


def test_cli_sumo_gui_without_a_display(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["sumo", "car_steps", "--gui", "--duration", "1", "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "sumo-gui needs a display")


def test_cosimulation_on_a_user_network_and_configuration(tmp_path):
    # the bundled network passed as a user file, and a SUMO configuration naming it with its own traffic
    from speedmpc.mpc.sumo.native import bundled_network

    scenario = load_scenario("car_steps")
    on_net = run_cosimulation(scenario, "pi", duration=3.0, network=bundled_network())
    assert on_net.agreement["ego_max_abs_dv_sumo_vs_plant_mps"] <= SPEED_TOLERANCE
    routes = tmp_path / "traffic.rou.xml"
    routes.write_text(
        '<routes><route id="r" edges="ego"/><vehicle id="own_car" route="r" depart="0" departPos="0"/></routes>'
    )
    config = tmp_path / "road.sumocfg"
    config.write_text(
        f'<configuration><input><net-file value="{bundled_network()}"/><route-files value="traffic.rou.xml"/>'
        "</input></configuration>"
    )
    on_config = run_cosimulation(scenario, "pi", duration=3.0, sumocfg=config)
    assert on_config.agreement["background_vehicles_max_present"] == 1  # the configuration's own car
    assert on_config.agreement["ego_max_abs_dv_sumo_vs_plant_mps"] <= SPEED_TOLERANCE
    assert on_config.trace["ego_s_sumo"][0] == EGO_START
