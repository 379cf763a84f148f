"""Write the open-loop validation: CSV and Markdown tables and thesis-style figures.

``validation.csv`` and ``validation.md`` hold the rows of docs/validation.md for the production car
(``car``) and the truck; ``validation_thesis_engine.csv`` holds the car rows again for the
thesis's tuned-engine curve. Figures show speed and acceleration against time like the
thesis's Fig. 24-33.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

from matplotlib.figure import Figure

from speedmpc.models.dynamics import VehicleModel, build_vehicle
from speedmpc.models.simulate import SimulationResult
from speedmpc.models.validation import ValidationRow, held_gear_time, validate_vehicle
from speedmpc.models.vehicle_file import load_vehicle
from speedmpc.mpc.atomic import save_figure, write_text

CSV_COLUMNS = ("vehicle", "figure", "unit", "real_world", "model", "error_pct", "thesis_model", "thesis_lpf")
VALIDATED = (("car", "car"), ("truck", "truck"), ("car_thesis_engine", "car"))
"""(vehicle file, vehicle class) pairs that ``speedmpc validate`` runs."""
FILE_NOTES = {
    "car_thesis_engine": "the thesis's tuned engine (581 N m, 8000 rpm) is stronger than the production cars "
    "the real-world figures were measured on",
}
"""Why a whole vehicle file is expected to differ from the real-world figures."""
TOLERANCE_PCT = 10.0
"""Goal: every real-world figure within this many percent."""


@dataclass
class VehicleValidation:
    """The validation rows and runs of one vehicle file."""

    file: str
    vehicle: str
    model: VehicleModel
    rows: list[ValidationRow]
    runs: dict[str, SimulationResult]


def run_validation(progress=None, method: str = "rk") -> list[VehicleValidation]:
    """Run the validation of every vehicle in :data:`VALIDATED`.

    Parameters
    ----------
    progress : callable, optional
        Called with a short message before each vehicle.
    method : str
        Integration method of the plant.
    """
    results = []
    for index, (file, vehicle) in enumerate(VALIDATED, start=1):
        if progress:
            progress(f"[{index}/{len(VALIDATED)}] {file}")
        model = build_vehicle(load_vehicle(file))
        rows, runs = validate_vehicle(model, vehicle, method)
        results.append(VehicleValidation(file, vehicle, model, rows, runs))
    return results


def _cell(x: float, digits: int = 2) -> str:
    return "" if not math.isfinite(x) else f"{x:.{digits}f}"


def csv_text(rows: list[ValidationRow]) -> str:
    """The rows as CSV with :data:`CSV_COLUMNS`; empty cells where a source has no value."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for row in rows:
        ref = row.reference
        writer.writerow(
            [
                ref.vehicle,
                ref.figure,
                ref.unit,
                _cell(ref.real_world),
                _cell(row.model),
                _cell(row.error_pct, 1),
                _cell(ref.thesis_model),
                _cell(ref.thesis_lpf),
            ]
        )
    return buffer.getvalue()


def _verdict(row: ValidationRow, fitted: bool) -> str:
    if not math.isfinite(row.error_pct):
        return "no real-world value"
    within = abs(row.error_pct) <= TOLERANCE_PCT
    closer = not math.isfinite(row.thesis_error_pct) or abs(row.error_pct) < abs(row.thesis_error_pct)
    words = ["within 10 %" if within else "off by more than 10 %"]
    if math.isfinite(row.thesis_error_pct):
        words.append("closer than the thesis model" if closer else "not closer than the thesis model")
    words.append("**fitted**" if fitted else "checked")
    return ", ".join(words)


def markdown_table(results: list[VehicleValidation]) -> str:
    """A readable table of the vehicles' rows, each marked as fitted (calibrated to) or checked."""
    lines = [
        "| vehicle | figure | unit | real world | model | error % | thesis model (error %) | thesis LPF | verdict |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for validation, row in ((v, row) for v in results for row in v.rows):
        ref = row.reference
        thesis = _cell(ref.thesis_model)
        if math.isfinite(row.thesis_error_pct):
            thesis += f" ({row.thesis_error_pct:+.1f})"
        real = _cell(ref.real_world)
        if ref.real_world_source:
            real += f" ({ref.real_world_source})"
        lines.append(
            f"| {ref.vehicle} | {ref.figure} | {ref.unit} | {real} | {_cell(row.model)} | "
            f"{_cell(row.error_pct, 1)} | {thesis} | {_cell(ref.thesis_lpf)} | "
            f"{_verdict(row, ref.figure in validation.model.params.calibrated_to)} |"
        )
    return "\n".join(lines) + "\n"


def _calibration_text(validation: VehicleValidation) -> str:
    params = validation.model.params
    calibrated = [(k, v) for k, v in params.provenance.items() if v.basis == "calibrated"]
    if not calibrated:
        return f"`{validation.file}`: no calibrated parameter; every row is a check only.\n"
    fitted = ", ".join(f"`{f}`" for f in params.calibrated_to)
    lines = [
        f"`{validation.file}`: fitted to {fitted}; every other row is a check only. "
        f"Reproduce with `{params.calibration_command}`. Calibrated parameters (each inside its documented range):"
    ]
    for name, prov in calibrated:
        section, field = name.split(".")
        value = getattr(getattr(params, section), field)
        lines.append(f"- `{name}` = {value:g}, range {list(prov.allowed_range)}: {prov.source}")
    return "\n".join(lines) + "\n"


def markdown_report(results: list[VehicleValidation]) -> str:
    """The whole ``validation.md``: tables, calibration statement and notes on rows that stay off."""
    main = [r for r in results if r.file in ("car", "truck")]
    thesis_engine = [r for r in results if r.file == "car_thesis_engine"]
    parts = [
        "# Open-loop validation against real-world figures\n",
        "Written by `speedmpc validate`. Model: the CasADi plant (`models/`) integrated with fixed-step RK4 "
        "(dt = 0.01 s), discrete gears, shift torque reduction, torque build-up and launch model. "
        "Full-throttle rows start from standstill with the engine load at zero; ranged rows "
        "(thesis §4.3) use 80 % throttle from a settled cruise, the shift schedule deciding any kick-down. "
        "Top speed is the force-balance equilibrium at full throttle in the gear the full-throttle run ends in. "
        "Errors are `100 (model - real) / real`.\n",
        "## Production car (`car.toml`) and truck (`truck.toml`)\n",
        markdown_table(main),
        "## Car with the thesis's tuned-engine curve (`car_thesis_engine.toml`)\n",
        "The thesis's torque curve belongs to a tuned engine (581 N m peak) while the real-world figures "
        "were measured on production cars, so this car is expected to be quicker than the real world.\n",
        markdown_table(thesis_engine),
        "## Calibration\n",
        "\n".join(_calibration_text(r) for r in results),
        "## Rows that stay off, and why\n",
    ]
    notes = []
    for r in results:
        for row in r.rows:
            ref = row.reference
            if math.isfinite(row.error_pct) and abs(row.error_pct) > TOLERANCE_PCT:
                reasons = [x for x in (FILE_NOTES.get(r.file), ref.note) if x] or ["no documented cause"]
                if ref.throttle != 1.0 and r.file not in FILE_NOTES:
                    held, gear = held_gear_time(r.model, ref.figure)
                    reasons.append(f"with the cruise gear ({gear}) held, no kick-down, the model gives {held:.2f} s")
                notes.append(
                    f"- `{r.file}` {ref.figure} (real {ref.real_world:g} {ref.unit}, model {row.model:.2f}): "
                    f"{'; '.join(reasons)}."
                )
    parts.append("\n".join(notes) + "\n" if notes else "None.\n")
    return "\n".join(parts)


def _plot_runs(title: str, runs: list[tuple[str, SimulationResult]], with_acceleration: bool) -> Figure:
    rows = 2 if with_acceleration else 1
    fig = Figure(figsize=(7.0, 3.0 * rows), layout="constrained")
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for label, run in runs:
        axes[0].plot(run.t, run.v * 3.6, label=label)
        if with_acceleration:
            axes[1].plot(run.t, run.a, label=label)
    axes[0].set_ylabel("speed [km/h]")
    axes[0].set_title(title)
    axes[0].grid(True, alpha=0.3)
    if len(runs) > 1:
        axes[0].legend()
    if with_acceleration:
        axes[1].set_ylabel("acceleration [m/s²]")
        axes[1].grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    return fig


def write_report(results: list[VehicleValidation], out_dir: str | Path) -> list[Path]:
    """Write CSV, Markdown and PNG files of the validation into ``out_dir``; return the paths."""
    out = Path(out_dir)
    main_rows = [row for r in results if r.file in ("car", "truck") for row in r.rows]
    thesis_rows = [row for r in results if r.file == "car_thesis_engine" for row in r.rows]
    written = [
        write_text(out / "validation.csv", csv_text(main_rows)),
        write_text(out / "validation_thesis_engine.csv", csv_text(thesis_rows)),
        write_text(out / "validation.md", markdown_report(results)),
    ]
    for r in results:
        name = r.model.params.name
        full = r.runs["full throttle"]
        fig = _plot_runs(f"{name}: full throttle from standstill", [("model", full)], True)
        written.append(save_figure(fig, out / f"{r.file}_full_throttle.png", dpi=120))
        ranged = [(figure, run) for figure, run in r.runs.items() if figure != "full throttle"]
        if ranged:
            fig = _plot_runs(f"{name}: ranged runs at 80 % throttle", ranged, True)
            written.append(save_figure(fig, out / f"{r.file}_ranged.png", dpi=120))
    return written
