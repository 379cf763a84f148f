"""Shared fixtures: bundled vehicles are loaded and built once per test session."""

import pytest

from models.dynamics import build_vehicle
from models.vehicle_file import load_vehicle


@pytest.fixture(scope="session")
def car():
    """The production car model."""
    return build_vehicle(load_vehicle("car"))


@pytest.fixture(scope="session")
def truck():
    """The truck model."""
    return build_vehicle(load_vehicle("truck"))


@pytest.fixture(scope="session")
def thesis_car():
    """The car with the thesis's tuned-engine curve."""
    return build_vehicle(load_vehicle("car_thesis_engine"))
