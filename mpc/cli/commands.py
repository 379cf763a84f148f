"""The arguments and help texts of the built-in ``speedmpc`` commands, light to import.

Building the parser imports no command module (nor CasADi, SciPy or matplotlib): each
sub-command's handler is a :class:`Handler`, which imports its command module
(``speedmpc.mpc.cli.<module>``) when the command runs, so ``speedmpc --help`` answers at once.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from speedmpc.mpc.cli import signals


@dataclass(frozen=True)
class Handler:
    """Runs ``function(args)`` of the command module ``speedmpc.mpc.cli.<module>``, imported on first call."""

    module: str
    function: str

    def __call__(self, args) -> int:
        with signals.starting():  # the command module loads CasADi, SciPy and matplotlib: seconds
            module = importlib.import_module(f"speedmpc.mpc.cli.{self.module}")
        return getattr(module, self.function)(args)


def _list(subparsers) -> None:
    listing = subparsers.add_parser(
        "list",
        help="bundled scenarios, vehicles and routes with their descriptions",
        description="List the bundled scenarios, vehicles and routes.",
    )
    listing.set_defaults(handler=Handler("listing", "list_command"))


def _run(subparsers) -> None:
    run = subparsers.add_parser(
        "run",
        help="run one scenario's controllers and write CSV, metrics, summary and figures",
        description="Run a scenario (bundled name or path to a TOML file): its closed-loop controllers, or its "
        "open-loop thesis runs, and write the outputs atomically. The output folder must be new, empty or an "
        "earlier output of 'speedmpc run'. Exit status 1 if a run failed (one line each), 2 for bad input.",
    )
    run.add_argument("scenario", help="bundled scenario name (see 'speedmpc list') or path to a scenario file")
    run.add_argument("--controllers", metavar="LIST", help="comma-separated subset, e.g. mpc,pi (default: all)")
    run.add_argument("--duration", metavar="SECONDS", help="simulated time (default: the scenario's duration)")
    run.add_argument("--out", metavar="DIR", help="output folder (default: results/runs/<scenario>)")
    run.set_defaults(handler=Handler("run", "run_command"))
    compare = subparsers.add_parser(
        "compare",
        help="MPC vs PI vs LPF over the bundled closed-loop scenarios (the headline study)",
        description="Run every bundled closed-loop scenario (car and truck) with MPC, PI and LPF and write one "
        "folder per scenario plus a cross-scenario table and figure. The output folder must be new, empty or an "
        "earlier output of 'speedmpc compare'. Exit status 1 if a run failed (one line each), 2 for bad input.",
    )
    compare.add_argument("--out", default="results/compare", metavar="DIR", help="output folder (default: %(default)s)")
    compare.add_argument(
        "--scenarios", metavar="LIST", help="comma-separated scenario names (default: all closed-loop)"
    )
    compare.add_argument("--controllers", metavar="LIST", help="comma-separated subset (default: all)")
    compare.add_argument(
        "--duration", metavar="SECONDS", help="simulated time of every scenario (default: each scenario's duration)"
    )
    compare.set_defaults(handler=Handler("run", "compare_command"))


def _validate(subparsers) -> None:
    validate = subparsers.add_parser(
        "validate",
        help="open-loop validation of the bundled car and truck against real-world figures",
        description="Run the open-loop validation runs (full throttle from standstill, "
        "ranged runs at 80 % throttle), print the table and write CSV, Markdown and PNG files. The output "
        "folder must be new, empty or an earlier output of 'speedmpc validate'.",
    )
    validate.add_argument(
        "--out", default="results/validation", metavar="DIR", help="output folder (default: %(default)s)"
    )
    validate.set_defaults(handler=Handler("validate", "validate_command"))


def _inspect(subparsers) -> None:
    inspect = subparsers.add_parser(
        "inspect",
        help="a vehicle's 0-100 and 80-120 km/h times, top speed, engine curves and traction per gear",
        description="Inspect a vehicle (bundled name or path to a vehicle file): full-throttle acceleration "
        "times, top speed, the smoothed torque and power curves with the file's points, and the full-load "
        "traction of every gear against the road load; writes inspect.md, engine_curve.csv, traction.csv and "
        "inspect.png. The output folder must be new, empty or an earlier output of 'speedmpc inspect'.",
    )
    inspect.add_argument("vehicle", help="bundled vehicle name (see 'speedmpc list') or path to a vehicle file")
    inspect.add_argument("--out", metavar="DIR", help="output folder (default: results/inspect/<vehicle file name>)")
    inspect.set_defaults(handler=Handler("inspect", "inspect_command"))


def _calibrate(subparsers) -> None:
    calibrate = subparsers.add_parser(
        "calibrate",
        help="fit vehicle parameters to validation rows inside their documented ranges",
        description="Fit parameters that carry a documented range in the vehicle file to chosen "
        "validation rows (bounded Powell search) and print the values; other rows stay checks.",
    )
    calibrate.add_argument("vehicle", help="bundled vehicle name or path to a vehicle file")
    calibrate.add_argument(
        "--class", dest="vehicle_class", choices=("car", "truck"), required=True, help="which validation rows apply"
    )
    calibrate.add_argument(
        "--params",
        required=True,
        metavar="LIST",
        help="comma-separated dotted parameter names, e.g. shifting.shift_duration",
    )
    calibrate.add_argument(
        "--fit", required=True, metavar="LIST", help="comma-separated figures to fit, e.g. '0-200 km/h'"
    )
    calibrate.set_defaults(handler=Handler("calibrate", "calibrate_command"))


def _export_c(subparsers) -> None:
    export = subparsers.add_parser(
        "export-c",
        help="generate self-contained C code of a scenario's MPC and plant",
        description="Generate C sources (CasADi code generation; libc and libm only at run time) of the "
        "scenario's MPC step, its plant and an example closed loop, with a Makefile and a README. The output "
        "folder must be new, empty or an earlier export (its files are replaced, nothing else is touched).",
    )
    export.add_argument("scenario", help="bundled scenario name or path to a scenario file with an sqp or rti MPC")
    export.add_argument("--out", metavar="DIR", help="output folder (default: build/c/<scenario>)")
    export.add_argument("--build", action="store_true", help="also build it with make and run the example")
    export.set_defaults(handler=Handler("export_c", "export_c_command"))


def _sumo(subparsers) -> None:
    sumo = subparsers.add_parser(
        "sumo",
        help="co-simulate a scenario in SUMO: the speedmpc vehicle among SUMO traffic, beside SUMO's own CC",
        description="Co-simulate a closed-loop scenario in SUMO (needs the extra: pip install -e '.[sumo]'). The "
        "ego vehicle moves each SUMO step as the speedmpc plant and the scenario's controller say; background "
        "traffic follows SUMO's own models; a SUMO-native CC vehicle gets the same desired speed. Outputs as "
        "'speedmpc run', plus sumo_trace.csv and agreement.json.",
    )
    sumo.add_argument("scenario", help="bundled scenario name (see 'speedmpc list') or path to a scenario file")
    sumo.add_argument("--net", metavar="FILE", help="SUMO network with edges 'ego' and 'reference' (default: bundled)")
    sumo.add_argument("--sumocfg", metavar="FILE", help="SUMO configuration (its network and traffic) instead of --net")
    sumo.add_argument("--controller", metavar="NAME", help="mpc, pi or eco (default: the scenario's mpc, else its pi)")
    sumo.add_argument("--duration", metavar="SECONDS", help="simulated time (default: the scenario's)")
    sumo.add_argument("--gui", action="store_true", help="run sumo-gui instead of headless SUMO (needs a display)")
    sumo.add_argument("--out", metavar="DIR", help="output folder (default: results/sumo/<scenario>)")
    sumo.set_defaults(handler=Handler("sumo", "sumo_command"))


def _optimum(subparsers) -> None:
    optimum = subparsers.add_parser(
        "optimum",
        help="the fuel-optimal speed profile over a route (dynamic programming), the bound for eco-driving",
        description="Solve the fuel-optimal speed profile over a route (bundled name or path to a route file) "
        "for a vehicle, inside a speed band around the set speed, no slower than a trip time, by dynamic "
        "programming on the vehicle model, and write optimum.json, profile.csv and optimum.png. The output folder "
        "must be new, empty or an earlier output of 'speedmpc optimum'. Exit status 2 for bad input.",
    )
    optimum.add_argument("route", help="bundled route name (see 'speedmpc list') or path to a route file")
    optimum.add_argument("--vehicle", default="truck", help="bundled vehicle name or path (default: %(default)s)")
    optimum.add_argument("--set-speed-kmh", default="80", metavar="KMH", help="set speed (default: %(default)s)")
    optimum.add_argument(
        "--band", default="-8,5", metavar="LOW,HIGH", help="speed band in %% of the set speed (default: %(default)s)"
    )
    optimum.add_argument(
        "--trip-time", metavar="SECONDS", help="longest trip time (default: the route's length at the set speed)"
    )
    optimum.add_argument("--payload-kg", default="0", metavar="KG", help="payload (default: %(default)s)")
    optimum.add_argument(
        "--gears",
        choices=("schedule", "free"),
        default="schedule",
        help="gears the shift schedule holds, or any gear between idle and cut-off (default: %(default)s)",
    )
    optimum.add_argument(
        "--fuel-model",
        choices=("willans", "bsfc_map"),
        help="fuel model instead of the vehicle file's: its Willans line or its BSFC map",
    )
    optimum.add_argument("--distance-step", default="25", metavar="M", help="stage length (default: %(default)s)")
    optimum.add_argument("--speed-step", default="0.05", metavar="MPS", help="speed grid step (default: %(default)s)")
    optimum.add_argument(
        "--check-grid", action="store_true", help="also solve on halved grids and report the change of fuel"
    )
    optimum.add_argument("--out", metavar="DIR", help="output folder (default: results/optimum/<route>)")
    optimum.set_defaults(handler=Handler("optimum", "optimum_command"))


def _eco(subparsers) -> None:
    eco = subparsers.add_parser(
        "eco",
        help="eco-driving study: PI, tracking MPC, eco MPC and the fuel optimum over the bundled routes",
        description="Drive the bundled routes (truck: hilly, rolling and flat highway; car: hilly road) at "
        "80 km/h with the PI, the tracking MPC and the eco MPC (its trip-time weight tuned to the PI's trip "
        "time), solve the fuel optimum for the same trip times, sweep the time weight, and write eco.json, a "
        "figure per route and pareto.png. The output folder must be new, empty or an earlier output of "
        "'speedmpc eco'. Exit status 2 for bad input.",
    )
    eco.add_argument("--routes", metavar="LIST", help="comma-separated subset of the study's routes (default: all)")
    eco.add_argument("--no-pareto", action="store_true", help="skip the sweep of the time weight")
    eco.add_argument(
        "--fuel-model",
        choices=("willans", "bsfc_map"),
        default="willans",
        help="the vehicles' fuel model: their Willans line or their BSFC map (default: %(default)s)",
    )
    eco.add_argument(
        "--out", metavar="DIR", help="output folder (default: results/eco, results/eco_bsfc_map with the map)"
    )
    eco.set_defaults(handler=Handler("eco", "eco_command"))


def _acc(subparsers) -> None:
    acc = subparsers.add_parser(
        "acc",
        help="ACC maneuvers: the MPC following the lead and the constant-time-gap ACC, against ISO 15622",
        description="Run every bundled ACC maneuver (see 'speedmpc list') with its controllers, and an 8-car "
        "platoon for its string stability (in speedmpc and, with the sumo extra, in SUMO), and write acc.json, "
        "acc.md, a figure per maneuver (gap, speeds, acceleration against the ISO 15622 envelope) and "
        "platoon.png. The output folder must be new, empty or an earlier output of 'speedmpc acc'. Exit status 1 "
        "if a run failed, 2 for bad input.",
    )
    acc.add_argument("--maneuvers", metavar="LIST", help="comma-separated subset (default: all bundled)")
    acc.add_argument("--no-platoon", action="store_true", help="skip the platoon's string stability")
    acc.add_argument("--out", default="results/acc", metavar="DIR", help="output folder (default: %(default)s)")
    acc.set_defaults(handler=Handler("acc", "acc_command"))


SWEEP_OUT = "results/sweeps"
"""Parent of the default results folder of ``speedmpc sweep``."""


def _sweep(subparsers) -> None:
    sweep = subparsers.add_parser(
        "sweep",
        help="run a study (grid / Monte-Carlo over a base scenario) resumably, locally or on Dask",
        description="Run every run of a study file (its format: the study-file reference in the documentation) "
        "that is not yet "
        "finished in the output folder, store each atomically under a hash of its parameters, and write "
        "aggregate.csv, aggregate.md and summary.png. Running the same command again resumes the sweep "
        "(damaged runs are run again); one sweep at a time writes to a folder. "
        "Exit status 1 if a run failed (it runs again next time), 2 for bad input, a locked or unwritable "
        "folder, 130/143 when stopped by SIGINT/SIGTERM.",
    )
    sweep.add_argument("study", help="bundled study name or path to a study file")
    sweep.add_argument("--out", metavar="DIR", help=f"results folder (default: {SWEEP_OUT}/<study>)")
    engine = sweep.add_mutually_exclusive_group()
    engine.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: 2)")
    engine.add_argument(
        "--scheduler", metavar="ADDRESS", help="address of a dask.distributed scheduler, e.g. tcp://host:8786"
    )
    sweep.set_defaults(handler=Handler("sweep", "sweep_command"))


COMMANDS = (_list, _run, _validate, _inspect, _calibrate, _export_c, _sumo, _sweep, _optimum, _eco, _acc)
"""Adders of the built-in sub-commands, in the order of ``speedmpc --help``."""


def add_commands(subparsers) -> None:
    """Add every built-in sub-command to the ``speedmpc`` parser's ``subparsers``."""
    for add in COMMANDS:
        add(subparsers)
