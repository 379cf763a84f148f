"""The scripts in ``examples/`` run as a user runs them (``--quick``, own ``--out``) and print plausible numbers."""

import ast
import csv
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
SCRIPTS = ("own_controller", "own_vehicle", "own_drive_cycle", "export_c_loop", "small_sweep", "sumo_cosim")
KMH = 1 / 3.6
HAS_LIBSUMO = importlib.util.find_spec("libsumo") is not None


def run_script(name, tmp_path, *extra, env=None, expect=0):
    """Run ``examples/<name>.py --quick --out <tmp>/out`` in a subprocess; return (stdout, stderr, out folder)."""
    out = tmp_path / "out"
    environment = {**os.environ, "MPLBACKEND": "Agg", "SPEEDMPC_CACHE": str(tmp_path / "cache"), **(env or {})}
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / f"{name}.py"), "--quick", "--out", str(out), *extra],
        cwd=tmp_path,
        env=environment,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == expect, f"{name}: exit status {done.returncode}\n{done.stdout}\n{done.stderr}"
    return done.stdout, done.stderr, out


def row(stdout, label):
    """The numbers at the end of the printed line that starts with ``label``."""
    lines = [line for line in stdout.splitlines() if line.startswith(label)]
    assert len(lines) == 1, f"expected one line starting with {label!r} in:\n{stdout}"
    numbers = []
    for token in reversed(lines[0].split()):
        try:
            numbers.insert(0, float(token))
        except ValueError:
            break
    return numbers


def read_csv(path):
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def test_every_example_is_tested_and_follows_the_layout():
    assert sorted(p.stem for p in EXAMPLES.glob("*.py")) == sorted(SCRIPTS)
    for name in SCRIPTS:
        source = (EXAMPLES / f"{name}.py").read_text(encoding="utf-8")
        tree = ast.parse(source)
        doc = ast.get_docstring(tree)
        assert doc and f"python examples/{name}.py" in doc, name
        assert "--out" in source and "--quick" in source and 'if __name__ == "__main__":' in source, name
        assert any(isinstance(n, ast.FunctionDef) and n.name == "main" for n in tree.body), name
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module.startswith("speedmpc"):
                private = [a.name for a in node.names if a.name.startswith("_")]
                assert not private and "._" not in node.module, (name, node.module, private)
        assert len(source.splitlines()) <= 90, name


def test_own_controller_beside_the_mpc(tmp_path):
    stdout, _, out = run_script("own_controller", tmp_path)
    rows = {name: row(stdout, name) for name in ("p_ff", "mpc")}
    for name, (rms, fuel, solve_ms) in rows.items():
        assert 0.0 < rms < 4.0, (name, rms)
        assert 3.0 < fuel < 40.0, (name, fuel)
        assert 0.0 < solve_ms < 1000.0, (name, solve_ms)
    assert rows["p_ff"][2] < rows["mpc"][2]  # a table look-up is cheaper than an SQP solve
    for file in ("p_ff.csv", "mpc.csv", "metrics.csv", "metrics.json", "summary.md", "speed.png"):
        assert (out / file).is_file(), file
    assert [r["controller"] for r in read_csv(out / "metrics.csv")] == ["p_ff", "mpc"]
    series = read_csv(out / "p_ff.csv")
    assert float(series[-1]["t_s"]) == pytest.approx(20.0)
    assert max(float(r["v_mps"]) for r in series) > 95 * KMH  # it follows the step to 100 km/h


def test_own_vehicle_is_heavier_and_slower(tmp_path):
    stdout, _, out = run_script("own_vehicle", tmp_path)
    text = (out / "heavy_car.toml").read_text(encoding="utf-8")
    assert 'mass = { value = 2095.0, unit = "kg", basis = "assumed"' in text
    bundled_t100, bundled_top = row(stdout, "Volvo")
    heavy_t100, heavy_top = row(stdout, "Car, 450 kg heavier")
    for t100, top in ((bundled_t100, bundled_top), (heavy_t100, heavy_top)):
        assert 3.0 < t100 < 20.0 and 150.0 < top < 300.0
    assert heavy_t100 > bundled_t100 + 0.3 and heavy_top < bundled_top - 5.0


def test_own_drive_cycle_is_driven_by_pi_and_mpc(tmp_path):
    stdout, _, out = run_script("own_drive_cycle", tmp_path)
    assert stdout.split()[1:3] == ["mpc", "pi"]
    mpc_rms, pi_rms = row(stdout, "rms_speed_error_mps")
    assert 0.0 < mpc_rms < 1.0 and 0.0 < pi_rms < 1.5
    assert (out / "my_cycle.csv").read_text().startswith("time_s,speed_kmh,grade_pct\n")
    assert 'cycle = "my_cycle.csv"' in (out / "my_cycle.toml").read_text()
    for name in ("mpc", "pi"):
        series = {float(r["t_s"]): r for r in read_csv(out / f"{name}.csv")}
        assert float(series[0.0]["v_mps"]) == 0.0
        assert float(series[25.0]["v_ref_mps"]) == pytest.approx(40 * KMH)  # the cycle's plateau
        assert float(series[25.0]["v_mps"]) == pytest.approx(40 * KMH, abs=1.0)


def test_export_c_loop_builds_and_runs_the_c_closed_loop(tmp_path):
    stdout, _, out = run_script("export_c_loop", tmp_path)
    assert "samples 101, shifted-plan 0, no-command 0" in stdout
    assert "t_s,s_m,v_mps,load,gear,v_ref_mps,throttle,brake" in stdout
    trajectory = read_csv(out / "car_steps" / "trajectory.csv")
    assert len(trajectory) == 101
    speeds = [float(r["v_mps"]) for r in trajectory]
    assert speeds[0] == pytest.approx(80 * KMH) and 95 * KMH < max(speeds) < 102 * KMH


def test_small_sweep_aggregates_every_run(tmp_path):
    stdout, _, out = run_script("small_sweep", tmp_path, "--workers", "1")
    assert "4 runs: 0 skipped, 4 finished, 0 failed" in stdout
    assert "| car_steps | mpc | 500 |" in stdout
    rows = read_csv(out / "aggregate.csv")
    assert sorted((r["controller"], float(r["payload_kg"])) for r in rows) == [
        ("mpc", 0.0), ("mpc", 500.0), ("pi", 0.0), ("pi", 500.0)
    ]  # fmt: skip
    fuel = {(r["controller"], float(r["payload_kg"])): float(r["fuel_l_per_100km"]) for r in rows}
    assert fuel["pi", 500.0] > fuel["pi", 0.0] and fuel["mpc", 500.0] > fuel["mpc", 0.0]
    assert (out / "summary.png").is_file() and (out / "small_sweep.toml").is_file()


@pytest.mark.skipif(not HAS_LIBSUMO, reason="SUMO is not installed: pip install -e '.[sumo]'")
def test_sumo_cosim_writes_the_outputs(tmp_path):
    stdout, _, out = run_script("sumo_cosim", tmp_path)
    assert "| sumo_cc |" in stdout and "| pi |" in stdout
    for file in ("pi.csv", "sumo_cc.csv", "sumo_trace.csv", "agreement.json", "speed.png"):
        assert (out / file).is_file(), file
    agreement = json.loads((out / "agreement.json").read_text())
    assert agreement["duration_s"] == 15.0 and agreement["ego_max_abs_dv_sumo_vs_plant_mps"] <= 1e-6


def test_sumo_cosim_without_sumo_exits_2_with_one_line(tmp_path):
    blocked = tmp_path / "blocked" / "libsumo"
    blocked.mkdir(parents=True)
    (blocked / "__init__.py").write_text('raise ImportError("not installed here")\n')
    stdout, stderr, out = run_script("sumo_cosim", tmp_path, env={"PYTHONPATH": str(blocked.parent)}, expect=2)
    assert stderr.startswith("sumo_cosim: error: SUMO is not installed") and stderr.count("\n") == 1
    assert stdout == "" and not out.exists()
