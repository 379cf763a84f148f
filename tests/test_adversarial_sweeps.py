"""Adversarial sweeps: stale keys, damaged stores, concurrent writers, signals, dead schedulers, bad arguments.

Every case ends in a correct result or one line ``speedmpc: error: ...`` (exit 2), never a
traceback, never a stale result, never a process or a temporary file left behind.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from speedmpc.mpc.cli import main
from speedmpc.mpc.sweeps import runner, store
from speedmpc.mpc.sweeps.runner import MAX_WORKERS, run_sweep
from speedmpc.mpc.sweeps.store import LOCK, ResultsStore, StoreLockedError, acquire_lock, release_lock
from speedmpc.scenarios.study import load_study

pytestmark = [
    pytest.mark.filterwarnings("ignore:stability_margins:UserWarning"),
    pytest.mark.filterwarnings("ignore:Badly conditioned filter coefficients"),
]

REPO = Path(__file__).resolve().parents[1]
CAR = (REPO / "models" / "vehicles" / "car.toml").read_text(encoding="utf-8")
HILL = (REPO / "scenarios" / "files" / "car_hill.toml").read_text(encoding="utf-8")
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
COMMAND = [sys.executable, "-m", "speedmpc.mpc.cli", "sweep"]


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def _one_error_line(err: str) -> str:
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.startswith("speedmpc:")]
    assert len(lines) == 1, err
    return lines[0]


def _sweep(capsys, *args) -> tuple[int, str, str]:
    status = main(["sweep", *map(str, args)])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    return status, captured.out, captured.err


def _heavier(text: str, factor: float) -> str:
    heavier = text.replace("mass = { value = 1645.0,", f"mass = {{ value = {1645.0 * factor},")
    assert heavier != text, "the car's mass line changed: update this test"
    return heavier


# --- 1. keys cover the content of every file a run reads -----------------------------------------------------


def _own_files(tmp_path, cycle: bool = False) -> Path:
    """A study whose base scenario reads a vehicle file (and a cycle CSV) of tmp_path."""
    _write(tmp_path / "vehicles" / "mine.toml", CAR)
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
        _write(vehicle, _heavier(CAR, 2.0))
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
    _write(tmp_path / "light.toml", CAR)
    _write(tmp_path / "heavy.toml", _heavier(CAR, 1.5))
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
    _write(tmp_path / "heavy.toml", _heavier(CAR, 2.0))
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


# --- 2. damaged records, series and manifests are rerun, never a traceback -----------------------------------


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
        assert status == 2 and str(folder) in _one_error_line(err) and folder.is_dir()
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


# --- 3. one writer per store --------------------------------------------------------------------------------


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
        line = _one_error_line(err)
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
    first = subprocess.Popen([*COMMAND, str(study), "--out", str(out), "--workers", "1"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / "manifest.json").exists():
        time.sleep(0.02)
    second = subprocess.run([*COMMAND, str(study), "--out", str(out), "--workers", "1"],
                            capture_output=True, text=True, timeout=120)
    printed, _ = first.communicate(timeout=120)
    assert first.returncode == 0 and "16 runs: 0 already finished (skipped), 16 finished now" in printed
    assert second.returncode == 2
    line = _one_error_line(second.stderr)
    assert str(out) in line and f"process {first.pid}" in line


# --- 4. signals: stop within a second, complete files only, no process left -----------------------------------


def _descendants(pid):
    psutil = pytest.importorskip("psutil")
    return psutil.Process(pid).children(recursive=True)


def _alive(processes):
    psutil = pytest.importorskip("psutil")
    alive = []
    for process in processes:
        try:
            if process.status() != psutil.STATUS_ZOMBIE:
                alive.append(process.pid)
        except psutil.NoSuchProcess:
            pass
    return alive


@pytest.mark.parametrize("signum, to_group, status", [
    (signal.SIGINT, True, 130),  # Ctrl-C in a terminal: the whole foreground group
    pytest.param(signal.SIGINT, False, 130, marks=pytest.mark.slow),
    (signal.SIGTERM, False, 143),  # kill PID
    pytest.param(signal.SIGTERM, True, 143, marks=pytest.mark.slow),  # a service manager stopping the group
])
def test_a_signal_stops_the_sweep_and_its_workers(tmp_path, signum, to_group, status):
    study = _write(tmp_path / "study.toml", SIXTEEN_RUNS)
    out = tmp_path / "out"
    process = subprocess.Popen([*COMMAND, str(study), "--out", str(out), "--workers", "2"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(out.glob("runs/*.json")):
        time.sleep(0.02)
    workers = _descendants(process.pid)
    assert len(workers) >= 2
    sent = time.monotonic()
    if to_group:
        os.killpg(process.pid, signum)
    else:
        process.send_signal(signum)
    _, err = process.communicate(timeout=30)
    assert time.monotonic() - sent < 2.0  # within a second, plus the interpreter's exit on a loaded machine
    assert process.returncode == status
    line = _one_error_line(err)
    assert signal.Signals(signum).name in line and "next invocation" in line
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline and _alive(workers):
        time.sleep(0.05)
    assert _alive(workers) == []
    assert not list(out.rglob("*.tmp"))
    opened = ResultsStore(out, "study", load_study(study).runs)
    assert opened.damaged == {} and not opened.manifest_damaged and 0 < len(opened.pending()) < 16
    opened.close()


@pytest.mark.slow
def test_workers_end_when_the_sweep_is_killed(tmp_path):
    study = _write(tmp_path / "study.toml", SIXTEEN_RUNS.replace("duration = 4.0", "duration = 30.0"))
    out = tmp_path / "out"
    process = subprocess.Popen([*COMMAND, str(study), "--out", str(out), "--workers", "2"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(out.glob("runs/*.json")):  # the workers are running runs
        time.sleep(0.05)
    workers = _descendants(process.pid)
    process.kill()  # SIGKILL to the sweep alone: no handler runs, the workers notice their parent is gone
    process.wait()
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and _alive(workers):
        time.sleep(0.05)
    assert _alive(workers) == []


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


# --- 5. schedulers and store folders that cannot be used ----------------------------------------------------


def test_a_dead_scheduler_is_one_line(tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr(runner, "CONNECT_TIMEOUT_S", 1)
    study = _write(tmp_path / "study.toml", TWO_RUNS.format(scenario="car_hill"))
    status, _, err = _sweep(capsys, study, "--out", tmp_path / "out", "--scheduler", "tcp://127.0.0.1:1")
    line = _one_error_line(err)
    assert status == 2 and "tcp://127.0.0.1:1" in line and "cannot connect" in line


@pytest.mark.parametrize("scheduler", ["not-an-address", "tcp://127.0.0.1:notaport", "udp://127.0.0.1:9"])
def test_a_malformed_scheduler_address_is_one_line(tmp_path, capsys, monkeypatch, scheduler):
    pytest.importorskip("distributed")
    monkeypatch.setattr(runner, "CONNECT_TIMEOUT_S", 1)
    study = _write(tmp_path / "study.toml", TWO_RUNS.format(scenario="car_hill"))
    status, _, err = _sweep(capsys, study, "--out", tmp_path / "out", "--scheduler", scheduler)
    assert status == 2 and scheduler in _one_error_line(err)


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
    line = _one_error_line(err)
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
    assert status == 2 and str(out) in _one_error_line(err)


# --- 6. bad arguments and study paths ----------------------------------------------------------------------


@pytest.mark.parametrize("workers", ["0", "-1", str(MAX_WORKERS + 1), "10000"])
def test_a_bad_number_of_workers_is_one_line(tmp_path, capsys, workers):
    study = _write(tmp_path / "study.toml", TWO_RUNS.format(scenario="car_hill"))
    status, _, err = _sweep(capsys, study, "--out", tmp_path / "out", "--workers", workers)
    line = _one_error_line(err)
    assert status == 2 and f"--workers {workers}" in line and f"[1, {MAX_WORKERS}]" in line
    assert not (tmp_path / "out").exists()


def test_a_study_path_that_is_a_folder_is_one_line(tmp_path, capsys):
    (tmp_path / "study.toml").mkdir()
    status, _, err = _sweep(capsys, tmp_path / "study.toml", "--out", tmp_path / "out")
    assert status == 2 and "study.toml" in _one_error_line(err)


@pytest.mark.parametrize("kind", ["fifo", "urandom"])
def test_a_study_path_that_never_ends_is_one_line(tmp_path, kind):
    if kind == "fifo":
        path = tmp_path / "study.toml"
        os.mkfifo(path)
    else:
        path = Path("/dev/urandom")
        if not path.exists():
            pytest.skip("no /dev/urandom")
    result = subprocess.run([*COMMAND, str(path), "--out", str(tmp_path / "out")],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and str(path) in _one_error_line(result.stderr)
