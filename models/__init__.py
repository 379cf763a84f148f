"""The vehicle: parameters from files, the CasADi longitudinal model, open-loop simulation.

Typical use::

    from speedmpc.models import load_vehicle, build_vehicle, simulate
    model = build_vehicle(load_vehicle("car"))
    run = simulate(model, 30.0, throttle=1.0, load0=0.0)
    run.time_to_speed(100 / 3.6)
"""

import importlib
import sys
import types

_HOMES = {
    "VehicleModel": "dynamics",
    "build_vehicle": "dynamics",
    "SpeedmpcError": "errors",
    "VehicleFileError": "errors",
    "VehicleParams": "params",
    "Profile": "simulate",
    "SimulationResult": "simulate",
    "simulate": "simulate",
    "bundled_vehicle_names": "vehicle_file",
    "load_vehicle": "vehicle_file",
}
"""Module of each name above, imported on first use (CasADi and SciPy load only when needed)."""

__all__ = [
    "Profile",
    "SimulationResult",
    "SpeedmpcError",
    "VehicleFileError",
    "VehicleModel",
    "VehicleParams",
    "build_vehicle",
    "bundled_vehicle_names",
    "load_vehicle",
    "simulate",
]


class _Package(types.ModuleType):
    """This package: importing a submodule keeps the function of the same name (``simulate``) as the attribute."""

    def __setattr__(self, name, value):
        if isinstance(value, types.ModuleType) and _HOMES.get(name) == name:
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_HOMES[name]}"), name)
