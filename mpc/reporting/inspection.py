"""Write the outputs of ``speedmpc inspect`` (all atomically).

``inspect.md`` (the figures and the curves' extremes), ``engine_curve.csv`` (the smoothed
full-load torque and power from idle to the cut-off), ``traction.csv`` (full-load traction
per gear and the road load over road speed) and ``inspect.png`` (torque and power with the
vehicle file's points; traction per gear against the road load). Units are in the column
names.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from speedmpc.models.constants import KMH, RPM
from speedmpc.models.performance import VehiclePerformance
from speedmpc.mpc.atomic import save_figure, write_text
from speedmpc.mpc.reporting.formats import cell, csv_table


def _seconds(value: float) -> str:
    return "not reached" if not math.isfinite(value) else f"{value:.2f}"


def inspection_markdown(perf: VehiclePerformance, source: str) -> str:
    """``inspect.md``: the acceleration times, top speed and the engine's and gears' extremes."""
    peak = int(np.argmax(perf.torque))
    rated = int(np.argmax(perf.power))
    lines = [
        f"# {perf.name}",
        "",
        f"Vehicle file: `{source}`. Full-throttle runs on a flat road without wind "
        "(see `speedmpc.models.performance`).",
        "",
        "| figure | value | unit |",
        "|---|---|---|",
        f"| 0-100 km/h | {_seconds(perf.zero_to_100)} | s |",
        f"| 80-120 km/h | {_seconds(perf.eighty_to_120)} | s |",
        f"| top speed | {perf.top_speed / KMH:.1f} (gear {perf.top_speed_gear}) | km/h |",
        f"| peak torque | {perf.torque[peak]:.0f} at {perf.engine_speed[peak] / RPM:.0f} rpm | N·m |",
        f"| peak power | {perf.power[rated] / 1000:.1f} at {perf.engine_speed[rated] / RPM:.0f} rpm | kW |",
        "",
        "| gear | speed range km/h | largest traction N |",
        "|---|---|---|",
    ]
    for curve in perf.traction:
        lines.append(
            f"| {curve.gear} | {curve.speed[0] / KMH:.0f}-{curve.speed[-1] / KMH:.0f} | {np.max(curve.force):.0f} |"
        )
    return "\n".join(lines) + "\n"


def inspection_figure(perf: VehiclePerformance) -> Figure:
    """Torque and power over engine speed; traction per gear and the road load over road speed."""
    fig = Figure(figsize=(10.0, 4.2), layout="constrained")
    engine, road = fig.subplots(1, 2)
    rpm = perf.engine_speed / RPM
    engine.plot(rpm, perf.torque, color="tab:blue", label="torque (smoothed)")
    engine.plot(perf.curve_speeds / RPM, perf.curve_torques, "o", ms=3, color="tab:blue", label="torque (file)")
    engine.set_xlabel("engine speed [rpm]")
    engine.set_ylabel("full-load torque [N·m]")
    power = engine.twinx()
    power.plot(rpm, perf.power / 1000, color="tab:orange", label="power")
    power.set_ylabel("power [kW]")
    handles = engine.get_legend_handles_labels()[0] + power.get_legend_handles_labels()[0]
    engine.legend(handles=handles, fontsize="small", loc="lower center")
    engine.grid(True, alpha=0.3)
    for curve in perf.traction:
        road.plot(curve.speed / KMH, curve.force / 1000, lw=1.2, label=f"gear {curve.gear}")
    road.plot(perf.road_speed / KMH, perf.road_load / 1000, "k--", lw=1.2, label="road load")
    road.set_xlabel("speed [km/h]")
    road.set_ylabel("force [kN]")
    road.legend(fontsize="small", ncol=2)
    road.grid(True, alpha=0.3)
    fig.suptitle(f"{perf.name}: full load")
    return fig


def write_inspection(out_dir: str | Path, perf: VehiclePerformance, source: str) -> list[Path]:
    """Write every output of one inspection into ``out_dir``; return the paths written."""
    out = Path(out_dir)
    engine_rows = [
        [cell(w / RPM), cell(t), cell(t * w / 1000)] for w, t in zip(perf.engine_speed, perf.torque)
    ]
    traction_rows = [
        [curve.gear, cell(v / KMH), cell(f)] for curve in perf.traction for v, f in zip(curve.speed, curve.force)
    ]
    traction_rows += [["road_load", cell(v / KMH), cell(f)] for v, f in zip(perf.road_speed, perf.road_load)]
    return [
        write_text(out / "inspect.md", inspection_markdown(perf, source)),
        write_text(out / "engine_curve.csv", csv_table(engine_rows, ["engine_speed_rpm", "torque_Nm", "power_kW"])),
        write_text(out / "traction.csv", csv_table(traction_rows, ["gear", "speed_kmh", "force_N"])),
        save_figure(inspection_figure(perf), out / "inspect.png", dpi=110),
    ]
