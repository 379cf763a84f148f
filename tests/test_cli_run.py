"""``speedmpc list/run/compare`` end to end, their help texts, and interrupted runs leaving complete files."""

import csv
import json
import shutil
import tomllib
from importlib import resources
from pathlib import Path

import matplotlib.figure
import pytest

from speedmpc.models.vehicle_file import bundled_vehicle_names
from speedmpc.mpc.atomic import MANIFEST, atomic_path, save_figure, write_text
from speedmpc.mpc.cli import main
from speedmpc.mpc.cli.progress import ProgressBar
from speedmpc.mpc.reporting.runs import write_compare
from speedmpc.mpc.simulation.closed_loop import SERIES_COLUMNS
from speedmpc.mpc.simulation.metrics import METRIC_NAMES
from speedmpc.mpc.simulation.scenario_run import run_scenario
from speedmpc.scenarios.scenario import bundled_scenario_names, dumps, load_scenario

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_END = b"IEND\xaeB`\x82"
FIGURES = ["speed.png", "acceleration.png", "throttle_brake.png", "gear.png", "engine_speed.png"]
RUN_FILES = {"mpc.csv", "pi.csv", "lpf.csv", "metrics.csv", "metrics.json", "summary.md", *FIGURES, MANIFEST}


def _short_scenario(folder: Path, name: str, duration: float = 3.0) -> Path:
    """A copy of a bundled scenario cut to ``duration`` seconds, as a file in ``folder``."""
    text = (resources.files("speedmpc.scenarios") / "files" / f"{name}.toml").read_text(encoding="utf-8")
    raw = tomllib.loads(text)
    raw["duration"] = duration
    path = folder / f"short_{name}.toml"
    path.write_text(dumps(raw), encoding="utf-8")
    return path


def _read_csv(path: Path) -> list[list[str]]:
    with path.open(newline="", encoding="utf-8") as handle:
        return list(csv.reader(handle))


def _assert_complete(path: Path) -> None:
    """A result file that a reader can use: CSV rectangular and numeric, JSON loads, PNG whole."""
    if path.suffix == ".csv":
        rows = _read_csv(path)
        assert len(rows) >= 2, path
        assert all(len(row) == len(rows[0]) for row in rows), path
        first = 1 if rows[0][0] == "controller" or rows[0][0] == "scenario" else 0
        for row in rows[1:]:
            for cell in row[first:]:
                if cell and not cell.isalpha() and "_" not in cell:
                    float(cell)
    elif path.suffix == ".json":
        json.loads(path.read_text(encoding="utf-8"))
    elif path.suffix == ".png":
        data = path.read_bytes()
        assert data.startswith(PNG_SIGNATURE) and data.endswith(PNG_END), path
    elif path.name == MANIFEST:
        assert json.loads(path.read_text(encoding="utf-8"))["files"], path
    elif path.suffix == ".md":
        assert path.read_text(encoding="utf-8").endswith("\n"), path
    else:
        raise AssertionError(f"unexpected file {path}")


def _assert_no_leftovers(folder: Path) -> None:
    names = [p.name for p in folder.rglob("*")]
    assert not [n for n in names if n.endswith(".tmp") or (n.startswith(".") and n != MANIFEST)], names


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """One ``speedmpc run`` of a 3-s car_steps scenario: (scenario path, output folder, exit status)."""
    folder = tmp_path_factory.mktemp("run")
    path = _short_scenario(folder, "car_steps")
    out = folder / "out"
    status = main(["run", str(path), "--out", str(out)])
    return path, out, status


# --------------------------------------------------------------------------- list


def test_list_prints_every_bundled_scenario_and_vehicle(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "Scenarios:" in out and "Vehicles:" in out
    words = {line.split()[0] for line in out.splitlines() if line.startswith("  ")}
    assert set(bundled_scenario_names()) <= words
    assert set(bundled_vehicle_names()) <= words
    for name in bundled_scenario_names():
        assert load_scenario(name).description in out


# --------------------------------------------------------------------------- run (closed loop)


def test_run_writes_every_output(short_run, capsys):
    path, out, status = short_run
    assert status == 0
    assert {p.name for p in out.iterdir()} == RUN_FILES
    for file in out.iterdir():
        _assert_complete(file)


def test_run_metrics_files(short_run):
    _, out, _ = short_run
    rows = _read_csv(out / "metrics.csv")
    assert rows[0] == ["controller", *METRIC_NAMES, "status"]
    assert [row[0] for row in rows[1:]] == ["mpc", "pi", "lpf"]
    data = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert data["scenario"] == "short_car_steps" and data["vehicle"]
    assert [c["controller"] for c in data["controllers"]] == ["mpc", "pi", "lpf"]
    for entry in data["controllers"]:
        assert set(entry) == {"controller", *METRIC_NAMES, "status"} and entry["status"] == "finished"
        assert isinstance(entry["rms_speed_error_mps"], float)


def test_run_controller_series(short_run):
    path, out, _ = short_run
    scenario = load_scenario(path)
    for name in ("mpc", "pi", "lpf"):
        rows = _read_csv(out / f"{name}.csv")
        assert rows[0] == list(SERIES_COLUMNS.values())
        t = [float(row[0]) for row in rows[1:]]
        assert t[0] == 0.0 and t[-1] == pytest.approx(scenario.case.duration, abs=scenario.sample_time)
        assert all(b > a for a, b in zip(t, t[1:]))


def test_run_summary(short_run):
    path, out, _ = short_run
    text = (out / "summary.md").read_text(encoding="utf-8")
    scenario = load_scenario(path)
    assert text.startswith(f"# {scenario.name}\n") and scenario.description in text
    for name in ("mpc", "pi", "lpf"):
        assert f"| {name} |" in text


def test_run_with_a_subset_of_controllers(tmp_path, capsys):
    path = _short_scenario(tmp_path, "car_steps", duration=2.0)
    out = tmp_path / "pi_only"
    assert main(["run", str(path), "--controllers", "pi", "--out", str(out)]) == 0
    files = {p.name for p in out.iterdir()}
    assert files == RUN_FILES - {"mpc.csv", "lpf.csv"}
    assert [row[0] for row in _read_csv(out / "metrics.csv")[1:]] == ["pi"]
    assert "wrote 9 files" in capsys.readouterr().out


@pytest.mark.parametrize(
    "controllers, message",
    [
        ("nope", "unknown controller"),
        (",", "--controllers"),
    ],
)
def test_run_with_bad_controllers_option(controllers, message, tmp_path, capsys):
    path = _short_scenario(tmp_path, "car_steps", duration=1.0)
    out = tmp_path / "o"
    assert main(["run", str(path), "--controllers", controllers, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith("speedmpc: error:") and captured.err.count("\n") == 1
    assert message in captured.err and "Traceback" not in captured.err
    assert not out.exists()


@pytest.mark.parametrize(
    "scenario, message", [("no_such_scenario", "no bundled scenario"), ("absent/file.toml", "file not found")]
)
def test_run_of_a_missing_scenario(scenario, message, tmp_path, capsys):
    assert main(["run", scenario, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("speedmpc: error:") and err.count("\n") == 1 and message in err
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------- run (open loop)


def test_run_open_loop_thesis_scenario(tmp_path, capsys):
    out = tmp_path / "ranged"
    assert main(["run", "thesis_car_ranged", "--out", str(out)]) == 0
    scenario = load_scenario("thesis_car_ranged")
    labels = [f"{a:g}-{b:g}" for a, b in scenario.raw["open_loop"]["ranges_kmh"]]
    expected = {f"plant_{x}.csv" for x in labels} | {f"lpf_{x}.csv" for x in labels}
    expected |= {"summary.md", "speed_acceleration.png", MANIFEST}
    assert {p.name for p in out.iterdir()} == expected
    for file in out.iterdir():
        _assert_complete(file)
    assert _read_csv(out / f"plant_{labels[0]}.csv")[0] == ["t_s", "v_mps", "a_mps2", "gear"]
    assert _read_csv(out / f"lpf_{labels[0]}.csv")[0] == ["t_s", "v_mps", "a_mps2"]
    summary = (out / "summary.md").read_text(encoding="utf-8")
    for label in labels:
        assert f"| {label} |" in summary


# --------------------------------------------------------------------------- compare


@pytest.fixture(scope="module")
def two_short_runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("compare")
    runs = []
    for name in ("car_steps", "truck_steps"):
        scenario = load_scenario(_short_scenario(folder, name, duration=2.0))
        runs.append((scenario, run_scenario(scenario)))
    return runs


def test_write_compare(two_short_runs, tmp_path):
    out = tmp_path / "cmp"
    written = write_compare(out, two_short_runs)
    assert {p.name for p in written} == {"compare.csv", "compare.md", "compare.png"}
    assert {p.name for p in out.iterdir()} == {"compare.csv", "compare.md", "compare.png"}
    rows = _read_csv(out / "compare.csv")
    header = ["scenario", "vehicle", "controller", *METRIC_NAMES]
    assert rows[0][: len(header)] == header  # columns after the metrics (e.g. status counts) may follow
    assert [row[:3] for row in rows[1:]] == [
        [s, v, c] for s, v in (("short_car_steps", "car"), ("short_truck_steps", "truck")) for c in ("mpc", "pi", "lpf")
    ]
    markdown = (out / "compare.md").read_text(encoding="utf-8")
    assert "| short_car_steps | mpc |" in markdown and "| short_truck_steps | lpf |" in markdown
    for file in out.iterdir():
        _assert_complete(file)


def test_cli_compare_with_scenario_files(tmp_path, capsys):
    paths = [_short_scenario(tmp_path, name, duration=1.0) for name in ("car_steps", "truck_steps")]
    out = tmp_path / "cmp"
    status = main(
        ["compare", "--scenarios", ",".join(str(p) for p in paths), "--controllers", "pi,lpf", "--out", str(out)]
    )
    assert status == 0
    assert {p.name for p in out.iterdir()} == {
        "compare.csv",
        "compare.md",
        "compare.png",
        MANIFEST,
        "short_car_steps",
        "short_truck_steps",
    }
    assert {p.name for p in (out / "short_car_steps").iterdir()} == RUN_FILES - {"mpc.csv", MANIFEST}
    assert [row[2] for row in _read_csv(out / "compare.csv")[1:]] == ["pi", "lpf", "pi", "lpf"]
    _assert_no_leftovers(out)
    assert "wrote 3 comparison files and 2 scenario folders" in capsys.readouterr().out


def test_cli_compare_with_an_unknown_scenario(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", "--scenarios", "no_such_scenario", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("speedmpc: error:") and err.count("\n") == 1 and "no_such_scenario" in err
    assert not out.exists()


# --------------------------------------------------------------------------- help


@pytest.mark.parametrize(
    "command, options",
    [
        ([], ["list", "run", "compare", "validate", "calibrate"]),
        (["list"], ["usage: speedmpc list"]),
        (["run"], ["scenario", "--controllers", "--out"]),
        (["compare"], ["--out", "--scenarios", "--controllers", "results/compare"]),
        (["validate"], ["--out", "results/validation", "validation"]),
        (["calibrate"], ["vehicle", "--class", "--params", "--fit"]),
    ],
    ids=["speedmpc", "list", "run", "compare", "validate", "calibrate"],
)
def test_help_of_every_command(command, options, capsys):
    with pytest.raises(SystemExit) as info:
        main([*command, "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for option in options:
        assert option in out, (command, option)


def test_missing_sub_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        main([])
    assert info.value.code == 2
    assert "usage: speedmpc" in capsys.readouterr().err


# --------------------------------------------------------------------------- interrupted runs


def _interrupt_on_savefig(monkeypatch, at: int) -> None:
    """Make the ``at``-th ``Figure.savefig`` write half a file and then raise KeyboardInterrupt."""
    original = matplotlib.figure.Figure.savefig
    calls = {"n": 0}

    def savefig(self, fname, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == at:
            Path(fname).write_bytes(PNG_SIGNATURE + b"half a figure")
            raise KeyboardInterrupt
        return original(self, fname, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)


def test_interrupt_while_saving_figures_leaves_only_complete_files(tmp_path, monkeypatch, capsys):
    path = _short_scenario(tmp_path, "car_steps", duration=1.0)
    out = tmp_path / "o"
    _interrupt_on_savefig(monkeypatch, at=3)
    assert main(["run", str(path), "--out", str(out)]) == 130
    assert "interrupted" in capsys.readouterr().err
    files = {p.name for p in out.iterdir()}
    assert {"mpc.csv", "pi.csv", "lpf.csv", "metrics.csv", "metrics.json", "summary.md", MANIFEST} <= files
    assert len([f for f in files if f.endswith(".png")]) == 2
    assert files <= RUN_FILES
    _assert_no_leftovers(out)
    for file in out.iterdir():
        _assert_complete(file)


def test_interrupted_rerun_keeps_the_previous_complete_files(short_run, tmp_path, monkeypatch, capsys):
    path, previous, _ = short_run
    out = tmp_path / "o"
    shutil.copytree(previous, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    _interrupt_on_savefig(monkeypatch, at=2)
    assert main(["run", str(path), "--out", str(out)]) == 130
    assert {p.name for p in out.iterdir()} == RUN_FILES
    _assert_no_leftovers(out)
    for file in out.iterdir():
        _assert_complete(file)
    # the figures from the second on were not replaced: they are still the previous run's
    untouched = [name for name in FIGURES if (out / name).read_bytes() == before[name]]
    assert len(untouched) >= len(FIGURES) - 1


def test_interrupt_during_the_simulation_writes_nothing(tmp_path, monkeypatch, capsys):
    path = _short_scenario(tmp_path, "car_steps", duration=2.0)
    out = tmp_path / "o"

    def interrupted(self, label, done, total):
        if done > total // 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(ProgressBar, "__call__", interrupted)
    assert main(["run", str(path), "--out", str(out)]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert not out.exists() or not [p for p in out.iterdir() if p.name != MANIFEST]


@pytest.mark.parametrize("error", [RuntimeError("disk on fire"), KeyboardInterrupt()])
def test_atomic_path_leaves_an_existing_file_unchanged(error, tmp_path):
    target = tmp_path / "result.csv"
    target.write_text("a,b\n1,2\n", encoding="utf-8")
    with pytest.raises(type(error)):
        with atomic_path(target) as tmp:
            assert tmp.parent == target.parent and tmp != target
            tmp.write_text("a,b\n3,", encoding="utf-8")
            raise error
    assert target.read_text(encoding="utf-8") == "a,b\n1,2\n"
    assert [p.name for p in tmp_path.iterdir()] == ["result.csv"]


def test_write_text_replaces_and_creates_folders(tmp_path):
    target = tmp_path / "new" / "deeper" / "summary.md"
    assert write_text(target, "first\n") == target
    assert write_text(target, "second\n") == target
    assert target.read_text(encoding="utf-8") == "second\n"
    assert [p.name for p in target.parent.iterdir()] == ["summary.md"]


def test_write_text_failing_inside_leaves_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "metrics.json"
    target.write_text('{"old": true}\n', encoding="utf-8")
    original = Path.write_text

    def half_write(self, text, *args, **kwargs):
        original(self, text[: len(text) // 2], *args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(Path, "write_text", half_write)
    with pytest.raises(KeyboardInterrupt):
        write_text(target, '{"new": "value that never lands"}\n')
    monkeypatch.undo()
    assert target.read_text(encoding="utf-8") == '{"old": true}\n'
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_save_figure_failing_leaves_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "speed.png"
    figure = matplotlib.figure.Figure(figsize=(2, 2))
    figure.subplots().plot([0, 1], [0, 1])
    save_figure(figure, target)
    before = target.read_bytes()
    assert before.startswith(PNG_SIGNATURE) and before.endswith(PNG_END)
    _interrupt_on_savefig(monkeypatch, at=1)
    with pytest.raises(KeyboardInterrupt):
        save_figure(figure, target)
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["speed.png"]


# --------------------------------------------------------------------------- --duration and --controllers


def test_run_duration_overrides_the_scenario(tmp_path, capsys):
    path = _short_scenario(tmp_path, "car_steps", duration=30.0)
    out = tmp_path / "o"
    assert main(["run", str(path), "--controllers", "pi", "--duration", "1.6", "--out", str(out)]) == 0
    rows = _read_csv(out / "pi.csv")
    assert float(rows[-1][0]) == pytest.approx(1.6) and len(rows) - 1 == 9  # samples 0, 0.2, ..., 1.6 s
    assert "1.6 s at a sample time" in (out / "summary.md").read_text(encoding="utf-8")


@pytest.mark.parametrize(
    "duration, allowed",
    [
        ("0", "positive number of seconds"),
        ("-3", "positive number of seconds"),
        ("nan", "positive number of seconds"),
        ("inf", "positive number of seconds"),
        ("ten", "positive number of seconds"),
        ("1e9", "at most 604800"),
        ("0.05", "at least one sample time (0.2 s)"),
    ],
)
@pytest.mark.parametrize("command", ["run", "compare"])
def test_bad_duration_is_one_line(command, duration, allowed, tmp_path, capsys):
    path = _short_scenario(tmp_path, "car_steps", duration=1.0)
    out = tmp_path / "o"
    where = [str(path)] if command == "run" else ["--scenarios", str(path)]
    assert main([command, *where, f"--duration={duration}", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("speedmpc: error: --duration")
    assert err.count("\n") == 1 and duration.strip("-") in err and allowed in err and "Traceback" not in err
    assert not out.exists()


def test_compare_duration_applies_to_every_scenario(tmp_path, capsys):
    paths = [_short_scenario(tmp_path, name, duration=30.0) for name in ("car_steps", "truck_steps")]
    out = tmp_path / "cmp"
    command = ["compare", "--scenarios", ",".join(map(str, paths)), "--controllers", "lpf", "--duration", "1"]
    assert main([*command, "--out", str(out)]) == 0
    for name in ("short_car_steps", "short_truck_steps"):
        assert float(_read_csv(out / name / "lpf.csv")[-1][0]) == pytest.approx(1.0)


def test_compare_checks_controllers_against_every_scenario_before_running(tmp_path, capsys):
    first = _short_scenario(tmp_path, "car_steps", duration=1.0)
    raw = tomllib.loads(first.read_text(encoding="utf-8"))
    del raw["controllers"]["mpc"]
    second = tmp_path / "no_mpc.toml"
    second.write_text(dumps(raw), encoding="utf-8")
    out = tmp_path / "cmp"
    assert main(["compare", "--scenarios", f"{first},{second}", "--controllers", "mpc", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--controllers" in err and "no_mpc does not configure 'mpc'" in err
    assert not out.exists()


def test_controllers_of_an_open_loop_scenario_are_refused(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", "thesis_car_ranged", "--controllers", "pi", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "open-loop scenario runs no controllers" in err
    assert not out.exists()


def test_controllers_the_scenario_does_not_configure_are_refused(tmp_path, capsys):
    path = _short_scenario(tmp_path, "car_steps", duration=1.0)
    raw = tomllib.loads(path.read_text(encoding="utf-8"))
    del raw["controllers"]["pi"]
    path.write_text(dumps(raw), encoding="utf-8")
    out = tmp_path / "o"
    assert main(["run", str(path), "--controllers", "pi", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not configured in this scenario" in err
    assert not out.exists()
