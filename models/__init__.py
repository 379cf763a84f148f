"""The vehicle: parameters from files, the CasADi longitudinal model, open-loop simulation.

Typical use::

    from speedmpc.models import load_vehicle, build_vehicle, simulate
    model = build_vehicle(load_vehicle("car"))
    run = simulate(model, 30.0, throttle=1.0, load0=0.0)
    run.time_to_speed(100 / 3.6)
"""

from speedmpc.models.dynamics import VehicleModel, build_vehicle
from speedmpc.models.errors import SpeedmpcError, VehicleFileError
from speedmpc.models.params import VehicleParams
from speedmpc.models.simulate import Profile, SimulationResult, simulate
from speedmpc.models.vehicle_file import bundled_vehicle_names, load_vehicle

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
