"""All benchmarks against peers in one run: ``bench.json`` and ``bench.md``.

1. MPC step time (:mod:`speedmpc.benchmarks.mpc_step`): do-mpc, the IPOPT reference, the Python
   controller's compiled SQP and RTI step and the same step exported and replayed in C, on the
   same problem and observations, at each horizon.
2. Plant simulation (:mod:`speedmpc.benchmarks.plant_vs_scipy`): ``cvodes`` and ``rk`` against
   ``solve_ivp`` at equal accuracy, full throttle and a 30-minute drive.
3. Batch throughput (:mod:`speedmpc.benchmarks.batch`).

:data:`FULL` is what ``speedmpc bench`` measures; :data:`QUICK` (``--quick``) is a short
version for development, in which a missing do-mpc is skipped with the reason instead of
stopping the run.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from speedmpc.benchmarks import batch, plant_vs_scipy
from speedmpc.benchmarks.do_mpc_variant import INSTALL_HINT, do_mpc_available
from speedmpc.benchmarks.machine import machine_description
from speedmpc.benchmarks.mpc_step import (
    COMMAND_TOLERANCE,
    REFERENCE_MAX_ITER,
    REFERENCE_VARIANT,
    VARIANTS,
    build_problem,
    run_variants,
)
from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.errors import SpeedmpcError
from speedmpc.models.vehicle_file import load_vehicle
from speedmpc.mpc.atomic import write_text

GOALS = {
    "rti_command_difference": 0.01,
    "rti_vs_do_mpc": 300.0,
    "rti_p99_over_median": 2.0,
    "rti_max_over_median": 4.0,
    "rti_feedback_share": 1.0 / 3.0,
    "sqp_median_vs_acados_sqp": 0.8,
    "step_max_share_of_sample_time": 0.1,
    "simulation_vs_scipy": 20.0,
    "batch_vehicle_s_per_wall_s_per_core": 1e5,
}
"""Targets. The C real-time iteration (``speedmpc_rti_c``): commands within 0.01 of the converged
C SQP's at every step, a median below acados SQP_RTI's, p99 at most 2x and max at most 4x its own
median, the feedback phase at most a third of the step, at least 300x do-mpc. The converged C SQP
(``speedmpc_sqp_c``): median at most 0.8x acados SQP's, p99 and max below acados SQP's, no step at
the iteration cap. At N = 50 no step of either longer than a tenth of the sample time. Plant
simulation over scipy at equal accuracy; batch throughput."""


@dataclass(frozen=True)
class BenchConfig:
    """Sizes of one benchmark run."""

    mode: str
    """``"full"`` or ``"quick"`` (or a test's own name)."""
    horizons: tuple[int, ...] = (20, 50)
    """MPC horizons N."""
    mpc_duration: float = 100.0
    """Closed loop length [s] of the MPC benchmark (``/ 0.2 + 1`` steps)."""
    full_throttle_s: float = 150.0
    """Full-throttle plant run [s]."""
    drive_cycle_s: float = 1800.0
    """Drive-cycle plant run [s]."""
    plant_repeats: int = 3
    """Timed runs per method of the full-throttle run (the drive cycle is timed once)."""
    plant_target: float = 1e-6
    """Largest speed error against the reference [m/s] for equal accuracy."""
    vehicles: int = 1000
    """Vehicles in the batch."""
    batch_s: float = 60.0
    """Simulated time per vehicle in the batch [s]."""
    batch_dt: float = 0.1
    """RK4 step of the batch [s]."""
    batch_repeats: int = 5
    """Timed batch calls."""
    require_do_mpc: bool = True
    """Stop with the install hint if do-mpc is missing (else skip it with the reason)."""


FULL = BenchConfig("full")
QUICK = BenchConfig("quick", horizons=(20,), mpc_duration=20.0, full_throttle_s=20.0, drive_cycle_s=60.0,
                    plant_repeats=1, vehicles=100, batch_s=10.0, batch_repeats=2, require_do_mpc=False)


def run_all(config: BenchConfig, progress=None, variants=None) -> dict:
    """Run every benchmark of ``config`` and return the report (the content of ``bench.json``).

    Raises
    ------
    SpeedmpcError
        If do-mpc is missing and ``config.require_do_mpc``.
    """
    say = progress or (lambda message: None)
    names = list(VARIANTS) if variants is None else list(variants)
    if "do_mpc" in names and config.require_do_mpc and not do_mpc_available():
        raise SpeedmpcError(f"{INSTALL_HINT} (or run 'speedmpc bench --quick', which skips it)")
    start = time.perf_counter()
    machine = machine_description()
    model = build_vehicle(load_vehicle("car"))
    benchmarks = {}
    for horizon in config.horizons:
        say(f"MPC N={horizon}: recording the {REFERENCE_VARIANT} closed loop ({config.mpc_duration:g} s)")
        problem = build_problem(model, horizon, config.mpc_duration)
        benchmarks[f"mpc_step_N{horizon}"] = {
            "benchmark": f"MPC step, car speed tracking (reference steps), N = {horizon}, Ts = "
            f"{problem.settings.sample_time:g} s, open-loop replay of the {REFERENCE_VARIANT} closed loop",
            "steps": problem.steps,
            "sample_time_s": problem.settings.sample_time,
            "command_tolerance": COMMAND_TOLERANCE,
            "variants": run_variants(problem, names, say),
        }
    for case, duration, repeats in (
        ("full_throttle", config.full_throttle_s, config.plant_repeats),
        ("drive_cycle", config.drive_cycle_s, 1),
    ):
        report = plant_vs_scipy.run(duration, config.plant_target, repeats, case, say)
        report.pop("machine")
        benchmarks[f"plant_{case}"] = report
    say(f"batch: {config.vehicles} vehicles x {config.batch_s:g} s")
    threads = max(1, machine["cores"])
    benchmarks["batch"] = batch.run(model, config.vehicles, config.batch_s, config.batch_dt, config.batch_repeats,
                                    threads)
    return {
        "mode": config.mode,
        "config": asdict(config),
        "machine": machine,
        "wall_s": time.perf_counter() - start,
        "benchmarks": benchmarks,
        "goals": goals(benchmarks),
    }


def _mpc_goals(key: str, bench: dict) -> list[tuple[str, float | None, bool | None]]:
    """The step goals of one horizon: ``(goal, figure, met)``, figure and met None where not measured."""
    variants = bench["variants"]
    rti, sqp = variants.get("speedmpc_rti_c", {}), variants.get("speedmpc_sqp_c", {})
    acados_rti, acados_sqp = variants.get("acados_rti", {}), variants.get("acados_sqp", {})

    def ratio(a, b):
        return None if a is None or b in (None, 0) else a / b

    def at_most(figure, limit):
        return None if figure is None else figure <= limit

    def under(figure, limit):
        return None if figure is None else figure < limit

    g = GOALS
    rti_median, sqp_median = rti.get("median_ms"), sqp.get("median_ms")
    rti_vs_acados = ratio(rti_median, acados_rti.get("median_ms"))
    rti_p99, rti_max = ratio(rti.get("p99_ms"), rti_median), ratio(rti.get("max_ms"), rti_median)
    feedback = ratio(rti.get("feedback_median_ms"), rti_median)
    sqp_vs_acados = ratio(sqp_median, acados_sqp.get("median_ms"))
    sqp_p99 = ratio(sqp.get("p99_ms"), acados_sqp.get("p99_ms"))
    sqp_max = ratio(sqp.get("max_ms"), acados_sqp.get("max_ms"))
    difference, speedup, caps = (rti.get("max_command_difference_vs_sqp_c"), rti.get("speedup_vs_do_mpc"),
                                 sqp.get("iteration_cap_hits"))
    rows = [
        (f"{key} speedmpc_rti_c commands within {g['rti_command_difference']:g} of speedmpc_sqp_c at every step",
         difference, at_most(difference, g["rti_command_difference"])),
        (f"{key} speedmpc_rti_c median / acados_rti median < 1", rti_vs_acados, under(rti_vs_acados, 1.0)),
        (f"{key} speedmpc_rti_c p99 / median <= {g['rti_p99_over_median']:g}", rti_p99,
         at_most(rti_p99, g["rti_p99_over_median"])),
        (f"{key} speedmpc_rti_c max / median <= {g['rti_max_over_median']:g}", rti_max,
         at_most(rti_max, g["rti_max_over_median"])),
        (f"{key} speedmpc_rti_c feedback / step median <= 1/3", feedback, at_most(feedback, g["rti_feedback_share"])),
        (f"{key} speedmpc_rti_c >= {g['rti_vs_do_mpc']:g}x do-mpc", speedup,
         None if speedup is None else speedup >= g["rti_vs_do_mpc"]),
        (f"{key} speedmpc_sqp_c median / acados_sqp median <= {g['sqp_median_vs_acados_sqp']:g}", sqp_vs_acados,
         at_most(sqp_vs_acados, g["sqp_median_vs_acados_sqp"])),
        (f"{key} speedmpc_sqp_c p99 / acados_sqp p99 < 1", sqp_p99, under(sqp_p99, 1.0)),
        (f"{key} speedmpc_sqp_c max / acados_sqp max < 1", sqp_max, under(sqp_max, 1.0)),
        (f"{key} speedmpc_sqp_c steps at the iteration cap = 0", caps, at_most(caps, 0)),
    ]
    if _horizon(key) == "50":
        limit = g["step_max_share_of_sample_time"] * bench["sample_time_s"] * 1e3
        for name, row in (("speedmpc_rti_c", rti), ("speedmpc_sqp_c", sqp)):
            rows.append((f"{key} {name} max step <= {limit:g} ms (a tenth of the sample time)", row.get("max_ms"),
                         at_most(row.get("max_ms"), limit)))
    return rows


def goals(benchmarks: dict) -> list[dict]:
    """Each goal with the measured figure and whether it is met (``None`` when not measured)."""
    rows = []
    for key, bench in benchmarks.items():
        if key.startswith("mpc_step"):
            rows += [{"goal": goal, "figure": figure, "met": met} for goal, figure, met in _mpc_goals(key, bench)]
        elif key.startswith("plant"):
            for name in (variant for variant in bench["variants"] if variant != "scipy"):
                figure = bench["variants"][name]["speedup_vs_scipy"]
                met = None if figure is None else figure >= GOALS["simulation_vs_scipy"]
                rows.append({"goal": f"{key} {name} >= {GOALS['simulation_vs_scipy']:g}x scipy", "figure": figure,
                             "met": met})
    figure = benchmarks["batch"]["vehicle_s_per_wall_s_per_core"]
    rows.append({"goal": f"batch >= {GOALS['batch_vehicle_s_per_wall_s_per_core']:.0e} vehicle-s per wall-s per core",
                 "figure": figure, "met": figure >= GOALS["batch_vehicle_s_per_wall_s_per_core"]})
    return rows


def _number(value, digits=3) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}g}"


def _measured(row: dict | None) -> bool:
    """Whether an MPC variant row holds measurements (not absent, not skipped)."""
    return bool(row) and "median_ms" in row


def _mpc_benchmarks(report: dict) -> list[tuple[str, dict]]:
    return [(key, bench) for key, bench in report["benchmarks"].items() if key.startswith("mpc_step")]


def _plant_benchmarks(report: dict) -> list[tuple[str, dict]]:
    return [(key, bench) for key, bench in report["benchmarks"].items() if key.startswith("plant")]


def _horizon(key: str) -> str:
    return key.removeprefix("mpc_step_N")


def _summary(report: dict) -> list[str]:
    """The headline figures of this run, each read from the report."""
    lines = ["## Summary", ""]
    for key, bench in _mpc_benchmarks(report):
        variants = bench["variants"]
        base, c, sqp = variants.get("do_mpc"), variants.get("speedmpc_sqp_c"), variants.get("speedmpc_sqp")
        parts = []
        if _measured(c):
            parts.append(f"exported C SQP {_number(c['median_ms'])} ms median (p99 {_number(c['p99_ms'])} ms)")
        if _measured(sqp):
            parts.append(f"in-process SQP {_number(sqp['median_ms'])} ms")
        if _measured(base):
            parts.append(f"do-mpc {_number(base['median_ms'])} ms")
        if not parts:
            continue
        text = f"- **MPC step, N = {_horizon(key)}**: " + ", ".join(parts)
        if _measured(base) and (_measured(c) or _measured(sqp)):
            ratios = [f"{_number(row['speedup_vs_do_mpc'])}x" for row in (c, sqp) if _measured(row)]
            text += f"; {' and '.join(ratios)} do-mpc's median"
        lines.append(text + ".")
    plant = []
    for key, bench in _plant_benchmarks(report):
        rows = bench["variants"]
        fastest = max((name for name in rows if name != "scipy" and rows[name].get("speedup_vs_scipy")),
                      key=lambda name: rows[name]["speedup_vs_scipy"], default=None)
        if fastest is not None:
            plant.append(f"{fastest} {_number(rows[fastest]['speedup_vs_scipy'])}x scipy on the {key[6:]} run")
    if plant:
        lines.append(f"- **Plant simulation** at equal accuracy, fastest method: {'; '.join(plant)}.")
    b = report["benchmarks"]["batch"]
    lines.append(f"- **Batch**: {b['vehicle_s_per_wall_s']:.3g} vehicle-s per wall-s on {b['threads']} threads "
                 f"({b['vehicle_s_per_wall_s_per_core']:.3g} per core).")
    measured = [row for row in report["goals"] if row["met"] is not None]
    met = sum(1 for row in measured if row["met"])
    lines += [f"- **Goals**: {met} of {len(measured)} measured goals met in this run (see Goals at the end).", ""]
    return lines


def _method(report: dict) -> list[str]:
    """How the run is made: one process, one machine, what the files hold."""
    lines = [
        "## How the benchmarks are run",
        "",
        "`speedmpc bench` (what `make bench` runs) measures the three benchmarks below one after another in one "
        "process on one machine, and writes `bench.json` (per benchmark and variant the median, p99 and largest "
        "wall time, the speed-up, failed solves, iteration-cap hits, deadline misses, fallbacks, agreement, and the "
        "machine: CPU, cores, package versions) and this "
        "file, which is generated from `bench.json` alone (`speedmpc.benchmarks.harness.markdown`), so it can be "
        "rewritten from a committed `bench.json` without measuring again. `--quick` is a short run for "
        "development. do-mpc is the `bench` extra (`pip install -e '.[bench]'`); without it a full run stops with "
        "that hint and `--quick` skips it with the reason.",
        "",
        "Every figure is a wall time on this machine, and every speed-up is a ratio of medians measured in the same "
        "run. A machine's speed can drift between runs and within one, and compiled code and Python-bound peers do "
        "not slow down alike; ratios from one run are therefore the figures to compare, absolute times from "
        "different runs less so. For that reason the baseline of the MPC benchmark is replayed twice, first and "
        "last, and both passes are pooled.",
    ]
    drifts = []
    for key, bench in _mpc_benchmarks(report):
        passes = bench["variants"].get("do_mpc", {}).get("median_ms_passes")
        if passes:
            first, second = passes
            drifts.append(f"{100 * abs(first - second) / min(first, second):.0f} % at N = {_horizon(key)}")
    if drifts:
        lines[-1] += f" In this run do-mpc's two passes differ in median by {' and '.join(drifts)}."
    lines += [
        "",
        "An MPC variant is a callable `variant(problem) -> VariantRun` (per-step wall times, applied commands, "
        "failed solves), added with `speedmpc.benchmarks.mpc_step.register_variant`; it is then replayed and "
        "checked like the others.",
        "",
    ]
    return lines


def _mpc_section(report: dict) -> list[str]:
    lines = [
        "## 1. MPC step time",
        "",
        "The MPC's optimal control problem (`mpc/controllers/nmpc/problem.py`, default `MPCSettings`: Ts = 0.2 s, "
        "signed effort e in [-1, 1] per interval (throttle max(e, 0), brake max(-e, 0)), single shooting through "
        "the stage map (RK4 of the smooth-gear model anchored at the engaged gear), least-squares speed error and "
        "effort rate, soft comfort acceleration, deceleration and jerk rows with exact L1 and quadratic slack "
        "penalties, the brake's linear cost as a soft row) on a closed loop of reference steps (80 -> 100 -> 70 "
        "-> 90 km/h, flat road), at each horizon N.",
        "",
        f"**Replayed observations.** The IPOPT reference (`solver = \"ipopt\"`, exact Hessian, tolerance 1e-10, "
        f"at most {REFERENCE_MAX_ITER} iterations so that it converges at every step) drives the plant once and "
        "every observation it saw is recorded; every variant is then fed that same observation sequence "
        "(open-loop replay), so all solve the same problems, whatever their own commands would have done to the "
        f"vehicle. A variant agrees if its applied throttle and brake are within {COMMAND_TOLERANCE:g} (of full "
        "scale) of the recorded, converged ones at every step where neither failed (`compared steps`); the largest "
        "difference to the exported C SQP step is shown too. Times are wall times per step.",
        "",
        "**Identical for speedmpc and do-mpc**: the stage map (do-mpc gets a `discrete` model whose step is the "
        "problem's own CasADi function), the horizon, the parameter vector of each solve (shaped reference, grade "
        "and wind preview, payload, engaged gear, shift-schedule throttle, built by the project's C step), every "
        "cost term and weight, every soft row with its L1 and quadratic weight, the effort bounds, the "
        "observations and the agreement test.",
        "",
        "**Different**: (1) formulation: do-mpc states the problem stage-wise (multiple shooting): the next "
        "speed and load are algebraic states (so that the rows of an interval are rows of its stage), the "
        "previous interval's acceleration is an extra state for the jerk rows, each soft row has an explicit "
        "slack input (>= 0) and a nonlinear constraint `c - s <= 0`, the effort rate is its `rterm`, and the "
        "engine load is bounded to [0, 1.5], which no rollout meets (without it IPOPT's iterates leave the "
        "physical region and a warm-started solve takes about ten times the iterations). At the plans checked "
        "(see the do-mpc row's check) the converged efforts equal the IPOPT reference's on the same parameter "
        "vectors. (2) Solver: do-mpc runs IPOPT with its defaults (MUMPS, tol 1e-8, no `expand`, warm start from "
        "its previous solution), output silenced. (3) What is timed: for do-mpc only `make_step` (filling its "
        "parameters is not timed); for the Python controller the whole `MPCController.step`, which counts "
        "against speedmpc. (4) Failures: speedmpc applies its counted fallback (shifted plan, then PI); do-mpc "
        "applies IPOPT's last iterate regardless (counted here as failed).",
        "",
        "The variants:",
        "",
        "- **speedmpc_ipopt**: the IPOPT reference, warm-started from its shifted plan; its closed loop is the "
        "recorded one.",
        "- **speedmpc_sqp**: the compiled C step called from Python (ctypes): Gauss-Newton SQP, the condensed QP "
        "solved by the step's interior-point solver, a backtracking line search on the exact-penalty merit, "
        "iterated until the step's infinity norm is below 1e-6 (at most `max_iter` = 30 iterations; a step at the "
        "cap applies its last iterate with the status `Maximum_Iterations_Exceeded` and counts in `cap hits`).",
        "- **speedmpc_rti**: the same step as a real-time iteration: one linearisation and QP (the preparation), "
        "then the feedback for the measured state; it never waits for convergence.",
        "- **speedmpc_sqp_c**, **speedmpc_rti_c**: the same step exported as C (`speedmpc export-c`), built with "
        "gcc -O2 -fno-math-errno -fno-semantic-interposition (the export's Makefile) and fed the same observations "
        "by the export's `speedmpc_replay`, which times every `speedmpc_step` call in C on one workspace, so warm "
        "starts carry over as in a controller. It is the Python controller's implementation, so their commands "
        "must be identical (checked below). The C step has no PI fallback: a step that returns no command counts "
        "as failed.",
        "- **do_mpc**: as above, replayed twice (first and after all other variants), both passes pooled.",
        "",
        "Columns: `cap hits` are steps whose status is `Maximum_Iterations_Exceeded`, `deadline misses` steps that "
        "ran out of the step's time budget (the sample time), `fallbacks` steps whose command is not the step's "
        "own solution; `feedback median` is the RTI feedback phase's time measured in C.",
        "",
    ]
    for _key, bench in _mpc_benchmarks(report):
        lines += [f"### {bench['benchmark']}", "",
                  "| variant | median ms | p99 ms | max ms | feedback median ms | speed-up vs do-mpc | failed solves "
                  "| cap hits | deadline misses | fallbacks | compared steps | max command diff | p99 command diff "
                  "| max diff vs sqp_c | agrees |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for name, row in bench["variants"].items():
            if "skipped" in row:
                lines.append(f"| {name} | skipped: {row['skipped']} |" + "  |" * 13)
                continue
            lines.append(
                f"| {name} | {_number(row['median_ms'])} | {_number(row['p99_ms'])} | {_number(row['max_ms'])} | "
                f"{_number(row.get('feedback_median_ms'))} | {_number(row['speedup_vs_do_mpc'])} | "
                f"{row['failed_solves']} / {row['steps']} | {_number(row.get('iteration_cap_hits'))} | "
                f"{_number(row.get('deadline_misses'))} | {_number(row.get('fallbacks'))} | "
                f"{row['compared_steps']} | {_number(row['max_command_difference'])} | "
                f"{_number(row['p99_command_difference'])} | {_number(row.get('max_command_difference_vs_sqp_c'))} | "
                f"{_number(row['agrees'])} |"
            )
        for name, row in bench["variants"].items():
            if "same_step_as" in row:
                lines.append(
                    f"\n{name} against {row['same_step_as']} (the same step called from Python): identical "
                    f"commands: {_number(row['identical_commands'])} (largest difference "
                    f"{_number(row['max_difference_to_same_step'])})."
                )
            if row.get("max_effort_difference_vs_reference_ipopt") is not None:
                lines.append(
                    f"\n{name}'s converged plans against the IPOPT reference on the same parameter vectors and "
                    f"start (steps {', '.join(map(str, row['reference_check_steps']))}): largest effort difference "
                    f"{row['max_effort_difference_vs_reference_ipopt']:.2g}."
                )
            if "median_ms_passes" in row:
                first, second = row["median_ms_passes"]
                lines.append(
                    f"\n{name} was replayed before and after the other variants: medians {first:.3g} and "
                    f"{second:.3g} ms (the table pools both passes); same commands in both: "
                    f"{_number(row['same_commands_both_passes'])}."
                )
        lines += _mpc_reading(bench)
        lines.append("")
    return lines


def _mpc_reading(bench: dict) -> list[str]:
    """Sentences on one horizon's table, each computed from its rows."""
    variants = bench["variants"]
    notes = []
    spread = [f"{name} {row['p99_ms'] / row['median_ms']:.3g}x" for name, row in variants.items()
              if _measured(row) and row["median_ms"] > 0]
    if spread:
        notes.append(f"p99 over median: {', '.join(spread)}.")
    disagree = [name for name, row in variants.items() if _measured(row) and not row["agrees"]]
    if disagree:
        details = [f"{name} (largest difference {_number(variants[name]['max_command_difference'])}, "
                   f"{variants[name]['failed_solves']} failed or rejected steps)" for name in disagree]
        notes.append(f"Not within the {bench['command_tolerance']:g} agreement tolerance: {', '.join(details)}.")
    agree = [name for name, row in variants.items() if _measured(row) and row["agrees"]]
    if agree:
        notes.append(f"Within it: {', '.join(agree)}.")
    return ["", " ".join(notes)] if notes else []


def _plant_section(report: dict) -> list[str]:
    lines = [
        "## 2. Plant simulation vs scipy",
        "",
        "`speedmpc.models.simulate.simulate` on the production car (dt = 0.01 s, discrete gears), the same chunked "
        "driver for every method: many steps per integrator call with the gear held, the gearbox replayed over the "
        "states in Python, a new call from the first step where it shifts. `rk` (CasADi RK4, substeps per step) "
        "takes a chunk in one call of a `mapaccum`; the adaptive methods restart where the inputs change, with one "
        "call per run of steps with unchanged inputs and gear: `cvodes` (CasADi CVODES) with the step grid as "
        "output grid, `scipy` (`solve_ivp` DOP853 on the same CasADi right-hand side) with `t_eval` on the step "
        "grid. `rk_compiled` is `rk` with its steps and outputs compiled to C by the system compiler (cached on "
        "disk).",
        "",
        "**Equal accuracy.** The accuracy of a run is its largest speed error against DOP853 at rtol = atol = "
        "1e-13 with the same gear sequence; each method is timed at its loosest setting meeting "
        f"{report['config']['plant_target']:g} m/s, so no method is timed at an accuracy the others do not reach. "
        "Each method's first run at its setting (the accuracy check, which also builds what later runs reuse, such "
        "as the compiled library) is shown apart and not timed. The full-throttle run goes from standstill to top "
        "speed with constant inputs and few shifts, the case where a high-order adaptive method does best. The "
        "drive cycle replays open loop the throttle and brake a PI controller applied in closed loop over the NEDC "
        "repeated to the run's length; its inputs change every 0.2 s sample, so the adaptive methods restart often, "
        "and they are Python functions of time evaluated at every step, the same for every method. RK4 must take "
        "every 0.01 s plant step (the inputs and the gearbox act on it), while `solve_ivp` at its loosest passing "
        "tolerance takes long steps between input changes.",
        "",
        "| run | method | setting | max speed error m/s | first run ms | median ms | p99 ms | max ms | runs "
        "| speed-up vs scipy |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, bench in _plant_benchmarks(report):
        label = f"{key[6:]} ({bench['simulated_s']:g} s, {bench['steps']} steps, {bench['gear_shifts']} shifts)"
        for name, row in bench["variants"].items():
            if row["median_s"] is None:
                lines.append(f"| {label} | {name} | target not met |  |  |  |  |  |  |  |")
                continue
            lines.append(
                f"| {label} | {name} | {json.dumps(row['settings'])} | {_number(row['max_speed_error_mps'])} | "
                f"{_number(1e3 * row['first_run_s'], 4)} | {_number(row['median_ms'], 4)} | "
                f"{_number(row['p99_ms'], 4)} | {_number(row['max_ms'], 4)} | "
                f"{row['runs']} | {_number(row['speedup_vs_scipy'])} |"
            )
    return lines


def _batch_section(report: dict) -> list[str]:
    b = report["benchmarks"]["batch"]
    c = b["check"]
    return [
        "",
        "## 3. Batch throughput",
        "",
        f"{b['benchmark']}: `ode_smooth` integrated by a CasADi RK4 `mapaccum` over the steps ({b['evaluation']}), "
        f"`Function.map` over the vehicles with `thread` parallelisation on {b['threads']} threads; payload 0-500 kg, "
        "grade -3..+5 %, constant throttle 0.3-1, from rest. Throughput is vehicle-seconds simulated per wall "
        "second, and per core used. The batch is checked against a few of its vehicles re-simulated alone: the "
        "same RK4 map called for one vehicle (must agree to rounding) and a tight CVODES integration of the same "
        "right-hand side (the accuracy of the fixed step).",
        "",
        "| median ms | p99 ms | max ms | vehicle-s per wall-s | per core |",
        "|---|---|---|---|---|",
        f"| {_number(b['median_ms'], 4)} | {_number(b['p99_ms'], 4)} | {_number(b['max_ms'], 4)} | "
        f"{b['vehicle_s_per_wall_s']:.3g} | {b['vehicle_s_per_wall_s_per_core']:.3g} |",
        "",
        f"Check on {c['vehicles_checked']} vehicles of the batch re-simulated alone: largest speed difference to the "
        f"same RK4 map called for one vehicle {c['max_speed_difference_same_map_mps']:.2g} m/s; largest speed "
        f"error of the fixed step against CVODES at 1e-10 {c['max_speed_error_vs_cvodes_1e-10_mps']:.2g} m/s.",
        "",
    ]


def _goals_section(report: dict) -> list[str]:
    lines = [
        "## Goals",
        "",
        "The targets (`GOALS` in `speedmpc.benchmarks.harness`): the C real-time iteration within "
        f"{GOALS['rti_command_difference']:g} of the converged C SQP's commands at every step, faster than acados "
        f"SQP_RTI at the median, its p99 within {GOALS['rti_p99_over_median']:g}x and its max within "
        f"{GOALS['rti_max_over_median']:g}x its own median, the feedback phase at most a third of the step, at least "
        f"{GOALS['rti_vs_do_mpc']:g}x do-mpc; the converged C SQP at most {GOALS['sqp_median_vs_acados_sqp']:g}x "
        "acados SQP's median, with p99 and max below acados SQP's and no step at the iteration cap; at N = 50 no "
        "step of either longer than a tenth of the sample time; each plant method at least "
        f"{GOALS['simulation_vs_scipy']:g}x scipy at equal accuracy; the batch at least "
        f"{GOALS['batch_vehicle_s_per_wall_s_per_core']:.0e} vehicle-s per wall-s per core. Whether each is met is "
        "computed from this run's figures.",
        "",
        "| goal | figure | met |",
        "|---|---|---|",
    ]
    for row in report["goals"]:
        met = "not measured" if row["met"] is None else _number(row["met"])
        lines.append(f"| {row['goal']} | {_number(row['figure'])} | {met} |")
    met = [row["goal"] for row in report["goals"] if row["met"]]
    lines += ["", f"Met in this run: {'; '.join(met)}." if met else "No goal was met in this run."]
    lines.append("")
    return lines


def markdown(report: dict) -> str:
    """``bench.md`` from a report (the content of ``bench.json``, as returned by :func:`run_all` or loaded
    from the file): the headline, how each benchmark is made, what is identical and what differs, the
    tables, and the goals with whether this run met them."""
    m = report["machine"]
    lines = [
        "# Benchmarks against peers",
        "",
        f"Measured in one run ({report['mode']} mode, {report['wall_s']:.0f} s) on {m['cpu']}, {m['cores']} cores, "
        f"{m['system']}; Python {m['python']}, CasADi {m['casadi']}, do-mpc {m['do-mpc']}, NumPy {m['numpy']}, "
        f"SciPy {m['scipy']}. Written by `speedmpc bench`; the figures below are the ones in `bench.json`.",
        "",
    ]
    lines += _summary(report)
    lines += _method(report)
    lines += _mpc_section(report)
    lines += _plant_section(report)
    lines += _batch_section(report)
    lines += _goals_section(report)
    return "\n".join(lines)


def write_report(report: dict, out: str | Path) -> list[Path]:
    """Write ``bench.json`` and ``bench.md`` (:func:`markdown`) into ``out`` atomically; returns the paths."""
    out = Path(out)
    return [
        write_text(out / "bench.json", json.dumps(report, indent=2) + "\n"),
        write_text(out / "bench.md", markdown(report)),
    ]
