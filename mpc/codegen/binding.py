"""Build an exported C controller and drive its programs and plant from Python.

:func:`build_export` runs the export's ``Makefile``; :func:`run_example` and
:func:`replay_in_c` run its programs; :class:`ExportedPlant` steps the exported plant (ctypes).
The exported controller's library is the Python controller's own step
(:class:`speedmpc.mpc.controllers.nmpc.compiled_step.CompiledStep` loads it).
"""

from __future__ import annotations

import ctypes
import math
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.controllers.nmpc.interface import SOURCE_NAMES, STATUS_NAMES

_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


class _Gearbox(ctypes.Structure):
    _fields_ = [("gear", ctypes.c_int), ("time_in_gear", ctypes.c_double), ("shift_remaining", ctypes.c_double)]


class _PlantHead(ctypes.Structure):
    """The leading members of ``speedmpc_plant`` (the work arrays follow)."""

    _fields_ = [("x", ctypes.c_double * 3), ("gearbox", _Gearbox), ("payload", ctypes.c_double)]


def build_export(directory: str | Path, target: str = "all") -> str:
    """Run ``make TARGET`` in an export folder; returns the compiler's messages (stderr).

    Raises
    ------
    SpeedmpcError
        If ``make`` is missing or the build fails (with its messages).
    """
    try:
        done = subprocess.run(["make", "-C", str(directory), target], capture_output=True, text=True, check=False)
    except FileNotFoundError as exc:
        raise SpeedmpcError(f"cannot build the C export in {directory}: {exc}") from None
    if done.returncode != 0:
        raise SpeedmpcError(f"make {target} failed in {directory}:\n{done.stderr.strip()}")
    return done.stderr


def run_example(directory: str | Path) -> str:
    """Run a built export's closed-loop example; returns its summary (stdout).

    Raises
    ------
    SpeedmpcError
        If the example is not built or fails.
    """
    program = Path(directory) / "speedmpc_example"
    if not program.exists():
        raise SpeedmpcError(f"{program} is not built: run make -C {directory}")
    done = subprocess.run(["./speedmpc_example"], cwd=directory, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SpeedmpcError(f"{program} failed: {done.stderr.strip()}")
    return done.stdout.strip()


def replay_in_c(directory: str | Path, observations, horizon: int) -> dict[str, np.ndarray]:
    """Feed observations to a built export's ``speedmpc_replay``: every step timed in C.

    Parameters
    ----------
    directory : str or Path
        A built export folder.
    observations : sequence of Observation
        The inputs, in the order a controller would see them (warm starts carry over).
    horizon : int
        The exported controller's horizon N.

    Returns
    -------
    dict of numpy.ndarray
        ``throttle``, ``brake``, ``status`` (names), ``source`` (``plan``, ``shifted_plan``,
        ``none``), ``iterations``, ``deadline_missed``, ``step_time`` and ``feedback_time`` [s]
        per step.
    """
    program = Path(directory) / "speedmpc_replay"
    if not program.exists():
        raise SpeedmpcError(f"{program} is not built: run make -C {directory}")
    n = horizon
    header = ["speed", "load", "previous_throttle", "previous_brake", "payload", "gear"]
    header += [f"speed_ref_{k}" for k in range(n + 1)] + [f"grade_{k}" for k in range(n)]
    header += [f"headwind_{k}" for k in range(n)] + [f"speed_limit_{k}" for k in range(n + 1)]
    header += ["lead_gap", "lead_speed", "lead_accel"]
    rows = [",".join(header)]
    for o in observations:
        p = o.preview
        limit = np.full(n + 1, np.inf) if p.speed_limit is None else p.speed_limit[: n + 1]
        values = [o.state[1], o.state[2], o.previous[0], o.previous[1], o.payload, o.gear]
        values += [*p.speed_ref[: n + 1], *p.grade[:n], *p.headwind[:n], *limit]
        lead = o.lead
        values += [math.inf, 0.0, 0.0] if lead is None else [lead.gap, lead.speed, lead.accel]
        rows.append(",".join(repr(float(v)) for v in values))
    with tempfile.TemporaryDirectory() as tmp:
        inputs, outputs = Path(tmp) / "inputs.csv", Path(tmp) / "commands.csv"
        inputs.write_text("\n".join(rows) + "\n")
        done = subprocess.run([str(program.resolve()), str(inputs), str(outputs)], capture_output=True, text=True)
        if done.returncode != 0:
            raise SpeedmpcError(f"{program} failed: {done.stderr.strip()}")
        table = np.genfromtxt(outputs, delimiter=",", names=True)
    table = np.atleast_1d(table)
    return {
        "throttle": table["throttle"],
        "brake": table["brake"],
        "status": np.array([STATUS_NAMES[int(code)] for code in table["status"]]),
        "source": np.array([SOURCE_NAMES[int(code)] for code in table["source"]]),
        "iterations": table["iterations"].astype(int),
        "deadline_missed": table["deadline_missed"].astype(bool),
        "step_time": table["step_time_us"] * 1e-6,
        "feedback_time": table["feedback_time_us"] * 1e-6,
    }


def _load(directory: str | Path) -> ctypes.CDLL:
    path = Path(directory) / "libspeedmpc.so"
    if not path.exists():
        build_export(directory, "shared")
    library = ctypes.CDLL(str(path.resolve()))
    library.speedmpc_plant_size.restype = ctypes.c_ulong
    library.speedmpc_plant_advance.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_double]
    library.speedmpc_plant_init.argtypes = [ctypes.c_void_p, _DOUBLE_P, ctypes.c_int, ctypes.c_double]
    return library


def _pointer(values: np.ndarray):
    return values.ctypes.data_as(_DOUBLE_P)


class ExportedPlant:
    """The exported C plant (gearbox, RK4 step, clamps).

    Parameters
    ----------
    directory : str or Path
        An export folder (``libspeedmpc.so`` is built if missing).
    x0 : sequence of float
        Initial position [m], speed [m/s] and engine load [-].
    gear : int
        Initial gear.
    payload : float
        Extra mass [kg].
    """

    def __init__(self, directory, x0, gear: int, payload: float):
        self.library = _load(directory)
        self._memory = ctypes.create_string_buffer(self.library.speedmpc_plant_size())
        self.memory = ctypes.cast(self._memory, ctypes.c_void_p)
        x = np.ascontiguousarray(x0, dtype=float)
        self.library.speedmpc_plant_init(self.memory, _pointer(x), int(gear), float(payload))
        self._head = _PlantHead.from_buffer(self._memory)

    @property
    def state(self) -> np.ndarray:
        """Position [m], speed [m/s], engine load [-]."""
        return np.array(self._head.x[:])

    @property
    def gear(self) -> int:
        """Engaged gear."""
        return int(self._head.gearbox.gear)

    def advance(self, throttle: float, brake: float, t: float) -> None:
        """One plant step from time ``t`` [s] with the inputs held."""
        if self.library.speedmpc_plant_advance(self.memory, throttle, brake, t) != 0:
            raise SpeedmpcError(f"the exported plant step failed at t = {t:.3f} s")
