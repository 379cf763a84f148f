"""How the bundled routes were made: seeded road alignments built the way highways are designed.

A highway's vertical alignment is a sequence of constant grades (tangents) joined by
parabolic vertical curves; along a curve the grade changes linearly with distance, over a
length ``K |Δg|`` (``K`` in metres per percent of grade change). :func:`design_alignment`
draws such a sequence from a seed: hills whose grades alternate in sign (so the elevation
stays bounded), a share of near-level tangents, and level ends of 1 km so that every drive
starts and ends on a level road; the hills' grades are then shifted alike so that the route
ends at the elevation it starts at (no net descent to save fuel on). The values in :data:`BUNDLED` were fixed before any
controller was run on the routes; the routes are constructed, not surveyed, and their files
say so. The minimum ``K`` values (60 m/% for the motorways, 30 m/% for the car's country
road) are assumed, of the order highway design guides ask at those design speeds.

``python -m speedmpc.scenarios.route_design DIR`` writes the bundled route files into
``DIR``; the test suite checks that the shipped files are exactly these.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

LEVEL_END = 1000.0
"""Length [m] of the level tangent at each end of a designed route."""
MIN_TANGENT_LEFT = 50.0
"""Shortest constant-grade stretch [m] left between two vertical curves."""


@dataclass(frozen=True)
class AlignmentDesign:
    """The parameters of one designed route.

    Attributes
    ----------
    description : str
    seed : int
    length : float
        Route length [m].
    grade_range : tuple of float
        Smallest and largest magnitude of a hill's grade [%].
    tangent_range : tuple of float
        Shortest and longest tangent [m] (vertical curves included).
    k_value : float
        Vertical-curve length per percent of grade change [m/%].
    level_share : float
        Share of tangents that are near-level (grade within +-0.5 %).
    start_elevation : float
        Elevation at distance 0 [m].
    """

    description: str
    seed: int
    length: float
    grade_range: tuple[float, float]
    tangent_range: tuple[float, float]
    k_value: float
    level_share: float = 0.15
    start_elevation: float = 100.0


BUNDLED = {
    "truck_hilly_highway": AlignmentDesign(
        "Hilly motorway, 30 km: hills of 1.5-5 % over 0.4-2 km", 1, 30000.0, (1.5, 5.0), (400.0, 2000.0), 60.0
    ),
    "truck_rolling_highway": AlignmentDesign(
        "Rolling motorway, 30 km: hills of 0.5-2 % over 0.4-1.5 km", 2, 30000.0, (0.5, 2.0), (400.0, 1500.0), 60.0
    ),
    "truck_flat_highway": AlignmentDesign("Level motorway, 30 km", 0, 30000.0, (0.0, 0.0), (30000.0, 30000.0), 60.0),
    "car_hilly_road": AlignmentDesign(
        "Hilly country road, 15 km: hills of 1.5-5 % over 0.2-0.8 km", 3, 15000.0, (1.5, 5.0), (200.0, 800.0), 30.0
    ),
}
"""The bundled routes and the design each was drawn with."""


def design_alignment(design: AlignmentDesign) -> list[tuple[float, float]]:
    """Grade breakpoints ``[(distance m, grade %), ...]`` of a designed route, linear in between.

    Tangents are drawn until the route is long enough; the last one is cut to the length,
    and the route ends with a level tangent of :data:`LEVEL_END`.
    """
    rng = np.random.default_rng(design.seed)
    grades, lengths = [0.0], [LEVEL_END]
    sign = 1.0
    low, high = design.grade_range
    while sum(lengths) < design.length - LEVEL_END:
        if high <= 0.0:
            grade = 0.0
        elif rng.random() < design.level_share:
            grade = float(rng.uniform(-0.5, 0.5))
        else:
            grade = sign * float(rng.uniform(low, high))
            sign = -sign
        grades.append(round(grade, 2))
        lengths.append(round(float(rng.uniform(*design.tangent_range)), -1))
    lengths[-1] -= sum(lengths) - (design.length - LEVEL_END)
    end = LEVEL_END
    if len(lengths) > 1 and lengths[-1] < design.tangent_range[0]:  # too short a last hill: level instead
        end += lengths.pop()
        grades.pop()
    grades.append(0.0)
    lengths.append(end)
    _level_out(grades, lengths, design.grade_range[1])
    points = [(0.0, 0.0)]
    start = 0.0
    for i in range(len(grades) - 1):
        pvi = start + lengths[i]  # the point where tangent i meets tangent i + 1
        curve = design.k_value * abs(grades[i + 1] - grades[i])
        room = min(lengths[i], lengths[i + 1]) - MIN_TANGENT_LEFT
        half = min(0.5 * curve, 0.5 * room)
        if half > 0.0:
            points += [(pvi - half, grades[i]), (pvi + half, grades[i + 1])]
        start = pvi
    points.append((design.length, 0.0))
    return [(round(s, 1), g) for s, g in points]


def _level_out(grades: list[float], lengths: list[float], steepest: float) -> None:
    """Shift the hills' grades alike (within ``steepest``) so that the route ends at its start elevation.

    A route that ends lower than it starts would save fuel by its net descent alone.
    """
    hills = [i for i, g in enumerate(grades) if abs(g) > 0.5]
    for _ in range(20):
        rise = sum(g * length for g, length in zip(grades, lengths))
        free = [i for i in hills if abs(grades[i]) < steepest or grades[i] * rise > 0]
        if abs(rise) < 1e-6 or not free:
            return
        shift = -rise / sum(lengths[i] for i in free)
        for i in free:
            grades[i] = min(steepest, max(-steepest, grades[i] + shift))
    grades[:] = [round(g, 3) for g in grades]


def route_file_text(name: str, design: AlignmentDesign) -> str:
    """The TOML text of a bundled route file."""
    points = design_alignment(design)
    rows = ",\n".join(f"    [{s:g}, {g:g}]" for s, g in points)
    if design.grade_range[1] <= 0.0:
        how = "level throughout"
    else:
        how = (
            f"a seeded vertical alignment (seed {design.seed}) of tangents with |grade| {design.grade_range[0]:g}-"
            f"{design.grade_range[1]:g} % and lengths {design.tangent_range[0]:g}-{design.tangent_range[1]:g} m, "
            f"joined by parabolic vertical curves of {design.k_value:g} m per %"
        )
    return (
        f"# Written by: python -m speedmpc.scenarios.route_design (route {name!r}); do not edit by hand.\n"
        f'description = "{design.description}"\n'
        f'source = "constructed, not surveyed: {how} (speedmpc.scenarios.route_design)"\n'
        f"start_elevation_m = {design.start_elevation:g}\n"
        f"grade = [  # [distance m, grade %], linear in between\n{rows},\n]\n"
    )


def main(argv: list[str]) -> int:
    """Write every bundled route file into the folder ``argv[0]``."""
    if len(argv) != 1:
        print("usage: python -m speedmpc.scenarios.route_design DIR", file=sys.stderr)
        return 2
    folder = Path(argv[0])
    folder.mkdir(parents=True, exist_ok=True)
    for name, design in BUNDLED.items():
        (folder / f"{name}.toml").write_text(route_file_text(name, design), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
