"""Shared fixtures: bundled vehicles are loaded and built once per test session.

Compiled functions (:mod:`speedmpc.models.compiled`) go to a cache folder of the session, not the user's.
"""

import pytest

from speedmpc.models.compiled import CACHE_ENV
from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.vehicle_file import load_vehicle


@pytest.fixture(scope="session", autouse=True)
def compiled_cache(tmp_path_factory):
    """A fresh cache folder for compiled functions, for the whole session."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv(CACHE_ENV, str(tmp_path_factory.mktemp("compiled")))
        yield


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
