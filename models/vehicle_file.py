"""Load and validate vehicle files (TOML).

Every numeric parameter is written as an inline table that carries its source::

    mass = { value = 1645.0, unit = "kg", basis = "thesis", source = "thesis Table 1" }

``unit`` must be the one the field expects (rpm and km/h are accepted only where named
here and converted to SI on load); ``basis`` says whether the value is from the thesis,
a datasheet, a physical correction (then ``thesis_value`` records the thesis's value),
an assumption, a reconstruction or a calibration (then ``range`` gives the documented
physical range it was calibrated within). Text fields (``driven_axle``, ``device``)
carry ``value``, ``basis`` and ``source`` too.

All problems raise :class:`speedmpc.models.errors.VehicleFileError` naming the file, the field,
the value and what is allowed.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from speedmpc.models.constants import RPM
from speedmpc.models.errors import InputFileError, VehicleFileError
from speedmpc.models.params import (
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

BASES = ("thesis", "datasheet", "physical", "assumed", "reconstructed", "calibrated", "derived")
_ENTRY_KEYS = {"value", "unit", "basis", "source", "thesis_value", "range"}


@dataclass(frozen=True)
class _Field:
    """Schema of one file field: its type, unit, SI scale and value checks."""

    kind: str  # "number", "numbers", "text", "integer"
    unit: str = "-"
    scale: float = 1.0
    check: Callable[[object], str | None] | None = None
    choices: tuple[str, ...] = ()
    required: bool = True


def _positive(v):
    return None if v > 0 else "must be > 0"


def _non_negative(v):
    return None if v >= 0 else "must be >= 0"


def _unit_interval(v):
    return None if 0 < v <= 1 else "must be in (0, 1]"


def _closed_unit_interval(v):
    return None if 0 <= v <= 1 else "must be in [0, 1]"


def _pair_non_decreasing_positive(v):
    if len(v) != 2:
        return "must be a list of 2 numbers: [at 0 throttle, at full throttle]"
    if not (0 < v[0] <= v[1]):
        return "must be positive and not decreasing with throttle"
    return None


def _increasing(min_len):
    def check(v):
        if len(v) < min_len:
            return f"must hold at least {min_len} numbers"
        if any(b <= a for a, b in zip(v, v[1:])):
            return "must be strictly increasing"
        return None

    return check


def _ratios(v):
    if len(v) < 1:
        return "must hold at least 1 gear ratio"
    if any(x <= 0 for x in v):
        return "must all be > 0"
    if any(b >= a for a, b in zip(v, v[1:])):
        return "must be strictly decreasing (first gear first)"
    return None


def _torques(v):
    if len(v) < 4:
        return "must hold at least 4 torque points"
    if any(x < 0 for x in v):
        return "must all be >= 0 N m"
    return None


def _speed_ratio(v):
    if len(v) < 2:
        return "must hold at least 2 numbers"
    if any(x < 0 or x > 1 for x in v):
        return "must all lie in [0, 1]"
    return _increasing(2)(v)


def _positive_list(v):
    if len(v) < 2 or any(x <= 0 for x in v):
        return "must hold at least 2 numbers, all > 0"
    return None


SCHEMA: dict[str, dict[str, _Field]] = {
    "body": {
        "mass": _Field("number", "kg", check=_positive),
        "frontal_area": _Field("number", "m^2", check=_positive),
        "drag_coefficient": _Field("number", "-", check=_positive),
        "rolling_coefficient": _Field("number", "-", check=_non_negative),
        "wheelbase": _Field("number", "m", check=_positive),
        "cg_height": _Field("number", "m", check=_non_negative),
    },
    "tyres": {
        "radius": _Field("number", "m", check=_positive),
        "friction_coefficient": _Field("number", "-", check=_positive),
        "wheel_inertia": _Field("number", "kg m^2", check=_non_negative),
        "driven_axle": _Field("text", choices=("all", "rear", "front")),
        "driven_load_fraction": _Field("number", "-", check=_unit_interval),
    },
    "driveline": {
        "gear_ratios": _Field("numbers", "-", check=_ratios),
        "final_drive": _Field("number", "-", check=_positive),
        "efficiency": _Field("number", "-", check=_unit_interval),
        "engine_inertia": _Field("number", "kg m^2", check=_non_negative),
    },
    "engine": {
        "curve_speeds": _Field("numbers", "rpm", RPM, check=_increasing(4)),
        "curve_torques": _Field("numbers", "N m", check=_torques),
        "reconstructed_from_speed": _Field("number", "rpm", RPM, check=_non_negative),
        "max_fit_deviation": _Field("number", "N m", check=_positive),
        "idle_speed": _Field("number", "rpm", RPM, check=_positive),
        "cutoff_speed": _Field("number", "rpm", RPM, check=_positive),
        "friction_torque_idle": _Field("number", "N m", check=_non_negative),
        "friction_torque_cutoff": _Field("number", "N m", check=_non_negative),
        "torque_time_constant": _Field("number", "s", check=_positive),
    },
    "launch": {
        "device": _Field("text", choices=("torque_converter", "clutch")),
        "launch_speed": _Field("number", "rpm", RPM, check=_positive),
        "speed_ratio": _Field("numbers", "-", check=_speed_ratio, required=False),
        "torque_ratio": _Field("numbers", "-", check=_positive_list, required=False),
        "start_gear": _Field("integer", "-", check=lambda v: None if v >= 1 else "must be >= 1"),
    },
    "shifting": {
        "upshift_speed": _Field("numbers", "rpm", RPM, check=_pair_non_decreasing_positive),
        "downshift_speed": _Field("numbers", "rpm", RPM, check=_pair_non_decreasing_positive),
        "shift_duration": _Field("number", "s", check=_non_negative),
        "shift_torque_factor": _Field("number", "-", check=_closed_unit_interval),
        "min_time_in_gear": _Field("number", "s", check=_non_negative),
    },
    "brakes": {
        "max_force": _Field("number", "N", check=_positive),
    },
    "fuel": {
        "lower_heating_value": _Field("number", "J/kg", check=_positive),
        "density": _Field("number", "kg/m^3", check=_positive),
        "indicated_efficiency": _Field("number", "-", check=_unit_interval),
        "idle_fuel_rate": _Field("number", "kg/s", check=_non_negative),
    },
}
_TOP_LEVEL = {"name", "description", "calibration"} | set(SCHEMA)
_CALIBRATION_KEYS = {"fitted_figures", "command"}


def bundled_vehicle_names() -> list[str]:
    """Names of the vehicle files shipped with speedmpc (file stem without ``.toml``)."""
    folder = resources.files("speedmpc.models") / "vehicles"
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def bundled_vehicle_path(name: str) -> Path:
    """Path of a bundled vehicle file.

    Raises
    ------
    VehicleFileError
        If no bundled vehicle has that name.
    """
    names = bundled_vehicle_names()
    if name not in names:
        raise VehicleFileError(name, "", name, f"no bundled vehicle of that name; choose one of {names}")
    return Path(str(resources.files("speedmpc.models") / "vehicles" / f"{name}.toml"))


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
    text_path = str(name_or_path)
    is_path = text_path.endswith(".toml") or "/" in text_path or Path(text_path).exists()
    path = Path(text_path) if is_path else bundled_vehicle_path(text_path)
    return parse_vehicle(read_toml(path, VehicleFileError), path)


def read_toml(path: Path, error: type[InputFileError]) -> dict:
    """Parse a TOML file; a missing, unreadable or malformed file raises ``error`` naming it."""
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(path, "", None, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(path, "", None, f"cannot be read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(path, "", None, f"is not valid TOML ({exc})") from None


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
    ratios = p.driveline.gear_ratios
    if len(ratios) > 1:
        step = min(b / a for a, b in zip(ratios, ratios[1:]))
        for i, label in enumerate(("0", "full")):
            if down[i] >= up[i] * step:
                return (
                    "shifting.downshift_speed",
                    [rpm(x) for x in down],
                    f"at {label} throttle must stay below upshift speed x largest ratio step "
                    f"({rpm(up[i] * step)} rpm) so that shifts cannot chatter",
                )
    if p.tyres.driven_axle == "all" and p.tyres.driven_load_fraction != 1.0:
        return "tyres.driven_load_fraction", p.tyres.driven_load_fraction, "must be 1 when driven_axle = 'all'"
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
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    return abs(x) < 1e300 if isinstance(x, int) else math.isfinite(x)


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
        if not isinstance(value, int) or isinstance(value, bool):
            raise VehicleFileError(path, dotted, value, "must be an integer")
        converted = value
    elif spec.kind == "number":
        if not _number(value):
            raise VehicleFileError(path, dotted, value, f"must be a finite number (in {spec.unit})")
        converted = float(value)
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
        if spec.kind not in ("number", "integer"):
            raise VehicleFileError(path, f"{dotted}.range", allowed_range, "a range is only allowed on a single number")
        if not allowed_range[0] <= value <= allowed_range[1]:
            raise VehicleFileError(path, dotted, value, f"must lie inside its documented range {allowed_range}")
        allowed_range = tuple(float(x) for x in allowed_range)
    if basis == "calibrated" and allowed_range is None:
        raise VehicleFileError(path, f"{dotted}.range", None, "a calibrated value needs its documented physical range")
    if basis == "physical" and "thesis_value" not in entry:
        raise VehicleFileError(
            path, f"{dotted}.thesis_value", None, "a physical correction must record the thesis value"
        )
    if isinstance(converted, float):
        converted *= spec.scale
    elif isinstance(converted, tuple):
        converted = tuple(x * spec.scale for x in converted)
    return converted, Provenance(source, basis, entry.get("thesis_value"), allowed_range)
