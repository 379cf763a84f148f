"""A wheel built from the checkout installs one top-level package, ``speedmpc``, with all its modules and data."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = ("models", "scenarios", "mpc", "benchmarks")
DATA = ("*.toml", "*.xml", "*.c", "*.h", "Makefile", "*.in")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    """A wheel built by pip from a copy of the files git lists (the checkout itself is left untouched)."""
    source = tmp_path_factory.mktemp("source")
    listed = ["git", "ls-files", "--cached", "--others", "--exclude-standard"]
    tracked = subprocess.run(listed, cwd=ROOT, capture_output=True, text=True, check=True).stdout
    for name in tracked.split("\n"):
        if name and (name.split("/")[0] in FOLDERS or name in ("pyproject.toml", "README.md")):
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, source / name)
    out = tmp_path_factory.mktemp("wheel")
    command = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "--wheel-dir", str(out), str(source)]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        pytest.fail(f"pip wheel failed:\n{done.stderr[-2000:]}")
    (path,) = out.glob("speedmpc-*.whl")
    return zipfile.ZipFile(path)


def test_the_wheel_installs_only_the_speedmpc_package(wheel):
    tops = {name.split("/")[0] for name in wheel.namelist()}
    assert tops == {"speedmpc", next(t for t in tops if t.endswith(".dist-info"))}
    assert not any(name.startswith("speedmpc/__init__") for name in wheel.namelist())  # a namespace package


def test_the_wheel_holds_every_module_and_data_file(wheel):
    names = set(wheel.namelist())
    expected = {
        f"speedmpc/{path.relative_to(ROOT).as_posix()}"
        for folder in FOLDERS
        for pattern in ("*.py", *DATA)
        for path in (ROOT / folder).rglob(pattern)
        if "__pycache__" not in path.parts
    }
    assert expected and not expected - names, sorted(expected - names)


def test_the_console_script_and_the_bench_command_are_declared(wheel):
    (entry_points,) = [n for n in wheel.namelist() if n.endswith(".dist-info/entry_points.txt")]
    text = wheel.read(entry_points).decode()
    assert "speedmpc = speedmpc.mpc.cli:main" in text
    assert "[speedmpc.commands]" in text and "bench = speedmpc.benchmarks.cli:add_command" in text
