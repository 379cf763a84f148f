"""Sweeps: study expansion, parameters applied, the results store, resuming, Dask, the CLI."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from speedmpc.mpc.cli import main
from speedmpc.mpc.controllers.registry import check_controller_tables
from speedmpc.mpc.sweeps.runner import run_sweep
from speedmpc.mpc.sweeps.store import ResultsStore
from speedmpc.scenarios.errors import StudyFileError
from speedmpc.scenarios.study import load_study

pytestmark = [
    pytest.mark.filterwarnings("ignore:stability_margins:UserWarning"),
    pytest.mark.filterwarnings("ignore:Badly conditioned filter coefficients"),
]

SMALL_STUDY = """
description = "PI and LPF on the car over payload and grade"
controllers = ["pi", "lpf"]
duration = 4.0

[[part]]
scenario = "car_hill"
grid = { payload_kg = [0, 400], grade_pct = [0, 4] }
"""
SAMPLES = {"pi": 21, "lpf": 41}
"""Samples of a 4 s run: the PI at the scenario's 0.2 s, the LPF at SUMO's 0.1 s step."""


def write(tmp_path, text, name="study.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_grid_and_monte_carlo_expand_to_every_point_and_controller(tmp_path):
    path = write(tmp_path, """
description = "grid x draws"
controllers = ["mpc", "pi"]
[[part]]
scenario = "car_steps"
grid = { payload_kg = [0, 200, 400], mpc.horizon = [10, 20] }
[part.monte_carlo]
samples = 5
seed = 3
[part.monte_carlo.draw]
body.drag_coefficient = { uniform = [0.28, 0.34] }
headwind_mps = { normal = [0.0, 2.0] }
""")
    study = load_study(path)
    assert len(study.runs) == 3 * 2 * 5 * 2
    assert len({r.key for r in study.runs}) == len(study.runs)
    drag = [r.parameters["body.drag_coefficient"] for r in study.runs]
    assert all(0.28 <= d <= 0.34 for d in drag) and len(set(drag)) == 5
    again = load_study(path)  # the seed makes the draws, hence the keys, reproducible
    assert [r.key for r in again.runs] == [r.key for r in study.runs]
    run = study.runs[7]
    scenario = run.scenario()
    assert scenario.case.payload == run.parameters["payload_kg"]
    assert scenario.controllers["mpc"]["horizon"] == run.parameters["mpc.horizon"]
    assert scenario.vehicle.body.drag_coefficient == run.parameters["body.drag_coefficient"]
    assert float(scenario.case.wind(10.0)) == pytest.approx(run.parameters["headwind_mps"])


def test_grade_and_speed_parameters_become_the_scenario(tmp_path):
    study = load_study(write(tmp_path, """
description = "grade and speed"
controllers = ["pi"]
[[part]]
scenario = "truck_hill"
grid = { grade_pct = [2.5], speed_kmh = [70] }
"""))
    scenario = study.runs[0].scenario()
    for s in (0.0, 1234.0, 1e5):
        assert float(scenario.case.grade(s)) == pytest.approx(math.atan(0.025))
    case = scenario.case
    assert float(case.speed_ref(50.0)) == pytest.approx(70 / 3.6) and case.speed0 == pytest.approx(70 / 3.6)


def test_the_key_is_the_content_not_the_order(tmp_path):
    a = load_study(write(tmp_path, SMALL_STUDY, "a.toml"))
    swapped = SMALL_STUDY.replace(
        "payload_kg = [0, 400], grade_pct = [0, 4]", "grade_pct = [4, 0], payload_kg = [400, 0]"
    )
    b = load_study(write(tmp_path, swapped, "b.toml"))
    assert {r.key for r in a.runs} == {r.key for r in b.runs}
    longer = load_study(write(tmp_path, SMALL_STUDY.replace("duration = 4.0", "duration = 5.0"), "c.toml"))
    assert not {r.key for r in a.runs} & {r.key for r in longer.runs}


@pytest.mark.parametrize("snippet, field, message", [
    ("grid = { payload_kg = [-5] }", "part[0].grid", "payload_kg"),
    ("grid = { body.drag_coefficient = [0.0] }", "part[0].grid", "body.drag_coefficient"),
    ("grid = { bdy.mass = [1] }", "part[0].grid.bdy.mass", "unknown parameter"),
    ("grid = { pi.crossover = [-1.0] }", "part[0].grid", "must be a positive number"),
    ("grid = { mpc.horizon = [10] }", "part[0].grid.mpc.horizon", "changes no run"),
    ("grid = { payload_kg = [] }", "part[0].grid.payload_kg", "non-empty list"),
    ("grid = { payload_kg = [1, 1] }", "part[0].grid.payload_kg", "must not repeat"),
])
def test_bad_parameters_name_the_study_field(tmp_path, snippet, field, message):
    text = SMALL_STUDY.replace("grid = { payload_kg = [0, 400], grade_pct = [0, 4] }", snippet)
    path = write(tmp_path, text)
    with pytest.raises(StudyFileError) as info:
        load_study(path, check_scenario=check_controller_tables)
    assert info.value.field == field and message in str(info.value) and str(path) in str(info.value)


def _files(store_dir):
    return sorted(p.name for p in (store_dir / "runs").iterdir())


def test_sweep_stores_every_run_once_and_resumes_only_what_is_missing(tmp_path):
    study = load_study(write(tmp_path, SMALL_STUDY))
    out = tmp_path / "out"
    store, summary = run_sweep(study, str(out), workers=1)
    assert (summary.total, summary.skipped, summary.finished, summary.failed) == (8, 0, 8, 0)
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["runs"]) == {r.key for r in study.runs}
    assert manifest["counts"] == {"finished": 8}
    assert _files(out) == sorted(f"{r.key}.{ext}" for r in study.runs for ext in ("csv", "json"))
    records = {r["key"]: r for r in store.records()}
    # physics, not the code's own numbers: the PI burns more fuel per km with payload and on the grade
    pi = {(r["parameters"]["payload_kg"], r["parameters"]["grade_pct"]): r for r in records.values()
          if r["controller"] == "pi"}
    fuel = {k: r["metrics"]["fuel_l_per_100km"] for k, r in pi.items()}
    assert fuel[(400, 0)] > fuel[(0, 0)] and fuel[(0, 4)] > fuel[(0, 0)] and fuel[(400, 4)] > fuel[(400, 0)]
    for key, record in records.items():
        rows = (out / "runs" / f"{key}.csv").read_text().splitlines()
        assert len(rows) == 1 + SAMPLES[record["controller"]]

    first = json.loads(store.record_path(study.runs[0].key).read_text())
    again, summary = run_sweep(study, str(out), workers=1)
    assert (summary.skipped, summary.finished) == (8, 0)
    assert json.loads(store.record_path(study.runs[0].key).read_text()) == first  # not run again

    lost, torn, failed = (r.key for r in study.runs[1:4])
    store.record_path(lost).unlink()  # never stored
    text = store.record_path(torn).read_text()
    store.record_path(torn).write_text(text[: len(text) // 2])  # a torn file (not from this store's writer)
    record = json.loads(store.record_path(failed).read_text())
    store.record_path(failed).write_text(json.dumps({**record, "status": "failed"}))
    (out / "runs" / ".stale.json.123.tmp").write_text("half")  # left by a killed writer
    resumed = ResultsStore(out, study.name, study.runs)
    assert {s.key for s in resumed.pending()} == {lost, torn, failed}
    _, summary = run_sweep(study, str(out), workers=1)
    assert (summary.skipped, summary.finished, summary.failed) == (5, 3, 0)
    assert _files(out) == sorted(f"{r.key}.{ext}" for r in study.runs for ext in ("csv", "json"))
    assert json.loads((out / "manifest.json").read_text())["counts"] == {"finished": 8}


def test_a_run_that_raises_is_recorded_as_failed_and_rerun(tmp_path, monkeypatch):
    study = load_study(write(tmp_path, SMALL_STUDY))
    out = tmp_path / "out"
    import speedmpc.mpc.sweeps.runner

    def broken(scenario, controllers):
        raise RuntimeError("plant exploded")

    monkeypatch.setattr(speedmpc.mpc.sweeps.runner, "run_scenario", broken)
    store, summary = run_sweep(study, str(out), workers=1)
    assert summary.failed == 8 and summary.finished == 0
    entry = json.loads((out / "manifest.json").read_text())["runs"][study.runs[0].key]
    assert entry["status"] == "failed" and "plant exploded" in entry["message"]
    monkeypatch.undo()
    _, summary = run_sweep(study, str(out), workers=1)
    assert (summary.skipped, summary.finished) == (0, 8)


def test_local_worker_processes_give_the_same_results_as_one_process(tmp_path):
    study = load_study(write(tmp_path, SMALL_STUDY.replace("grade_pct = [0, 4]", "grade_pct = [4]")))
    one, _ = run_sweep(study, str(tmp_path / "one"), workers=1)
    two, summary = run_sweep(study, str(tmp_path / "two"), workers=2)
    assert summary.finished == 4
    for key in (r.key for r in study.runs):
        a, b = one.read_record(key)["metrics"], two.read_record(key)["metrics"]
        for name in ("rms_speed_error_mps", "fuel_l_per_100km", "max_accel_mps2"):
            assert a[name] == b[name]  # deterministic simulation, wherever it runs


def test_sweep_on_a_dask_local_cluster_through_the_cli(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    path = write(tmp_path, SMALL_STUDY)
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        assert main(["sweep", str(path), "--out", str(out), "--scheduler", cluster.scheduler_address]) == 0
    printed = capsys.readouterr().out
    assert "8 runs: 0 already finished (skipped), 8 finished now, 0 failed" in printed
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["counts"] == {"finished": 8}
    for name in ("aggregate.csv", "aggregate.md", "summary.png"):
        assert (out / name).stat().st_size > 0
    rows = (out / "aggregate.csv").read_text().splitlines()
    assert len(rows) == 9 and rows[0].startswith("key,scenario,vehicle,controller,payload_kg,grade_pct,")


def test_scheduler_without_dask_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    path = write(tmp_path, SMALL_STUDY)
    assert main(["sweep", str(path), "--out", str(tmp_path / "o"), "--scheduler", "tcp://127.0.0.1:8786"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install -e '.[dask]'" in err and "Traceback" not in err


def test_sweep_killed_with_sigkill_and_rerun_stores_every_run_exactly_once(tmp_path):
    import os
    import signal
    import time

    text = SMALL_STUDY.replace("payload_kg = [0, 400]", "payload_kg = [0, 200, 400]")
    study = load_study(write(tmp_path, text))
    out = tmp_path / "out"
    command = [sys.executable, "-m", "speedmpc.mpc.cli", "sweep", str(tmp_path / "study.toml"), "--out", str(out)]
    process = subprocess.Popen(
        [*command, "--workers", "2"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(out.glob("runs/*.json"))) < 3:
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGKILL)  # the sweep and its workers, mid-run
    process.wait()
    done_before = {p.name: p.read_bytes() for p in out.glob("runs/*.json")}
    assert 3 <= len(done_before) < len(study.runs), "the kill should land mid-sweep"
    for content in done_before.values():  # whatever exists is complete
        json.loads(content)
    rerun = subprocess.run([*command, "--workers", "2"], capture_output=True, text=True, check=False)
    assert rerun.returncode == 0, rerun.stderr
    total = len(study.runs)
    skipped = len(done_before)
    expected = f"{total} runs: {skipped} already finished (skipped), {total - skipped} finished now, 0 failed"
    assert expected in rerun.stdout
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["runs"]) == {r.key for r in study.runs} and manifest["counts"] == {"finished": total}
    assert _files(out) == sorted(f"{r.key}.{ext}" for r in study.runs for ext in ("csv", "json"))
    for name, content in done_before.items():
        assert (out / "runs" / name).read_bytes() == content  # finished runs were not run again
    for run in study.runs:
        record = json.loads((out / "runs" / f"{run.key}.json").read_text())
        assert record["key"] == run.key and record["status"] == "finished"
        series = (out / "runs" / f"{run.key}.csv").read_text().splitlines()
        assert len(series) == 1 + SAMPLES[run.controller]
        assert np.isfinite([float(x) for x in series[-1].split(",")[:3]]).all()


@pytest.mark.parametrize("draw, field", [
    ("headwind_mps = {}", "part[0].monte_carlo.draw.headwind_mps"),
    ("body = {}", "part[0].monte_carlo.draw.body"),
    ("headwind_mps = { uniform = [2, 1] }", "part[0].monte_carlo.draw.headwind_mps.uniform"),
    ("headwind_mps = { normal = [0, 1], uniform = [0, 1] }", "part[0].monte_carlo.draw.headwind_mps"),
])
def test_bad_monte_carlo_draws_are_refused_not_dropped(tmp_path, draw, field):
    text = SMALL_STUDY + f"[part.monte_carlo]\nsamples = 2\n[part.monte_carlo.draw]\n{draw}\n"
    with pytest.raises(StudyFileError) as info:
        load_study(write(tmp_path, text))
    assert info.value.field == field
