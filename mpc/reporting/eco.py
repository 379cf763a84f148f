"""Write the outputs of ``speedmpc eco`` (all atomically).

``eco.json`` (per route and vehicle: the figures of ``pi``, ``mpc``, ``eco`` and ``dp``, fuel
against the PI's, the eco MPC's time-weight tuning and its Pareto sweep), ``<route>.png``
(speed and elevation over distance for the four) and ``pareto.png`` (fuel against trip time
of the eco MPC's sweep and the optimum at the same trip times). Units are in the names.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from speedmpc.models.constants import KMH
from speedmpc.mpc.atomic import save_figure, write_text
from speedmpc.mpc.reporting.formats import json_safe

COLOURS = {"pi": "tab:orange", "mpc": "tab:green", "eco": "tab:blue", "dp": "black"}
LABELS = {"pi": "PI", "mpc": "tracking MPC", "eco": "eco MPC", "dp": "optimum (DP)"}


def case_figure(case: dict) -> Figure:
    """Speed of the four over distance (with the band), and the route's elevation."""
    summary, route, optimum = case["summary"], case["route"], case["optimum"]
    fig = Figure(figsize=(10.0, 5.5), layout="constrained")
    speed_axis, elevation_axis = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    for name, run in case["runs"].items():
        s, v = run.series["s"], run.series["v"]
        inside = s <= route.length
        label = (
            f"{LABELS[name]}: {summary[name]['fuel_l_per_100km']:.2f} l/100 km, {summary[name]['trip_time_s']:.0f} s"
        )
        speed_axis.plot(s[inside] / 1000.0, v[inside] / KMH, color=COLOURS[name], linewidth=1.0, label=label)
    dp = summary["dp_at_eco_trip_time"]
    speed_axis.plot(
        optimum.position / 1000.0,
        optimum.speed / KMH,
        color=COLOURS["dp"],
        linewidth=0.8,
        linestyle="--",
        label=f"{LABELS['dp']}: {dp['fuel_l_per_100km']:.2f} l/100 km, {dp['trip_time_s']:.0f} s",
    )
    set_speed = summary["set_speed_kmh"]
    for edge in summary["band_pct"]:
        speed_axis.axhline(set_speed * (1.0 + edge / 100.0), color="0.6", linestyle=":", linewidth=1.0)
    speed_axis.set_ylabel("speed [km/h]")
    speed_axis.legend(loc="lower left", fontsize="small", ncols=2)
    speed_axis.set_title(f"{summary['route']}: {summary['vehicle_name']}, payload {summary['payload_kg']:g} kg")
    fine = np.linspace(0.0, route.length, 2000)
    elevation_axis.plot(fine / 1000.0, route.elevation_at(fine), color="0.3")
    elevation_axis.set_ylabel("elevation [m]")
    elevation_axis.set_xlabel("distance [km]")
    return fig


def pareto_figure(summaries: list[dict]) -> Figure:
    """Fuel against the PI's [%] over trip time: the eco MPC's time-weight sweep and the optimum, per case."""
    cases = [s for s in summaries if "pareto" in s]
    fig = Figure(figsize=(5.0 * max(len(cases), 1), 4.0), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, max(len(cases), 1), squeeze=False)[0])
    for axis, summary in zip(axes, cases):
        pi = summary["pi"]

        def saved(fuel: float, pi=pi) -> float:
            return 100.0 * (fuel / pi["fuel_l_per_100km"] - 1.0)

        points = summary["pareto"]
        times = [p["trip_time_s"] for p in points]
        axis.plot(times, [saved(p["fuel_l_per_100km"]) for p in points], "o-", color=COLOURS["eco"], label="eco MPC")
        dp = [
            (p["trip_time_s"], saved(p["dp_fuel_l_per_100km"]))
            for p in points
            if math.isfinite(p["dp_fuel_l_per_100km"])
        ]
        if dp:
            axis.plot(*zip(*dp), "s--", color=COLOURS["dp"], markersize=4, label="optimum (DP)")
        for name in ("pi", "mpc"):
            entry = summary[name]
            axis.plot(
                entry["trip_time_s"], saved(entry["fuel_l_per_100km"]), "D", color=COLOURS[name], label=LABELS[name]
            )
        axis.set_title(summary["route"])
        axis.set_xlabel("trip time [s]")
        axis.set_ylabel("fuel against the PI [%]")
        axis.grid(True, linewidth=0.5)
        axis.legend(fontsize="small")
    return fig


def write_eco(out: Path, cases: list[dict], settings: dict) -> list[Path]:
    """Write ``eco.json``, a figure per case and ``pareto.png`` into ``out``; returns their paths."""
    summaries = [case["summary"] for case in cases]
    document = {"settings": settings, "cases": {s["route"]: s for s in summaries}}
    paths = [write_text(out / "eco.json", json.dumps(json_safe(document), indent=1) + "\n")]
    for case in cases:
        paths.append(save_figure(case_figure(case), out / f"{case['summary']['route']}.png", dpi=150))
    if any("pareto" in s for s in summaries):
        paths.append(save_figure(pareto_figure(summaries), out / "pareto.png", dpi=150))
    return paths
