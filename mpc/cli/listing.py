"""``speedmpc list``: the bundled scenarios, ACC maneuvers, vehicles and routes.

The scenario and route descriptions are read from the files alone (no vehicle model is built, nor
CasADi loaded), so the list answers at once.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from speedmpc.models.files import bundled_names, read_toml
from speedmpc.models.vehicle_file import bundled_vehicle_names, load_vehicle
from speedmpc.scenarios.errors import RouteFileError, ScenarioFileError

SCENARIO_FILES = ("speedmpc.scenarios", "files")
"""Package and folder of the bundled scenario files."""
MANEUVER_FILES = ("speedmpc.scenarios", "maneuvers")
"""Package and folder of the bundled ACC maneuvers (scenarios with a lead)."""
ROUTE_FILES = ("speedmpc.scenarios", "routes")
"""Package and folder of the bundled route files."""


def _described(title: str, files: tuple[str, str], error) -> None:
    package, folder = files
    print(f"{title}:")
    for name in bundled_names(package, folder):
        path = Path(str(resources.files(package) / folder / f"{name}.toml"))
        print(f"  {name:28s} {read_toml(path, error)['description']}")


def list_command(args) -> int:
    """Print the bundled scenarios, maneuvers, vehicles and routes with their descriptions; return the exit status."""
    _described("Scenarios", SCENARIO_FILES, ScenarioFileError)
    _described("ACC maneuvers", MANEUVER_FILES, ScenarioFileError)
    print("Vehicles:")
    for name in bundled_vehicle_names():
        print(f"  {name:28s} {load_vehicle(name).description}")
    _described("Routes", ROUTE_FILES, RouteFileError)
    return 0
