"""Route files: the bundled routes as designed, elevation and grade exact, bad files one clear line."""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad

from speedmpc.models.constants import KMH
from speedmpc.mpc.cli import main
from speedmpc.scenarios.errors import RouteFileError
from speedmpc.scenarios.route_design import BUNDLED, LEVEL_END, route_file_text
from speedmpc.scenarios.routes import bundled_route_names, load_route, parse_route
from speedmpc.scenarios.scenario import parse_scenario


def test_the_bundled_routes_are_exactly_what_their_design_writes():
    assert bundled_route_names() == sorted(BUNDLED)
    for name, design in BUNDLED.items():
        shipped = (resources.files("speedmpc.scenarios") / "routes" / f"{name}.toml").read_text(encoding="utf-8")
        assert shipped == route_file_text(name, design), name


@pytest.mark.parametrize("name", sorted(BUNDLED))
def test_a_bundled_route_has_its_length_grades_within_5_percent_and_level_ends(name):
    route = load_route(name)
    design = BUNDLED[name]
    assert route.length == design.length
    percent = np.tan(route.grade) * 100.0
    assert np.max(np.abs(percent)) <= 5.0
    assert np.max(np.abs(percent)) >= 0.9 * design.grade_range[1]
    ends = np.linspace(0.0, LEVEL_END - 300.0, 50)
    assert np.all(route.grade_at(ends) == 0.0) and np.all(route.grade_at(route.length - ends) == 0.0)
    assert "constructed, not surveyed" in route.source


def test_the_elevation_of_a_grade_profile_is_its_integral():
    route = load_route("truck_hilly_highway")
    for position in (0.0, 1234.5, 9999.0, 17000.0, route.length):
        gained, _ = quad(lambda s: math.sin(route.grade_at(s)), 0.0, position, points=route.distance, limit=400)
        assert route.elevation_at(position) == pytest.approx(route.elevation[0] + gained, abs=1e-9)


def test_an_elevation_profile_gives_each_segment_its_grade():
    raw = {
        "description": "d",
        "source": "s",
        "elevation": [[0, 10.0], [100, 12.0], [300, 8.0], [400, 8.0]],
        "speed_limit": [[0, 80], [250, 50]],
    }
    route = parse_route(raw)
    # away from the 1 m steps at the breakpoints, each segment rises as the file says
    assert route.mean_grade(0.0, 99.0) == pytest.approx(math.asin(0.02), rel=1e-12)
    assert route.mean_grade(101.0, 299.0) == pytest.approx(math.asin(-0.02), rel=1e-12)
    assert route.mean_grade(301.0, 400.0) == pytest.approx(0.0, abs=1e-15)
    assert route.elevation_at([0.0, 99.0, 101.0, 299.0]) == pytest.approx([10.0, 11.98, 11.98, 8.02], abs=1e-12)
    # the steps round the corners by at most a quarter of the step times the change of grade
    assert route.elevation_at([100.0, 300.0, 400.0]) == pytest.approx([12.0, 8.0, 8.0], abs=0.25 * 0.04 + 1e-12)
    assert route.grade_at(50.0) == pytest.approx(math.asin(0.02))
    assert route.limit_at([0.0, 249.0, 260.0]) == pytest.approx([80 * KMH, 80 * KMH, 50 * KMH])


def test_a_scenario_drives_a_route_with_its_grade_and_limits(tmp_path):
    (tmp_path / "road.toml").write_text(
        'description = "d"\nsource = "s"\ngrade = [[0, 0], [500, 4], [900, 4]]\nspeed_limit = [[0, 70]]\n',
        encoding="utf-8",
    )
    raw = {
        "description": "d",
        "vehicle": "car",
        "duration": 10.0,
        "reference": {"speed_kmh": 60.0},
        "road": {"route": "road.toml"},
        "controllers": {"pi": {}},
    }
    scenario = parse_scenario(raw, tmp_path / "s.toml")
    assert scenario.case.grade(700.0) == pytest.approx(math.atan(0.04))
    assert scenario.case.speed_limit(100.0) == pytest.approx(70 * KMH)
    raw["speed_limit"] = {"zones": [[0, 50]]}
    assert parse_scenario(raw, tmp_path / "s.toml").case.speed_limit(100.0) == pytest.approx(50 * KMH)


GOOD = {"description": "d", "source": "s", "grade": [[0, 0.0], [1000, 2.0]]}
BAD = [
    ({"extra": 1}, "extra", "unknown key"),
    ({"grade": None}, "grade", "exactly one of"),
    ({"elevation": [[0, 1.0], [10, 2.0]]}, "grade", "exactly one of"),
    ({"grade": [[5, 0.0], [1000, 2.0]]}, "grade[0]", "the first distance must be 0 m"),
    ({"grade": [[0, 0.0], [0, 2.0]]}, "grade[1]", "strictly increasing"),
    ({"grade": [[0, 0.0], [1000, 31.0]]}, "grade[1]", "grade % must lie in [-30, 30]"),
    ({"grade": [[0, 0.0]]}, "grade", "at least 2 breakpoints"),
    ({"grade": [[0, "a"], [10, 1]]}, "grade[0]", "pair of finite numbers"),
    ({"description": ""}, "description", "non-empty string"),
    ({"speed_limit": [[0, 0.5]]}, "speed_limit[0]", "limit km/h must lie in [1, 300]"),
    ({"speed_limit": [[10, 50]]}, "speed_limit[0]", "the first distance must be 0 m"),
    ({"start_elevation_m": 1e5}, "start_elevation_m", "must lie in [-500, 9000]"),
]


@pytest.mark.parametrize(("change", "field", "allowed"), BAD, ids=[b[1] + ":" + b[2][:12] for b in BAD])
def test_a_malformed_route_gets_one_line_naming_the_field(change, field, allowed):
    raw = {**GOOD, **change}
    raw = {k: v for k, v in raw.items() if v is not None}
    with pytest.raises(RouteFileError) as caught:
        parse_route(raw, "road.toml")
    message = str(caught.value)
    assert caught.value.field == field and allowed in message
    assert message.startswith("route file 'road.toml': field") and "\n" not in message


def test_a_too_steep_elevation_segment_is_named():
    raw = {"description": "d", "source": "s", "elevation": [[0, 0.0], [100, 1.0], [110, 5.0]]}
    with pytest.raises(RouteFileError, match=r"field 'elevation\[2\]'.*rises \+40\.0 m per 100 m"):
        parse_route(raw, "road.toml")
    raw = {"description": "d", "source": "s", "elevation": [[0, 0.0], [100, 1.0]], "start_elevation_m": 3.0}
    with pytest.raises(RouteFileError, match="only with 'grade'"):
        parse_route(raw, "road.toml")


def test_a_scenario_naming_a_bad_route_ends_in_one_line(tmp_path, capsys):
    (tmp_path / "road.toml").write_text('description = "d"\nsource = "s"\ngrade = [[0, 0]]\n', encoding="utf-8")
    scenario = tmp_path / "s.toml"
    scenario.write_text(
        'description = "d"\nvehicle = "car"\nduration = 5.0\n[reference]\nspeed_kmh = 50.0\n'
        '[road]\nroute = "road.toml"\n[controllers.pi]\n',
        encoding="utf-8",
    )
    assert main(["run", str(scenario), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "field 'road.route'" in err and "at least 2 breakpoints" in err
    assert not (tmp_path / "out").exists()
    scenario.write_text(scenario.read_text().replace("road.toml", "no_such_route"), encoding="utf-8")
    assert main(["run", str(scenario), "--out", str(tmp_path / "out")]) == 2
    assert "no bundled route of that name" in capsys.readouterr().err


def test_a_route_file_that_is_not_toml_is_named(tmp_path):
    bad = Path(tmp_path / "road.toml")
    bad.write_text("grade = [[0, 0]\n", encoding="utf-8")
    with pytest.raises(RouteFileError, match="is not valid TOML"):
        load_route(bad)
