"""Write the outputs of ``speedmpc run`` and ``speedmpc compare`` (all atomically).

A closed-loop run writes ``<controller>.csv`` (the time series, columns
:data:`~speedmpc.mpc.simulation.closed_loop.SERIES_COLUMNS` with their units, all at the
controller's sample times), ``metrics.csv`` and ``metrics.json`` (one row per controller:
``controller``, :data:`METRIC_NAMES` and ``status``, ``finished`` or ``failed``; a run that
did not finish has no metrics, its cells are empty and its JSON values ``null``),
``summary.md`` and PNG figures with the controllers overlaid: ``speed.png`` (with the
reference, and the road grade below it when the road has a profile), ``acceleration.png``
(with the comfort limits), ``throttle_brake.png``, ``gear.png`` and ``engine_speed.png``. An
open-loop (thesis) run writes the plant's (``t_s``, ``v_mps``, ``a_mps2``, ``gear``) and the
LPF's (``t_s``, ``v_mps``, ``a_mps2``) trajectories and their times to speed. ``compare``
adds ``compare.csv``, ``compare.md`` and ``compare.png`` across scenarios. A streamed run
(:class:`~speedmpc.mpc.simulation.long_drive.StreamedRun`) wrote its ``<controller>.csv`` while
it ran; its figures show every n-th sample, and ``summary.md`` says so.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from speedmpc.models.constants import KMH
from speedmpc.mpc.atomic import save_figure, write_text
from speedmpc.mpc.controllers.base import OK
from speedmpc.mpc.reporting.formats import METRIC_LABELS, cell, controller_colors, csv_table, json_safe, markdown_table
from speedmpc.mpc.simulation.closed_loop import ResultKind, RunResult, file_columns
from speedmpc.mpc.simulation.following import FOLLOWING_METRIC_NAMES, run_following_metrics
from speedmpc.mpc.simulation.long_drive import StreamedRun
from speedmpc.mpc.simulation.metrics import FINISHED, METRIC_NAMES, reported_metrics
from speedmpc.scenarios.scenario import Scenario

SIGNAL_MARGIN = 0.1
"""Fraction of a signal's range added above and below it on an axis scaled to the signal."""
OPEN_LOOP_PLANT_COLUMNS = ["t_s", "v_mps", "a_mps2", "gear"]
"""Columns of an open-loop run's ``plant_<run>.csv``."""
OPEN_LOOP_LPF_COLUMNS = ["t_s", "v_mps", "a_mps2"]
"""Columns of an open-loop run's ``lpf_<run>.csv``."""


def series_csv(result: RunResult) -> str:
    """The time series of one controller as CSV (:data:`~speedmpc.mpc.simulation.closed_loop.SERIES_COLUMNS`)."""
    columns = file_columns(result.series)
    values = list(columns.values())
    rows = [[cell(col[k]) for col in values] for k in range(len(values[0]))]
    return csv_table(rows, list(columns))


def metrics_rows(results: dict[str, RunResult]) -> list[dict]:
    """One dict per controller: ``controller``, every metric (``nan`` unless it finished), ``status``."""
    return [
        {"controller": name, **reported_metrics(r.metrics, r.status), "status": r.status} for name, r in results.items()
    ]


def following_rows(results: dict[str, RunResult]) -> list[dict]:
    """Per controller that ran with a lead: ``controller`` and the car-following metrics
    (:data:`~speedmpc.mpc.simulation.following.FOLLOWING_METRIC_NAMES`)."""
    rows = []
    for name, result in results.items():
        metrics = run_following_metrics(result.series) if result.status == FINISHED else None
        if metrics is not None:
            rows.append({"controller": name, **metrics})
    return rows


def failures(results: dict[str, RunResult]) -> dict[str, str]:
    """Controller to message of every run that did not finish."""
    return {name: r.message or r.status for name, r in results.items() if r.status != FINISHED}


def _signal_limits(ax, arrays, floor: float = 1e-3) -> None:
    """Scale the y axis of ``ax`` to the finite values of ``arrays`` (lines drawn beside them do not count)."""
    values = np.concatenate([np.asarray(a, dtype=float).ravel() for a in arrays])
    values = values[np.isfinite(values)]
    if not len(values):
        return
    low, high = float(np.min(values)), float(np.max(values))
    pad = max(high - low, floor) * SIGNAL_MARGIN
    ax.set_ylim(low - pad, high + pad)


def _overlay(results, colors, title, ylabel, key, scale=1.0, extra=None, step=False, ax=None) -> Figure:
    fig = None
    if ax is None:
        fig = Figure(figsize=(8.0, 3.2), layout="constrained")
        ax = fig.subplots()
    if extra:
        extra(ax)
    for name, r in results.items():
        y = np.asarray(r.series[key], dtype=float) * scale
        if step:
            ax.step(r.series["t"], y, where="post", label=name, color=colors[name])
        else:
            ax.plot(r.series["t"], y, label=name, color=colors[name], lw=1.2)
    ax.set_title(title)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return fig if fig is not None else ax.figure


def has_road_profile(scenario: Scenario) -> bool:
    """Whether the scenario's road is not flat everywhere (then ``speed.png`` shows the grade)."""
    return any(g != 0 for g in scenario.case.grade.y)


def _speed_figure(scenario: Scenario, results: dict[str, RunResult], colors: dict[str, str]) -> Figure:
    first = next(iter(results.values()))

    def reference(ax):
        ax.plot(first.series["t"], first.series["v_ref"] / KMH, color="black", lw=1.0, ls="--", label="reference")

    title = f"{scenario.name}: speed"
    if not has_road_profile(scenario):
        return _overlay(results, colors, title, "speed [km/h]", "v", 1 / KMH, reference)
    fig = Figure(figsize=(8.0, 4.8), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(2.2, 1.0))
    _overlay(results, colors, title, "speed [km/h]", "v", 1 / KMH, reference, ax=top)
    top.set_xlabel("")
    for name, r in results.items():
        bottom.plot(r.series["t"], 100 * np.tan(r.series["grade"]), color=colors[name], lw=1.0, label=name)
    bottom.axhline(0.0, color="gray", lw=0.6)
    bottom.set_ylabel("road grade [%]")
    bottom.set_xlabel("time [s]")
    bottom.grid(True, alpha=0.3)
    return fig


def run_figures(scenario: Scenario, results: dict[str, RunResult]) -> dict[str, Figure]:
    """The overlaid figures of a closed-loop run, by file name."""
    accel, decel = scenario.case.comfort.accel, scenario.case.comfort.decel
    colors = controller_colors(results)

    def limits(ax):
        for value, label in ((accel, f"comfort limits ({accel:g}, {-decel:g} m/s²)"), (-decel, None)):
            ax.axhline(value, color="gray", ls=":", lw=1.0, label=label)

    name = scenario.name
    acceleration = _overlay(results, colors, f"{name}: acceleration", "acceleration [m/s²]", "a", extra=limits)
    _signal_limits(acceleration.axes[0], [r.series["a"] for r in results.values()], floor=0.1)
    gear = _overlay(results, colors, f"{name}: gear", "gear", "gear", step=True)
    gear.axes[0].yaxis.set_major_locator(MaxNLocator(integer=True))
    figs = {
        "speed.png": _speed_figure(scenario, results, colors),
        "acceleration.png": acceleration,
        "gear.png": gear,
        "engine_speed.png": _overlay(
            results, colors, f"{name}: engine speed", "engine speed [rpm]", "engine_speed", 60 / (2 * math.pi)
        ),
    }
    fig = Figure(figsize=(8.0, 4.4), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)
    for controller, r in results.items():
        top.plot(r.series["t"], r.series["throttle"], label=controller, color=colors[controller], lw=1.0)
        bottom.plot(r.series["t"], r.series["brake"], label=controller, color=colors[controller], lw=1.0)
    top.set_title(f"{name}: throttle and brake")
    top.set_ylabel("throttle [-]")
    bottom.set_ylabel("brake [-]")
    bottom.set_xlabel("time [s]")
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
    top.set_ylim(-0.05, 1.05)
    _signal_limits(bottom, [[0.0], *(r.series["brake"] for r in results.values())], floor=0.01)
    top.legend(loc="best", fontsize="small")
    figs["throttle_brake.png"] = fig
    return figs


def summary_markdown(scenario: Scenario, results: dict[str, RunResult]) -> str:
    """``summary.md`` of a closed-loop run."""
    rows = metrics_rows(results)
    main = [
        "controller",
        "rms_speed_error_mps",
        "max_speed_error_mps",
        "overshoot_mps",
        "rms_accel_mps2",
        "rms_jerk_mps3",
        "comfort_violations",
        "energy_wheel_kwh",
        "fuel_l_per_100km",
        "solve_time_median_ms",
        "solve_time_p99_ms",
        "fallbacks",
        "deadline_misses",
        "status",
    ]
    how = {
        ResultKind.CLOSED_LOOP: "closed loop on the plant",
        ResultKind.COSTED_TRAJECTORY: "trajectory costed on the vehicle",
    }
    notes = [
        f"- `{name}` ({how[r.kind]}): {r.message}; status {r.status}"
        + (f"; {r.note}" if isinstance(r, StreamedRun) else "")
        for name, r in results.items()
    ]
    following = following_rows(results)
    lead = (
        "\nFollowing the lead (`following.csv`; definitions in `mpc/simulation/following.py`):\n\n"
        + markdown_table(following, ["controller", *FOLLOWING_METRIC_NAMES])
        if following
        else ""
    )
    return (
        f"# {scenario.name}\n\n{scenario.description}\n\nVehicle: {scenario.vehicle.name}; "
        f"{scenario.case.duration:g} s at a sample time of {scenario.sample_time:g} s.\n\n"
        + markdown_table(rows, main)
        + lead
        + "\nAll metrics are in `metrics.csv`; definitions in `mpc/simulation/metrics.py`.\n\n"
        + "\n".join(notes)
        + "\n"
    )


def write_run(out_dir: str | Path, scenario: Scenario, results: dict) -> list[Path]:
    """Write every output of one scenario run into ``out_dir``; return the paths written.

    A :class:`~speedmpc.mpc.simulation.long_drive.StreamedRun` has written its series already, to
    ``out_dir/<controller>.csv`` (it is listed, not written again).
    """
    out = Path(out_dir)
    if scenario.kind == "open_loop":
        return _write_open_loop(out, scenario, results)
    written = [_series_file(out, name, r) for name, r in results.items()]
    rows = metrics_rows(results)
    written.append(
        write_text(
            out / "metrics.csv",
            csv_table([[cell(row[c]) for c in row] for row in rows], ["controller", *METRIC_NAMES, "status"]),
        )
    )
    written.append(
        write_text(
            out / "metrics.json",
            json.dumps(
                {
                    "scenario": scenario.name,
                    "vehicle": scenario.vehicle.name,
                    "controllers": [{k: json_safe(v) for k, v in row.items()} for row in rows],
                },
                indent=2,
            )
            + "\n",
        )
    )
    following = following_rows(results)
    if following:
        written.append(write_text(out / "following.csv", csv_table(
            [[cell(row[c]) for c in row] for row in following], ["controller", *FOLLOWING_METRIC_NAMES])))
    written.append(write_text(out / "summary.md", summary_markdown(scenario, results)))
    for file, fig in run_figures(scenario, results).items():
        written.append(save_figure(fig, out / file, dpi=110))
    return written


def _series_file(out: Path, name: str, result: RunResult) -> Path:
    """``out/<name>.csv``: written from the series, or, for a streamed run, the file it streamed to."""
    path = out / f"{name}.csv"
    if not isinstance(result, StreamedRun):
        return write_text(path, series_csv(result))
    if result.series_path is None or Path(result.series_path).resolve() != path.resolve():
        raise ValueError(f"write_run: the streamed run of {name} wrote its series to {result.series_path}, not {path}")
    return path


def _write_open_loop(out: Path, scenario: Scenario, results: dict) -> list[Path]:
    written = []
    lines = [
        f"# {scenario.name}\n",
        f"{scenario.description}\n",
        "| run | plant time [s] | LPF time [s] |",
        "|---|---|---|",
    ]
    fig = Figure(figsize=(8.0, 5.0), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)
    for label, (plant, lpf) in results.items():
        target = scenario.open_loop.lpf_desired_speed if label == "full" else float(label.split("-")[1]) * KMH
        rows = [[cell(t), cell(v), cell(a), cell(g)] for t, v, a, g in zip(plant.t, plant.v, plant.a, plant.gear)]
        written.append(write_text(out / f"plant_{label}.csv", csv_table(rows, OPEN_LOOP_PLANT_COLUMNS)))
        lpf_a = np.append(lpf.a, lpf.a[-1] if len(lpf.a) else 0.0)
        rows = [[cell(t), cell(v), cell(a)] for t, v, a in zip(lpf.t, lpf.v, lpf_a)]
        written.append(write_text(out / f"lpf_{label}.csv", csv_table(rows, OPEN_LOOP_LPF_COLUMNS)))
        lines.append(f"| {label} | {cell(plant.time_to_speed(target))} | {cell(lpf.time_to_speed(target))} |")
        line = top.plot(plant.t, plant.v / KMH, label=f"plant {label}")[0]
        top.plot(lpf.t, lpf.v / KMH, ls="--", color=line.get_color(), label=f"LPF {label}")
        bottom.plot(plant.t, plant.a, color=line.get_color())
        bottom.plot(lpf.t, lpf_a, ls="--", color=line.get_color())
    top.set_ylabel("speed [km/h]")
    top.set_title(f"{scenario.name}: plant (solid) and thesis LPF (dashed), throttle {scenario.open_loop.throttle:g}")
    top.legend(fontsize="small")
    bottom.set_ylabel("acceleration [m/s²]")
    bottom.set_xlabel("time [s]")
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
    written.append(save_figure(fig, out / "speed_acceleration.png", dpi=110))
    written.append(write_text(out / "summary.md", "\n".join(lines) + "\n\nTimes are to the run's target speed.\n"))
    return written


def compare_rows(runs: list[tuple[Scenario, dict[str, RunResult]]]) -> list[dict]:
    """Rows of the cross-scenario table: scenario, vehicle, controller, every metric."""
    rows = []
    for scenario, results in runs:
        for row in metrics_rows(results):
            statuses = results[row["controller"]].series["solver_status"]
            not_ok = int(np.count_nonzero(statuses != OK))
            rows.append(
                {
                    "scenario": scenario.name,
                    "vehicle": "truck" if scenario.heavy else "car",
                    **row,
                    "not_ok_samples": not_ok,
                }
            )
    return rows


def compare_figure(rows: list[dict]) -> Figure:
    """Grouped bars of the headline metrics per scenario and controller."""
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    colors = controller_colors(controllers)
    fig = Figure(figsize=(10.0, 2.6 * len(METRIC_LABELS)), layout="constrained")
    axes = fig.subplots(len(METRIC_LABELS), 1, sharex=True)
    width = 0.8 / max(len(controllers), 1)
    x = np.arange(len(scenarios))
    for ax, (metric, label) in zip(axes, METRIC_LABELS.items()):
        for i, controller in enumerate(controllers):
            values = [
                next((r[metric] for r in rows if r["scenario"] == s and r["controller"] == controller), math.nan)
                for s in scenarios
            ]
            ax.bar(
                x + (i - (len(controllers) - 1) / 2) * width,
                values,
                width,
                label=controller,
                color=colors[controller],
            )
        ax.set_ylabel(label)
        ax.grid(True, axis="y", alpha=0.3)
        if metric == "solve_time_median_ms":
            ax.set_yscale("log")
    axes[0].legend(ncols=len(controllers), fontsize="small")
    axes[-1].set_xticks(x, scenarios, rotation=20, ha="right")
    return fig


def write_compare(out_dir: str | Path, runs: list[tuple[Scenario, dict[str, RunResult]]]) -> list[Path]:
    """Write ``compare.csv``, ``compare.md`` and ``compare.png`` (per-scenario folders written by the caller)."""
    out = Path(out_dir)
    rows = compare_rows(runs)
    header = ["scenario", "vehicle", "controller", *METRIC_NAMES, "not_ok_samples", "status"]
    written = [write_text(out / "compare.csv", csv_table([[cell(r[c]) for c in header] for r in rows], header))]
    columns = [
        "scenario",
        "controller",
        "rms_speed_error_mps",
        "max_speed_error_mps",
        "rms_jerk_mps3",
        "comfort_violations",
        "fuel_l_per_100km",
        "solve_time_median_ms",
        "solve_time_p99_ms",
        "fallbacks",
        "deadline_misses",
        "not_ok_samples",
        "status",
    ]
    text = (
        "# MPC vs PI vs LPF across the bundled closed-loop scenarios\n\nWritten by `speedmpc compare`; "
        "one folder per scenario holds its time series, metrics and figures. `not_ok_samples` counts samples "
        "whose status was not `ok`: MPC steps that failed (each replaced by a counted fallback) or ended at "
        "the iteration cap (their last iterate applied) and, for the LPF, "
        "samples at which the vehicle cannot deliver the LPF's trajectory (the LPF knows no vehicle forces). "
        "`status` is `finished` or `failed` (a run that failed has no metrics).\n\n" + markdown_table(rows, columns)
    )
    written.append(write_text(out / "compare.md", text))
    written.append(save_figure(compare_figure(rows), out / "compare.png", dpi=110))
    return written
