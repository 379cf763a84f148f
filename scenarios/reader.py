"""Typed, validated access to the tables of a parsed input file (scenario, route)."""

from __future__ import annotations

import math

from speedmpc.models.checks import is_finite_real
from speedmpc.models.errors import InputFileError
from speedmpc.models.vehicle_file import FieldDoc


class FileReader:
    """Typed access to a parsed TOML table with errors that name file and field.

    Parameters
    ----------
    path : str or Path
        The file read, for the messages.
    error : type
        The :class:`~speedmpc.models.errors.InputFileError` raised, called as
        ``error(path, field, value, allowed)``.
    fields : dict
        The file's :class:`~speedmpc.models.vehicle_file.FieldDoc` entries by dotted name
        (:meth:`field` takes a number's default and bounds from them).
    """

    def __init__(self, path, error: type[InputFileError], fields: dict[str, FieldDoc]):
        self.path = path
        self.error = error
        self.fields = fields

    def fail(self, dotted, value, allowed):
        """Raise the file's error for field ``dotted`` with ``value`` and what is ``allowed``."""
        raise self.error(self.path, dotted, value, allowed)

    def table(self, raw, dotted, keys, required=False):
        """The sub-table ``dotted`` of ``raw`` (``{}`` when absent and not ``required``), its keys among ``keys``."""
        value = raw.get(dotted.split(".")[-1]) if raw is not None else None
        if value is None:
            if required:
                self.fail(dotted, None, "is required (a table)")
            return {}
        if not isinstance(value, dict):
            self.fail(dotted, value, "must be a table")
        for key in value:
            if keys is not None and key not in keys:
                self.fail(f"{dotted}.{key}", value[key], f"unknown key; allowed: {sorted(keys)}")
        return value

    def number(self, table, dotted, default=None, low=-math.inf, high=math.inf, low_open=False):
        """A finite number in ``[low, high]`` (``(low, high]`` with ``low_open``), ``default`` when absent."""
        key = dotted.split(".")[-1]
        if key not in table:
            if default is None:
                self.fail(dotted, None, "is required")
            return float(default)
        value = table[key]
        if not is_finite_real(value):
            self.fail(dotted, value, "must be a finite number")
        if (value <= low if low_open else value < low) or value > high:
            bracket = "(" if low_open else "["
            self.fail(dotted, value, f"must lie in {bracket}{low:g}, {high:g}]")
        return float(value)

    def field(self, table, dotted, default=None):
        """A number checked against its :data:`FIELDS` entry (``default`` overrides the entry's)."""
        spec = self.fields[dotted]
        low = -math.inf if spec.low is None else spec.low
        high = math.inf if spec.high is None else spec.high
        return self.number(table, dotted, spec.default if default is None else default, low, high, spec.low_open)

    def text(self, table, dotted, default=None, choices=None):
        """A non-empty string (one of ``choices`` if given), ``default`` when absent."""
        key = dotted.split(".")[-1]
        if key not in table:
            if default is None:
                self.fail(dotted, None, "is required")
            return default
        value = table[key]
        if not isinstance(value, str) or not value.strip():
            self.fail(dotted, value, "must be a non-empty string")
        if choices is not None and value not in choices:
            self.fail(dotted, value, f"must be one of {list(choices)}")
        return value

    def pairs(
        self,
        table,
        dotted,
        x_name,
        y_name,
        x_low=-math.inf,
        y_low=-math.inf,
        y_high=math.inf,
        increasing=True,
        x_high=math.inf,
    ):
        """A non-empty list of ``[x, y]`` number pairs within the bounds, ``x`` strictly increasing if asked."""
        key = dotted.split(".")[-1]
        value = table.get(key)
        if not isinstance(value, list) or not value:
            self.fail(dotted, value, f"must be a non-empty list of [{x_name}, {y_name}] pairs")
        out = []
        for i, pair in enumerate(value):
            if not isinstance(pair, list) or len(pair) != 2 or not all(is_finite_real(x) for x in pair):
                self.fail(f"{dotted}[{i}]", pair, f"must be a pair of finite numbers [{x_name}, {y_name}]")
            if not x_low <= pair[0] <= x_high:
                bound = f"must be >= {x_low:g}" if x_high == math.inf else f"must lie in [{x_low:g}, {x_high:g}]"
                self.fail(f"{dotted}[{i}]", pair, f"{x_name} {bound}")
            if not y_low <= pair[1] <= y_high:
                self.fail(f"{dotted}[{i}]", pair, f"{y_name} must lie in [{y_low:g}, {y_high:g}]")
            out.append((float(pair[0]), float(pair[1])))
        if increasing:
            for i in range(1, len(out)):
                if out[i][0] <= out[i - 1][0]:
                    self.fail(f"{dotted}[{i}]", list(out[i]), f"{x_name} must be strictly increasing")
        return out
