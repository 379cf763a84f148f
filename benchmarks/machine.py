"""Description of the machine and software a benchmark ran on."""

from __future__ import annotations

import os
import platform
from importlib import metadata


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def machine_description() -> dict:
    """CPU model, core count, operating system and the versions of the packages measured.

    Returns
    -------
    dict
        ``cpu``, ``cores`` (logical CPUs usable by this process), ``system``, ``python`` and
        the versions of ``casadi``, ``do-mpc``, ``numpy`` and ``scipy`` (``None`` if absent).
    """
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    return {
        "cpu": _cpu_model(),
        "cores": cores,
        "system": platform.platform(),
        "python": platform.python_version(),
        "casadi": _version("casadi"),
        "do-mpc": _version("do-mpc"),
        "numpy": _version("numpy"),
        "scipy": _version("scipy"),
    }
