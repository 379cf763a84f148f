"""Export a scenario's MPC and plant as self-contained C sources (CasADi code generation).

The export is a folder with a static library, an example program and their sources:

* the MPC step, the same sources the Python controller compiles
  (:func:`speedmpc.mpc.controllers.nmpc.step_library.write_step_sources`): ``speedmpc.c/.h``
  (the step), ``speedmpc_qp.c/.h`` (its QP solver), ``speedmpc_stage.c/.h`` (the generated
  stage map) and ``speedmpc_problem.c/.h`` (sizes, parameter layout, settings, statuses);
* ``speedmpc_generated.c/.h``: CasADi-generated functions of the plant: one step of the
  closed-loop plant (fixed-step RK4 with the scenario's grade and wind), the vehicle model's
  ``speedmpc_vehicle_ode`` and ``speedmpc_vehicle_outputs``, the full-load torque curve, and the
  road grade, headwind and speed limit profiles;
* ``speedmpc_config.c/.h``: the plant's sizes, vehicle gear data and the scenario's initial state;
* ``speedmpc_plant.c/.h`` (gearbox and plant step), ``main.c`` (closed-loop example),
  ``replay.c``, ``Makefile`` and ``README.md``: fixed sources shipped with the package
  (``mpc/codegen/c``).
"""

from __future__ import annotations

import math
import string
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import casadi as ca

from speedmpc.models.dynamics import VehicleModel, build_vehicle
from speedmpc.models.gears import UPSHIFT_RESERVE
from speedmpc.models.simulate import Plant, Profile
from speedmpc.mpc.atomic import OutputFolder
from speedmpc.mpc.controllers.nmpc.controller import MPCSettings, build_problem, step_settings
from speedmpc.mpc.controllers.nmpc.problem import SpeedTrackingProblem
from speedmpc.mpc.controllers.nmpc.step_library import c_array, c_defines, write_step_sources
from speedmpc.mpc.controllers.registry import mpc_settings
from speedmpc.mpc.simulation.closed_loop import PLANT_DT, initial_state
from speedmpc.scenarios.case import DrivingCase
from speedmpc.scenarios.errors import ScenarioFileError
from speedmpc.scenarios.scenario import Scenario

SOURCE_FILES = (
    "speedmpc_plant.h",
    "speedmpc_plant.c",
    "main.c",
    "replay.c",
    "Makefile",
)
"""Fixed sources of the plant and the programs copied into every export (the step's come with it)."""
BUILD_PRODUCTS = (
    *(f"{name}.o" for name in ("speedmpc", "speedmpc_qp", "speedmpc_problem", "speedmpc_stage", "speedmpc_plant",
                               "speedmpc_config", "speedmpc_generated")),
    "main.o",
    "replay.o",
    "libspeedmpc.a",
    "libspeedmpc.so",
    "speedmpc_example",
    "speedmpc_replay",
    "trajectory.csv",
)
"""Files ``make`` and the example create in an export folder (its Makefile's ``clean`` list)."""
GENERATED_PROLOGUE = (
    "/* CasADi's generated functions share one signature, so some leave parameters unused. */\n"
    '#pragma GCC diagnostic ignored "-Wunused-parameter"\n'
)


@dataclass(frozen=True)
class ExportedController:
    """What :func:`export_c` wrote.

    Attributes
    ----------
    directory : Path
        The export folder.
    files : tuple of str
        File names in it.
    settings : MPCSettings
        The controller settings that were exported.
    """

    directory: Path
    files: tuple[str, ...]
    settings: MPCSettings


def export_c(scenario: Scenario, directory: str | Path) -> ExportedController:
    """Generate the C sources of a scenario's MPC and plant into ``directory``.

    Parameters
    ----------
    scenario : Scenario
        A closed-loop scenario with a ``[controllers.mpc]`` table whose solver is ``sqp`` or
        ``rti`` (IPOPT is not code-generable).
    directory : str or Path
        Output folder: new, empty or an earlier export (anything else is refused). The files
        are generated aside and then moved in one by one; files of the earlier export (its
        build products too) that this one does not write are removed.

    Returns
    -------
    ExportedController
    """
    if scenario.kind != "closed_loop":
        raise ScenarioFileError(scenario.path, "kind", scenario.kind, "a closed-loop scenario with an MPC")
    model = build_vehicle(scenario.vehicle)
    settings, _ = mpc_settings(scenario, model)
    if settings.solver not in ("sqp", "rti"):
        raise ScenarioFileError(
            scenario.path,
            "controllers.mpc.solver",
            settings.solver,
            "sqp or rti for export-c (IPOPT is not code-generable)",
        )
    return export_controller(model, settings, scenario.case, directory, scenario.name)


def export_controller(
    model: VehicleModel, settings: MPCSettings, case: DrivingCase, directory: str | Path, label: str
) -> ExportedController:
    """Generate the C sources of an MPC and its plant on a driving case into ``directory``.

    Parameters
    ----------
    model : VehicleModel
    settings : MPCSettings
        Solver ``sqp`` or ``rti``.
    case : DrivingCase
        Road, wind, payload, initial state and reference of the plant and the example.
    directory : str or Path
        Output folder: new, empty or an earlier export (anything else is refused). The files
        are generated aside and then moved in one by one; files of the earlier export (its
        build products too) that this one does not write are removed.
    label : str
        Name of the export in its README and headers.

    Returns
    -------
    ExportedController
    """
    if settings.solver not in ("sqp", "rti"):
        raise ValueError(f"export_controller: solver = {settings.solver!r}: must be 'sqp' or 'rti'")
    problem = build_problem(model, settings)
    plant = Plant(model, PLANT_DT, "rk", case.grade, case.wind)
    directory = Path(directory)
    with OutputFolder(directory, "export-c", option="export folder") as folder, folder.staging() as staging:
        write_step_sources(problem, step_settings(model, settings), staging)
        functions = _functions(model, plant, case)
        _generate(functions, staging)
        config_h, config_c = _config(label, model, settings, case, functions)
        (staging / "speedmpc_config.h").write_text(config_h)
        (staging / "speedmpc_config.c").write_text(config_c)
        sources = resources.files("speedmpc.mpc.codegen") / "c"
        for name in SOURCE_FILES:
            (staging / name).write_text(sources.joinpath(name).read_text())
        readme = string.Template(sources.joinpath("README.md.in").read_text())
        (staging / "README.md").write_text(readme.substitute(_readme_fields(label, model, problem, settings, case)))
        _write_reference(case, staging / "reference.csv")
        files = tuple(sorted(p.name for p in staging.iterdir()))
        folder.claim(BUILD_PRODUCTS)
        for name in files:
            folder.adopt(staging / name, name)
    return ExportedController(directory, files, settings)


def _renamed(name: str, function: ca.Function) -> ca.Function:
    inputs = function.mx_in()
    return ca.Function(name, inputs, function.call(inputs), function.name_in(), function.name_out())


def _scalar_function(name: str, profile: Profile | None, argument: str, default: float) -> ca.Function:
    x = ca.SX.sym(argument)
    value = profile.symbolic(x) if profile is not None else default + 0.0 * x
    return ca.Function(name, [x], [value], [argument], ["value"])


def _functions(model: VehicleModel, plant: Plant, case: DrivingCase) -> dict[str, ca.Function]:
    x, p = ca.MX.sym("x", 3), ca.MX.sym("p", 6)
    engine_speed = ca.SX.sym("engine_speed")
    cutoff = model.params.engine.cutoff_speed
    full_load = ca.if_else(engine_speed < cutoff, model.torque_curve.symbolic(engine_speed), 0.0)
    return {
        "plant_step": ca.Function(
            "speedmpc_plant_step", [x, p], [plant.integrator(x0=x, p=p)["xf"]], ["x", "p"], ["xf"]
        ),
        "vehicle_ode": _renamed("speedmpc_vehicle_ode", model.ode),
        "vehicle_outputs": _renamed("speedmpc_vehicle_outputs", model.outputs),
        "full_load_torque": ca.Function(
            "speedmpc_full_load_torque", [engine_speed], [full_load], ["engine_speed"], ["torque"]
        ),
        "road_grade": _scalar_function("speedmpc_road_grade", case.grade, "s", 0.0),
        "headwind": _scalar_function("speedmpc_headwind", case.wind, "t", 0.0),
        "speed_limit": _scalar_function("speedmpc_speed_limit", case.speed_limit, "s", math.inf),
    }


def _generate(functions: dict[str, ca.Function], directory: Path) -> None:
    generator = ca.CodeGenerator("speedmpc_generated.c", {"with_header": True})
    for function in functions.values():
        generator.add(function)
    generator.generate(str(directory) + "/")
    source = directory / "speedmpc_generated.c"
    source.write_text(GENERATED_PROLOGUE + source.read_text())


def _work_sizes(functions: list[ca.Function]) -> tuple[int, int, int, int]:
    return (
        max(f.sz_arg() for f in functions),
        max(f.sz_res() for f in functions),
        max(f.sz_iw() for f in functions),
        max(f.sz_w() for f in functions),
    )


def _config(
    label: str, model: VehicleModel, settings: MPCSettings, case: DrivingCase, functions: dict
) -> tuple[str, str]:
    params = model.params
    x0, gear0 = initial_state(model, case)
    sizes = {
        "PLANT_": _work_sizes([functions["plant_step"]]),
        "FULL_LOAD_": _work_sizes([functions["full_load_torque"]]),
        "PROFILE_": _work_sizes([functions[k] for k in ("road_grade", "headwind", "speed_limit")]),
    }
    shifting = params.shifting
    defines = {
        "START_GEAR": params.launch.start_gear,
        "TYRE_RADIUS": params.tyres.radius,
        "UPSHIFT_SPEED_0": shifting.upshift_speed[0],
        "UPSHIFT_SPEED_1": shifting.upshift_speed[1],
        "DOWNSHIFT_SPEED_0": shifting.downshift_speed[0],
        "DOWNSHIFT_SPEED_1": shifting.downshift_speed[1],
        "SHIFT_DURATION": shifting.shift_duration,
        "SHIFT_TORQUE_FACTOR": shifting.shift_torque_factor,
        "MIN_TIME_IN_GEAR": shifting.min_time_in_gear,
        "UPSHIFT_RESERVE": UPSHIFT_RESERVE,
        "PLANT_DT": PLANT_DT,
        "PLANT_SUBSTEPS": round(settings.sample_time / PLANT_DT),
        "DURATION": case.duration,
        "PAYLOAD": case.payload,
        "INITIAL_POSITION": x0[0],
        "INITIAL_SPEED": x0[1],
        "INITIAL_LOAD": x0[2],
        "INITIAL_GEAR": gear0,
    }
    for prefix, (arg, res, iw, w) in sizes.items():
        defines.update({f"{prefix}SZ_ARG": arg, f"{prefix}SZ_RES": res, f"{prefix}SZ_IW": iw, f"{prefix}SZ_W": w})
    lines = [
        f"/* speedmpc export {label!r}: the plant's sizes, vehicle and scenario data (generated). */",
        "#ifndef SPEEDMPC_CONFIG_H",
        "#define SPEEDMPC_CONFIG_H",
        "",
        '#include "speedmpc_problem.h"',
        "",
    ]
    lines += c_defines(defines)
    lines += [
        "",
        "/* overall ratios (gear ratio times that gear's final drive), first gear first */",
        "extern const double speedmpc_overall_ratios[SPEEDMPC_N_GEARS];",
        "",
        "#endif",
        "",
    ]
    source = '/* speedmpc export: data (generated). */\n#include "speedmpc_config.h"\n\n'
    source += c_array("double", "speedmpc_overall_ratios", params.driveline.overall_ratios)
    return "\n".join(lines), source


def _readme_fields(
    label: str, model: VehicleModel, problem: SpeedTrackingProblem, settings: MPCSettings, case: DrivingCase
) -> dict[str, str]:
    return {
        "scenario": label,
        "vehicle": model.params.name,
        "solver": settings.solver,
        "horizon": str(settings.horizon),
        "sample_time": f"{settings.sample_time:g}",
        "iteration_cap": str(settings.rti_iterations if settings.solver == "rti" else settings.max_iter),
        "qp_max_iter": str(settings.qp_max_iter),
        "line_search": str(settings.line_search_iterations),
        "deadline": f"{settings.deadline_ms:g} ms" if settings.deadline_ms > 0 else "none",
        "soft_rows": str(problem.n_c),
        "duration": f"{case.duration:g}",
        "reference_column": "s_m" if case.ref_by_position else "t_s",
    }


def _write_reference(case: DrivingCase, path: Path) -> None:
    column = "s_m" if case.ref_by_position else "t_s"
    rows = [f"{column},v_ref_mps"]
    rows += [f"{float(x)!r},{float(y)!r}" for x, y in zip(case.speed_ref.x, case.speed_ref.y)]
    path.write_text("\n".join(rows) + "\n")
