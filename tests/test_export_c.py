"""The C export: it builds warning-free, and its controller and plant equal the Python ones.

References: the Python closed loop of the same scenario (controller commands, plant states at
every sample), fed to the C functions through ctypes, sample by sample.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import subprocess

import numpy as np
import pytest

from speedmpc.models import build_vehicle
from speedmpc.mpc.codegen.binding import STATUS_NAMES, ExportedMPCController, ExportedPlant, build_export, replay_in_c
from speedmpc.mpc.codegen.export import export_c
from speedmpc.mpc.controllers.base import Observation
from speedmpc.mpc.controllers.nmpc import controller as nmpc
from speedmpc.mpc.controllers.registry import mpc_settings
from speedmpc.mpc.simulation.closed_loop import PLANT_DT, initial_state, run_closed_loop
from speedmpc.scenarios.case import DrivingCase, Preview
from speedmpc.scenarios.errors import ScenarioFileError
from speedmpc.scenarios.scenario import load_scenario, parse_scenario

SCENARIO = "car_steps_hill"


class RecordingMPC(nmpc.MPCController):
    """The Python MPC, keeping every observation and command."""

    def reset(self):
        super().reset()
        self.log = []

    def step(self, observation):
        command = super().step(observation)
        self.log.append((observation, command))
        return command


def _scenario(solver: str):
    scenario = load_scenario(SCENARIO)
    if solver == "sqp":
        return scenario
    raw = dict(scenario.raw)
    raw["controllers"] = {**raw["controllers"], "mpc": {**raw["controllers"]["mpc"], "solver": solver}}
    return parse_scenario(raw, scenario.path)


@pytest.fixture(scope="module", params=["sqp", "rti"])
def export(request, tmp_path_factory):
    """The scenario exported and built (library, example, shared library), and the Python
    closed loop of its twin: the MPC on the MX form of the OCP, the form the C is generated from."""
    scenario = _scenario(request.param)
    directory = tmp_path_factory.mktemp(f"export_{request.param}") / SCENARIO
    exported = export_c(scenario, directory)
    messages = build_export(directory, "all") + build_export(directory, "shared")
    model = build_vehicle(scenario.vehicle)
    settings, fallback = mpc_settings(scenario, model)
    python = RecordingMPC(model, settings, fallback, symbolic="MX")
    result = run_closed_loop(model, python, scenario.case)
    return {
        "scenario": scenario,
        "exported": exported,
        "messages": messages,
        "model": model,
        "settings": settings,
        "fallback": fallback,
        "python": python,
        "result": result,
    }


def _c_controller(export):
    return ExportedMPCController(
        export["exported"].directory,
        export["model"],
        export["settings"].sample_time,
        export["settings"].horizon,
        export["fallback"],
    )


def test_export_folder_and_warning_free_build(export):
    files = set(export["exported"].files)
    assert {"speedmpc.h", "speedmpc.c", "Makefile", "main.c", "README.md", "speedmpc_generated.c"} <= files
    assert "warning" not in export["messages"].lower()
    directory = export["exported"].directory
    for built in ("libspeedmpc.a", "speedmpc_example", "speedmpc_replay", "libspeedmpc.so"):
        assert (directory / built).exists()
    includes = {
        line.split()[1]
        for line in (directory / "speedmpc_generated.c").read_text().splitlines()
        if line.startswith("#include")
    }
    assert includes <= {"<math.h>", "<stdio.h>", "<stdarg.h>", "<string.h>", "<stdlib.h>"}, includes


def test_example_links_against_libc_and_libm_only(export):
    dynamic = subprocess.run(
        ["readelf", "-d", str(export["exported"].directory / "speedmpc_example")],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    needed = {line.split("[")[1].split("]")[0] for line in dynamic.splitlines() if "(NEEDED)" in line}
    assert needed <= {"libm.so.6", "libc.so.6"}, needed


def test_c_commands_equal_python_commands(export):
    c = _c_controller(export)
    c.reset()
    log = export["python"].log
    worst, compared = 0.0, 0
    for observation, command in log:
        out = c.step(observation)
        assert out.iterations == command.iterations
        assert out.fallback == command.fallback
        if command.fallback != "pi":
            worst = max(worst, abs(out.throttle - command.throttle), abs(out.brake - command.brake))
            compared += 1
    assert compared >= 0.9 * len(log)
    assert worst <= 1e-6


def test_c_commands_equal_the_default_python_controller(export):
    """The default in-process controller (expanded SX) differs from the twin only in rounding;
    converged SQP solves keep that below 1e-6 (capped RTI iterations do not: not compared)."""
    if export["settings"].solver != "sqp":
        pytest.skip("capped RTI iterates amplify rounding differences between the SX and MX forms")
    scenario, model = export["scenario"], export["model"]
    python = RecordingMPC(model, export["settings"], export["fallback"])
    run_closed_loop(model, python, dataclasses.replace(scenario.case, duration=30.0))
    c = _c_controller(export)
    c.reset()
    worst = 0.0
    for observation, command in python.log:
        out = c.step(observation)
        assert out.fallback == command.fallback
        worst = max(worst, abs(out.throttle - command.throttle), abs(out.brake - command.brake))
    assert worst <= 1e-6


def test_replay_tool_gives_the_python_commands(export):
    """speedmpc_replay (steps timed in a C loop) on the logged inputs of the Python closed loop."""
    log = export["python"].log
    replay = replay_in_c(export["exported"].directory, [o for o, _ in log], export["settings"].horizon)
    python = np.array([[c.throttle, c.brake] for _, c in log])
    sources = np.array([c.fallback for _, c in log])
    # the replay has no PI: where Python applied its PI fallback, the replay returns no command
    assert list(replay["source"]) == [("none" if f == "pi" else f) for f in sources]
    own = sources != "pi"
    assert np.max(np.abs(np.column_stack([replay["throttle"], replay["brake"]])[own] - python[own])) <= 1e-12
    assert np.all(replay["step_time"] > 0)


def test_iterations_never_exceed_the_cap(export):
    cap = export["exported"].iteration_cap
    assert cap == (3 if export["settings"].solver == "rti" else export["settings"].max_iter)
    c = _c_controller(export)
    c.reset()
    iterations = [c.step(observation).iterations for observation, _ in export["python"].log]
    assert max(iterations) <= cap
    assert sum(iterations) > 0


def test_c_plant_equals_python_plant(export):
    """Replaying the commands, the C plant passes through the Python closed loop's states."""
    scenario, model = export["scenario"], export["model"]
    case = scenario.case
    series = export["result"].series
    x0, gear0 = initial_state(model, case)
    plant = ExportedPlant(export["exported"].directory, x0, gear0, case.payload)
    ts = export["settings"].sample_time
    substeps = round(ts / PLANT_DT)
    worst = 0.0
    for k, t in enumerate(series["t"]):
        state = plant.state
        worst = max(worst, abs(state[0] - series["s"][k]), abs(state[1] - series["v"][k]))
        assert plant.gear == series["gear"][k]
        for j in range(substeps):
            plant.advance(series["throttle"][k], series["brake"][k], t + j * PLANT_DT)
    assert worst <= 1e-9
    assert len(set(series["gear"])) >= 2  # the replay includes gear shifts


def _observation(export, speed: float, grade: float = 0.0, reference: float = 25.0) -> Observation:
    n = export["settings"].horizon
    preview = Preview(np.full(n + 1, reference), np.full(n + 1, grade), np.zeros(n + 1), np.full(n + 1, np.inf))
    return Observation(0.0, np.array([0.0, speed, 0.3]), 6, (0.3, 0.0), preview, 0.0)


@pytest.mark.parametrize("field", ["speed", "grade", "reference"])
def test_nan_input_is_a_failure_status_not_a_command(export, field):
    c = _c_controller(export)
    c.reset()
    values = {"speed": 25.0, "grade": 0.0, "reference": 25.0}
    values[field] = math.nan
    out = c.solve(_observation(export, **values))
    assert STATUS_NAMES[out.status] == "invalid_input"
    assert (out.throttle, out.brake, out.iterations) == (0.0, 0.0, 0)
    assert out.source == 2  # no command: the caller's fallback applies
    # with a plan at hand, the previous plan's next input is returned instead
    assert c.solve(_observation(export, 25.0)).source == 0  # a new plan
    out = c.solve(_observation(export, **values))
    python = nmpc.MPCController(export["model"], export["settings"], export["fallback"])
    python.step(_observation(export, 25.0))
    failed = python.step(_observation(export, **values))
    assert STATUS_NAMES[out.status] == failed.status == "invalid_input"
    assert out.source == 1 and failed.fallback == "shifted_plan"
    assert (out.throttle, out.brake) == pytest.approx((failed.throttle, failed.brake), abs=1e-6)


def test_infeasible_request_returns_a_failure_within_the_cap(export):
    """A negative measured speed contradicts the bound v >= 0: no solution exists."""
    c = _c_controller(export)
    c.reset()
    out = c.solve(_observation(export, speed=-5.0))
    assert STATUS_NAMES[out.status] in ("Maximum_Iterations_Exceeded", "Unusable_Iterate", "Non_Finite_Iterate")
    assert out.source == 2 and (out.throttle, out.brake) == (0.0, 0.0)
    assert out.iterations <= export["exported"].iteration_cap
    python = nmpc.MPCController(export["model"], export["settings"], export["fallback"])
    assert python.step(_observation(export, speed=-5.0)).fallback == "pi"


def test_example_closed_loop_follows_the_python_closed_loop(export):
    """main.c drives the exported plant with the exported MPC; where the Python run needed no PI
    fallback, both runs are the same closed loop. The example interpolates its reference from
    reference.csv, which differs from Python's in the last bits; RTI iterates are not converged, so
    after a rejected one (the shifted plan applied) such differences can grow: in RTI mode the runs
    are compared up to the first rejected iterate."""
    directory = export["exported"].directory
    done = subprocess.run(["./speedmpc_example"], cwd=directory, capture_output=True, text=True, check=True)
    assert "step time [us]: median" in done.stdout
    with open(directory / "trajectory.csv") as handle:
        rows = list(csv.DictReader(handle))
    series = export["result"].series
    assert len(rows) == len(series["t"])
    rti = export["settings"].solver == "rti"
    ends = [k for k, (_, c) in enumerate(export["python"].log) if c.fallback == "pi" or (rti and c.status != "ok")]
    end = ends[0] if ends else len(rows)
    assert end > 40
    speeds = np.array([float(r["v_mps"]) for r in rows[:end]])
    throttles = np.array([float(r["throttle"]) for r in rows[:end]])
    assert np.max(np.abs(speeds - series["v"][:end])) <= 1e-6
    assert np.max(np.abs(throttles - series["throttle"][:end])) <= 1e-6


def test_export_refuses_ipopt_and_open_loop_scenarios(tmp_path):
    with pytest.raises(ScenarioFileError, match="controllers.mpc.solver"):
        export_c(_scenario("ipopt"), tmp_path / "x")
    with pytest.raises(ScenarioFileError, match="closed-loop"):
        export_c(load_scenario("thesis_car_full_throttle"), tmp_path / "y")
    assert not (tmp_path / "x").exists()


def test_cli_export_writes_the_folder_and_reports_errors_in_one_line(tmp_path, capsys):
    from speedmpc.mpc.cli import main

    out = tmp_path / "c"
    assert main(["export-c", SCENARIO, "--out", str(out)]) == 0
    assert "at most 100 SQP iterations per step" in capsys.readouterr().out
    assert (out / "speedmpc.h").exists() and (out / "reference.csv").read_text().startswith("t_s,v_ref_mps")
    assert main(["export-c", "thesis_car_full_throttle", "--out", str(tmp_path / "d")]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "closed-loop scenario" in error


def test_launch_from_rest_python_moves_and_c_follows(export):
    """At rest the prediction has no throttle gradient at zero throttle (the standstill clamp): both
    controllers seed the solve with the launch guess, drive off, and agree."""
    from speedmpc.models.simulate import Profile
    from speedmpc.scenarios.case import ComfortLimits

    model, settings, fallback = export["model"], export["settings"], export["fallback"]
    case = DrivingCase(10.0, Profile((0.0, 1.0, 6.0), (0.0, 0.0, 10.0)), comfort=ComfortLimits.car())
    python = RecordingMPC(model, settings, fallback, symbolic="MX")
    result = run_closed_loop(model, python, case)
    assert result.series["v"][-1] > 5.0  # it starts, instead of resting at a stationary point
    c = _c_controller(export)
    c.reset()
    for observation, command in python.log:
        out = c.step(observation)
        assert (out.throttle, out.brake, out.fallback) == pytest.approx(
            (command.throttle, command.brake, command.fallback), abs=1e-12
        )
