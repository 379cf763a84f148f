"""The generated vehicle-, scenario-, study- and route-file references document every key the loaders accept.

The accepted keys are found independently of the schemas where possible: from the bundled
files, and from the loaders' own "unknown key; allowed: [...]" messages for a key they do not
know. Every schema field must be a row of its page, with its unit and default.
"""

from __future__ import annotations

import ast
import copy
import dataclasses
import sys
import tomllib
from importlib import resources
from pathlib import Path

import pytest

from speedmpc.models.errors import InputFileError
from speedmpc.models.vehicle_file import (
    ENTRY_FIELDS,
    FILE_FIELDS,
    SCHEMA,
    bundled_vehicle_names,
    parse_vehicle,
    vehicle_path,
)
from speedmpc.mpc.controllers.lpf.laws import SumoCC, ThesisLPF
from speedmpc.mpc.controllers.nmpc.controller import MPCSettings
from speedmpc.mpc.controllers.registry import check_controller_tables
from speedmpc.scenarios import scenario as scenario_module
from speedmpc.scenarios import study as study_module
from speedmpc.scenarios.errors import ScenarioFileError, StudyFileError
from speedmpc.scenarios.scenario import bundled_scenario_names, parse_scenario, scenario_path
from speedmpc.scenarios.study import bundled_study_names, parse_study, study_path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "docs" / "_ext"))
import file_reference  # noqa: E402

PAGES = file_reference.render_references()
UNKNOWN = "zz_not_a_key"


def _rows(page: str, first: tuple[str, ...] = ("field",)) -> dict[str, list[str]]:
    """Rows of the tables whose first column is one of ``first``, by the name in their first cell."""
    rows, keep = {}, False
    for line in page.splitlines():
        if line.startswith("| ") and not line.startswith("| `"):
            keep = line[2:].split(" |")[0] in first
        elif line.startswith("| `") and keep:
            cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
            rows[cells[0].strip("`")] = cells
    return rows


ROWS = {name: _rows(page) for name, page in PAGES.items()}
VEHICLE, SCENARIO, STUDY = ROWS["vehicle_file.md"], ROWS["scenario_file.md"], ROWS["study_file.md"]
STUDY_NAMES = _rows(PAGES["study_file.md"], ("parameter", "distribution"))


def _toml(folder_package: str, folder: str, name: str) -> dict:
    return tomllib.loads((resources.files(folder_package) / folder / f"{name}.toml").read_text(encoding="utf-8"))


def _dotted(table: dict, prefix: str = "") -> list[str]:
    """Every key of a parsed TOML table as a dotted name, tables included (arrays of tables as one name)."""
    names = []
    for key, value in table.items():
        name = f"{prefix}{key}"
        names.append(name)
        if isinstance(value, dict):
            names += _dotted(value, f"{name}.")
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            for item in value:
                names += _dotted(item, f"{name}.")
    return names


def _allowed_keys(error: InputFileError) -> set[str]:
    """The key list of an "unknown key; allowed: [...]" message."""
    assert "unknown" in error.allowed, error
    return set(ast.literal_eval(error.allowed[error.allowed.index("[") :]))


def _documented(rows: dict[str, list[str]], table: str) -> set[str]:
    prefix = f"{table}." if table else ""
    return {
        name[len(prefix) :]
        for name in rows
        if name.startswith(prefix) and "." not in name[len(prefix) :] and "<" not in name
    }


def test_the_four_pages_are_rendered_with_an_example():
    assert set(PAGES) == {"vehicle_file.md", "scenario_file.md", "study_file.md", "route_file.md"}
    for page in PAGES.values():
        assert page.count("```toml") >= 1
    assert "[launch]" in PAGES["vehicle_file.md"]


# --- vehicle files ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", bundled_vehicle_names())
def test_every_key_of_a_bundled_vehicle_is_documented(name):
    raw = tomllib.loads(vehicle_path(name).read_text(encoding="utf-8"))
    entry_keys = {f.name for f in ENTRY_FIELDS}
    for dotted in _dotted(raw):
        parts = dotted.split(".")
        if len(parts) == 3:  # section.field.<entry key>
            assert parts[2] in entry_keys and f"<field>.{parts[2]}" in VEHICLE, dotted
            assert ".".join(parts[:2]) in VEHICLE, dotted
        elif parts[0] in SCHEMA and len(parts) == 1:
            assert f"## `[{dotted}]`" in PAGES["vehicle_file.md"]
        else:
            assert dotted in VEHICLE, dotted


def test_every_vehicle_schema_field_is_a_row_with_unit_and_default():
    for section, fields in SCHEMA.items():
        for key, spec in fields.items():
            row = VEHICLE[f"{section}.{key}"]
            assert spec.meaning and row[1], f"{section}.{key} has no meaning"
            assert row[2] == spec.unit
            assert row[4] == ("required" if spec.required else file_reference._cell(spec.default_text))
            if spec.check is not None:
                assert spec.check.allowed and file_reference._cell(spec.check.allowed) in row[3]
            for choice in spec.choices:
                assert f'"{choice}"' in row[3]
    for f in FILE_FIELDS:
        assert VEHICLE[f.name][4] == file_reference._cell(f.default_text)
    for f in ENTRY_FIELDS:
        assert VEHICLE[f"<field>.{f.name}"][4] == file_reference._cell(f.default_text)


def _car():
    return tomllib.loads(vehicle_path("car").read_text(encoding="utf-8"))


@pytest.mark.parametrize("table", ["", "calibration", *SCHEMA, "body.mass"])
def test_the_vehicle_loader_accepts_exactly_the_documented_keys(table):
    raw = _car()
    target = raw
    for part in filter(None, table.split(".")):
        target = target[part]
    target[UNKNOWN] = 1.0
    with pytest.raises(InputFileError) as info:
        parse_vehicle(raw)
    accepted = _allowed_keys(info.value)
    if table == "body.mass":
        assert accepted == {f.name for f in ENTRY_FIELDS}
        assert {f"<field>.{k}" for k in accepted} <= set(VEHICLE)
    elif table in SCHEMA:
        assert accepted == _documented(VEHICLE, table)
    else:
        assert accepted == _documented(VEHICLE, table) | ({f"{s}" for s in SCHEMA} if not table else set())


# --- scenario files --------------------------------------------------------------------------------


@pytest.mark.parametrize("name", bundled_scenario_names())
def test_every_key_of_a_bundled_scenario_is_documented(name):
    raw = _toml("speedmpc.scenarios", "files", name)
    for dotted in _dotted(raw):
        assert dotted in SCENARIO, f"{name}: {dotted} is not in the scenario-file reference"


def test_every_scenario_schema_field_is_a_row_with_unit_and_default():
    for f in scenario_module.FIELDS:
        row = SCENARIO[f.name]
        assert f.meaning and row[1]
        assert row[2] == file_reference._cell(f.unit)
        assert row[3] == file_reference._cell(f.allowed_text)
        assert row[4] == file_reference._cell(f.default_text)
        if f.low is not None and f.high is not None:
            assert f"{f.low:g}, {f.high:g}]" in row[3]
    assert set(scenario_module.REFERENCE_TYPES) | {"repeat"} == _documented(SCENARIO, "reference")


def _scenario(name: str) -> dict:
    return tomllib.loads(scenario_path(name).read_text(encoding="utf-8"))


SCENARIO_TABLES = {
    "": "car_steps",
    "reference": "car_steps",
    "road": "car_steps",
    "wind": "car_steps",
    "speed_limit": "car_speed_zones",
    "comfort": "car_steps",
    "controllers": "car_steps",
    "open_loop": "thesis_car_full_throttle",
}


@pytest.mark.parametrize("table", SCENARIO_TABLES)
def test_the_scenario_loader_accepts_exactly_the_documented_keys(table):
    raw = _scenario(SCENARIO_TABLES[table])
    target = raw if not table else raw.setdefault(table, {})
    target[UNKNOWN] = 1.0
    with pytest.raises(ScenarioFileError) as info:
        parse_scenario(raw, scenario_path(SCENARIO_TABLES[table]))
    assert info.value.field == (f"{table}.{UNKNOWN}" if table else UNKNOWN)
    assert _allowed_keys(info.value) == _documented(SCENARIO, table)


@pytest.mark.parametrize("field", [f.name for f in scenario_module.FIELDS])
def test_no_documented_scenario_key_is_rejected_as_unknown(field):
    base = "thesis_car_full_throttle" if field.startswith("open_loop") else "car_steps"
    raw = _scenario(base)
    *tables, key = field.split(".")
    target = raw
    for part in tables:
        target = target.setdefault(part, {})
    target.setdefault(key, {} if any(g.name.startswith(f"{field}.") for g in scenario_module.FIELDS) else 1.0)
    try:
        parse_scenario(raw, scenario_path(base))
    except ScenarioFileError as exc:
        assert "unknown" not in exc.allowed, exc


# --- controller tables -----------------------------------------------------------------------------


def _controller_rows(name: str) -> dict[str, list[str]]:
    prefix = f"controllers.{name}."
    return {k[len(prefix) :]: v for k, v in SCENARIO.items() if k.startswith(prefix)}


def _check_controller(name: str, table: dict, base: str = "car_steps"):
    raw = _scenario(base)
    raw["controllers"] = {name: table}
    check_controller_tables(parse_scenario(raw, scenario_path(base)))


@pytest.mark.parametrize("name", ["mpc", "pi", "lpf"])
def test_the_controller_settings_documented_are_those_accepted(name):
    with pytest.raises(ScenarioFileError) as info:
        _check_controller(name, {UNKNOWN: 1.0})
    accepted = _allowed_keys(info.value)
    documented = set(_controller_rows(name))
    if name == "lpf":  # the SUMO model's settings, plus `model`; the thesis model's are checked below
        assert accepted | {"model"} <= documented
        assert documented == {"model"} | {f.name for f in dataclasses.fields(SumoCC)} | {
            f.name for f in dataclasses.fields(ThesisLPF)
        }
    else:
        assert accepted == documented
    if name == "mpc":
        for f in dataclasses.fields(MPCSettings):
            if f.name in documented:
                assert _controller_rows("mpc")[f.name][4] == file_reference._value(f.default)


def test_the_thesis_lpf_settings_are_documented():
    with pytest.raises(ScenarioFileError) as info:
        _check_controller("lpf", {"model": "thesis", UNKNOWN: 1.0})
    assert _allowed_keys(info.value) <= set(_controller_rows("lpf"))


# --- study files -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", bundled_study_names())
def test_every_key_of_a_bundled_study_is_documented(name):
    raw = _toml("speedmpc.scenarios", "studies", name)
    parameters = {p.name for p in study_module.PARAMETERS}
    for dotted in _dotted(raw):
        head, _, rest = dotted.partition(".grid.")
        if rest:
            assert rest in parameters and rest in STUDY_NAMES, f"{name}: parameter {rest}"
        else:
            assert dotted in STUDY, f"{name}: {dotted} is not in the study-file reference"


def test_every_study_schema_field_and_parameter_is_documented():
    for f in study_module.FIELDS + study_module.PARAMETERS + study_module.DISTRIBUTION_FIELDS:
        row = {**STUDY, **STUDY_NAMES}[f.name]
        assert f.meaning and row[1]
        assert row[2] == file_reference._cell(f.unit)
        assert row[4] == file_reference._cell(f.default_text)
    page = PAGES["study_file.md"]
    for section, fields in SCHEMA.items():
        for key in fields:
            assert f"`{section}.{key}`" in page
    assert set(study_module.SCENARIO_PARAMETERS) | set(study_module.DISTRIBUTIONS) <= set(STUDY_NAMES)


def _study() -> dict:
    return {
        "description": "one point",
        "part": [{"scenario": "car_steps", "monte_carlo": {"samples": 1, "draw": {"payload_kg": {"choice": [0]}}}}],
    }


@pytest.mark.parametrize("table", ["", "part", "part.monte_carlo"])
def test_the_study_loader_accepts_exactly_the_documented_keys(table):
    raw = _study()
    target = {"": raw, "part": raw["part"][0], "part.monte_carlo": raw["part"][0]["monte_carlo"]}[table]
    target[UNKNOWN] = 1.0
    with pytest.raises(StudyFileError) as info:
        parse_study(copy.deepcopy(raw), study_path("payload_grade"))
    assert _allowed_keys(info.value) == _documented(STUDY, table)


def test_an_undocumented_parameter_is_rejected():
    raw = _study()
    raw["part"][0]["grid"] = {UNKNOWN: [1.0]}
    with pytest.raises(StudyFileError, match="unknown parameter"):
        parse_study(raw, study_path("payload_grade"))


# --- the extension ---------------------------------------------------------------------------------


def test_the_extension_writes_the_pages(tmp_path):
    class App:
        srcdir = str(tmp_path)
        handlers = {}

        def connect(self, event, handler):
            self.handlers[event] = handler

    app = App()
    assert file_reference.setup(app)["parallel_read_safe"]
    app.handlers["builder-inited"](app)
    for name, text in PAGES.items():
        assert (tmp_path / "reference" / name).read_text(encoding="utf-8") == text


def test_every_route_field_is_documented_and_an_undocumented_key_is_rejected():
    from speedmpc.scenarios import routes
    from speedmpc.scenarios.errors import RouteFileError

    documented = ROWS["route_file.md"]
    for f in routes.FIELDS:
        assert documented[f.name][3] == file_reference._cell(f.allowed_text)
        assert documented[f.name][4] == file_reference._cell(f.default_text)
    for name in routes.bundled_route_names():
        raw = tomllib.loads(routes.route_path(name).read_text(encoding="utf-8"))
        assert set(raw) <= set(documented), name
    with pytest.raises(RouteFileError, match=UNKNOWN):
        routes.parse_route({"description": "d", "source": "s", "grade": [[0, 0], [1, 0]], UNKNOWN: 1})
