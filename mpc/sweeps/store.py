"""The results store of a sweep: one folder, one atomic record per run, a manifest, resumable, locked.

Layout of the store folder::

    manifest.json        every run of the study by key: parameters, controller, status
    runs/<key>.csv       the run's time series (written first)
    runs/<key>.json      the run's record: key, parameters, metrics, status, the size and
                         SHA-256 of the series, the files the run read (written last)
    .sweep.lock          held (``flock``) by the one process writing to the store

Both run files are written atomically (:mod:`speedmpc.mpc.atomic`), the series before the record,
so a record exists only for a run whose files are complete. Opening the store validates every
record: a run counts as done when its record parses, carries its own key, a known status
``finished``, its parameters and metrics, and its series has the size and SHA-256 the record
gives; a record or series that is damaged (torn, emptied, replaced, edited) is counted and its
run is run again, like a failed, interrupted or missing one. The manifest is rebuilt from the
records when the store is opened (a damaged one is counted) and rewritten atomically after every
run, so it survives being killed at any point.

One process at a time writes to a store: opening it takes an exclusive lock on ``.sweep.lock``
(released by the operating system when the process ends, however it ends), and another
process is refused with :class:`StoreLockedError` naming the folder and the holder's process
id. Under the lock, opening removes the temporary files a killed writer left (only those of
the store's own atomic writes: ``.<name>.<random>.tmp`` of the manifest, the aggregate files
and the run files). Every file-system failure raises :class:`StoreError` naming the file.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import stat
from pathlib import Path

from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.atomic import write_text
from speedmpc.mpc.reporting.formats import json_safe
from speedmpc.mpc.reporting.sweep import AGGREGATE_FILES
from speedmpc.scenarios.study import RunSpec

try:
    import fcntl
except ImportError:  # Windows: byte-range locks of msvcrt instead
    fcntl = None
    import msvcrt

MANIFEST = "manifest.json"
LOCK = ".sweep.lock"
FINISHED = "finished"
FAILED = "failed"
STATUSES = (FINISHED, FAILED)
"""Statuses a run's record may carry."""
MAX_RECORD_BYTES = 64 * 2**20
"""Largest record read back (a larger file is damaged, not read)."""
_TOP_TEMPORARY = re.compile(r"\.(" + "|".join(map(re.escape, (MANIFEST, *AGGREGATE_FILES))) + r")\.[^/]+\.tmp")
_RUN_TEMPORARY = re.compile(r"\.[^/]+\.(csv|json)\.[^/]+\.tmp")
_HELD: dict[str, list] = {}
"""Locks this process holds: lock path to ``[file descriptor, holders]`` (one flock per process)."""


class StoreError(SpeedmpcError):
    """The store's folder or one of its files cannot be created, read or written."""


class StoreLockedError(StoreError):
    """Another process is writing to the store."""


def _failure(path: Path, action: str, exc: OSError) -> StoreError:
    return StoreError(f"results store: cannot {action} '{path}' ({exc.strerror or exc})")


def _lock_holder(path: Path) -> str:
    try:
        text = path.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError):
        text = ""
    return f"process {text}" if text.isdigit() else "another process"


def acquire_lock(folder: str | Path) -> str:
    """Lock the store at ``folder`` for this process (creating the folder); return the lock's name.

    The lock is an ``flock`` on ``.sweep.lock``, released by :func:`release_lock` or when the
    process ends; taking it again in the same process only counts one more holder.

    Raises
    ------
    StoreLockedError
        If another process holds it.
    StoreError
        If the folder or the lock file cannot be created.
    """
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _failure(folder, "create the folder", exc) from None
    path = folder / LOCK
    name = str(path.resolve())
    if name in _HELD:
        _HELD[name][1] += 1
        return name
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise _failure(path, "create the lock file", exc) from None
    try:
        if fcntl is not None:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        else:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
    except OSError:
        os.close(fd)
        raise StoreLockedError(
            f"results store '{folder}' is in use by {_lock_holder(path)} (another sweep writing to it); "
            "wait for it to end or choose another --out"
        ) from None
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode("ascii"))
    except OSError as exc:
        os.close(fd)
        raise _failure(path, "write the lock file", exc) from None
    _HELD[name] = [fd, 1]
    return name


def release_lock(name: str) -> None:
    """Release one hold of this process on the lock ``name`` returned by :func:`acquire_lock`."""
    held = _HELD.get(name)
    if held is None:
        return
    held[1] -= 1
    if held[1] == 0:
        del _HELD[name]
        os.close(held[0])  # closing the descriptor releases the flock


@contextlib.contextmanager
def store_lock(folder: str | Path):
    """Hold the store's lock (:func:`acquire_lock`) inside a ``with`` block."""
    name = acquire_lock(folder)
    try:
        yield name
    finally:
        release_lock(name)


def text_digest(text: str) -> tuple[int, str]:
    """Size in bytes and SHA-256 (hex) of ``text`` encoded as UTF-8."""
    data = text.encode("utf-8")
    return len(data), hashlib.sha256(data).hexdigest()


def _is_metric(value) -> bool:
    return value is None or (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value))


def record_problem(record, key: str) -> str | None:
    """What is wrong with a parsed record of run ``key`` (``None``: it is sound)."""
    if not isinstance(record, dict):
        return "not a JSON object"
    if record.get("key") != key:
        return f"key {record.get('key')!r} is not its own"
    if record.get("status") not in STATUSES:
        return f"status {record.get('status')!r} is not one of {list(STATUSES)}"
    for name in ("parameters", "metrics", "failures", "scenario"):
        if not isinstance(record.get(name), dict):
            return f"'{name}' is missing or not a table"
    for name in ("base_scenario", "controller"):
        if not isinstance(record.get(name), str):
            return f"'{name}' is missing or not a string"
    if not all(_is_metric(v) for v in record["metrics"].values()):
        return "a metric is not a number"
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in record["failures"].values()):
        return "a failure count is not an integer"
    if not isinstance(record.get("series_bytes"), int) or not isinstance(record.get("series_sha256"), str):
        return "the size and SHA-256 of its series are missing"
    return None


class ResultsStore:
    """The results of one study under ``folder`` (see module docstring), locked while open.

    Parameters
    ----------
    folder : str or Path
    study_name : str
    runs : sequence of RunSpec
        Every run of the study; the manifest lists them all.

    Attributes
    ----------
    damaged : dict
        Runs found damaged when the store was opened, by what was damaged (``"record"``,
        ``"series"``); they are pending.
    manifest_damaged : bool
        Whether the manifest found when the store was opened was damaged (it is rebuilt).
    removed_temporary : int
        Temporary files of a killed writer removed when the store was opened.

    Raises
    ------
    StoreLockedError
        If another process has the store open.
    StoreError
        If a folder or file of the store cannot be created, read or written.
    """

    def __init__(self, folder: str | Path, study_name: str, runs):
        self.folder = Path(folder)
        self.runs_dir = self.folder / "runs"
        self.study_name = study_name
        self.specs: dict[str, RunSpec] = {run.key: run for run in runs}
        self._lock = acquire_lock(self.folder)
        try:
            self._open()
        except BaseException:
            self.close()
            raise

    def _open(self) -> None:
        try:
            self.runs_dir.mkdir(exist_ok=True)
        except OSError as exc:
            raise _failure(self.runs_dir, "create the folder", exc) from None
        self.removed_temporary = self._remove_temporary()
        self.manifest_damaged = self._manifest_damaged()
        self.damaged: dict[str, int] = {}
        self.entries = {}
        for key, spec in self.specs.items():
            record, problem = self._load(key)
            self.entries[key] = self._entry(spec, record, problem)
            if problem is not None:
                part = "series" if problem.startswith("series") else "record"
                self.damaged[part] = self.damaged.get(part, 0) + 1
        self.write_manifest()

    def close(self) -> None:
        """Release the store's lock (the store stays readable); closing again does nothing."""
        lock, self._lock = self._lock, None
        if lock is not None:
            release_lock(lock)

    def __enter__(self) -> ResultsStore:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def _remove_temporary(self) -> int:
        removed = 0
        for folder, pattern in ((self.folder, _TOP_TEMPORARY), (self.runs_dir, _RUN_TEMPORARY)):
            for path in folder.glob(".*.tmp"):
                if pattern.fullmatch(path.name) and path.is_file() and not path.is_symlink():
                    try:
                        path.unlink()
                    except OSError as exc:
                        raise _failure(path, "remove the temporary file", exc) from None
                    removed += 1
        return removed

    def _manifest_damaged(self) -> bool:
        path = self.folder / MANIFEST
        if not path.exists():
            return False
        try:
            manifest = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return True
        return not isinstance(manifest, dict) or not isinstance(manifest.get("runs"), dict)

    def record_path(self, key: str) -> Path:
        """Path of a run's record."""
        return self.runs_dir / f"{key}.json"

    def series_path(self, key: str) -> Path:
        """Path of a run's time series."""
        return self.runs_dir / f"{key}.csv"

    def _load(self, key: str) -> tuple[dict | None, str | None]:
        """A run's record and what is damaged (``None, None``: never stored)."""
        path = self.record_path(key)
        try:
            info = os.stat(path)
        except FileNotFoundError:
            return None, None
        except OSError as exc:
            return None, f"record cannot be read ({exc.strerror})"
        if not stat.S_ISREG(info.st_mode) or info.st_size > MAX_RECORD_BYTES:
            return None, "record is not a regular file of a record's size"
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            return None, f"record cannot be read ({exc})"
        problem = record_problem(record, key)
        if problem is not None:
            return None, f"record: {problem}"
        if record["status"] == FINISHED:
            problem = self._series_problem(key, record)
            if problem is not None:
                return None, problem
        return record, None

    def _series_problem(self, key: str, record: dict) -> str | None:
        path = self.series_path(key)
        try:
            info = os.stat(path)
        except OSError:
            return "series is missing"
        if not stat.S_ISREG(info.st_mode) or info.st_size != record["series_bytes"]:
            return f"series is not the {record['series_bytes']} bytes its record gives"
        try:
            data = path.read_bytes()
        except OSError as exc:
            return f"series cannot be read ({exc.strerror})"
        if hashlib.sha256(data).hexdigest() != record["series_sha256"]:
            return "series does not match the SHA-256 its record gives"
        return None

    def read_record(self, key: str) -> dict | None:
        """A run's record if it is sound, its own and, when finished, its series intact (else ``None``)."""
        return self._load(key)[0]

    def done(self, key: str) -> bool:
        """Whether the run ``key`` finished and its files are complete."""
        return self.entries[key]["status"] == FINISHED

    def pending(self) -> list[RunSpec]:
        """Runs still to do (never run, failed, interrupted or damaged), in study order."""
        return [spec for key, spec in self.specs.items() if not self.done(key)]

    @staticmethod
    def _entry(spec: RunSpec, record: dict | None, problem: str | None = None) -> dict:
        status = "pending" if record is None else record["status"]
        if problem is not None:
            status = "damaged"
        entry = {"part": spec.part, "controller": spec.controller, "parameters": spec.parameters, "status": status}
        message = problem if problem is not None else (record or {}).get("message")
        if message:
            entry["message"] = str(message)
        return entry

    def save(self, outcome: dict) -> None:
        """Store one run's outcome (from :func:`speedmpc.mpc.sweeps.runner.execute_run`): series, record, manifest."""
        key = outcome["key"]
        spec = self.specs[key]
        series = outcome.get("series_csv", "")
        size, digest = text_digest(series)
        self._write(self.series_path(key), series)
        record = {
            "key": key,
            "study": self.study_name,
            "part": spec.part,
            "base_scenario": Path(spec.scenario_path).stem,
            "controller": spec.controller,
            "parameters": spec.parameters,
            "scenario": spec.scenario_raw,
            "vehicle_changes": spec.vehicle_changes,
            "dependencies": spec.dependencies,
            "status": outcome["status"],
            "message": outcome.get("message", ""),
            "wall_time_s": outcome.get("wall_time_s"),
            "metrics": outcome.get("metrics", {}),
            "failures": outcome.get("failures", {}),
            "series_bytes": size,
            "series_sha256": digest,
        }
        self._write(self.record_path(key), json.dumps(json_safe(record), indent=1, sort_keys=True) + "\n")
        self.entries[key] = self._entry(spec, record)
        self.write_manifest()

    @staticmethod
    def _write(path: Path, text: str) -> None:
        try:
            write_text(path, text)
        except OSError as exc:
            raise _failure(path, "write", exc) from None

    def write_manifest(self) -> None:
        """Rewrite ``manifest.json`` atomically."""
        counts: dict[str, int] = {}
        for entry in self.entries.values():
            counts[entry["status"]] = counts.get(entry["status"], 0) + 1
        manifest = {"study": self.study_name, "counts": counts, "runs": self.entries}
        self._write(self.folder / MANIFEST, json.dumps(json_safe(manifest), indent=1, sort_keys=True) + "\n")

    def records(self) -> list[dict]:
        """The records of all finished runs whose files are still sound, in study order."""
        return [record for record in map(self.read_record, (k for k in self.specs if self.done(k))) if record]
