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

Every key is defined once, in :data:`FIELDS` (meaning, unit, allowed values, default), which
the loader takes its accepted keys and number bounds from and the scenario-file reference is
generated from. Controller tables are passed to the controllers, which check their own keys
(this package knows the vehicle, not the controllers). Every problem raises
:class:`speedmpc.scenarios.errors.ScenarioFileError` naming the file, the field, the value and what
is allowed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from speedmpc.models.checks import is_finite_real
from speedmpc.models.constants import KMH
from speedmpc.models.errors import VehicleFileError
from speedmpc.models.files import bundled_names, bundled_or_given_path, looks_like_path, read_toml, resolve_reference
from speedmpc.models.params import VehicleParams
from speedmpc.models.simulate import Profile
from speedmpc.models.vehicle_file import FieldDoc, bundled_vehicle_names, load_vehicle, table_keys
from speedmpc.scenarios.case import MAX_SAMPLES, ComfortLimits, DrivingCase
from speedmpc.scenarios.cycles import WLTC_CLASSES, Cycle, load_cycle_csv, nedc, wltc
from speedmpc.scenarios.errors import RouteFileError, ScenarioFileError
from speedmpc.scenarios.lead import MAX_LEAD_DURATION, LeadTraffic, LeadVehicle, Radar
from speedmpc.scenarios.reader import FileReader
from speedmpc.scenarios.routes import load_route

KINDS = ("closed_loop", "open_loop")
REFERENCE_TYPES = ("speed_kmh", "steps", "ramps", "zones", "cycle")
HEAVY_VEHICLE_MASS = 3500.0
"""Vehicles heavier than this [kg] get SUMO's truck comfort limits by default."""


def is_heavy(vehicle: VehicleParams) -> bool:
    """Whether a vehicle counts as a truck (default comfort limits, LPF and SUMO vType defaults)."""
    return vehicle.body.mass > HEAVY_VEHICLE_MASS
MAX_DURATION = 7 * 86400.0
"""Longest simulated time [s] (a week); times in a file (steps, ramps, wind) are at most this too."""
MAX_POSITION = 1e7
"""Largest position or road length [m] in a file (10 000 km)."""
_ONE_REFERENCE = "one of the reference types"
_SPEED_PAIRS = f"time in [0, {MAX_DURATION:g}] s, strictly increasing; speed in [0, 300] km/h"
_ZONE_PAIRS = f"distance in [0, {MAX_POSITION:g}] m, strictly increasing; speed in [1, 300] km/h"


def _comfort_default(name: str) -> str:
    car, truck = ComfortLimits.car(), ComfortLimits.truck()
    return f"{getattr(car, name):g} for a car, {getattr(truck, name):g} for a truck (mass > {HEAVY_VEHICLE_MASS:g} kg)"


FIELDS = (
    FieldDoc("description", "One line on what the scenario is.", kind="text", allowed="non-empty string"),
    FieldDoc(
        "vehicle",
        "The vehicle: a bundled vehicle name or the path of a vehicle file (relative to the scenario file).",
        kind="text",
        allowed="a bundled vehicle name or a `.toml` path",
    ),
    FieldDoc(
        "kind",
        "`closed_loop`: controllers follow a reference; `open_loop`: thesis-style constant-throttle runs.",
        kind="text",
        allowed="one of " + ", ".join(f"`{k}`" for k in KINDS),
        required=False,
        default="closed_loop",
    ),
    FieldDoc(
        "duration",
        "Simulated time.",
        unit="s",
        allowed=f"at least one `sample_time` (closed loop) or one plant step 0.01 s (open loop); at most "
        f"{MAX_DURATION:g} s (a week); an open-loop run, held in memory, at most {MAX_SAMPLES:,} samples of "
        "`sample_time` (a long closed loop is streamed to its files)",
        low=0.0,
        high=MAX_DURATION,
        low_open=True,
    ),
    FieldDoc(
        "sample_time",
        "Controller sample time.",
        unit="s",
        allowed="a multiple of the plant step 0.01 s",
        required=False,
        default=0.2,
        low=0.01,
        high=5.0,
    ),
    FieldDoc(
        "initial_speed_kmh", "Vehicle speed at t = 0.", unit="km/h", required=False, default=0.0, low=0.0, high=300.0
    ),
    FieldDoc(
        "initial_position_m",
        "Position along the road at t = 0 (grade, zones and speed limits are by position).",
        unit="m",
        required=False,
        default=0.0,
        low=0.0,
        high=MAX_POSITION,
    ),
    FieldDoc(
        "payload_kg", "Payload added to the vehicle mass.", unit="kg", required=False, default=0.0, low=0.0, high=1e5
    ),
    FieldDoc(
        "reference",
        "The reference speed the controllers follow.",
        kind="table",
        allowed="exactly one of " + ", ".join(f"`{k}`" for k in REFERENCE_TYPES),
        required=False,
        default_note='required with `kind = "closed_loop"`; not allowed with `"open_loop"`',
    ),
    FieldDoc(
        "reference.speed_kmh",
        "A constant reference speed.",
        unit="km/h",
        required=False,
        default_note=_ONE_REFERENCE,
        low=0.0,
        high=300.0,
    ),
    FieldDoc(
        "reference.steps",
        "Reference steps `[[time, speed], ...]`: each speed holds from its time on.",
        kind="pairs",
        unit="s, km/h",
        allowed=_SPEED_PAIRS,
        required=False,
        default_note=_ONE_REFERENCE,
    ),
    FieldDoc(
        "reference.ramps",
        "Reference breakpoints `[[time, speed], ...]`, linear in between.",
        kind="pairs",
        unit="s, km/h",
        allowed=_SPEED_PAIRS,
        required=False,
        default_note=_ONE_REFERENCE,
    ),
    FieldDoc(
        "reference.zones",
        "Reference speed by position `[[distance, speed], ...]`: each speed holds from its distance on.",
        kind="pairs",
        unit="m, km/h",
        allowed=_ZONE_PAIRS,
        required=False,
        default_note=_ONE_REFERENCE,
    ),
    FieldDoc(
        "reference.cycle",
        "A drive cycle as the reference; a CSV file may bring its own grade (then no `[road]`).",
        kind="text",
        allowed="`NEDC`, `WLTC <class>` with class in "
        + ", ".join(f"`{c}`" for c in WLTC_CLASSES)
        + ", or the path of a CSV file with columns `time_s,speed_kmh` and optionally `grade_pct` "
        "(relative to the scenario file)",
        required=False,
        default_note=_ONE_REFERENCE,
    ),
    FieldDoc(
        "reference.repeat",
        "How many times the cycle is driven back to back.",
        kind="integer",
        allowed=f"only with `cycle`; the repeated cycle at most {MAX_SAMPLES:,} points",
        required=False,
        default=1,
        low=1,
        high=1000,
    ),
    FieldDoc(
        "road",
        "The road grade over distance.",
        kind="table",
        allowed="one of `grade`, `pieces` and `route`",
        required=False,
        default_note="none: a flat road",
    ),
    FieldDoc(
        "road.grade",
        "Grade breakpoints `[[distance, grade], ...]`, linear in between.",
        kind="pairs",
        unit="m, %",
        allowed=f"distance in [0, {MAX_POSITION:g}] m, strictly increasing; grade in [-30, 30] %",
        required=False,
        default_note="0 % everywhere",
    ),
    FieldDoc(
        "road.pieces",
        "Road pieces `[[length, grade], ...]` one after the other, each of constant grade (5 m transitions).",
        kind="pairs",
        unit="m, %",
        allowed=f"length > 0 m, all lengths together at most {MAX_POSITION:g} m; grade in [-30, 30] %",
        required=False,
        default_note="0 % everywhere",
    ),
    FieldDoc(
        "road.route",
        "A route file: its grade over distance, and its speed limits unless the scenario has `[speed_limit]` "
        "(`speedmpc list` shows the bundled routes).",
        kind="text",
        allowed="a bundled route name or a `.toml` path (relative to the scenario file)",
        required=False,
        default_note="none",
    ),
    FieldDoc(
        "wind",
        "The headwind over time.",
        kind="table",
        required=False,
        default_note="none: still air",
    ),
    FieldDoc(
        "wind.headwind",
        "Headwind breakpoints `[[time, headwind], ...]`, linear in between (negative: tailwind); "
        "`headwind_mps` is then ignored.",
        kind="pairs",
        unit="s, m/s",
        allowed=f"time in [0, {MAX_DURATION:g}] s, strictly increasing; headwind in [-60, 60] m/s",
        required=False,
        default_note="`headwind_mps`",
    ),
    FieldDoc(
        "wind.headwind_mps",
        "A constant headwind (negative: tailwind).",
        unit="m/s",
        required=False,
        default=0.0,
        low=-60.0,
        high=60.0,
    ),
    FieldDoc(
        "speed_limit",
        "A speed limit by position, previewed by the MPC (enforced with `[controllers.mpc] speed_limit = true`).",
        kind="table",
        required=False,
        default_note="none: no limit",
    ),
    FieldDoc(
        "speed_limit.zones",
        "Limit zones `[[distance, limit], ...]`: each limit holds from its distance on.",
        kind="pairs",
        unit="m, km/h",
        allowed=f"distance in [0, {MAX_POSITION:g}] m, strictly increasing; limit in [1, 300] km/h",
    ),
    FieldDoc(
        "lead",
        "Vehicles ahead in the ego's lane (adaptive cruise control): the lead at t = 0, its speed over time, "
        "cut-ins and a cut-out; the reference is then the ego's set speed.",
        kind="table",
        allowed=f"a run with a lead lasts at most {MAX_LEAD_DURATION:g} s",
        required=False,
        default_note="none: a free road",
    ),
    FieldDoc(
        "lead.initial_gap_m",
        "Bumper-to-bumper gap from the ego to the lead at t = 0.",
        unit="m",
        low=0.0,
        high=1000.0,
        low_open=True,
    ),
    FieldDoc(
        "lead.initial_speed_kmh",
        "The lead's speed at t = 0.",
        unit="km/h",
        required=False,
        default_note="the ego's `initial_speed_kmh`",
        low=0.0,
        high=300.0,
    ),
    FieldDoc(
        "lead.accel",
        "The lead's acceleration `[[time, accel], ...]`: each holds from its time on (0 before the first); its "
        "speed stays within [0, `max_speed_kmh`] (braking to a stop holds it at rest).",
        kind="pairs",
        unit="s, m/s^2",
        allowed=f"time in [0, {MAX_LEAD_DURATION:g}] s, strictly increasing; accel in [-10, 10] m/s^2",
        required=False,
        default_note="none: constant speed",
    ),
    FieldDoc(
        "lead.oscillation",
        "A sinusoidal acceleration `[amplitude, period, start]` added to `accel` from `start` on.",
        kind="list",
        unit="m/s^2, s, s",
        allowed="amplitude in (0, 10], period in [0.5, 1000], start in [0, duration]",
        required=False,
        default_note="none",
    ),
    FieldDoc(
        "lead.max_speed_kmh",
        "Highest speed the lead reaches.",
        unit="km/h",
        required=False,
        default=300.0,
        low=0.0,
        high=300.0,
        low_open=True,
    ),
    FieldDoc(
        "lead.cut_out_s",
        "Time the lead leaves the lane (the next vehicle ahead, if any, is then the lead).",
        unit="s",
        required=False,
        default_note="never",
        low=0.0,
        high=MAX_LEAD_DURATION,
        low_open=True,
    ),
    FieldDoc(
        "lead.cut_ins",
        "Vehicles cutting in `[[time, gap, speed], ...]`: each enters the lane at its time, at that gap ahead of "
        "the ego, and holds its speed.",
        kind="list",
        unit="s, m, km/h",
        allowed=f"time in (0, {MAX_LEAD_DURATION:g}] s, strictly increasing; gap in (0, 1000] m; "
        "speed in [0, 300] km/h",
        required=False,
        default_note="none",
    ),
    FieldDoc(
        "lead.radar",
        "The ego's radar: range, delay and noise of its reports of the lead.",
        kind="table",
        required=False,
        default_note="a 200 m range without delay or noise",
    ),
    FieldDoc("lead.radar.range_m", "Largest gap reported.", unit="m", required=False, default=Radar.range,
             low=1.0, high=1000.0),
    FieldDoc("lead.radar.delay_s", "Age of a report, rounded to whole samples.", unit="s", required=False,
             default=Radar.delay, low=0.0, high=5.0),
    FieldDoc("lead.radar.gap_noise_m", "Standard deviation of the gap's Gaussian noise.", unit="m", required=False,
             default=Radar.gap_noise, low=0.0, high=10.0),
    FieldDoc("lead.radar.speed_noise_mps", "Standard deviation of the lead speed's Gaussian noise.", unit="m/s",
             required=False, default=Radar.speed_noise, low=0.0, high=5.0),
    FieldDoc("lead.radar.seed", "Seed of the noise.", kind="integer", required=False, default=Radar.seed, low=0,
             high=2**31 - 1),
    FieldDoc(
        "comfort",
        "Comfort limits of every controller.",
        kind="table",
        required=False,
        default_note="SUMO's defaults of the vehicle class",
    ),
    FieldDoc(
        "comfort.accel",
        "Comfort acceleration limit.",
        unit="m/s^2",
        required=False,
        default_note=_comfort_default("accel"),
        low=0.0,
        high=15.0,
        low_open=True,
    ),
    FieldDoc(
        "comfort.decel",
        "Comfort deceleration limit (a positive number).",
        unit="m/s^2",
        required=False,
        default_note=_comfort_default("decel"),
        low=0.0,
        high=15.0,
        low_open=True,
    ),
    FieldDoc(
        "comfort.jerk",
        "Comfort jerk limit.",
        unit="m/s^3",
        required=False,
        default_note=_comfort_default("jerk"),
        low=0.0,
        high=15.0,
        low_open=True,
    ),
    FieldDoc(
        "controllers",
        "The controllers to run, each a table of its settings (an empty table: the defaults).",
        kind="table",
        required=False,
        default_note='required with `kind = "closed_loop"`, naming at least one controller',
    ),
    FieldDoc(
        "controllers.mpc",
        "Run the MPC with these settings.",
        kind="table",
        allowed="settings listed below",
        required=False,
        default_note="not run",
    ),
    FieldDoc(
        "controllers.pi",
        "Run the PI controller with this tuning (the MPC's fallback PI is tuned the same way).",
        kind="table",
        allowed="settings listed below",
        required=False,
        default_note="not run",
    ),
    FieldDoc(
        "controllers.lpf",
        "Run the LPF (low-pass filter) driver model with these settings.",
        kind="table",
        allowed="settings listed below",
        required=False,
        default_note="not run",
    ),
    FieldDoc(
        "controllers.eco",
        "Run the eco MPC (a fuel-optimal plan over the road ahead, tracked by the MPC) with these settings.",
        kind="table",
        allowed="settings listed below",
        required=False,
        default_note="not run",
    ),
    FieldDoc(
        "controllers.acc",
        "Run the constant-time-gap ACC (needs a `[lead]`) with these settings.",
        kind="table",
        allowed="settings listed below",
        required=False,
        default_note="not run",
    ),
    FieldDoc(
        "controllers.sumo_acc",
        "Run SUMO's ACC (its CC model with the ACC active; needs a `[lead]`), costed on the vehicle, with these "
        "settings.",
        kind="table",
        allowed="settings listed below",
        required=False,
        default_note="not run",
    ),
    FieldDoc(
        "open_loop",
        "The open-loop runs: one from standstill, or one per speed range.",
        kind="table",
        required=False,
        default_note='required with `kind = "open_loop"`; not allowed with `"closed_loop"`',
    ),
    FieldDoc(
        "open_loop.throttle",
        "Throttle of every run.",
        low=0.0,
        high=1.0,
        low_open=True,
    ),
    FieldDoc(
        "open_loop.ranges_kmh",
        "Ranged runs `[[from, to], ...]`: from a cruise at `from` at the throttle until `to`.",
        kind="pairs",
        unit="km/h, km/h",
        allowed="from >= 0; to in [0, 300] and above from",
        required=False,
        default_note="none: one run from standstill",
    ),
    FieldDoc(
        "open_loop.lpf_desired_kmh",
        "Desired speed of the LPF run beside the run from standstill (ranged runs use each range's end).",
        unit="km/h",
        required=False,
        default_note="required without `ranges_kmh`; not allowed with it",
        low=1.0,
        high=300.0,
    ),
)
"""Every key of a scenario file: the loader's accepted keys and number bounds, and the reference's rows."""

FIELD_BY_NAME = {f.name: f for f in FIELDS}
""":data:`FIELDS` by dotted name."""
CONTROLLERS = tuple(f.name.split(".")[1] for f in FIELDS if f.name.startswith("controllers."))
_TOP = table_keys(FIELDS)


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
    sample_time: float
    case: DrivingCase
    """What the scenario drives through (its reference is ``None`` for an open-loop scenario)."""
    controllers: dict[str, dict]
    open_loop: OpenLoopRuns | None
    raw: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def heavy(self) -> bool:
        """Whether the vehicle counts as a truck (for default comfort limits)."""
        return is_heavy(self.vehicle)


def bundled_scenario_names() -> list[str]:
    """Names of the scenario files shipped with speedmpc."""
    return bundled_names("speedmpc.scenarios", "files")


def bundled_maneuver_names() -> list[str]:
    """Names of the adaptive-cruise-control maneuvers shipped with speedmpc (scenarios with a ``[lead]``)."""
    return bundled_names("speedmpc.scenarios", "maneuvers")


def scenario_path(name_or_path: str | Path) -> Path:
    """Path of a bundled scenario or maneuver name, or the given path.

    Raises
    ------
    ScenarioFileError
        If it is neither an existing file nor a bundled name.
    """
    text = str(name_or_path)
    if text in bundled_maneuver_names() and not (looks_like_path(text) or Path(text).exists()):
        return Path(str(resources.files("speedmpc.scenarios") / "maneuvers" / f"{text}.toml"))
    return bundled_or_given_path(name_or_path, "speedmpc.scenarios", "files", ScenarioFileError, "scenario")


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario by bundled name or path."""
    path = scenario_path(name_or_path)
    return parse_scenario(read_toml(path, ScenarioFileError), path)


def _steps_profile(points, eps=0.01):
    """Piecewise-constant reference from ``(time, speed)`` steps (a short ramp per step)."""
    xs, ys = [points[0][0]], [points[0][1]]
    for t, v in points[1:]:
        xs += [t, t + eps]
        ys += [ys[-1], v]
    return Profile(tuple(xs), tuple(ys))


def cycle_file(name: str, base: Path) -> Path | None:
    """The CSV file a ``reference.cycle`` value names (relative to the scenario's folder ``base``), else ``None``."""
    return base / name if isinstance(name, str) and name.endswith(".csv") else None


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
    path = cycle_file(name, base)
    if path is not None:
        return load_cycle_csv(path)
    reader.fail("reference.cycle", name, "must be 'NEDC', 'WLTC <class>' or the path of a CSV file")


def _lead(r: FileReader, raw: dict, duration: float, speed0: float) -> LeadTraffic:
    """The ``[lead]`` table: the lead at t = 0, its cut-ins and the radar."""
    table = r.table(raw, "lead", table_keys(FIELDS, "lead"))
    if duration > MAX_LEAD_DURATION:
        r.fail("duration", duration, f"a run with a [lead] lasts at most {MAX_LEAD_DURATION:g} s")
    max_speed = r.field(table, "lead.max_speed_kmh") * KMH
    speed = r.field(table, "lead.initial_speed_kmh", speed0 / KMH)  # the ego's when not given
    steps = ()
    if "accel" in table:
        steps = tuple(r.pairs(table, "lead.accel", "time s", "accel m/s^2", x_low=0.0, x_high=MAX_LEAD_DURATION,
                              y_low=-10.0, y_high=10.0))
    oscillation = None
    if "oscillation" in table:
        value = table["oscillation"]
        if not (isinstance(value, list) and len(value) == 3 and all(is_finite_real(v) for v in value)):
            r.fail("lead.oscillation", value, "must be [amplitude m/s^2, period s, start s]")
        amplitude, period, start = (float(v) for v in value)
        if not (0.0 < amplitude <= 10.0 and 0.5 <= period <= 1000.0 and 0.0 <= start <= duration):
            r.fail("lead.oscillation", value,
                   f"amplitude in (0, 10], period in [0.5, 1000], start in [0, {duration:g}]")
        oscillation = (amplitude, period, start)
    leave = r.field(table, "lead.cut_out_s", math.inf) if "cut_out_s" in table else math.inf
    vehicles = [LeadVehicle(0.0, r.field(table, "lead.initial_gap_m"), min(speed * KMH, max_speed), steps,
                            oscillation, leave, max_speed)]
    cut_ins = table.get("cut_ins", [])
    if not isinstance(cut_ins, list):
        r.fail("lead.cut_ins", cut_ins, "must be a list of [time s, gap m, speed km/h]")
    last = 0.0
    for i, entry in enumerate(cut_ins):
        if not (isinstance(entry, list) and len(entry) == 3 and all(is_finite_real(v) for v in entry)):
            r.fail(f"lead.cut_ins[{i}]", entry, "must be [time s, gap m, speed km/h] (three finite numbers)")
        t, gap, kmh = (float(v) for v in entry)
        if not (last < t <= duration and 0.0 < gap <= 1000.0 and 0.0 <= kmh <= 300.0):
            r.fail(f"lead.cut_ins[{i}]", entry, f"time in ({last:g}, {duration:g}] s (after the one before), gap in "
                   "(0, 1000] m, speed in [0, 300] km/h")
        vehicles.append(LeadVehicle(t, gap, kmh * KMH))
        last = t
    radar_table = r.table(table, "lead.radar", table_keys(FIELDS, "lead.radar"))
    seed = radar_table.get("seed", Radar.seed)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**31:
        r.fail("lead.radar.seed", seed, f"must be an integer in [0, {2**31 - 1}]")
    radar = Radar(*(r.field(radar_table, f"lead.radar.{key}") for key in
                    ("range_m", "gap_noise_m", "speed_noise_mps", "delay_s")), seed)
    return LeadTraffic(tuple(vehicles), radar)


def parse_scenario(raw: dict, path: str | Path = "<memory>") -> Scenario:
    """Validate a parsed scenario and build :class:`Scenario`."""
    r = FileReader(path, ScenarioFileError, FIELD_BY_NAME)
    for key in raw:
        if key not in _TOP:
            r.fail(key, raw[key], f"unknown key; allowed top-level keys: {sorted(_TOP)}")
    description = r.text(raw, "description")
    vehicle_name = r.text(raw, "vehicle")
    base = Path(path).parent if str(path) != "<memory>" else Path.cwd()
    if not looks_like_path(vehicle_name) and vehicle_name not in bundled_vehicle_names():
        r.fail("vehicle", vehicle_name, f"must be a bundled vehicle {bundled_vehicle_names()} or a .toml path")
    try:
        vehicle = load_vehicle(resolve_reference(vehicle_name, base))
    except VehicleFileError as exc:
        r.fail("vehicle", vehicle_name, f"its vehicle file is invalid: {exc}")
    kind = r.text(raw, "kind", FIELD_BY_NAME["kind"].default, KINDS)
    duration = r.field(raw, "duration")
    sample_time = r.field(raw, "sample_time")
    if abs(round(sample_time / 0.01) * 0.01 - sample_time) > 1e-9:
        r.fail("sample_time", sample_time, "must be a multiple of the plant step 0.01 s")
    shortest = sample_time if kind == "closed_loop" else 0.01
    if duration < shortest - 1e-9:
        what = f"one sample_time ({sample_time:g} s)" if kind == "closed_loop" else "one plant step (0.01 s)"
        r.fail("duration", duration, f"must be at least {what}: a shorter run never advances the plant")
    if kind == "open_loop" and duration / sample_time > MAX_SAMPLES:
        r.fail(
            "duration",
            duration,
            f"with sample_time = {sample_time:g} s this is {duration / sample_time:,.0f} samples: an open-loop run "
            f"holds at most {MAX_SAMPLES:,} samples (shorten the duration or raise sample_time)",
        )
    speed0 = r.field(raw, "initial_speed_kmh") * KMH
    position0 = r.field(raw, "initial_position_m")
    payload = r.field(raw, "payload_kg")

    road = r.table(raw, "road", table_keys(FIELDS, "road"))
    if len(road) > 1:
        r.fail("road", sorted(road), "give one of 'grade' (by distance), 'pieces' (lengths) and 'route' (a file)")
    cycle, route = None, None
    if "route" in road:
        name = r.text(road, "road.route")
        try:
            route = load_route(resolve_reference(name, Path(str(path)).parent))
        except RouteFileError as exc:
            r.fail("road.route", name, f"the route cannot be loaded: {exc}")
        grade = route.grade_profile()
    elif "grade" in road:
        points = r.pairs(
            road, "road.grade", "distance m", "grade %", x_low=0.0, y_low=-30.0, y_high=30.0, x_high=MAX_POSITION
        )
        grade = Profile(tuple(p[0] for p in points), tuple(math.atan(p[1] / 100) for p in points))
    elif "pieces" in road:
        pieces = r.pairs(
            road, "road.pieces", "length m", "grade %", x_low=0.0, y_low=-30.0, y_high=30.0, increasing=False
        )
        if any(length <= 0 for length, _ in pieces):
            r.fail("road.pieces", [list(p) for p in pieces], "every length must be > 0 m")
        if sum(length for length, _ in pieces) > MAX_POSITION:
            r.fail("road.pieces", [list(p) for p in pieces], f"the lengths must add up to at most {MAX_POSITION:g} m")
        xs, ys, s = [], [], 0.0
        for length, pct in pieces:  # constant grade per piece, 5 m transitions
            xs += [s, s + length - 5.0 if length > 10 else s + 0.5 * length]
            ys += [math.atan(pct / 100)] * 2
            s += length
        grade = Profile(tuple(xs), tuple(ys))
    else:
        grade = Profile.constant(0.0)

    wind_table = r.table(raw, "wind", table_keys(FIELDS, "wind"))
    if "headwind" in wind_table:
        points = r.pairs(
            wind_table,
            "wind.headwind",
            "time s",
            "headwind m/s",
            x_low=0.0,
            y_low=-60.0,
            y_high=60.0,
            x_high=MAX_DURATION,
        )
        wind = Profile(tuple(p[0] for p in points), tuple(p[1] for p in points))
    else:
        wind = Profile.constant(r.field(wind_table, "wind.headwind_mps"))

    limit_table = r.table(raw, "speed_limit", table_keys(FIELDS, "speed_limit"))
    speed_limit = None
    if limit_table:
        zones = r.pairs(
            limit_table,
            "speed_limit.zones",
            "distance m",
            "limit km/h",
            x_low=0.0,
            y_low=1.0,
            y_high=300.0,
            x_high=MAX_POSITION,
        )
        speed_limit = _steps_profile([(s, v * KMH) for s, v in zones], eps=1.0)
    elif route is not None:
        speed_limit = route.speed_limit

    speed_ref, by_position, open_loop = None, False, None
    if kind == "closed_loop":
        if "open_loop" in raw:
            r.fail("open_loop", raw["open_loop"], "only allowed with kind = 'open_loop'")
        ref = r.table(raw, "reference", table_keys(FIELDS, "reference"), required=True)
        given = [k for k in REFERENCE_TYPES if k in ref]
        if len(given) != 1:
            r.fail("reference", sorted(ref), f"must give exactly one of {list(REFERENCE_TYPES)}")
        kind_of_ref = given[0]
        if "repeat" in ref and kind_of_ref != "cycle":
            r.fail("reference.repeat", ref["repeat"], "only allowed with a cycle")
        if kind_of_ref == "speed_kmh":
            speed_ref = Profile.constant(r.field(ref, "reference.speed_kmh") * KMH)
        elif kind_of_ref in ("steps", "ramps"):
            points = r.pairs(
                ref,
                f"reference.{kind_of_ref}",
                "time s",
                "speed km/h",
                x_low=0.0,
                y_low=0.0,
                y_high=300.0,
                x_high=MAX_DURATION,
            )
            si = [(t, v * KMH) for t, v in points]
            speed_ref = (
                _steps_profile(si)
                if kind_of_ref == "steps"
                else Profile(tuple(p[0] for p in si), tuple(p[1] for p in si))
            )
        elif kind_of_ref == "zones":
            zones = r.pairs(
                ref,
                "reference.zones",
                "distance m",
                "speed km/h",
                x_low=0.0,
                y_low=1.0,
                y_high=300.0,
                x_high=MAX_POSITION,
            )
            speed_ref, by_position = _steps_profile([(s, v * KMH) for s, v in zones], eps=1.0), True
        else:
            cycle = _cycle(r, ref, base)
            spec = FIELD_BY_NAME["reference.repeat"]
            repeat = ref.get("repeat", spec.default)
            if isinstance(repeat, bool) or not isinstance(repeat, int) or not spec.low <= repeat <= spec.high:
                r.fail("reference.repeat", repeat, f"must be an integer in [{spec.low:g}, {spec.high:g}]")
            if repeat * len(cycle.time) > MAX_SAMPLES:
                r.fail(
                    "reference.repeat",
                    repeat,
                    f"{repeat} x {len(cycle.time)} cycle points: the repeated cycle must hold at most "
                    f"{MAX_SAMPLES:,} points",
                )
            times = np.concatenate([cycle.time[(1 if i else 0) :] + i * cycle.duration for i in range(repeat)])
            speeds = np.concatenate([cycle.speed[(1 if i else 0) :] for i in range(repeat)])
            speed_ref = Profile(tuple(times), tuple(speeds))
            if cycle.grade is not None:
                if road:
                    r.fail("road", sorted(road), "the cycle file brings its own grade_pct column; remove [road]")
                positions = cycle.positions()
                keep = np.concatenate([[True], np.diff(positions) > 1e-6])
                grade = Profile(tuple(positions[keep]), tuple(cycle.grade[keep]))
    else:
        if "reference" in raw:
            r.fail("reference", raw["reference"], "an open-loop scenario has no reference; use [open_loop]")
        runs = r.table(raw, "open_loop", table_keys(FIELDS, "open_loop"), required=True)
        throttle = r.field(runs, "open_loop.throttle")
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
        desired = math.nan if ranges else r.field(runs, "open_loop.lpf_desired_kmh") * KMH
        open_loop = OpenLoopRuns(throttle, ranges, desired)

    lead = _lead(r, raw, duration, speed0) if "lead" in raw else None
    if lead is not None and kind != "closed_loop":
        r.fail("lead", raw["lead"], "only allowed with kind = 'closed_loop'")

    heavy = is_heavy(vehicle)
    comfort_table = r.table(raw, "comfort", table_keys(FIELDS, "comfort"))
    defaults = ComfortLimits.truck() if heavy else ComfortLimits.car()
    comfort = ComfortLimits(
        *(r.field(comfort_table, f"comfort.{k}", getattr(defaults, k)) for k in ("accel", "decel", "jerk"))
    )

    controllers_table = r.table(raw, "controllers", table_keys(FIELDS, "controllers"), required=kind == "closed_loop")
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
        sample_time=sample_time,
        case=DrivingCase(
            duration=duration,
            speed_ref=speed_ref,
            grade=grade,
            wind=wind,
            payload=payload,
            speed0=speed0,
            comfort=comfort,
            speed_limit=speed_limit,
            ref_by_position=by_position,
            position0=position0,
            lead=lead,
        ),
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
