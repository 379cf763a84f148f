"""All benchmarks against peers in one run: ``bench.json`` and ``bench.md``.

1. MPC step time (:mod:`speedmpc.benchmarks.mpc_step`): do-mpc and the speedmpc solvers on the same
   problem and observations, at each horizon.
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
from speedmpc.benchmarks.mpc_step import COMMAND_TOLERANCE, REFERENCE_VARIANT, VARIANTS, build_problem, run_variants
from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.errors import SpeedmpcError
from speedmpc.models.vehicle_file import load_vehicle
from speedmpc.mpc.atomic import write_text

GOALS = {
    "mpc_sqp_rti_vs_do_mpc": 10.0,
    "mpc_generated_c_vs_do_mpc": 200.0,
    "mpc_generated_c_p99_over_median": 3.0,
    "simulation_vs_scipy": 20.0,
    "batch_vehicle_s_per_wall_s_per_core": 1e5,
}
"""Targets: speed-up of the in-process SQP/RTI and of the generated C over do-mpc (the C also with a
p99 within 3 times its median), of simulation over scipy, batch throughput."""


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


def goals(benchmarks: dict) -> list[dict]:
    """Each goal with the measured figure and whether it is met (``None`` when not measured)."""
    rows = []
    for key, bench in benchmarks.items():
        if key.startswith("mpc_step"):
            for name in ("speedmpc_sqp", "speedmpc_rti"):
                row = bench["variants"].get(name, {})
                figure = row.get("speedup_vs_do_mpc")
                met = None if figure is None else figure >= GOALS["mpc_sqp_rti_vs_do_mpc"] and row["agrees"]
                rows.append({"goal": f"{key} {name} >= {GOALS['mpc_sqp_rti_vs_do_mpc']:g}x do-mpc (and agrees)",
                             "figure": figure, "met": met})
            row = bench["variants"].get("speedmpc_c", {})
            figure = row.get("speedup_vs_do_mpc")
            met = None if figure is None else figure >= GOALS["mpc_generated_c_vs_do_mpc"] and row["agrees"]
            rows.append({"goal": f"{key} speedmpc_c >= {GOALS['mpc_generated_c_vs_do_mpc']:g}x do-mpc (and agrees)",
                         "figure": figure, "met": met})
            ratio = row["p99_ms"] / row["median_ms"] if "median_ms" in row else None
            met = None if ratio is None else ratio <= GOALS["mpc_generated_c_p99_over_median"]
            rows.append({"goal": f"{key} speedmpc_c p99 <= {GOALS['mpc_generated_c_p99_over_median']:g}x its median",
                         "figure": ratio, "met": met})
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


def markdown(report: dict) -> str:
    """``bench.md``: what was measured, how, the tables, the goals and the machine."""
    m = report["machine"]
    lines = [
        "# Benchmarks against peers",
        "",
        f"Measured in one run ({report['mode']} mode, {report['wall_s']:.0f} s) on {m['cpu']}, {m['cores']} cores, "
        f"{m['system']}; Python {m['python']}, CasADi {m['casadi']}, do-mpc {m['do-mpc']}, NumPy {m['numpy']}, "
        f"SciPy {m['scipy']}. Written by `speedmpc bench`; the figures below are the ones in `bench.json`.",
        "",
        "## 1. MPC step time",
        "",
        "The car speed-tracking problem of `mpc/nmpc.py` (default `MPCSettings`: Ts = 0.2 s, RK4 multiple "
        "shooting, tracking, input-rate, brake and throttle-brake-overlap terms, soft comfort acceleration, "
        "deceleration and jerk limits as exterior quadratic penalties, speed >= 0 and inputs in [0, 1]) on a "
        "closed loop of reference steps (80 -> 100 -> 70 -> 90 km/h, flat road). The speedmpc IPOPT controller "
        "drives the plant once and every observation it saw is recorded; every variant is then fed that same "
        "observation sequence (open-loop replay), so all solve the same problems. A variant agrees if its applied "
        f"throttle and brake are within {COMMAND_TOLERANCE:g} (of full scale) of the recorded ones at every step "
        "where neither failed. Times are wall times per step.",
        "",
        "- **speedmpc variants**: the time of `MPCController.step` (reference shaping, parameters, warm start, "
        "solve, status and bound checks). IPOPT: exact Hessian, tol 1e-6, warm start. SQP: Gauss-Newton "
        "`sqpmethod` + `qrqp`, up to 8 line-search trials per iteration, iterated until the KKT residuals "
        "meet primal 1e-6 and dual 1e-4 (at most 100 iterations). RTI: the same iterations capped at 3 per "
        "sample, never waits for convergence.",
        "- **do-mpc**: a `discrete` do-mpc model whose right-hand side is the OCP's own one-step map (the same "
        "CasADi RK4 function), the same parameters per solve (shaped reference, preview, engaged gear, "
        "shift-schedule throttle), the same cost terms and weights and the same bounds. Differences: do-mpc's "
        "stage cost sees only a stage's start state, so the accelerations of the two previous intervals are two "
        "extra states and the comfort terms are switched per stage by time-varying parameters (same optimum, "
        "2 more states per stage); IPOPT runs with do-mpc's defaults (MUMPS, tol 1e-8, no `expand`, warm "
        "start from its previous solution) with output silenced; only `make_step` is timed (filling its "
        "parameters is not). It is replayed twice, first and after all other variants, and its statistics "
        "pool both passes, so that a drift of the machine's speed during the run shows and is shared.",
        "- **speedmpc_sqp_mx**: the SQP controller on the MX form of the OCP, the form the C export is "
        "generated from. **speedmpc_c**: that controller exported as C (`speedmpc export-c`), built with gcc "
        "-O2 -fno-math-errno -fno-semantic-interposition (the export's Makefile) and fed the same observations "
        "by the export's `speedmpc_replay`, which times every "
        "`speedmpc_step` call in C; its commands are also compared with speedmpc_sqp_mx (`twin` columns). "
        "The C step has no PI fallback: a step that returns no command counts as failed.",
        "- A failed solve is counted per variant. speedmpc then applies its counted fallback; do-mpc applies "
        "IPOPT's last iterate regardless (counted here). Steps where either the variant or the reference failed "
        "are left out of the agreement check (`compared_steps`).",
        "",
    ]
    for key, bench in report["benchmarks"].items():
        if not key.startswith("mpc_step"):
            continue
        lines += [f"### {bench['benchmark']}", "",
                  "| variant | median ms | p99 ms | max ms | speed-up vs do-mpc | failed solves | compared steps "
                  "| max command diff | p99 command diff | agrees |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for name, row in bench["variants"].items():
            if "skipped" in row:
                lines.append(f"| {name} | skipped: {row['skipped']} |  |  |  |  |  |  |  |  |")
                continue
            lines.append(
                f"| {name} | {_number(row['median_ms'])} | {_number(row['p99_ms'])} | {_number(row['max_ms'])} | "
                f"{_number(row['speedup_vs_do_mpc'])} | {row['failed_solves']} / {row['steps']} | "
                f"{row['compared_steps']} | {_number(row['max_command_difference'])} | "
                f"{_number(row['p99_command_difference'])} | {_number(row['agrees'])} |"
            )
        for name, row in bench["variants"].items():
            if "twin" in row:
                lines.append(
                    f"\n{name} against its in-process twin {row['twin']}: largest command difference "
                    f"{row['max_difference_to_twin']:.3g}; same failed steps: {_number(row['same_failures_as_twin'])}."
                )
            if "median_ms_passes" in row:
                first, second = row["median_ms_passes"]
                lines.append(
                    f"\n{name} was replayed before and after the other variants: medians {first:.3g} and "
                    f"{second:.3g} ms (the table pools both passes); same commands in both: "
                    f"{_number(row['same_commands_both_passes'])}."
                )
        lines.append("")
    lines += [
        "## 2. Plant simulation vs scipy",
        "",
        "`speedmpc.models.simulate.simulate` on the production car (dt = 0.01 s, discrete gears), the same chunked "
        "driver "
        "for every method: many steps per integrator call with the gear held, the gearbox replayed over the states "
        "in Python, a new call from the first step where it shifts. `rk` (CasADi RK4, substeps per step) takes a "
        "chunk in one call of a `mapaccum`; the adaptive methods restart where the inputs change, with one call "
        "per run of steps with unchanged inputs and gear: `cvodes` (CasADi CVODES) with the step grid as output "
        "grid, `scipy` (`solve_ivp` DOP853 on the same CasADi right-hand side) with `t_eval` on the step grid. "
        "Accuracy: largest speed error against DOP853 at "
        "1e-13 with the same gear sequence; each method is timed at its loosest setting meeting "
        f"{report['config']['plant_target']:g} m/s. The drive cycle replays open loop the throttle and brake a PI "
        "controller applied in closed loop over the NEDC repeated to the run's length. `rk_compiled` is `rk` "
        "with its steps and outputs compiled to C by the system compiler (cached on disk). Each method's first "
        "run at its setting (the accuracy check, which also builds what later runs reuse, such as the compiled "
        "library) is shown apart and not timed.",
        "",
        "| run | method | setting | max speed error m/s | first run ms | median ms | p99 ms | max ms | runs "
        "| speed-up vs scipy |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, bench in report["benchmarks"].items():
        if not key.startswith("plant"):
            continue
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
    b = report["benchmarks"]["batch"]
    c = b["check"]
    lines += [
        "",
        "## 3. Batch throughput",
        "",
        f"{b['benchmark']}: `ode_smooth` integrated by a CasADi RK4 `mapaccum` over the steps ({b['evaluation']}), "
        f"`Function.map` over the vehicles with `thread` parallelisation on {b['threads']} threads; payload 0-500 kg, "
        "grade -3..+5 %, constant throttle 0.3-1, from rest.",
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
        "## Goals",
        "",
        "| goal | figure | met |",
        "|---|---|---|",
    ]
    for row in report["goals"]:
        met = "not measured" if row["met"] is None else _number(row["met"])
        lines.append(f"| {row['goal']} | {_number(row['figure'])} | {met} |")
    lines.append("")
    return "\n".join(lines)


def write_report(report: dict, out: str | Path) -> list[Path]:
    """Write ``bench.json`` and ``bench.md`` into ``out`` atomically; returns the paths."""
    out = Path(out)
    return [
        write_text(out / "bench.json", json.dumps(report, indent=2) + "\n"),
        write_text(out / "bench.md", markdown(report)),
    ]
