"""Route files (TOML): a road's grade or elevation over distance, and its speed limits.

A route is what an eco-driving study drives over and what a scenario can name in
``[road] route = "..."``. Grades are percent, elevations metres, speed limits km/h in the
file; a loaded :class:`Route` is SI. Either the grade or the elevation is given, as
breakpoints linear in between (a grade linear in distance is the parabolic vertical curve
highways are built with; an elevation linear in distance is what a survey or a map gives)::

    description = "Rolling motorway, 30 km, grades within +-2 %"
    source = "constructed by speedmpc.scenarios.route_design (seed 3); not a surveyed road"
    start_elevation_m = 120.0
    grade = [[0, 0.0], [450, 0.0], [530, 1.6], ...]        # [distance m, grade %]
    # elevation = [[0, 120.0], [50, 120.4], ...]           # or [distance m, elevation m]
    speed_limit = [[0, 90], [12000, 70], [13500, 90]]     # optional: each limit from its distance on

Every key is defined once, in :data:`FIELDS`; every problem raises :class:`RouteFileError`
(:mod:`speedmpc.scenarios.errors`) naming the file, the field, the value and what is allowed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from speedmpc.models.constants import KMH
from speedmpc.models.files import bundled_names, bundled_or_given_path, read_toml
from speedmpc.models.simulate import Profile
from speedmpc.models.vehicle_file import FieldDoc, table_keys
from speedmpc.scenarios.errors import RouteFileError
from speedmpc.scenarios.reader import FileReader

MAX_ROUTE_LENGTH = 1e7
"""Longest route [m] (10 000 km), as for a scenario's road."""
MAX_GRADE_PCT = 30.0
"""Steepest grade [%] a route may have, as for a scenario's road."""
ELEVATION_STEP_WIDTH = 1.0
"""Length [m] over which the grade changes at a breakpoint of an elevation profile (at most a tenth of a segment)."""

FIELDS = (
    FieldDoc("description", "One line on what the route is.", kind="text", allowed="non-empty string"),
    FieldDoc(
        "source",
        "Where the profile comes from: the survey or map, or how it was constructed.",
        kind="text",
        allowed="non-empty string",
    ),
    FieldDoc(
        "grade",
        "Grade breakpoints `[[distance, grade], ...]` from distance 0, linear in between.",
        kind="pairs",
        unit="m, %",
        allowed=f"distance from 0, strictly increasing, at most {MAX_ROUTE_LENGTH:g} m; grade in "
        f"[-{MAX_GRADE_PCT:g}, {MAX_GRADE_PCT:g}] %; exactly one of `grade` and `elevation`",
        required=False,
    ),
    FieldDoc(
        "elevation",
        "Elevation breakpoints `[[distance, elevation], ...]` from distance 0, linear in between.",
        kind="pairs",
        unit="m, m",
        allowed=f"distance from 0, strictly increasing, at most {MAX_ROUTE_LENGTH:g} m; elevation in "
        f"[-500, 9000] m; no segment steeper than {MAX_GRADE_PCT:g} %; exactly one of `grade` and `elevation`",
        required=False,
    ),
    FieldDoc(
        "start_elevation_m",
        "Elevation at distance 0 of a route given by its grade (for the figures).",
        unit="m",
        required=False,
        default=0.0,
        low=-500.0,
        high=9000.0,
    ),
    FieldDoc(
        "speed_limit",
        "Speed-limit zones `[[distance, limit], ...]`: each limit holds from its distance on.",
        kind="pairs",
        unit="m, km/h",
        allowed="the first distance 0, strictly increasing; limit in [1, 300] km/h",
        required=False,
        default_note="none: no limit",
    ),
)
"""Every key of a route file."""
FIELD_BY_NAME = {f.name: f for f in FIELDS}


@dataclass(frozen=True)
class Route:
    """A road over distance (SI units).

    Attributes
    ----------
    name, description, source : str
    distance : numpy.ndarray
        Breakpoints [m] from 0 to the route's length.
    grade : numpy.ndarray
        Grade angle [rad] at ``distance``, linear in between.
    elevation : numpy.ndarray
        Elevation [m] at ``distance``.
    speed_limit : Profile or None
        Speed limit [m/s] over distance (steps), ``None`` for none.
    path : str
        The file read.
    """

    name: str
    description: str
    source: str
    distance: np.ndarray
    grade: np.ndarray
    elevation: np.ndarray
    speed_limit: Profile | None = None
    path: str = ""

    @property
    def length(self) -> float:
        """Length of the route [m]."""
        return float(self.distance[-1])

    def grade_profile(self) -> Profile:
        """The grade [rad] over distance as a scenario's road profile."""
        return Profile(tuple(self.distance.tolist()), tuple(self.grade.tolist()))

    def grade_at(self, position) -> np.ndarray:
        """Grade angle [rad] at positions [m] (held beyond the ends)."""
        return np.interp(position, self.distance, self.grade)

    def elevation_at(self, position) -> np.ndarray:
        """Elevation [m] at positions [m] inside the route: ``∫ sin(grade) ds`` along the road, exact."""
        position = np.clip(np.asarray(position, dtype=float), 0.0, self.length)
        index = np.clip(np.searchsorted(self.distance, position, side="right") - 1, 0, len(self.distance) - 2)
        return self.elevation[index] + _rise(self.distance, self.grade, index, position - self.distance[index])

    def mean_grade(self, start, end) -> np.ndarray:
        """Mean grade angle [rad] between positions ``start`` and ``end`` [m]: ``asin`` of the rise over the length.

        The grade force ``m g sin(grade)`` averaged over the stretch is ``m g`` times the rise over the length.
        """
        start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
        return np.arcsin((self.elevation_at(end) - self.elevation_at(start)) / (end - start))

    def limit_at(self, position) -> np.ndarray:
        """Speed limit [m/s] at positions [m]; ``inf`` where the route has none."""
        if self.speed_limit is None:
            return np.full(np.shape(position), math.inf)
        return self.speed_limit(position)


def road_route(grade: Profile, length: float, speed_limit: Profile | None = None, name: str = "road") -> Route:
    """A scenario's road as a :class:`Route` from 0 to ``length`` [m]: its grade profile (by position), its limits.

    Parameters
    ----------
    grade : Profile
        Grade angle [rad] over position [m] (held beyond its ends).
    length : float
        Where the route ends [m].
    speed_limit : Profile, optional
        Speed limit [m/s] over position [m].
    name : str
    """
    inside = [x for x in grade.x if 0.0 < x < length]
    distance = np.array([0.0, *inside, float(length)])
    angles = np.asarray(grade(distance), dtype=float)
    index = np.arange(len(distance) - 1)
    elevation = np.concatenate([[0.0], np.cumsum(_rise(distance, angles, index, np.diff(distance)))])
    return Route(name, "a scenario's road", "the scenario's grade profile", distance, angles, elevation, speed_limit)


def bundled_route_names() -> list[str]:
    """Names of the route files shipped with speedmpc."""
    return bundled_names("speedmpc.scenarios", "routes")


def route_path(name_or_path: str | Path) -> Path:
    """Path of a bundled route name, or the given path.

    Raises
    ------
    RouteFileError
        If it is neither an existing file nor a bundled name.
    """
    return bundled_or_given_path(name_or_path, "speedmpc.scenarios", "routes", RouteFileError, "route")


def load_route(name_or_path: str | Path) -> Route:
    """Load and validate a route by bundled name or path.

    Raises
    ------
    RouteFileError
        Naming the file, the field, the value and what is allowed.
    """
    path = route_path(name_or_path)
    return parse_route(read_toml(path, RouteFileError), path)


def parse_route(raw: dict, path: str | Path = "<memory>") -> Route:
    """Validate a parsed route file (see the module docstring) and return the :class:`Route`."""
    r = FileReader(path, RouteFileError, FIELD_BY_NAME)
    keys = table_keys(FIELDS)
    for key in raw:
        if key not in keys:
            r.fail(key, raw[key], f"unknown key; allowed: {sorted(keys)}")
    description = r.text(raw, "description")
    source = r.text(raw, "source")
    given = [k for k in ("grade", "elevation") if k in raw]
    if len(given) != 1:
        r.fail("grade", None if not given else given, "give exactly one of 'grade' and 'elevation'")
    if given[0] == "grade":
        points = r.pairs(
            raw, "grade", "distance m", "grade %", y_low=-MAX_GRADE_PCT, y_high=MAX_GRADE_PCT, **_DISTANCES
        )
        _starts_at_zero(r, "grade", points)
        distance = np.array([p[0] for p in points])
        grade = np.arctan(np.array([p[1] for p in points]) / 100.0)
        start = r.field(raw, "start_elevation_m")
    else:
        if "start_elevation_m" in raw:
            r.fail("start_elevation_m", raw["start_elevation_m"], "only with 'grade' (an elevation has its own)")
        points = r.pairs(raw, "elevation", "distance m", "elevation m", y_low=-500.0, y_high=9000.0, **_DISTANCES)
        _starts_at_zero(r, "elevation", points)
        distance, grade = _steps_of_elevation(r, points)
        start = points[0][1]
    if len(distance) < 2:
        r.fail(given[0], [list(p) for p in points], "must have at least 2 breakpoints (a route has a length)")
    index = np.arange(len(distance) - 1)
    rises = _rise(distance, grade, index, np.diff(distance))
    elevation = start + np.concatenate([[0.0], np.cumsum(rises)])
    limit = None
    if "speed_limit" in raw:
        zones = r.pairs(raw, "speed_limit", "distance m", "limit km/h", y_low=1.0, y_high=300.0, **_DISTANCES)
        _starts_at_zero(r, "speed_limit", zones)
        xs, ys = [zones[0][0]], [zones[0][1] * KMH]
        for s, v in zones[1:]:
            xs += [s, s + 1.0]
            ys += [ys[-1], v * KMH]
        limit = Profile(tuple(xs), tuple(ys))
    return Route(Path(str(path)).stem, description, source, distance, grade, elevation, limit, str(path))


_DISTANCES = {"x_low": 0.0, "x_high": MAX_ROUTE_LENGTH}


def _starts_at_zero(r: FileReader, field: str, points) -> None:
    if points[0][0] != 0.0:
        r.fail(f"{field}[0]", list(points[0]), "the first distance must be 0 m (a route starts at its distance 0)")


def _rise(distance, grade, index, length):
    """Rise [m] over ``length`` from breakpoint ``index`` of a grade angle linear in distance: ``∫ sin(grade) ds``."""
    rate = (grade[index + 1] - grade[index]) / (distance[index + 1] - distance[index])
    half_turn = 0.5 * rate * length
    # (cos a - cos(a + b h)) / b, in a form exact also for b -> 0 (np.sinc(x) = sin(pi x) / (pi x))
    return length * np.sin(grade[index] + half_turn) * np.sinc(half_turn / np.pi)


def _steps_of_elevation(r: FileReader, points):
    """Breakpoints and grade angles of a piecewise-linear elevation: each segment's grade, with short steps."""
    distance = np.array([p[0] for p in points])
    elevation = np.array([p[1] for p in points])
    if len(distance) < 2:
        return distance, np.zeros(len(distance))
    slopes = np.diff(elevation) / np.diff(distance)  # rise over the length along the road: sin(grade)
    steep = np.nonzero(np.abs(slopes) > math.sin(math.atan(MAX_GRADE_PCT / 100.0)))[0]
    if steep.size:
        i = int(steep[0])
        r.fail(
            f"elevation[{i + 1}]",
            list(points[i + 1]),
            f"the segment from {points[i][0]:g} m rises {slopes[i] * 100:+.1f} m per 100 m; a grade of at most "
            f"{MAX_GRADE_PCT:g} % is allowed",
        )
    angles = np.arcsin(slopes)
    xs, ys = [distance[0]], [angles[0]]
    for i in range(1, len(distance) - 1):
        shorter = min(distance[i] - distance[i - 1], distance[i + 1] - distance[i])
        half = 0.5 * min(ELEVATION_STEP_WIDTH, 0.1 * shorter)
        xs += [distance[i] - half, distance[i] + half]
        ys += [angles[i - 1], angles[i]]
    xs.append(distance[-1])
    ys.append(angles[-1])
    return np.array(xs), np.array(ys)
