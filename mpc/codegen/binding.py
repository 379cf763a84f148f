"""Build an exported C controller and drive it from Python (ctypes).

:func:`build_export` runs the export's ``Makefile``; :class:`ExportedMPCController` is a
:class:`speedmpc.mpc.controllers.base.Controller` whose solves run in the generated C (with the same PI
fallback as :class:`speedmpc.mpc.controllers.nmpc.controller.MPCController` when the C step returns no command), and
:class:`ExportedPlant` steps the exported plant. Both serve to check the export against the
Python implementation and to run it in Python closed loops.
"""

from __future__ import annotations

import ctypes
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from speedmpc.models.dynamics import VehicleModel
from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.controllers.base import OK, Command, Controller, Fallback, Observation
from speedmpc.mpc.controllers.pi.controller import PIController, PISettings

STATUS_NAMES = (
    "Solve_Succeeded",
    "Maximum_Iterations_Exceeded",
    "invalid_input",
    "Non_Finite_Iterate",
    "Unusable_Iterate",
    "solver_error",
    "not_initialised",
)
"""Names of the C step's status codes (``enum speedmpc_status``), as the Python controller names them."""
SOURCES = (Fallback.NONE, Fallback.SHIFTED_PLAN, "none")
"""Command sources of the C step (``enum speedmpc_source``): plan, shifted plan, none."""

_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


class _Input(ctypes.Structure):
    _fields_ = [
        ("speed", ctypes.c_double),
        ("load", ctypes.c_double),
        ("previous_throttle", ctypes.c_double),
        ("previous_brake", ctypes.c_double),
        ("payload", ctypes.c_double),
        ("gear", ctypes.c_int),
        ("speed_ref", _DOUBLE_P),
        ("grade", _DOUBLE_P),
        ("headwind", _DOUBLE_P),
        ("speed_limit", _DOUBLE_P),
    ]


class _Output(ctypes.Structure):
    _fields_ = [
        ("throttle", ctypes.c_double),
        ("brake", ctypes.c_double),
        ("status", ctypes.c_int),
        ("source", ctypes.c_int),
        ("iterations", ctypes.c_int),
        ("primal_infeasibility", ctypes.c_double),
        ("dual_infeasibility", ctypes.c_double),
    ]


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
        ``throttle``, ``brake``, ``status`` (names), ``source``, ``iterations`` and
        ``step_time`` [s] per step.
    """
    program = Path(directory) / "speedmpc_replay"
    if not program.exists():
        raise SpeedmpcError(f"{program} is not built: run make -C {directory}")
    n = horizon
    header = ["speed", "load", "previous_throttle", "previous_brake", "payload", "gear"]
    header += [f"speed_ref_{k}" for k in range(n + 1)] + [f"grade_{k}" for k in range(n)]
    header += [f"headwind_{k}" for k in range(n)] + [f"speed_limit_{k}" for k in range(n + 1)]
    rows = [",".join(header)]
    for o in observations:
        p = o.preview
        limit = np.full(n + 1, np.inf) if p.speed_limit is None else p.speed_limit[: n + 1]
        values = [o.state[1], o.state[2], o.previous[0], o.previous[1], o.payload, o.gear]
        values += [*p.speed_ref[: n + 1], *p.grade[:n], *p.headwind[:n], *limit]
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
        "source": np.array([SOURCES[int(code)] for code in table["source"]]),
        "iterations": table["iterations"].astype(int),
        "step_time": table["step_time_us"] * 1e-6,
    }


def _load(directory: str | Path) -> ctypes.CDLL:
    path = Path(directory) / "libspeedmpc.so"
    if not path.exists():
        build_export(directory, "shared")
    library = ctypes.CDLL(str(path.resolve()))
    library.speedmpc_init.argtypes = [ctypes.c_void_p]
    library.speedmpc_reset.argtypes = [ctypes.c_void_p]
    library.speedmpc_step.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Input), ctypes.POINTER(_Output)]
    library.speedmpc_workspace_size.restype = ctypes.c_ulong
    library.speedmpc_plant_size.restype = ctypes.c_ulong
    library.speedmpc_plant_advance.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_double]
    library.speedmpc_plant_init.argtypes = [ctypes.c_void_p, _DOUBLE_P, ctypes.c_int, ctypes.c_double]
    return library


def _pointer(values: np.ndarray):
    return values.ctypes.data_as(_DOUBLE_P)


class ExportedMPCController(Controller):
    """The exported C controller behind the :class:`Controller` interface.

    Parameters
    ----------
    directory : str or Path
        An export folder of :func:`speedmpc.mpc.codegen.export.export_c` (``libspeedmpc.so`` is built if missing).
    model : VehicleModel
        The exported vehicle (for the PI fallback).
    sample_time : float
    horizon : int
        The exported controller's sample time [s] and horizon.
    fallback : PISettings
        PI settings used when the C step returns no command.
    """

    name = "mpc_c"

    def __init__(self, directory, model: VehicleModel, sample_time: float, horizon: int, fallback: PISettings):
        super().__init__(sample_time, horizon)
        self.library = _load(directory)
        self._memory = ctypes.create_string_buffer(self.library.speedmpc_workspace_size())
        self.workspace = ctypes.cast(self._memory, ctypes.c_void_p)
        if self.library.speedmpc_init(self.workspace) != 0:
            raise SpeedmpcError(f"speedmpc_init failed for the export in {directory}")
        self.fallback_pi = PIController(model, fallback)
        self.last_output = _Output()

    def reset(self) -> None:
        """Forget the plan and the fallback's state."""
        self.library.speedmpc_reset(self.workspace)
        self.fallback_pi.reset()

    def solve(self, observation: Observation) -> _Output:
        """Call the C step on an observation; returns its raw output."""
        n = self.horizon
        preview = observation.preview
        arrays = [
            np.ascontiguousarray(preview.speed_ref[: n + 1], dtype=float),
            np.ascontiguousarray(preview.grade[:n], dtype=float),
            np.ascontiguousarray(preview.headwind[:n], dtype=float),
            np.ascontiguousarray(
                np.full(n + 1, np.inf) if preview.speed_limit is None else preview.speed_limit[: n + 1], dtype=float
            ),
        ]
        inputs = _Input(
            float(observation.state[1]),
            float(observation.state[2]),
            float(observation.previous[0]),
            float(observation.previous[1]),
            float(observation.payload),
            int(observation.gear),
            *(_pointer(a) for a in arrays),
        )
        self.library.speedmpc_step(self.workspace, ctypes.byref(inputs), ctypes.byref(self.last_output))
        return self.last_output

    def step(self, observation: Observation) -> Command:
        """One sample: the C solve, or the PI fallback when it returns no command."""
        start = time.perf_counter()
        out = self.solve(observation)
        status = STATUS_NAMES[out.status] if 0 <= out.status < len(STATUS_NAMES) else f"status {out.status}"
        source = SOURCES[out.source]
        if source == Fallback.NONE:
            self.fallback_pi.integral = 0.0
            return Command(out.throttle, out.brake, OK, time.perf_counter() - start, out.iterations)
        if source == Fallback.SHIFTED_PLAN:
            return Command(out.throttle, out.brake, status, time.perf_counter() - start, out.iterations, source)
        pi = self.fallback_pi.step(observation)
        return Command(pi.throttle, pi.brake, status, time.perf_counter() - start, out.iterations, Fallback.PI)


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
