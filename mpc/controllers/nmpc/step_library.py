"""The C sources of the MPC step for one problem and its settings, and their build into a library.

:func:`write_step_sources` writes the step's sources into a folder: the fixed sources of the
step and its QP solver (``c/``, shipped with the package), the generated stage functions
(``speedmpc_stage.c/.h``) and the problem's sizes, layout, settings and linear maps with the
step's interface (``speedmpc_problem.h/.c``), all emitted from
:class:`speedmpc.mpc.controllers.nmpc.problem.SpeedTrackingProblem` and
:mod:`speedmpc.mpc.controllers.nmpc.interface`. :func:`build_step_library`
compiles them into a shared library kept in the compile cache of
:mod:`speedmpc.models.compiled`, named by a hash of the sources, so a problem is compiled once
per machine. The export (:mod:`speedmpc.mpc.codegen.export`) ships the same sources.
"""

from __future__ import annotations

import hashlib
import math
import subprocess
import tempfile
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from speedmpc.models.compiled import c_compiler, cache_folder
from speedmpc.models.errors import CompileError
from speedmpc.mpc.controllers.nmpc.interface import c_declarations
from speedmpc.mpc.controllers.nmpc.problem import SpeedTrackingProblem

STEP_SOURCES = ("speedmpc.h", "speedmpc.c", "speedmpc_qp.h", "speedmpc_qp.c")
"""Fixed sources of the step, copied into every build and export."""
GENERATED_PROLOGUE = (
    "/* CasADi's generated functions share one signature, so some leave parameters unused. */\n"
    '#pragma GCC diagnostic ignored "-Wunused-parameter"\n'
)
FLAGS = ("-O2", "-fPIC", "-shared", "-fno-math-errno")
"""Compiler flags of the step library (IEEE arithmetic kept: no -ffast-math)."""


def c_number(value: float) -> str:
    """A C literal of a float (``INFINITY`` for infinities)."""
    if math.isinf(value):
        return "INFINITY" if value > 0 else "(-INFINITY)"
    return repr(float(value))


def c_array(kind: str, name: str, values) -> str:
    """A C array definition."""
    body = ", ".join(str(int(v)) if kind == "int" else c_number(v) for v in values) or "0"
    return f"const {kind} {name}[{max(len(values), 1)}] = {{{body}}};\n"


def c_defines(defines: dict[str, float | int]) -> list[str]:
    """``#define SPEEDMPC_<KEY> value`` lines (integers as they are, floats as C literals)."""
    return [
        f"#define SPEEDMPC_{key} {value if isinstance(value, (int, np.integer)) else c_number(value)}"
        for key, value in defines.items()
    ]


def _work_sizes(functions: list[ca.Function]) -> dict[str, int]:
    return {
        "SZ_ARG": max(f.sz_arg() for f in functions),
        "SZ_RES": max(f.sz_res() for f in functions),
        "SZ_IW": max(f.sz_iw() for f in functions),
        "SZ_W": max(f.sz_w() for f in functions),
    }


def write_step_sources(problem: SpeedTrackingProblem, settings: dict[str, float | int], directory: Path) -> list[str]:
    """Write the step's sources into ``directory``; returns the file names.

    Parameters
    ----------
    problem : SpeedTrackingProblem
    settings : dict
        ``SPEEDMPC_<KEY>`` values of the step's settings (tolerances, caps, mode, deadline, ...).
    directory : Path
        An existing folder.
    """
    functions = problem.generated_functions()
    generator = ca.CodeGenerator("speedmpc_stage.c", {"with_header": True})
    for function in functions:
        generator.add(function)
    generator.generate(str(directory) + "/")
    source = directory / "speedmpc_stage.c"
    source.write_text(GENERATED_PROLOGUE + source.read_text())

    defines = {**settings, **_work_sizes(functions)}
    lines = [
        "/* speedmpc step: the problem's sizes, parameter layout and settings, the step's statuses,",
        " * command sources and input and output records (generated). */",
        "#ifndef SPEEDMPC_PROBLEM_H",
        "#define SPEEDMPC_PROBLEM_H",
        "",
        "#include <math.h>",
        "",
        *problem.c_config(),
        "",
    ]
    lines += c_defines(defines)
    data = problem.c_data()
    lines += ["", c_declarations(), "", "/* linear maps of the residuals and soft rows in y = [v, e, p]; weights */"]
    for name, (kind, values) in data.items():
        lines.append(f"extern const {kind} {name}[{max(len(values), 1)}];")
    lines += ["", "#endif", ""]
    (directory / "speedmpc_problem.h").write_text("\n".join(lines))
    body = '/* speedmpc step: the problem\'s data (generated). */\n#include "speedmpc_problem.h"\n\n'
    body += "".join(c_array(kind, name, values) for name, (kind, values) in data.items())
    (directory / "speedmpc_problem.c").write_text(body)
    sources = resources.files("speedmpc.mpc.controllers.nmpc") / "c"
    for name in STEP_SOURCES:
        (directory / name).write_text(sources.joinpath(name).read_text())
    return sorted(["speedmpc_stage.c", "speedmpc_stage.h", "speedmpc_problem.h", "speedmpc_problem.c", *STEP_SOURCES])


def build_step_library(problem: SpeedTrackingProblem, settings: dict[str, float | int]) -> Path:
    """The compiled step library of a problem and its settings (built once, then from the cache).

    Each source is compiled to an object kept in the cache by its content, so a new horizon or
    new weights recompile only the small files that change, not the generated stage map.

    Raises
    ------
    CompileError
        If no C compiler is found or the build fails.
    """
    compiler = c_compiler()
    with tempfile.TemporaryDirectory(prefix="speedmpc-step-") as tmp:
        folder = Path(tmp)
        names = write_step_sources(problem, settings, folder)
        digest = hashlib.sha256(" ".join([compiler, *FLAGS]).encode())
        objects = []
        for name in (n for n in names if n.endswith(".c")):
            source = (folder / name).read_bytes()
            key = hashlib.sha256(" ".join([compiler, *FLAGS]).encode() + b"\0" + source)
            for header in _local_headers(folder, name):
                key.update(b"\0" + (folder / header).read_bytes())
            objects.append(_compiled_object(compiler, folder / name, key.hexdigest()[:20]))
            digest.update(key.digest())
        library = cache_folder() / f"speedmpc_step_{digest.hexdigest()[:20]}.so"
        if not library.exists():
            _run(compiler, [*FLAGS, "-o", str(folder / library.name), *(str(o) for o in objects), "-lm"])
            _publish(folder / library.name, library)
    return library


def _local_headers(folder: Path, name: str, seen: frozenset = frozenset()) -> list[str]:
    """The folder's headers a source includes, directly or through other headers (sorted)."""
    found = set()
    for line in (folder / name).read_text().splitlines():
        if line.startswith('#include "'):
            header = line.split('"')[1]
            if (folder / header).exists() and header not in seen:
                found |= {header, *_local_headers(folder, header, seen | {header})}
    return sorted(found)


def _compiled_object(compiler: str, source: Path, key: str) -> Path:
    target = cache_folder() / "objects" / f"{source.stem}_{key}.o"
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        partial = source.with_suffix(".o")
        _run(compiler, [*(f for f in FLAGS if f != "-shared"), "-c", str(source), "-o", str(partial)])
        _publish(partial, target)
    return target


def _run(compiler: str, arguments: list[str]) -> None:
    done = subprocess.run([compiler, *arguments], capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise CompileError(f"building the MPC step failed ({compiler} {' '.join(arguments[:3])} ...):\n"
                           f"{done.stderr.strip()}")


def _publish(built: Path, target: Path) -> None:
    """Move a build product into the cache atomically (a concurrent build of the same sources gives the same file)."""
    staged = target.with_name(f".{target.name}.{built.parent.name}")
    staged.write_bytes(built.read_bytes())
    staged.replace(target)
