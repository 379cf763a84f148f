"""Smoke test of the plant benchmark harness: it runs and the variants agree (not how fast)."""

from benchmarks.plant_vs_scipy import run


def test_plant_benchmark_harness_runs_and_variants_agree():
    report = run(duration=2.0, target=1e-5, repeats=1)
    assert set(report["variants"]) == {"rk", "cvodes", "scipy"}
    for row in report["variants"].values():
        assert row["max_speed_error_mps"] is not None and row["max_speed_error_mps"] <= 1e-5
        assert row["median_s"] > 0
