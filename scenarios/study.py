"""Study files (TOML): base scenarios swept over a grid and/or Monte-Carlo draws.

A study has one or more ``[[part]]`` tables. Each names a base scenario (bundled name or
a path relative to the study file) and varies parameters of it over a full-factorial
``grid`` (lists of values) and/or ``monte_carlo`` draws (``samples`` draws from the
distributions of ``[part.monte_carlo.draw]``, reproducible from ``seed``). Every grid point
or draw is run with each of the study's controllers; one run is one scenario point and one
controller. Example::

    description = "Car: payload and grade, MPC vs PI vs LPF"
    controllers = ["mpc", "pi", "lpf"]   # default: those the base scenario configures
    duration = 40.0                      # optional: overrides every base scenario's duration

    [[part]]
    scenario = "car_steps"
    grid = { payload_kg = [0, 300, 600], grade_pct = [0, 3] }

    [[part]]
    scenario = "truck_steps"
    [part.grid]
    payload_kg = [0, 20000]
    mpc.horizon = [10, 20]
    [part.monte_carlo]
    samples = 4
    seed = 1
    [part.monte_carlo.draw]
    body.drag_coefficient = { normal = [0.6, 0.03] }
    headwind_mps = { uniform = [-3, 3] }

Parameters (file units, as in scenario and vehicle files):

* scenario: ``payload_kg``, ``grade_pct`` (a constant grade over the whole road),
  ``headwind_mps`` (constant), ``speed_kmh`` (a constant reference, which is also the
  initial speed), ``vehicle`` (bundled name or path; grid only);
* vehicle: ``<section>.<field>`` of a vehicle file, e.g. ``body.drag_coefficient``,
  ``body.rolling_coefficient`` (a swept value is checked like a file value, except against
  the field's documented range: it is the study's assumption, not the file's);
* controllers: ``mpc.<setting>``, ``pi.<setting>``, ``lpf.<setting>`` as in the scenario's
  controller tables (the controller must be configured in the base scenario).

Distributions: ``uniform = [low, high]``, ``normal = [mean, std]``, ``choice = [a, b, ...]``.
Keys, parameters and distributions are each defined once (:data:`FIELDS`, :data:`PARAMETERS`,
:data:`DISTRIBUTION_FIELDS`); the loader takes its accepted names from them and the study-file
reference is generated from them.
Every problem raises :class:`StudyFileError` naming the study file, the field, the value
and what is allowed; every run's scenario is built and checked when the study is loaded.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from speedmpc.models.checks import is_finite_real, is_integer, is_real
from speedmpc.models.errors import VehicleFileError
from speedmpc.models.files import bundled_names, bundled_or_given_path, looks_like_path, read_toml, resolve_reference
from speedmpc.models.vehicle_file import SCHEMA, FieldDoc, parse_vehicle, table_keys
from speedmpc.scenarios.errors import ScenarioFileError, StudyFileError
from speedmpc.scenarios.scenario import (
    CONTROLLERS,
    FIELD_BY_NAME,
    Scenario,
    cycle_file,
    parse_scenario,
    scenario_path,
)

MAX_RUNS = 100_000
"""Largest number of runs a study may expand to."""
MAX_DURATION = 7 * 86400

FIELDS = (
    FieldDoc("description", "One line on what the study compares.", kind="text", allowed="non-empty string"),
    FieldDoc(
        "controllers",
        "The controllers every point is run with (each must be configured in every base scenario).",
        kind="list",
        allowed="non-empty list of distinct " + ", ".join(f"`{c}`" for c in CONTROLLERS),
        required=False,
        default_note="the controllers each base scenario configures",
    ),
    FieldDoc(
        "duration",
        "Overrides the duration of every base scenario.",
        unit="s",
        required=False,
        default_note="each base scenario's duration",
        low=0,
        high=MAX_DURATION,
        low_open=True,
    ),
    FieldDoc(
        "part",
        "One part of the study: a base scenario and the parameters varied over it.",
        kind="tables",
        allowed="one or more `[[part]]` tables",
    ),
    FieldDoc(
        "part.scenario",
        "The base scenario: a bundled scenario name or a path (relative to the study file).",
        kind="text",
        allowed="a closed-loop scenario",
    ),
    FieldDoc(
        "part.grid",
        "Full-factorial grid: `parameter = [values]` (dotted parameters may be written as nested tables).",
        kind="table",
        allowed="parameters listed below; each a non-empty list of distinct numbers or strings",
        required=False,
        default_note="none: one point (the base scenario), or the draws alone",
    ),
    FieldDoc(
        "part.monte_carlo",
        "Monte-Carlo draws, combined with every grid point.",
        kind="table",
        required=False,
        default_note="none",
    ),
    FieldDoc(
        "part.monte_carlo.samples",
        "Number of draws.",
        kind="integer",
        low=1,
        high=10_000,
    ),
    FieldDoc(
        "part.monte_carlo.seed",
        "Seed of the random draws (the same seed draws the same values).",
        kind="integer",
        required=False,
        default=0,
        low=0,
    ),
    FieldDoc(
        "part.monte_carlo.draw",
        "`parameter = { <distribution> = [...] }`: the distribution each drawn parameter follows.",
        kind="table",
        allowed="parameters listed below except `vehicle`, none also in the grid; distributions listed below",
    ),
)
"""Every key of a study file: the loader's accepted keys and bounds, and the reference's rows."""

_NOT_VARIED = {"required": False, "default_note": "not varied: the base scenario's"}
PARAMETERS = (
    FieldDoc(
        "payload_kg",
        "Payload of the scenario.",
        unit="kg",
        allowed=FIELD_BY_NAME["payload_kg"].allowed_text,
        **_NOT_VARIED,
    ),
    FieldDoc(
        "grade_pct",
        "A constant grade over the whole road (replaces the scenario's `[road]`).",
        unit="%",
        allowed="[-30, 30], as in `road.grade` of a scenario file",
        **_NOT_VARIED,
    ),
    FieldDoc(
        "headwind_mps",
        "A constant headwind (replaces the scenario's `[wind]`).",
        unit="m/s",
        allowed=FIELD_BY_NAME["wind.headwind_mps"].allowed_text,
        **_NOT_VARIED,
    ),
    FieldDoc(
        "speed_kmh",
        "A constant reference speed, which is also the initial speed (replaces the scenario's `[reference]`).",
        unit="km/h",
        allowed=FIELD_BY_NAME["reference.speed_kmh"].allowed_text,
        **_NOT_VARIED,
    ),
    FieldDoc(
        "vehicle",
        "The vehicle: a bundled name or a path (relative to the study file).",
        kind="text",
        allowed="as `vehicle` of a scenario file; grid only",
        **_NOT_VARIED,
    ),
    FieldDoc(
        "<section>.<field>",
        "A field of the vehicle file, e.g. `body.drag_coefficient` (the value alone, in the field's unit).",
        unit="the field's",
        allowed="as in the vehicle file, except its documented `range` (the study's assumption, not the file's)",
        **_NOT_VARIED,
    ),
    FieldDoc(
        "<controller>.<setting>",
        "A setting of a controller table of the base scenario, e.g. `mpc.horizon`; `pi.<setting>` also tunes the "
        "MPC's fallback PI.",
        unit="the setting's",
        allowed="as in the scenario's controller tables; the controller must be run by the study",
        **_NOT_VARIED,
    ),
)
"""What a grid or a draw may vary (file units); a ``<...>`` name is a pattern."""
SCENARIO_PARAMETERS = tuple(p.name for p in PARAMETERS if "<" not in p.name)

DISTRIBUTION_FIELDS = (
    FieldDoc("uniform", "Uniform between `low` and `high`.", kind="list", allowed="`[low, high]`, low < high"),
    FieldDoc("normal", "Normal of mean `mean`, standard deviation `std`.", kind="list", allowed="[mean, std], std > 0"),
    FieldDoc(
        "choice",
        "One of the listed values, each equally likely.",
        kind="list",
        allowed="`[a, b, ...]`: non-empty list of numbers or strings",
    ),
)
"""Distributions of ``[part.monte_carlo.draw]``."""
DISTRIBUTIONS = tuple(d.name for d in DISTRIBUTION_FIELDS)
_FIELD_BY_NAME = {f.name: f for f in FIELDS}
_TOP = table_keys(FIELDS)
_PART = table_keys(FIELDS, "part")
_MONTE_CARLO = table_keys(FIELDS, "part.monte_carlo")


@dataclass(frozen=True)
class RunSpec:
    """One run of a study: a scenario point and a controller, identified by ``key``.

    Attributes
    ----------
    part : int
        Index of the study part the run belongs to.
    scenario_raw : dict
        Content of the run's scenario file (the base with the parameters applied).
    scenario_path : str
        Path of the base scenario (relative vehicle paths are resolved from it).
    vehicle_changes : dict
        Vehicle-file fields set by the study, dotted name to file value.
    controller : str
        ``"mpc"``, ``"pi"`` or ``"lpf"``.
    parameters : dict
        The swept parameters of this run (file units), for tables and plots.
    key : str
        Hash of everything that determines the result (scenario content, vehicle changes,
        controller, content of the files the run reads): the run's name in the results store.
    dependencies : dict
        The files the run reads besides its scenario content (:func:`run_dependencies`):
        role (``"vehicle"``, ``"cycle"``) to ``{"path": ..., "sha256": ...}``.
    """

    part: int
    scenario_raw: dict
    scenario_path: str
    vehicle_changes: dict
    controller: str
    parameters: dict
    key: str
    dependencies: dict = dataclasses.field(default_factory=dict)

    def scenario(self) -> Scenario:
        """The validated scenario of this run (vehicle changes applied)."""
        return build_scenario(self.scenario_raw, self.scenario_path, self.vehicle_changes)


@dataclass(frozen=True)
class Study:
    """A loaded study: its name, description and the runs it expands to."""

    name: str
    description: str
    path: str
    runs: tuple[RunSpec, ...]

    @property
    def parameter_names(self) -> list[str]:
        """Names of all swept parameters, in order of first appearance."""
        return list(dict.fromkeys(name for run in self.runs for name in run.parameters))


def bundled_study_names() -> list[str]:
    """Names of the study files shipped with speedmpc."""
    return bundled_names("speedmpc.scenarios", "studies")


def study_path(name_or_path: str | Path) -> Path:
    """Path of a bundled study name, or the given path."""
    return bundled_or_given_path(name_or_path, "speedmpc.scenarios", "studies", StudyFileError, "study")


def file_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def run_dependencies(scenario: Scenario, cycle: str | None = None, digests: dict | None = None) -> dict:
    """The files a run reads besides its scenario content, with the SHA-256 of their bytes.

    Parameters
    ----------
    scenario : Scenario
        The run's validated scenario (its vehicle file is ``scenario.vehicle.source_file``).
    cycle : str, optional
        The scenario's ``reference.cycle`` value; a CSV cycle file is a dependency.
    digests : dict, optional
        Path to digest, reused for files shared by many runs (filled in here).

    Returns
    -------
    dict
        Role (``"vehicle"``, ``"cycle"``) to ``{"path": str, "sha256": str}``.
    """
    digests = {} if digests is None else digests
    files = {"vehicle": Path(scenario.vehicle.source_file), "cycle": cycle_file(cycle, Path(scenario.path).parent)}
    dependencies = {}
    for role, path in files.items():
        if path is None:
            continue
        name = str(path.resolve())
        if name not in digests:
            digests[name] = file_sha256(name)
        dependencies[role] = {"path": name, "sha256": digests[name]}
    return dependencies


def run_key(scenario_raw: dict, vehicle_changes: dict, controller: str, dependencies: dict | None = None) -> str:
    """Hash (SHA-256, 16 hex digits) of what determines a run's result.

    The scenario content (the base scenario file's parsed content with the parameters
    applied), the vehicle changes, the controller and the content (not the path) of every
    file of ``dependencies`` (:func:`run_dependencies`): changing a referenced file changes
    the key of exactly the runs that read it.
    """
    content = {"scenario": scenario_raw, "vehicle": vehicle_changes, "controller": controller}
    if dependencies:
        content["files"] = {role: entry["sha256"] for role, entry in dependencies.items()}
    text = json.dumps(content, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def build_scenario(scenario_raw: dict, path: str, vehicle_changes: dict) -> Scenario:
    """Parse a scenario's content and apply vehicle-file changes (both fully validated)."""
    scenario = parse_scenario(scenario_raw, path)
    if not vehicle_changes:
        return scenario
    source = scenario.vehicle.source_file
    raw = read_toml(Path(source), VehicleFileError)
    for dotted, value in vehicle_changes.items():
        section, name = dotted.split(".")
        unit = SCHEMA[section][name].unit
        entry = {"value": value, "basis": "assumed", "source": "value set by a study"}
        if SCHEMA[section][name].kind != "text":
            entry["unit"] = unit
        raw[section][name] = entry
    return dataclasses.replace(scenario, vehicle=parse_vehicle(raw, source))


def load_study(name_or_path: str | Path, check_scenario: Callable[[Scenario], None] | None = None) -> Study:
    """Load a study by bundled name or path, expand its runs and check every one of them.

    Parameters
    ----------
    name_or_path : str or Path
        Bundled study name or path to a study file.
    check_scenario : callable, optional
        ``check_scenario(scenario)`` for every run's scenario, raising
        :class:`ScenarioFileError` for a bad controller setting (the controllers' own check,
        :func:`speedmpc.mpc.controllers.registry.check_controller_tables`; this package does
        not know the controllers).

    Raises
    ------
    StudyFileError
        For a malformed study, or a parameter value that makes a run's scenario invalid.
    ScenarioFileError, VehicleFileError
        If a base scenario (or its vehicle) is itself invalid.
    """
    path = study_path(name_or_path)
    raw = read_toml(path, StudyFileError)
    return parse_study(raw, path, check_scenario)


def _fail(path, field, value, allowed):
    raise StudyFileError(path, field, value, allowed)


def _flatten(table: dict, prefix: str = "", leaf=lambda value: not isinstance(value, dict)) -> dict:
    """``{"mpc": {"horizon": [..]}}`` to ``{"mpc.horizon": [..]}``, stopping where ``leaf`` holds.

    An empty table is a leaf too, so that the caller rejects it rather than dropping it.
    """
    flat = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if leaf(value) or value == {}:
            flat[name] = value
        else:
            flat.update(_flatten(value, f"{name}.", leaf))
    return flat


def _is_value(value) -> bool:
    """A string or a number (an integer of any size, or a finite float)."""
    return isinstance(value, str) or is_integer(value) or is_finite_real(value)


def _check_name(path, field, name, controllers: list[str]):
    """Check that a parameter name is known and changes a run of the study."""
    if name in SCENARIO_PARAMETERS:
        return
    head, _, tail = name.partition(".")
    if head in CONTROLLERS and tail and "." not in tail:
        users = {"pi": ("pi", "mpc")}.get(head, (head,))  # the MPC falls back on a PI tuned like the PI
        if not set(users) & set(controllers):
            _fail(path, field, name, f"changes no run: the study runs {controllers}")
        return
    if head in SCHEMA and tail in SCHEMA[head]:
        return
    if head in SCHEMA:
        _fail(path, field, name, f"unknown vehicle field; '{head}' has {sorted(SCHEMA[head])}")
    _fail(
        path,
        field,
        name,
        f"unknown parameter; allowed: {list(SCENARIO_PARAMETERS)}, '<section>.<field>' of a vehicle file "
        f"(sections {sorted(SCHEMA)}) or '<controller>.<setting>' (controllers {list(CONTROLLERS)})",
    )


def _grid(path, part_field, grid, controllers) -> list[dict]:
    flat = _flatten(grid)
    axes = []
    for name, values in flat.items():
        field = f"{part_field}.grid.{name}"
        _check_name(path, field, name, controllers)
        if not isinstance(values, list) or not values:
            _fail(path, field, values, "must be a non-empty list of values")
        for i, value in enumerate(values):
            if not _is_value(value):
                _fail(path, f"{field}[{i}]", value, "must be a finite number or a string")
        if len(set(map(repr, values))) != len(values):
            _fail(path, field, values, "values must not repeat")
        axes.append([(name, value) for value in values])
    return [dict(point) for point in itertools.product(*axes)]


def _draw(spec: dict, rng: np.random.Generator):
    (kind, args), = spec.items()
    if kind == "choice":
        return args[int(rng.integers(len(args)))]
    low, high = args
    return float(rng.uniform(low, high) if kind == "uniform" else rng.normal(low, high))


def _monte_carlo(path, part_field, table, controllers) -> list[dict]:
    field = f"{part_field}.monte_carlo"
    if not isinstance(table, dict):
        _fail(path, field, table, "must be a table with 'samples', 'seed' and [draw]")
    for key in table:
        if key not in _MONTE_CARLO:
            _fail(path, f"{field}.{key}", table[key], f"unknown key; allowed: {sorted(_MONTE_CARLO)}")
    n, s = _FIELD_BY_NAME["part.monte_carlo.samples"], _FIELD_BY_NAME["part.monte_carlo.seed"]
    samples, seed = table.get("samples"), table.get("seed", s.default)
    if not is_integer(samples) or not n.low <= samples <= n.high:
        _fail(path, f"{field}.samples", samples, f"must be an integer in [{n.low:g}, {n.high:g}]")
    if not is_integer(seed) or seed < s.low:
        _fail(path, f"{field}.seed", seed, f"must be an integer >= {s.low:g}")
    draw = table.get("draw")
    if not isinstance(draw, dict) or not draw:
        _fail(path, f"{field}.draw", draw, "must be a table of parameter = { uniform|normal|choice = [...] }")
    flat = _flatten(draw, leaf=lambda v: not isinstance(v, dict) or any(k in DISTRIBUTIONS for k in v))
    for name, spec in flat.items():
        entry = f"{field}.draw.{name}"
        _check_name(path, entry, name, controllers)
        if name == "vehicle":
            _fail(path, entry, spec, "the vehicle can only be swept in a grid")
        if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in DISTRIBUTIONS:
            _fail(path, entry, spec, f"must be a table with exactly one of {list(DISTRIBUTIONS)}")
        (kind, args), = spec.items()
        if not isinstance(args, list) or not args or not all(_is_value(a) for a in args):
            _fail(path, f"{entry}.{kind}", args, "must be a non-empty list of finite numbers or strings")
        if kind != "choice":
            if len(args) != 2 or not all(isinstance(a, (int, float)) for a in args):
                _fail(path, f"{entry}.{kind}", args, "must be two numbers")
            if kind == "uniform" and not args[0] < args[1]:
                _fail(path, f"{entry}.{kind}", args, "must be [low, high] with low < high")
            if kind == "normal" and not args[1] > 0:
                _fail(path, f"{entry}.{kind}", args, "must be [mean, std] with std > 0")
    rng = np.random.default_rng(seed)
    return [{name: _draw(spec, rng) for name, spec in flat.items()} for _ in range(samples)]


def apply_parameters(base: dict, parameters: dict, study_dir: Path) -> tuple[dict, dict]:
    """The scenario content and vehicle changes of one point (parameters in file units)."""
    raw = copy.deepcopy(base)
    vehicle_changes = {}
    for name, value in parameters.items():
        head, _, tail = name.partition(".")
        if name == "payload_kg":
            raw["payload_kg"] = value
        elif name == "grade_pct":
            raw["road"] = {"grade": [[0.0, value]]}
        elif name == "headwind_mps":
            raw["wind"] = {"headwind_mps": value}
        elif name == "speed_kmh":
            raw["reference"] = {"speed_kmh": value}
            raw["initial_speed_kmh"] = value
        elif name == "vehicle":
            is_path = isinstance(value, str) and looks_like_path(value)
            raw["vehicle"] = str(Path(resolve_reference(value, study_dir)).resolve()) if is_path else value
        elif head in CONTROLLERS:
            raw.setdefault("controllers", {}).setdefault(head, {})[tail] = value
        else:
            vehicle_changes[name] = value
    return raw, vehicle_changes


def _part(path, index, part, top_controllers, duration, check_scenario) -> list[RunSpec]:
    field = f"part[{index}]"
    if not isinstance(part, dict):
        _fail(path, field, part, "must be a table with 'scenario' and a grid and/or monte_carlo")
    for key in part:
        if key not in _PART:
            _fail(path, f"{field}.{key}", part[key], f"unknown key; allowed: {sorted(_PART)}")
    name = part.get("scenario")
    if not isinstance(name, str) or not name.strip():
        _fail(path, f"{field}.scenario", name, "must be a bundled scenario name or a path to a scenario file")
    try:
        base_path = scenario_path(resolve_reference(name, Path(path).parent))
        base = read_toml(base_path, ScenarioFileError)
        base_scenario = parse_scenario(base, base_path)
    except ScenarioFileError as exc:
        _fail(path, f"{field}.scenario", name, f"its scenario is invalid: {exc}")
    if base_scenario.kind != "closed_loop":
        _fail(path, f"{field}.scenario", name, "must be a closed-loop scenario")
    if duration is not None:
        base = {**base, "duration": duration}
    controllers = top_controllers or list(base_scenario.controllers)
    for controller in controllers:
        if controller not in base_scenario.controllers:
            _fail(path, "controllers", controller, f"not configured in base scenario '{name}'")
    grid = part.get("grid", {})
    if not isinstance(grid, dict):
        _fail(path, f"{field}.grid", grid, "must be a table of parameter = [values]")
    points = _grid(path, field, grid, controllers) if grid else [{}]
    if "monte_carlo" in part:
        draws = _monte_carlo(path, field, part["monte_carlo"], controllers)
        clash = set(points[0]) & set(draws[0])
        if clash:
            _fail(path, f"{field}.monte_carlo.draw", sorted(clash), "a parameter is either in the grid or drawn")
        points = [{**p, **d} for p in points for d in draws]
    if len(points) * len(controllers) > MAX_RUNS:
        _fail(path, field, len(points), f"expands to more than {MAX_RUNS} runs")
    runs = []
    digests: dict[str, str] = {}
    for point in points:
        scenario_raw, vehicle_changes = apply_parameters(base, point, Path(path).parent)
        where = "grid" if not set(point) - set(_flatten(grid)) else "monte_carlo.draw"
        try:
            scenario = build_scenario(scenario_raw, str(base_path), vehicle_changes)
            if check_scenario is not None:
                check_scenario(scenario)
        except (ScenarioFileError, VehicleFileError) as exc:
            _fail(path, f"{field}.{where}", point, f"makes the scenario invalid: {exc}")
        try:
            dependencies = run_dependencies(scenario, scenario_raw.get("reference", {}).get("cycle"), digests)
        except OSError as exc:
            _fail(path, f"{field}.{where}", point, f"a file of its scenario cannot be read ({exc})")
        for controller in controllers:
            key = run_key(scenario_raw, vehicle_changes, controller, dependencies)
            runs.append(
                RunSpec(index, scenario_raw, str(base_path), vehicle_changes, controller, point, key, dependencies)
            )
    return runs


def parse_study(
    raw: dict, path: str | Path = "<memory>", check_scenario: Callable[[Scenario], None] | None = None
) -> Study:
    """Validate a parsed study file and expand it into its runs (``check_scenario`` as in :func:`load_study`)."""
    for key in raw:
        if key not in _TOP:
            _fail(path, key, raw[key], f"unknown key; allowed top-level keys: {sorted(_TOP)}")
    description = raw.get("description")
    if not isinstance(description, str) or not description.strip():
        _fail(path, "description", description, "must be a non-empty string")
    controllers = raw.get("controllers")
    if controllers is not None:
        if not isinstance(controllers, list) or not controllers:
            _fail(path, "controllers", controllers, f"must be a non-empty list of {list(CONTROLLERS)}")
        for name in controllers:
            if name not in CONTROLLERS:
                _fail(path, "controllers", name, f"unknown controller; choose from {list(CONTROLLERS)}")
        if len(set(controllers)) != len(controllers):
            _fail(path, "controllers", controllers, "must not repeat a controller")
    duration, spec = raw.get("duration"), _FIELD_BY_NAME["duration"]
    if duration is not None and (not is_real(duration) or not spec.low < duration <= spec.high):
        _fail(path, "duration", duration, f"must be a number of seconds in ({spec.low:g}, {spec.high:g}]")
    parts = raw.get("part")
    if not isinstance(parts, list) or not parts:
        _fail(path, "part", parts, "must be one or more [[part]] tables")
    runs = [
        run
        for index, part in enumerate(parts)
        for run in _part(path, index, part, controllers, duration, check_scenario)
    ]
    keys = [run.key for run in runs]
    if len(set(keys)) != len(keys):
        twice = sorted({k for k in keys if keys.count(k) > 1})
        _fail(path, "part", twice, "two runs of the study are identical; remove the repeated point")
    return Study(Path(str(path)).stem, description, str(path), tuple(runs))
