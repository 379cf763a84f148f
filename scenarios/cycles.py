"""Drive cycles as reference-speed profiles: NEDC from its breakpoints, WLTC, user CSV files.

NEDC (docs/cycles.md): four ECE-15 urban cycles (195 s each) then the EUDC (400 s), linear
between breakpoints, 1180 s and about 11.0 km. WLTC classes come from the optional PyPI
package ``wltp`` (module ``wltp.cycles``, km/h at 1 Hz). User cycles are CSV files with
columns ``time_s,speed_kmh`` and optionally ``grade_pct``.
"""

from __future__ import annotations

import csv
import importlib
import io
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from speedmpc.models.constants import KMH
from speedmpc.models.errors import InputFileError
from speedmpc.models.files import read_input_text

ECE15 = (
    (0, 0),
    (11, 0),
    (15, 15),
    (23, 15),
    (25, 10),
    (28, 0),
    (49, 0),
    (54, 15),
    (56, 15),
    (61, 32),
    (85, 32),
    (93, 10),
    (96, 0),
    (117, 0),
    (122, 15),
    (124, 15),
    (133, 35),
    (135, 35),
    (143, 50),
    (155, 50),
    (163, 35),
    (176, 35),
    (178, 35),
    (185, 10),
    (188, 0),
    (195, 0),
)
"""ECE-15 urban cycle breakpoints (time [s], speed [km/h])."""
EUDC = (
    (0, 0),
    (20, 0),
    (25, 15),
    (27, 15),
    (36, 35),
    (38, 35),
    (46, 50),
    (48, 50),
    (61, 70),
    (111, 70),
    (119, 50),
    (188, 50),
    (201, 70),
    (251, 70),
    (286, 100),
    (316, 100),
    (336, 120),
    (346, 120),
    (362, 80),
    (370, 50),
    (380, 0),
    (400, 0),
)
"""Extra-urban driving cycle breakpoints (time [s], speed [km/h])."""
WLTC_CLASSES = ("class1", "class2", "class3a", "class3b")
_WLTC_TABLES = {
    "class1": ("class1", "class_data"),
    "class2": ("class2", "class_data"),
    "class3a": ("class3", "class_data_a"),
    "class3b": ("class3", "class_data_b"),
}
"""Module of ``wltp.cycles`` and table function of each WLTC class."""
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?", re.ASCII)
"""A decimal number as a CSV cell must write it (ASCII digits; no ``_`` separators, ``nan``, ``inf`` or hex)."""


def _cell_number(text: str) -> float:
    """The number of a CSV cell (surrounding blanks allowed), strictly a decimal; else ``ValueError``."""
    text = text.strip()
    if not _NUMBER.fullmatch(text):
        raise ValueError(text)
    return float(text)


@dataclass(frozen=True)
class Cycle:
    """A drive cycle: time [s], speed [m/s], and grade [rad] over the cycle's distance."""

    name: str
    time: np.ndarray
    speed: np.ndarray
    grade: np.ndarray | None = None

    @property
    def duration(self) -> float:
        """Length of the cycle [s]."""
        return float(self.time[-1] - self.time[0])

    @property
    def distance(self) -> float:
        """Distance driven following the cycle exactly [m]."""
        return float(np.trapezoid(self.speed, self.time))

    def positions(self) -> np.ndarray:
        """Distance along the cycle at each time sample [m]."""
        steps = 0.5 * (self.speed[1:] + self.speed[:-1]) * np.diff(self.time)
        return np.concatenate([[0.0], np.cumsum(steps)])


def _breakpoints(points, offset: float = 0.0):
    t = np.array([p[0] for p in points], dtype=float) + offset
    v = np.array([p[1] for p in points], dtype=float) * KMH
    return t, v


def nedc() -> Cycle:
    """The NEDC: 4 x ECE-15 then EUDC, built from its breakpoints (docs/cycles.md)."""
    times, speeds = [], []
    for repeat in range(4):
        t, v = _breakpoints(ECE15, 195.0 * repeat)
        times.append(t if repeat == 0 else t[1:])
        speeds.append(v if repeat == 0 else v[1:])
    t, v = _breakpoints(EUDC, 780.0)
    times.append(t[1:])
    speeds.append(v[1:])
    return Cycle("NEDC", np.concatenate(times), np.concatenate(speeds))


def wltc(wltc_class: str) -> Cycle:
    """A WLTC class (1 Hz, km/h in the tables) from the optional ``wltp`` package's ``wltp.cycles``.

    Class 3a is for vehicles with a top speed below 120 km/h, 3b for the others (the two
    differ in the extra-high phase).

    Raises
    ------
    ImportError
        If ``wltp`` is not installed (the message has the install command and the import error).
    """
    if wltc_class not in WLTC_CLASSES:
        raise ValueError(f"wltc: class {wltc_class!r}: must be one of {list(WLTC_CLASSES)}")
    module, table = _WLTC_TABLES[wltc_class]
    try:
        data = getattr(importlib.import_module(f"wltp.cycles.{module}"), table)()
    except ImportError as exc:
        raise ImportError(
            f"WLTC cycles need the optional package 'wltp' (pip install 'speedmpc[wltp]'): {exc}"
        ) from exc
    speed_kmh = np.asarray(data["cycle"], dtype=float)
    return Cycle(f"WLTC {wltc_class}", np.arange(len(speed_kmh), dtype=float), speed_kmh * KMH)


def load_cycle_csv(path: str | Path) -> Cycle:
    """A user drive cycle from CSV: ``time_s,speed_kmh[,grade_pct]``, time strictly increasing.

    Raises
    ------
    InputFileError
        Naming the file, the row and column, the value and what is allowed.
    """
    path = Path(path)
    text = read_input_text(path, InputFileError, "cycle file")
    try:
        rows = list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as exc:
        raise InputFileError(path, "", None, f"is not a valid CSV file ({exc})", "cycle file") from None
    if not rows:
        raise InputFileError(path, "", None, "is empty; expected a header time_s,speed_kmh[,grade_pct]", "cycle file")
    header = [h.strip() for h in rows[0]]
    allowed = (["time_s", "speed_kmh"], ["time_s", "speed_kmh", "grade_pct"])
    if header not in allowed:
        raise InputFileError(
            path, "header", ",".join(header), "must be time_s,speed_kmh or time_s,speed_kmh,grade_pct", "cycle file"
        )
    values = []
    for number, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(header):
            raise InputFileError(path, f"row {number}", ",".join(row), f"must have {len(header)} columns", "cycle file")
        try:
            values.append([_cell_number(x) for x in row])
        except ValueError:
            raise InputFileError(
                path, f"row {number}", ",".join(row), "must hold decimal numbers (such as 80 or 8.5e1)", "cycle file"
            ) from None
    data = np.array(values)
    if len(data) < 2:
        raise InputFileError(path, "", len(data), "must hold at least 2 rows of data", "cycle file")
    if not np.all(np.isfinite(data)):
        raise InputFileError(path, "values", "nan/inf", "must be finite numbers", "cycle file")
    if np.any(np.diff(data[:, 0]) <= 0):
        bad = int(np.nonzero(np.diff(data[:, 0]) <= 0)[0][0]) + 3
        raise InputFileError(path, f"row {bad}", data[bad - 2, 0], "time_s must be strictly increasing", "cycle file")
    if np.any(data[:, 1] < 0) or np.any(data[:, 1] > 300):
        raise InputFileError(path, "speed_kmh", float(data[:, 1].min()), "must lie in [0, 300] km/h", "cycle file")
    grade = None
    if data.shape[1] == 3:
        if np.any(np.abs(data[:, 2]) > 30):
            raise InputFileError(
                path, "grade_pct", float(np.abs(data[:, 2]).max()), "must lie in [-30, 30] %", "cycle file"
            )
        grade = np.arctan(data[:, 2] / 100.0)
    return Cycle(path.stem, data[:, 0] - data[0, 0], data[:, 1] * KMH, grade)
