"""Aggregate a sweep's finished runs: ``aggregate.csv``, ``aggregate.md`` and summary plots.

One row per run: base scenario, vehicle, controller, the swept parameters (file units) and
every metric of :data:`speedmpc.mpc.simulation.metrics.METRIC_NAMES`, plus ``not_ok_samples`` (samples whose
status was not ``ok``). ``summary.png`` shows each metric of :data:`SUMMARY_METRICS`
against one swept parameter (``payload_kg`` when swept), one line per controller, one
panel per combination of the other swept parameters (runs differing only in parameters
not shown are averaged; with more than :data:`MAX_PANELS` combinations, one panel per base
scenario).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from speedmpc.mpc.atomic import save_figure, write_text
from speedmpc.mpc.reporting.formats import COLORS, METRIC_LABELS, cell, csv_table, markdown_table
from speedmpc.mpc.simulation.metrics import METRIC_NAMES

SUMMARY_METRICS = ("rms_speed_error_mps", "fuel_l_per_100km")
AGGREGATE_FILES = ("aggregate.csv", "aggregate.md", "summary.png")
"""The files :func:`write_aggregate` writes into a store folder (CSV, Markdown, figure)."""
MAX_PANELS = 8
TABLE_METRICS = (
    "rms_speed_error_mps",
    "max_speed_error_mps",
    "rms_jerk_mps3",
    "comfort_violations",
    "fuel_l_per_100km",
    "solve_time_median_ms",
    "fallbacks",
    "not_ok_samples",
)


def _vehicle(record: dict) -> str:
    return Path(str(record["scenario"].get("vehicle", ""))).stem


def aggregate_rows(records: list[dict], parameters: list[str]) -> list[dict]:
    """One row per finished run (see module docstring); missing values are ``nan``."""
    rows = []
    for record in records:
        metrics = record["metrics"]
        failures = {k: v for k, v in record.get("failures", {}).items() if k != "fallback_applied"}
        row = {
            "key": record["key"],
            "scenario": record["base_scenario"],
            "vehicle": _vehicle(record),
            "controller": record["controller"],
        }
        for name in parameters:
            row[name] = record["parameters"].get(name, math.nan)
        for name in METRIC_NAMES:
            value = metrics.get(name)
            row[name] = math.nan if value is None else value
        row["not_ok_samples"] = int(sum(failures.values()))
        rows.append(row)
    return rows


def _x_parameter(rows: list[dict], parameters: list[str]) -> str | None:
    numeric = [
        p for p in parameters if all(isinstance(r[p], (int, float)) for r in rows) and len({r[p] for r in rows}) > 1
    ]
    if "payload_kg" in numeric:
        return "payload_kg"
    return numeric[0] if numeric else None


def summary_figure(rows: list[dict], parameters: list[str]) -> Figure | None:
    """Each summary metric against the x parameter, one line per controller (``None``: nothing swept)."""
    x_name = _x_parameter(rows, parameters)
    if x_name is None:
        return None
    others = [p for p in parameters if p != x_name]

    def group_of(row):
        return (row["scenario"], *(row[p] for p in others))

    groups = list(dict.fromkeys(group_of(r) for r in rows))
    if len(groups) > MAX_PANELS:

        def group_of(row):
            return (row["scenario"],)

        groups = list(dict.fromkeys(group_of(r) for r in rows))
        others = []
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    fig = Figure(figsize=(3.2 * len(groups) + 1.0, 2.6 * len(SUMMARY_METRICS)), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(SUMMARY_METRICS), len(groups), squeeze=False))
    for column, group in enumerate(groups):
        title = group[0] + "".join(f"\n{p} = {cell(v)}" for p, v in zip(others, group[1:]))
        axes[0, column].set_title(title, fontsize="small")
        for line, metric in enumerate(SUMMARY_METRICS):
            ax = axes[line, column]
            for controller in controllers:
                chosen = [r for r in rows if group_of(r) == group and r["controller"] == controller]
                xs = sorted({r[x_name] for r in chosen})
                ys = [np.nanmean([r[metric] for r in chosen if r[x_name] == x]) for x in xs]
                ax.plot(xs, ys, marker="o", ms=3, lw=1.2, label=controller, color=COLORS.get(controller))
            ax.grid(True, alpha=0.3)
            if column == 0:
                ax.set_ylabel(METRIC_LABELS.get(metric, metric), fontsize="small")
            if line == len(SUMMARY_METRICS) - 1:
                ax.set_xlabel(x_name)
    axes[0, 0].legend(fontsize="small")
    return fig


def write_aggregate(
    out_dir: str | Path,
    study_name: str,
    description: str,
    records: list[dict],
    parameters: list[str],
    counts: dict[str, int],
) -> list[Path]:
    """Write ``aggregate.csv``, ``aggregate.md`` and ``summary.png`` into ``out_dir``; return the paths."""
    out = Path(out_dir)
    csv_name, md_name, figure_name = AGGREGATE_FILES
    rows = aggregate_rows(records, parameters)
    header = ["key", "scenario", "vehicle", "controller", *parameters, *METRIC_NAMES, "not_ok_samples"]
    written = [write_text(out / csv_name, csv_table([[cell(r[c]) for c in header] for r in rows], header))]
    columns = ["scenario", "controller", *parameters, *TABLE_METRICS]
    status = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
    text = (
        f"# Sweep {study_name}\n\n{description}\n\nWritten by `speedmpc sweep`; runs: {status}. "
        "One record per run is in `runs/` (key = hash of the run's parameters); metric definitions in "
        "`mpc/simulation/metrics.py`; `not_ok_samples` counts samples whose controller status was not `ok` "
        "(for the MPC a step that fell back, counted in `fallbacks`, or ended at the iteration cap with its "
        "last iterate applied).\n\n" + markdown_table(rows, columns)
    )
    written.append(write_text(out / md_name, text))
    fig = summary_figure(rows, parameters)
    if fig is not None:
        written.append(save_figure(fig, out / figure_name, dpi=110))
    return written
