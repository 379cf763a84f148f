"""The ``speedmpc`` command line.

Bad input ends with one line ``speedmpc: error: ...`` and exit status 2, never a
traceback; results are written atomically.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from benchmarks.cli import add_bench_command
from models.errors import SpeedmpcError
from mpc.sumo_command import add_sumo_command
from mpc.sweep_cli import add_sweep_command


def _progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


class ProgressBar:
    """A one-line progress bar on stderr (redrawn in place on a terminal, every 10 % otherwise)."""

    def __init__(self, prefix: str):
        self.prefix = prefix
        self.last = -1
        self.tty = sys.stderr.isatty()

    def __call__(self, label: str, done: int, total: int) -> None:
        percent = int(100 * done / max(total, 1))
        if percent == self.last or (not self.tty and percent % 10 and done != total):
            return
        self.last = percent
        bar = "#" * (percent // 5) + "." * (20 - percent // 5)
        end = "\n" if done == total or not self.tty else ""
        print(f"\r{self.prefix} {label:4s} [{bar}] {percent:3d}%", end=end, file=sys.stderr, flush=True)
        if done == total:
            self.last = -1


def _list(args) -> int:
    from models.vehicle_file import bundled_vehicle_names, load_vehicle
    from scenarios.scenario import bundled_scenario_names, load_scenario

    print("Scenarios:")
    for name in bundled_scenario_names():
        print(f"  {name:28s} {load_scenario(name).description}")
    print("Vehicles:")
    for name in bundled_vehicle_names():
        print(f"  {name:28s} {load_vehicle(name).description}")
    return 0


def _controllers(text: str | None) -> list[str] | None:
    if text is None:
        return None
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise SpeedmpcError("--controllers: give a comma-separated list such as mpc,pi,lpf")
    return names


def _run(args) -> int:
    from mpc.report import write_run
    from mpc.study import run_scenario
    from scenarios.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    out = args.out or f"results/runs/{scenario.name}"
    start = time.perf_counter()
    results = run_scenario(scenario, _controllers(args.controllers), progress=ProgressBar(scenario.name))
    paths = write_run(out, scenario, results)
    print((Path(out) / "summary.md").read_text(encoding="utf-8"))
    print(f"wrote {len(paths)} files to {out} in {time.perf_counter() - start:.1f} s")
    return 0


def _compare(args) -> int:
    from mpc.report import write_compare, write_run
    from mpc.study import run_scenario
    from scenarios.scenario import bundled_scenario_names, load_scenario

    names = (
        args.scenarios.split(",")
        if args.scenarios
        else [n for n in bundled_scenario_names() if load_scenario(n).kind == "closed_loop"]
    )
    scenarios = [load_scenario(n) for n in names]
    start = time.perf_counter()
    runs = []
    for index, scenario in enumerate(scenarios, start=1):
        results = run_scenario(
            scenario,
            _controllers(args.controllers),
            progress=ProgressBar(f"[{index}/{len(scenarios)}] {scenario.name}"),
        )
        write_run(Path(args.out) / scenario.name, scenario, results)
        runs.append((scenario, results))
    paths = write_compare(args.out, runs)
    print((Path(args.out) / "compare.md").read_text(encoding="utf-8"))
    print(
        f"wrote {len(paths)} comparison files and {len(runs)} scenario folders to {args.out} "
        f"in {time.perf_counter() - start:.1f} s"
    )
    return 0


def _validate(args) -> int:
    from mpc.validation_report import markdown_table, run_validation, write_report

    start = time.perf_counter()
    results = run_validation(progress=_progress)
    paths = write_report(results, args.out)
    print(markdown_table([r for r in results if r.file in ("car", "truck")]))
    print(f"wrote {len(paths)} files to {args.out} in {time.perf_counter() - start:.1f} s")
    return 0


def _calibrate(args) -> int:
    from models.calibration import calibrate
    from models.vehicle_file import load_vehicle

    params = load_vehicle(args.vehicle)
    names = [n.strip() for n in args.params.split(",") if n.strip()]
    figures = [f.strip() for f in args.fit.split(",") if f.strip()]
    _progress(f"calibrating {names} of {args.vehicle} to {figures} (one validation run per evaluation)")
    result = calibrate(params, args.vehicle_class, names, figures)
    for name, value in result.values.items():
        print(f"{name} = {value:.4g}")
    for before, after in zip(result.before, result.after):
        print(
            f"{after.reference.figure} (real {after.reference.real_world:g}): "
            f"{before.model:.3f} -> {after.model:.3f} ({before.error_pct:+.1f} % -> {after.error_pct:+.1f} %)"
        )
    print(f'{result.evaluations} evaluations; write the values into the vehicle file with basis = "calibrated"')
    return 0


def _export_c(args) -> int:
    from mpc.c_binding import build_export, run_example
    from mpc.export_c import export_c
    from scenarios.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    out = Path(args.out or f"build/c/{scenario.name}")
    exported = export_c(scenario, out)
    s = exported.settings
    print(
        f"wrote {len(exported.files)} files to {out}: MPC of {scenario.name} ({s.solver}, N = {s.horizon}, "
        f"Ts = {s.sample_time:g} s, at most {exported.iteration_cap} SQP iterations per step)"
    )
    if not args.build:
        print(f"build and run the closed-loop example with: make -C {out} run")
        return 0
    _progress(f"building {out} with make (the generated solver takes about half a minute)")
    build_export(out)
    print(run_example(out))
    print(f"trajectory written to {out / 'trajectory.csv'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command."""
    parser = argparse.ArgumentParser(
        prog="speedmpc",
        description="Closed-loop vehicle speed-control studies on a CasADi longitudinal model.",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    listing = commands.add_parser(
        "list",
        help="bundled scenarios and vehicles with their descriptions",
        description="List the bundled scenarios and vehicles.",
    )
    listing.set_defaults(handler=_list)
    run = commands.add_parser(
        "run",
        help="run one scenario's controllers and write CSV, metrics, summary and figures",
        description="Run a scenario (bundled name or path to a TOML file): its closed-loop controllers, or its "
        "open-loop thesis runs, and write the outputs atomically.",
    )
    run.add_argument("scenario", help="bundled scenario name (see 'speedmpc list') or path to a scenario file")
    run.add_argument("--controllers", metavar="LIST", help="comma-separated subset, e.g. mpc,pi (default: all)")
    run.add_argument("--out", metavar="DIR", help="output folder (default: results/runs/<scenario>)")
    run.set_defaults(handler=_run)
    compare = commands.add_parser(
        "compare",
        help="MPC vs PI vs LPF over the bundled closed-loop scenarios (the headline study)",
        description="Run every bundled closed-loop scenario (car and truck) with MPC, PI and LPF and write one "
        "folder per scenario plus a cross-scenario table and figure.",
    )
    compare.add_argument("--out", default="results/compare", metavar="DIR", help="output folder (default: %(default)s)")
    compare.add_argument(
        "--scenarios", metavar="LIST", help="comma-separated scenario names (default: all closed-loop)"
    )
    compare.add_argument("--controllers", metavar="LIST", help="comma-separated subset (default: all)")
    compare.set_defaults(handler=_compare)
    validate = commands.add_parser(
        "validate",
        help="open-loop validation of the bundled car and truck against real-world figures",
        description="Run the open-loop validation runs of SPEC §5 (full throttle from standstill, "
        "ranged runs at 80 %% throttle), print the table and write CSV, Markdown and PNG files.",
    )
    validate.add_argument(
        "--out", default="results/validation", metavar="DIR", help="output folder (default: %(default)s)"
    )
    validate.set_defaults(handler=_validate)
    calibrate = commands.add_parser(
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
    calibrate.set_defaults(handler=_calibrate)
    export = commands.add_parser(
        "export-c",
        help="generate self-contained C code of a scenario's MPC and plant",
        description="Generate C sources (CasADi code generation; libc and libm only at run time) of the "
        "scenario's MPC step, its plant and an example closed loop, with a Makefile and a README.",
    )
    export.add_argument("scenario", help="bundled scenario name or path to a scenario file with an sqp or rti MPC")
    export.add_argument("--out", metavar="DIR", help="output folder (default: build/c/<scenario>)")
    export.add_argument("--build", action="store_true", help="also build it with make and run the example")
    export.set_defaults(handler=_export_c)
    add_sumo_command(commands)
    add_bench_command(commands)
    add_sweep_command(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``speedmpc`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except SpeedmpcError as exc:
        print(f"speedmpc: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("speedmpc: interrupted; files already written are complete", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
