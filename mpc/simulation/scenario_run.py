"""Run a scenario: each controller it names in closed loop (the LPF costed on the vehicle), or its open-loop runs.

A closed loop of more than :data:`STREAM_SAMPLES` samples, given a folder for its series, runs in
segments (:func:`speedmpc.mpc.simulation.long_drive.run_streamed`): its memory stays bounded, its
series goes to ``<controller>.csv`` as it runs, and it returns a
:class:`~speedmpc.mpc.simulation.long_drive.StreamedRun`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

from speedmpc.models.constants import KMH
from speedmpc.models.dynamics import VehicleModel, build_vehicle
from speedmpc.models.simulate import SimulationResult, simulate
from speedmpc.models.trim import cruise_point
from speedmpc.mpc.controllers.lpf.laws import ThesisLPF, simulate_lpf
from speedmpc.mpc.controllers.registry import REGISTRY
from speedmpc.mpc.simulation.closed_loop import run_closed_loop
from speedmpc.mpc.simulation.long_drive import run_streamed
from speedmpc.scenarios.case import MAX_SAMPLES
from speedmpc.scenarios.errors import ScenarioFileError
from speedmpc.scenarios.scenario import Scenario

STREAM_SAMPLES = 1_000_000
"""Closed loops of more controller samples than this are streamed when a series folder is given
(1 000 000 samples: 27.8 h at a sample time of 0.1 s, 2.8 h at 0.01 s; held in memory, such a run
and its CSV text take over a GB)."""


def run_scenario(
    scenario: Scenario,
    controllers: list[str] | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    series_dir: str | Path | None = None,
) -> dict:
    """Run a scenario's controllers (closed loop) or its open-loop runs.

    Parameters
    ----------
    scenario : Scenario
    controllers : list of str, optional
        Subset of the scenario's controllers to run (default: all it names).
    progress : callable, optional
        ``progress(label, done, total)`` during long runs.
    series_dir : str or Path, optional
        Folder a closed loop of more than :data:`STREAM_SAMPLES` samples streams its series to
        (``<controller>.csv``, written atomically). Without it every run is held in memory (at
        most :data:`~speedmpc.scenarios.case.MAX_SAMPLES` samples).

    Returns
    -------
    dict
        Controller name to :class:`RunResult` (a :class:`~speedmpc.mpc.simulation.long_drive.StreamedRun`
        if streamed); for an open-loop scenario, run label to ``(SimulationResult, LpfResult)``.

    Raises
    ------
    ScenarioFileError
        For controllers named for an open-loop scenario (it runs none), a controller the
        scenario does not configure, a start the vehicle cannot cruise at (the initial
        speed on the grade, headwind and payload there; an open-loop range's start), or a
        baseline (costed in memory) of more than :data:`~speedmpc.scenarios.case.MAX_SAMPLES` samples.
    """
    if scenario.kind == "open_loop" and controllers is not None:
        raise ScenarioFileError(
            scenario.path,
            "kind",
            scenario.kind,
            f"an open-loop scenario runs no controllers, so none can be chosen (asked for {controllers})",
        )
    model = build_vehicle(scenario.vehicle)
    if scenario.kind == "open_loop":
        return _run_open_loop(scenario, model)
    names = list(scenario.controllers) if controllers is None else controllers
    for name in names:
        if name not in REGISTRY:
            raise ScenarioFileError(
                scenario.path, "controllers", name, f"unknown controller; choose from {list(REGISTRY)}"
            )
        if name not in scenario.controllers:
            raise ScenarioFileError(
                scenario.path,
                "controllers",
                name,
                f"not configured in this scenario; it has {list(scenario.controllers)}",
            )
    case = scenario.case
    samples = case.duration / scenario.sample_time
    for name in names:
        if not REGISTRY[name].feedback and samples > MAX_SAMPLES:
            raise ScenarioFileError(
                scenario.path,
                "duration",
                case.duration,
                f"{name} is costed in memory: at most {MAX_SAMPLES:,} samples of {scenario.sample_time:g} s "
                f"(this is {samples:,.0f}); run the feedback controllers only",
            )
    _check_start(scenario, model)
    results = {}
    for name in names:
        report = (lambda done, total, label=name: progress(label, done, total)) if progress else None
        entry = REGISTRY[name]
        if entry.feedback and series_dir is not None and samples > STREAM_SAMPLES:
            path = Path(series_dir) / f"{name}.csv"
            results[name] = run_streamed(model, entry.build(scenario, model), case, path, progress=report)
        elif entry.feedback:
            results[name] = run_closed_loop(model, entry.build(scenario, model), case, progress=report)
        else:
            results[name] = entry.run_baseline(scenario, model, case)
    return results


def _run_open_loop(scenario: Scenario, model: VehicleModel) -> dict[str, tuple[SimulationResult, object]]:
    runs = scenario.open_loop
    lpf = ThesisLPF.truck() if scenario.heavy else ThesisLPF.car()
    results = {}
    if not runs.ranges:
        plant = simulate(model, scenario.case.duration, throttle=runs.throttle, load0=0.0)
        results["full"] = (plant, simulate_lpf(lpf, runs.lpf_desired_speed, scenario.case.duration))
        return results
    for v_from, v_to in runs.ranges:
        label = f"{v_from / KMH:g}-{v_to / KMH:g}"
        if v_from > 0:
            try:
                op = cruise_point(model, v_from)
            except ValueError as exc:
                raise ScenarioFileError(
                    scenario.path,
                    "open_loop.ranges_kmh",
                    [v_from / KMH, v_to / KMH],
                    f"a ranged run starts in a steady cruise at its 'from' speed, and the vehicle has none at "
                    f"{v_from / KMH:g} km/h on a flat road ({_reason(exc)})",
                ) from None
            gear, load = op.gear, op.load
        else:
            gear, load = model.params.launch.start_gear, 0.0
        plant = simulate(
            model,
            scenario.case.duration,
            throttle=runs.throttle,
            speed0=v_from,
            load0=load,
            gear0=gear,
            stop_speed=v_to,
        )
        results[label] = (plant, simulate_lpf(lpf, v_to, scenario.case.duration, speed0=v_from))
    return results


def _reason(exc: ValueError) -> str:
    """The reason of a :func:`cruise_point` failure, without its function name."""
    return str(exc).removeprefix("cruise_point: ")


def _check_start(scenario: Scenario, model: VehicleModel) -> None:
    """Refuse a closed-loop start the vehicle cannot cruise at steadily (every run starts settled there)."""
    case = scenario.case
    if case.speed0 <= 0:
        return
    grade, wind = float(case.grade(case.position0)), float(case.wind(0.0))
    try:
        cruise_point(model, case.speed0, grade=grade, headwind=wind, payload=case.payload)
    except ValueError as exc:
        raise ScenarioFileError(
            scenario.path,
            "initial_speed_kmh",
            case.speed0 / KMH,
            f"a run starts in a steady cruise at it, and vehicle '{scenario.vehicle.name}' has none on a "
            f"{math.tan(grade) * 100:g} % grade with {case.payload:g} kg payload and {wind:g} m/s headwind "
            f"({_reason(exc)}); start at another speed (0: at rest)",
        ) from None
