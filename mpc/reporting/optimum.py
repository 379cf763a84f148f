"""Write the outputs of ``speedmpc optimum`` (all atomically).

``optimum.json`` (the figures, the settings, the grid check), ``profile.csv`` (speed, gear,
load and brake over distance, with the route's elevation and grade) and ``optimum.png``
(speed and elevation over distance). Units are in the names.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from speedmpc.models.constants import KMH
from speedmpc.mpc.atomic import save_figure, write_text
from speedmpc.mpc.eco.optimum import Optimum
from speedmpc.mpc.reporting.formats import cell, csv_table, json_safe
from speedmpc.scenarios.routes import Route


def optimum_summary(optimum: Optimum, route: Route, vehicle: str, finer: Optimum | None = None) -> dict:
    """The figures of an optimum (and of the same problem on halved grids, if solved), for ``optimum.json``."""
    s = optimum.settings
    summary = {
        "route": route.name,
        "route_length_km": route.length / 1000.0,
        "vehicle": vehicle,
        "set_speed_kmh": s.set_speed / KMH,
        "band_pct": [100.0 * s.band[0], 100.0 * s.band[1]],
        "payload_kg": s.payload,
        "headwind_mps": s.headwind,
        "distance_step_m": s.distance_step,
        "speed_step_mps": s.speed_step,
        "gears": s.gears,
        "trip_time_target_s": optimum.trip_time_target,
        **_figures(optimum),
    }
    if finer is not None:
        summary["halved_grids"] = {
            **_figures(finer),
            "fuel_change_pct": 100.0 * (finer.fuel_kg / optimum.fuel_kg - 1.0),
        }
    return summary


def _figures(optimum: Optimum) -> dict:
    return {
        "fuel_l_per_100km": optimum.fuel_l_per_100km,
        "fuel_kg": optimum.fuel_kg,
        "trip_time_s": optimum.trip_time,
        "braking_energy_kwh": optimum.braking_energy_kwh,
        "shifts": optimum.shifts,
        "time_weight_kg_per_s": optimum.time_weight,
        "lowest_speed_kmh": float(optimum.speed.min()) / KMH,
        "highest_speed_kmh": float(optimum.speed.max()) / KMH,
    }


def profile_csv(optimum: Optimum, route: Route) -> str:
    """``profile.csv``: a row per stage end; a stage's gear, load and brake (at its middle) on its start's row."""
    n = len(optimum.position)
    rows = []
    for k in range(n):
        stage = min(k, n - 2)
        rows.append(
            [
                cell(optimum.position[k]),
                cell(float(route.elevation_at(optimum.position[k]))),
                cell(100.0 * float(np.tan(route.grade_at(optimum.position[k])))),
                cell(optimum.speed[k] / KMH),
                cell(float(np.sum(optimum.time[:k]))),
                int(optimum.gear[stage]),
                cell(optimum.load[stage, 1]),
                cell(optimum.brake[stage, 1]),
                cell(float(np.sum(optimum.fuel[:k]))),
            ]
        )
    header = [
        "position_m",
        "elevation_m",
        "grade_pct",
        "speed_kmh",
        "time_s",
        "gear",
        "load",
        "brake",
        "fuel_kg",
    ]
    return csv_table(rows, header)


def optimum_figure(optimum: Optimum, route: Route) -> Figure:
    """Speed (with the band) and the route's elevation over distance."""
    fig = Figure(figsize=(10.0, 5.0), layout="constrained")
    speed_axis, elevation_axis = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    km = optimum.position / 1000.0
    s = optimum.settings
    speed_axis.plot(km, optimum.speed / KMH, color="tab:blue", label="fuel-optimal (dynamic programming)")
    for edge in s.band:
        speed_axis.axhline(s.set_speed * (1.0 + edge) / KMH, color="0.6", linestyle=":", linewidth=1.0)
    speed_axis.axhline(s.set_speed / KMH, color="0.4", linestyle="--", linewidth=1.0, label="set speed")
    speed_axis.set_ylabel("speed [km/h]")
    speed_axis.legend(loc="lower right")
    speed_axis.set_title(
        f"{route.name}: {optimum.fuel_l_per_100km:.2f} l/100 km in {optimum.trip_time:.0f} s "
        f"(target {optimum.trip_time_target:.0f} s)"
    )
    fine = np.linspace(0.0, route.length, 2000)
    elevation_axis.plot(fine / 1000.0, route.elevation_at(fine), color="0.3")
    elevation_axis.set_ylabel("elevation [m]")
    elevation_axis.set_xlabel("distance [km]")
    return fig


def write_optimum(out: Path, optimum: Optimum, route: Route, vehicle: str, finer: Optimum | None = None) -> list:
    """Write ``optimum.json``, ``profile.csv`` and ``optimum.png`` into ``out``; returns their paths."""
    summary = optimum_summary(optimum, route, vehicle, finer)
    return [
        write_text(out / "optimum.json", json.dumps(json_safe(summary), indent=1) + "\n"),
        write_text(out / "profile.csv", profile_csv(optimum, route)),
        save_figure(optimum_figure(optimum, route), out / "optimum.png", dpi=150),
    ]
