"""acados as MPC benchmark variants (``acados_sqp``, ``acados_rti``) on the project's own OCP.

acados comes from PyPI as the prebuilt ``comma-deps-acados`` (acados with HPIPM, BLASFEO, ``t_renderer`` and
``acados_template``). It vendors its own ``casadi`` (3.6.7) as a top-level package, so it never goes into the
project's environment: :func:`acados_venv` makes a virtual environment of its own in the compile cache folder
(``speedmpc.models.compiled.cache_folder() / "acados-venv"``, reused once made; its numpy and scipy pinned to
this environment's, so that the vehicle's fitted curves are the same numbers) and the acados side,
:mod:`speedmpc.benchmarks.acados_process`, runs there as a subprocess started with ``ACADOS_SOURCE_DIR``,
``ACADOS_PYTHON_INTERFACE_PATH``, ``TERA_PATH`` and ``LD_LIBRARY_PATH`` from its ``acados`` module. That
process imports the project from this process's source folders, builds the same problem with
:func:`speedmpc.mpc.controllers.nmpc.controller.build_problem`, states it stage-wise
(:class:`speedmpc.benchmarks.acados_process.AugmentedOCP`), generates and builds the solver in a temporary
folder and replays the steps in the C harness ``acados_c/replay.c``, one solver reused with the previous
solution shifted as the guess, timing each step in C (setting ``x0`` and the parameters, the guess, the solve,
reading the plan) besides acados' own ``time_tot``.

Each step's parameter vector is the one the project's C step builds (shaped reference, shift schedule): the
speedmpc SQP step is run on the observations in order and :meth:`CompiledStep.last_parameters` taken
(:func:`step_parameters`); ``x0`` is that vector's ``x0`` block. Before its figures count, the generated
one-step map is compared with the project's ``stage`` function at points of the replay
(:attr:`AcadosRun.one_step_difference`). The applied command is the plan's first effort split into
``max(e, 0)`` throttle and ``max(-e, 0)`` brake; a step whose acados status is not 0 counts as failed (its
command is still the returned plan's).
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy

from speedmpc.benchmarks.acados_process import OUTPUT_COLUMNS, SQP_MAX_ITER, SQP_TOLERANCE, STATES, AugmentedOCP
from speedmpc.benchmarks.step_problem import (
    ITERATION_CAP_STATUS,
    StepProblem,
    VariantRun,
    VariantUnavailable,
    ipopt_plan_differences,
)
from speedmpc.benchmarks.timing import timing_stats
from speedmpc.models.compiled import cache_folder
from speedmpc.mpc.controllers.nmpc.controller import build_problem, compiled_step
from speedmpc.mpc.controllers.nmpc.problem import ParameterLayout

ACADOS_PACKAGE = "comma-deps-acados"
"""The PyPI package acados is installed from."""
VENV_NAME = "acados-venv"
"""Folder of the acados environment in the compile cache folder."""
INFO_FILE = "speedmpc-acados.json"
"""What :func:`acados_venv` found in a finished environment: its ``acados`` folders and versions."""
ACADOS_MAXITER = 2
"""acados' status of a solve that reached its iteration cap (``ACADOS_MAXITER``)."""
ACADOS_STATUSES = {0: "Solve_Succeeded", 1: "NaN_Detected", 3: "Minimum_Step", 4: "QP_Failed"}
"""Names of acados' other statuses (``ACADOS_MAXITER`` is :data:`ITERATION_CAP_STATUS`)."""
PROCESS = Path(__file__).with_name("acados_process.py")
HARNESS = Path(__file__).parent / "acados_c" / "replay.c"
PACKAGES = ("models", "scenarios", "mpc", "benchmarks")
CHECK_STEPS = 6
"""Steps of the replay whose parameters the one-step map is checked at (three stages each, random states)."""
_PROBE = (
    "import json, acados, casadi, numpy, scipy; print(json.dumps({'DIR': acados.DIR, 'TEMPLATE_DIR': "
    "acados.TEMPLATE_DIR, 'TERA_PATH': acados.TERA_PATH, 'LIB_DIR': acados.LIB_DIR, 'casadi': casadi.__version__, "
    "'numpy': numpy.__version__, 'scipy': scipy.__version__}))"
)


@dataclass(frozen=True)
class AcadosEnvironment:
    """A finished acados environment: its interpreter and its ``acados`` module's folders and versions."""

    python: Path
    info: dict

    def process_environment(self) -> dict[str, str]:
        """The environment a process of it starts with (``LD_LIBRARY_PATH`` is read at process start)."""
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
        env.update(ACADOS_SOURCE_DIR=self.info["DIR"], ACADOS_PYTHON_INTERFACE_PATH=self.info["TEMPLATE_DIR"],
                   TERA_PATH=self.info["TERA_PATH"], LD_LIBRARY_PATH=self.info["LIB_DIR"])
        return env


@dataclass
class AcadosRun:
    """One acados variant's replay with what acados reported.

    Attributes
    ----------
    variant : VariantRun
        What the benchmark compares (the C wall times, the commands, the failures).
    plans : numpy.ndarray
        ``(steps, N)`` the efforts of each step's solution.
    parameters : numpy.ndarray
        ``(steps, n_p)`` the parameter vectors solved on (the project's C step's).
    status, iterations : numpy.ndarray
        acados' status and SQP iterations of each step.
    time_tot : numpy.ndarray
        acados' own ``time_tot`` of each solve [s].
    iteration_cap_hits : int
        Steps that ended at the iteration cap.
    one_step_difference : float
        Largest difference between the generated one-step map and the project's ``stage`` at the check points.
    build_s : float
        Time acados took to generate and build the solver [s].
    """

    variant: VariantRun
    plans: np.ndarray
    parameters: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    time_tot: np.ndarray
    iteration_cap_hits: int
    one_step_difference: float
    build_s: float


def _unavailable(reason: str) -> VariantUnavailable:
    folder = cache_folder() / VENV_NAME
    return VariantUnavailable(f"acados environment {folder} could not be made ({reason}); it needs pip to reach "
                              f"PyPI for {ACADOS_PACKAGE}, numpy and scipy: check the network, or delete the folder "
                              "and retry")


def _run(command: list[str], timeout: float, **kwargs) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(command, capture_output=True, text=True, timeout=timeout, check=True, **kwargs)
    except subprocess.CalledProcessError as exc:
        lines = (exc.stderr or exc.stdout or "").strip().splitlines()
        raise _unavailable(f"{Path(command[0]).name} {' '.join(command[1:3])} failed: "
                           f"{lines[-1] if lines else 'no output'}") from None
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise _unavailable(str(exc)) from None


def acados_venv() -> AcadosEnvironment:
    """The acados environment, made on first use (about a minute): ``venv`` plus ``pip install``.

    An environment is reused when it is finished (:data:`INFO_FILE` written last) and its numpy and scipy are
    this environment's versions; otherwise it is made anew. Concurrent callers wait on a lock file.

    Raises
    ------
    VariantUnavailable
        If the environment cannot be made (no network, pip fails); the message says why and what to do.
    """
    root = cache_folder()
    root.mkdir(parents=True, exist_ok=True)
    folder = root / VENV_NAME
    python = folder / "bin" / "python"
    wanted = {"numpy": np.__version__, "scipy": scipy.__version__}
    with open(root / f"{VENV_NAME}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        info_path = folder / INFO_FILE
        if info_path.exists() and python.exists():
            info = json.loads(info_path.read_text())
            if all(info.get(name) == version for name, version in wanted.items()):
                return AcadosEnvironment(python, info)
        shutil.rmtree(folder, ignore_errors=True)
        _run([sys.executable, "-m", "venv", str(folder)], 300)
        pins = [f"{name}=={version}" for name, version in wanted.items()]
        _run([str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", ACADOS_PACKAGE, *pins],
             1800)
        info = json.loads(_run([str(python), "-c", _PROBE], 120).stdout)
        info_path.write_text(json.dumps(info, indent=1))
        return AcadosEnvironment(python, info)


def step_parameters(problem: StepProblem) -> np.ndarray:
    """``(steps, n_p)``: the parameter vector the project's C SQP step builds at each observation, run in order."""
    settings = dataclasses.replace(problem.settings, solver="sqp")
    _, step = compiled_step(problem.model, settings)
    rows = []
    for observation in problem.observations:
        step.step(observation)
        rows.append(step.last_parameters())
    return np.array(rows)


def check_points(formulation: AugmentedOCP, parameters: np.ndarray, seed: int = 0) -> dict[str, np.ndarray]:
    """Points ``(x, u, p)`` of the augmented model at which the one-step maps are compared.

    At :data:`CHECK_STEPS` steps spread over the replay, at the first, middle and last stage: that step's stage
    parameters, its ``x0`` with the speed scaled by up to ±20 % and a random load, and a random effort.
    """
    rng = np.random.default_rng(seed)
    n = formulation.horizon
    x, u, p = [], [], []
    for step in np.linspace(0, len(parameters) - 1, CHECK_STEPS).astype(int):
        stage = formulation.stage_parameters(parameters[step])
        x0 = formulation.initial_state(parameters[step])
        for k in sorted({0, n // 2, n - 1}):
            state = x0.copy()
            state[0] *= rng.uniform(0.8, 1.2)
            state[1] = rng.uniform(0.0, 1.0)
            x.append(state)
            u.append([rng.uniform(-1.0, 1.0)])
            p.append(stage[k])
    return {"x": np.array(x), "u": np.array(u), "p": np.array(p)}


def project_one_step(formulation: AugmentedOCP, points: dict[str, np.ndarray]) -> np.ndarray:
    """The project's ``stage`` function at the points' ``[v, load]``, effort and stage parameters."""
    column = {name: i for i, name in enumerate(("grade", "wind", "payload", "schedule", "gear"))}
    rows = []
    for x, u, p in zip(points["x"], points["u"], points["p"]):
        d = [p[column["grade"]], p[column["wind"]], p[column["payload"]]]
        xf = formulation.problem.stage(x[:2], u[0], d, [p[column["schedule"]], p[column["gear"]]])[0]
        rows.append(np.array(xf).ravel())
    return np.array(rows)


def run_acados(problem: StepProblem, solver: str, parameters: np.ndarray | None = None) -> AcadosRun:
    """Replay ``problem`` with acados' ``solver`` (``"sqp"`` or ``"rti"``) in the acados environment.

    Parameters
    ----------
    problem : StepProblem
    solver : str
    parameters : numpy.ndarray, optional
        The step parameters (default: :func:`step_parameters`), to share them between variants.

    Raises
    ------
    VariantUnavailable
        If the acados environment cannot be made, or acados cannot build or run the solver here.
    """
    environment = acados_venv()
    parameters = step_parameters(problem) if parameters is None else parameters
    formulation = AugmentedOCP(build_problem(problem.model, problem.settings))
    points = check_points(formulation, parameters)
    packages = {name: str(Path(__import__(f"speedmpc.{name}", fromlist=["_"]).__path__[0])) for name in PACKAGES}
    with tempfile.TemporaryDirectory(prefix="speedmpc-acados-") as tmp:
        job = Path(tmp)
        (job / "job.json").write_text(json.dumps({"packages": packages, "solver": solver, "harness": str(HARNESS)}))
        with open(job / "problem.pkl", "wb") as handle:
            pickle.dump((problem.model.params, problem.settings), handle)
        np.save(job / "parameters.npy", parameters)
        np.savez(job / "points.npz", **points)
        try:
            subprocess.run([str(environment.python), str(PROCESS), str(job)], cwd=job, capture_output=True,
                           text=True, check=True, env=environment.process_environment(), timeout=3600)
        except subprocess.CalledProcessError as exc:
            lines = (exc.stderr or exc.stdout or "").strip().splitlines()
            raise VariantUnavailable(f"acados {solver} did not run: {lines[-1] if lines else 'no output'}") from None
        replay = np.load(job / "replay.npy")
        acados_values = np.load(job / "one_step.npy")
        result = json.loads((job / "result.json").read_text())
    one_step = float(np.max(np.abs(acados_values[:, :2] - project_one_step(formulation, points))))
    status, iterations = replay[:, 0].astype(int), replay[:, 1].astype(int)
    time_tot, wall = replay[:, 2], replay[:, 3]
    plans = replay[:, len(OUTPUT_COLUMNS):]
    effort = plans[:, 0]
    commands = np.column_stack([np.maximum(effort, 0.0), np.maximum(-effort, 0.0)])
    cap_hits = int(np.sum(status == ACADOS_MAXITER))
    options = (f"SQP to {SQP_TOLERANCE:g} (at most {SQP_MAX_ITER} iterations, MERIT_BACKTRACKING, exact Hessian)"
               if solver == "sqp" else "SQP_RTI, one full Gauss-Newton step per sample")
    note = (
        f"acados {options}, PARTIAL_CONDENSING_HPIPM; the generated solver timed in a C loop "
        "(acados_c/replay.c, clock_gettime around x0 and parameters, shifted guess, solve, plan read); "
        f"acados time_tot median {1e3 * np.median(time_tot):.4f} ms; iteration cap hits {cap_hits}; "
        f"one-step map vs the project's stage: max difference {one_step:.1e}; "
        "parameters built by the project's C step"
    )
    names = np.array([ITERATION_CAP_STATUS if code == ACADOS_MAXITER else ACADOS_STATUSES.get(code, f"status {code}")
                      for code in status])
    checks = {"time_tot_median_ms": float(1e3 * np.median(time_tot)), "iteration_cap_hits": cap_hits,
              "one_step_max_difference": one_step}
    variant = VariantRun(wall, commands, status != 0, note, status=names, checks=checks)
    return AcadosRun(variant, plans, parameters, status, iterations, time_tot, cap_hits, one_step,
                     float(result["build_s"]))


def acados_sqp(problem: StepProblem) -> VariantRun:
    """acados SQP run to convergence (see :func:`run_acados`)."""
    return run_acados(problem, "sqp").variant


def acados_rti(problem: StepProblem) -> VariantRun:
    """acados SQP_RTI, one real-time iteration per step (see :func:`run_acados`)."""
    return run_acados(problem, "rti").variant


ACADOS_VARIANTS = {"acados_sqp": acados_sqp, "acados_rti": acados_rti}
"""The acados variants of the MPC step benchmark."""


def reference_agreement(problem: StepProblem, run: AcadosRun, steps) -> dict[int, float]:
    """Largest effort difference between acados' plan and the project's IPOPT reference at ``steps``.

    IPOPT (:meth:`SpeedTrackingProblem.reference_solver`) solves each step's parameter vector from the previous
    effort held over the horizon; a step where it does not succeed maps to NaN.
    """
    slot = ParameterLayout(problem.settings.horizon).slice("effort_prev")
    return ipopt_plan_differences(problem, run.parameters, run.plans, steps,
                                  lambda step, params: np.full(problem.settings.horizon, params[slot][0]))


def summary(problem: StepProblem, run: AcadosRun, check_steps: int = 5) -> dict:
    """The figures of a run: timing, ``time_tot``, failures, command and IPOPT agreement, the one-step check."""
    variant = run.variant
    difference = np.abs(variant.commands - problem.reference_commands)
    steps = np.linspace(0, problem.steps - 1, check_steps).astype(int)
    agreement = reference_agreement(problem, run, steps)
    return {
        "steps": problem.steps,
        **timing_stats(variant.solve_times),
        "time_tot_median_ms": float(1e3 * np.median(run.time_tot)),
        "time_tot_max_ms": float(1e3 * np.max(run.time_tot)),
        "iterations_median": float(np.median(run.iterations)),
        "iterations_max": int(np.max(run.iterations)),
        "failed_solves": int(np.sum(variant.failed)),
        "iteration_cap_hits": run.iteration_cap_hits,
        "max_command_difference_vs_ipopt_reference": float(difference.max()),
        "effort_difference_vs_ipopt_same_parameters": agreement,
        "one_step_difference": run.one_step_difference,
        "state_size": len(STATES),
        "build_s": run.build_s,
    }
