"""Adversarial inputs, outputs, sweeps and signals: no data lost, no silent wrong result, no traceback.

Every case writes into ``tmp_path`` and either runs correctly or ends in one line: input
errors as ``speedmpc: error: ...`` naming the file (or option), the field, the value and what
is allowed, with exit status 2; a failed run as ``speedmpc: run failed: ...``, exit status 1;
SIGINT and SIGTERM as one line with exit status 130 / 143. The sections follow the classes of
problem:

1. data loss: output folders and sweep stores never lose a user's files or a finished run;
2. silently wrong results: failed runs are unmistakable, stale or damaged results are re-run,
   hard but valid cases run correctly;
3. tracebacks: every bad input, argument, file or folder is one line;
4. unbounded sizes: durations, horizons, grids and files are bounded before anything is allocated;
5. signals: ``run``, ``compare`` and ``sweep`` stop promptly, leave complete files only and no
   process behind, also when the sweep is killed while its workers start.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from speedmpc.models.compiled import CACHE_ENV
from speedmpc.models.constants import KMH
from speedmpc.models.errors import InputFileError, SettingError, SpeedmpcError, VehicleFileError
from speedmpc.models.files import MAX_INPUT_BYTES, read_input_text, read_toml
from speedmpc.models.simulate import Plant, Profile
from speedmpc.models.vehicle_file import SCHEMA, load_vehicle, parse_vehicle
from speedmpc.mpc.atomic import MANIFEST, OutputFolder, write_text
from speedmpc.mpc.cli import main
from speedmpc.mpc.controllers.nmpc.controller import MAX_HORIZON, MPCSettings
from speedmpc.mpc.controllers.pi.controller import PIController, PISettings
from speedmpc.mpc.simulation.closed_loop import ClosedLoop
from speedmpc.mpc.simulation.metrics import METRIC_NAMES, compute_metrics, reported_metrics
from speedmpc.mpc.simulation.scenario_run import run_scenario
from speedmpc.mpc.sweeps import runner, store
from speedmpc.mpc.sweeps.runner import MAX_WORKERS, run_sweep
from speedmpc.mpc.sweeps.store import LOCK, ResultsStore, StoreLockedError, acquire_lock, release_lock
from speedmpc.scenarios.case import MAX_SAMPLES, DrivingCase
from speedmpc.scenarios.cycles import load_cycle_csv
from speedmpc.scenarios.errors import ScenarioFileError
from speedmpc.scenarios.scenario import dumps, load_scenario
from speedmpc.scenarios.study import load_study

pytestmark = [
    pytest.mark.filterwarnings("ignore:stability_margins:UserWarning"),
    pytest.mark.filterwarnings("ignore:Badly conditioned filter coefficients"),
]

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "speedmpc.mpc.cli"]
"""The command line in a fresh process."""
SWEEP = [*CLI, "sweep"]
CAR = tomllib.loads((resources.files("speedmpc.models") / "vehicles" / "car.toml").read_text(encoding="utf-8"))
CAR_TEXT = (ROOT / "models" / "vehicles" / "car.toml").read_text(encoding="utf-8")
HILL = (ROOT / "scenarios" / "files" / "car_hill.toml").read_text(encoding="utf-8")
BASE = {
    "description": "adversarial",
    "vehicle": "car",
    "duration": 2.0,
    "initial_speed_kmh": 80.0,
    "reference": {"speed_kmh": 80.0},
    "controllers": {"pi": {}},
}
TWO_RUNS = """
description = "PI on the car over payload"
controllers = ["pi"]
duration = 4.0
[[part]]
scenario = "{scenario}"
grid = {{ payload_kg = [0, 400] }}
"""
SIXTEEN_RUNS = """
description = "PI and LPF on the car over payload and grade"
controllers = ["pi", "lpf"]
duration = 4.0
[[part]]
scenario = "car_hill"
grid = { payload_kg = [0, 200, 400, 600], grade_pct = [0, 4] }
"""


# --- shared helpers: files, one-line errors, processes ---------------------------------------------------------


def _changed(base: dict, changes: dict) -> dict:
    """A deep copy of ``base`` with dotted keys set (``None``: removed)."""
    raw = copy.deepcopy(base)
    for dotted, value in changes.items():
        node, keys = raw, dotted.split(".")
        for key in keys[:-1]:
            node = node.setdefault(key, {})
        if value is None:
            node.pop(keys[-1], None)
        else:
            node[keys[-1]] = value
    return raw


def _scenario(tmp_path, name="s.toml", **changes) -> str:
    """The scenario :data:`BASE` with ``changes``, written to ``tmp_path``."""
    path = tmp_path / name
    path.write_text(dumps(_changed(BASE, changes)), encoding="utf-8")
    return str(path)


def _bundled(folder: Path, name: str = "car_steps", duration: float = 1.0, file: str | None = None, **extra) -> Path:
    """A copy of a bundled scenario cut to ``duration`` seconds, written to ``folder``."""
    text = (resources.files("speedmpc.scenarios") / "files" / f"{name}.toml").read_text(encoding="utf-8")
    raw = tomllib.loads(text)
    raw["duration"] = duration
    raw.update(extra)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / (file or f"short_{name}.toml")
    path.write_text(dumps(raw), encoding="utf-8")
    return path


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _read_csv(path: Path) -> list[dict]:
    with path.open(newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def _error_line(err: str, *fragments, prefix: str = "speedmpc: ") -> str:
    """The one ``speedmpc:`` line of ``err`` (progress lines aside); no traceback, every fragment in it."""
    lines = [line for line in err.splitlines() if line.startswith("speedmpc:")]
    assert len(lines) == 1 and lines[0].startswith(prefix) and "Traceback" not in err, err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, err)
    return lines[0]


def _one_line(capsys, *fragments, prefix="speedmpc: error: ") -> str:
    """:func:`_error_line` of what the command line wrote to stderr in this process."""
    return _error_line(capsys.readouterr().err, *fragments, prefix=prefix)


def _cli(args, capsys) -> tuple[int, list[str]]:
    """Run the command line in-process: exit status and the lines it wrote to stderr."""
    code = main(args)
    return code, capsys.readouterr().err.strip().splitlines()


def _assert_one_line(capsys, args, *fragments) -> str:
    """Run ``args``: exit status 2 and stderr exactly one error line holding every fragment."""
    code, lines = _cli(args, capsys)
    assert code == 2, lines
    assert len(lines) == 1, lines
    return _error_line(lines[0], *fragments, prefix="speedmpc: error: ")


def _sweep(capsys, *args) -> tuple[int, str, str]:
    status = main(["sweep", *map(str, args)])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    return status, captured.out, captured.err


def _command(name: str, scenario: Path, out: Path) -> list[str]:
    return {
        "run": ["run", str(scenario), "--controllers", "pi", "--out", str(out)],
        "compare": ["compare", "--scenarios", str(scenario), "--controllers", "pi", "--out", str(out)],
        "validate": ["validate", "--out", str(out)],
        "export-c": ["export-c", str(scenario), "--out", str(out)],
        "sumo": ["sumo", str(scenario), "--controller", "pi", "--out", str(out)],
    }[name]


COMMANDS = ["run", "compare", "validate", "export-c", "sumo"]


def _stat(pid: int) -> list[str] | None:
    """The fields of ``/proc/<pid>/stat`` after the command name (state, ppid, pgrp, ...), or ``None``."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def _processes(field: int, value: int) -> list[int]:
    """Live (not zombie) processes whose stat field ``field`` (1: parent, 2: group) is ``value``."""
    found = []
    for entry in Path("/proc").glob("[0-9]*"):
        fields = _stat(int(entry.name))
        if fields is not None and fields[0] != "Z" and int(fields[field]) == value:
            found.append(int(entry.name))
    return found


def _children(pid: int) -> list[int]:
    return _processes(1, pid)


def _group(pgid: int) -> list[int]:
    return _processes(2, pgid)


def _workers(pid: int) -> list[int]:
    """The worker processes a sweep ``pid`` spawned (not its resource tracker)."""
    found = []
    for child in _children(pid):
        try:
            if b"spawn_main" in Path(f"/proc/{child}/cmdline").read_bytes():
                found.append(child)
        except OSError:
            pass
    return found


def _alive(pids) -> list[int]:
    return [pid for pid in pids if (_stat(pid) or ["Z"])[0] != "Z"]


def _wait_until(condition, timeout: float, interval: float = 0.02):
    """Poll ``condition`` until it is true or ``timeout`` seconds passed; its last value."""
    deadline = time.monotonic() + timeout
    while not (value := condition()) and time.monotonic() < deadline:
        time.sleep(interval)
    return value


def _kill(pids) -> None:
    """SIGKILL every process of ``pids`` still there (clean-up after a failed test)."""
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _temporaries(folder: Path) -> list[Path]:
    """Temporary files and folders under ``folder`` (``*.tmp``, and ``tmp*`` of :mod:`tempfile`)."""
    return [p for p in folder.rglob("*") if p.name.endswith(".tmp") or p.name.startswith("tmp")]


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    """A one-second copy of the bundled ``car_steps``."""
    return _bundled(tmp_path_factory.mktemp("scenarios"))


# === 1. data loss ===================================================================================================


# --- output folders with a user's content ---------------------------------------------------------------------------


def _user_file(out: Path):
    (out / "notes.txt").write_text("mine\n")


def _user_subfolder(out: Path):
    (out / "data").mkdir()
    (out / "data" / "raw.csv").write_text("1,2\n")


def _user_empty_folder(out: Path):
    (out / "keep").mkdir()


def _user_file_named_like_an_output(out: Path):
    (out / "pi.csv").write_text("my own pi.csv\n")


def _user_hidden_temporary(out: Path):
    (out / ".notes.abcd1234.tmp").write_text("not the writer's\n")


CONTENTS = [_user_file, _user_subfolder, _user_empty_folder, _user_file_named_like_an_output, _user_hidden_temporary]


@pytest.mark.parametrize("content", CONTENTS, ids=lambda f: f.__name__.lstrip("_"))
@pytest.mark.parametrize("command", COMMANDS)
def test_a_folder_with_a_users_content_is_refused_untouched(command, content, short, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    content(out)
    before = _tree(out)
    dirs = sorted(p.name for p in out.rglob("*") if p.is_dir())
    assert main(_command(command, short, out)) == 2
    _one_line(capsys, str(out), "did not write", "give a new or empty folder")
    assert _tree(out) == before and sorted(p.name for p in out.rglob("*") if p.is_dir()) == dirs


@pytest.mark.parametrize("command", ["run", "compare", "validate", "export-c"])
def test_the_output_of_another_command_is_refused(command, short, tmp_path, capsys):
    out = tmp_path / "out"
    other = "sumo" if command != "sumo" else "run"
    with OutputFolder(out, other):
        write_text(out / "summary.md", "other\n")
    before = _tree(out)
    assert main(_command(command, short, out)) == 2
    _one_line(capsys, f"holds the output of 'speedmpc {other}'")
    assert _tree(out) == before


@pytest.mark.parametrize(
    "manifest",
    ["not json", '{"files": []}', '{"command": "run", "files": ["../outside.txt"]}',
     '{"command": "run", "files": ["/etc/passwd"]}', '{"command": "run", "files": "pi.csv"}'],
)  # fmt: skip
def test_a_damaged_manifest_is_refused_and_nothing_outside_is_touched(manifest, short, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / MANIFEST).write_text(manifest)
    (tmp_path / "outside.txt").write_text("keep\n")
    assert main(_command("run", short, out)) == 2
    _one_line(capsys)
    assert (tmp_path / "outside.txt").read_text() == "keep\n" and (out / MANIFEST).read_text() == manifest


def test_export_into_the_current_folder_is_refused(short, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "project.txt").write_text("x\n")
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "a.c").write_text("int a;\n")
    assert main(["export-c", str(short), "--out", "."]) == 2
    _one_line(capsys, "project.txt")
    assert (tmp_path / "src" / "a.c").read_text() == "int a;\n" and (tmp_path / "project.txt").exists()


def test_export_replaces_its_own_files_and_build_products_only(short, tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["export-c", str(short), "--out", str(out)]) == 0
    sources = _tree(out)
    (out / "main.o").write_bytes(b"object")  # as `make` would leave them
    (out / "trajectory.csv").write_text("t\n")
    assert main(["export-c", str(short), "--out", str(out)]) == 0
    assert set(_tree(out)) == set(sources)  # the old build products went with the old sources
    (out / "mine.c").write_text("int mine;\n")
    assert main(["export-c", str(short), "--out", str(out)]) == 2
    _one_line(capsys, "mine.c")
    assert (out / "mine.c").read_text() == "int mine;\n"


def test_export_hint_is_shell_quoted(short, tmp_path, capsys):
    out = tmp_path / "a folder; rm -rf x"
    assert main(["export-c", str(short), "--out", str(out)]) == 0
    hint = capsys.readouterr().out.splitlines()[-1]
    assert hint.endswith(f"make -C '{out}' run")


# --- reruns into the same folder ------------------------------------------------------------------------------------


def test_rerun_with_fewer_controllers_removes_the_old_series(short, tmp_path):
    out = tmp_path / "out"
    assert main(["run", str(short), "--controllers", "pi,lpf", "--out", str(out)]) == 0
    assert (out / "lpf.csv").exists()
    assert main(["run", str(short), "--controllers", "pi", "--out", str(out)]) == 0
    assert not (out / "lpf.csv").exists() and (out / "pi.csv").exists()
    assert [r["controller"] for r in _read_csv(out / "metrics.csv")] == ["pi"]
    listed = json.loads((out / MANIFEST).read_text())
    assert listed["command"] == "run" and set(listed["files"]) == {p.name for p in out.iterdir()} - {MANIFEST}


def test_compare_rerun_with_fewer_scenarios_removes_the_old_folder(tmp_path):
    a = _bundled(tmp_path / "s", "car_steps", file="one.toml")
    b = _bundled(tmp_path / "s", "truck_steps", file="two.toml")
    out = tmp_path / "cmp"
    assert main(["compare", "--scenarios", f"{a},{b}", "--controllers", "pi", "--out", str(out)]) == 0
    assert (out / "two" / "pi.csv").exists()
    assert main(["compare", "--scenarios", str(a), "--controllers", "pi", "--out", str(out)]) == 0
    assert not (out / "two").exists() and (out / "one" / "pi.csv").exists()
    assert {r["scenario"] for r in _read_csv(out / "compare.csv")} == {"one"}


def test_leftover_temporaries_of_a_killed_run_are_removed(short, tmp_path):
    out = tmp_path / "out"
    assert main(["run", str(short), "--controllers", "pi", "--out", str(out)]) == 0
    leftovers = [out / f".{name}.k1ll3d_x.tmp" for name in ("metrics.csv", "pi.csv", MANIFEST, "speed.png")]
    for leftover in leftovers:
        leftover.write_text("half")
    assert main(["run", str(short), "--controllers", "pi", "--out", str(out)]) == 0
    assert not [p for p in leftovers if p.exists()] and not list(out.glob("*.tmp")) and not list(out.glob(".*.tmp"))


def test_a_run_killed_mid_write_leaves_a_folder_the_next_run_accepts(short, tmp_path):
    out = tmp_path / "out"
    folder = OutputFolder(out, "run")
    folder.__enter__()
    write_text(out / "pi.csv", "t\n0\n")
    folder.record(out / "metrics.csv")  # entered, then killed before its temporary file was renamed
    (out / ".metrics.csv.abcdefgh.tmp").write_text("half")
    # (no __exit__: the process died)
    from speedmpc.mpc import atomic

    atomic._OPEN.remove(folder)
    assert main(["run", str(short), "--controllers", "pi", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} >= {"pi.csv", "metrics.csv", MANIFEST}
    assert not list(out.glob(".*.tmp"))


def test_a_signal_while_the_temporary_file_is_created_leaves_no_file(tmp_path, monkeypatch):
    """SIGTERM arriving inside the creation of an atomic write's temporary file (here sent by the
    creation itself) stops the write with the handler's exception once the file's name is known,
    and the file is removed: nothing half-made remains."""
    from speedmpc.mpc import atomic

    class Stopped(Exception):
        pass

    def handler(signum, frame):
        raise Stopped

    created = []
    real = tempfile.mkstemp

    def mkstemp(*args, **kwargs):
        result = real(*args, **kwargs)
        created.append(result[1])
        os.kill(os.getpid(), signal.SIGTERM)  # the signal lands while the file exists, before it has a name
        return result

    previous = signal.signal(signal.SIGTERM, handler)
    monkeypatch.setattr(atomic.tempfile, "mkstemp", mkstemp)
    try:
        with pytest.raises(Stopped):
            write_text(tmp_path / "metrics.csv", "a\n")
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert created and not list(tmp_path.iterdir())


# --- sweep stores: damaged records, series and manifests are rerun --------------------------------------------------


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """A finished store of the two-run study, copied by each test that damages it."""
    folder = tmp_path_factory.mktemp("pristine")
    study = _write(folder / "study.toml", TWO_RUNS.format(scenario="car_hill"))
    assert main(["sweep", str(study), "--out", str(folder / "out"), "--workers", "1"]) == 0
    return folder


def _copy(pristine, tmp_path) -> tuple[Path, Path, str]:
    shutil.copytree(pristine, tmp_path / "s")
    study = tmp_path / "s" / "study.toml"
    key = load_study(study).runs[0].key
    return study, tmp_path / "s" / "out", key


def _deterministic(metrics: dict) -> dict:
    """The metrics without the measured solve times."""
    return {k: v for k, v in metrics.items() if not k.startswith("solve_time")}


def _record_edit(edit):
    def damage(out, key):
        path = out / "runs" / f"{key}.json"
        record = json.loads(path.read_text())
        path.write_text(json.dumps(edit(record)))
    return damage


def _without(name):
    return _record_edit(lambda r: {k: v for k, v in r.items() if k != name})


def _with(name, value):
    return _record_edit(lambda r: {**r, name: value})


def _series(transform):
    def damage(out, key):
        path = out / "runs" / f"{key}.csv"
        path.write_bytes(transform(path.read_bytes()))
    return damage


def _replace_by_folder(suffix):
    def damage(out, key):
        path = out / "runs" / f"{key}.{suffix}"
        path.unlink()
        path.mkdir()
    return damage


def _record_bytes(data):
    def damage(out, key):
        (out / "runs" / f"{key}.json").write_bytes(data)
    return damage


DAMAGE = {
    "series truncated": (_series(lambda b: b[: len(b) // 2]), "series"),
    "series emptied": (_series(lambda b: b""), "series"),
    "series garbage": (_series(lambda b: os.urandom(len(b))), "series"),
    "series one digit changed": (_series(lambda b: b[:-3] + (b"1" if b[-3:-2] != b"1" else b"2") + b[-2:]), "series"),
    "series deleted": (lambda out, key: (out / "runs" / f"{key}.csv").unlink(), "series"),
    "series a folder": (_replace_by_folder("csv"), "series"),
    "record without status": (_without("status"), "record"),
    "record without metrics": (_without("metrics"), "record"),
    "record without parameters": (_without("parameters"), "record"),
    "record without series checksum": (_without("series_sha256"), "record"),
    "status a number": (_with("status", 1), "record"),
    "status a list": (_with("status", ["finished"]), "record"),
    "status null": (_with("status", None), "record"),
    "status unknown": (_with("status", "done"), "record"),
    "metrics a list": (_with("metrics", [1, 2]), "record"),
    "metric a string": (_record_edit(lambda r: {**r, "metrics": {**r["metrics"], "fuel_l_per_100km": "x"}}), "record"),
    "parameters a string": (_with("parameters", "payload"), "record"),
    "failures a number": (_with("failures", 3), "record"),
    "another run's key": (_with("key", "0" * 16), "record"),
    "record a list": (_record_bytes(b"[1, 2, 3]"), "record"),
    "record torn": (_record_bytes(b'{"key": "'), "record"),
    "record not UTF-8": (_record_bytes(b"\xff\xfe\x00garbage"), "record"),
    "record a folder": (_replace_by_folder("json"), "record"),
}


@pytest.mark.parametrize("name", list(DAMAGE))
def test_a_damaged_run_is_counted_and_rerun(pristine, tmp_path, capsys, name):
    damage, part = DAMAGE[name]
    study, out, key = _copy(pristine, tmp_path)
    expected = _deterministic(json.loads((out / "runs" / f"{key}.json").read_text())["metrics"])
    damage(out, key)
    opened = ResultsStore(out, "study", load_study(study).runs)
    assert opened.damaged == {part: 1} and [s.key for s in opened.pending()] == [key]
    opened.close()
    if name.endswith("folder"):  # a folder where a file belongs is the user's: refused, not replaced
        folder = out / "runs" / f"{key}.{'csv' if part == 'series' else 'json'}"
        status, _, err = _sweep(capsys, study, "--out", out, "--workers", 1)
        assert status == 2 and str(folder) in _error_line(err) and folder.is_dir()
        folder.rmdir()
    status, printed, _ = _sweep(capsys, study, "--out", out, "--workers", 1)
    assert status == 0 and "2 runs: 1 already finished (skipped), 1 finished now, 0 failed" in printed
    if name != "record a folder":  # once removed, that record is simply missing
        assert f"the store had 1 damaged {part}, re-run" in printed
    record = json.loads((out / "runs" / f"{key}.json").read_text())
    assert record["status"] == "finished" and _deterministic(record["metrics"]) == expected
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["counts"] == {"finished": 2}


@pytest.mark.parametrize("content", [b"", b"{not json", b"[]", b'{"runs": 3}', b"\x00" * 100])
def test_a_damaged_manifest_is_rebuilt_from_the_records(pristine, tmp_path, capsys, content):
    study, out, _ = _copy(pristine, tmp_path)
    (out / "manifest.json").write_bytes(content)
    status, printed, _ = _sweep(capsys, study, "--out", out, "--workers", 1)
    assert status == 0 and "2 runs: 2 already finished (skipped)" in printed and "a damaged manifest" in printed
    assert json.loads((out / "manifest.json").read_text())["counts"] == {"finished": 2}


def test_a_sound_store_reports_no_damage(pristine, tmp_path, capsys):
    study, out, _ = _copy(pristine, tmp_path)
    status, printed, _ = _sweep(capsys, study, "--out", out, "--workers", 1)
    assert status == 0 and "damaged" not in printed and "2 runs: 2 already finished (skipped)" in printed


# --- sweep stores: one writer per store -----------------------------------------------------------------------------


def _hold_lock(folder: Path) -> subprocess.Popen:
    code = "import sys, time; from speedmpc.mpc.sweeps.store import acquire_lock; acquire_lock(sys.argv[1]); " \
           "print('locked', flush=True); time.sleep(120)"
    holder = subprocess.Popen([sys.executable, "-c", code, str(folder)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "locked"
    return holder


def test_a_store_held_by_another_process_is_refused_until_it_dies(pristine, tmp_path, capsys):
    study, out, _ = _copy(pristine, tmp_path)
    before = {p.name: p.read_bytes() for p in (out / "runs").iterdir()}
    holder = _hold_lock(out)
    try:
        status, _, err = _sweep(capsys, study, "--out", out, "--workers", 1)
        line = _error_line(err)
        assert status == 2 and str(out) in line and f"process {holder.pid}" in line
        with pytest.raises(StoreLockedError):
            run_sweep(load_study(study), str(out), workers=1)
    finally:
        holder.kill()  # SIGKILL: the operating system releases the lock
        holder.wait()
    assert {p.name: p.read_bytes() for p in (out / "runs").iterdir()} == before
    assert _sweep(capsys, study, "--out", out, "--workers", 1)[0] == 0


def test_the_lock_is_per_process_and_released_on_close(tmp_path):
    name = acquire_lock(tmp_path / "out")
    again = acquire_lock(tmp_path / "out")  # the same process may open its store twice
    assert again == name and (tmp_path / "out" / LOCK).read_text().strip() == str(os.getpid())
    release_lock(again)
    release_lock(name)
    probe = "import sys; from speedmpc.mpc.sweeps.store import acquire_lock; acquire_lock(sys.argv[1])"
    subprocess.run([sys.executable, "-c", probe, str(tmp_path / "out")], check=True)


@pytest.mark.slow
def test_two_sweeps_into_one_folder_compute_every_run_once(tmp_path):
    study = _write(tmp_path / "study.toml", SIXTEEN_RUNS)
    out = tmp_path / "out"
    first = subprocess.Popen([*SWEEP, str(study), "--out", str(out), "--workers", "1"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / "manifest.json").exists():
        time.sleep(0.02)
    second = subprocess.run([*SWEEP, str(study), "--out", str(out), "--workers", "1"],
                            capture_output=True, text=True, timeout=120)
    printed, _ = first.communicate(timeout=120)
    assert first.returncode == 0 and "16 runs: 0 already finished (skipped), 16 finished now" in printed
    assert second.returncode == 2
    line = _error_line(second.stderr)
    assert str(out) in line and f"process {first.pid}" in line


def test_leftover_temporary_files_of_the_store_are_removed_and_no_others(pristine, tmp_path, capsys):
    study, out, key = _copy(pristine, tmp_path)
    own = [out / ".manifest.json.k1l2m3.tmp", out / ".aggregate.csv.x_9.tmp", out / ".summary.png.abc.tmp",
           out / "runs" / f".{key}.json.q1w2e3.tmp", out / "runs" / f".{key}.csv.zz.tmp"]
    foreign = [out / ".notes.txt.abc.tmp", out / "draft.tmp", out / "runs" / "mine.tmp", tmp_path / ".x.csv.a.tmp"]
    for path in own + foreign:
        path.write_text("half")
    assert _sweep(capsys, study, "--out", out, "--workers", 1)[0] == 0
    assert [p for p in own if p.exists()] == []
    assert [p for p in foreign if not p.exists()] == []


# --- sweep stores that cannot be used -------------------------------------------------------------------------------


@pytest.mark.parametrize("where", ["out is a file", "runs is a file", "manifest is a folder", "writes refused"])
def test_an_unusable_store_folder_is_one_line_and_nothing_is_lost(tmp_path, capsys, monkeypatch, where):
    study = _write(tmp_path / "study.toml", TWO_RUNS.format(scenario="car_hill"))
    out = tmp_path / "out"
    if where == "out is a file":
        _write(out, "my notes")
    elif where == "runs is a file":
        _write(out / "runs", "my notes")
    elif where == "manifest is a folder":
        _write(out / "manifest.json" / "inside.txt", "my notes")
    else:
        def refused(path, text):
            raise PermissionError(13, "Permission denied", str(path))

        monkeypatch.setattr(store, "write_text", refused)
    status, _, err = _sweep(capsys, study, "--out", out, "--workers", 1)
    line = _error_line(err)
    assert status == 2 and str(out) in line
    if where != "writes refused":
        mine = out if where == "out is a file" else (out / "runs" if where == "runs is a file" else
                                                    out / "manifest.json" / "inside.txt")
        assert mine.read_text() == "my notes"


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="needs a user that permissions apply to")
def test_a_read_only_store_folder_is_one_line(pristine, tmp_path, capsys):
    study, out, _ = _copy(pristine, tmp_path)
    (out / LOCK).unlink()
    out.chmod(0o555)
    try:
        status, _, err = _sweep(capsys, study, "--out", out, "--workers", 1)
    finally:
        out.chmod(0o755)
    assert status == 2 and str(out) in _error_line(err)


# === 2. silently wrong results ======================================================================================


# --- sweep keys cover the content of every file a run reads ---------------------------------------------------------


def _heavier(text: str, factor: float) -> str:
    heavier = text.replace("mass = { value = 1645.0,", f"mass = {{ value = {1645.0 * factor},")
    assert heavier != text, "the car's mass line changed: update this test"
    return heavier


def _own_files(tmp_path, cycle: bool = False) -> Path:
    """A study whose base scenario reads a vehicle file (and a cycle CSV) of tmp_path."""
    _write(tmp_path / "vehicles" / "mine.toml", CAR_TEXT)
    scenario = HILL.replace('vehicle = "car"', 'vehicle = "../vehicles/mine.toml"')
    if cycle:
        _write(tmp_path / "scenarios" / "cycle.csv", "time_s,speed_kmh\n0,90\n2,95\n4,90\n")
        scenario = scenario.replace("speed_kmh = 90.0\n\n[road]", 'cycle = "cycle.csv"\n\n[road]')
    _write(tmp_path / "scenarios" / "base.toml", scenario)
    return _write(tmp_path / "study.toml", TWO_RUNS.format(scenario="scenarios/base.toml"))


def _fuel(out: Path) -> list[float]:
    rows = (out / "aggregate.csv").read_text().splitlines()
    column = rows[0].split(",").index("fuel_l_per_100km")
    return [float(row.split(",")[column]) for row in rows[1:]]


@pytest.mark.parametrize("change, cycle", [
    ("vehicle mass doubled", False),
    ("cycle speeds changed", True),
    ("vehicle file replaced under the same path", True),
])
def test_a_changed_referenced_file_reruns_its_runs(tmp_path, capsys, change, cycle):
    study = _own_files(tmp_path, cycle)
    out = tmp_path / "out"
    assert _sweep(capsys, study, "--out", out, "--workers", 1)[0] == 0
    before = _fuel(out)
    if change == "cycle speeds changed":
        _write(tmp_path / "scenarios" / "cycle.csv", "time_s,speed_kmh\n0,90\n2,70\n4,60\n")
    else:
        vehicle = tmp_path / "vehicles" / "mine.toml"
        vehicle.unlink()
        _write(vehicle, _heavier(CAR_TEXT, 2.0))
    status, printed, _ = _sweep(capsys, study, "--out", out, "--workers", 1)
    assert status == 0 and "2 runs: 0 already finished (skipped), 2 finished now" in printed
    assert _fuel(out) != before  # the new content, not the stored results of the old one
    fresh = tmp_path / "fresh"
    assert _sweep(capsys, study, "--out", fresh, "--workers", 1)[0] == 0
    assert _fuel(out) == _fuel(fresh)


def test_rewriting_a_file_with_the_same_content_keeps_the_results(tmp_path, capsys):
    study = _own_files(tmp_path, cycle=True)
    out = tmp_path / "out"
    assert _sweep(capsys, study, "--out", out, "--workers", 1)[0] == 0
    for name in ("vehicles/mine.toml", "scenarios/cycle.csv"):
        path = tmp_path / name
        _write(path, path.read_text())
        os.utime(path, (time.time() + 60, time.time() + 60))
    status, printed, _ = _sweep(capsys, study, "--out", out, "--workers", 1)
    assert status == 0 and "2 runs: 2 already finished (skipped), 0 finished now" in printed


def test_only_the_runs_that_read_a_changed_file_rerun(tmp_path, capsys):
    _write(tmp_path / "light.toml", CAR_TEXT)
    _write(tmp_path / "heavy.toml", _heavier(CAR_TEXT, 1.5))
    study = _write(tmp_path / "study.toml", """
description = "two vehicle files"
controllers = ["pi"]
duration = 4.0
[[part]]
scenario = "car_hill"
grid = { vehicle = ["light.toml", "heavy.toml"], payload_kg = [0, 400] }
""")
    out = tmp_path / "out"
    assert _sweep(capsys, study, "--out", out, "--workers", 1)[0] == 0
    _write(tmp_path / "heavy.toml", _heavier(CAR_TEXT, 2.0))
    status, printed, _ = _sweep(capsys, study, "--out", out, "--workers", 1)
    assert status == 0 and "4 runs: 2 already finished (skipped), 2 finished now" in printed


def test_the_key_names_the_content_and_the_record_the_files(tmp_path):
    study = load_study(_own_files(tmp_path, cycle=True))
    dependencies = study.runs[0].dependencies
    assert set(dependencies) == {"vehicle", "cycle"}
    assert Path(dependencies["vehicle"]["path"]) == (tmp_path / "vehicles" / "mine.toml").resolve()
    moved = tmp_path / "moved"
    shutil.copytree(tmp_path, moved, ignore=shutil.ignore_patterns("moved"))
    again = load_study(moved / "study.toml")
    assert [r.key for r in again.runs] == [r.key for r in study.runs]  # the content, not the path
    record_store, _ = run_sweep(study, str(tmp_path / "out"), workers=1)
    record = record_store.read_record(study.runs[0].key)
    assert record["dependencies"] == json.loads(json.dumps(dependencies))


# --- failed runs and broken series ----------------------------------------------------------------------------------


@pytest.fixture
def failing_plant(monkeypatch):
    """The plant fails after 0.5 s of every closed-loop run (as a diverging plant does)."""
    original = Plant.advance

    def advance(self, x, gearbox, inputs, n, payload, t, **kwargs):
        run = original(self, x, gearbox, inputs, n, payload, t, **kwargs)
        if t > 0.5:
            return dataclasses.replace(run, status="failed", message=f"non-finite state at t = {t:.3f} s")
        return run

    monkeypatch.setattr(Plant, "advance", advance)


def test_a_failed_run_is_unmistakable(failing_plant, short, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(short), "--controllers", "pi,lpf", "--out", str(out)]) == 1
    line = _one_line(capsys, "pi", "the plant failed", prefix="speedmpc: run failed: ")
    assert "lpf" not in line
    rows = {r["controller"]: r for r in _read_csv(out / "metrics.csv")}
    assert rows["pi"]["status"] == "failed" and rows["lpf"]["status"] == "finished"
    assert all(rows["pi"][m] == "" for m in METRIC_NAMES)
    assert all(rows["lpf"][m] != "" for m in ("rms_speed_error_mps", "energy_wheel_kwh"))
    data = {c["controller"]: c for c in json.loads((out / "metrics.json").read_text())["controllers"]}
    assert data["pi"]["status"] == "failed" and all(data["pi"][m] is None for m in METRIC_NAMES)
    assert "| pi | – |" in (out / "summary.md").read_text()


def test_a_failed_run_in_compare(failing_plant, short, tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", "--scenarios", str(short), "--controllers", "pi,lpf", "--out", str(out)]) == 1
    _one_line(capsys, "short_car_steps pi", prefix="speedmpc: run failed: ")
    rows = _read_csv(out / "compare.csv")
    assert [(r["controller"], r["status"]) for r in rows] == [("pi", "failed"), ("lpf", "finished")]
    assert rows[0]["rms_speed_error_mps"] == "" and "| failed |" in (out / "compare.md").read_text()


def test_a_finished_run_has_status_finished_and_exit_0(short, tmp_path):
    out = tmp_path / "out"
    assert main(["run", str(short), "--controllers", "pi", "--out", str(out)]) == 0
    assert [r["status"] for r in _read_csv(out / "metrics.csv")] == ["finished"]


@pytest.mark.parametrize("series", ["v", "a", "t"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_metrics_of_a_broken_series_are_nan(series, bad):
    n = 20
    data = {"t": np.arange(n) * 0.1, "v": np.full(n, 20.0), "v_ref": np.full(n, 20.0), "a": np.zeros(n)}
    data[series] = data[series].copy()
    data[series][n // 2] = bad
    metrics = compute_metrics(**data, throttle=np.zeros(n), brake=np.zeros(n), wheel_power=np.zeros(n),
                              fuel_rate=np.zeros(n), solve_time=np.zeros(n), fallbacks=np.zeros(n, bool),
                              comfort_accel=2.0, comfort_decel=3.0, fuel_density=740.0)  # fmt: skip
    assert all(math.isnan(metrics[m]) for m in METRIC_NAMES)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_broken_reference_spoils_the_tracking_metrics_only(bad):
    n = 20
    v_ref = np.full(n, 20.0)
    v_ref[n // 2] = bad
    fallbacks = np.zeros(n, bool)
    fallbacks[n // 2] = True
    metrics = compute_metrics(np.arange(n) * 0.1, np.full(n, 20.0), v_ref, np.zeros(n), throttle=np.zeros(n),
                              brake=np.zeros(n), wheel_power=np.zeros(n), fuel_rate=np.zeros(n),
                              solve_time=np.zeros(n), fallbacks=fallbacks, comfort_accel=2.0, comfort_decel=3.0,
                              fuel_density=740.0)  # fmt: skip
    assert not math.isfinite(metrics["rms_speed_error_mps"]) and not math.isfinite(metrics["max_speed_error_mps"])
    assert metrics["fallbacks"] == 1 and metrics["comfort_violations"] == 0


@pytest.mark.parametrize("status", ["failed", "aborted", ""])
def test_reported_metrics_of_a_run_that_did_not_finish_are_nan(status):
    metrics = dict.fromkeys(METRIC_NAMES, 1.0)
    assert all(math.isnan(v) for v in reported_metrics(metrics, status).values())
    assert reported_metrics(metrics, "finished") == metrics


# --- hard but valid cases run correctly -----------------------------------------------------------------------------


def test_one_sample_duration_runs_one_sample(tmp_path):
    path = _scenario(tmp_path, duration=0.2)
    result = run_scenario(load_scenario(path))["pi"]
    assert result.success
    assert list(result.t) == [0.0, 0.2]
    assert result.s[1] > result.s[0]  # the plant advanced


def test_open_loop_run_without_controllers_still_runs():
    results = run_scenario(load_scenario("thesis_car_full_throttle"))
    assert set(results) == {"full"}


@pytest.mark.parametrize("changes", [{"road": {"grade": [[0, -30]]}}, {"payload_kg": 1e5}], ids=["grade", "payload"])
def test_same_hard_case_from_rest_runs(tmp_path, changes):
    path = _scenario(tmp_path, initial_speed_kmh=0.0, controllers={"pi": {}, "lpf": {}}, **changes)
    results = run_scenario(load_scenario(path))
    for result in results.values():
        assert result.success
        assert np.all(np.isfinite(result.v)) and np.all(result.v >= 0)


@pytest.mark.parametrize("speed0", [0.0, 50.0], ids=["from-rest", "from-50"])
def test_lpf_with_zero_reference_runs(tmp_path, speed0):
    path = _scenario(tmp_path, initial_speed_kmh=speed0, reference={"speed_kmh": 0.0}, controllers={"lpf": {}})
    result = run_scenario(load_scenario(path))["lpf"]
    assert result.success
    assert result.v[0] == pytest.approx(speed0 * KMH)
    assert np.all(np.diff(result.v) <= 1e-12)  # never faster than it started
    if speed0 == 0:
        assert np.all(result.v == 0)


def test_lpf_with_all_zero_cycle_runs(tmp_path):
    (tmp_path / "zero.csv").write_text("time_s,speed_kmh\n0,0\n1,0\n2,0\n", encoding="utf-8")
    path = _scenario(tmp_path, initial_speed_kmh=0.0, reference={"cycle": "zero.csv"}, controllers={"lpf": {}})
    result = run_scenario(load_scenario(path))["lpf"]
    assert result.success and np.all(result.v == 0)


def test_lpf_lane_limit_unchanged_for_a_positive_reference(tmp_path):
    path = _scenario(tmp_path, initial_speed_kmh=0.0, reference={"steps": [[0, 0], [1, 60]]}, controllers={"lpf": {}})
    result = run_scenario(load_scenario(path))["lpf"]
    assert result.v[-1] > 0


def test_bundled_vehicles_are_inside_the_bounds():
    for name in ("car", "car_thesis_engine", "truck"):
        assert load_vehicle(name).name


def test_bounds_allow_an_in_range_heavy_vehicle():
    raw = _vehicle("body.mass", 150e3)
    assert parse_vehicle(raw).body.mass == 150e3


def test_strict_numbers_still_accept_decimal_forms(tmp_path):
    path = tmp_path / "c.csv"
    path.write_text("time_s,speed_kmh\n0, 0\n1.5,+8.0e1\n2.,.5\n", encoding="utf-8")
    cycle = load_cycle_csv(path)
    assert list(cycle.time) == [0.0, 1.5, 2.0]
    assert cycle.speed * 3.6 == pytest.approx([0.0, 80.0, 0.5])


# === 3. tracebacks: one line instead ================================================================================


# --- scenario files: values outside the documented bounds -----------------------------------------------------------


SCENARIO_CASES = [
    ("shorter-than-a-sample", {"duration": 0.05}, "duration", "at least one sample_time"),
    ("half-a-sample", {"duration": 0.1, "sample_time": 0.2}, "duration", "at least one sample_time"),
    ("ten-days", {"duration": 864000.0}, "duration", "must lie in"),
    ("duration-1e12", {"duration": 1e12}, "duration", "must lie in"),
    ("sample-not-multiple", {"sample_time": 0.015}, "sample_time", "multiple of the plant step"),
    ("sample-huge", {"sample_time": 100.0}, "sample_time", "must lie in"),
    ("speed0-301", {"initial_speed_kmh": 301.0}, "initial_speed_kmh", "must lie in"),
    ("speed0-negative", {"initial_speed_kmh": -1.0}, "initial_speed_kmh", "must lie in"),
    ("position-1e8", {"initial_position_m": 1e8}, "initial_position_m", "must lie in"),
    ("payload-1e6", {"payload_kg": 1e6}, "payload_kg", "must lie in"),
    ("payload-negative", {"payload_kg": -5.0}, "payload_kg", "must lie in"),
    ("limit-zone-1e300", {"speed_limit": {"zones": [[1e300, 80]]}}, "speed_limit.zones[0]", "must lie in [0, 1e+07]"),
    ("limit-zone-speed-0", {"speed_limit": {"zones": [[0, 0]]}}, "speed_limit.zones[0]", "must lie in [1, 300]"),
    (
        "ref-zone-1e8",
        {"reference": {"zones": [[0, 50], [1e8, 80]]}},
        "reference.zones[1]",
        "must lie in [0, 1e+07]",
    ),
    ("ref-steps-time-1e9", {"reference": {"steps": [[0, 50], [1e9, 80]]}}, "reference.steps[1]", "must lie in"),
    ("ref-ramps-time-1e300", {"reference": {"ramps": [[0, 50], [1e300, 80]]}}, "reference.ramps[1]", "must lie in"),
    ("ref-speed-301", {"reference": {"speed_kmh": 301.0}}, "reference.speed_kmh", "must lie in"),
    ("ref-steps-speed-1e6", {"reference": {"steps": [[0, 1e6]]}}, "reference.steps[0]", "must lie in [0, 300]"),
    ("grade-distance-1e8", {"road": {"grade": [[0, 0], [1e8, 5]]}}, "road.grade[1]", "must lie in [0, 1e+07]"),
    ("grade-31", {"road": {"grade": [[0, 31]]}}, "road.grade[0]", "must lie in [-30, 30]"),
    ("pieces-too-long", {"road": {"pieces": [[6e6, 1], [6e6, 2]]}}, "road.pieces", "at most 1e+07 m"),
    ("pieces-grade-1e3", {"road": {"pieces": [[100, 1e3]]}}, "road.pieces[0]", "must lie in [-30, 30]"),
    ("wind-time-1e9", {"wind": {"headwind": [[0, 0], [1e9, 5]]}}, "wind.headwind[1]", "must lie in"),
    ("wind-61", {"wind": {"headwind": [[0, 61]]}}, "wind.headwind[0]", "must lie in [-60, 60]"),
    ("headwind-mps-1e3", {"wind": {"headwind_mps": 1e3}}, "wind.headwind_mps", "must lie in"),
    ("comfort-accel-0", {"comfort": {"accel": 0.0}}, "comfort.accel", "must lie in"),
    ("comfort-jerk-1e9", {"comfort": {"jerk": 1e9}}, "comfort.jerk", "must lie in"),
    ("horizon-10000", {"controllers": {"mpc": {"horizon": 10000}}}, "controllers.mpc.horizon", "[1, 500]"),
    ("horizon-501", {"controllers": {"mpc": {"horizon": 501}}}, "controllers.mpc.horizon", "[1, 500]"),
    ("substeps-1e6", {"controllers": {"mpc": {"substeps": 10**6}}}, "controllers.mpc.substeps", "[1, 20]"),
]


def _check_tables(path):
    """Load a scenario and check its controller tables, as ``speedmpc run`` does before running."""
    from speedmpc.mpc.controllers.registry import check_controller_tables

    check_controller_tables(load_scenario(path))


@pytest.mark.parametrize("changes, field, allowed", [c[1:] for c in SCENARIO_CASES], ids=[c[0] for c in SCENARIO_CASES])
def test_scenario_value_is_refused_naming_file_and_field(tmp_path, changes, field, allowed):
    path = _scenario(tmp_path, **changes)
    with pytest.raises(ScenarioFileError) as info:
        _check_tables(path)
    assert info.value.path == path
    assert info.value.field == field
    assert allowed in str(info.value)


@pytest.mark.parametrize(
    "changes, field, allowed",
    [c[1:] for c in SCENARIO_CASES[:6] + SCENARIO_CASES[12:14] + SCENARIO_CASES[28:29]],
    ids=[c[0] for c in SCENARIO_CASES[:6] + SCENARIO_CASES[12:14] + SCENARIO_CASES[28:29]],
)
def test_scenario_value_is_one_cli_line(tmp_path, capsys, changes, field, allowed):
    path = _scenario(tmp_path, **changes)
    _assert_one_line(capsys, ["run", path, "--out", str(tmp_path / "out")], path, f"'{field}'", allowed)
    assert not (tmp_path / "out").exists()


def test_open_loop_duration_below_a_plant_step_is_refused(tmp_path):
    path = tmp_path / "open.toml"
    raw = tomllib.loads(
        (resources.files("speedmpc.scenarios") / "files" / "thesis_car_full_throttle.toml").read_text(encoding="utf-8")
    )
    raw["duration"] = 0.001
    path.write_text(dumps(raw), encoding="utf-8")
    with pytest.raises(ScenarioFileError, match="one plant step"):
        load_scenario(path)


def test_a_closed_loop_week_at_10ms_loads_and_an_open_loop_one_is_refused(tmp_path):
    """A closed-loop run that long is streamed in segments; an open-loop run is held in memory."""
    path = _scenario(tmp_path, duration=604800.0, sample_time=0.01)
    assert load_scenario(path).case.duration == 604800.0
    raw = tomllib.loads(
        (resources.files("speedmpc.scenarios") / "files" / "thesis_car_full_throttle.toml").read_text(encoding="utf-8")
    )
    raw.update(duration=604800.0, sample_time=0.01)
    open_loop = tmp_path / "open.toml"
    open_loop.write_text(dumps(raw), encoding="utf-8")
    with pytest.raises(ScenarioFileError, match="an open-loop run holds at most") as info:
        load_scenario(open_loop)
    assert info.value.field == "duration"


def test_controllers_for_an_open_loop_scenario_are_refused(tmp_path, capsys):
    out = tmp_path / "out"
    line = _assert_one_line(
        capsys, ["run", "thesis_car_full_throttle", "--controllers", "foo,bar", "--out", str(out)], "'kind'"
    )
    assert "'open_loop'" in line and "no controllers" in line and "foo" in line
    assert not out.exists()


# --- start and tuning points the vehicle cannot reach (in range, but physically impossible) -------------------------


START_CASES = [
    ("grade-minus-30-pi", {"road": {"grade": [[0, -30], [1000, -30]]}}, "pi", "-30 % grade"),
    ("grade-minus-30-lpf", {"road": {"grade": [[0, -30], [1000, -30]]}}, "lpf", "-30 % grade"),
    ("payload-1e5-pi", {"payload_kg": 1e5}, "pi", "100000 kg payload"),
    ("payload-1e5-lpf", {"payload_kg": 1e5}, "lpf", "100000 kg payload"),
    ("start-300-lpf", {"initial_speed_kmh": 300.0, "reference": {"speed_kmh": 100.0}}, "lpf", "300"),
    ("start-300-mpc", {"initial_speed_kmh": 300.0, "reference": {"speed_kmh": 100.0}}, "mpc", "300"),
    (
        "grade-30-uphill-200-pi",
        {"road": {"grade": [[0, 30], [1000, 30]]}, "initial_speed_kmh": 200.0, "reference": {"speed_kmh": 200.0}},
        "pi",
        "30 % grade",
    ),
]


@pytest.mark.parametrize("changes, controller, fragment", [c[1:] for c in START_CASES], ids=[c[0] for c in START_CASES])
def test_start_without_a_steady_cruise_is_one_line(tmp_path, capsys, changes, controller, fragment):
    changes = {**changes, "controllers": {controller: {}}}
    path = _scenario(tmp_path, **changes)
    line = _assert_one_line(
        capsys, ["run", path, "--out", str(tmp_path / "out")], path, "'initial_speed_kmh'", "steady cruise", fragment
    )
    assert "start at another speed" in line


def test_unreachable_default_pi_tuning_point_names_the_vehicle(tmp_path, capsys):
    path = _scenario(tmp_path, initial_speed_kmh=0.0, reference={"speed_kmh": 300.0})
    line = _assert_one_line(capsys, ["run", path, "--out", str(tmp_path / "out")], "'vehicle'", "tune_speed_kmh")
    assert "300 km/h" in line and "steady cruise" in line


def test_unreachable_given_pi_tuning_point_names_the_setting(tmp_path, capsys):
    path = _scenario(tmp_path, initial_speed_kmh=0.0, controllers={"pi": {"tune_speed_kmh": 290.0}})
    _assert_one_line(capsys, ["run", path, "--out", str(tmp_path / "out")], "'controllers.pi.tune_speed_kmh'", "290")


def test_mpc_fallback_tuning_point_names_the_vehicle(tmp_path):
    path = _scenario(tmp_path, initial_speed_kmh=0.0, reference={"speed_kmh": 300.0}, controllers={"mpc": {}})
    with pytest.raises(ScenarioFileError) as info:
        run_scenario(load_scenario(path))
    assert info.value.field == "vehicle"


# --- vehicle files: every number has physical bounds ----------------------------------------------------------------


VEHICLE_CASES = [
    ("body.mass", 1e-9),
    ("body.mass", 1e9),
    ("body.frontal_area", 1e6),
    ("body.drag_coefficient", 100.0),
    ("body.rolling_coefficient", 5.0),
    ("body.wheelbase", 1e5),
    ("body.cg_height", 1e3),
    ("tyres.radius", 100.0),
    ("tyres.radius", 1e-9),
    ("tyres.friction_coefficient", 100.0),
    ("tyres.wheel_inertia", 1e9),
    ("driveline.gear_ratios", [1e6, 1.0]),
    ("driveline.final_drive", 1e6),
    ("driveline.efficiency", 1e-9),
    ("driveline.engine_inertia", 1e6),
    ("engine.curve_speeds", [x * 1e4 for x in CAR["engine"]["curve_speeds"]["value"]]),
    ("engine.curve_torques", [x * 1e6 for x in CAR["engine"]["curve_torques"]["value"]]),
    ("engine.reconstructed_from_speed", 1e9),
    ("engine.max_fit_deviation", 1e9),
    ("engine.idle_speed", 1e-9),
    ("engine.cutoff_speed", 1e9),
    ("engine.friction_torque_idle", 1e9),
    ("engine.friction_torque_cutoff", 1e9),
    ("engine.torque_time_constant", 1e-9),
    ("launch.launch_speed", 1e9),
    ("launch.torque_ratio", [x * 1e3 for x in CAR["launch"]["torque_ratio"]["value"]]),
    ("launch.start_gear", 10**6),
    ("shifting.upshift_speed", [1800, 6e6]),
    ("shifting.downshift_speed", [1000, 3.3e6]),
    ("shifting.shift_duration", 1e6),
    ("shifting.min_time_in_gear", 1e9),
    ("brakes.max_force", 1e12),
    ("fuel.lower_heating_value", 1e303),
    ("fuel.lower_heating_value", 1.0),
    ("fuel.density", 1e300),
    ("fuel.density", 1e-9),
    ("fuel.indicated_efficiency", 1e-9),
    ("fuel.idle_fuel_rate", 1e3),
]


def _vehicle(field: str, value) -> dict:
    raw = copy.deepcopy(CAR)
    section, key = field.split(".")
    entry = raw[section][key]
    entry["value"] = value
    entry.pop("range", None)
    if entry.get("basis") == "calibrated":
        entry["basis"] = "assumed"
    return raw


@pytest.mark.parametrize(
    "field, value", VEHICLE_CASES, ids=[f"{f}={v if not isinstance(v, list) else 'list'}" for f, v in VEHICLE_CASES]
)
def test_vehicle_value_beyond_its_physical_bounds_is_refused(tmp_path, field, value):
    path = tmp_path / "v.toml"
    path.write_text(dumps(_vehicle(field, value)), encoding="utf-8")
    with pytest.raises(VehicleFileError) as info:
        load_vehicle(path)
    assert info.value.field == field
    assert info.value.path == str(path)
    assert re.search(r"must (all )?lie in [\[(]", str(info.value)), str(info.value)


def test_every_vehicle_number_documents_both_bounds():
    for section, fields in SCHEMA.items():
        for key, spec in fields.items():
            if spec.kind in ("number", "numbers", "integer"):
                assert re.search(r"[\[(]-?[\d.e+]+, [\d.e+]+\]", spec.allowed_text), (section, key, spec.allowed_text)


@pytest.mark.parametrize("field, value", [("body.mass", 1e-9), ("fuel.density", 1e300), ("tyres.radius", 100.0)])
def test_bad_vehicle_is_blamed_on_the_vehicle_not_the_pi(tmp_path, capsys, field, value):
    (tmp_path / "v.toml").write_text(dumps(_vehicle(field, value)), encoding="utf-8")
    path = _scenario(tmp_path, vehicle="v.toml")
    line = _assert_one_line(capsys, ["run", path, "--out", str(tmp_path / "out")], "'vehicle'", f"'{field}'")
    assert "controllers.pi" not in line


# --- cycle CSV files: strict numbers, UTF-8 -------------------------------------------------------------------------


CSV_CASES = [
    ("underscore", "time_s,speed_kmh\n0,0\n1,8_0\n", "row 3"),
    ("hex", "time_s,speed_kmh\n0,0\n1,0x50\n", "row 3"),
    ("nan", "time_s,speed_kmh\n0,0\n1,nan\n", "row 3"),
    ("inf", "time_s,speed_kmh\n0,0\n1,inf\n", "row 3"),
    ("infinity", "time_s,speed_kmh\n0,0\n1,-Infinity\n", "row 3"),
    ("words", "time_s,speed_kmh\n0,0\n1,eighty\n", "row 3"),
    ("arabic-digits", "time_s,speed_kmh\n0,0\n1,\u0668\u0660\n", "row 3"),
    ("full-width-digits", "time_s,speed_kmh\n0,0\n1,\uff18\uff10\n", "row 3"),
    ("empty-cell", "time_s,speed_kmh\n0,0\n1,\n", "row 3"),
    ("overflow", "time_s,speed_kmh\n0,0\n1,1e999\n", "values"),
    ("speed-1e6", "time_s,speed_kmh\n0,0\n1,1e6\n", "speed_kmh"),
    ("grade-1e3", "time_s,speed_kmh,grade_pct\n0,0,0\n1,10,1e3\n", "grade_pct"),
    ("time-back", "time_s,speed_kmh\n0,0\n1,10\n1,20\n", "row 4"),
    ("one-row", "time_s,speed_kmh\n0,0\n", ""),
    ("no-header", "0,0\n1,10\n", "header"),
    ("empty", "", ""),
]


@pytest.mark.parametrize("text, field", [c[1:] for c in CSV_CASES], ids=[c[0] for c in CSV_CASES])
def test_bad_cycle_csv_is_refused_naming_file_and_field(tmp_path, text, field):
    path = tmp_path / "c.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InputFileError) as info:
        load_cycle_csv(path)
    assert info.value.path == str(path) and info.value.field == field
    assert info.value.kind == "cycle file"


def test_underscore_cycle_value_is_one_cli_line(tmp_path, capsys):
    (tmp_path / "c.csv").write_text("time_s,speed_kmh\n0,0\n1,8_0\n2,0\n", encoding="utf-8")
    path = _scenario(tmp_path, reference={"cycle": "c.csv"}, initial_speed_kmh=0.0)
    _assert_one_line(capsys, ["run", path, "--out", str(tmp_path / "out")], "c.csv", "'row 3'", "'1,8_0'")


# --- bytes and files: UTF-8, devices, pipes, folders ----------------------------------------------------------------


def _latin1_case(tmp_path, kind):
    """A file of ``kind`` with one Latin-1 byte, and the command that reads it."""
    if kind == "cycle":
        (tmp_path / "c.csv").write_bytes(b"time_s,speed_kmh\n0,0\n1,\xe90\n2,0\n")
        return "c.csv", ["run", _scenario(tmp_path, reference={"cycle": "c.csv"}, initial_speed_kmh=0.0)]
    if kind == "scenario":
        path = tmp_path / "s.toml"
        path.write_bytes(dumps(BASE).replace("adversarial", "adversari\xe9l").encode("latin-1"))
        return "s.toml", ["run", str(path)]
    if kind == "vehicle":
        (tmp_path / "v.toml").write_bytes(dumps(CAR).replace("Volvo", "Volv\xf6").encode("latin-1"))
        return "v.toml", ["run", _scenario(tmp_path, vehicle="v.toml")]
    path = tmp_path / "study.toml"
    path.write_bytes(b'description = "\xe9tude"\ncontrollers = ["pi"]\n')
    return "study.toml", ["sweep", str(path)]


@pytest.mark.parametrize("kind", ["cycle", "scenario", "vehicle", "study"])
def test_latin1_byte_is_one_line_with_its_position(tmp_path, capsys, kind):
    name, args = _latin1_case(tmp_path, kind)
    line = _assert_one_line(capsys, [*args, "--out", str(tmp_path / "out")], name, "(the file must be UTF-8)")
    assert re.search(r"byte \d+ \(0x[0-9a-f]{2}\)", line), line


@pytest.mark.parametrize("target", ["/dev/urandom", "/dev/zero", "folder"])
def test_non_regular_scenario_file_is_one_line(tmp_path, capsys, target):
    if target == "folder":
        target = str(tmp_path / "folder.toml")
        os.mkdir(target)
    _assert_one_line(capsys, ["run", target], target, "not a regular file")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
@pytest.mark.parametrize("kind", ["scenario", "cycle"])
def test_fifo_is_refused_without_blocking(tmp_path, capsys, kind):
    fifo = tmp_path / ("pipe.csv" if kind == "cycle" else "pipe.toml")
    os.mkfifo(fifo)  # opening it for reading would block: the file must be refused before
    if kind == "cycle":
        args = ["run", _scenario(tmp_path, reference={"cycle": "pipe.csv"}, initial_speed_kmh=0.0)]
    else:
        args = ["run", str(fifo)]
    _assert_one_line(capsys, args, "pipe.", "not a regular file")


def test_read_input_text_names_the_kind():
    with pytest.raises(InputFileError) as info:
        read_input_text("/dev/null", InputFileError, "cycle file")
    assert info.value.kind == "cycle file" and "/dev/null" in str(info.value)


def test_missing_file_is_still_file_not_found(tmp_path):
    with pytest.raises(ScenarioFileError, match="file not found"):
        load_scenario(tmp_path / "absent.toml")


# --- compare: one folder per scenario -------------------------------------------------------------------------------


@pytest.mark.parametrize("layout", ["two folders", "same file twice"])
def test_compare_refuses_two_scenarios_of_one_name(layout, tmp_path, capsys):
    a = _bundled(tmp_path / "a", file="base.toml")
    b = a if layout == "same file twice" else _bundled(tmp_path / "b", file="base.toml")
    out = tmp_path / "cmp"
    assert main(["compare", "--scenarios", f"{a},{b}", "--out", str(out)]) == 2
    line = _one_line(capsys, "'base'", str(a))
    assert str(b) in line and not out.exists()


@pytest.mark.parametrize(
    "scenarios, message", [(",", "--scenarios"), ("car_steps,,truck_steps", "empty item"), (" ", "--scenarios"),
                           ("thesis_car_ranged", "open-loop")],
)  # fmt: skip
def test_compare_with_an_ill_formed_scenario_list(scenarios, message, tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", "--scenarios", scenarios, "--out", str(out)]) == 2
    _one_line(capsys, message)
    assert not out.exists()


# --- unusable --out -------------------------------------------------------------------------------------------------


def _file(tmp_path):
    (tmp_path / "a_file").write_text("precious\n")
    return tmp_path / "a_file"


def _inside_a_file(tmp_path):
    return _file(tmp_path) / "out"


def _long_name(tmp_path):
    return tmp_path / ("x" * 5000)


def _long_path(tmp_path):
    return tmp_path.joinpath(*["d" * 200] * 30)


def _proc(tmp_path):
    return Path("/proc/self/speedmpc_out")


OUTS = [_file, _inside_a_file, _long_name, _long_path, _proc]


@pytest.mark.parametrize("make", OUTS, ids=lambda f: f.__name__.lstrip("_"))
@pytest.mark.parametrize("command", ["run", "compare", "validate", "export-c"])
def test_an_unusable_out_gets_one_line_and_nothing_half_written(command, make, short, tmp_path, capsys):
    out = make(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(_command(command, short, out)) == 2
    line = _one_line(capsys)
    assert len(line) < 400
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    if (tmp_path / "a_file").exists():
        assert (tmp_path / "a_file").read_text() == "precious\n"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
@pytest.mark.parametrize("inside", [False, True])
def test_a_read_only_folder_gets_one_line(inside, short, tmp_path, capsys):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        out = folder / "out" if inside else folder
        assert main(_command("run", short, out)) == 2
        _one_line(capsys, "cannot write there")
        assert not list(folder.iterdir())
    finally:
        folder.chmod(0o755)


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o027, 0o640), (0o002, 0o664)])
def test_output_files_honour_the_umask(umask, mode, short, tmp_path):
    previous = os.umask(umask)
    try:
        out = tmp_path / "out"
        assert main(["run", str(short), "--controllers", "pi", "--out", str(out)]) == 0
    finally:
        os.umask(previous)
    for path in out.iterdir():
        assert path.stat().st_mode & 0o777 == mode, path


# --- ill-formed lists -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "params, fit, message",
    [(",", "top speed", "--params"), ("body.mass", ",", "--fit"), (" , ", "top speed", "--params"),
     ("a,,b", "top speed", "empty item"), ("shifting.shift_duration", "top speed,", "empty item"),
     ("shifting.shift_duration,shifting.shift_duration", "top speed", "twice"), ("", "top speed", "--params")],
)  # fmt: skip
def test_calibrate_with_an_ill_formed_list(params, fit, message, capsys):
    assert main(["calibrate", "car", "--class", "car", "--params", params, "--fit", fit]) == 2
    _one_line(capsys, message)


@pytest.mark.parametrize("controllers, message", [(",", "--controllers"), (" ", "--controllers"),
                                                  ("pi,,lpf", "empty item"), ("pi,pi", "twice")])  # fmt: skip
@pytest.mark.parametrize("command", ["run", "compare"])
def test_controllers_with_an_ill_formed_list(command, controllers, message, short, tmp_path, capsys):
    out = tmp_path / "out"
    args = _command(command, short, out)
    args[args.index("--controllers") + 1] = controllers
    assert main(args) == 2
    _one_line(capsys, message)
    assert not out.exists()


# --- sweeps: schedulers, workers, study paths -----------------------------------------------------------------------


def test_a_dead_scheduler_is_one_line(tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr(runner, "CONNECT_TIMEOUT_S", 1)
    study = _write(tmp_path / "study.toml", TWO_RUNS.format(scenario="car_hill"))
    status, _, err = _sweep(capsys, study, "--out", tmp_path / "out", "--scheduler", "tcp://127.0.0.1:1")
    line = _error_line(err)
    assert status == 2 and "tcp://127.0.0.1:1" in line and "cannot connect" in line


@pytest.mark.parametrize("scheduler", ["not-an-address", "tcp://127.0.0.1:notaport", "udp://127.0.0.1:9"])
def test_a_malformed_scheduler_address_is_one_line(tmp_path, capsys, monkeypatch, scheduler):
    pytest.importorskip("distributed")
    monkeypatch.setattr(runner, "CONNECT_TIMEOUT_S", 1)
    study = _write(tmp_path / "study.toml", TWO_RUNS.format(scenario="car_hill"))
    status, _, err = _sweep(capsys, study, "--out", tmp_path / "out", "--scheduler", scheduler)
    assert status == 2 and scheduler in _error_line(err)


@pytest.mark.parametrize("workers", ["0", "-1", str(MAX_WORKERS + 1), "10000"])
def test_a_bad_number_of_workers_is_one_line(tmp_path, capsys, workers):
    study = _write(tmp_path / "study.toml", TWO_RUNS.format(scenario="car_hill"))
    status, _, err = _sweep(capsys, study, "--out", tmp_path / "out", "--workers", workers)
    line = _error_line(err)
    assert status == 2 and f"--workers {workers}" in line and f"[1, {MAX_WORKERS}]" in line
    assert not (tmp_path / "out").exists()


def test_a_study_path_that_is_a_folder_is_one_line(tmp_path, capsys):
    (tmp_path / "study.toml").mkdir()
    status, _, err = _sweep(capsys, tmp_path / "study.toml", "--out", tmp_path / "out")
    assert status == 2 and "study.toml" in _error_line(err)


@pytest.mark.parametrize("kind", ["fifo", "urandom"])
def test_a_study_path_that_never_ends_is_one_line(tmp_path, kind):
    if kind == "fifo":
        path = tmp_path / "study.toml"
        os.mkfifo(path)
    else:
        path = Path("/dev/urandom")
        if not path.exists():
            pytest.skip("no /dev/urandom")
    result = subprocess.run([*SWEEP, str(path), "--out", str(tmp_path / "out")],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and str(path) in _error_line(result.stderr)


# --- nothing raises anything but SpeedmpcError ----------------------------------------------------------------------


def test_no_refused_case_raises_anything_else(tmp_path):
    """Every refusal above, through the loaders, is a SpeedmpcError and nothing else."""
    calls = []
    for i, (_, changes, _, _) in enumerate(SCENARIO_CASES):
        path = _scenario(tmp_path, f"s{i}.toml", **changes)
        calls.append(lambda p=path: _check_tables(p))
    for i, (field, value) in enumerate(VEHICLE_CASES):
        path = tmp_path / f"v{i}.toml"
        path.write_text(dumps(_vehicle(field, value)), encoding="utf-8")
        calls.append(lambda p=path: load_vehicle(p))
    for i, (_, text, _) in enumerate(CSV_CASES):
        path = tmp_path / f"c{i}.csv"
        path.write_text(text, encoding="utf-8")
        calls.append(lambda p=path: load_cycle_csv(p))
    for call in calls:
        try:
            call()
        except SpeedmpcError as exc:
            assert "\n" not in str(exc)
        except Exception as exc:  # noqa: BLE001 - the point of the test
            pytest.fail(f"{type(exc).__name__} instead of a SpeedmpcError: {exc}")
        else:
            pytest.fail("a refused case was accepted")


# === 4. unbounded sizes =============================================================================================


def test_cycle_repeated_beyond_the_sample_limit_is_refused(tmp_path):
    rows = "\n".join(f"{t},{10 + t % 5}" for t in range(20001))
    (tmp_path / "long.csv").write_text("time_s,speed_kmh\n" + rows + "\n", encoding="utf-8")
    path = _scenario(tmp_path, reference={"cycle": "long.csv", "repeat": 1000}, duration=100.0)
    with pytest.raises(ScenarioFileError) as info:
        load_scenario(path)
    assert info.value.field == "reference.repeat" and "at most" in str(info.value)


@pytest.mark.parametrize("kind", ["cycle", "scenario"])
def test_file_over_the_size_limit_is_refused_before_reading(tmp_path, kind):
    path = tmp_path / ("big.csv" if kind == "cycle" else "big.toml")
    with open(path, "wb") as handle:  # sparse: the size is checked, not the content read
        handle.truncate(MAX_INPUT_BYTES + 1)
    with pytest.raises(InputFileError, match="must be at most 10485760 bytes") as info:
        load_cycle_csv(path) if kind == "cycle" else load_scenario(path)
    assert info.value.path == str(path)


def test_file_at_the_size_limit_is_read(tmp_path):
    path = tmp_path / "edge.toml"
    text = 'description = "x"\n'
    path.write_text(text + "#" * (MAX_INPUT_BYTES - len(text) - 1) + "\n", encoding="utf-8")
    assert read_toml(path, InputFileError) == {"description": "x"}


def test_horizon_bound_is_documented_and_enforced():
    assert MPCSettings(horizon=MAX_HORIZON).horizon == MAX_HORIZON
    with pytest.raises(SettingError) as info:
        MPCSettings(horizon=MAX_HORIZON + 1)
    assert info.value.field == "horizon" and "[1, 500]" in str(info.value)


def test_study_with_a_huge_horizon_is_reported(tmp_path, capsys):
    path = tmp_path / "study.toml"
    path.write_text(
        'description = "x"\ncontrollers = ["mpc"]\nduration = 10.0\n[[part]]\nscenario = "car_steps"\n'
        'grid = { "mpc.horizon" = [100000000] }\n',
        encoding="utf-8",
    )
    _assert_one_line(
        capsys, ["sweep", str(path), "--out", str(tmp_path / "out")], "study.toml", "controllers.mpc.horizon", "500"
    )


def test_study_loader_alone_accepts_only_what_the_settings_accept(tmp_path):
    from speedmpc.mpc.controllers.registry import check_controller_tables

    path = tmp_path / "study.toml"
    path.write_text(
        'description = "x"\ncontrollers = ["mpc"]\n[[part]]\nscenario = "car_steps"\n'
        'grid = { "mpc.horizon" = [10, 501] }\n',
        encoding="utf-8",
    )
    with pytest.raises(SpeedmpcError, match=r"horizon.*\[1, 500\]"):
        load_study(path, check_scenario=check_controller_tables)


@pytest.mark.parametrize("duration", [1e12, 604800.0 * 2])
def test_closed_loop_refuses_too_many_samples_before_allocating(car, duration):
    case = DrivingCase(duration=duration, speed_ref=Profile.constant(0.0))
    controller = PIController(car, PISettings(kp=1.0, ti=1.0, sample_time=0.01))
    with pytest.raises(SettingError) as info:
        ClosedLoop(car, controller, case)
    assert info.value.field == "duration" and f"{MAX_SAMPLES:,}" in str(info.value) and "0.01" in str(info.value)


@pytest.mark.parametrize("duration", ["1e12", "inf", "nan", "0", "-5", "604801"])
def test_sumo_duration_is_bounded(capsys, duration):
    _assert_one_line(capsys, ["sumo", "car_steps", f"--duration={duration}"], "--duration", "at most 604800")


# === 5. signals =====================================================================================================


# --- run and compare ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("command", ["run", "compare"])
def test_a_signal_stops_a_long_run_promptly(command, signum, status, tmp_path):
    path = _bundled(tmp_path, "car_steps", duration=5000.0, sample_time=0.01)
    out = tmp_path / "out"
    args = _command(command, path, out)
    args[args.index("--controllers") + 1] = "pi"
    process = subprocess.Popen(
        [*CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path, start_new_session=True
    )
    try:
        started = ""
        while " pi " not in started and process.poll() is None:
            started = process.stderr.readline()  # the progress bar: the run has started
        assert " pi " in started, started
        time.sleep(0.3)
        process.send_signal(signum)
        sent = time.monotonic()
        _, err = process.communicate(timeout=30)
        elapsed = time.monotonic() - sent
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == status, err
    assert elapsed < 5.0  # (within a second on an idle machine)
    _error_line(err, "files already written are complete")
    leftovers = [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]
    assert not leftovers and not [p for p in out.rglob("*") if p.is_file() and p.name != MANIFEST]
    assert _wait_until(lambda: not _group(process.pid), 3.0), _group(process.pid)  # no process left


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("delay", [0.3, 1.0])
def test_a_signal_while_the_command_starts_gets_one_line(signum, status, delay, short, tmp_path):
    command = [*CLI, *_command("run", short, tmp_path / "out")]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    time.sleep(delay)
    process.send_signal(signum)
    _, err = process.communicate(timeout=60)
    assert process.returncode == status, err
    assert "Traceback" not in err and len([x for x in err.splitlines() if x.startswith("speedmpc:")]) == 1, err
    assert not (tmp_path / "out").exists() or not [p for p in (tmp_path / "out").iterdir() if p.name != MANIFEST]


def test_a_signal_turned_into_a_native_error_still_stops_the_run(short, tmp_path, monkeypatch, capsys):
    """Native code may turn the KeyboardInterrupt of a SIGINT into its own error (a failed plant step)."""
    from speedmpc.mpc.cli import signals

    original = Plant.advance
    calls = {"n": 0}

    def advance(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            signals._received.append(signal.SIGINT)  # the handler ran; the exception was swallowed
            run = original(self, *args, **kwargs)
            return dataclasses.replace(run, status="failed", message="integration failed: KeyboardInterrupt")
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Plant, "advance", advance)
    out = tmp_path / "out"
    assert main(["run", str(short), "--controllers", "pi,lpf", "--out", str(out)]) == 130
    _one_line(capsys, "interrupted", prefix="speedmpc: interrupted")
    assert not out.exists() or not [p for p in out.iterdir() if p.name != MANIFEST]


def test_help_of_run_and_compare_names_the_exit_statuses(capsys):
    for command in ("run", "compare"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        out = capsys.readouterr().out
        assert "Exit status 1" in out and "earlier output" in out


# --- sweep ----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("signum, to_group, status", [
    (signal.SIGINT, True, 130),  # Ctrl-C in a terminal: the whole foreground group
    pytest.param(signal.SIGINT, False, 130, marks=pytest.mark.slow),
    (signal.SIGTERM, False, 143),  # kill PID
    pytest.param(signal.SIGTERM, True, 143, marks=pytest.mark.slow),  # a service manager stopping the group
])
def test_a_signal_stops_the_sweep_and_its_workers(tmp_path, signum, to_group, status):
    study = _write(tmp_path / "study.toml", SIXTEEN_RUNS)
    out = tmp_path / "out"
    process = subprocess.Popen([*SWEEP, str(study), "--out", str(out), "--workers", "2"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(out.glob("runs/*.json")):
        time.sleep(0.02)
    workers = _workers(process.pid)
    assert len(workers) == 2
    sent = time.monotonic()
    if to_group:
        os.killpg(process.pid, signum)
    else:
        process.send_signal(signum)
    _, err = process.communicate(timeout=30)
    assert time.monotonic() - sent < 2.0  # within a second, plus the interpreter's exit on a loaded machine
    assert process.returncode == status
    line = _error_line(err)
    assert signal.Signals(signum).name in line and "next invocation" in line
    # every process of the group, the workers and any helper of theirs, is gone within 3 s (a
    # process still releasing its memory counts as alive until it is gone)
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline and (_alive(workers) or _group(process.pid)):
        time.sleep(0.05)
    assert _alive(workers) == [] and _group(process.pid) == []
    assert not list(out.rglob("*.tmp"))
    opened = ResultsStore(out, "study", load_study(study).runs)
    assert opened.damaged == {} and not opened.manifest_damaged and 0 < len(opened.pending()) < 16
    opened.close()


@pytest.mark.slow
def test_workers_end_when_the_sweep_is_killed(tmp_path):
    study = _write(tmp_path / "study.toml", SIXTEEN_RUNS.replace("duration = 4.0", "duration = 30.0"))
    out = tmp_path / "out"
    process = subprocess.Popen([*SWEEP, str(study), "--out", str(out), "--workers", "2"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(out.glob("runs/*.json")):  # the workers are running runs
        time.sleep(0.05)
    workers = _workers(process.pid)
    process.kill()  # SIGKILL to the sweep alone: no handler runs, the workers notice their parent is gone
    process.wait()
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and _alive(workers):
        time.sleep(0.05)
    assert _alive(workers) == []


def _start_sweep(tmp_path, console_script: bool, stderr=subprocess.DEVNULL) -> tuple[subprocess.Popen, Path]:
    """``speedmpc sweep`` of :data:`SIXTEEN_RUNS` with two workers, in a new process group; its store folder."""
    study = _write(tmp_path / "study.toml", SIXTEEN_RUNS)
    out = tmp_path / "out"
    command = [str(Path(sys.executable).with_name("speedmpc")), "sweep"] if console_script else SWEEP
    process = subprocess.Popen(
        [*command, str(study), "--out", str(out), "--workers", "2"],
        stdout=subprocess.DEVNULL,
        stderr=stderr,
        text=True,
        start_new_session=True,
        env={**os.environ, CACHE_ENV: str(tmp_path / "cache")},
    )
    return process, out


def _when(process, moment, out: Path) -> None:
    """Wait until the sweep's two workers exist, then ``moment`` seconds more (``"running"``: a run is stored)."""
    assert _wait_until(lambda: len(_workers(process.pid)) == 2 or process.poll() is not None, 120, 0.002)
    assert process.poll() is None
    if moment == "running":
        assert _wait_until(lambda: list(out.glob("runs/*.json")), 120)
    else:
        time.sleep(moment)


@pytest.mark.parametrize("console_script, moment", [
    (True, 0.0),  # the workers were just spawned: they are still starting Python
    (True, 0.1),
    (False, 0.3),
    (True, 0.5),
    (True, "running"),
], ids=["script-at-once", "script-0.1s", "module-0.3s", "script-0.5s", "script-running"])  # fmt: skip
def test_no_worker_outlives_a_killed_sweep(tmp_path, console_script, moment):
    process, out = _start_sweep(tmp_path, console_script)
    try:
        _when(process, moment, out)
        process.kill()  # SIGKILL: no handler of the sweep runs
        process.wait()
        killed = time.monotonic()
        assert _wait_until(lambda: not _group(process.pid), 3.0), _group(process.pid)
        assert time.monotonic() - killed < 2.0
    finally:
        _kill(_group(process.pid))
    ResultsStore(out, "study", load_study(tmp_path / "study.toml").runs).close()  # removes what it left
    assert _temporaries(tmp_path) == []  # nothing the next run would not clean


@pytest.mark.parametrize("moment", [0.0, 0.3])
def test_sigterm_while_the_workers_start_is_one_line_and_no_worker(tmp_path, moment):
    process, out = _start_sweep(tmp_path, console_script=True, stderr=subprocess.PIPE)
    try:
        _when(process, moment, out)
        process.send_signal(signal.SIGTERM)
        _, err = process.communicate(timeout=30)
        assert process.returncode == 143
        assert "SIGTERM" in _error_line(err, "next invocation")
        assert _wait_until(lambda: not _group(process.pid), 3.0), _group(process.pid)
    finally:
        _kill(_group(process.pid))
    assert _temporaries(tmp_path) == []


WORKER_IN_A_RUN = """
import os, sys, tempfile, time
from speedmpc.mpc.sweeps import worker

def run(folder):
    with tempfile.NamedTemporaryFile(dir=folder, prefix=".series.csv.", suffix=".tmp"):
        with tempfile.TemporaryDirectory(dir=folder):
            print(os.getpid(), flush=True)
            time.sleep(60)

worker.start(os.getppid())
worker.call(run, sys.argv[1])
"""
PARENT_OF_A_WORKER = "import subprocess, sys, time; subprocess.Popen(sys.argv[1:]); time.sleep(60)"


@pytest.mark.parametrize("end", ["parent killed", "terminated"])
def test_a_worker_ends_mid_run_removing_what_the_run_created(tmp_path, end):
    worker = [sys.executable, "-c", WORKER_IN_A_RUN, str(tmp_path)]
    parent = subprocess.Popen([sys.executable, "-c", PARENT_OF_A_WORKER, *worker], stdout=subprocess.PIPE, text=True)
    try:
        pid = int(parent.stdout.readline())
        assert len(_temporaries(tmp_path)) == 2  # the run's temporary file and folder
        if end == "parent killed":
            parent.kill()
        else:
            os.kill(pid, signal.SIGTERM)  # as the sweep stops its workers
        ended = time.monotonic()
        assert _wait_until(lambda: not _alive([pid]), 3.0)
        assert time.monotonic() - ended < 1.5
    finally:
        _kill([*_children(parent.pid), parent.pid])
        parent.wait()
    assert _temporaries(tmp_path) == []

