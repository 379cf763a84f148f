"""The LPF baseline beside the controllers: SUMO's CC trajectory, costed on the vehicle.

The LPF (:mod:`speedmpc.mpc.controllers.lpf.laws`) is a kinematic model: it produces the speed trajectory SUMO
(or the thesis) would show for a desired-speed profile, knowing nothing of the vehicle.
To compare it with MPC and PI on equal terms, the trajectory is costed on the plant by
quasi-static inversion: at each sample the wheel force the trajectory needs
(``m_eff a`` + aero + rolling + grade at the sample's position, wind and payload) is turned
into throttle or brake by :class:`speedmpc.mpc.controllers.pi.controller.ForceMap` in the gear the
discrete gearbox would hold, and the fuel rate, engine speed and torque are the model's at that settled load.
Samples at which the vehicle cannot deliver that force are counted as ``infeasible``
(SUMO's LPF accelerates a loaded truck up a hill as easily as an empty car on the flat).
"""

from __future__ import annotations

import time

import numpy as np

from speedmpc.models.dynamics import VehicleModel
from speedmpc.models.gears import Gearbox
from speedmpc.mpc.controllers.base import OK
from speedmpc.mpc.controllers.lpf.laws import SumoACC, SumoCC, ThesisLPF, simulate_lpf, sumo_acc_step
from speedmpc.mpc.controllers.pi.controller import ForceMap
from speedmpc.mpc.simulation.closed_loop import ResultKind, RunResult, initial_state
from speedmpc.mpc.simulation.metrics import compute_metrics
from speedmpc.scenarios.case import DrivingCase

INFEASIBLE_TOLERANCE = 0.01
"""Relative force shortfall beyond which a sample counts as infeasible for the vehicle."""
INFEASIBLE = "infeasible"
"""Sample status of a costed trajectory where the vehicle cannot deliver the force it needs."""


def run_lpf(
    model: VehicleModel, case: DrivingCase, settings: SumoCC | ThesisLPF, name: str = "lpf"
) -> RunResult:
    """The LPF's trajectory through ``case``, costed on ``model`` (see module docstring).

    For :class:`SumoCC` with speed checks the lane speed limit before the first step is
    the case's initial reference (SUMO's CC has set the speed factor to it), or its highest
    reference when the initial one is 0 (0 for a reference that is 0 throughout: SUMO's
    ``laneMaxV`` after a desired speed of 0).
    """
    if isinstance(settings, SumoCC) and settings.speed_checks:
        # the lane allows the case's reference speeds: its limit is the first positive one
        # (the highest, when the run starts from rest)
        first = case.reference(0.0, case.position0)
        if first <= 0:
            first = float(np.max(case.speed_ref(np.asarray(case.speed_ref.x))))
        settings = settings.with_changes(lane_speed_limit=first)
    start = time.perf_counter()
    lpf = simulate_lpf(settings, case.reference, case.duration, speed0=case.speed0, position0=case.position0,
                       by_position=True)
    step_time = (time.perf_counter() - start) / max(len(lpf.t) - 1, 1)
    return cost_trajectory(model, case, lpf.t, lpf.v, lpf.s, lpf.a, settings.dt, step_time, name, "LPF")


def run_sumo_acc(model: VehicleModel, case: DrivingCase, settings: SumoCC, acc: SumoACC,
                 name: str = "sumo_acc") -> RunResult:
    """SUMO's ACC behind the case's lead (:func:`~speedmpc.mpc.controllers.lpf.laws.sumo_acc_step`), costed.

    The kinematic vehicle starts at the case's initial speed and position and moves as SUMO
    moves it (``x += v_next dt``); at every step of ``settings.dt`` its radar (the case's, through
    a :class:`~speedmpc.scenarios.lead.LeadTracker` at that step) reports the lead, whose gap
    less ``acc.min_gap`` is SUMO's gap (a free lane: the cruise law alone). The desired speed is
    the case's reference. The result's series carry the true gap, lead speed and acceleration
    of :data:`~speedmpc.mpc.simulation.closed_loop.LEAD_SERIES` at its samples.
    """
    if case.lead is None:
        raise ValueError("run_sumo_acc: the case has no lead (a [lead] table)")
    dt = settings.dt
    if settings.speed_checks:
        settings = settings.with_changes(lane_speed_limit=case.reference(0.0, case.position0))
    tracker = case.lead.tracker(case.duration, dt)
    n = int(np.ceil(case.duration / dt - 1e-9))
    t = np.arange(n + 1) * dt
    v, s, a = np.zeros(n + 1), np.zeros(n + 1), np.zeros(n)
    lead = {key: np.full(n + 1, np.nan) for key in ("gap", "lead_speed", "lead_accel")}
    v[0], s[0] = case.speed0, case.position0
    a_prev, lane_max = 0.0, settings.lane_speed_limit
    start = time.perf_counter()
    for k in range(n + 1):
        truth, seen = tracker.measure(float(t[k]), float(s[k]))
        if truth is not None:
            lead["gap"][k], lead["lead_speed"][k], lead["lead_accel"][k] = truth.gap, truth.speed, truth.accel
        if k == n:
            break
        desired = case.reference(float(t[k]), float(s[k]))
        gap, speed = (np.inf, 0.0) if seen is None else (seen.gap - acc.min_gap, seen.speed)
        v[k + 1], a_prev = sumo_acc_step(settings, acc, v[k], a_prev, desired, lane_max, gap, speed)
        a[k] = a_prev
        s[k + 1] = s[k] + v[k + 1] * dt
        lane_max = desired
    step_time = (time.perf_counter() - start) / max(n, 1)
    result = cost_trajectory(model, case, t, v, s, a, dt, step_time, name, "SUMO ACC")
    result.series.update(lead)
    return result


def cost_trajectory(
    model: VehicleModel,
    case: DrivingCase,
    t: np.ndarray,
    v: np.ndarray,
    s: np.ndarray,
    a: np.ndarray,
    dt: float,
    step_time: float,
    name: str,
    label: str,
) -> RunResult:
    """Cost a kinematic speed trajectory on ``model`` by quasi-static inversion (module docstring).

    Parameters
    ----------
    model : VehicleModel
    case : DrivingCase
    t, v, s : numpy.ndarray
        Times [s], speeds [m/s] and positions [m] of the ``n`` samples.
    a : numpy.ndarray
        Acceleration [m/s²] over each step (``n - 1`` values; the last is held at the end).
    dt : float
        Step length [s].
    step_time : float
        Computation time per step [s], reported as ``solve_time``.
    name : str
        Name of the result (the column of the metrics table).
    label : str
        What produced the trajectory, for the result's message (``"LPF"``, ``"SUMO CC"``).
    """
    a = np.append(a, a[-1] if len(a) else 0.0)
    fmap = ForceMap(model)
    names = model.outputs.name_out()
    _, gear0 = initial_state(model, case)
    gearbox = Gearbox(model.params, gear0, full_load=model.full_load_torque)
    n = len(t)
    series = {
        key: np.zeros(n) for key in ("throttle", "brake", "engine_speed", "engine_torque", "fuel_rate", "wheel_power")
    }
    gears = np.zeros(n, dtype=int)
    statuses = []
    throttle = 0.0
    for k in range(n):
        gearbox.update(v[k], throttle, dt if k else 0.0)
        gear = gearbox.gear
        grade, wind = float(case.grade(s[k])), float(case.wind(t[k]))
        f0, f1, m_eff = fmap.force_range(v[k], gear, case.payload)
        needed = m_eff * a[k] + fmap.road_load(v[k], grade, wind, case.payload)
        brake_range = fmap.brake_range(v[k], gear, grade, case.payload)
        throttle, brake, achieved = fmap.command(needed, f0, f1, brake_range)
        shortfall = abs(achieved - needed) > INFEASIBLE_TOLERANCE * max(abs(needed), 1.0)
        statuses.append(INFEASIBLE if shortfall else OK)
        ratio = model.params.driveline.overall_ratios[gear - 1]
        out = dict(
            zip(
                names,
                model.outputs([s[k], v[k], throttle], [throttle, brake], [grade, wind, case.payload], ratio, 1.0, gear),
            )
        )
        series["throttle"][k], series["brake"][k] = throttle, brake
        series["engine_speed"][k] = float(out["engine_speed"])
        series["engine_torque"][k] = float(out["engine_torque"])
        series["fuel_rate"][k] = float(out["fuel_rate"])
        series["wheel_power"][k] = needed * v[k]
        gears[k] = gear
    v_ref = np.array([case.reference(ti, si) for ti, si in zip(t, s)], dtype=float)
    full = {
        "t": t,
        "s": s,
        "v": v,
        "v_ref": v_ref,
        "a": a,
        "jerk": np.concatenate([[0.0], np.diff(a) / dt]),
        "throttle": series["throttle"],
        "brake": series["brake"],
        "gear": gears,
        "engine_speed": series["engine_speed"],
        "engine_torque": series["engine_torque"],
        "fuel_rate": series["fuel_rate"],
        "solve_time": np.full(n, step_time),
        "solver_status": np.array(statuses, dtype=object),
        "wheel_power": series["wheel_power"],
        "fallback": np.zeros(n, dtype=bool),
        "deadline_miss": np.zeros(n, dtype=bool),
        "grade": np.asarray(case.grade(s), dtype=float),
    }
    metrics = compute_metrics(
        t,
        v,
        v_ref,
        a,
        full["throttle"],
        full["brake"],
        full["wheel_power"],
        full["fuel_rate"],
        full["solve_time"],
        full["fallback"],
        case.comfort.accel,
        case.comfort.decel,
        model.params.fuel.density,
    )
    infeasible = statuses.count(INFEASIBLE)
    message = f"{label} trajectory of {case.duration} s; the vehicle cannot deliver it at {infeasible} of {n} samples"
    return RunResult(name, full, metrics, True, "finished", message, kind=ResultKind.COSTED_TRAJECTORY)
