"""``speedmpc list``: the bundled scenarios and vehicles."""

from __future__ import annotations

from speedmpc.models.vehicle_file import bundled_vehicle_names, load_vehicle
from speedmpc.scenarios.scenario import bundled_scenario_names, load_scenario


def _list(args) -> int:
    print("Scenarios:")
    for name in bundled_scenario_names():
        print(f"  {name:28s} {load_scenario(name).description}")
    print("Vehicles:")
    for name in bundled_vehicle_names():
        print(f"  {name:28s} {load_vehicle(name).description}")
    return 0


def add_command(subparsers) -> None:
    """Add ``list`` to the ``speedmpc`` sub-commands."""
    listing = subparsers.add_parser(
        "list",
        help="bundled scenarios and vehicles with their descriptions",
        description="List the bundled scenarios and vehicles.",
    )
    listing.set_defaults(handler=_list)
