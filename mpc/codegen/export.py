"""Export a scenario's MPC and plant as self-contained C sources (CasADi code generation).

The export is a folder with a static library, an example program and their sources:

* ``speedmpc_generated.c/.h``: CasADi-generated functions. ``speedmpc_sqp_iteration`` is one
  Gauss-Newton SQP iteration (``sqpmethod`` with ``qrqp``) of the scenario's MPC, built from
  the MX form of :class:`speedmpc.mpc.controllers.nmpc.controller.SpeedTrackingOCP`; ``speedmpc_kkt`` its KKT residuals;
  ``speedmpc_interval`` one shooting interval; ``speedmpc_plant_step`` one step of the
  closed-loop plant (fixed-step RK4 with the scenario's grade and wind); the vehicle model's
  ``speedmpc_vehicle_ode`` and ``speedmpc_vehicle_outputs``; the full-load torque curve; and
  the road grade, headwind and speed limit profiles.
* ``speedmpc_config.c/.h``: sizes, tolerances, bounds, vehicle gear data and the scenario's
  initial state, written from the same settings the Python controller uses.
* ``speedmpc.c/.h`` (controller step API), ``speedmpc_plant.c/.h`` (gearbox and plant step),
  ``main.c`` (closed-loop example), ``Makefile`` and ``README.md``: fixed sources shipped with
  the package (``mpc/codegen/c``).

The C step runs the same loop as :meth:`speedmpc.mpc.controllers.nmpc.controller.SpeedTrackingOCP.solve` and
:meth:`speedmpc.mpc.controllers.nmpc.controller.MPCController.step` (without the PI fallback, which is the caller's).
"""

from __future__ import annotations

import math
import string
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from speedmpc.models.dynamics import VehicleModel, build_vehicle
from speedmpc.models.gears import UPSHIFT_RESERVE
from speedmpc.models.simulate import Plant, Profile
from speedmpc.mpc.atomic import OutputFolder
from speedmpc.mpc.controllers.nmpc.controller import (
    LAUNCH_SPEED,
    LAUNCH_THROTTLE,
    REFERENCE_SHAPING,
    RTI_GAP_TOLERANCE,
    MPCSettings,
    SpeedTrackingOCP,
)
from speedmpc.mpc.controllers.registry import mpc_settings
from speedmpc.mpc.simulation.closed_loop import PLANT_DT, initial_state
from speedmpc.scenarios.case import DrivingCase
from speedmpc.scenarios.errors import ScenarioFileError
from speedmpc.scenarios.scenario import Scenario

SOURCE_FILES = (
    "speedmpc.h",
    "speedmpc.c",
    "speedmpc_plant.h",
    "speedmpc_plant.c",
    "main.c",
    "replay.c",
    "Makefile",
)
"""Fixed sources copied into every export."""
BUILD_PRODUCTS = (
    *(f"{name}.o" for name in ("speedmpc", "speedmpc_plant", "speedmpc_config", "speedmpc_generated")),
    "main.o",
    "replay.o",
    "libspeedmpc.a",
    "libspeedmpc.so",
    "speedmpc_example",
    "speedmpc_replay",
    "trajectory.csv",
)
"""Files ``make`` and the example create in an export folder (its Makefile's ``clean`` list)."""
BOUND_TOLERANCE = 1e-6
"""How far outside its bounds an iterate may lie and still be applied (as the Python controller)."""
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
    iteration_cap : int
        Most SQP iterations per step.
    """

    directory: Path
    files: tuple[str, ...]
    settings: MPCSettings
    iteration_cap: int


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
    ocp = SpeedTrackingOCP(model, settings, symbolic="MX")
    plant = Plant(model, PLANT_DT, "rk", case.grade, case.wind)
    directory = Path(directory)
    with OutputFolder(directory, "export-c", option="export folder") as folder, folder.staging() as staging:
        functions = _functions(model, ocp, plant, case)
        _generate(functions, staging)
        config_h, config_c = _config(label, model, ocp, case, functions)
        (staging / "speedmpc_config.h").write_text(config_h)
        (staging / "speedmpc_config.c").write_text(config_c)
        sources = resources.files("speedmpc.mpc.codegen") / "c"
        for name in SOURCE_FILES:
            (staging / name).write_text(sources.joinpath(name).read_text())
        readme = string.Template(sources.joinpath("README.md.in").read_text())
        (staging / "README.md").write_text(readme.substitute(_readme_fields(label, model, ocp, case)))
        _write_reference(case, staging / "reference.csv")
        files = tuple(sorted(p.name for p in staging.iterdir()))
        folder.claim(BUILD_PRODUCTS)
        for name in files:
            folder.adopt(staging / name, name)
    return ExportedController(directory, files, settings, ocp.iteration_cap)


def _renamed(name: str, function: ca.Function) -> ca.Function:
    inputs = function.mx_in()
    return ca.Function(name, inputs, function.call(inputs), function.name_in(), function.name_out())


def _scalar_function(name: str, profile: Profile | None, argument: str, default: float) -> ca.Function:
    x = ca.SX.sym(argument)
    value = profile.symbolic(x) if profile is not None else default + 0.0 * x
    return ca.Function(name, [x], [value], [argument], ["value"])


def _functions(model: VehicleModel, ocp: SpeedTrackingOCP, plant: Plant, case: DrivingCase) -> dict[str, ca.Function]:
    x, p = ca.MX.sym("x", 3), ca.MX.sym("p", 6)
    engine_speed = ca.SX.sym("engine_speed")
    cutoff = model.params.engine.cutoff_speed
    full_load = ca.if_else(engine_speed < cutoff, model.torque_curve.symbolic(engine_speed), 0.0)
    return {
        "sqp_iteration": _renamed("speedmpc_sqp_iteration", ocp.solver),
        "kkt": _renamed("speedmpc_kkt", ocp.kkt),
        "interval": _renamed("speedmpc_interval", ocp.interval),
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


def _c_number(value: float) -> str:
    if math.isinf(value):
        return "INFINITY" if value > 0 else "(-INFINITY)"
    return repr(float(value))


def _c_array(name: str, values) -> str:
    body = ", ".join(_c_number(v) for v in values)
    return f"const double {name}[{len(values)}] = {{{body}}};\n"


def _work_sizes(functions: list[ca.Function]) -> tuple[int, int, int, int]:
    return (
        max(f.sz_arg() for f in functions),
        max(f.sz_res() for f in functions),
        max(f.sz_iw() for f in functions),
        max(f.sz_w() for f in functions),
    )


def _config(
    label: str, model: VehicleModel, ocp: SpeedTrackingOCP, case: DrivingCase, functions: dict
) -> tuple[str, str]:
    s, params = ocp.settings, model.params
    c = s.comfort
    x0, gear0 = initial_state(model, case)
    sizes = {
        "": _work_sizes([functions[k] for k in ("sqp_iteration", "kkt", "interval")]),
        "PLANT_": _work_sizes([functions["plant_step"]]),
        "FULL_LOAD_": _work_sizes([functions["full_load_torque"]]),
        "PROFILE_": _work_sizes([functions[k] for k in ("road_grade", "headwind", "speed_limit")]),
    }
    shifting = params.shifting
    defines = {
        "HORIZON": s.horizon,
        "SAMPLE_TIME": s.sample_time,
        "N_W": ocp.n_w,
        "N_G": len(ocp.bounds["lbg"]),
        "N_P": ocp.n_p,
        "ITERATION_CAP": ocp.iteration_cap,
        "RTI": int(s.solver == "rti"),
        "TOL_PRIMAL": s.tolerance,
        "TOL_DUAL": s.dual_tolerance,
        "BOUND_TOLERANCE": BOUND_TOLERANCE,
        "RTI_GAP_TOLERANCE": RTI_GAP_TOLERANCE,
        "GRADE_PREVIEW": int(s.grade_preview),
        "SPEED_LIMIT": int(s.speed_limit),
        "SHAPE_REFERENCE": int(s.shape_reference),
        "SHAPING_ACCEL": REFERENCE_SHAPING * c.accel,
        "SHAPING_DECEL": REFERENCE_SHAPING * c.decel,
        "LAUNCH_SPEED": LAUNCH_SPEED,
        "LAUNCH_THROTTLE": LAUNCH_THROTTLE,
        "N_GEARS": params.n_gears,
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
        "PLANT_SUBSTEPS": round(s.sample_time / PLANT_DT),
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
        f"/* speedmpc export {label!r}: sizes, settings and vehicle data (generated). */",
        "#ifndef SPEEDMPC_CONFIG_H",
        "#define SPEEDMPC_CONFIG_H",
        "",
        "#include <math.h>",
        "",
    ]
    for key, value in defines.items():
        text = str(value) if isinstance(value, (int, np.integer)) else _c_number(value)
        lines.append(f"#define SPEEDMPC_{key} {text}")
    lines += [
        "",
        "/* bounds of the decision variables and of the constraints (initial state and shooting gaps) */",
        "extern const double speedmpc_lbw[SPEEDMPC_N_W], speedmpc_ubw[SPEEDMPC_N_W];",
        "extern const double speedmpc_lbg[SPEEDMPC_N_G], speedmpc_ubg[SPEEDMPC_N_G];",
        "/* overall ratios (gear ratio times that gear's final drive), first gear first */",
        "extern const double speedmpc_overall_ratios[SPEEDMPC_N_GEARS];",
        "",
        "#endif",
        "",
    ]
    source = '/* speedmpc export: data (generated). */\n#include "speedmpc_config.h"\n\n'
    source += _c_array("speedmpc_lbw", ocp.bounds["lbx"])
    source += _c_array("speedmpc_ubw", ocp.bounds["ubx"])
    source += _c_array("speedmpc_lbg", ocp.bounds["lbg"])
    source += _c_array("speedmpc_ubg", ocp.bounds["ubg"])
    source += _c_array("speedmpc_overall_ratios", params.driveline.overall_ratios)
    return "\n".join(lines), source


def _readme_fields(label: str, model: VehicleModel, ocp: SpeedTrackingOCP, case: DrivingCase) -> dict[str, str]:
    s = ocp.settings
    return {
        "scenario": label,
        "vehicle": model.params.name,
        "solver": s.solver,
        "horizon": str(s.horizon),
        "sample_time": f"{s.sample_time:g}",
        "iteration_cap": str(ocp.iteration_cap),
        "qp_max_iter": str(s.qp_max_iter),
        "line_search": str(s.line_search_iterations),
        "duration": f"{case.duration:g}",
        "reference_column": "s_m" if case.ref_by_position else "t_s",
    }


def _write_reference(case: DrivingCase, path: Path) -> None:
    column = "s_m" if case.ref_by_position else "t_s"
    rows = [f"{column},v_ref_mps"]
    rows += [f"{float(x)!r},{float(y)!r}" for x, y in zip(case.speed_ref.x, case.speed_ref.y)]
    path.write_text("\n".join(rows) + "\n")
