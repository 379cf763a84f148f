"""Scenario files (TOML): what a study drives through, validated on load.

A scenario names a vehicle (bundled name, or a path relative to the scenario file), the
initial speed, the duration, the controller sample time, the reference speed (constant,
steps, ramps, speed-limit zones by position, or a drive cycle), the road grade over
distance, the headwind over time, the comfort limits and the controllers to run with their
settings. Speeds are km/h and grades percent in the file; everything is SI after loading.

Example::

    description = "Car: speed steps 80 -> 100 -> 70 km/h on a flat road"
    vehicle = "car"
    duration = 90.0            # s
    sample_time = 0.2          # s
    initial_speed_kmh = 80.0
    initial_position_m = 0.0   # along the road: grade, zones and limits are by position

    [reference]
    steps = [[0, 80], [10, 100], [50, 70]]      # [time s, speed km/h]

    [road]
    grade = [[0, 0], [500, 0], [520, 5]]        # [distance m, grade %], linear in between

    [controllers.mpc]
    solver = "sqp"
    [controllers.pi]
    [controllers.lpf]

Controller tables are passed to the controllers, which check their own keys (this package
knows the vehicle, not the controllers). Every problem raises
:class:`speedmpc.scenarios.errors.ScenarioFileError` naming the file, the field, the value and what
is allowed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from speedmpc.models.constants import KMH
from speedmpc.models.errors import VehicleFileError
from speedmpc.models.params import VehicleParams
from speedmpc.models.simulate import Profile
from speedmpc.models.vehicle_file import bundled_vehicle_names, load_vehicle, read_toml
from speedmpc.scenarios.case import ComfortLimits, DrivingCase
from speedmpc.scenarios.cycles import WLTC_CLASSES, Cycle, load_cycle_csv, nedc, wltc
from speedmpc.scenarios.errors import ScenarioFileError

KINDS = ("closed_loop", "open_loop")
CONTROLLERS = ("mpc", "pi", "lpf")
REFERENCE_TYPES = ("speed_kmh", "steps", "ramps", "zones", "cycle")
HEAVY_VEHICLE_MASS = 3500.0
"""Vehicles heavier than this [kg] get SUMO's truck comfort limits by default."""
MAX_DURATION = 7 * 86400.0
_TOP = {
    "description",
    "vehicle",
    "kind",
    "duration",
    "sample_time",
    "initial_speed_kmh",
    "initial_position_m",
    "payload_kg",
    "reference",
    "road",
    "wind",
    "speed_limit",
    "comfort",
    "controllers",
    "open_loop",
}


@dataclass(frozen=True)
class OpenLoopRuns:
    """The thesis-style open-loop experiments of an ``open_loop`` scenario."""

    throttle: float
    """Throttle of every run [-]."""
    ranges: tuple[tuple[float, float], ...]
    """``(from, to)`` speeds [m/s] of ranged runs; empty: one run from standstill."""
    lpf_desired_speed: float
    """Desired speed [m/s] of the LPF run beside a run from standstill (the thesis's target);
    ranged runs use each range's end speed (``nan`` here)."""


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (SI units). ``raw`` is the file's content, for round trips."""

    name: str
    description: str
    path: str
    vehicle: VehicleParams
    kind: str
    duration: float
    sample_time: float
    speed0: float
    position0: float
    payload: float
    speed_ref: Profile | None
    ref_by_position: bool
    grade: Profile
    wind: Profile
    speed_limit: Profile | None
    comfort: ComfortLimits
    controllers: dict[str, dict]
    open_loop: OpenLoopRuns | None
    raw: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def heavy(self) -> bool:
        """Whether the vehicle counts as a truck (for default comfort limits)."""
        return self.vehicle.body.mass > HEAVY_VEHICLE_MASS

    def driving_case(self) -> DrivingCase:
        """The closed-loop case of this scenario (what every controller drives through)."""
        return DrivingCase(
            duration=self.duration,
            speed_ref=self.speed_ref,
            grade=self.grade,
            wind=self.wind,
            payload=self.payload,
            speed0=self.speed0,
            position0=self.position0,
            comfort=self.comfort,
            speed_limit=self.speed_limit,
            ref_by_position=self.ref_by_position,
        )


def bundled_scenario_names() -> list[str]:
    """Names of the scenario files shipped with speedmpc."""
    folder = resources.files("speedmpc.scenarios") / "files"
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def scenario_path(name_or_path: str | Path) -> Path:
    """Path of a bundled scenario name, or the given path.

    Raises
    ------
    ScenarioFileError
        If it is neither an existing file nor a bundled name.
    """
    return bundled_or_given_path(name_or_path, "files", ScenarioFileError, "scenario")


def bundled_or_given_path(name_or_path: str | Path, folder: str, error_cls, kind: str) -> Path:
    """A path as given (a ``.toml`` name, a path or an existing file), or the bundled file of a name.

    Parameters
    ----------
    name_or_path : str or Path
    folder : str
        Folder of the bundled files inside the ``scenarios`` package.
    error_cls : type
        :class:`speedmpc.models.errors.InputFileError` subclass raised for an unknown name.
    kind : str
        What the files are, for the error message.
    """
    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text or Path(text).exists():
        return Path(text)
    bundled = resources.files("speedmpc.scenarios") / folder
    names = sorted(p.name[: -len(".toml")] for p in bundled.iterdir() if p.name.endswith(".toml"))
    if text not in names:
        raise error_cls(text, "", text, f"no bundled {kind} of that name; choose one of {names}")
    return Path(str(bundled / f"{text}.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario by bundled name or path."""
    path = scenario_path(name_or_path)
    return parse_scenario(read_toml(path, ScenarioFileError), path)


class _Reader:
    """Typed access to a parsed TOML table with errors that name file and field."""

    def __init__(self, path):
        self.path = path

    def fail(self, dotted, value, allowed):
        raise ScenarioFileError(self.path, dotted, value, allowed)

    def table(self, raw, dotted, keys, required=False):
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
        key = dotted.split(".")[-1]
        if key not in table:
            if default is None:
                self.fail(dotted, None, "is required")
            return float(default)
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            self.fail(dotted, value, "must be a finite number")
        if (value <= low if low_open else value < low) or value > high:
            bracket = "(" if low_open else "["
            self.fail(dotted, value, f"must lie in {bracket}{low:g}, {high:g}]")
        return float(value)

    def text(self, table, dotted, default=None, choices=None):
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

    def pairs(self, table, dotted, x_name, y_name, x_low=-math.inf, y_low=-math.inf, y_high=math.inf, increasing=True):
        key = dotted.split(".")[-1]
        value = table.get(key)
        if not isinstance(value, list) or not value:
            self.fail(dotted, value, f"must be a non-empty list of [{x_name}, {y_name}] pairs")
        out = []
        for i, pair in enumerate(value):
            if (
                not isinstance(pair, list)
                or len(pair) != 2
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in pair)
            ):
                self.fail(f"{dotted}[{i}]", pair, f"must be a pair of finite numbers [{x_name}, {y_name}]")
            if pair[0] < x_low:
                self.fail(f"{dotted}[{i}]", pair, f"{x_name} must be >= {x_low:g}")
            if not y_low <= pair[1] <= y_high:
                self.fail(f"{dotted}[{i}]", pair, f"{y_name} must lie in [{y_low:g}, {y_high:g}]")
            out.append((float(pair[0]), float(pair[1])))
        if increasing:
            for i in range(1, len(out)):
                if out[i][0] <= out[i - 1][0]:
                    self.fail(f"{dotted}[{i}]", list(out[i]), f"{x_name} must be strictly increasing")
        return out


def _steps_profile(points, eps=0.01):
    """Piecewise-constant reference from ``(time, speed)`` steps (a short ramp per step)."""
    xs, ys = [points[0][0]], [points[0][1]]
    for t, v in points[1:]:
        xs += [t, t + eps]
        ys += [ys[-1], v]
    return Profile(tuple(xs), tuple(ys))


def _cycle(reader, ref, base: Path) -> Cycle:
    name = reader.text(ref, "reference.cycle")
    if name == "NEDC":
        return nedc()
    if name.startswith("WLTC"):
        wltc_class = name.split(" ", 1)[1] if " " in name else ""
        if wltc_class not in WLTC_CLASSES:
            reader.fail("reference.cycle", name, f"a WLTC cycle is 'WLTC <class>' with class in {list(WLTC_CLASSES)}")
        try:
            return wltc(wltc_class)
        except ImportError as exc:
            reader.fail("reference.cycle", name, str(exc))
    if name.endswith(".csv"):
        csv_path = Path(name) if Path(name).is_absolute() else base / name
        return load_cycle_csv(csv_path)
    reader.fail("reference.cycle", name, "must be 'NEDC', 'WLTC <class>' or the path of a CSV file")


def parse_scenario(raw: dict, path: str | Path = "<memory>") -> Scenario:
    """Validate a parsed scenario and build :class:`Scenario`."""
    r = _Reader(path)
    for key in raw:
        if key not in _TOP:
            r.fail(key, raw[key], f"unknown key; allowed top-level keys: {sorted(_TOP)}")
    description = r.text(raw, "description")
    vehicle_name = r.text(raw, "vehicle")
    base = Path(path).parent if str(path) != "<memory>" else Path.cwd()
    is_path = vehicle_name.endswith(".toml") or "/" in vehicle_name
    if not is_path and vehicle_name not in bundled_vehicle_names():
        r.fail("vehicle", vehicle_name, f"must be a bundled vehicle {bundled_vehicle_names()} or a .toml path")
    try:
        relative = is_path and not Path(vehicle_name).is_absolute()
        vehicle = load_vehicle(base / vehicle_name if relative else vehicle_name)
    except VehicleFileError as exc:
        r.fail("vehicle", vehicle_name, f"its vehicle file is invalid: {exc}")
    kind = r.text(raw, "kind", "closed_loop", KINDS)
    duration = r.number(raw, "duration", low=0.0, high=MAX_DURATION, low_open=True)
    sample_time = r.number(raw, "sample_time", 0.2, low=0.01, high=5.0)
    if abs(round(sample_time / 0.01) * 0.01 - sample_time) > 1e-9:
        r.fail("sample_time", sample_time, "must be a multiple of the plant step 0.01 s")
    speed0 = r.number(raw, "initial_speed_kmh", 0.0, low=0.0, high=300.0) * KMH
    position0 = r.number(raw, "initial_position_m", 0.0, low=0.0, high=1e7)
    payload = r.number(raw, "payload_kg", 0.0, low=0.0, high=100000.0)

    road = r.table(raw, "road", {"grade", "pieces"})
    if "grade" in road and "pieces" in road:
        r.fail("road", sorted(road), "give either 'grade' (by distance) or 'pieces' (lengths), not both")
    cycle = None
    if "grade" in road:
        points = r.pairs(road, "road.grade", "distance m", "grade %", x_low=0.0, y_low=-30.0, y_high=30.0)
        grade = Profile(tuple(p[0] for p in points), tuple(math.atan(p[1] / 100) for p in points))
    elif "pieces" in road:
        pieces = r.pairs(
            road, "road.pieces", "length m", "grade %", x_low=0.0, y_low=-30.0, y_high=30.0, increasing=False
        )
        if any(length <= 0 for length, _ in pieces):
            r.fail("road.pieces", [list(p) for p in pieces], "every length must be > 0 m")
        xs, ys, s = [], [], 0.0
        for length, pct in pieces:  # constant grade per piece, 5 m transitions
            xs += [s, s + length - 5.0 if length > 10 else s + 0.5 * length]
            ys += [math.atan(pct / 100)] * 2
            s += length
        grade = Profile(tuple(xs), tuple(ys))
    else:
        grade = Profile.constant(0.0)

    wind_table = r.table(raw, "wind", {"headwind", "headwind_mps"})
    if "headwind" in wind_table:
        points = r.pairs(wind_table, "wind.headwind", "time s", "headwind m/s", x_low=0.0, y_low=-60.0, y_high=60.0)
        wind = Profile(tuple(p[0] for p in points), tuple(p[1] for p in points))
    else:
        wind = Profile.constant(r.number(wind_table, "wind.headwind_mps", 0.0, low=-60.0, high=60.0))

    limit_table = r.table(raw, "speed_limit", {"zones"})
    speed_limit = None
    if limit_table:
        zones = r.pairs(
            limit_table, "speed_limit.zones", "distance m", "limit km/h", x_low=0.0, y_low=1.0, y_high=300.0
        )
        speed_limit = _steps_profile([(s, v * KMH) for s, v in zones], eps=1.0)

    speed_ref, by_position, open_loop = None, False, None
    if kind == "closed_loop":
        if "open_loop" in raw:
            r.fail("open_loop", raw["open_loop"], "only allowed with kind = 'open_loop'")
        ref = r.table(raw, "reference", set(REFERENCE_TYPES) | {"repeat"}, required=True)
        given = [k for k in REFERENCE_TYPES if k in ref]
        if len(given) != 1:
            r.fail("reference", sorted(ref), f"must give exactly one of {list(REFERENCE_TYPES)}")
        kind_of_ref = given[0]
        if "repeat" in ref and kind_of_ref != "cycle":
            r.fail("reference.repeat", ref["repeat"], "only allowed with a cycle")
        if kind_of_ref == "speed_kmh":
            speed_ref = Profile.constant(r.number(ref, "reference.speed_kmh", low=0.0, high=300.0) * KMH)
        elif kind_of_ref in ("steps", "ramps"):
            points = r.pairs(
                ref, f"reference.{kind_of_ref}", "time s", "speed km/h", x_low=0.0, y_low=0.0, y_high=300.0
            )
            si = [(t, v * KMH) for t, v in points]
            speed_ref = (
                _steps_profile(si)
                if kind_of_ref == "steps"
                else Profile(tuple(p[0] for p in si), tuple(p[1] for p in si))
            )
        elif kind_of_ref == "zones":
            zones = r.pairs(ref, "reference.zones", "distance m", "speed km/h", x_low=0.0, y_low=1.0, y_high=300.0)
            speed_ref, by_position = _steps_profile([(s, v * KMH) for s, v in zones], eps=1.0), True
        else:
            cycle = _cycle(r, ref, base)
            repeat = ref.get("repeat", 1)
            if isinstance(repeat, bool) or not isinstance(repeat, int) or not 1 <= repeat <= 1000:
                r.fail("reference.repeat", repeat, "must be an integer in [1, 1000]")
            times = np.concatenate([cycle.time[(1 if i else 0) :] + i * cycle.duration for i in range(repeat)])
            speeds = np.concatenate([cycle.speed[(1 if i else 0) :] for i in range(repeat)])
            speed_ref = Profile(tuple(times), tuple(speeds))
            if cycle.grade is not None:
                if "grade" in road or "pieces" in road:
                    r.fail("road", sorted(road), "the cycle file brings its own grade_pct column; remove [road]")
                positions = cycle.positions()
                keep = np.concatenate([[True], np.diff(positions) > 1e-6])
                grade = Profile(tuple(positions[keep]), tuple(cycle.grade[keep]))
    else:
        if "reference" in raw:
            r.fail("reference", raw["reference"], "an open-loop scenario has no reference; use [open_loop]")
        runs = r.table(raw, "open_loop", {"throttle", "ranges_kmh", "lpf_desired_kmh"}, required=True)
        throttle = r.number(runs, "open_loop.throttle", low=0.0, high=1.0, low_open=True)
        ranges = ()
        if "ranges_kmh" in runs:
            pairs = r.pairs(
                runs,
                "open_loop.ranges_kmh",
                "from km/h",
                "to km/h",
                x_low=0.0,
                y_low=0.0,
                y_high=300.0,
                increasing=False,
            )
            for i, (low, high) in enumerate(pairs):
                if high <= low:
                    r.fail(f"open_loop.ranges_kmh[{i}]", [low, high], "'to' must exceed 'from'")
            ranges = tuple((low * KMH, high * KMH) for low, high in pairs)
        if ranges and "lpf_desired_kmh" in runs:
            r.fail("open_loop.lpf_desired_kmh", runs["lpf_desired_kmh"], "ranged runs use each range's end speed")
        desired = math.nan if ranges else r.number(runs, "open_loop.lpf_desired_kmh", low=1.0, high=300.0) * KMH
        open_loop = OpenLoopRuns(throttle, ranges, desired)

    heavy = vehicle.body.mass > HEAVY_VEHICLE_MASS
    comfort_table = r.table(raw, "comfort", {"accel", "decel", "jerk"})
    defaults = ComfortLimits.truck() if heavy else ComfortLimits.car()
    comfort = ComfortLimits(
        *(
            r.number(comfort_table, f"comfort.{k}", getattr(defaults, k), low=0.0, high=15.0, low_open=True)
            for k in ("accel", "decel", "jerk")
        )
    )

    controllers_table = r.table(raw, "controllers", set(CONTROLLERS), required=kind == "closed_loop")
    controllers = {}
    for name, settings in controllers_table.items():
        if not isinstance(settings, dict):
            r.fail(f"controllers.{name}", settings, "must be a table of settings (may be empty)")
        controllers[name] = dict(settings)
    if kind == "closed_loop" and not controllers:
        r.fail("controllers", {}, f"must name at least one of {list(CONTROLLERS)}")
    return Scenario(
        name=Path(str(path)).stem,
        description=description,
        path=str(path),
        vehicle=vehicle,
        kind=kind,
        duration=duration,
        sample_time=sample_time,
        speed0=speed0,
        position0=position0,
        payload=payload,
        speed_ref=speed_ref,
        ref_by_position=by_position,
        grade=grade,
        wind=wind,
        speed_limit=speed_limit,
        comfort=comfort,
        controllers=controllers,
        open_loop=open_loop,
        raw=raw,
    )


def dumps(raw: dict) -> str:
    """TOML text of a scenario's ``raw`` content (tables, numbers, strings, lists)."""
    lines: list[str] = []

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"dumps: cannot write {type(v).__name__} values")

    def table(prefix, content):
        scalars = {k: v for k, v in content.items() if not isinstance(v, dict)}
        if prefix and (scalars or not any(isinstance(v, dict) for v in content.values())):
            lines.append(f"\n[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {value(v)}")
        for k, v in content.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}" if prefix else k, v)

    table("", raw)
    return "\n".join(lines).lstrip("\n") + "\n"
