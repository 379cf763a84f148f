"""``speedmpc validate``: the open-loop validation against real-world figures."""

from __future__ import annotations

import time

from speedmpc.mpc.atomic import OutputFolder
from speedmpc.mpc.cli.progress import report
from speedmpc.mpc.reporting.validation import markdown_table, run_validation, write_report


def validate_command(args) -> int:
    """Run the open-loop validation and write its report; return the exit status."""
    start = time.perf_counter()
    with OutputFolder(args.out, "validate"):
        results = run_validation(progress=report)
        paths = write_report(results, args.out)
    print(markdown_table([r for r in results if r.file in ("car", "truck")]))
    print(f"wrote {len(paths)} files to {args.out} in {time.perf_counter() - start:.1f} s")
    return 0
