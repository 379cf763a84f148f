"""Calibration of vehicle parameters to validation rows, only inside documented ranges.

A parameter can be calibrated only if its vehicle-file entry carries a ``range`` (its
documented physical range); the fit minimises the sum of squared percentage errors of
the chosen rows with bounded Powell search. The vehicle file then records the result with
``basis = "calibrated"`` and lists the fitted rows in its ``[calibration]`` table, so every
report can say which rows were fitted and which were only checked.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.errors import SpeedmpcError
from speedmpc.models.params import VehicleParams
from speedmpc.models.validation import REFERENCES, Reference, ValidationRow, validate_vehicle


@dataclass(frozen=True)
class CalibrationResult:
    """Best parameter values (file units = SI here) and the fitted rows before and after."""

    values: dict[str, float]
    before: list[ValidationRow]
    after: list[ValidationRow]
    evaluations: int


def _set(params: VehicleParams, dotted: str, value: float) -> VehicleParams:
    section, name = dotted.split(".")
    return params.with_changes(**{section: {name: value}})


def calibrate(
    params: VehicleParams, vehicle: str, parameters: list[str], figures: list[str], max_evaluations: int = 60
) -> CalibrationResult:
    """Fit ``parameters`` (dotted names) to the rows ``figures`` of vehicle class ``vehicle``.

    Raises
    ------
    SpeedmpcError
        If a parameter has no documented range or a figure has no real-world value.
    """
    bounds = []
    for dotted in parameters:
        prov = params.provenance.get(dotted)
        if prov is None or prov.allowed_range is None:
            with_range = sorted(k for k, v in params.provenance.items() if v.allowed_range is not None)
            raise SpeedmpcError(
                f"calibrate: parameter '{dotted}' has no documented range in "
                f"{params.source_file}; parameters with a range: {with_range}"
            )
        bounds.append(prov.allowed_range)
    references = []
    for figure in figures:
        matches = [r for r in REFERENCES if r.vehicle == vehicle and r.figure == figure and np.isfinite(r.real_world)]
        if not matches:
            known = sorted({r.figure for r in REFERENCES if r.vehicle == vehicle and np.isfinite(r.real_world)})
            raise SpeedmpcError(
                f"calibrate: figure '{figure}' has no real-world value for {vehicle}; choose from {known}"
            )
        references.extend(matches)
    refs: tuple[Reference, ...] = tuple(references)
    count = 0

    def rows_for(vector) -> list[ValidationRow]:
        nonlocal count
        count += 1
        candidate = params
        for dotted, value in zip(parameters, vector):
            candidate = _set(candidate, dotted, float(value))
        return validate_vehicle(build_vehicle(candidate), vehicle, references=refs)[0]

    def cost(vector) -> float:
        return float(sum(row.error_pct**2 for row in rows_for(vector)))

    start = [getattr(getattr(params, d.split(".")[0]), d.split(".")[1]) for d in parameters]
    before = rows_for(start)
    fit = minimize(
        cost, start, method="Powell", bounds=bounds, options={"maxfev": max_evaluations, "xtol": 1e-3, "ftol": 1e-4}
    )
    best = {d: float(v) for d, v in zip(parameters, fit.x)}
    return CalibrationResult(best, before, rows_for(fit.x), count)
