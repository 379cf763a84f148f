"""Closed-loop simulation: a controller at sample time Ts with zero-order hold on the plant.

The plant is the open-loop plant of :mod:`speedmpc.models.simulate` (discrete gears, shift torque
reduction, torque build-up) integrated with ``plant_dt`` steps, finer than the controller's
sample time, so a controller's own (smooth) model is never the plant it controls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from speedmpc.models.dynamics import OUTPUT_NAMES, VehicleModel
from speedmpc.models.errors import SettingError
from speedmpc.models.gears import Gearbox
from speedmpc.models.simulate import Plant, StepInputs
from speedmpc.models.trim import cruise_point
from speedmpc.mpc.controllers.base import Command, Controller, Observation
from speedmpc.mpc.simulation.metrics import compute_metrics
from speedmpc.scenarios.case import MAX_SAMPLES, DrivingCase

PLANT_DT = 0.01
"""Default integration step of the plant in closed loop [s]."""


SERIES_COLUMNS = {
    "t": "t_s",
    "s": "s_m",
    "v": "v_mps",
    "v_ref": "v_ref_mps",
    "a": "a_mps2",
    "jerk": "jerk_mps3",
    "throttle": "throttle",
    "brake": "brake",
    "gear": "gear",
    "grade": "grade_pct",
    "engine_speed": "engine_speed_radps",
    "engine_torque": "engine_torque_nm",
    "fuel_rate": "fuel_rate_kgps",
    "solve_time": "solve_time_s",
    "solver_status": "solver_status",
    "fallback": "fallback",
    "deadline_miss": "deadline_miss",
}
"""Column of each written series in a result's CSV file, in order; the suffix is the unit.

Every column is at the same samples (the controller's sample times ``t_s``). Values are SI
as in :attr:`RunResult.series`, except the grade: ``grade`` is the road angle [rad] inside,
``grade_pct`` is ``100 tan(grade)`` (percent, as in scenario files). ``throttle`` and
``brake`` are in [0, 1], ``gear`` is the engaged gear, ``fallback`` and ``deadline_miss``
are 0/1 flags."""
SERIES = tuple(SERIES_COLUMNS)
LEAD_SERIES = {
    "gap": "gap_m",
    "lead_speed": "lead_speed_mps",
    "lead_accel": "lead_accel_mps2",
}
"""Series of a run with a lead (:attr:`speedmpc.scenarios.case.DrivingCase.lead`), true values at the
samples (``nan`` where the lane ahead is free), and their CSV columns: the bumper-to-bumper gap
to the nearest vehicle ahead, its speed and its acceleration."""
"""Keys of :attr:`RunResult.series` written to a result's CSV file, in column order."""


def file_columns(series: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The CSV columns (:data:`SERIES_COLUMNS`, in order, then :data:`LEAD_SERIES` if the run had a lead) of a
    result's series: the grade in percent, flags 0/1."""
    columns = {SERIES_COLUMNS[key]: series[key] for key in SERIES}
    columns.update({column: series[key] for key, column in LEAD_SERIES.items() if key in series})
    columns["grade_pct"] = 100.0 * np.tan(np.asarray(series["grade"], dtype=float))
    for flag in ("fallback", "deadline_miss"):
        columns[flag] = np.asarray(series[flag], dtype=bool).astype(int)
    return columns


@dataclass
class LoopState:
    """Where a closed-loop run stands at a sample, before the controller acts: to continue it.

    Attributes
    ----------
    k : int
        Index of the sample (time ``k Ts``).
    x : numpy.ndarray
        Plant state ``[s, v, load]``.
    gearbox : Gearbox
        The plant's gearbox, with its shift timers.
    previous : tuple of float
        ``(throttle, brake)`` applied over the last interval.
    """

    k: int
    x: np.ndarray
    gearbox: Gearbox
    previous: tuple[float, float]


class ResultKind(StrEnum):
    """How a :class:`RunResult` was obtained."""

    CLOSED_LOOP = "closed_loop"
    """A feedback controller drove the plant; ``solver_status`` is each command's status."""
    COSTED_TRAJECTORY = "costed_trajectory"
    """A kinematic speed trajectory (the LPF, SUMO's CC) costed on the vehicle by quasi-static
    inversion; ``solver_status`` says per sample whether the vehicle can deliver it
    (:data:`~speedmpc.mpc.controllers.base.OK` or ``"infeasible"``)."""


@dataclass
class RunResult:
    """Time series of one run at the controller samples (a closed loop or a costed trajectory), its metrics and status.

    ``kind`` says whether a controller drove the plant or a trajectory was costed on it.
    ``series`` holds :data:`SERIES` (``solver_status`` as strings, ``fallback`` and
    ``deadline_miss`` as booleans, ``grade`` in rad) plus ``wheel_power`` and ``brake_power`` (the
    service brakes' force times the speed) [W]; ``metrics`` holds
    :data:`speedmpc.mpc.simulation.metrics.METRIC_NAMES`. ``final`` is the state at the
    sample after the last one recorded, from which a later segment continues
    (only for a segment run with ``final_sample=False`` that did not fail, else ``None``).
    """

    controller: str
    series: dict[str, np.ndarray]
    metrics: dict[str, float]
    success: bool = True
    status: str = "finished"
    message: str = ""
    final: LoopState | None = None
    kind: ResultKind = ResultKind.CLOSED_LOOP

    def __getattr__(self, name):
        series = self.__dict__.get("series", {})
        if name in series:
            return series[name]
        raise AttributeError(name)


def initial_state(model: VehicleModel, case: DrivingCase) -> tuple[np.ndarray, int]:
    """Settled cruise at the case's initial speed (or rest in the start gear)."""
    s0 = case.position0
    if case.speed0 > 0:
        op = cruise_point(
            model, case.speed0, grade=float(case.grade(s0)), headwind=float(case.wind(0.0)), payload=case.payload
        )
        return np.array([s0, case.speed0, op.load]), op.gear
    return np.array([s0, 0.0, 0.0]), model.params.launch.start_gear


class ClosedLoop:
    """The closed loop of :func:`run_closed_loop`, stepped from outside (e.g. by a SUMO co-simulation).

    :meth:`sample` lets the controller act at the current sample and records it;
    :meth:`advance` integrates the plant a number of ``plant_dt`` steps under the held
    command; :meth:`result` builds the :class:`RunResult`. Driving it as
    :func:`run_closed_loop` does (``sample``, then ``advance(substeps)``, until ``done``)
    gives the same result, value for value; a caller may split the ``substeps`` of a sample
    into several ``advance`` calls (reading :attr:`x` in between) without changing it.

    Parameters are those of :func:`run_closed_loop`, and ``radar``: what the controller's radar
    reads, an object with ``measure(t, ego_position) -> (LeadTruth | None, LeadMeasurement | None)``
    (default: a :class:`~speedmpc.scenarios.lead.LeadTracker` of the case's lead, if it has one); a
    follower in a platoon reads the vehicle ahead of it.
    """

    def __init__(
        self,
        model: VehicleModel,
        controller: Controller,
        case: DrivingCase,
        plant_dt: float = PLANT_DT,
        method: str = "rk",
        start: LoopState | None = None,
        final_sample: bool = True,
        radar=None,
    ):
        if case.speed_ref is None:
            raise ValueError("run_closed_loop: the case has no reference speed (an open-loop case)")
        ts = controller.sample_time
        substeps = round(ts / plant_dt)
        if substeps < 1 or abs(substeps * plant_dt - ts) > 1e-9 * ts:
            raise ValueError(f"run_closed_loop: sample time {ts} s must be a whole multiple of plant_dt = {plant_dt} s")
        if not (math.isfinite(case.duration) and case.duration / ts <= MAX_SAMPLES):
            raise SettingError(
                "run_closed_loop",
                "duration",
                case.duration,
                f"with sample time {ts:g} s this is {case.duration / ts:.3g} samples: at most {MAX_SAMPLES:,} "
                "samples per run (shorten the duration or raise the sample time)",
            )
        self.model, self.controller, self.case = model, controller, case
        self.plant_dt, self.sample_time, self.substeps = plant_dt, ts, substeps
        self.plant = Plant(model, plant_dt, method, case.grade, case.wind)
        if start is None:
            x, gear = initial_state(model, case)
            self.gearbox = Gearbox(model.params, gear, full_load=model.full_load_torque)
            controller.reset()
            self.k0, self._previous = 0, (float(x[2]), 0.0)
        else:
            x, self.gearbox, self.k0, self._previous = start.x.copy(), start.gearbox, start.k, start.previous
        self.x = x
        """Plant state ``[s, v, load]`` now."""
        self.samples = int(math.floor(case.duration / ts + 1e-9))
        """Index of the sample at ``case.duration`` (``samples + 1`` samples in all)."""
        n = self.samples
        if n < 1 and not final_sample:
            raise ValueError(f"run_closed_loop: a segment of {case.duration} s is shorter than the sample time {ts} s")
        self.final_sample = final_sample
        self.last_sample = n if final_sample else n - 1
        """Index of the last sample recorded (a segment followed by another leaves out the one at its end)."""
        self._rows = {key: np.zeros(n + 1) for key in _ROWS}
        if radar is None and case.lead is not None:
            radar = case.lead.tracker(case.duration, ts)
        self.lead = radar
        """The radar on the vehicles ahead (a case with a lead, or the ``radar`` given), else None."""
        if self.lead is not None:
            if start is not None:
                raise ValueError("run_closed_loop: a case with a lead runs in one piece (no segments)")
            self._rows.update({key: np.full(n + 1, np.nan) for key in LEAD_SERIES})
        self._statuses: list[str] = []
        self._command: Command | None = None
        self.k = 0
        """Index of the next sample to take, counted from the start of this run or segment."""
        self._substep = 0
        self.status, self.message, self._last = "finished", f"simulated {case.duration} s", self.last_sample

    @property
    def done(self) -> bool:
        """Whether the run is over (last sample taken, or the plant failed)."""
        if self.status == "failed":
            return True
        return self.k > self.last_sample and (self.final_sample or self._substep == self.substeps)

    @property
    def time(self) -> float:
        """Simulated time of the plant state :attr:`x` [s]."""
        if not self.k:
            return self.k0 * self.sample_time
        return (self.k0 + self.k - 1) * self.sample_time + self._substep * self.plant_dt

    def sample(self) -> Command:
        """Let the controller act at sample ``k`` on the current state; record and return its command."""
        if self.done:
            raise RuntimeError("ClosedLoop.sample: the run is over")
        if self.k and self._substep != self.substeps:
            raise RuntimeError(
                f"ClosedLoop.sample: the plant advanced {self._substep} of {self.substeps} steps since the last sample"
            )
        k, x, case, controller, gearbox = self.k, self.x, self.case, self.controller, self.gearbox
        t = (self.k0 + k) * self.sample_time
        preview = case.preview(t, x[0], x[1], self.sample_time, controller.horizon)
        truth, seen = self.lead.measure(t, x[0]) if self.lead is not None else (None, None)
        command = controller.step(Observation(t, x.copy(), gearbox.gear, self._previous, preview, case.payload, seen))
        _check_command(command, controller, t)
        rows = self._rows
        for key, value in (
            ("t", t),
            ("s", x[0]),
            ("v", x[1]),
            ("load", x[2]),
            ("v_ref", preview.speed_ref[0]),
            ("throttle", command.throttle),
            ("brake", command.brake),
            ("gear", gearbox.gear),
            ("ratio", gearbox.ratio),
            ("shift", gearbox.shift_factor),
            ("solve_time", command.solve_time),
            ("fallback", bool(command.fallback)),
            ("deadline_miss", bool(command.deadline_missed)),
            ("grade", case.grade(x[0])),
            ("wind", case.wind(t)),
        ):
            rows[key][k] = value
        if truth is not None:
            rows["gap"][k], rows["lead_speed"][k], rows["lead_accel"][k] = truth.gap, truth.speed, truth.accel
        self._statuses.append(command.status)
        self._previous = (command.throttle, command.brake)
        self._command = command
        self.k += 1
        self._substep = 0
        return command

    def advance(self, steps: int | None = None) -> np.ndarray:
        """Integrate the plant ``steps`` plant steps (default: the rest of the sample) under the held command.

        The plant advances by :meth:`speedmpc.models.simulate.Plant.advance`: the steps in one
        integrator call with the gear held, and again from the first step where the gearbox
        (updated between the steps, as step by step) changes gear or shift factor; the update
        after the last step waits for the next call or sample. Returns the new state :attr:`x`;
        if the plant fails (a non-finite state, a failed integration) the run is marked failed
        there.
        """
        if self._command is None or self.done:
            raise RuntimeError("ClosedLoop.advance: take a sample first (and not after the last one)")
        steps = self.substeps - self._substep if steps is None else steps
        if steps < 0 or self._substep + steps > self.substeps:
            raise ValueError(
                f"ClosedLoop.advance: steps = {steps}: at most {self.substeps - self._substep} left in this sample"
            )
        command, dt = self._command, self.plant_dt
        t = (self.k0 + self.k - 1) * self.sample_time
        if steps:
            self.gearbox.update(self.x[1], command.throttle, dt)  # the update after the previous step
            inputs = StepInputs(command.throttle, command.brake, dt, self.substeps)
            # the gearbox update after this call's last step waits for the next call (or command)
            run = self.plant.advance(
                self.x,
                self.gearbox,
                inputs,
                self._substep + steps,
                self.case.payload,
                t,
                start=self._substep,
                first_chunk=steps,
                power_of_two_chunks=False,
                replay_last=False,
            )
            self.x = run.x
            if run.status == "failed":
                self.status, self.message, self._last = "failed", f"the plant failed: {run.message}", self.k - 1
        self._substep += steps
        return self.x

    def result(self) -> RunResult:
        """The :class:`RunResult` of the samples taken so far."""
        last = min(self._last, self.k - 1)
        model, case, ts = self.model, self.case, self.sample_time
        rows = {key: val[: last + 1] for key, val in self._rows.items()}
        statuses = self._statuses[: last + 1]
        xs = np.vstack([rows["s"], rows["v"], rows["load"]])
        us = np.vstack([rows["throttle"], rows["brake"]])
        d = np.vstack([rows["grade"], rows["wind"], np.full(last + 1, case.payload)])
        out = model.outputs.map(last + 1)(
            xs, us, d, rows["ratio"][None, :], rows["shift"][None, :], rows["gear"][None, :]
        )
        outputs = {name: np.array(val).ravel() for name, val in zip(OUTPUT_NAMES, out)}
        a = outputs["acceleration"]
        series = {
            "t": rows["t"],
            "s": rows["s"],
            "v": rows["v"],
            "v_ref": rows["v_ref"],
            "a": a,
            "jerk": np.concatenate([[0.0], np.diff(a) / ts]),
            "throttle": rows["throttle"],
            "brake": rows["brake"],
            "gear": rows["gear"].astype(int),
            "engine_speed": outputs["engine_speed"],
            "engine_torque": outputs["engine_torque"],
            "fuel_rate": outputs["fuel_rate"],
            "solve_time": rows["solve_time"],
            "solver_status": np.array(statuses, dtype=object),
            "wheel_power": outputs["wheel_power"],
            "brake_power": outputs["brake_force"] * rows["v"],
            "fallback": rows["fallback"].astype(bool),
            "deadline_miss": rows["deadline_miss"].astype(bool),
            "grade": rows["grade"],
        }
        if self.lead is not None:
            series.update({key: rows[key] for key in LEAD_SERIES})
        metrics = result_metrics(series, case, model)
        status = self.status
        final = None
        if status != "failed" and not self.final_sample and self.done:
            final = LoopState(self.k0 + self.samples, self.x, self.gearbox, self._previous)
        return RunResult(self.controller.name, series, metrics, status != "failed", status, self.message, final)


_ROWS = (
    "t",
    "s",
    "v",
    "load",
    "v_ref",
    "throttle",
    "brake",
    "gear",
    "ratio",
    "shift",
    "solve_time",
    "fallback",
    "deadline_miss",
    "grade",
    "wind",
)


def result_metrics(series: dict[str, np.ndarray], case: DrivingCase, model: VehicleModel) -> dict[str, float]:
    """The metrics (:data:`speedmpc.mpc.simulation.metrics.METRIC_NAMES`) of closed-loop time series on ``case``."""
    return compute_metrics(
        series["t"],
        series["v"],
        series["v_ref"],
        series["a"],
        series["throttle"],
        series["brake"],
        series["wheel_power"],
        series["fuel_rate"],
        series["solve_time"],
        series["fallback"],
        case.comfort.accel,
        case.comfort.decel,
        model.params.fuel.density,
        deadline_misses=series["deadline_miss"],
    )


def run_closed_loop(
    model: VehicleModel,
    controller: Controller,
    case: DrivingCase,
    plant_dt: float = PLANT_DT,
    method: str = "rk",
    progress=None,
    start: LoopState | None = None,
    final_sample: bool = True,
) -> RunResult:
    """Run ``controller`` on the plant through ``case``.

    Parameters
    ----------
    model : VehicleModel
    controller : Controller
    case : DrivingCase
    plant_dt : float
        Integration step of the plant [s]; the controller's sample time must be a multiple.
    method : str
        Plant integrator (``"rk"`` or ``"cvodes"``).
    progress : callable, optional
        Called as ``progress(done, total)`` every sample.
    start : LoopState, optional
        Continue from this state (the ``final`` of a previous segment) with the controller
        as it is, instead of resetting the controller and starting settled at ``case.speed0``.
    final_sample : bool
        Record the sample at ``case.duration`` (with a controller step). A segment followed
        by another leaves it out (the next segment starts with it); it needs ``case.duration``
        of at least one sample.

    Returns
    -------
    RunResult
    """
    loop = ClosedLoop(model, controller, case, plant_dt, method, start, final_sample)
    while not loop.done:
        loop.sample()
        if progress:
            progress(loop.k, loop.last_sample + 1)
        if loop.done:
            break
        loop.advance()
    return loop.result()


def _check_command(command: Command, controller: Controller, t: float) -> None:
    values = (command.throttle, command.brake)
    if not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in values):
        raise RuntimeError(
            f"{controller.name}: at t = {t:.2f} s returned throttle = {command.throttle!r}, brake = {command.brake!r}; "
            "a controller must return values in [0, 1] (its fallback should have caught a failed solve)"
        )
