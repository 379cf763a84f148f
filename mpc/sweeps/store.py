"""The results store of a sweep: one folder, one atomic record per run, a manifest, resumable.

Layout of the store folder::

    manifest.json        every run of the study by key: parameters, controller, status
    runs/<key>.csv       the run's time series (written first)
    runs/<key>.json      the run's record: key, parameters, metrics, status (written last)

Both run files are written atomically (:mod:`speedmpc.mpc.atomic`), the series before the record,
so a record exists only for a run whose files are complete. A run counts as done when its
record parses, carries its own key and the status ``finished``, and its series exists;
anything else (failed, interrupted, corrupt) is run again. The manifest is rebuilt from
the records when the store is opened and rewritten atomically after every run, so it
survives being killed at any point. One sweep at a time writes to a store (opening it
removes temporary files left by a killed writer).
"""

from __future__ import annotations

import json
from pathlib import Path

from speedmpc.mpc.atomic import write_text
from speedmpc.mpc.reporting.formats import json_safe
from speedmpc.scenarios.study import RunSpec

MANIFEST = "manifest.json"
FINISHED = "finished"


class ResultsStore:
    """The results of one study under ``folder`` (see module docstring).

    Parameters
    ----------
    folder : str or Path
    study_name : str
    runs : sequence of RunSpec
        Every run of the study; the manifest lists them all.
    """

    def __init__(self, folder: str | Path, study_name: str, runs):
        self.folder = Path(folder)
        self.runs_dir = self.folder / "runs"
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        self.study_name = study_name
        self.specs: dict[str, RunSpec] = {run.key: run for run in runs}
        for stale in self.runs_dir.glob(".*.tmp"):  # left by a process killed inside a write
            stale.unlink()
        self.entries = {key: self._entry(spec, self.read_record(key)) for key, spec in self.specs.items()}
        self.write_manifest()

    def record_path(self, key: str) -> Path:
        """Path of a run's record."""
        return self.runs_dir / f"{key}.json"

    def series_path(self, key: str) -> Path:
        """Path of a run's time series."""
        return self.runs_dir / f"{key}.csv"

    def read_record(self, key: str) -> dict | None:
        """A run's record if it is complete and its own (else ``None``)."""
        try:
            record = json.loads(self.record_path(key).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if not isinstance(record, dict) or record.get("key") != key or not self.series_path(key).is_file():
            return None
        return record

    def done(self, key: str) -> bool:
        """Whether the run ``key`` finished and its files are complete."""
        return self.entries[key]["status"] == FINISHED

    def pending(self) -> list[RunSpec]:
        """Runs still to do (never run, failed or interrupted), in study order."""
        return [spec for key, spec in self.specs.items() if not self.done(key)]

    @staticmethod
    def _entry(spec: RunSpec, record: dict | None) -> dict:
        status = "pending" if record is None else record["status"]
        entry = {"part": spec.part, "controller": spec.controller, "parameters": spec.parameters, "status": status}
        if record is not None and record.get("message"):
            entry["message"] = record["message"]
        return entry

    def save(self, outcome: dict) -> None:
        """Store one run's outcome (from :func:`speedmpc.mpc.sweeps.runner.execute_run`): series, record, manifest."""
        key = outcome["key"]
        spec = self.specs[key]
        write_text(self.series_path(key), outcome.get("series_csv", ""))
        record = {
            "key": key,
            "study": self.study_name,
            "part": spec.part,
            "base_scenario": Path(spec.scenario_path).stem,
            "controller": spec.controller,
            "parameters": spec.parameters,
            "scenario": spec.scenario_raw,
            "vehicle_changes": spec.vehicle_changes,
            "status": outcome["status"],
            "message": outcome.get("message", ""),
            "wall_time_s": outcome.get("wall_time_s"),
            "metrics": outcome.get("metrics", {}),
            "failures": outcome.get("failures", {}),
        }
        write_text(self.record_path(key), json.dumps(json_safe(record), indent=1, sort_keys=True) + "\n")
        self.entries[key] = self._entry(spec, record)
        self.write_manifest()

    def write_manifest(self) -> None:
        """Rewrite ``manifest.json`` atomically."""
        counts: dict[str, int] = {}
        for entry in self.entries.values():
            counts[entry["status"]] = counts.get(entry["status"], 0) + 1
        manifest = {"study": self.study_name, "counts": counts, "runs": self.entries}
        write_text(self.folder / MANIFEST, json.dumps(json_safe(manifest), indent=1, sort_keys=True) + "\n")

    def records(self) -> list[dict]:
        """The records of all finished runs, in study order."""
        return [self.read_record(key) for key in self.specs if self.done(key)]
