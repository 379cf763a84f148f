"""Run a study's pending runs in local worker processes or on a Dask cluster, resumably.

Each run is executed by :func:`execute_run` in a worker, which returns its outcome
(metrics, time series as CSV text, status) instead of writing files, so workers need no
shared file system with the machine that holds the results store; the calling process
stores every outcome as it arrives (:class:`speedmpc.mpc.sweeps.store.ResultsStore`). Runs already
finished in the store are skipped, so running a sweep again resumes it.

Local runs use :class:`concurrent.futures.ProcessPoolExecutor` (standard library); a
``dask.distributed`` scheduler address uses that cluster (the optional ``dask`` extra).
Local workers (:mod:`speedmpc.mpc.sweeps.worker`) ignore SIGINT (the terminal sends it to them
too: the calling process decides) and end within moments of the calling process, however it
ends and even while they start; when a sweep stops early (an interrupt, an error) its workers
are terminated at once, not waited for.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import time
import traceback
import types
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass, field

from speedmpc.models.checks import is_integer
from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.reporting.runs import series_csv
from speedmpc.mpc.simulation.metrics import failure_counts
from speedmpc.mpc.simulation.scenario_run import run_scenario
from speedmpc.mpc.sweeps import worker
from speedmpc.mpc.sweeps.store import FINISHED, ResultsStore
from speedmpc.scenarios.study import RunSpec, Study

DASK_MISSING = "a Dask scheduler needs the optional dask extra: pip install -e '.[dask]'"
MAX_WORKERS = 256
"""Most local worker processes a sweep starts."""
CONNECT_TIMEOUT_S = 20
"""How long to try to reach a Dask scheduler."""
STOP_TIMEOUT_S = 0.5
"""How long a terminated worker may take to end before it is killed."""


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
    damaged: dict = field(default_factory=dict)
    """Runs found damaged in the store and run again, by what was damaged (``"record"``, ``"series"``)."""
    manifest_damaged: bool = False
    """Whether the store's manifest was damaged (it was rebuilt from the records)."""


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


def check_workers(workers) -> int:
    """``workers`` if it is a number of local worker processes a sweep may start, else :class:`SpeedmpcError`."""
    if not is_integer(workers) or not 1 <= workers <= MAX_WORKERS:
        raise SpeedmpcError(f"--workers {workers!r}: must be an integer in [1, {MAX_WORKERS}]")
    return int(workers)


@contextmanager
def _starting_workers():
    """While workers are spawned: no stop signal lands half-way, and no worker imports the main script.

    SIGINT and SIGTERM are blocked (the workers inherit that; :func:`speedmpc.mpc.sweeps.worker.start`
    unblocks them) and arrive when the block ends. A spawned process first imports the calling
    process's ``__main__`` script, which for the ``speedmpc`` console script loads the whole
    command line (seconds, during which nothing could end the worker); the workers need none
    of it, so the script is hidden from them meanwhile.
    """
    blocked = hasattr(signal, "pthread_sigmask")
    if blocked:
        signal.pthread_sigmask(signal.SIG_BLOCK, worker.STOP_SIGNALS)
    script = sys.modules["__main__"]
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        sys.modules["__main__"] = script
        if blocked:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, worker.STOP_SIGNALS)


def _stop_workers(processes) -> None:
    """Terminate worker processes, kill those still alive after :data:`STOP_TIMEOUT_S`."""
    for process in processes:
        process.terminate()
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for process in processes:
        process.join(max(deadline - time.monotonic(), 0.0))
    for process in processes:
        if process.is_alive():
            process.kill()
            process.join()


def _local_outcomes(specs: list[RunSpec], workers: int):
    if workers == 1 or not specs:
        for spec in specs:
            yield execute_run(spec)
        return
    context = multiprocessing.get_context("spawn")  # no forked copies of CasADi or matplotlib state
    pool = ProcessPoolExecutor(
        max_workers=min(workers, len(specs)), mp_context=context, initializer=worker.start, initargs=(os.getpid(),)
    )
    try:
        with _starting_workers():
            futures = [pool.submit(worker.call, execute_run, spec) for spec in specs]
        for future in as_completed(futures):
            try:
                outcome = future.result()
            except BrokenProcessPool:
                time.sleep(0.2)  # a signal that killed the workers reaches this process too: let it be handled
                raise SpeedmpcError(
                    "a worker process ended abruptly (killed, or out of memory); the finished runs are stored "
                    "and the rest run on the next invocation"
                ) from None
            yield outcome
    except BaseException:
        _stop_workers(list((pool._processes or {}).values()))  # noqa: SLF001 - no public way to stop the workers
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


def dask_client(scheduler):
    """A ``distributed.Client`` for a scheduler address or cluster; clear errors if impossible."""
    try:
        from distributed import Client
    except ImportError:
        raise SpeedmpcError(f"--scheduler {scheduler}: {DASK_MISSING}") from None
    try:
        return Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
    except Exception as exc:  # noqa: BLE001 - whatever the client raises, the scheduler cannot be used
        detail = str(exc) or type(exc).__name__
        raise SpeedmpcError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler there ({detail})") from None


def _dask_outcomes(specs: list[RunSpec], client, scheduler):
    from distributed import as_completed as dask_completed

    try:
        futures = client.map(execute_run, specs, key=[f"speedmpc-run-{spec.key}" for spec in specs], pure=False)
        for future in dask_completed(futures):
            yield future.result()
    except Exception as exc:  # noqa: BLE001 - execute_run returns failures: anything raised is the cluster's
        detail = str(exc) or type(exc).__name__
        raise SpeedmpcError(
            f"--scheduler {scheduler}: the Dask cluster stopped running the sweep ({detail}); the finished runs "
            "are stored and the rest run on the next invocation"
        ) from None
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
        The store (closed: its lock released, its records readable) and what was done.

    Raises
    ------
    SpeedmpcError
        For bad ``workers``, an unusable scheduler, or a store that is locked by another
        process or cannot be written (:class:`speedmpc.mpc.sweeps.store.StoreError`).
    """
    if scheduler is None:
        check_workers(workers)
    start = time.perf_counter()
    with ResultsStore(out, study.name, study.runs) as store:
        pending = store.pending()
        skipped = len(study.runs) - len(pending)
        if scheduler is not None:
            outcomes = _dask_outcomes(pending, dask_client(scheduler), scheduler)
        else:
            outcomes = _local_outcomes(pending, workers)
        finished = failed = 0
        if progress and pending:
            progress(study.name, skipped, len(study.runs))
        try:
            for outcome in outcomes:
                store.save(outcome)
                if outcome["status"] == FINISHED:
                    finished += 1
                else:
                    failed += 1
                if progress:
                    progress(study.name, skipped + finished + failed, len(study.runs))
        finally:
            outcomes.close()  # an early stop ends the workers now, not when the generator is collected
    summary = SweepSummary(
        len(study.runs),
        skipped,
        finished,
        failed,
        time.perf_counter() - start,
        dict(store.damaged),
        store.manifest_damaged,
    )
    return store, summary
