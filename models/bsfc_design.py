"""How the bundled vehicles' BSFC maps were made: reconstructed from the engine's own data.

No measured map of either bundled engine is published. Each map is reconstructed on the
shape brake-specific fuel consumption maps of such engines have: the vehicle file's
friction torque ``T_f(ω)`` (linear from idle to cut-off) and full-load curve ``T_max(ω)``
(linear between its points) give the brake efficiency

``η_b(ω, T) = η_i(ω, x) T / (T + T_f(ω))``,  ``x = min(T / T_max(ω), 1)``,

with an indicated efficiency that peaks at a best speed and load,

``η_i = η_peak (1 - c_ω ((ω - ω_best) / (ω_cut - ω_idle))²) (1 - c_x (x - x_best)²)``,

(combustion and heat losses away from the best speed, mixture and boost away from the best
load) and ``BSFC = 1 / (η_b LHV)``. ``η_peak`` is set so that the map's lowest BSFC is the
engine class's typical minimum. :data:`DESIGNS` holds the assumed shape values;
``python -m speedmpc.models.bsfc_design`` prints the ``[fuel]`` map lines of the bundled
vehicle files, and the test suite checks that the shipped maps are exactly these.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from speedmpc.models.constants import RPM
from speedmpc.models.params import VehicleParams

G_PER_KWH = 1e-3 / 3.6e6
"""One g/kWh in kg/J."""


@dataclass(frozen=True)
class MapDesign:
    """The assumed shape of one engine's map (speeds in rpm, torques in N m, BSFC in g/kWh)."""

    speeds_rpm: tuple[float, ...]
    torques_nm: tuple[float, ...]
    minimum_bsfc: float
    best_speed_rpm: float
    best_load: float
    speed_curvature: float
    load_curvature: float
    source: str


DESIGNS = {
    "truck": MapDesign(
        speeds_rpm=(600, 800, 1000, 1200, 1400, 1600, 1800, 2000, 2200),
        torques_nm=(100, 400, 700, 1000, 1300, 1600, 1900, 2200, 2500, 2800),
        minimum_bsfc=188.0,
        best_speed_rpm=1150.0,
        best_load=0.75,
        speed_curvature=0.35,
        load_curvature=0.25,
        source="heavy-duty diesel: typical minimum 185-195 g/kWh at 1100-1300 rpm and 70-80 % load (assumed)",
    ),
    "car": MapDesign(
        speeds_rpm=(800, 1500, 2000, 2500, 3000, 3500, 4000, 4500, 5000, 5500, 6000, 6500),
        torques_nm=(20, 60, 100, 150, 200, 250, 300, 350, 400, 440),
        minimum_bsfc=245.0,
        best_speed_rpm=2500.0,
        best_load=0.7,
        speed_curvature=0.3,
        load_curvature=0.5,
        source="turbo petrol: typical minimum 240-250 g/kWh at 2000-3000 rpm and 60-80 % load, full-load "
        "enrichment above (assumed)",
    ),
}
"""The map design of each bundled vehicle."""


def design_map(params: VehicleParams, design: MapDesign) -> np.ndarray:
    """The BSFC [g/kWh] on the design's grid (rows: speeds, columns: torques), rounded to 0.1 g/kWh."""
    e = params.engine
    speeds = np.asarray(design.speeds_rpm, dtype=float) * RPM
    torques = np.asarray(design.torques_nm, dtype=float)
    slope = (e.friction_torque_cutoff - e.friction_torque_idle) / (e.cutoff_speed - e.idle_speed)
    friction = e.friction_torque_idle + slope * (speeds - e.idle_speed)
    full = np.interp(speeds, e.curve_speeds, e.curve_torques)
    x = np.minimum(torques[None, :] / np.maximum(full[:, None], 1.0), 1.0)
    span = (speeds - design.best_speed_rpm * RPM) / (e.cutoff_speed - e.idle_speed)
    by_speed = 1.0 - design.speed_curvature * span[:, None] ** 2
    shape = by_speed * (1.0 - design.load_curvature * (x - design.best_load) ** 2)
    efficiency = shape * torques[None, :] / (torques[None, :] + friction[:, None])
    bsfc = 1.0 / (efficiency * params.fuel.lower_heating_value) / G_PER_KWH  # at a peak indicated efficiency of 1
    return np.round(bsfc * design.minimum_bsfc / bsfc.min(), 1)


def map_lines(params: VehicleParams, design: MapDesign) -> list[str]:
    """The ``[fuel]`` lines of the map (TOML), with their sources."""
    table = design_map(params, design)
    note = (
        f"reconstructed (speedmpc.models.bsfc_design): the engine's friction and full-load curve, {design.source}, "
        f"best speed {design.best_speed_rpm:g} rpm, best load {design.best_load:g}, curvatures "
        f"{design.speed_curvature:g} (speed) and {design.load_curvature:g} (load)"
    )
    rows = ", ".join("[" + ", ".join(f"{v:.1f}" for v in row) + "]" for row in table)
    speeds = ", ".join(f"{v:g}" for v in design.speeds_rpm)
    torques = ", ".join(f"{v:g}" for v in design.torques_nm)
    grid = 'basis = "reconstructed", source = "grid of the BSFC map"'
    return [
        f'bsfc_speeds = {{ value = [{speeds}], unit = "rpm", {grid} }}',
        f'bsfc_torques = {{ value = [{torques}], unit = "N m", {grid} }}',
        f'bsfc = {{ value = [{rows}], unit = "g/kWh", basis = "reconstructed", source = "{note}" }}',
    ]


if __name__ == "__main__":
    from speedmpc.models.vehicle_file import load_vehicle

    for name, design in DESIGNS.items():
        print(f"# {name}")
        print("\n".join(map_lines(load_vehicle(name), design)))
