"""CasADi functions compiled to C by the system C compiler, cached on disk by their source.

:func:`compile_functions` writes the C code of some functions (CasADi's ``CodeGenerator``),
builds it into a shared library and loads each function back with ``casadi.external``. The
library is kept in a cache folder under a name made from a hash of the source and the
compiler command, so the same functions are compiled once per machine, not once per run.
The folder is ``$SPEEDMPC_CACHE`` if set, else ``~/.cache/speedmpc``. The flags keep
IEEE arithmetic (no ``-ffast-math``, no ``-march``): the compiled functions give the numbers
CasADi's virtual machine gives.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from speedmpc.models.errors import CompileError

FLAGS = ("-O3", "-fPIC", "-shared", "-fno-math-errno")
"""C compiler flags of the shared library."""
CACHE_ENV = "SPEEDMPC_CACHE"
"""Environment variable naming the cache folder."""

_loaded: dict[tuple[str, str], ca.Function] = {}
"""Functions already loaded in this process, by library path and function name."""


def cache_folder() -> Path:
    """The folder compiled libraries are kept in."""
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "speedmpc")


def c_compiler() -> str:
    """The C compiler command: ``$CC``, else ``cc`` or ``gcc`` on the ``PATH``.

    Raises
    ------
    CompileError
        If none is found.
    """
    for candidate in (os.environ.get("CC"), "cc", "gcc"):
        if candidate and shutil.which(candidate):
            return candidate
    raise CompileError("no C compiler found ($CC is unset and neither cc nor gcc is on the PATH): "
                       "install one, or run without compiled=True")


def compile_functions(functions: list[ca.Function], name: str) -> dict[str, ca.Function]:
    """Compile functions into one shared library (or take it from the cache) and load them.

    Parameters
    ----------
    functions : list of casadi.Function
        Functions to compile; their names must differ.
    name : str
        Stem of the library's file name.

    Returns
    -------
    dict of casadi.Function
        The compiled functions, by name.

    Raises
    ------
    CompileError
        If no C compiler is found or compiling fails.
    """
    generator = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for function in functions:
        generator.add(function)
    source = generator.dump()
    compiler = c_compiler()
    key = hashlib.sha256("\n".join([compiler, *FLAGS, source]).encode()).hexdigest()[:20]
    library = cache_folder() / f"{name}_{key}.so"
    if not library.exists():
        _build(source, compiler, library)
    return {f.name(): _load(library, f.name()) for f in functions}


def _build(source: str, compiler: str, library: Path) -> None:
    library.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=library.parent) as work:
        c_file, built = Path(work) / "functions.c", Path(work) / library.name
        c_file.write_text(source)
        command = [compiler, *FLAGS, str(c_file), "-o", str(built), "-lm"]
        try:
            run = subprocess.run(command, capture_output=True, text=True)
        except OSError as exc:
            raise CompileError(f"could not run the C compiler {compiler!r}: {exc}") from exc
        if run.returncode != 0:
            raise CompileError(f"{' '.join(command)} failed ({run.returncode}): {run.stderr.strip()[:500]}")
        os.replace(built, library)  # atomic: a concurrent run sees the whole library or none


def _load(library: Path, function: str) -> ca.Function:
    key = (str(library), function)
    if key not in _loaded:
        _loaded[key] = ca.external(function, str(library))
    return _loaded[key]


class NumpyCall:
    """A function evaluated on NumPy arrays, without conversion to and from ``DM``.

    Uses ``casadi.Function.buffer``; every input and output must be dense. Converting
    arrays to ``DM`` and back costs more than evaluating a compiled function on them.

    Parameters
    ----------
    function : casadi.Function
    """

    def __init__(self, function: ca.Function):
        for i in range(function.n_in()):
            if function.nnz_in(i) != function.numel_in(i):
                raise ValueError(f"NumpyCall: input {i} of {function.name()} is sparse: inputs must be dense")
        for i in range(function.n_out()):
            if function.nnz_out(i) != function.numel_out(i):
                raise ValueError(f"NumpyCall: output {i} of {function.name()} is sparse: outputs must be dense")
        self.function = function
        self._buffer, self._evaluate = function.buffer()
        self._in_shapes = [function.size_in(i) for i in range(function.n_in())]
        self._out_shapes = [(function.size2_out(i), function.size1_out(i)) for i in range(function.n_out())]

    def __call__(self, *arguments) -> list[np.ndarray]:
        """Outputs (NumPy arrays of the outputs' shapes) at the inputs (array_like of the inputs' shapes)."""
        # nonzeros are column-major: the transpose in C order
        arrays = [np.ascontiguousarray(np.asarray(a, dtype=float).reshape(shape).T)
                  for a, shape in zip(arguments, self._in_shapes)]
        results = [np.empty(shape) for shape in self._out_shapes]
        for i, array in enumerate(arrays):
            self._buffer.set_arg(i, memoryview(array))
        for i, result in enumerate(results):
            self._buffer.set_res(i, memoryview(result))
        self._evaluate()
        if self._buffer.ret() != 0:
            raise RuntimeError(f"NumpyCall: evaluation of {self.function.name()} failed")
        return [result.T for result in results]
