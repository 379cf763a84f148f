"""``speedmpc validate``: the open-loop validation against real-world figures."""

from __future__ import annotations

import time

from speedmpc.mpc.atomic import OutputFolder
from speedmpc.mpc.cli.progress import report
from speedmpc.mpc.reporting.validation import markdown_table, run_validation, write_report


def _validate(args) -> int:
    start = time.perf_counter()
    with OutputFolder(args.out, "validate"):
        results = run_validation(progress=report)
        paths = write_report(results, args.out)
    print(markdown_table([r for r in results if r.file in ("car", "truck")]))
    print(f"wrote {len(paths)} files to {args.out} in {time.perf_counter() - start:.1f} s")
    return 0


def add_command(subparsers) -> None:
    """Add ``validate`` to the ``speedmpc`` sub-commands."""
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
    validate.set_defaults(handler=_validate)
