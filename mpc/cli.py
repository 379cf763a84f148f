"""The ``speedmpc`` command line.

Bad input ends with one line ``speedmpc: error: ...`` and exit status 2, never a
traceback; results are written atomically.
"""

from __future__ import annotations

import argparse
import sys
import time

from models.errors import SpeedmpcError


def _progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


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


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command."""
    parser = argparse.ArgumentParser(
        prog="speedmpc",
        description="Closed-loop vehicle speed-control studies on a CasADi longitudinal model.",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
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
