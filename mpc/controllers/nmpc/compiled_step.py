"""The compiled MPC step called from Python (ctypes): the one implementation of the step.

:class:`CompiledStep` loads the library of :func:`speedmpc.mpc.controllers.nmpc.step_library.build_step_library`
(or of a built export, ``libspeedmpc.so``) and calls ``speedmpc_step``, ``speedmpc_prepare``,
``speedmpc_feedback``, ``speedmpc_parameters`` and ``speedmpc_evaluate`` on a workspace of its own.
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.controllers.base import Observation
from speedmpc.mpc.controllers.nmpc.interface import (
    INPUT_FIELDS,
    OUTPUT_FIELDS,
    SOURCE_NAMES,
    STATUS_NAMES,
    ctypes_structure,
)

_DOUBLE_P = ctypes.POINTER(ctypes.c_double)
_Input = ctypes_structure("speedmpc_input", INPUT_FIELDS)
_Output = ctypes_structure("speedmpc_output", OUTPUT_FIELDS)


@dataclass(frozen=True)
class StepOutput:
    """One C step's outcome.

    Attributes
    ----------
    throttle, brake : float
        The command (never both positive).
    status : str
        A name of :data:`speedmpc.mpc.controllers.nmpc.interface.STATUSES`.
    source : str
        ``plan``, ``shifted_plan`` or ``none`` (no command: the caller's fallback).
    iterations, qp_iterations : int
        SQP iterations and interior-point iterations of the step.
    deadline_missed : bool
    line_search_failures : int
    step_norm, merit : float
    prepare_time, feedback_time : float
        [s], measured in C.
    """

    throttle: float
    brake: float
    status: str
    source: str
    iterations: int
    qp_iterations: int
    deadline_missed: bool
    line_search_failures: int
    step_norm: float
    merit: float
    prepare_time: float
    feedback_time: float


class CompiledStep:
    """A workspace of the C step in a shared library.

    Parameters
    ----------
    library : Path
        The step library (or an export's ``libspeedmpc.so``).
    horizon : int
        Its horizon N (checked against the library's parameter layout).
    n_parameters : int
        Its parameter vector's length.
    """

    def __init__(self, library: Path, horizon: int, n_parameters: int):
        try:
            self.library = ctypes.CDLL(str(Path(library).resolve()))
        except OSError as exc:
            raise SpeedmpcError(f"cannot load the MPC step library {library}: {exc}") from None
        lib = self.library
        lib.speedmpc_workspace_size.restype = ctypes.c_ulong
        for name in ("speedmpc_step", "speedmpc_prepare", "speedmpc_feedback"):
            getattr(lib, name).argtypes = [ctypes.c_void_p, ctypes.POINTER(_Input), ctypes.POINTER(_Output)]
        lib.speedmpc_parameters.argtypes = [ctypes.POINTER(_Input), _DOUBLE_P]
        lib.speedmpc_evaluate.argtypes = [ctypes.c_void_p, _DOUBLE_P, _DOUBLE_P, _DOUBLE_P, _DOUBLE_P]
        lib.speedmpc_plan.argtypes = [ctypes.c_void_p, _DOUBLE_P]
        lib.speedmpc_last_parameters.argtypes = [ctypes.c_void_p, _DOUBLE_P]
        lib.speedmpc_init.argtypes = [ctypes.c_void_p]
        lib.speedmpc_reset.argtypes = [ctypes.c_void_p]
        self.horizon, self.n_parameters = horizon, n_parameters
        self._memory = ctypes.create_string_buffer(lib.speedmpc_workspace_size())
        self.workspace = ctypes.cast(self._memory, ctypes.c_void_p)
        lib.speedmpc_init(self.workspace)
        self._output = _Output()

    def reset(self) -> None:
        """Forget the plan and the prediction."""
        self.library.speedmpc_reset(self.workspace)

    def _input(self, observation: Observation) -> tuple[_Input, list[np.ndarray]]:
        n = self.horizon
        preview = observation.preview
        limit = np.full(n + 1, np.inf) if preview.speed_limit is None else preview.speed_limit[: n + 1]
        arrays = [np.ascontiguousarray(a, dtype=float) for a in
                  (preview.speed_ref[: n + 1], preview.grade[:n], preview.headwind[:n], limit)]
        if any(len(a) < size for a, size in zip(arrays, (n + 1, n, n, n + 1))):
            raise ValueError(f"CompiledStep: the preview is shorter than the horizon N = {n}")
        inputs = _Input(
            float(observation.state[1]),
            float(observation.state[2]),
            float(observation.previous[0]),
            float(observation.previous[1]),
            float(observation.payload),
            int(observation.gear),
            *(a.ctypes.data_as(_DOUBLE_P) for a in arrays),
            *((math.inf, 0.0, 0.0) if observation.lead is None else
              (float(observation.lead.gap), float(observation.lead.speed), float(observation.lead.accel))),
        )
        return inputs, arrays  # the arrays must outlive the call

    def _output_of(self, out: _Output) -> StepOutput:
        status = STATUS_NAMES[out.status] if 0 <= out.status < len(STATUS_NAMES) else f"status {out.status}"
        return StepOutput(out.throttle, out.brake, status, SOURCE_NAMES[out.source], out.iterations, out.qp_iterations,
                          bool(out.deadline_missed), out.line_search_failures, out.step_norm, out.merit,
                          out.prepare_time, out.feedback_time)

    def step(self, observation: Observation) -> StepOutput:
        """``speedmpc_step``: one controller step."""
        inputs, _keep = self._input(observation)
        self.library.speedmpc_step(self.workspace, ctypes.byref(inputs), ctypes.byref(self._output))
        return self._output_of(self._output)

    def prepare(self, observation: Observation) -> StepOutput:
        """``speedmpc_prepare`` (RTI): everything but the measured state."""
        inputs, _keep = self._input(observation)
        self.library.speedmpc_prepare(self.workspace, ctypes.byref(inputs), ctypes.byref(self._output))
        return self._output_of(self._output)

    def feedback(self, observation: Observation) -> StepOutput:
        """``speedmpc_feedback`` (RTI): the command for the measured state."""
        inputs, _keep = self._input(observation)
        self.library.speedmpc_feedback(self.workspace, ctypes.byref(inputs), ctypes.byref(self._output))
        return self._output_of(self._output)

    def plan(self) -> np.ndarray | None:
        """The efforts of the last accepted plan, or None."""
        efforts = np.empty(self.horizon)
        return efforts if self.library.speedmpc_plan(self.workspace, efforts.ctypes.data_as(_DOUBLE_P)) else None

    def last_parameters(self) -> np.ndarray:
        """The parameter vector the last step (or preparation) was built on."""
        p = np.empty(self.n_parameters)
        self.library.speedmpc_last_parameters(self.workspace, p.ctypes.data_as(_DOUBLE_P))
        return p

    def parameters(self, observation: Observation) -> np.ndarray:
        """``speedmpc_parameters``: the parameter vector of a step (shaped reference included)."""
        inputs, _keep = self._input(observation)
        p = np.empty(self.n_parameters)
        self.library.speedmpc_parameters(ctypes.byref(inputs), p.ctypes.data_as(_DOUBLE_P))
        return p

    def evaluate(self, params: np.ndarray, efforts: np.ndarray) -> tuple[float, np.ndarray]:
        """``speedmpc_evaluate``: the merit and the predicted speeds of efforts at parameters."""
        params = np.ascontiguousarray(params, dtype=float)
        efforts = np.ascontiguousarray(efforts, dtype=float)
        value = ctypes.c_double()
        speeds = np.empty(self.horizon + 1)
        self.library.speedmpc_evaluate(self.workspace, params.ctypes.data_as(_DOUBLE_P),
                                       efforts.ctypes.data_as(_DOUBLE_P), ctypes.byref(value),
                                       speeds.ctypes.data_as(_DOUBLE_P))
        return value.value, speeds
