"""Batch throughput: many vehicles simulated at once with CasADi ``Function.map``.

Each vehicle is the production car with the smooth-gear model
(:attr:`speedmpc.models.dynamics.VehicleModel.ode_smooth`) integrated by a fixed-step RK4 written in
CasADi; a run of ``duration`` seconds is one ``mapaccum`` over the steps, compiled to C
(CasADi's ``jit`` with the ``shell`` compiler, where a C compiler is found) and mapped over
the vehicles with ``thread`` parallelisation. The step is the same arithmetic as four
calls of ``ode_smooth``, arranged once: common subexpressions of the four stages are
computed once (``casadi.cse``) and what depends only on the inputs and disturbances, which
are held over a run (grade forces, shift speeds of the throttle, the brake force), is
computed once per run (``casadi.extract_parametric``). Vehicles differ in payload, grade and constant
throttle. Throughput is vehicle-seconds simulated per wall second, and per core used.

The batch is checked against single-vehicle runs of a few of its vehicles: the same RK4 map
called for one vehicle (must agree to rounding) and a tight CVODES integration of the same
right-hand side (the accuracy of the fixed step).
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from speedmpc.benchmarks.timing import timing_stats
from speedmpc.models.compiled import NumpyCall
from speedmpc.models.dynamics import VehicleModel

JIT_FLAGS = ["-O3", "-march=native", "-fno-semantic-interposition", "-fno-math-errno"]
"""C compiler flags of the jit. The shared object is built with ``-fPIC``, where gcc would
otherwise call CasADi's small helpers (``casadi_sq``, ``casadi_fabs``) through the PLT instead of
inlining them; ``-fno-math-errno`` inlines ``sqrt``; ``-march=native`` allows FMA contraction
(results change at rounding level only)."""
JIT_OPTIONS = {"jit": True, "compiler": "shell", "jit_options": {"flags": JIT_FLAGS, "linker_flags": ["-lm"]},
               "jit_cleanup": True}
"""CasADi options that compile a function to C with the system compiler (``-lm``: the current libm symbols)."""
CHECKED_VEHICLES = 3
"""How many vehicles of the batch are re-simulated alone."""


def rk4_step(model: VehicleModel, dt: float) -> ca.Function:
    """``(x, u, d) -> x`` after one RK4 step of ``dt`` seconds of ``model.ode_smooth``."""
    x, u, d = ca.SX.sym("x", 3), ca.SX.sym("u", 2), ca.SX.sym("d", 3)
    f = model.ode_smooth
    k1 = f(x, u, d)
    k2 = f(x + dt / 2 * k1, u, d)
    k3 = f(x + dt / 2 * k2, u, d)
    k4 = f(x + dt * k3, u, d)
    xf = ca.cse(x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4))  # the stages share what depends on (u, d)
    return ca.Function("rk4_step", [x, u, d], [xf], ["x", "u", "d"], ["xf"])


def held_input_split(step: ca.Function) -> tuple[ca.Function, ca.Function]:
    """Split a step ``(x, u, d) -> xf`` into what depends on ``(u, d)`` only and the rest.

    Returns ``constants: (u, d) -> c`` and ``step: (x, u, d, c) -> xf``; ``step(x, u, d,
    constants(u, d))`` is the same arithmetic as the original step.
    """
    x, u, d = step.sx_in()
    xf, symbols, definitions = ca.extract_parametric(step(x, u, d), ca.vertcat(u, d))
    c = ca.vertcat(*symbols)
    constants = ca.Function("held_constants", [u, d], [ca.vertcat(*definitions)], ["u", "d"], ["c"])
    return constants, ca.Function("rk4_step_held", [x, u, d, c], [xf], ["x", "u", "d", "c"], ["xf"])


def vehicle_run(model: VehicleModel, dt: float, steps: int, compile_c: bool) -> tuple[ca.Function, str]:
    """``(x0, u, d) -> states`` (3 x steps) of one vehicle, compiled to C if asked and possible.

    Returns the function and how it is evaluated (``"jit C"`` or ``"CasADi virtual machine"``).
    """
    constants, step = held_input_split(rk4_step(model, dt))
    run = step.mapaccum("vehicle_run", steps)
    # inputs, disturbances and their constants held over the run: one column per vehicle,
    # as Function.map splits them, repeated over the steps by mapaccum
    x, u, d = ca.MX.sym("x", 3), ca.MX.sym("u", 2), ca.MX.sym("d", 3)
    states = run(x, u, d, constants(u, d))
    held = ca.Function("vehicle_run", [x, u, d], [states], ["x0", "u", "d"], ["states"])
    if not compile_c:
        return held, "CasADi virtual machine"
    try:
        compiled = ca.Function("vehicle_run_c", [x, u, d], [states], ["x0", "u", "d"], ["states"], JIT_OPTIONS)
        compiled(np.zeros(3), [0.5, 0.0], [0.0, 0.0, 0.0])
    except RuntimeError as exc:  # no working C compiler: measure the virtual machine instead
        return held, f"CasADi virtual machine (jit failed: {str(exc).splitlines()[0][:80]})"
    return compiled, "jit C"


def fleet(count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Initial states, inputs and disturbances of ``count`` vehicles (seeded).

    All start at rest; throttle uniform in [0.3, 1], grade in [-3, +5] %, payload in [0, 500] kg.
    """
    rng = np.random.default_rng(0)
    x0 = np.zeros((3, count))
    u = np.vstack([rng.uniform(0.3, 1.0, count), np.zeros(count)])
    d = np.vstack([np.arctan(rng.uniform(-0.03, 0.05, count)), np.zeros(count), rng.uniform(0.0, 500.0, count)])
    return x0, u, d


def run(model: VehicleModel, vehicles: int, duration: float, dt: float, repeats: int, threads: int,
        compile_c: bool = True) -> dict:
    """Measure the batch and check it against single-vehicle simulation.

    Parameters
    ----------
    model : VehicleModel
    vehicles : int
        Vehicles simulated at once.
    duration : float
        Simulated time per vehicle [s].
    dt : float
        RK4 step [s].
    repeats : int
        Timed batch calls.
    threads : int
        Threads of the ``thread`` map (cores used).
    compile_c : bool
        Compile the vehicle run to C with CasADi's jit.

    Returns
    -------
    dict
        Timing statistics of one batch call, ``vehicle_s_per_wall_s`` (median),
        ``vehicle_s_per_wall_s_per_core``, and ``check`` with the largest speed differences
        of the checked vehicles to a single-vehicle run of the same map and to CVODES.
    """
    steps = int(round(duration / dt))
    single, evaluation = vehicle_run(model, dt, steps, compile_c)
    batch = single.map(vehicles, "thread", threads) if threads > 1 else single.map(vehicles)
    x0, u, d = fleet(vehicles)
    call = NumpyCall(batch)  # no conversion to and from DM: that takes longer than the simulation
    times, states = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        states = call(x0, u, d)[0]
        times.append(time.perf_counter() - start)
    wall = float(np.median(times))
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 5)
    dae = {"x": x, "p": p, "ode": model.ode_smooth(x, p[0:2], p[2:5])}
    grid = dt * np.arange(1, steps + 1)
    reference = ca.integrator("reference", "cvodes", dae, 0.0, grid, {"abstol": 1e-10, "reltol": 1e-10})
    same_map, vs_cvodes = 0.0, 0.0
    for j in np.linspace(0, vehicles - 1, CHECKED_VEHICLES).astype(int):
        mine = states[:, j * steps : (j + 1) * steps]
        alone = np.array(single(x0[:, j], u[:, j], d[:, j]))
        exact = np.array(reference(x0=x0[:, j], p=np.concatenate([u[:, j], d[:, j]]))["xf"])
        same_map = max(same_map, float(np.max(np.abs(mine[1] - alone[1]))))
        vs_cvodes = max(vs_cvodes, float(np.max(np.abs(mine[1] - exact[1]))))
    throughput = vehicles * duration / wall
    return {
        "benchmark": f"batch: {vehicles} cars x {duration:g} s, RK4 dt = {dt:g} s, smooth gears",
        **timing_stats(times),
        "vehicles": vehicles,
        "simulated_s_per_vehicle": duration,
        "rk4_steps_per_vehicle": steps,
        "threads": threads,
        "evaluation": evaluation,
        "vehicle_s_per_wall_s": throughput,
        "vehicle_s_per_wall_s_per_core": throughput / threads,
        "check": {
            "vehicles_checked": CHECKED_VEHICLES,
            "max_speed_difference_same_map_mps": same_map,
            "max_speed_error_vs_cvodes_1e-10_mps": vs_cvodes,
        },
    }
