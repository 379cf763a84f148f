"""The ``speedmpc sweep`` sub-command: run a study resumably and write its aggregate results.

SIGINT (Ctrl-C) and SIGTERM stop a sweep at once: the workers are ended, the runs finished so
far stay stored (every file complete), one line says so and the exit status is 130 or 143
(128 + the signal's number); the next invocation resumes.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
import time

from speedmpc.mpc.cli.commands import SWEEP_OUT
from speedmpc.mpc.cli.progress import ProgressBar
from speedmpc.mpc.controllers.registry import check_controller_tables
from speedmpc.mpc.reporting.sweep import write_aggregate
from speedmpc.mpc.sweeps.runner import check_workers, run_sweep
from speedmpc.mpc.sweeps.store import StoreError, store_lock
from speedmpc.scenarios.study import load_study

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
"""Signals that stop a sweep cleanly."""


class Interrupted(KeyboardInterrupt):
    """A stop signal arrived (raised in the main thread by the signal handler)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _stop(signum, frame):
    for number in STOP_SIGNALS:  # the clean-up that follows is not interrupted again
        signal.signal(number, signal.SIG_IGN)
    raise Interrupted(signum)


@contextlib.contextmanager
def _stop_signals():
    if threading.current_thread() is not threading.main_thread():  # only the main thread may set handlers
        yield
        return
    previous = {number: signal.signal(number, _stop) for number in STOP_SIGNALS}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


def _damage_note(summary) -> str:
    parts = [f"{n} damaged {what}" for what, n in sorted(summary.damaged.items())]
    if summary.manifest_damaged:
        parts.append("a damaged manifest (rebuilt from the records)")
    return f"; the store had {' and '.join(parts)}, re-run" if parts else ""


def sweep_command(args) -> int:
    """Run the study resumably and write its aggregate; return the exit status."""
    try:
        with _stop_signals():
            return _run(args)
    except Interrupted as stop:
        name = signal.Signals(stop.signum).name
        print(
            f"speedmpc: sweep stopped by {name}; the finished runs are stored (complete files only), "
            "the rest run on the next invocation",
            file=sys.stderr,
        )
        return 128 + stop.signum


def _run(args) -> int:
    workers = 2 if args.workers is None else args.workers
    if args.scheduler is None:
        check_workers(workers)
    study = load_study(args.study, check_scenario=check_controller_tables)
    out = args.out or f"{SWEEP_OUT}/{study.name}"
    start = time.perf_counter()
    with store_lock(out):
        store, summary = run_sweep(study, out, workers=workers, scheduler=args.scheduler, progress=ProgressBar("sweep"))
        counts: dict[str, int] = {}
        for entry in store.entries.values():
            counts[entry["status"]] = counts.get(entry["status"], 0) + 1
        try:
            paths = write_aggregate(out, study.name, study.description, store.records(), study.parameter_names, counts)
        except OSError as exc:
            raise StoreError(f"results store '{out}': cannot write the aggregate files ({exc})") from None
    print(
        f"{summary.total} runs: {summary.skipped} already finished (skipped), {summary.finished} finished now, "
        f"{summary.failed} failed (re-run on the next invocation){_damage_note(summary)}"
    )
    print(f"wrote {len(paths)} aggregate files to {out} in {time.perf_counter() - start:.1f} s")
    return 1 if summary.failed else 0
