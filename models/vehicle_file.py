"""Load and validate vehicle files (TOML).

Every numeric parameter is written as an inline table that carries its source::

    mass = { value = 1645.0, unit = "kg", basis = "thesis", source = "thesis Table 1" }

``unit`` must be the one the field expects (rpm and km/h are accepted only where named
here and converted to SI on load); ``basis`` says where the value comes from
(:data:`BASES`: the thesis, a datasheet, physics, an assumption, a reconstruction, a
derivation or a calibration). Only ``calibrated`` requires a further key (``range``, the
documented physical range it was calibrated within); any basis but ``thesis`` may record
the published thesis value it replaces in ``thesis_value``. Text fields (``driven_axle``,
``device``) carry ``value``, ``basis`` and ``source`` too.

All problems raise :class:`speedmpc.models.errors.VehicleFileError` naming the file, the field,
the value and what is allowed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from speedmpc.models.checks import is_finite_real, is_integer
from speedmpc.models.constants import RPM
from speedmpc.models.errors import VehicleFileError
from speedmpc.models.files import bundled_names, bundled_or_given_path, read_toml
from speedmpc.models.params import (
    FUEL_MODELS,
    Body,
    Brakes,
    Driveline,
    Engine,
    Fuel,
    Launch,
    Provenance,
    Shifting,
    Tyres,
    VehicleParams,
)

BASES = {
    "thesis": "the thesis's own value (`thesis_value` is not allowed: there is nothing it replaces)",
    "datasheet": "a manufacturer's or other published datasheet, cited in `source`",
    "physical": "a physically based value (textbook range, measurement practice), e.g. one that replaces an "
    "implausible thesis value",
    "assumed": "an assumption, with its reasoning in `source`",
    "reconstructed": "reconstructed from other published data (e.g. rated power and torque)",
    "calibrated": "fitted to validation rows; requires `range`, the documented physical range it lies in",
    "derived": "computed from other values, the computation in `source`",
}
"""Allowed ``basis`` values and what each means and requires."""


@dataclass(frozen=True)
class FieldDoc:
    """Declarative definition of one key of an input file: what the loader accepts and the reference shows.

    The loaders take the keys they accept from tuples of these (:func:`table_keys`), so a key
    cannot be accepted without being documented. Number bounds, where given, are the ones the
    loader checks.

    Attributes
    ----------
    name : str
        Dotted name, e.g. ``"reference.speed_kmh"``; a table is named like a key.
    meaning : str
        What the key means (one or two sentences).
    kind : str
        ``number``, ``integer``, ``text``, ``bool``, ``list``, ``pairs``, ``table`` or ``tables``
        (an array of tables).
    unit : str
        Unit in the file (``km/h``, ``%``, ``s``, ...), ``-`` where there is none.
    allowed : str
        Allowed values beyond the bounds, in words (may be empty).
    required : bool
        Whether the key must be given.
    default : object
        Value used when the key is absent (``None``: no single value, see ``default_note``).
    default_note : str
        The default in words, where it is not a single value or needs explaining.
    low, high : float or None
        Bounds the loader checks for a number, in file units.
    low_open : bool
        Whether ``low`` itself is excluded.
    """

    name: str
    meaning: str
    kind: str = "number"
    unit: str = "-"
    allowed: str = ""
    required: bool = True
    default: object = None
    default_note: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False

    @property
    def allowed_text(self) -> str:
        """The allowed values in words: the bounds (as the loader reports them) and ``allowed``."""
        parts = []
        if self.low is not None and self.high is not None:
            parts.append(f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}]")
        elif self.low is not None:
            parts.append(f"{'>' if self.low_open else '>='} {self.low:g}")
        elif self.high is not None:
            parts.append(f"<= {self.high:g}")
        if self.allowed:
            parts.append(self.allowed)
        return "; ".join(parts)

    @property
    def default_text(self) -> str:
        """The default in words: ``required``, the value, and/or ``default_note``."""
        if self.required:
            return "required"
        value = "" if self.default is None else _toml_value(self.default)
        return " ".join(x for x in (value, self.default_note) if x) or "none"


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "`true`" if value else "`false`"
    if isinstance(value, str):
        return f'`"{value}"`'
    return f"`{value!r}`"


def table_keys(fields, table: str = "") -> set[str]:
    """The keys a table accepts: the names of ``fields`` one level below ``table`` (``""``: top level)."""
    prefix = f"{table}." if table else ""
    return {f.name[len(prefix) :] for f in fields if f.name.startswith(prefix) and "." not in f.name[len(prefix) :]}


FILE_FIELDS = (
    FieldDoc("name", "Name of the vehicle, shown in tables and plots.", kind="text", allowed="non-empty string"),
    FieldDoc("description", "One line on what the vehicle is.", kind="text", allowed="non-empty string"),
    FieldDoc(
        "calibration",
        "Which validation rows the calibrated parameters were fitted to, and how to reproduce the fit.",
        kind="table",
        required=False,
        default_note='none; required when any parameter has `basis = "calibrated"`',
    ),
    FieldDoc(
        "calibration.fitted_figures",
        "Names of the validation rows the calibrated values were fitted to (every other row is a check only).",
        kind="list",
        allowed="non-empty list of non-empty strings",
    ),
    FieldDoc(
        "calibration.command",
        "The command that reproduces the calibration.",
        kind="text",
        allowed="non-empty string",
    ),
)
"""Top-level keys and the ``[calibration]`` table of a vehicle file (sections are in :data:`SCHEMA`)."""

ENTRY_FIELDS = (
    FieldDoc("value", "The value, in the field's unit.", kind="number", allowed="as the field requires"),
    FieldDoc(
        "unit",
        "The field's unit, exactly as listed for it (a check that the value is in the expected unit).",
        kind="text",
        required=False,
        default_note="required on every field except text fields, which take none",
    ),
    FieldDoc(
        "basis",
        "Where the value comes from: " + "; ".join(f"`{b}`: {meaning}" for b, meaning in BASES.items()) + ".",
        kind="text",
        allowed="one of " + ", ".join(f"`{b}`" for b in BASES),
    ),
    FieldDoc(
        "source",
        "Citation or reasoning for the value.",
        kind="text",
        allowed="non-empty string",
    ),
    FieldDoc(
        "thesis_value",
        "The published thesis value that this one replaces, where there is one (a record, not used by the model).",
        kind="number",
        allowed="of the field's kind (a number, a list of numbers or a text)",
        required=False,
        default_note='none: the value replaces no thesis value; not allowed with `basis = "thesis"`',
    ),
    FieldDoc(
        "range",
        "Documented physical range `[low, high]` (file units); the value must lie inside.",
        kind="list",
        allowed="`[low, high]`, low <= high; only on a single number",
        required=False,
        default_note='none; required with `basis = "calibrated"`',
    ),
)
"""Keys of the inline table that carries every vehicle-file parameter."""


@dataclass(frozen=True)
class _Field:
    """Schema of one file field: its type, unit, SI scale, value checks and meaning.

    ``meaning`` and ``rule`` (cross-field rules checked by :func:`consistency_problem`) are
    shown in the vehicle-file reference; ``allowed_text`` states the value checks in words.
    """

    kind: str  # "number", "numbers", "number_or_numbers" (one or a list), "rows" (a list of lists), "text", "integer"
    unit: str = "-"
    scale: float = 1.0
    check: Callable[[object], str | None] | None = None
    choices: tuple[str, ...] = ()
    required: bool = True
    meaning: str = ""
    rule: str = ""
    default_note: str = ""

    @property
    def allowed_text(self) -> str:
        """Allowed values in words: the choices or the value check, then the cross-field rule."""
        parts = []
        if self.choices:
            parts.append("one of " + ", ".join(f'`"{c}"`' for c in self.choices))
        if self.check is not None:
            parts.append(getattr(self.check, "allowed", ""))
        if self.rule:
            parts.append(self.rule)
        return "; ".join(p for p in parts if p)

    @property
    def default_text(self) -> str:
        """``required``, or what an absent optional field means."""
        return "required" if self.required else (self.default_note or "none")


def _allows(text):
    """Mark a value check with the allowed values in words (for the reference)."""

    def mark(check):
        check.allowed = text
        return check

    return mark


def _between(low: float, high: float, low_open: bool = False):
    """A check that a number lies in ``[low, high]`` (``(low, high]`` with ``low_open``): the physical bounds."""
    text = f"{'(' if low_open else '['}{low:g}, {high:g}]"

    @_allows(text)
    def check(v):
        return None if (v > low if low_open else v >= low) and v <= high else f"must lie in {text}"

    return check


def _items(low: float, high: float, most: int, shape=None):
    """A check of a list: at most ``most`` numbers, each in ``[low, high]``, then ``shape`` (its other rules)."""
    text = f"at most {most} numbers, each in [{low:g}, {high:g}]"

    @_allows("; ".join(x for x in (getattr(shape, "allowed", ""), text) if x))
    def check(v):
        problem = shape(v) if shape is not None else None
        if problem:
            return problem
        if len(v) > most:
            return f"must hold at most {most} numbers"
        if any(not low <= x <= high for x in v):
            return f"must all lie in [{low:g}, {high:g}]"
        return None

    return check


@_allows("[0, 1]")
def _closed_unit_interval(v):
    return None if 0 <= v <= 1 else "must be in [0, 1]"


@_allows("`[at 0 throttle, at full throttle]`, positive, not decreasing")
def _pair_non_decreasing_positive(v):
    if len(v) != 2:
        return "must be a list of 2 numbers: [at 0 throttle, at full throttle]"
    if not (0 < v[0] <= v[1]):
        return "must be positive and not decreasing with throttle"
    return None


def _increasing(min_len):
    @_allows(f"at least {min_len} numbers, strictly increasing")
    def check(v):
        if len(v) < min_len:
            return f"must hold at least {min_len} numbers"
        if any(b <= a for a, b in zip(v, v[1:])):
            return "must be strictly increasing"
        return None

    return check


@_allows("at least 1 ratio, all > 0, strictly decreasing (first gear first)")
def _ratios(v):
    if len(v) < 1:
        return "must hold at least 1 gear ratio"
    if any(x <= 0 for x in v):
        return "must all be > 0"
    if any(b >= a for a, b in zip(v, v[1:])):
        return "must be strictly decreasing (first gear first)"
    return None


def _per_gear(low: float, high: float):
    """A check of one number or a list of numbers (one per gear, counted by :func:`consistency_problem`)."""
    text = f"one number for all gears or a list of one per gear, each in [{low:g}, {high:g}]"

    @_allows(text)
    def check(v):
        values = v if isinstance(v, tuple) else (v,)
        if not values:
            return "must be a number or a non-empty list of numbers"
        if any(not low <= x <= high for x in values):
            return f"must lie in [{low:g}, {high:g}]"
        return None

    return check


@_allows("at least 4 points, all >= 0")
def _torques(v):
    if len(v) < 4:
        return "must hold at least 4 torque points"
    if any(x < 0 for x in v):
        return "must all be >= 0 N m"
    return None


@_allows("at least 2 numbers in [0, 1], strictly increasing")
def _speed_ratio(v):
    if len(v) < 2:
        return "must hold at least 2 numbers"
    if any(x < 0 or x > 1 for x in v):
        return "must all lie in [0, 1]"
    return _increasing(2)(v)


@_allows("at least 2 numbers, all > 0")
def _positive_list(v):
    if len(v) < 2 or any(x <= 0 for x in v):
        return "must hold at least 2 numbers, all > 0"
    return None


_TC_ONLY = 'none; required with `device = "torque_converter"`, not allowed with `"clutch"`'
_MAP_ONLY = 'none; required with `model = "bsfc_map"`'


def _map_values(low: float, high: float):
    """A check of a map's rows: each non-empty, all of one length, every value in ``[low, high]``."""
    text = f"rows of equal length, every value in [{low:g}, {high:g}]"

    @_allows(text)
    def check(rows):
        if len({len(row) for row in rows}) != 1:
            return "must have rows of equal length"
        if any(not low <= x <= high for row in rows for x in row):
            return f"must all lie in [{low:g}, {high:g}]"
        return None

    return check


SCHEMA: dict[str, dict[str, _Field]] = {
    "body": {
        "mass": _Field("number", "kg", check=_between(50.0, 200e3), meaning="Vehicle mass without payload."),
        "frontal_area": _Field("number", "m^2", check=_between(0.1, 30.0), meaning="Frontal area A."),
        "drag_coefficient": _Field(
            "number", "-", check=_between(0.05, 3.0), meaning="Aerodynamic drag coefficient C_d."
        ),
        "rolling_coefficient": _Field(
            "number", "-", check=_between(0.0, 0.1), meaning="Rolling-resistance coefficient C_r."
        ),
        "wheelbase": _Field(
            "number", "m", check=_between(0.5, 30.0), meaning="Axle-to-axle distance, for load transfer."
        ),
        "cg_height": _Field(
            "number", "m", check=_between(0.0, 5.0), meaning="Height of the centre of gravity, for load transfer."
        ),
    },
    "tyres": {
        "radius": _Field("number", "m", check=_between(0.1, 2.0), meaning="Static loaded tyre radius r."),
        "friction_coefficient": _Field(
            "number",
            "-",
            check=_between(0.05, 2.0),
            meaning="Peak tyre-road friction μ: a traction limit, not a resistance.",
        ),
        "wheel_inertia": _Field(
            "number", "kg m^2", check=_between(0.0, 1000.0), meaning="Sum of the inertias of all wheels."
        ),
        "driven_axle": _Field("text", choices=("all", "rear", "front"), meaning="Which wheels are driven."),
        "driven_load_fraction": _Field(
            "number",
            "-",
            check=_between(0.1, 1.0),
            meaning="Static share of the vehicle weight on the driven wheels (sets the traction limit).",
            rule='must be 1 when `driven_axle = "all"`',
        ),
        "undriven_inertia_fraction": _Field(
            "number",
            "-",
            check=_closed_unit_interval,
            required=False,
            meaning="Share of `tyres.wheel_inertia` in the undriven wheels: what the vehicle still accelerates "
            "when the driven tyres slip (e.g. 1/3 for a 4x2 truck with twin rear tyres, 2 of 6 alike wheels).",
            rule='must be 0 when `driven_axle = "all"`',
            default_note='0 with `driven_axle = "all"`, else 0.5 (alike wheels on two axles, one of them driven)',
        ),
    },
    "driveline": {
        "gear_ratios": _Field(
            "numbers",
            "-",
            check=_items(0.1, 30.0, 32, _ratios),
            meaning="Gearbox ratios i_g, first gear first; their number is the gears'.",
        ),
        "final_drive": _Field(
            "number_or_numbers",
            "-",
            check=_per_gear(0.5, 20.0),
            meaning="Final-drive ratio i_f: one for all gears, or one per gear (a dual-clutch gearbox has one per "
            "output shaft); the overall ratio of a gear is i_g i_f.",
            rule="a list holds as many numbers as `driveline.gear_ratios`",
        ),
        "efficiency": _Field("number", "-", check=_between(0.5, 1.0), meaning="Driveline efficiency η."),
        "engine_inertia": _Field("number", "kg m^2", check=_between(0.0, 50.0), meaning="Engine (flywheel) inertia."),
    },
    "engine": {
        "curve_speeds": _Field(
            "numbers",
            "rpm",
            RPM,
            check=_items(0.0, 25000.0, 1000, _increasing(4)),
            meaning="Engine speeds of the full-load torque curve's points.",
            rule="first point at most 1.5 x `engine.idle_speed`, last point at `engine.cutoff_speed`",
        ),
        "curve_torques": _Field(
            "numbers",
            "N m",
            check=_items(0.0, 50000.0, 1000, _torques),
            meaning="Full-load torque at `curve_speeds`.",
            rule="as many points as `engine.curve_speeds`, one positive, the last (the cut-off) 0",
        ),
        "reconstructed_from_speed": _Field(
            "number",
            "rpm",
            RPM,
            check=_between(0.0, 25000.0),
            required=False,
            meaning="Curve points at or above this speed are reconstructed (from rated data), not measured; "
            "the lowest curve speed means all are (a record, not used by the model).",
            default_note="none: no point is singled out; the `basis` of `engine.curve_torques` applies to every point",
        ),
        "max_fit_deviation": _Field(
            "number",
            "N m",
            check=_between(0.0, 5000.0, low_open=True),
            meaning="Largest allowed deviation of the smoothed torque curve from the curve points.",
        ),
        "idle_speed": _Field(
            "number",
            "rpm",
            RPM,
            check=_between(100.0, 5000.0),
            meaning="Idle speed: the engine never runs slower.",
            rule="below `engine.cutoff_speed`",
        ),
        "cutoff_speed": _Field(
            "number",
            "rpm",
            RPM,
            check=_between(500.0, 25000.0),
            meaning="Cut-off (rev-limiter) speed: no torque above it.",
        ),
        "friction_torque_idle": _Field(
            "number", "N m", check=_between(0.0, 10000.0), meaning="Engine drag torque at closed throttle, at idle."
        ),
        "friction_torque_cutoff": _Field(
            "number",
            "N m",
            check=_between(0.0, 10000.0),
            meaning="Engine drag torque at closed throttle, at the cut-off speed.",
        ),
        "torque_time_constant": _Field(
            "number",
            "s",
            check=_between(0.01, 10.0),
            meaning="First-order time constant of the torque build-up (turbo lag).",
        ),
    },
    "launch": {
        "device": _Field(
            "text", choices=("torque_converter", "clutch"), meaning="How the vehicle starts from standstill."
        ),
        "launch_speed": _Field(
            "number",
            "rpm",
            RPM,
            check=_between(100.0, 25000.0),
            meaning="Engine speed held while the launch device slips, at full throttle (converter stall speed).",
            rule="between `engine.idle_speed` and `engine.cutoff_speed`",
        ),
        "speed_ratio": _Field(
            "numbers",
            "-",
            check=_items(0.0, 1.0, 100, _speed_ratio),
            required=False,
            meaning="Torque-converter speed ratios (turbine / pump speed).",
            default_note=_TC_ONLY,
        ),
        "torque_ratio": _Field(
            "numbers",
            "-",
            check=_items(0.01, 10.0, 100, _positive_list),
            required=False,
            meaning="Torque-converter torque ratios at `speed_ratio`.",
            rule="as many numbers as `launch.speed_ratio`",
            default_note=_TC_ONLY,
        ),
        "start_gear": _Field(
            "integer",
            "-",
            check=_between(1, 32),
            meaning="Gear engaged at standstill (1: first gear).",
            rule="at most the number of gears",
        ),
    },
    "shifting": {
        "upshift_speed": _Field(
            "numbers",
            "rpm",
            RPM,
            check=_items(100.0, 25000.0, 2, _pair_non_decreasing_positive),
            meaning="Engine speed that triggers an upshift, at 0 and at full throttle.",
            rule="above `engine.idle_speed`, at most `engine.cutoff_speed`",
        ),
        "downshift_speed": _Field(
            "numbers",
            "rpm",
            RPM,
            check=_items(100.0, 25000.0, 2, _pair_non_decreasing_positive),
            meaning="Engine speed that triggers a downshift, at 0 and at full throttle.",
            rule="at least `engine.idle_speed`, below the upshift speed x the largest ratio step (no chatter)",
        ),
        "shift_duration": _Field(
            "number", "s", check=_between(0.0, 5.0), meaning="Time during which traction is reduced at a shift."
        ),
        "shift_torque_factor": _Field(
            "number",
            "-",
            check=_closed_unit_interval,
            meaning="Share of the engine torque demand kept during a shift (0: full interruption).",
        ),
        "min_time_in_gear": _Field(
            "number", "s", check=_between(0.0, 60.0), meaning="Shortest time between two shifts."
        ),
    },
    "brakes": {
        "max_force": _Field(
            "number",
            "N",
            check=_between(100.0, 2e6),
            meaning="Brake force at full pedal, before the tyre-friction limit.",
        ),
    },
    "fuel": {
        "lower_heating_value": _Field(
            "number", "J/kg", check=_between(1e6, 1.5e8), meaning="Lower heating value of the fuel."
        ),
        "density": _Field("number", "kg/m^3", check=_between(0.05, 2000.0), meaning="Fuel density."),
        "indicated_efficiency": _Field(
            "number",
            "-",
            check=_between(0.05, 0.8),
            meaning="Indicated efficiency of the engine (fuel power = indicated power / this).",
        ),
        "idle_fuel_rate": _Field(
            "number",
            "kg/s",
            check=_between(0.0, 0.1),
            meaning="Fuel mass flow at idle, always burnt (overrun fuel cut is not modelled).",
        ),
        "model": _Field(
            "text",
            choices=FUEL_MODELS,
            required=False,
            meaning="Fuel model: the Willans line above, or the BSFC map below.",
            default_note='`"willans"`',
        ),
        "bsfc_speeds": _Field(
            "numbers",
            "rpm",
            RPM,
            check=_items(0.0, 25000.0, 100, _increasing(2)),
            required=False,
            meaning="Engine speeds of the BSFC map's rows.",
            rule='with `bsfc_torques` and `bsfc`; required with `model = "bsfc_map"`',
            default_note=_MAP_ONLY,
        ),
        "bsfc_torques": _Field(
            "numbers",
            "N m",
            check=_items(1e-3, 1e5, 100, _increasing(2)),
            required=False,
            meaning="Brake torques of the BSFC map's columns (all > 0: the map is unbounded at zero torque).",
            rule="with `bsfc_speeds` and `bsfc`",
            default_note=_MAP_ONLY,
        ),
        "bsfc": _Field(
            "rows",
            "g/kWh",
            1e-3 / 3.6e6,
            check=_map_values(100.0, 2000.0),
            required=False,
            meaning="Brake-specific fuel consumption, one row per `bsfc_speeds` entry, one column per `bsfc_torques` "
            "entry (bilinear between them, held beyond).",
            rule="as many rows as `bsfc_speeds`, as many columns as `bsfc_torques`",
            default_note=_MAP_ONLY,
        ),
    },
}
"""Sections and fields of a vehicle file: kind, file unit, SI scale, checks and meaning."""

SECTION_MEANINGS = {
    "body": "Mass and road-load coefficients of the vehicle body.",
    "tyres": "Tyre-road contact and wheel inertia.",
    "driveline": "Gearbox, final drive and their losses.",
    "engine": "Full-load torque curve, friction and torque build-up of the engine.",
    "launch": "How the vehicle starts from standstill (engine speed floored at idle).",
    "shifting": "Throttle-dependent shift schedule with hysteresis, and the shift process.",
    "brakes": "Service brakes.",
    "fuel": "Fuel model: a Willans line (fuel power = indicated power / indicated efficiency, plus idle) or a "
    "brake-specific fuel consumption map over engine speed and torque.",
}
"""One line per section of :data:`SCHEMA` (all sections are required)."""

_TOP_LEVEL = table_keys(FILE_FIELDS) | set(SCHEMA)
_CALIBRATION_KEYS = table_keys(FILE_FIELDS, "calibration")
_ENTRY_KEYS = table_keys(ENTRY_FIELDS)


def bundled_vehicle_names() -> list[str]:
    """Names of the vehicle files shipped with speedmpc (file stem without ``.toml``)."""
    return bundled_names("speedmpc.models", "vehicles")


def vehicle_path(name_or_path: str | Path) -> Path:
    """Path of a bundled vehicle name, or the given path.

    Raises
    ------
    VehicleFileError
        If it is neither a path nor a bundled name.
    """
    return bundled_or_given_path(name_or_path, "speedmpc.models", "vehicles", VehicleFileError, "vehicle")


def load_vehicle(name_or_path: str | Path) -> VehicleParams:
    """Load a vehicle by bundled name (``"car"``) or from a TOML file path.

    Returns
    -------
    VehicleParams
        Validated parameters in SI units with the provenance of every field.

    Raises
    ------
    VehicleFileError
        For any malformed, missing, unknown or physically inconsistent field.
    """
    path = vehicle_path(name_or_path)
    return parse_vehicle(read_toml(path, VehicleFileError), path)


def parse_vehicle(raw: dict, path: str | Path = "<memory>") -> VehicleParams:
    """Validate the parsed TOML of a vehicle file and build :class:`VehicleParams`."""
    for key in raw:
        if key not in _TOP_LEVEL:
            raise VehicleFileError(path, key, raw[key], f"unknown key; allowed top-level keys: {sorted(_TOP_LEVEL)}")
    name = _text(raw, "name", path)
    description = _text(raw, "description", path)
    fitted, command = _calibration(raw.get("calibration"), path)
    provenance: dict[str, Provenance] = {}
    values: dict[str, dict[str, object]] = {}
    for section, fields in SCHEMA.items():
        table = raw.get(section)
        if not isinstance(table, dict):
            raise VehicleFileError(path, section, table, "missing or not a table")
        for key in table:
            if key not in fields:
                raise VehicleFileError(path, f"{section}.{key}", table[key], f"unknown key; allowed: {sorted(fields)}")
        values[section] = {}
        for key, spec in fields.items():
            dotted = f"{section}.{key}"
            if key not in table:
                if spec.required:
                    raise VehicleFileError(path, dotted, None, "is required")
                continue
            value, prov = _entry(table[key], spec, dotted, path)
            values[section][key] = value
            provenance[dotted] = prov
    params = VehicleParams(
        name=name,
        description=description,
        body=Body(**values["body"]),
        tyres=Tyres(**values["tyres"]),
        driveline=Driveline(**values["driveline"]),
        engine=Engine(**values["engine"]),
        launch=Launch(**values["launch"]),
        shifting=Shifting(**values["shifting"]),
        brakes=Brakes(**values["brakes"]),
        fuel=Fuel(**values["fuel"]),
        source_file=str(path),
        calibrated_to=fitted,
        calibration_command=command,
        provenance=provenance,
    )
    calibrated = [k for k, v in provenance.items() if v.basis == "calibrated"]
    if calibrated and not fitted:
        raise VehicleFileError(
            path,
            "calibration.fitted_figures",
            None,
            f"required because {calibrated} are calibrated: list the validation rows they were fitted to",
        )
    problem = consistency_problem(params)
    if problem:
        dotted, value, allowed = problem
        raise VehicleFileError(path, dotted, value, allowed)
    return params


def with_fuel_model(params: VehicleParams, model: str) -> VehicleParams:
    """The vehicle with ``[fuel] model`` replaced by ``model`` (one of :data:`FUEL_MODELS`).

    Raises
    ------
    VehicleFileError
        Naming the vehicle file's ``fuel.model`` if ``model`` is unknown or its map is missing.
    """
    if model not in FUEL_MODELS:
        raise VehicleFileError(params.source_file, "fuel.model", model, f"must be one of {list(FUEL_MODELS)}")
    if model == "bsfc_map" and params.fuel.bsfc is None:
        raise VehicleFileError(
            params.source_file, "fuel.model", model, "needs the file's BSFC map (bsfc_speeds, bsfc_torques, bsfc)"
        )
    return params.with_changes(fuel={"model": model})


def consistency_problem(p: VehicleParams) -> tuple[str, object, str] | None:
    """First cross-field inconsistency of a parameter set, as ``(field, value, allowed)``.

    Values are reported in file units (rpm for engine speeds).
    """
    e, s, lau = p.engine, p.shifting, p.launch

    def rpm(x):
        return round(x / RPM, 3)

    if e.idle_speed >= e.cutoff_speed:
        return "engine.idle_speed", rpm(e.idle_speed), f"must be below engine.cutoff_speed ({rpm(e.cutoff_speed)} rpm)"
    if len(e.curve_speeds) != len(e.curve_torques):
        return (
            "engine.curve_torques",
            len(e.curve_torques),
            f"must hold as many points as engine.curve_speeds ({len(e.curve_speeds)})",
        )
    if not math.isclose(e.curve_speeds[-1], e.cutoff_speed, rel_tol=1e-9):
        return (
            "engine.curve_speeds",
            rpm(e.curve_speeds[-1]),
            f"last point must be at engine.cutoff_speed ({rpm(e.cutoff_speed)} rpm)",
        )
    if e.curve_torques[-1] != 0:
        return "engine.curve_torques", e.curve_torques[-1], "last point (the cut-off) must be 0 N m"
    if max(e.curve_torques) <= 0:
        return "engine.curve_torques", list(e.curve_torques), "must contain a positive torque"
    if e.curve_speeds[0] > e.idle_speed * 1.5:
        return "engine.curve_speeds", rpm(e.curve_speeds[0]), "first point must be at most 1.5 x idle speed"
    if not (e.idle_speed < lau.launch_speed < e.cutoff_speed):
        return "launch.launch_speed", rpm(lau.launch_speed), "must lie between idle and cut-off speed"
    if lau.start_gear > p.n_gears:
        return "launch.start_gear", lau.start_gear, f"must be at most the number of gears ({p.n_gears})"
    if lau.device == "torque_converter":
        for name in ("speed_ratio", "torque_ratio"):
            if not getattr(lau, name):
                return f"launch.{name}", None, "is required with device = 'torque_converter'"
        if len(lau.speed_ratio) != len(lau.torque_ratio):
            return (
                "launch.torque_ratio",
                list(lau.torque_ratio),
                f"must hold as many numbers as launch.speed_ratio ({len(lau.speed_ratio)})",
            )
    else:
        for name in ("speed_ratio", "torque_ratio"):
            if getattr(lau, name):
                return f"launch.{name}", list(getattr(lau, name)), "only allowed with device = 'torque_converter'"
    problem = _fuel_map_problem(p)
    if problem:
        return problem
    up, down = s.upshift_speed, s.downshift_speed
    if up[0] <= e.idle_speed:
        return "shifting.upshift_speed", [rpm(x) for x in up], f"must lie above idle ({rpm(e.idle_speed)} rpm)"
    if up[1] > e.cutoff_speed:
        return (
            "shifting.upshift_speed",
            [rpm(x) for x in up],
            f"must not exceed the cut-off ({rpm(e.cutoff_speed)} rpm)",
        )
    if down[0] < e.idle_speed:
        return "shifting.downshift_speed", [rpm(x) for x in down], f"must not be below idle ({rpm(e.idle_speed)} rpm)"
    dl = p.driveline
    if isinstance(dl.final_drive, tuple) and len(dl.final_drive) != p.n_gears:
        return (
            "driveline.final_drive",
            list(dl.final_drive),
            f"must be one number or a list of one per gear ({p.n_gears} numbers, as driveline.gear_ratios)",
        )
    ratios = dl.overall_ratios
    if len(ratios) > 1:
        step = min(b / a for a, b in zip(ratios, ratios[1:]))
        for i, label in enumerate(("0", "full")):
            if down[i] >= up[i] * step:
                return (
                    "shifting.downshift_speed",
                    [rpm(x) for x in down],
                    f"at {label} throttle must stay below upshift speed x largest overall-ratio step "
                    f"({rpm(up[i] * step)} rpm) so that shifts cannot chatter",
                )
    if p.tyres.driven_axle == "all" and p.tyres.driven_load_fraction != 1.0:
        return "tyres.driven_load_fraction", p.tyres.driven_load_fraction, "must be 1 when driven_axle = 'all'"
    if p.tyres.driven_axle == "all" and p.tyres.undriven_inertia_fraction not in (None, 0.0):
        return (
            "tyres.undriven_inertia_fraction",
            p.tyres.undriven_inertia_fraction,
            "must be 0 when driven_axle = 'all' (no wheel is undriven)",
        )
    return None


def _fuel_map_problem(p: VehicleParams) -> tuple[str, object, str] | None:
    """The BSFC map's fields: all three or none, required by ``model = "bsfc_map"``, of matching shapes."""
    f = p.fuel
    given = {name: getattr(f, name) for name in ("bsfc_speeds", "bsfc_torques", "bsfc")}
    missing = [name for name, value in given.items() if value is None]
    if f.model == "bsfc_map" and missing:
        return f"fuel.{missing[0]}", None, "is required with model = 'bsfc_map'"
    if missing and len(missing) < 3:
        return f"fuel.{missing[0]}", None, "is required with the other BSFC map fields"
    if missing:
        return None
    if len(f.bsfc) != len(f.bsfc_speeds):
        rows = len(f.bsfc_speeds)
        return "fuel.bsfc", f"{len(f.bsfc)} rows", f"must have one row per fuel.bsfc_speeds entry ({rows})"
    if len(f.bsfc[0]) != len(f.bsfc_torques):
        return (
            "fuel.bsfc",
            f"{len(f.bsfc[0])} columns",
            f"must have one column per fuel.bsfc_torques entry ({len(f.bsfc_torques)})",
        )
    return None


def _calibration(table, path) -> tuple[tuple[str, ...], str]:
    """The optional ``[calibration]`` table: fitted rows and the reproducing command."""
    if table is None:
        return (), ""
    if not isinstance(table, dict):
        raise VehicleFileError(path, "calibration", table, "must be a table with fitted_figures and command")
    for key in table:
        if key not in _CALIBRATION_KEYS:
            raise VehicleFileError(
                path, f"calibration.{key}", table[key], f"unknown key; allowed: {sorted(_CALIBRATION_KEYS)}"
            )
    figures = table.get("fitted_figures")
    if not (isinstance(figures, list) and figures and all(isinstance(f, str) and f for f in figures)):
        raise VehicleFileError(path, "calibration.fitted_figures", figures, "must be a non-empty list of figure names")
    command = table.get("command")
    if not isinstance(command, str) or not command.strip():
        raise VehicleFileError(
            path, "calibration.command", command, "must be the command that reproduces the calibration"
        )
    return tuple(figures), command


def _text(raw: dict, key: str, path) -> str:
    value = raw.get(key)
    if not isinstance(value, str) or not value.strip():
        raise VehicleFileError(path, key, value, "must be a non-empty string")
    return value


def _number(x) -> bool:
    """A finite number (an integer also below 1e300 in size)."""
    return is_finite_real(x) and (not isinstance(x, int) or abs(x) < 1e300)


def _entry(entry, spec: _Field, dotted: str, path) -> tuple[object, Provenance]:
    """Check one ``{value, unit, basis, source, ...}`` table; return SI value and provenance."""
    if not isinstance(entry, dict):
        raise VehicleFileError(
            path, dotted, entry, "must be a table like { value = ..., unit = ..., basis = ..., source = ... }"
        )
    for key in entry:
        if key not in _ENTRY_KEYS:
            raise VehicleFileError(path, f"{dotted}.{key}", entry[key], f"unknown key; allowed: {sorted(_ENTRY_KEYS)}")
    for key in ("value", "basis", "source"):
        if key not in entry:
            raise VehicleFileError(path, f"{dotted}.{key}", None, "is required")
    source, basis = entry["source"], entry["basis"]
    if not isinstance(source, str) or not source.strip():
        raise VehicleFileError(
            path, f"{dotted}.source", source, "must be a non-empty string citing where the value comes from"
        )
    if basis not in BASES:
        raise VehicleFileError(path, f"{dotted}.basis", basis, f"must be one of {list(BASES)}")
    if spec.kind == "text":
        if "unit" in entry:
            raise VehicleFileError(path, f"{dotted}.unit", entry["unit"], "a text field takes no unit")
    else:
        unit = entry.get("unit")
        if unit != spec.unit:
            raise VehicleFileError(path, f"{dotted}.unit", unit, f"must be '{spec.unit}'")
    value = entry["value"]
    if spec.kind == "text":
        if value not in spec.choices:
            raise VehicleFileError(path, dotted, value, f"must be one of {list(spec.choices)}")
        converted = value
    elif spec.kind == "integer":
        if not is_integer(value):
            raise VehicleFileError(path, dotted, value, "must be an integer")
        converted = value
    elif spec.kind == "number" or (spec.kind == "number_or_numbers" and not isinstance(value, list)):
        if not _number(value):
            what = "a finite number" if spec.kind == "number" else "a finite number or a list of finite numbers"
            raise VehicleFileError(path, dotted, value, f"must be {what} (in {spec.unit})")
        converted = float(value)
    elif spec.kind == "rows":
        rows_ok = isinstance(value, list) and bool(value)
        rows_ok = rows_ok and all(isinstance(row, list) and row and all(_number(x) for x in row) for row in value)
        if not rows_ok:
            raise VehicleFileError(
                path, dotted, value, f"must be a list of rows, each a non-empty list of finite numbers (in {spec.unit})"
            )
        converted = tuple(tuple(float(x) for x in row) for row in value)
    else:
        if not isinstance(value, list) or not all(_number(x) for x in value):
            raise VehicleFileError(path, dotted, value, f"must be a list of finite numbers (in {spec.unit})")
        converted = tuple(float(x) for x in value)
    if spec.check is not None:
        problem = spec.check(converted)
        if problem:
            raise VehicleFileError(
                path, dotted, value, f"{problem}" + (f" (in {spec.unit})" if spec.unit != "-" else "")
            )
    allowed_range = entry.get("range")
    if allowed_range is not None:
        if not (
            isinstance(allowed_range, list)
            and len(allowed_range) == 2
            and all(_number(x) for x in allowed_range)
            and allowed_range[0] <= allowed_range[1]
        ):
            raise VehicleFileError(path, f"{dotted}.range", allowed_range, "must be [low, high] with low <= high")
        if spec.kind not in ("number", "integer") and not isinstance(converted, float):
            raise VehicleFileError(path, f"{dotted}.range", allowed_range, "a range is only allowed on a single number")
        if not allowed_range[0] <= value <= allowed_range[1]:
            raise VehicleFileError(path, dotted, value, f"must lie inside its documented range {allowed_range}")
        allowed_range = tuple(float(x) for x in allowed_range)
    if basis == "calibrated" and allowed_range is None:
        raise VehicleFileError(path, f"{dotted}.range", None, "a calibrated value needs its documented physical range")
    if "thesis_value" in entry:
        _check_thesis_value(entry["thesis_value"], basis, spec, f"{dotted}.thesis_value", path)
    if isinstance(converted, float):
        converted *= spec.scale
    elif spec.kind == "rows":
        converted = tuple(tuple(x * spec.scale for x in row) for row in converted)
    elif isinstance(converted, tuple):
        converted = tuple(x * spec.scale for x in converted)
    return converted, Provenance(source, basis, entry.get("thesis_value"), allowed_range)


def _check_thesis_value(thesis_value, basis: str, spec: _Field, dotted: str, path) -> None:
    """``thesis_value``: of the field's kind, and not on a value that is the thesis's own."""
    if basis == "thesis":
        raise VehicleFileError(
            path, dotted, thesis_value, "not allowed with basis = 'thesis': the value is the thesis's own"
        )
    if spec.kind == "text":
        ok = isinstance(thesis_value, str) and bool(thesis_value.strip())
    elif spec.kind in ("number", "integer"):
        ok = _number(thesis_value)
    else:
        is_list = isinstance(thesis_value, list) and all(_number(x) for x in thesis_value)
        ok = is_list or (spec.kind == "number_or_numbers" and _number(thesis_value))
    if not ok:
        kind = {"text": "a text", "number": "a finite number", "integer": "a finite number"}.get(
            spec.kind, "a list of finite numbers"
        )
        raise VehicleFileError(path, dotted, thesis_value, f"must be {kind} like the field's value")
