"""Output folders, failed runs, signals and CLI lists: nothing of a user's lost, no silent wrong result, one line.

Every command that writes a folder (``run``, ``compare``, ``validate``, ``export-c``, ``sumo``)
refuses one holding anything it did not write there itself, replaces only its own previous
files (removing those it no longer writes), and cleans the temporary files of a killed run.
A failed run is marked ``failed`` with no metrics and exit status 1; SIGINT and SIGTERM stop a
run promptly with exit status 130 / 143 and one line; ill-formed lists get one line.
"""

import csv
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from speedmpc.models.simulate import Plant
from speedmpc.mpc.atomic import MANIFEST, OutputFolder, write_text
from speedmpc.mpc.cli import main
from speedmpc.mpc.simulation.metrics import METRIC_NAMES, compute_metrics, reported_metrics
from speedmpc.scenarios.scenario import dumps

ROOT = Path(__file__).resolve().parents[1]


def _scenario(folder: Path, name: str = "car_steps", duration: float = 1.0, file: str | None = None, **extra) -> Path:
    """A copy of a bundled scenario cut to ``duration`` seconds, written to ``folder``."""
    text = (resources.files("speedmpc.scenarios") / "files" / f"{name}.toml").read_text(encoding="utf-8")
    raw = tomllib.loads(text)
    raw["duration"] = duration
    raw.update(extra)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / (file or f"short_{name}.toml")
    path.write_text(dumps(raw), encoding="utf-8")
    return path


def _one_line(capsys, *fragments, prefix="speedmpc: error: "):
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("speedmpc:")]
    assert len(lines) == 1 and lines[0].startswith(prefix) and "Traceback" not in err, err
    for fragment in fragments:
        assert fragment in lines[0], err
    return lines[0]


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _read_csv(path: Path) -> list[dict]:
    with path.open(newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    return _scenario(tmp_path_factory.mktemp("scenarios"))


def _command(name: str, scenario: Path, out: Path) -> list[str]:
    return {
        "run": ["run", str(scenario), "--controllers", "pi", "--out", str(out)],
        "compare": ["compare", "--scenarios", str(scenario), "--controllers", "pi", "--out", str(out)],
        "validate": ["validate", "--out", str(out)],
        "export-c": ["export-c", str(scenario), "--out", str(out)],
        "sumo": ["sumo", str(scenario), "--controller", "pi", "--out", str(out)],
    }[name]


COMMANDS = ["run", "compare", "validate", "export-c", "sumo"]


# --------------------------------------------------------------------------- folders with a user's content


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


# --------------------------------------------------------------------------- reruns into the same folder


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
    a = _scenario(tmp_path / "s", "car_steps", file="one.toml")
    b = _scenario(tmp_path / "s", "truck_steps", file="two.toml")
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


# --------------------------------------------------------------------------- compare: one folder per scenario


@pytest.mark.parametrize("layout", ["two folders", "same file twice"])
def test_compare_refuses_two_scenarios_of_one_name(layout, tmp_path, capsys):
    a = _scenario(tmp_path / "a", file="base.toml")
    b = a if layout == "same file twice" else _scenario(tmp_path / "b", file="base.toml")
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


# --------------------------------------------------------------------------- failed runs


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


# --------------------------------------------------------------------------- unusable --out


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


# --------------------------------------------------------------------------- ill-formed lists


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


# --------------------------------------------------------------------------- signals


def _children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("command", ["run", "compare"])
def test_a_signal_stops_a_long_run_promptly(command, signum, status, tmp_path):
    path = _scenario(tmp_path, "car_steps", duration=5000.0, sample_time=0.01)
    out = tmp_path / "out"
    args = _command(command, path, out)
    args[args.index("--controllers") + 1] = "pi"
    process = subprocess.Popen(
        [sys.executable, "-m", "speedmpc.mpc.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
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
    lines = [line for line in err.splitlines() if line.startswith("speedmpc:")]
    assert len(lines) == 1 and "files already written are complete" in lines[0], err
    assert "Traceback" not in err
    leftovers = [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]
    assert not leftovers and not [p for p in out.rglob("*") if p.is_file() and p.name != MANIFEST]
    assert not _children(process.pid)


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("delay", [0.3, 1.0])
def test_a_signal_while_the_command_starts_gets_one_line(signum, status, delay, short, tmp_path):
    command = [sys.executable, "-m", "speedmpc.mpc.cli", *_command("run", short, tmp_path / "out")]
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
