"""Shared formats of the report files: CSV and Markdown cells and tables, JSON values, figure colours."""

from __future__ import annotations

import colorsys
import csv
import io
import math

import numpy as np

COLORS = {"mpc": "tab:blue", "pi": "tab:orange", "lpf": "tab:green", "sumo_cc": "tab:red"}
"""Colour of each known controller in every figure."""
PALETTE = ("tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")
"""Qualitative colours, in order, of the other controllers (the rest of matplotlib's ``tab10``)."""
GOLDEN_RATIO = (math.sqrt(5) - 1) / 2
"""Hue step [turns] between generated colours once :data:`PALETTE` is used up."""
METRIC_LABELS = {
    "rms_speed_error_mps": "RMS speed error [m/s]",
    "fuel_l_per_100km": "fuel [l/100 km]",
    "rms_jerk_mps3": "RMS jerk [m/s³]",
    "solve_time_median_ms": "median computation per step [ms]",
}
"""The metrics ``compare.png`` shows, with their axis labels."""


def controller_colors(names) -> dict[str, str]:
    """A colour for every controller name, none twice.

    The known names get :data:`COLORS`; the others, in order, :data:`PALETTE`, then the known
    colours no name here uses, then colours generated on the colour wheel a golden-ratio turn apart.
    """
    names = list(dict.fromkeys(names))
    colors = {name: COLORS[name] for name in names if name in COLORS}
    used = set(colors.values())
    free = [c for c in (*PALETTE, *COLORS.values()) if c not in used]
    hue = 0.0
    for name in names:
        if name in colors:
            continue
        while not free:
            hue = (hue + GOLDEN_RATIO) % 1.0
            red, green, blue = colorsys.hsv_to_rgb(hue, 0.75, 0.8)
            generated = f"#{round(red * 255):02x}{round(green * 255):02x}{round(blue * 255):02x}"
            if generated not in used:
                free.append(generated)
        colors[name] = free.pop(0)
        used.add(colors[name])
    return colors


def csv_table(rows: list[list], header: list[str]) -> str:
    """CSV text of ``rows`` (lists of cells) under ``header``."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return buffer.getvalue()


def cell(value) -> str:
    """A CSV cell: booleans as 0/1, integers as they are, floats to 6 significant digits, nan empty."""
    if isinstance(value, (bool, np.bool_)):
        return str(int(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return "" if not math.isfinite(value) else f"{value:.6g}"
    return str(value)


def short_cell(value) -> str:
    """A table cell: integers as they are, other numbers to 3 decimals, nan as a dash."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(int(value))
    return "–" if not math.isfinite(value) else f"{value:.3f}"


def json_safe(value):
    """``value`` with every non-finite float (also inside dicts, lists and tuples) replaced by ``None``."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def markdown_table(rows: list[dict], columns: list[str]) -> str:
    """A Markdown table of ``columns`` of ``rows`` (strings as they are, numbers by :func:`short_cell`)."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        cells = [row[c] if isinstance(row[c], str) else short_cell(row[c]) for c in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
