"""Meta-tests on the API: every public object is documented, misspelt keywords are refused."""

import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import pytest

from speedmpc import benchmarks, models, mpc, scenarios
from speedmpc.models.simulate import simulate
from speedmpc.mpc.controllers.nmpc.controller import MPCSettings
from speedmpc.mpc.controllers.pi.controller import PISettings
from speedmpc.scenarios.case import ComfortLimits

ROOT = Path(__file__).resolve().parent.parent
MODULES = [
    importlib.import_module(info.name)
    for package in (models, mpc, scenarios, benchmarks)
    for info in pkgutil.walk_packages(package.__path__, prefix=f"{package.__name__}.")
    if not info.name.endswith(".__main__")
]


@pytest.mark.parametrize("module", MODULES, ids=[m.__name__ for m in MODULES])
def test_every_public_function_and_class_has_a_docstring(module):
    assert module.__doc__ and module.__doc__.strip(), f"{module.__name__} has no module docstring"
    missing = []
    for name, obj in vars(module).items():
        if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
            continue
        if inspect.isfunction(obj) or inspect.isclass(obj):
            if not (obj.__doc__ and obj.__doc__.strip()):
                missing.append(name)
            if inspect.isclass(obj):
                for attr, member in vars(obj).items():
                    if inspect.isfunction(member) and not attr.startswith("_") and not member.__doc__:
                        if not any(getattr(base, attr, None) for base in obj.__mro__[1:]):  # overrides inherit docs
                            missing.append(f"{name}.{attr}")
    assert not missing, f"{module.__name__}: undocumented {missing}"


@pytest.mark.parametrize("build", [
    lambda: MPCSettings(horizom=10),
    lambda: PISettings(kp=1.0, ti=1.0, anti_windupp="none"),
    lambda: ComfortLimits(1.0, 1.0, jerk=1.0, snap=1.0),
])
def test_misspelt_settings_keywords_raise(build):
    with pytest.raises(TypeError, match="unexpected keyword"):
        build()


def test_misspelt_simulate_keyword_raises(car):
    with pytest.raises(TypeError, match="unexpected keyword"):
        simulate(car, 1.0, throttel=0.5)


def test_every_module_is_in_the_api_reference():
    pages = "".join(p.read_text(encoding="utf-8") for p in (ROOT / "docs" / "api").glob("*.md"))
    documented = set(re.findall(r"\.\. automodule:: (\S+)", pages))
    missing = sorted(module.__name__ for module in MODULES if module.__name__ not in documented)
    assert not missing, f"modules without an API reference section in docs/api/: {missing}"
