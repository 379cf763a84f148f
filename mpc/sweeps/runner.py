"""Run a study's pending runs in local worker processes or on a Dask cluster, resumably.

Each run is executed by :func:`execute_run` in a worker, which returns its outcome
(metrics, time series as CSV text, status) instead of writing files, so workers need no
shared file system with the machine that holds the results store; the calling process
stores every outcome as it arrives (:class:`speedmpc.mpc.sweeps.store.ResultsStore`). Runs already
finished in the store are skipped, so running a sweep again resumes it.

Local runs use :class:`concurrent.futures.ProcessPoolExecutor` (standard library); a
``dask.distributed`` scheduler address uses that cluster (the optional ``dask`` extra).
"""

from __future__ import annotations

import multiprocessing
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

from speedmpc.models.checks import is_integer
from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.reporting.runs import series_csv
from speedmpc.mpc.simulation.metrics import failure_counts
from speedmpc.mpc.simulation.scenario_run import run_scenario
from speedmpc.mpc.sweeps.store import FINISHED, ResultsStore
from speedmpc.scenarios.study import RunSpec, Study

DASK_MISSING = "a Dask scheduler needs the optional dask extra: pip install -e '.[dask]'"


@dataclass(frozen=True)
class SweepSummary:
    """What one invocation of :func:`run_sweep` did."""

    total: int
    """Runs in the study."""
    skipped: int
    """Runs already finished in the store, not run again."""
    finished: int
    """Runs executed and finished now."""
    failed: int
    """Runs executed now that failed (run again by the next invocation)."""
    wall_time_s: float


def execute_run(spec: RunSpec) -> dict:
    """Run one study run and return its outcome (no files written).

    A run that raises is returned with status ``"failed"`` and the error as message, so one
    bad run does not stop a sweep; it is re-run when the sweep is resumed.
    """
    start = time.perf_counter()
    try:
        result = run_scenario(spec.scenario(), [spec.controller])[spec.controller]
    except Exception as exc:  # noqa: BLE001 - recorded as a failed run, never silently used
        detail = "".join(traceback.format_exception_only(type(exc), exc)).strip()
        return {"key": spec.key, "status": "failed", "message": detail, "wall_time_s": time.perf_counter() - start}
    statuses = result.series["solver_status"]
    return {
        "key": spec.key,
        "status": FINISHED if result.success else "failed",
        "message": result.message,
        "metrics": result.metrics,
        "failures": failure_counts(statuses, result.series["fallback"]),
        "series_csv": series_csv(result),
        "wall_time_s": time.perf_counter() - start,
    }


def _local_outcomes(specs: list[RunSpec], workers: int):
    if workers == 1:
        for spec in specs:
            yield execute_run(spec)
        return
    context = multiprocessing.get_context("spawn")  # no forked copies of CasADi or matplotlib state
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = [pool.submit(execute_run, spec) for spec in specs]
        try:
            for future in as_completed(futures):
                yield future.result()
        finally:
            for future in futures:
                future.cancel()


def dask_client(scheduler):
    """A ``distributed.Client`` for a scheduler address or cluster; clear errors if impossible."""
    try:
        from distributed import Client
    except ImportError:
        raise SpeedmpcError(f"--scheduler {scheduler}: {DASK_MISSING}") from None
    try:
        return Client(scheduler, timeout="20s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise SpeedmpcError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler there ({exc})") from None


def _dask_outcomes(specs: list[RunSpec], client):
    from distributed import as_completed as dask_completed

    try:
        futures = client.map(execute_run, specs, key=[f"speedmpc-run-{spec.key}" for spec in specs], pure=False)
        for future in dask_completed(futures):
            yield future.result()
    finally:
        client.close()


def run_sweep(
    study: Study,
    out: str,
    workers: int = 2,
    scheduler=None,
    progress: Callable[[str, int, int], None] | None = None,
) -> tuple[ResultsStore, SweepSummary]:
    """Run the study's runs that are not finished in the store at ``out``.

    Parameters
    ----------
    study : Study
    out : str
        Store folder (created if needed).
    workers : int
        Local worker processes (1: in this process). Ignored with ``scheduler``.
    scheduler : str or distributed.Client-compatible address, optional
        Address of a ``dask.distributed`` scheduler (``tcp://host:8786``) or a cluster object.
    progress : callable, optional
        ``progress(label, done, total)`` after every run.

    Returns
    -------
    ResultsStore, SweepSummary
    """
    if not is_integer(workers) or workers < 1:
        raise SpeedmpcError(f"--workers {workers!r}: must be an integer >= 1")
    start = time.perf_counter()
    store = ResultsStore(out, study.name, study.runs)
    pending = store.pending()
    skipped = len(study.runs) - len(pending)
    if scheduler is not None:
        outcomes = _dask_outcomes(pending, dask_client(scheduler))
    else:
        outcomes = _local_outcomes(pending, workers)
    finished = failed = 0
    if progress and pending:
        progress(study.name, skipped, len(study.runs))
    for outcome in outcomes:
        store.save(outcome)
        if outcome["status"] == FINISHED:
            finished += 1
        else:
            failed += 1
        if progress:
            progress(study.name, skipped + finished + failed, len(study.runs))
    return store, SweepSummary(len(study.runs), skipped, finished, failed, time.perf_counter() - start)
