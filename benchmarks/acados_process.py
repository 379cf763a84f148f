"""The acados side of the acados benchmark variants: the MPC's OCP stated stage-wise, generated, built and replayed.

This file runs as a script inside the acados environment (:func:`speedmpc.benchmarks.acados_variant.acados_venv`),
whose ``casadi`` is the one acados vendors (3.6.7): ``python acados_process.py JOB_FOLDER``. It mounts the
project's packages from the folders the job names (so it always runs the caller's code), builds the problem with
:func:`speedmpc.mpc.controllers.nmpc.controller.build_problem`, states it for acados
(:class:`AugmentedOCP`), lets acados generate and build the solver, evaluates the generated one-step map at the
job's check points and replays the job's parameter vectors in the C harness ``acados_c/replay.c``.
:class:`AugmentedOCP` and its helpers import no acados: the main process's tests use them with the project's
CasADi.

The stage-wise statement of :class:`speedmpc.mpc.controllers.nmpc.problem.SpeedTrackingProblem`: acados' costs
and constraints see one stage ``(x_k, u_k)`` at a time, so the state carries what the rate and jerk terms need,
``x = [v, load, e_prev, v_prev, a_prev]`` with ``e_prev = e_{k-1}``, ``v_prev = v_{k-1}`` and
``a_prev = a_{k-2} = (v_{k-1} - v_{k-2}) / Ts``; ``u = [e]``. The dynamics are the problem's own ``stage``
function (``integrator_type = "DISCRETE"``) for ``[v, load]`` and the shifts for the rest. At stage ``k``:

* cost (``NONLINEAR_LS``, ``½ yᵀ W y``): ``y = [v_k - v_ref,k, e_k - e_prev]`` with ``W = diag(2 w_speed, 2 w_rate)``,
  at stage 0 ``W_0 = diag(0, 2 w_rate)`` (``v_0`` is no decision), at ``N`` ``y_e = [v_N - v_ref,N]``;
* soft rows ``h`` (acados' slack cost ``½ Z s² + z s``, so ``Z = 2 ρ2``, ``z = ρ1``):
  the acceleration ``a_{k-1} = (v_k - v_prev)/Ts ∈ [-d_max, a_max]`` (one two-sided row for the problem's
  ``accel`` and ``decel`` rows), the jerk ``jerk_on · (a_{k-1} - a_prev)/Ts ∈ [-j_max, j_max]`` (``jerk_on = 0``
  at the stages ``≤ JERK_FROM``, where the problem has no jerk row), optionally the speed limit
  ``v_k - v_lim,k ≤ 0``, and the brake row ``e_k ≥ 0`` with ``z_l = w_brake``, ``Z = 0``;
* hard bounds ``-1 ≤ e_k ≤ 1``; ``x_0`` fixed to ``[v0, load0, effort_prev, v0, 0]`` (so the stage-0 rows are 0).

The converged SQP's Hessian is exact (``EXACT``, projected onto positive definiteness, ``PROJECT``): with
Gauss-Newton the dynamics' curvature is lost (the rounded split of the effort, the smooth gear logic), and on
the benchmark's reference steps full Gauss-Newton steps diverge (HPIPM reports NaN) while backtracking ones stall at the
iteration cap. The converged SQP takes ``MERIT_BACKTRACKING`` steps (marked preliminary in this acados version),
the RTI one full Gauss-Newton step (with the exact Hessian its full steps failed in HPIPM from the first
reference step on).

The stage parameters are :data:`STAGE_PARAMETERS`, taken from the project's parameter vector by
:meth:`AugmentedOCP.stage_parameters`.
"""

from __future__ import annotations

import ctypes
import importlib.util
import json
import os
import pickle
import subprocess
import sys
import time
import types
from pathlib import Path

import casadi as ca
import numpy as np

MODEL_NAME = "speedtrack"
"""Name of the acados model: the generated solver's functions are ``speedtrack_acados_*``."""
STATES = ("v", "load", "effort_prev", "v_prev", "a_prev")
"""The augmented state."""
STAGE_PARAMETERS = ("grade", "wind", "payload", "schedule", "gear", "v_ref", "v_lim", "jerk_on")
"""acados' parameters of one stage."""
NO_LOWER_BOUND = -1e6
"""Lower bound [m/s] of the speed-limit row (the problem bounds it from above only)."""
SQP_MAX_ITER = 100
"""Iteration cap of the converged SQP variant."""
SQP_TOLERANCE = 1e-6
"""Stationarity, equality, inequality and complementarity tolerances of the converged SQP variant."""
QP_MAX_ITER = 100
"""Iteration cap of HPIPM."""
OUTPUT_COLUMNS = ("status", "iterations", "time_tot", "wall")
"""Columns of the harness's output before the N efforts of the plan."""
SOLVERS = {"sqp": "SQP", "rti": "SQP_RTI"}
"""acados' ``nlp_solver_type`` of each variant."""


def _unique(problem, kind: str, values: np.ndarray) -> float:
    chosen = values[[i for i, k in enumerate(problem.row_kinds) if k == kind]]
    if chosen.size == 0 or np.ptp(chosen) != 0.0:
        raise ValueError(f"AugmentedOCP: the problem's {kind!r} rows do not share one value ({chosen})")
    return float(chosen[0])


class AugmentedOCP:
    """The problem of a :class:`~speedmpc.mpc.controllers.nmpc.problem.SpeedTrackingProblem` stated stage-wise.

    The limits and the slack weights are read from the problem's soft rows (their offsets and ``rho1``,
    ``rho2``), the least-squares weights from its ``weights``; see the module docstring for the statement.

    Parameters
    ----------
    problem : SpeedTrackingProblem

    Attributes
    ----------
    x, u, p : casadi.SX
        The augmented state, the effort and the stage parameters.
    dynamics, y, h, h_e : casadi.SX
        The discrete dynamics, the least-squares residual, the soft rows of stages ``0 .. N-1`` and of ``N``.
    W, W_0, W_e : numpy.ndarray
        The least-squares weights of stages ``1 .. N-1``, 0 and ``N``.
    lh, uh, Zl, Zu, zl, zu : numpy.ndarray
        Bounds and slack weights of ``h`` (those of ``h_e`` are the same without the brake row, ``*_e``).
    """

    def __init__(self, problem):
        self.problem = problem
        self.horizon, self.layout = problem.horizon, problem.layout
        ts, w = problem.sample_time, problem.weights
        offset = np.asarray(problem.row_offset, dtype=float).ravel()
        rho1, rho2 = np.asarray(problem.rho1, dtype=float), np.asarray(problem.rho2, dtype=float)
        accel, decel = -_unique(problem, "accel", offset), -_unique(problem, "decel", offset)
        jerk = -_unique(problem, "jerk", offset)
        self.speed_limit = "speed_limit" in problem.row_kinds
        kinds = ("accel", "jerk", "speed_limit") if self.speed_limit else ("accel", "jerk")
        self.x = ca.SX.sym("x", len(STATES))
        self.u = ca.SX.sym("u", 1)
        self.p = ca.SX.sym("p", len(STAGE_PARAMETERS))
        v, load, effort_prev, v_prev, a_prev = (self.x[i] for i in range(len(STATES)))
        e = self.u[0]
        q = {name: self.p[i] for i, name in enumerate(STAGE_PARAMETERS)}
        xf = problem.stage(ca.vertcat(v, load), e, ca.vertcat(q["grade"], q["wind"], q["payload"]),
                           ca.vertcat(q["schedule"], q["gear"]))[0]
        self.dynamics = ca.vertcat(xf[0], xf[1], e, v, (v - v_prev) / ts)
        self.y = ca.vertcat(v - q["v_ref"], e - effort_prev)
        self.y_e = v - q["v_ref"]
        self.W = np.diag([2.0 * w.w_speed, 2.0 * w.w_rate])
        self.W_0 = np.diag([0.0, 2.0 * w.w_rate])
        self.W_e = np.array([[2.0 * w.w_speed]])
        acceleration = (v - v_prev) / ts
        rows = {"accel": acceleration, "jerk": q["jerk_on"] * (acceleration - a_prev) / ts,
                "speed_limit": v - q["v_lim"]}
        bounds = {"accel": (-decel, accel), "jerk": (-jerk, jerk), "speed_limit": (NO_LOWER_BOUND, 0.0)}
        self.h_e = ca.vertcat(*(rows[kind] for kind in kinds))
        self.h = ca.vertcat(self.h_e, e)
        self.lh_e = np.array([bounds[kind][0] for kind in kinds])
        self.uh_e = np.array([bounds[kind][1] for kind in kinds])
        self.lh, self.uh = np.append(self.lh_e, 0.0), np.append(self.uh_e, 1.0)
        # the problem's rows behind each side: the accel row's lower side is the decel row
        lower = {"accel": "decel", "jerk": "jerk", "speed_limit": "speed_limit"}
        self.zl_e = np.array([_unique(problem, lower[kind], rho1) for kind in kinds])
        self.Zl_e = np.array([2.0 * _unique(problem, lower[kind], rho2) for kind in kinds])
        self.zu_e = np.array([_unique(problem, kind, rho1) for kind in kinds])
        self.Zu_e = np.array([2.0 * _unique(problem, kind, rho2) for kind in kinds])
        # the brake row e >= 0 (its upper side, e <= 1, is the hard bound's)
        w_brake, z_brake = _unique(problem, "brake", rho1), 2.0 * _unique(problem, "brake", rho2)
        self.zl, self.Zl = np.append(self.zl_e, w_brake), np.append(self.Zl_e, z_brake)
        self.zu, self.Zu = np.append(self.zu_e, w_brake), np.append(self.Zu_e, z_brake)
        self._functions = {
            "f": ca.Function("f", [self.x, self.u, self.p], [self.dynamics]),
            "y": ca.Function("y", [self.x, self.u, self.p], [self.y]),
            "y_e": ca.Function("y_e", [self.x, self.p], [self.y_e]),
            "h": ca.Function("h", [self.x, self.u, self.p], [self.h]),
            "h_e": ca.Function("h_e", [self.x, self.p], [self.h_e]),
        }

    def stage_parameters(self, params: np.ndarray) -> np.ndarray:
        """The ``(N + 1, len(STAGE_PARAMETERS))`` stage parameters of the project's parameter vector ``p``."""
        from speedmpc.mpc.controllers.nmpc.problem import JERK_FROM, NO_LIMIT

        n = self.horizon
        block = self.layout.unpack(np.asarray(params, dtype=float))
        stage = np.zeros((n + 1, len(STAGE_PARAMETERS)))
        column = {name: i for i, name in enumerate(STAGE_PARAMETERS)}
        for name in ("grade", "wind", "schedule"):
            stage[:n, column[name]] = block[name]
        stage[:, column["payload"]] = block["payload"][0]
        stage[:, column["gear"]] = block["gear"][0]
        stage[:, column["v_ref"]] = block["v_ref"]
        stage[:, column["v_lim"]] = block["v_lim"]
        stage[0, column["v_lim"]] = NO_LIMIT  # v_0 is measured: the problem limits v_1 .. v_N
        stage[JERK_FROM + 1:, column["jerk_on"]] = 1.0  # the jerk row of interval k is at stage k + 1
        return stage

    def initial_state(self, params: np.ndarray) -> np.ndarray:
        """The augmented ``x_0`` of the project's parameter vector: ``[v0, load0, effort_prev, v0, 0]``."""
        block = self.layout.unpack(np.asarray(params, dtype=float))
        v0, load0 = block["x0"]
        return np.array([v0, load0, block["effort_prev"][0], v0, 0.0])

    def objective(self, efforts: np.ndarray, params: np.ndarray) -> float:
        """acados' objective at ``efforts`` with the slacks at their optimum (the rollout from :meth:`initial_state`).

        Equal to the problem's ``merit(efforts, params)`` (the tests check it).
        """
        f = self._functions
        stage = self.stage_parameters(params)
        x = self.initial_state(params)
        total = 0.0
        for k in range(self.horizon):
            u = np.array([efforts[k]])
            y = np.array(f["y"](x, u, stage[k])).ravel()
            total += 0.5 * y @ (self.W_0 if k == 0 else self.W) @ y
            total += _slack_cost(np.array(f["h"](x, u, stage[k])).ravel(), self.lh, self.uh, self.Zl, self.Zu,
                                 self.zl, self.zu)
            x = np.array(f["f"](x, u, stage[k])).ravel()
        y = np.array(f["y_e"](x, stage[-1])).ravel()
        total += 0.5 * y @ self.W_e @ y
        total += _slack_cost(np.array(f["h_e"](x, stage[-1])).ravel(), self.lh_e, self.uh_e, self.Zl_e, self.Zu_e,
                             self.zl_e, self.zu_e)
        return float(total)


def _slack_cost(h, lh, uh, Zl, Zu, zl, zu) -> float:
    lower, upper = np.maximum(lh - h, 0.0), np.maximum(h - uh, 0.0)
    return float(0.5 * Zl @ lower**2 + zl @ lower + 0.5 * Zu @ upper**2 + zu @ upper)


def acados_ocp(formulation: AugmentedOCP, solver: str, directory: Path):
    """The ``AcadosOcp`` of a formulation for ``solver`` (``"sqp"`` or ``"rti"``), generating into ``directory``."""
    from acados.acados_template import AcadosModel, AcadosOcp

    f = formulation
    model = AcadosModel()
    model.name = MODEL_NAME
    model.x, model.u, model.p = f.x, f.u, f.p
    model.disc_dyn_expr = f.dynamics
    model.cost_y_expr_0 = model.cost_y_expr = f.y
    model.cost_y_expr_e = f.y_e
    model.con_h_expr, model.con_h_expr_e = f.h, f.h_e
    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = f.horizon
    ocp.cost.cost_type_0 = ocp.cost.cost_type = ocp.cost.cost_type_e = "NONLINEAR_LS"
    ocp.cost.W_0, ocp.cost.W, ocp.cost.W_e = f.W_0, f.W, f.W_e
    ocp.cost.yref_0 = ocp.cost.yref = np.zeros(2)
    ocp.cost.yref_e = np.zeros(1)
    ocp.constraints.idxbu = np.array([0])
    ocp.constraints.lbu, ocp.constraints.ubu = np.array([-1.0]), np.array([1.0])
    ocp.constraints.x0 = np.zeros(len(STATES))
    ocp.constraints.lh, ocp.constraints.uh = f.lh, f.uh
    ocp.constraints.lh_e, ocp.constraints.uh_e = f.lh_e, f.uh_e
    ocp.constraints.idxsh = np.arange(len(f.lh))
    ocp.constraints.idxsh_e = np.arange(len(f.lh_e))
    ocp.cost.Zl, ocp.cost.Zu, ocp.cost.zl, ocp.cost.zu = f.Zl, f.Zu, f.zl, f.zu
    ocp.cost.Zl_e, ocp.cost.Zu_e, ocp.cost.zl_e, ocp.cost.zu_e = f.Zl_e, f.Zu_e, f.zl_e, f.zu_e
    ocp.parameter_values = np.zeros(len(STAGE_PARAMETERS))
    options = ocp.solver_options
    options.tf = f.horizon * f.problem.sample_time
    options.integrator_type = "DISCRETE"
    options.hessian_approx = "EXACT" if solver == "sqp" else "GAUSS_NEWTON"
    options.regularize_method = "PROJECT" if solver == "sqp" else "NO_REGULARIZE"
    options.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    options.qp_solver_iter_max = QP_MAX_ITER
    options.nlp_solver_type = SOLVERS[solver]
    options.globalization = "MERIT_BACKTRACKING" if solver == "sqp" else "FIXED_STEP"
    options.print_level = 0
    if solver == "sqp":
        options.nlp_solver_max_iter = SQP_MAX_ITER
        options.nlp_solver_tol_stat = options.nlp_solver_tol_eq = SQP_TOLERANCE
        options.nlp_solver_tol_ineq = options.nlp_solver_tol_comp = SQP_TOLERANCE
    ocp.code_export_directory = str(directory)
    return ocp


def mount_packages(folders: dict[str, str]) -> None:
    """Make ``speedmpc.<name>`` import from the given folders (the caller's source tree), without installing it."""
    root = sys.modules.setdefault("speedmpc", types.ModuleType("speedmpc"))
    root.__path__ = []
    for name, folder in folders.items():
        spec = importlib.util.spec_from_file_location(f"speedmpc.{name}", Path(folder) / "__init__.py",
                                                      submodule_search_locations=[folder])
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
        setattr(root, name, module)


def one_step_values(library: Path, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The generated solver's compiled discrete dynamics (``speedtrack_dyn_disc_phi_fun``) at rows of points."""
    lib = ctypes.CDLL(str(library))
    name = f"{MODEL_NAME}_dyn_disc_phi_fun"
    function, work = getattr(lib, name), getattr(lib, f"{name}_work")
    sizes = [ctypes.c_longlong() for _ in range(4)]
    work.argtypes = [ctypes.POINTER(ctypes.c_longlong)] * 4
    work(*sizes)
    n_arg, n_res, n_iw, n_w = (max(int(s.value), 1) for s in sizes)
    iw, w = (ctypes.c_longlong * n_iw)(), (ctypes.c_double * n_w)()
    double_p = ctypes.POINTER(ctypes.c_double)
    out = np.empty((len(x), len(STATES)))
    for i in range(len(x)):
        inputs = [np.ascontiguousarray(a[i], dtype=float) for a in (x, u, p)]
        result = np.empty(len(STATES))
        arg = (double_p * n_arg)(*(a.ctypes.data_as(double_p) for a in inputs))
        res = (double_p * n_res)(result.ctypes.data_as(double_p))
        if function(arg, res, iw, w, 0):
            raise RuntimeError(f"{name} failed")
        out[i] = result
    return out


def build_harness(source: Path, solver_folder: Path, acados_dir: Path) -> Path:
    """Compile the C replay harness against the generated solver; returns the program."""
    program = solver_folder / "replay"
    include = acados_dir / "include"
    lib = acados_dir / "lib"
    command = [
        os.environ.get("CC", "cc"), "-O2", "-std=c99", "-o", str(program), str(source),
        f"-I{solver_folder}", f"-I{include}", f"-I{include / 'acados'}", f"-I{include / 'blasfeo' / 'include'}",
        f"-I{include / 'hpipm' / 'include'}", f"-L{solver_folder}", f"-lacados_ocp_solver_{MODEL_NAME}",
        f"-L{lib}", "-lacados", "-lhpipm", "-lblasfeo", "-lm", f"-Wl,-rpath,{solver_folder}", f"-Wl,-rpath,{lib}",
    ]
    subprocess.run(command, check=True, capture_output=True, text=True)
    return program


def run(job_folder: Path) -> None:
    """Carry out the job in ``job_folder`` (``job.json``; see :mod:`speedmpc.benchmarks.acados_variant`)."""
    job = json.loads((job_folder / "job.json").read_text())
    mount_packages(job["packages"])
    import acados
    from acados.acados_template import AcadosOcpSolver

    from speedmpc.models.dynamics import build_vehicle
    from speedmpc.mpc.controllers.nmpc.controller import build_problem

    with open(job_folder / "problem.pkl", "rb") as handle:
        vehicle, settings = pickle.load(handle)
    formulation = AugmentedOCP(build_problem(build_vehicle(vehicle), settings))
    solver_folder = job_folder / "solver"
    start = time.perf_counter()
    ocp = acados_ocp(formulation, job["solver"], solver_folder)
    solver = AcadosOcpSolver(ocp, json_file=str(job_folder / "ocp.json"), verbose=False)
    build_s = time.perf_counter() - start
    library = solver_folder / f"libacados_ocp_solver_{MODEL_NAME}.so"
    del solver
    points = np.load(job_folder / "points.npz")
    np.save(job_folder / "one_step.npy", one_step_values(library, points["x"], points["u"], points["p"]))
    params = np.load(job_folder / "parameters.npy")
    stage = np.stack([formulation.stage_parameters(p) for p in params])
    x0 = np.stack([formulation.initial_state(p) for p in params])
    stage.tofile(job_folder / "stage_parameters.bin")
    x0.tofile(job_folder / "x0.bin")
    program = build_harness(Path(job["harness"]), solver_folder, Path(acados.DIR))
    subprocess.run([str(program), str(len(params)), str(job_folder / "stage_parameters.bin"),
                    str(job_folder / "x0.bin"), str(job_folder / "replay.bin")], check=True, capture_output=True,
                   text=True)
    replay = np.fromfile(job_folder / "replay.bin").reshape(len(params), len(OUTPUT_COLUMNS) + formulation.horizon)
    np.save(job_folder / "replay.npy", replay)
    (job_folder / "result.json").write_text(json.dumps({"build_s": build_s, "casadi": ca.__version__}))


if __name__ == "__main__":
    run(Path(sys.argv[1]))
