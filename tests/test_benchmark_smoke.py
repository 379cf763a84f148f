"""Smoke tests of the benchmark harness: it runs and the variants agree (not how fast)."""

import json
import sys

import numpy as np
import pytest

from speedmpc.benchmarks import batch
from speedmpc.benchmarks.harness import BenchConfig, markdown, run_all, write_report
from speedmpc.benchmarks.mpc_step import COMMAND_TOLERANCE, VARIANTS, build_problem, register_variant, run_variants
from speedmpc.benchmarks.plant_vs_scipy import run
from speedmpc.benchmarks.step_problem import VariantRun
from speedmpc.mpc.cli import main

SMOKE = BenchConfig("smoke", horizons=(20,), mpc_duration=1.0, full_throttle_s=1.0, drive_cycle_s=2.0,
                    plant_repeats=1, plant_target=1e-5, vehicles=8, batch_s=2.0, batch_repeats=1,
                    require_do_mpc=False)


def test_plant_benchmark_harness_runs_and_variants_agree():
    report = run(duration=2.0, target=1e-5, repeats=1)
    assert set(report["variants"]) == {"rk", "rk_compiled", "cvodes", "scipy"}
    for row in report["variants"].values():
        assert row["max_speed_error_mps"] is not None and row["max_speed_error_mps"] <= 1e-5
        assert row["median_s"] > 0


def test_mpc_variants_solve_the_same_problem_and_agree(car):
    problem = build_problem(car, 20, 1.2)
    assert problem.steps == 7 and not problem.reference_failed.any()
    names = ["do_mpc", "speedmpc_ipopt", "speedmpc_sqp", "speedmpc_rti", "speedmpc_sqp_c", "speedmpc_rti_c"]
    rows = run_variants(problem, names)
    assert rows["speedmpc_ipopt"]["max_command_difference"] == 0.0  # the replay reproduces the recording
    # the Python controller and the C export run one step: identical commands
    for name, python_name in (("speedmpc_sqp_c", "speedmpc_sqp"), ("speedmpc_rti_c", "speedmpc_rti")):
        assert rows[name]["same_step_as"] == python_name and rows[name]["identical_commands"], name
    assert rows["speedmpc_sqp_c"]["max_command_difference_vs_sqp_c"] == 0.0
    for name in ("speedmpc_rti", "speedmpc_rti_c"):
        assert 0 < rows[name]["feedback_median_ms"] <= rows[name]["median_ms"]
    for name in ("speedmpc_sqp", "speedmpc_sqp_c", "do_mpc"):
        row = rows[name]
        if "skipped" in row:
            assert "pip install -e '.[bench]'" in row["skipped"]
            continue
        assert row["failed_solves"] == 0 and row["iteration_cap_hits"] == 0
        assert row["max_command_difference"] <= COMMAND_TOLERANCE, name
        assert row["median_ms"] > 0 and row["p99_ms"] <= row["max_ms"]
    for name in ("speedmpc_sqp", "speedmpc_rti", "speedmpc_sqp_c", "speedmpc_rti_c"):
        assert rows[name]["fallbacks"] == 0 and rows[name]["deadline_misses"] == 0, name
    if "skipped" not in rows["do_mpc"]:
        # do-mpc's stage-wise statement has the reference's optimum
        assert rows["do_mpc"]["max_effort_difference_vs_reference_ipopt"] <= 1e-4


def test_a_registered_variant_is_measured_and_a_wrong_answer_is_caught(car):
    problem = build_problem(car, 20, 0.4)

    def wrong(p):
        return VariantRun(np.full(p.steps, 1e-3), np.ones((p.steps, 2)), np.zeros(p.steps, dtype=bool), "test")

    register_variant("always_full", wrong)
    row = run_variants(problem, ["speedmpc_ipopt", "always_full"])["always_full"]
    assert row["median_ms"] == pytest.approx(1.0)
    assert not row["agrees"] and row["max_command_difference"] > COMMAND_TOLERANCE


def test_batch_matches_single_vehicle_simulation(car):
    report = batch.run(car, vehicles=4, duration=2.0, dt=0.1, repeats=1, threads=1, compile_c=False)
    assert report["check"]["max_speed_difference_same_map_mps"] < 1e-9
    assert report["check"]["max_speed_error_vs_cvodes_1e-10_mps"] < 0.05
    assert report["vehicle_s_per_wall_s"] > 0


def test_batch_step_with_held_constants_is_four_ode_evaluations(car):
    # the batch's step (shared stages, constants of the held inputs computed once) against
    # RK4 written out from four evaluations of the model's ODE
    constants, step = batch.held_input_split(batch.rk4_step(car, 0.1))
    rng = np.random.default_rng(2)
    for _ in range(20):
        x = np.array([0.0, rng.uniform(0.0, 60.0), rng.uniform(0.0, 1.0)])
        u, d = np.array([rng.uniform(0.0, 1.0), 0.0]), np.array([rng.uniform(-0.05, 0.05), 0.0, rng.uniform(0, 500)])
        k1 = np.array(car.ode_smooth(x, u, d)).ravel()
        k2 = np.array(car.ode_smooth(x + 0.05 * k1, u, d)).ravel()
        k3 = np.array(car.ode_smooth(x + 0.05 * k2, u, d)).ravel()
        k4 = np.array(car.ode_smooth(x + 0.1 * k3, u, d)).ravel()
        expected = x + 0.1 / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        actual = np.array(step(x, u, d, constants(u, d))).ravel()
        assert np.allclose(actual, expected, rtol=1e-13, atol=1e-13)


def test_harness_writes_json_and_markdown(tmp_path):
    report = run_all(SMOKE, variants=["speedmpc_ipopt", "speedmpc_sqp"])
    paths = write_report(report, tmp_path)
    data = json.loads(paths[0].read_text())
    assert {"mpc_step_N20", "plant_full_throttle", "plant_drive_cycle", "batch"} <= set(data["benchmarks"])
    assert data["machine"]["cores"] >= 1 and data["machine"]["casadi"]
    text = paths[1].read_text()
    assert "## Goals" in text and text == markdown(report)


def test_bench_cli_rejects_bad_input_with_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--quik"])
    assert exc.value.code == 2
    assert "unrecognized arguments" in capsys.readouterr().err


def test_missing_do_mpc_is_skipped_in_quick_mode_and_stops_a_full_run(monkeypatch, car, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "do_mpc", None)  # import do_mpc now raises ImportError
    row = run_variants(build_problem(car, 20, 0.4), ["do_mpc"])["do_mpc"]
    assert "pip install -e '.[bench]'" in row["skipped"]
    assert main(["bench", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("speedmpc: error: do-mpc is not installed: pip install -e '.[bench]'")
    assert not list(tmp_path.iterdir())


def test_the_baseline_is_replayed_twice_and_pooled(car, monkeypatch):
    problem = build_problem(car, 20, 0.4)
    calls = []

    def baseline(p):
        calls.append(len(calls))
        times = np.full(p.steps, 1e-3 * (1 + len(calls)))  # the second pass is slower: 2 ms, then 3 ms
        return VariantRun(times, np.array(p.reference_commands), np.zeros(p.steps, dtype=bool), "test")

    monkeypatch.setitem(VARIANTS, "do_mpc", baseline)
    rows = run_variants(problem, ["do_mpc", "speedmpc_ipopt"])
    row = rows["do_mpc"]
    assert len(calls) == 2 and row["median_ms_passes"] == pytest.approx([2.0, 3.0])
    assert row["same_commands_both_passes"] and row["max_ms"] == pytest.approx(3.0)
    assert row["median_ms"] == pytest.approx(2.5)  # both passes pooled
