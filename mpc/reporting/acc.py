"""Write the outputs of ``speedmpc acc`` (all atomically).

``acc.json`` (per maneuver and controller: the car-following metrics of
:mod:`speedmpc.mpc.simulation.following` and the step's fallbacks and solve times; per platoon
run of :mod:`speedmpc.mpc.simulation.platoon_study`: ``simulation``, ``controller``,
``time_gap_s``, ``amplification``, ``max_gamma`` and how they were measured), ``acc.md`` (the
same as tables), ``<maneuver>.png`` (gap, speeds, and acceleration against the ISO 15622
envelope over time) and ``platoon.png`` (the oscillation along the platoon and ``|Γ|``).
Units are in the names.
"""

from __future__ import annotations

import json
from pathlib import Path

from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from speedmpc.models.constants import KMH
from speedmpc.mpc.atomic import save_figure, write_text
from speedmpc.mpc.controllers.base import OK
from speedmpc.mpc.reporting.formats import controller_colors, json_safe, markdown_table
from speedmpc.mpc.simulation.following import FOLLOWING_METRIC_NAMES, envelope, run_following_metrics

STEP_METRICS = ("fallbacks", "deadline_misses", "solve_time_median_ms", "solve_time_p99_ms")
"""Metrics of the controller's computation reported beside the car-following ones, with ``not_ok_samples``
(samples whose status is not ``ok``: an MPC step at its iteration cap, a costed sample the vehicle cannot
deliver)."""


def maneuver_rows(results: dict) -> dict[str, dict]:
    """Per controller: the car-following metrics and :data:`STEP_METRICS` of one maneuver's runs."""
    rows = {}
    for name, result in results.items():
        following = run_following_metrics(result.series) or {}
        not_ok = int(sum(status != OK for status in result.series["solver_status"]))
        rows[name] = {**following, **{m: result.metrics[m] for m in STEP_METRICS}, "not_ok_samples": not_ok,
                      "status": result.status}
    return rows


def maneuver_figure(name: str, description: str, results: dict) -> Figure:
    """Gap, speeds (the lead's dashed) and acceleration with the envelope's limits, over time."""
    fig = Figure(figsize=(9.0, 7.5), layout="constrained")
    gap_axis, speed_axis, accel_axis = fig.subplots(3, 1, sharex=True)
    colors = controller_colors(list(results))
    for controller, result in results.items():
        s = result.series
        gap_axis.plot(s["t"], s["gap"], color=colors[controller], linewidth=1.0, label=controller)
        speed_axis.plot(s["t"], s["v"] / KMH, color=colors[controller], linewidth=1.0, label=controller)
        accel_axis.plot(s["t"], s["a"], color=colors[controller], linewidth=1.0, label=controller)
    first = next(iter(results.values())).series
    speed_axis.plot(first["t"], first["lead_speed"] / KMH, color="0.3", linestyle="--", linewidth=1.0, label="lead")
    top, bottom, _ = envelope(first["v"])
    accel_axis.plot(first["t"], top, color="0.5", linestyle=":", linewidth=1.0, label="ISO 15622 envelope")
    accel_axis.plot(first["t"], -bottom, color="0.5", linestyle=":", linewidth=1.0)
    gap_axis.axhline(0.0, color="black", linewidth=0.6)
    gap_axis.set_ylabel("gap [m]")
    speed_axis.set_ylabel("speed [km/h]")
    accel_axis.set_ylabel("acceleration [m/s²]")
    accel_axis.set_xlabel("time [s]")
    for axis in (gap_axis, speed_axis, accel_axis):
        axis.grid(True, alpha=0.3)
    gap_axis.legend(loc="best", fontsize="small")
    speed_axis.legend(loc="best", fontsize="small")
    accel_axis.legend(loc="lower right", fontsize="small")
    gap_axis.set_title(f"{name}: {description}", fontsize="medium")
    return fig


def platoon_figure(rows: list[dict]) -> Figure:
    """The oscillation amplitude along the platoon, and the measured or computed ``|Γ|``, per controller and gap."""
    fig = Figure(figsize=(10.0, 4.5), layout="constrained")
    along, gains = fig.subplots(1, 2)
    styles = {1.0: "-", 1.5: "--", 2.0: ":"}
    colors = {"mpc": "tab:blue", "acc": "tab:purple", "sumo_acc": "tab:red"}
    for row in rows:
        if (row["simulation"] == "speedmpc") == (row["controller"] == "sumo_acc"):
            continue  # SUMO's ACC drawn as SUMO ran it, the others as speedmpc did
        label = f"{row['controller']} ({row['simulation']}), T = {row['time_gap_s']:g} s"
        style, color = styles.get(row["time_gap_s"], "-"), colors.get(row["controller"], "0.3")
        along.plot(range(len(row["amplitudes_mps"])), row["amplitudes_mps"], style, color=color, marker=".",
                   label=label)
        if "gamma" in row:
            gains.plot(row["gamma_periods_s"], row["gamma"], style, color=color, marker="o", label=label)
    along.set_xlabel("vehicle (0: the leader)")
    along.set_ylabel("speed oscillation at the leader's frequency [m/s]")
    gains.axhline(1.0, color="black", linewidth=0.6)
    gains.set_xscale("log")
    periods = sorted({period for row in rows for period in row.get("gamma_periods_s", ())})
    if periods:  # the measured periods as plain numbers, without log-scale minor labels
        gains.set_xticks(periods, [f"{period:g}" for period in periods])
        gains.xaxis.set_minor_formatter(NullFormatter())
    gains.set_xlabel("period of the leader's oscillation [s]")
    gains.set_ylabel("|Γ| measured on the plant")
    for axis in (along, gains):
        axis.grid(True, alpha=0.3)
    along.legend(fontsize="x-small")
    gains.legend(fontsize="x-small")
    return fig


def write_acc(out: str | Path, maneuvers: list[tuple[str, str, dict]], settings: dict,
              platoon: list[dict] | None = None) -> list[Path]:
    """Write ``acc.json``, ``acc.md``, one figure per maneuver ``(name, description, results)`` and ``platoon.png``."""
    out = Path(out)
    platoon = platoon or []
    table = {name: {"description": description, "controllers": maneuver_rows(results)}
             for name, description, results in maneuvers}
    study = {"settings": settings, "maneuvers": table, "platoon": platoon}
    written = [write_text(out / "acc.json", json.dumps(json_safe(study), indent=2) + "\n")]
    columns = ["controller", *FOLLOWING_METRIC_NAMES, *STEP_METRICS, "not_ok_samples"]
    lines = ["# ACC maneuvers", "", "Car-following metrics per maneuver and controller (definitions in "
             "`mpc/simulation/following.py`; `speedmpc acc`).", ""]
    for name, entry in table.items():
        rows = [{"controller": c, **row} for c, row in entry["controllers"].items()]
        lines += [f"## {name}", "", entry["description"], "", markdown_table(rows, columns)]
    if platoon:
        lines += ["## Platoon", "", "Eight cars behind a leader oscillating ±0.5 m/s² with a 12 s period "
                  "(`mpc/simulation/platoon_study.py`); `amplification` <= 1 and `max_gamma` <= 1: string-stable.",
                  "", markdown_table(platoon, ["simulation", "controller", "time_gap_s", "amplification", "max_gamma",
                                               "gamma_source"])]
        written.append(save_figure(platoon_figure(platoon), out / "platoon.png", dpi=110))
    written.append(write_text(out / "acc.md", "\n".join(lines)))
    for name, description, results in maneuvers:
        written.append(save_figure(maneuver_figure(name, description, results), out / f"{name}.png", dpi=110))
    return written
