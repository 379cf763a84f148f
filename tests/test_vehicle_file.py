"""Vehicle files: the bundled vehicles load correctly, and every bad file raises a clear error."""

import json
import math
import re
import tomllib
from dataclasses import replace
from pathlib import Path

import pytest

from speedmpc.models.errors import VehicleFileError
from speedmpc.models.vehicle_file import SCHEMA, bundled_vehicle_names, load_vehicle, vehicle_path

RAD_PER_RPM = 2.0 * math.pi / 60.0
VEHICLES = Path(__file__).resolve().parent.parent / "models" / "vehicles"
DROP = object()  # marks a key to delete in `changed`


def _raw(name):
    return tomllib.loads((VEHICLES / f"{name}.toml").read_text(encoding="utf-8"))


# ---------------------------------------------------------------- a tiny TOML emitter


def _key(key):
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key, ensure_ascii=False)


def _value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)  # 'inf' and 'nan' are valid TOML floats
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # JSON string escapes are valid TOML basic strings
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot emit {v!r}")


def emit(doc):
    """TOML text of a vehicle-file dict: top-level scalars, then one [section] per table."""
    lines = [f"{_key(k)} = {_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for section, table in doc.items():
        if isinstance(table, dict):
            lines += ["", f"[{_key(section)}]"] + [f"{_key(k)} = {_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- edits (text -> text)


def changed(*pairs):
    """Edit that sets (or, with DROP, deletes) dotted keys of the parsed file and re-emits it."""

    def edit(text):
        doc = tomllib.loads(text)
        for dotted, value in pairs:
            *parents, last = dotted.split(".")
            table = doc
            for part in parents:
                table = table[part]
            if value is DROP:
                del table[last]
            else:
                table[last] = value
        return emit(doc)

    return edit


def replaced(old, new):
    """Edit of the raw text; `old` must occur exactly once."""

    def edit(text):
        assert text.count(old) == 1, f"{old!r} occurs {text.count(old)} times"
        return text.replace(old, new)

    return edit


def case(base, edit, field, allowed, marks=(), id=None):
    return pytest.param(base, edit, field, allowed, marks=marks, id=id)


TRUCK_SPEEDS = [600, 700, 800, 900, 1000, 1013, 1100, 1200, 1314, 1521, 1600, 1700, 1800, 1900, 2000, 2100, 2214]
TRUCK_TORQUES = [1013, 1432, 1851, 2270, 2689, 2768, 2769, 2770, 2770, 2768, 2632, 2477, 2340, 2000, 1400, 700, 0]
CAR_RATIOS = [5.250, 3.029, 1.950, 1.457, 1.221, 1.000, 0.809, 0.673]
CONVERTER = _raw("car")["launch"]  # speed_ratio / torque_ratio entries of a torque-converter vehicle


def _entry(value, unit="-"):
    return {"value": value, "unit": unit, "basis": "assumed", "source": "test"}


BAD_FILES = [
    # file level
    case(
        "truck",
        replaced("mass = { value = 7485.0,", "mass = { value = 7485.0,,"),
        "",
        "not valid TOML",
        id="malformed-toml",
    ),
    case("truck", None, "", "file not found", id="missing-file"),
    case("truck", changed(("fuel", DROP)), "fuel", "missing or not a table", id="missing-section"),
    case("car", changed(("body", 5)), "body", "missing or not a table", id="section-not-a-table"),
    case("truck", changed(("colour", "red")), "colour", "unknown key", id="unknown-top-level-key"),
    case("truck", changed(("name", DROP)), "name", "non-empty string", id="missing-name"),
    # entry structure
    case("truck", replaced("\nmass = {", "\nmas = {"), "body.mas", "unknown key", id="misspelt-field"),
    case("car", changed(("engine.idle_speed", DROP)), "engine.idle_speed", "is required", id="missing-field"),
    case("truck", changed(("body.mass.note", "x")), "body.mass.note", "unknown key", id="unknown-entry-key"),
    case("truck", changed(("body.mass", 7485.0)), "body.mass", "must be a table", id="bare-number-not-table"),
    case("truck", changed(("body.mass.value", DROP)), "body.mass.value", "is required", id="missing-value"),
    case(
        "car",
        changed(("body.frontal_area.source", DROP)),
        "body.frontal_area.source",
        "is required",
        id="missing-source",
    ),
    case(
        "truck", changed(("engine.idle_speed.source", "  ")), "engine.idle_speed.source", "non-empty", id="empty-source"
    ),
    case("truck", changed(("body.mass.basis", "guessed")), "body.mass.basis", "must be one of", id="unknown-basis"),
    case("truck", changed(("body.mass.unit", "t")), "body.mass.unit", "must be 'kg'", id="wrong-unit"),
    case(
        "truck",
        changed(("engine.cutoff_speed.unit", "rad/s")),
        "engine.cutoff_speed.unit",
        "must be 'rpm'",
        id="rad/s-for-rpm",
    ),
    case(
        "car",
        changed(("driveline.final_drive.unit", DROP)),
        "driveline.final_drive.unit",
        "must be '-'",
        id="missing-unit",
    ),
    # value types
    case("truck", changed(("body.mass.value", "7485")), "body.mass", "finite number", id="string-for-number"),
    case(
        "car",
        changed(("tyres.friction_coefficient.value", True)),
        "tyres.friction_coefficient",
        "finite number",
        id="bool-for-number",
    ),
    case(
        "truck",
        changed(("brakes.max_force.value", [1.0, 2.0])),
        "brakes.max_force",
        "finite number",
        id="list-for-scalar",
    ),
    case("car", changed(("fuel.density.value", math.nan)), "fuel.density", "finite number", id="nan"),
    case(
        "truck",
        changed(("driveline.gear_ratios.value", 11.73)),
        "driveline.gear_ratios",
        "list of finite numbers",
        id="scalar-for-list",
    ),
    case("truck", changed(("launch.start_gear.value", 2.0)), "launch.start_gear", "integer", id="float-start-gear"),
    case(
        "truck",
        changed(("tyres.driven_axle.value", "middle")),
        "tyres.driven_axle",
        "must be one of",
        id="bad-driven-axle",
    ),
    case("car", changed(("launch.device.value", "cvt")), "launch.device", "must be one of", id="bad-launch-device"),
    # single-field limits
    case("truck", changed(("body.mass.value", 0.0)), "body.mass", "must lie in [50, 200000]", id="zero-mass"),
    case("car", changed(("body.mass.value", -1645.0)), "body.mass", "must lie in [50, 200000]", id="negative-mass"),
    case("car", changed(("tyres.radius.value", 0.0)), "tyres.radius", "must lie in [0.1, 2]", id="zero-radius"),
    case("truck", changed(("driveline.efficiency.value", 0.0)), "driveline.efficiency", "[0.5, 1]", id="efficiency-0"),
    case("car", changed(("driveline.efficiency.value", 1.2)), "driveline.efficiency", "[0.5, 1]", id="efficiency-1.2"),
    case(
        "truck",
        changed(("engine.curve_speeds.value", [600, 800, 700] + TRUCK_SPEEDS[3:])),
        "engine.curve_speeds",
        "strictly increasing",
        id="rpm-not-increasing",
    ),
    case(
        "car",
        changed(("engine.curve_torques.value", [300, 250, 0])),
        "engine.curve_torques",
        "at least 4",
        id="three-torque-points",
    ),
    case(
        "truck",
        changed(("engine.curve_torques.value", [-5] + TRUCK_TORQUES[1:])),
        "engine.curve_torques",
        ">= 0",
        id="negative-torque",
    ),
    case(
        "car",
        changed(("driveline.gear_ratios.value", [5.25, 3.029, 3.5] + CAR_RATIOS[3:])),
        "driveline.gear_ratios",
        "strictly decreasing",
        id="ratios-not-decreasing",
    ),
    case(
        "truck",
        changed(("shifting.upshift_speed.value", [1850, 1100])),
        "shifting.upshift_speed",
        "not decreasing",
        id="upshift-decreasing-with-throttle",
    ),
    # provenance rules
    case(
        "truck",
        changed(("body.mass.basis", "calibrated")),
        "body.mass.range",
        "documented physical range",
        id="calibrated-without-range",
    ),
    case(
        "truck",
        changed(("shifting.shift_duration.value", 1.2)),
        "shifting.shift_duration",
        "inside its documented range",
        id="value-outside-range",
    ),
    case(
        "car",
        changed(("shifting.shift_duration.range", [0.4, 0.2])),
        "shifting.shift_duration.range",
        "low <= high",
        id="reversed-range",
    ),
    case(
        "truck",
        changed(("body.mass.thesis_value", 7000.0)),
        "body.mass.thesis_value",
        "not allowed with basis = 'thesis'",
        id="thesis-value-on-a-thesis-value",
    ),
    case(
        "truck",
        changed(("body.rolling_coefficient.thesis_value", "high")),
        "body.rolling_coefficient.thesis_value",
        "a finite number",
        id="thesis-value-of-the-wrong-kind",
    ),
    case(
        "car",
        changed(("driveline.final_drive.value", [2.77, 3.1])),
        "driveline.final_drive",
        "one per gear (8 numbers",
        id="final-drives-not-one-per-gear",
    ),
    case(
        "car",
        changed(("driveline.final_drive.value", [2.77] * 7 + [40.0])),
        "driveline.final_drive",
        "must lie in [0.5, 20]",
        id="final-drive-out-of-range",
    ),
    case(
        "car",
        changed(("tyres.undriven_inertia_fraction", {"value": 0.5, "unit": "-", "basis": "assumed", "source": "x"})),
        "tyres.undriven_inertia_fraction",
        "must be 0 when driven_axle = 'all'",
        id="undriven-inertia-with-awd",
    ),
    case(
        "truck",
        changed(("tyres.undriven_inertia_fraction.value", 1.5)),
        "tyres.undriven_inertia_fraction",
        "[0, 1]",
        id="undriven-inertia-fraction-above-one",
    ),
    # cross-field consistency
    case(
        "truck",
        changed(("engine.idle_speed.value", 2300)),
        "engine.idle_speed",
        "below engine.cutoff_speed",
        id="idle-above-cutoff",
    ),
    case(
        "truck",
        changed(("engine.curve_torques.value", TRUCK_TORQUES[:5] + TRUCK_TORQUES[6:])),
        "engine.curve_torques",
        "as many points as engine.curve_speeds",
        id="speed-torque-length-mismatch",
    ),
    case(
        "truck",
        changed(("engine.curve_torques.value", TRUCK_TORQUES[:-1] + [100])),
        "engine.curve_torques",
        "must be 0 N m",
        id="last-torque-not-zero",
    ),
    case(
        "truck",
        changed(("engine.cutoff_speed.value", 2300)),
        "engine.curve_speeds",
        "last point must be at engine.cutoff_speed",
        id="last-speed-not-cutoff",
    ),
    case(
        "car",
        changed(("launch.launch_speed.value", 7000)),
        "launch.launch_speed",
        "between idle and cut-off",
        id="launch-above-cutoff",
    ),
    case(
        "truck",
        changed(("launch.start_gear.value", 13)),
        "launch.start_gear",
        "at most the number of gears (12)",
        id="start-gear-too-high",
    ),
    case(
        "truck",
        changed(("launch.speed_ratio", CONVERTER["speed_ratio"]), ("launch.torque_ratio", CONVERTER["torque_ratio"])),
        "launch.speed_ratio",
        "only allowed with device = 'torque_converter'",
        id="converter-data-on-clutch",
    ),
    case(
        "car",
        changed(("launch.torque_ratio.value", CONVERTER["torque_ratio"]["value"][:-1])),
        "launch.torque_ratio",
        "as many numbers as launch.speed_ratio",
        id="converter-lists-differ",
    ),
    case(
        "car",
        changed(("shifting.upshift_speed.value", [1800, 6600])),
        "shifting.upshift_speed",
        "must not exceed the cut-off",
        id="upshift-above-cutoff",
    ),
    case(
        "truck",
        changed(("shifting.downshift_speed.value", [500, 1350])),
        "shifting.downshift_speed",
        "must not be below idle",
        id="downshift-below-idle",
    ),
    case(
        "truck",
        changed(("shifting.downshift_speed.value", [800, 1450])),
        "shifting.downshift_speed",
        "cannot chatter",
        id="downshift-too-close-to-upshift",
    ),
    case(
        "car",
        changed(("tyres.driven_load_fraction.value", 0.6)),
        "tyres.driven_load_fraction",
        "must be 1 when driven_axle = 'all'",
        id="awd-load-fraction-not-1",
    ),
    case(
        "truck",
        changed(("launch.torque_ratio", CONVERTER["torque_ratio"])),
        "launch.torque_ratio",
        "only allowed",
        id="torque-ratio-alone-on-clutch",
    ),
    case(
        "car",
        changed(("launch.speed_ratio", DROP)),
        "launch.speed_ratio",
        "is required with device",
        id="converter-without-speed-ratio",
    ),
    case("truck", changed(("body.mass.value", 10**400)), "body.mass", "finite number", id="huge-integer"),
    case(
        "truck",
        changed(("shifting.upshift_speed.value", [500, 1850])),
        "shifting.upshift_speed",
        "above idle",
        id="upshift-below-idle",
    ),
    case(
        "truck",
        changed(("tyres.driven_axle.unit", "-")),
        "tyres.driven_axle.unit",
        "takes no unit",
        id="unit-on-text-field",
    ),
    case(
        "truck",
        changed(("driveline.gear_ratios.range", [0.5, 12.0])),
        "driveline.gear_ratios.range",
        "only allowed on a single number",
        id="range-on-a-list",
    ),
]


@pytest.mark.parametrize(("base", "edit", "field", "allowed"), BAD_FILES)
def test_bad_vehicle_file_raises_error_naming_path_field_value_and_rule(base, edit, field, allowed, tmp_path):
    path = tmp_path / f"bad_{base}.toml"
    if edit is not None:
        path.write_text(edit((VEHICLES / f"{base}.toml").read_text(encoding="utf-8")), encoding="utf-8")
    with pytest.raises(VehicleFileError) as info:
        load_vehicle(path)
    err, message = info.value, str(info.value)
    assert err.field == field
    assert err.path == str(path)
    assert str(path) in message
    assert (f"field '{field}'" if field else "file") in message
    shown = "missing" if err.value is None else repr(err.value)
    assert shown[:100] in message
    assert allowed in message


def test_emitter_round_trips_every_bundled_file(tmp_path):
    for name in bundled_vehicle_names():
        raw = _raw(name)
        assert tomllib.loads(emit(raw)) == raw
        path = tmp_path / f"{name}.toml"
        path.write_text(emit(raw), encoding="utf-8")
        copy, bundled = load_vehicle(path), load_vehicle(name)
        assert replace(copy, source_file=bundled.source_file) == bundled
        assert copy.provenance == bundled.provenance


def test_bad_file_cases_are_many_and_distinct():
    ids = [p.id for p in BAD_FILES]
    assert len(ids) >= 25 and len(set(ids)) == len(ids)


# ---------------------------------------------------------------- bundled vehicles


@pytest.mark.parametrize("name", bundled_vehicle_names())
def test_bundled_vehicle_loads_with_a_source_for_every_field(name):
    params = load_vehicle(name)
    raw = _raw(name)
    assert params.source_file == str(vehicle_path(name))
    in_file = {f"{section}.{key}" for section in SCHEMA for key in raw[section]}
    required = {
        f"{section}.{key}" for section, fields in SCHEMA.items() for key, spec in fields.items() if spec.required
    }
    assert required <= in_file
    assert set(params.provenance) == in_file
    for dotted, prov in params.provenance.items():
        assert isinstance(prov.source, str) and prov.source.strip(), dotted


def test_bundled_vehicle_names_include_the_shipped_files():
    assert {"car", "car_thesis_engine", "truck"} <= set(bundled_vehicle_names())


@pytest.mark.parametrize("name", bundled_vehicle_names())
def test_engine_speeds_are_converted_from_rpm_to_rad_per_s(name):
    params, raw = load_vehicle(name), _raw(name)
    for section, fields in SCHEMA.items():
        for key, spec in fields.items():
            if spec.unit != "rpm" or key not in raw[section]:  # an optional field the file leaves out
                continue
            file_value = raw[section][key]["value"]
            loaded = getattr(getattr(params, section), key)
            expected = (
                [x * RAD_PER_RPM for x in file_value] if isinstance(file_value, list) else file_value * RAD_PER_RPM
            )
            assert loaded == pytest.approx(expected, rel=1e-9), f"{section}.{key}"


def test_truck_cutoff_is_2214_rpm_in_rad_per_s():
    cutoff = load_vehicle("truck").engine.cutoff_speed
    assert math.isclose(cutoff, 231.84953783492674, rel_tol=1e-9)
    assert math.isclose(cutoff, 2214 * 2 * math.pi / 60, rel_tol=1e-9)


@pytest.mark.parametrize(
    ("name", "width_mm", "aspect", "rim_inch", "radius_m"),
    [("car", 235, 40, 18, 0.30969), ("truck", 315, 80, 22.5, 0.51624)],
    ids=["car-P235/40R18", "truck-315/80R22.5"],
)
def test_tyre_radius_is_the_static_loaded_radius_of_the_tyre_size(name, width_mm, aspect, rim_inch, radius_m):
    slr = 0.96 * (aspect * width_mm / 100 + rim_inch * 25.4 / 2) / 1000
    assert slr == pytest.approx(radius_m, abs=1e-5)
    assert load_vehicle(name).tyres.radius == pytest.approx(slr, abs=1e-5)


# ---------------------------------------------------------------- a user's minimal vehicle file


def _minimal_user_file(tmp_path, base="truck", **edits):
    """A bundled file with only the keys a user needs, every `basis` of its own (no thesis value)."""
    doc = _raw(base)
    doc.pop("calibration", None)
    for table in doc.values():
        if isinstance(table, dict):
            for entry in table.values():
                entry.pop("thesis_value", None)
                entry.pop("range", None)
                if entry.get("basis") in ("thesis", "calibrated"):
                    entry["basis"] = "physical"
    del doc["engine"]["reconstructed_from_speed"]
    doc["tyres"].pop("undriven_inertia_fraction", None)
    for dotted, value in edits.items():
        section, key = dotted.split("__")
        doc[section][key] = value
    path = tmp_path / "user.toml"
    path.write_text(emit(doc), encoding="utf-8")
    return path


def test_physical_basis_needs_no_thesis_value_and_optional_fields_default(tmp_path):
    p = load_vehicle(_minimal_user_file(tmp_path))
    assert p.provenance["body.rolling_coefficient"].basis == "physical"
    assert p.provenance["body.rolling_coefficient"].thesis_value is None
    assert all(v.basis != "thesis" for v in p.provenance.values())
    assert p.engine.reconstructed_from_speed is None
    assert "engine.reconstructed_from_speed" not in p.provenance
    # without the field a one-driven-axle vehicle has half its wheel inertia undriven
    assert p.tyres.undriven_inertia_fraction is None
    assert p.tyres.undriven_inertia_share == 0.5


def test_every_basis_is_accepted_without_further_keys_except_calibrated(tmp_path):
    for basis in ("datasheet", "physical", "assumed", "reconstructed", "derived", "thesis"):
        entry = {"value": 7485.0, "unit": "kg", "basis": basis, "source": "x"}
        assert load_vehicle(_minimal_user_file(tmp_path, body__mass=entry)).body.mass == 7485.0
    entry = {"value": 7485.0, "unit": "kg", "basis": "calibrated", "source": "x"}
    with pytest.raises(VehicleFileError, match="documented physical range"):
        load_vehicle(_minimal_user_file(tmp_path, body__mass=entry))


def test_physical_value_may_record_the_thesis_value_it_replaces(tmp_path):
    entry = {"value": 0.0065, "unit": "-", "basis": "physical", "source": "x", "thesis_value": 0.06}
    p = load_vehicle(_minimal_user_file(tmp_path, body__rolling_coefficient=entry))
    assert p.provenance["body.rolling_coefficient"].thesis_value == 0.06


DUAL_FINAL_DRIVES = [2.77] * 6 + [2.5, 2.5]
"""Two final drives: gears 7 and 8 on a second output shaft with a taller final drive."""


def test_final_drive_per_gear_is_loaded_and_multiplied_per_gear(tmp_path):
    entry = {"value": DUAL_FINAL_DRIVES, "unit": "-", "basis": "datasheet", "source": "x"}
    p = load_vehicle(_minimal_user_file(tmp_path, "car", driveline__final_drive=entry))
    ratios, drives = p.driveline.gear_ratios, DUAL_FINAL_DRIVES
    assert p.driveline.final_drives == tuple(drives)
    assert p.driveline.overall_ratios == pytest.approx([g * f for g, f in zip(ratios, drives)], rel=1e-15)
    single = load_vehicle("car").driveline
    assert single.final_drives == (2.77,) * 8
    assert single.overall_ratios == tuple(g * 2.77 for g in single.gear_ratios)
