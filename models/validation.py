"""Open-loop validation runs against the real-world figures of docs/validation.md.

The runs reproduce the thesis's open-loop experiments: full throttle from standstill with
the engine load starting from zero, the pedal stamped on (thesis Fig. 24-27), and the
ranged profiles at 80 % throttle (car 30-50, 50-80, 70-120 km/h; truck 0-20, 50-80,
80-125 km/h), each started from a settled cruise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from speedmpc.models.constants import KMH
from speedmpc.models.dynamics import VehicleModel
from speedmpc.models.simulate import SimulationResult, simulate
from speedmpc.models.trim import cruise_point, top_speed

RANGED_THROTTLE = 0.8
"""Throttle of the thesis's ranged runs (thesis §4.3)."""

FULL_THROTTLE_DURATION = {"car": 150.0, "truck": 150.0}
"""Length [s] of the full-throttle runs; long enough to settle near top speed."""


@dataclass(frozen=True)
class Reference:
    """One validation row (docs/validation.md): a figure with its real-world and thesis values (``nan`` = none)."""

    vehicle: str
    figure: str
    unit: str
    real_world: float
    thesis_model: float
    thesis_lpf: float
    real_world_source: str = ""
    note: str = ""
    throttle: float = 1.0


NAN = math.nan
REFERENCES: tuple[Reference, ...] = (
    Reference(
        "car",
        "0-100 km/h",
        "s",
        8.0,
        8.8,
        7.6,
        "thesis source [14]",
        "source does not state engine or transmission variant",
    ),
    Reference("car", "0-100 km/h", "s", 6.3, 8.8, 7.6, "Autocar India road test, 3.0 T6 AWD"),
    Reference("car", "0-200 km/h", "s", 24.3, 22.23, 16.32, "third-party test, governed at 200 km/h (thesis Table 2)"),
    Reference("car", "top speed", "km/h", 249.4, 198.8, NAN, "thesis [14]"),
    Reference(
        "car",
        "30-50 km/h",
        "s",
        3.2,
        2.32,
        2.72,
        "thesis Table 2",
        "source states neither gear nor throttle; the model uses 80 % throttle and the shift schedule",
        RANGED_THROTTLE,
    ),
    Reference(
        "car",
        "50-80 km/h",
        "s",
        4.5,
        4.66,
        3.44,
        "thesis Table 2",
        "source states neither gear nor throttle; the model uses 80 % throttle and the shift schedule",
        RANGED_THROTTLE,
    ),
    Reference("car", "70-120 km/h", "s", NAN, 8.6, 4.96, "", "", RANGED_THROTTLE),
    Reference("truck", "0-135.2 km/h", "s", 40.0, 45.24, 24.08, "thesis [4] (to top speed)"),
    Reference("truck", "top speed", "km/h", 135.2, NAN, NAN, "thesis [4]"),
    Reference("truck", "0-20 km/h", "s", NAN, 5.05, 4.56, "", "", RANGED_THROTTLE),
    Reference("truck", "50-80 km/h", "s", NAN, 6.42, 6.16, "", "", RANGED_THROTTLE),
    Reference("truck", "80-125 km/h", "s", NAN, 13.75, 8.8, "", "", RANGED_THROTTLE),
)


@dataclass(frozen=True)
class ValidationRow:
    """A reference row with the model's value and its error against the real world."""

    reference: Reference
    model: float

    @property
    def error_pct(self) -> float:
        """``100 (model - real) / real``; ``nan`` without a real-world value."""
        real = self.reference.real_world
        return 100.0 * (self.model - real) / real if math.isfinite(real) else math.nan

    @property
    def thesis_error_pct(self) -> float:
        """The thesis model's error against the real world, in percent."""
        real, thesis = self.reference.real_world, self.reference.thesis_model
        return 100.0 * (thesis - real) / real if math.isfinite(real) and math.isfinite(thesis) else math.nan


def _range_of(figure: str) -> tuple[float, float]:
    low, high = figure.replace(" km/h", "").split("-")
    return float(low) * KMH, float(high) * KMH


def ranged_run(model: VehicleModel, v_from: float, v_to: float, method: str = "rk") -> SimulationResult:
    """80 % throttle from a settled cruise at ``v_from`` until ``v_to`` [m/s].

    The cruise gear and load come from :func:`speedmpc.models.trim.cruise_point`; from there the
    shift schedule decides any kick-down. A start from standstill uses the start gear.
    """
    if v_from > 0:
        cruise = cruise_point(model, v_from)
        gear, load = cruise.gear, cruise.load
    else:
        gear, load = model.params.launch.start_gear, 0.0
    return simulate(
        model, 120.0, throttle=RANGED_THROTTLE, speed0=v_from, load0=load, gear0=gear, stop_speed=v_to, method=method
    )


def held_gear_time(model: VehicleModel, figure: str) -> tuple[float, int]:
    """A ranged figure with the cruise gear held (no kick-down): ``(time [s], gear)``.

    Sources of ranged figures often do not say whether the gearbox may kick down; this is
    the other reading of the test.
    """
    v_from, v_to = _range_of(figure)
    cruise = cruise_point(model, v_from)
    run = simulate(
        model,
        120.0,
        throttle=RANGED_THROTTLE,
        speed0=v_from,
        load0=cruise.load,
        fixed_gear=cruise.gear,
        stop_speed=v_to,
    )
    return run.time_to_speed(v_to), cruise.gear


def validate_vehicle(
    model: VehicleModel, vehicle: str, method: str = "rk", references: tuple[Reference, ...] | None = None
):
    """Compute the validation rows of one vehicle class (``"car"`` or ``"truck"``).

    Parameters
    ----------
    model : VehicleModel
    vehicle : str
        Which rows of :data:`REFERENCES` apply.
    method : str
        Integration method of the plant.
    references : tuple of Reference, optional
        Only these rows (default: every row of the vehicle class); the full-throttle run
        then stops as soon as it has what they need.

    Returns
    -------
    rows : list of ValidationRow
        In the order of the references.
    runs : dict of str to SimulationResult
        ``"full throttle"`` and one ranged run per ranged figure, for plotting.
    """
    if references is None:
        references = tuple(r for r in REFERENCES if r.vehicle == vehicle)
    full_targets = [_range_of(r.figure)[1] for r in references if r.figure != "top speed" and r.throttle == 1.0]
    needs_top = any(r.figure == "top speed" for r in references)
    stop = None if needs_top or not full_targets else max(full_targets)
    full = simulate(model, FULL_THROTTLE_DURATION[vehicle], throttle=1.0, load0=0.0, stop_speed=stop, method=method)
    runs = {"full throttle": full}
    rows = []
    for ref in references:
        if ref.figure == "top speed":
            value = top_speed(model, int(full.gear[-1])) / KMH
        elif ref.throttle == 1.0:
            value = full.time_to_speed(_range_of(ref.figure)[1])
        else:
            if ref.figure not in runs:
                runs[ref.figure] = ranged_run(model, *_range_of(ref.figure), method=method)
            value = runs[ref.figure].time_to_speed(_range_of(ref.figure)[1])
        rows.append(ValidationRow(ref, value))
    return rows, runs
