"""``speedmpc optimum``: the fuel-optimal speed profile over a route by dynamic programming."""

from __future__ import annotations

import math
import time
from pathlib import Path

from speedmpc.models.constants import KMH
from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.errors import SettingError, SpeedmpcError
from speedmpc.models.vehicle_file import load_vehicle, with_fuel_model
from speedmpc.mpc.atomic import OutputFolder
from speedmpc.mpc.cli.progress import report
from speedmpc.mpc.eco.optimum import OptimumSettings, fuel_optimum
from speedmpc.mpc.reporting.optimum import write_optimum
from speedmpc.scenarios.routes import load_route


def number_option(text: str | None, option: str, low: float, high: float, unit: str) -> float | None:
    """The number of an option (``None`` if not given); one line unless a finite number in ``(low, high]``."""
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and low < value <= high):
        raise SpeedmpcError(f"{option} {text!r}: must be a number in ({low:g}, {high:g}] {unit}")
    return value


def _band(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        low, high = (float(p) for p in parts)
    except ValueError:
        low = high = math.nan
    if len(parts) != 2 or not (math.isfinite(low) and math.isfinite(high) and -100 < low <= 0 <= high <= 100):
        raise SpeedmpcError(f"--band {text!r}: give LOW,HIGH in percent of the set speed with -100 < LOW <= 0 <= HIGH")
    return low / 100.0, high / 100.0


def optimum_command(args) -> int:
    """Solve the optimum (and on halved grids with ``--check-grid``) and write its files; return the exit status."""
    route = load_route(args.route)
    params = load_vehicle(args.vehicle)
    if args.fuel_model:
        params = with_fuel_model(params, args.fuel_model)
    out = Path(args.out or f"results/optimum/{route.name}")
    settings = {
        "set_speed": number_option(args.set_speed_kmh, "--set-speed-kmh", 0.0, 300.0, "km/h") * KMH,
        "band": _band(args.band),
        "trip_time": number_option(args.trip_time, "--trip-time", 0.0, 7 * 86400.0, "s"),
        "distance_step": number_option(args.distance_step, "--distance-step", 0.0, route.length, "m"),
        "speed_step": number_option(args.speed_step, "--speed-step", 0.0, 10.0, "m/s"),
        "payload": number_option(args.payload_kg, "--payload-kg", -1e-12, 1e5, "kg"),
        "gears": args.gears,
    }
    try:
        settings = OptimumSettings(**settings)
    except SettingError as exc:
        raise SpeedmpcError(str(exc)) from None
    start = time.perf_counter()
    model = build_vehicle(params)
    report(
        f"optimum of {route.name} ({route.length / 1000:.1f} km) for {params.name}: "
        f"{settings.distance_step:g} m x {settings.speed_step:g} m/s grids"
    )
    optimum = fuel_optimum(model, route, settings)
    finer = None
    if args.check_grid:
        report(f"the same on halved grids ({settings.distance_step / 2:g} m x {settings.speed_step / 2:g} m/s)")
        finer = fuel_optimum(model, route, settings.halved())
    with OutputFolder(out, "optimum"):
        paths = write_optimum(out, optimum, route, params.name, finer)
    print(
        f"{route.name}: {optimum.fuel_l_per_100km:.3f} l/100 km, trip {optimum.trip_time:.1f} s "
        f"(target {optimum.trip_time_target:.1f} s), braking {optimum.braking_energy_kwh:.3f} kWh, "
        f"{optimum.shifts} shifts"
    )
    if finer is not None:
        change = 100.0 * (finer.fuel_kg / optimum.fuel_kg - 1.0)
        print(f"halved grids: {finer.fuel_l_per_100km:.3f} l/100 km ({change:+.3f} %)")
    print(f"wrote {len(paths)} files to {out} in {time.perf_counter() - start:.1f} s")
    return 0
