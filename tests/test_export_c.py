"""The C export: it builds warning-free, and its controller and plant are the Python ones.

The exported controller is the step the Python controller runs (the same sources, compiled by
the export's Makefile): fed the Python closed loop's observations it gives the same commands.
The exported plant is checked against the Python closed loop's states at every sample.
"""

from __future__ import annotations

import csv
import ctypes
import math
import subprocess

import numpy as np
import pytest
from recording import RecordingMPC

from speedmpc.models import build_vehicle
from speedmpc.mpc.codegen.binding import ExportedPlant, build_export, replay_in_c
from speedmpc.mpc.codegen.export import export_c
from speedmpc.mpc.controllers.base import Observation
from speedmpc.mpc.controllers.nmpc import compiled_step as compiled_step_module
from speedmpc.mpc.controllers.nmpc import controller as nmpc
from speedmpc.mpc.controllers.nmpc.compiled_step import CompiledStep
from speedmpc.mpc.controllers.nmpc.interface import INPUT_FIELDS, OUTPUT_FIELDS, SOURCE_NAMES, STATUS_NAMES
from speedmpc.mpc.controllers.nmpc.problem import PARAMETER_BLOCKS
from speedmpc.mpc.controllers.registry import mpc_settings
from speedmpc.mpc.simulation.closed_loop import PLANT_DT, initial_state, run_closed_loop
from speedmpc.scenarios.case import DrivingCase, Preview
from speedmpc.scenarios.errors import ScenarioFileError
from speedmpc.scenarios.scenario import load_scenario, parse_scenario

SCENARIO = "car_steps_hill"


def _scenario(solver: str):
    scenario = load_scenario(SCENARIO)
    if solver == "sqp":
        return scenario
    raw = dict(scenario.raw)
    raw["controllers"] = {**raw["controllers"], "mpc": {**raw["controllers"]["mpc"], "solver": solver}}
    return parse_scenario(raw, scenario.path)


@pytest.fixture(scope="module", params=["sqp", "rti"])
def export(request, tmp_path_factory):
    """The scenario exported and built (library, example, shared library), and the Python closed loop."""
    scenario = _scenario(request.param)
    directory = tmp_path_factory.mktemp(f"export_{request.param}") / SCENARIO
    exported = export_c(scenario, directory)
    messages = build_export(directory, "all") + build_export(directory, "shared")
    model = build_vehicle(scenario.vehicle)
    settings, fallback = mpc_settings(scenario, model)
    python = RecordingMPC(model, settings, fallback)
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


def _c_step(export) -> CompiledStep:
    """The export's own library (built by its Makefile) behind the Python binding."""
    problem = export["python"].problem
    return CompiledStep(export["exported"].directory / "libspeedmpc.so", export["settings"].horizon,
                        problem.layout.size)


def test_export_folder_and_warning_free_build(export):
    files = set(export["exported"].files)
    assert {"speedmpc.h", "speedmpc.c", "speedmpc_qp.c", "speedmpc_problem.h", "speedmpc_stage.c", "Makefile",
            "main.c", "README.md", "speedmpc_generated.c"} <= files
    assert "warning" not in export["messages"].lower()
    directory = export["exported"].directory
    for built in ("libspeedmpc.a", "speedmpc_example", "speedmpc_replay", "libspeedmpc.so"):
        assert (directory / built).exists()
    for generated in ("speedmpc_generated.c", "speedmpc_stage.c"):
        includes = {
            line.split()[1] for line in (directory / generated).read_text().splitlines() if line.startswith("#include")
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


def test_the_export_library_gives_the_python_commands(export):
    """One implementation: the export's libspeedmpc.so, fed the closed loop's observations in order,
    returns the Python controller's commands, statuses and iteration counts exactly."""
    c = _c_step(export)
    for observation, command in export["python"].log:
        out = c.step(observation)
        if command.fallback == "pi":
            assert out.source == "none"
            continue
        assert (out.throttle, out.brake) == (command.throttle, command.brake)
        assert out.iterations == command.iterations
        assert (out.source == "shifted_plan") == (command.fallback == "shifted_plan")


def test_replay_tool_gives_the_python_commands(export):
    """speedmpc_replay (steps timed in a C loop) on the logged inputs of the Python closed loop."""
    log = export["python"].log
    replay = replay_in_c(export["exported"].directory, [o for o, _ in log], export["settings"].horizon)
    python = np.array([[c.throttle, c.brake] for _, c in log])
    fallbacks = np.array([c.fallback for _, c in log])
    # the replay has no PI: where Python applied its PI fallback, the replay returns no command
    expected = {"": "plan", "shifted_plan": "shifted_plan", "pi": "none"}
    assert list(replay["source"]) == [expected[f] for f in fallbacks]
    own = fallbacks != "pi"
    assert np.array_equal(np.column_stack([replay["throttle"], replay["brake"]])[own], python[own])
    assert np.all(replay["step_time"] > 0) and np.all(replay["feedback_time"] <= replay["step_time"])


def test_iterations_never_exceed_the_cap(export):
    settings = export["settings"]
    cap = settings.rti_iterations if settings.solver == "rti" else settings.max_iter
    iterations = [command.iterations for _, command in export["python"].log]
    assert 0 < max(iterations) <= cap


def test_no_command_drives_against_the_brakes(export):
    series = export["result"].series
    assert not np.any((series["throttle"] > 0) & (series["brake"] > 0))


def test_the_c_records_and_the_python_binding_are_laid_out_alike(export, tmp_path):
    """speedmpc_input and speedmpc_output, compiled from the export's headers, have the size and
    the field offsets of the binding's ctypes structures, and the enums the codes of the tables."""
    directory = export["exported"].directory
    program = tmp_path / "records.c"
    lines = ["#include <stddef.h>", "#include <stdio.h>", '#include "speedmpc.h"', "int main(void) {"]
    for record, fields in (("speedmpc_input", INPUT_FIELDS), ("speedmpc_output", OUTPUT_FIELDS)):
        lines.append(f'    printf("{record} size %zu\\n", sizeof({record}));')
        lines += [f'    printf("{record} {f.name} %zu\\n", offsetof({record}, {f.name}));' for f in fields]
    lines += ['    printf("status Deadline_Reached %d\\n", (int)SPEEDMPC_DEADLINE_REACHED);',
              '    printf("source none %d\\n", (int)SPEEDMPC_NO_COMMAND);', "    return 0;", "}"]
    program.write_text("\n".join(lines) + "\n")
    subprocess.run(["gcc", f"-I{directory}", str(program), "-o", str(tmp_path / "records")], check=True)
    printed = subprocess.run([str(tmp_path / "records")], capture_output=True, text=True, check=True).stdout
    table = {(a, b): int(c) for a, b, c in (line.split() for line in printed.splitlines())}
    for record, structure in (("speedmpc_input", compiled_step_module._Input),
                              ("speedmpc_output", compiled_step_module._Output)):
        assert table[(record, "size")] == ctypes.sizeof(structure)
        for name, _ in structure._fields_:
            assert table[(record, name)] == getattr(structure, name).offset, (record, name)
    assert table[("status", "Deadline_Reached")] == STATUS_NAMES.index("Deadline_Reached")
    assert table[("source", "none")] == SOURCE_NAMES.index("none")


def test_the_parameter_layout_of_c_and_python_is_one(export, tmp_path):
    """The C header's offsets, compiled, and the Python packing agree block by block, and the C
    step's own parameter vector puts each input where the Python layout says."""
    directory = export["exported"].directory
    layout = export["python"].problem.layout
    program = tmp_path / "offsets.c"
    lines = ['#include <stdio.h>', '#include "speedmpc_problem.h"', "int main(void) {"]
    for block in PARAMETER_BLOCKS:
        key = block.name.upper()
        lines.append(f'    printf("{block.name} %d %d\\n", SPEEDMPC_P_{key}, SPEEDMPC_P_{key}_SIZE);')
    lines += ['    printf("total %d\\n", SPEEDMPC_N_P);', "    return 0;", "}"]
    program.write_text("\n".join(lines) + "\n")
    subprocess.run(["gcc", f"-I{directory}", str(program), "-o", str(tmp_path / "offsets")], check=True)
    printed = subprocess.run([str(tmp_path / "offsets")], capture_output=True, text=True, check=True).stdout.split()
    table = {printed[i]: (int(printed[i + 1]), int(printed[i + 2])) for i in range(0, len(printed) - 2, 3)}
    assert table == {name: (layout.offsets[name], layout.sizes[name]) for name in layout.offsets}
    assert int(printed[-1]) == layout.size
    observation, _ = export["python"].log[0]
    n = layout.horizon
    p = _c_step(export).parameters(observation)
    blocks = layout.unpack(p)
    assert np.array_equal(blocks["x0"], observation.state[1:3])
    assert blocks["effort_prev"][0] == observation.previous[0] - observation.previous[1]
    assert np.all(blocks["schedule"] == max(observation.previous[0], 0.0))
    assert np.array_equal(blocks["grade"], observation.preview.grade[:n])
    assert np.array_equal(layout.pack(**blocks), p)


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
    c = _c_step(export)
    values = {"speed": 25.0, "grade": 0.0, "reference": 25.0}
    values[field] = math.nan
    out = c.step(_observation(export, **values))
    assert out.status == "invalid_input"
    assert (out.throttle, out.brake, out.iterations, out.source) == (0.0, 0.0, 0, "none")
    # with a plan at hand, the previous plan's next input is returned instead
    assert c.step(_observation(export, 25.0)).source == "plan"
    out = c.step(_observation(export, **values))
    assert out.status == "invalid_input" and out.source == "shifted_plan"
    python = nmpc.MPCController(export["model"], export["settings"], export["fallback"])
    python.step(_observation(export, 25.0))
    failed = python.step(_observation(export, **values))
    assert failed.status == "invalid_input" and failed.fallback == "shifted_plan"
    assert (out.throttle, out.brake) == (failed.throttle, failed.brake)


def test_a_gear_outside_the_gearbox_is_invalid_input(export):
    observation = _observation(export, 25.0)
    bad = Observation(0.0, observation.state, 99, (0.3, 0.0), observation.preview, 0.0)
    assert _c_step(export).step(bad).status == "invalid_input"
    assert "invalid_input" in STATUS_NAMES


def test_example_closed_loop_follows_the_python_closed_loop(export):
    """main.c drives the exported plant with the exported MPC; where the Python run needed no PI
    fallback, both runs are the same closed loop. The example interpolates its reference from
    reference.csv, which differs from Python's in the last bits; the runs are compared up to the
    first fallback, after which such differences can grow."""
    directory = export["exported"].directory
    done = subprocess.run(["./speedmpc_example"], cwd=directory, capture_output=True, text=True, check=True)
    assert "step time [us]: median" in done.stdout
    with open(directory / "trajectory.csv") as handle:
        rows = list(csv.DictReader(handle))
    series = export["result"].series
    assert len(rows) == len(series["t"])
    ends = [k for k, (_, c) in enumerate(export["python"].log) if c.fallback != ""]
    end = ends[0] if ends else len(rows)
    assert end > 40
    speeds = np.array([float(r["v_mps"]) for r in rows[:end]])
    throttles = np.array([float(r["throttle"]) for r in rows[:end]])
    # a real-time iteration, or an SQP step ended at its iteration cap, carries a last-bit
    # difference of the reference on to the next samples
    tolerance = 1e-4
    assert np.max(np.abs(speeds - series["v"][:end])) <= tolerance
    assert np.max(np.abs(throttles - series["throttle"][:end])) <= tolerance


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
    assert "at most 30 SQP iterations per step" in capsys.readouterr().out
    assert (out / "speedmpc.h").exists() and (out / "reference.csv").read_text().startswith("t_s,v_ref_mps")
    assert main(["export-c", "thesis_car_full_throttle", "--out", str(tmp_path / "d")]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "closed-loop scenario" in error


def test_launch_from_rest_python_moves_and_c_follows(export):
    """At rest the step seeds the solve with the launch effort and drives off; the export's library agrees."""
    from speedmpc.models.simulate import Profile
    from speedmpc.scenarios.case import ComfortLimits

    model, settings, fallback = export["model"], export["settings"], export["fallback"]
    case = DrivingCase(10.0, Profile((0.0, 1.0, 6.0), (0.0, 0.0, 10.0)), comfort=ComfortLimits.car())
    python = RecordingMPC(model, settings, fallback)
    result = run_closed_loop(model, python, case)
    assert result.series["v"][-1] > 5.0  # it starts, instead of resting at a stationary point
    c = _c_step(export)
    for observation, command in python.log:
        out = c.step(observation)
        assert (out.throttle, out.brake) == (command.throttle, command.brake)
