"""SUMO co-simulation: the speedmpc vehicle and its controller driving inside a running SUMO.

Every SUMO step (``h``, the step length of the scenario's SUMO CC settings, 0.1 s by
default) the closed loop of :mod:`speedmpc.mpc.simulation.closed_loop`
(:class:`~speedmpc.mpc.simulation.closed_loop.ClosedLoop`,
the same machinery as ``speedmpc run``) advances the plant by ``h``; its controller acts
every ``Ts / h`` SUMO steps. The plant's state is then imposed on SUMO's ego vehicle
(speed mode 0 and ``setSpeed`` for the speed, a ``moveTo`` correction within the lane so
that SUMO's Euler position update lands on the plant's position), so the ego trajectory
SUMO reports equals the plant's. SUMO's own models drive everything else:

* background traffic (Krauss drivers) on the ego's road, inserted behind the ego, which
  follows it, brakes and queues behind it;
* in the same run, on its own road, a SUMO-native CC vehicle (``carFollowModel="CC"``,
  :mod:`speedmpc.mpc.sumo.native`) given the scenario's desired speed, the LPF reference (docs/lpf_sumo.md);
  its trajectory is also checked step by step against :func:`speedmpc.mpc.controllers.lpf.laws.simulate_lpf`.

Roads: the bundled network of :mod:`speedmpc.mpc.sumo.native` (two parallel straight single-lane
roads, 25 km), or a user network (``network``) or SUMO configuration (``sumocfg``) with the
same two edges ``ego`` and ``reference``; a configuration brings its own traffic.
Positions along the ego's edge are the plant's position minus the scenario's initial
position plus :data:`EGO_START`.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from speedmpc.models.dynamics import build_vehicle
from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.controllers.lpf.costing import cost_trajectory
from speedmpc.mpc.controllers.lpf.laws import SumoCC, simulate_lpf
from speedmpc.mpc.controllers.registry import FEEDBACK_CONTROLLERS, build_controller, lpf_settings
from speedmpc.mpc.simulation.closed_loop import ClosedLoop, RunResult, result_metrics
from speedmpc.mpc.sumo.native import (
    EGO_EDGE,
    REFERENCE_EDGE,
    activate_cc,
    bundled_network,
    cc_vtype_xml,
    import_libsumo,
    import_traci,
    set_desired_speed,
    sumo_binary,
    sumo_version,
)
from speedmpc.scenarios.scenario import MAX_DURATION, Scenario

EGO_ID = "speedmpc_ego"
"""SUMO id of the co-simulated vehicle."""
REFERENCE_ID = "sumo_cc"
"""SUMO id of SUMO's own CC vehicle (also the name of its result)."""
EGO_START = 300.0
"""Lane position [m] of the ego at the start (room for the background traffic behind it)."""
BACKGROUND_VEHICLES = 4
"""Background vehicles inserted behind the ego on the bundled road or a ``network``."""
TRACE_COLUMNS = (
    "t",
    "ego_v_sumo",
    "ego_v_plant",
    "ego_s_sumo",
    "ego_s_plant",
    "ego_a_sumo",
    "reference_desired",
    "reference_v_sumo",
    "reference_v_lpf",
    "reference_s_sumo",
    "reference_a_sumo",
    "reference_u_sumo",
    "background_count",
    "background_mean_speed",
    "follower_gap",
)
"""Columns of the per-SUMO-step trace (``sumo_trace.csv``); speeds m/s, positions m along the road."""


@dataclass
class CosimResult:
    """What a co-simulation produced.

    Attributes
    ----------
    results : dict
        ``{controller: RunResult, "sumo_cc": RunResult}``: the ego at the
        controller samples with ``t``, ``s``, ``v`` as SUMO reports them (the other columns
        are the plant's), and SUMO's CC vehicle costed on the vehicle like the LPF baseline.
    trace : dict of numpy.ndarray
        Every SUMO step, columns :data:`TRACE_COLUMNS`.
    agreement : dict
        Measured figures: largest ego speed and position differences SUMO vs plant, largest
        speed difference SUMO CC vs :mod:`speedmpc.mpc.controllers.lpf.laws`, steps, step length, SUMO version.
    closed_loop : RunResult
        The plant's own closed-loop result (the trajectory imposed on SUMO).
    """

    results: dict[str, RunResult]
    trace: dict[str, np.ndarray]
    agreement: dict
    closed_loop: RunResult


def _config_inputs(sumocfg: Path) -> dict[str, list[str]]:
    """Input files of a SUMO configuration (``net-file``, ``route-files``, ``additional-files``), as absolute paths."""
    try:
        root = ET.parse(sumocfg).getroot()
    except (ET.ParseError, OSError) as exc:
        raise SpeedmpcError(f"--sumocfg '{sumocfg}': not a readable SUMO configuration ({exc})") from None
    found: dict[str, list[str]] = {}
    for key in ("net-file", "route-files", "additional-files"):
        element = root.find(f"./input/{key}")
        if element is not None and element.get("value"):
            found[key] = [str((sumocfg.parent / p.strip()).resolve()) for p in element.get("value").split(",")]
    if "net-file" not in found:
        raise SpeedmpcError(f"--sumocfg '{sumocfg}': has no <input><net-file value=...>")
    return found


def _check_network(path: Path, what: str) -> None:
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise SpeedmpcError(f"{what} '{path}': not a readable SUMO network ({exc})") from None
    edges = {e.get("id") for e in root.iter("edge")}
    for edge in (EGO_EDGE, REFERENCE_EDGE):
        if edge not in edges:
            raise SpeedmpcError(
                f"{what} '{path}': has no edge '{edge}'; the co-simulation drives the ego (and background traffic) "
                f"on edge '{EGO_EDGE}' and SUMO's CC vehicle alone on edge '{REFERENCE_EDGE}'"
            )


def _routes_xml(reference: SumoCC, speed0: float, background: int, heavy: bool) -> str:
    length = 7.0 if heavy else 4.6
    lines = [
        "<routes>",
        f'    <vType id="speedmpc_ego_type" length="{length}" sigma="0" speedFactor="10" speedDev="0" maxSpeed="100" '
        'accel="10" decel="10" emergencyDecel="20" color="30,90,220"/>',
        '    <vType id="speedmpc_background" vClass="passenger" color="200,200,200"/>',
        f"    {cc_vtype_xml('speedmpc_cc_type', reference)}",
        f'    <route id="speedmpc_ego_route" edges="{EGO_EDGE}"/>',
        f'    <route id="speedmpc_reference_route" edges="{REFERENCE_EDGE}"/>',
        f'    <vehicle id="{EGO_ID}" type="speedmpc_ego_type" route="speedmpc_ego_route" depart="0" '
        f'departPos="{EGO_START!r}" departSpeed="{float(speed0)!r}"/>',
        f'    <vehicle id="{REFERENCE_ID}" type="speedmpc_cc_type" route="speedmpc_reference_route" depart="0" '
        f'departPos="{EGO_START!r}" departSpeed="{float(speed0)!r}"/>',
    ]
    for i in range(background):
        lines.append(
            f'    <vehicle id="background_{i}" type="speedmpc_background" route="speedmpc_ego_route" '
            f'depart="{1.0 + 2.0 * i!r}" departPos="0" departSpeed="max"/>'
        )
    lines.append("</routes>")
    return "\n".join(lines) + "\n"


def _reference_settings(scenario: Scenario, step_length: float | None) -> SumoCC:
    table = scenario.controllers.get("lpf", {})
    settings = (
        lpf_settings(scenario, table)
        if table.get("model", "sumo") == "sumo" and "lpf" in scenario.controllers
        else None
    )
    if settings is None:
        settings = SumoCC.truck() if scenario.heavy else SumoCC.passenger()
    if step_length is not None:
        settings = settings.with_changes(dt=step_length)
    return settings


def _start(command: list[str], gui: bool):
    if not gui:
        libsumo = import_libsumo()
        libsumo.start(command)
        return libsumo
    traci = import_traci()
    binary = sumo_binary("sumo-gui")
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        raise SpeedmpcError("--gui: sumo-gui needs a display, and DISPLAY is not set; run without --gui (headless)")
    traci.start([str(binary), *command[1:], "--start", "true", "--quit-on-end", "true"])
    return traci


def run_cosimulation(
    scenario: Scenario,
    controller: str | None = None,
    duration: float | None = None,
    network: str | Path | None = None,
    sumocfg: str | Path | None = None,
    gui: bool = False,
    background: int = BACKGROUND_VEHICLES,
    progress: Callable[[str, int, int], None] | None = None,
) -> CosimResult:
    """Co-simulate ``scenario`` in SUMO (see module docstring).

    Parameters
    ----------
    scenario : Scenario
        A closed-loop scenario.
    controller : str, optional
        ``"mpc"`` or ``"pi"`` (default: the scenario's MPC if it has one, else its PI).
    duration : float, optional
        Simulated time [s] (default: the scenario's).
    network, sumocfg : path, optional
        A SUMO network, or a SUMO configuration (its network and traffic), with edges ``ego``
        and ``reference``; default the bundled network. At most one of the two.
    gui : bool
        Run ``sumo-gui`` (through TraCI) instead of headless ``libsumo``.
    background : int
        Background vehicles to insert behind the ego (not with ``sumocfg``, which brings its own).
    progress : callable, optional
        ``progress(label, done, total)`` every SUMO step.

    Returns
    -------
    CosimResult
    """
    if scenario.kind != "closed_loop":
        raise SpeedmpcError(
            f"scenario '{scenario.path}': kind = {scenario.kind!r}: the co-simulation needs a closed_loop scenario"
        )
    names = [n for n in FEEDBACK_CONTROLLERS if n in scenario.controllers]
    if controller is None:
        if not names:
            raise SpeedmpcError(f"scenario '{scenario.path}': configures no mpc or pi controller to drive the ego")
        controller = names[0]
    if controller not in FEEDBACK_CONTROLLERS:
        raise SpeedmpcError(
            f"--controller {controller!r}: choose one of {list(FEEDBACK_CONTROLLERS)} (the LPF is SUMO's own CC: "
            "it is the reference vehicle of every co-simulation)"
        )
    if controller not in scenario.controllers:
        raise SpeedmpcError(
            f"--controller {controller!r}: not configured in scenario '{scenario.path}'; it has {names}"
        )
    if network is not None and sumocfg is not None:
        raise SpeedmpcError("--net and --sumocfg: give at most one (a configuration names its own network)")
    if duration is not None and not (isinstance(duration, (int, float)) and 0 < duration <= MAX_DURATION):
        raise SpeedmpcError(
            f"--duration {duration!r}: must be a positive number of seconds, at most {MAX_DURATION:g} (a week)"
        )
    if not (isinstance(background, int) and background >= 0):
        raise SpeedmpcError(f"background = {background!r}: must be an integer >= 0")
    config_inputs: dict[str, list[str]] = {}
    if sumocfg is not None:
        sumocfg = Path(sumocfg)
        if not sumocfg.is_file():
            raise SpeedmpcError(f"--sumocfg '{sumocfg}': no such file")
        config_inputs = _config_inputs(sumocfg)
        net_path = Path(config_inputs["net-file"][0])
        _check_network(net_path, "--sumocfg network")
        background = 0
    elif network is not None:
        net_path = Path(network)
        if not net_path.is_file():
            raise SpeedmpcError(f"--net '{net_path}': no such file")
        _check_network(net_path, "--net")
    else:
        net_path = bundled_network()

    model = build_vehicle(scenario.vehicle)
    case = scenario.case
    if duration is not None:
        case = dataclasses.replace(case, duration=float(duration))
    reference = _reference_settings(scenario, None)
    h = reference.dt
    plant_dt = 0.01
    per_sample = round(scenario.sample_time / h)
    plant_steps = round(h / plant_dt)
    if per_sample < 1 or abs(per_sample * h - scenario.sample_time) > 1e-9 or abs(plant_steps * plant_dt - h) > 1e-12:
        raise SpeedmpcError(
            f"scenario '{scenario.path}': SUMO's step length {h} s (controllers.lpf.dt) must divide the sample time "
            f"{scenario.sample_time} s and be a multiple of the plant step {plant_dt} s"
        )
    loop = ClosedLoop(model, build_controller(scenario, model, controller), case, plant_dt)
    # the reference lane's limit is laneMaxV before the CC's first step, as in the LPF baseline
    first = case.reference(0.0, case.position0)
    lane_limit = max(first if first > 0 else float(np.max(case.speed_ref(np.asarray(case.speed_ref.x)))), case.speed0)
    reference = reference.with_changes(lane_speed_limit=lane_limit)

    n_steps = loop.samples * per_sample
    tmp = Path(tempfile.mkdtemp(prefix="speedmpc_cosim_"))
    try:
        routes = tmp / "speedmpc.rou.xml"
        routes.write_text(_routes_xml(reference, case.speed0, background, scenario.heavy), encoding="utf-8")
        command = ["sumo", "--net-file", str(net_path), "--step-length", repr(h), "--no-step-log", "true",
                   "--no-warnings", "true", "--duration-log.disable", "true", "--collision.action", "warn"]  # fmt: skip
        route_files = [*config_inputs.get("route-files", []), str(routes)]
        command += ["--route-files", ",".join(route_files)]
        if config_inputs.get("additional-files"):
            command += ["--additional-files", ",".join(config_inputs["additional-files"])]
        sumo = _start(command, gui)
        try:
            trace, agreement = _drive(
                sumo, loop, case, reference, per_sample, plant_steps, n_steps, progress, controller
            )
        finally:
            sumo.close()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    plant_result = loop.result()
    ego = _ego_result(plant_result, trace, per_sample, case, model)
    ref_t = trace["t"]
    ref_s = trace["reference_s_sumo"] - EGO_START + case.position0
    reference_result = cost_trajectory(
        model, case, ref_t, trace["reference_v_sumo"], ref_s, trace["reference_a_sumo"][1:], h,
        agreement.pop("_reference_step_time"), REFERENCE_ID, "SUMO CC",
    )  # fmt: skip
    agreement.update(
        {
            "scenario": scenario.name,
            "controller": controller,
            "network": str(net_path) if network or sumocfg else "bundled (mpc/sumo/files/road.net.xml)",
            "sumocfg": str(sumocfg) if sumocfg else None,
            "sumo_version": sumo_version(),
            "step_length_s": h,
            "sample_time_s": scenario.sample_time,
            "duration_s": case.duration,
            "background_vehicles_inserted": int(background),
            "ego_status": plant_result.status,
        }
    )
    return CosimResult({controller: ego, REFERENCE_ID: reference_result}, trace, agreement, plant_result)


def _drive(sumo, loop: ClosedLoop, case, reference: SumoCC, per_sample, plant_steps, n_steps, progress, label):
    """The co-simulation's stepping loop; returns the trace and the measured agreement."""
    sumo.lane.setMaxSpeed(f"{REFERENCE_EDGE}_0", reference.lane_speed_limit)
    sumo.simulationStep()  # insertion step: the ego and the reference CC vehicle appear, at rest relative to t = 0
    present = set(sumo.vehicle.getIDList())
    for vid in (EGO_ID, REFERENCE_ID):
        if vid not in present:
            raise SpeedmpcError(f"SUMO did not insert '{vid}' in its first step (is the start of its edge free?)")
    sumo.vehicle.setSpeedMode(EGO_ID, 0)
    sumo.vehicle.setLaneChangeMode(EGO_ID, 0)
    ego_lane = sumo.vehicle.getLaneID(EGO_ID)
    ego_lane_length = sumo.lane.getLength(ego_lane)
    # both vehicles must stay on their edge for the whole run (at most the fastest reference speed)
    fastest = max(float(np.max(case.speed_ref.y)), case.speed0, float(np.max(loop.x[1])))
    needed = EGO_START + 1.05 * fastest * case.duration + 50.0
    shortest = min(ego_lane_length, sumo.lane.getLength(sumo.vehicle.getLaneID(REFERENCE_ID)))
    if needed > shortest:
        raise SpeedmpcError(
            f"{case.duration:g} s at up to {fastest:.1f} m/s needs about {needed:.0f} m of road, and the roads "
            f"'{EGO_EDGE}'/'{REFERENCE_EDGE}' are {shortest:g} m long; give a shorter --duration or a longer road "
            "(--net)"
        )

    def desired_at(t, s_ref):
        return float(case.reference(t, s_ref))

    activate_cc(sumo, REFERENCE_ID, reference, desired_at(0.0, case.position0))
    trace = {c: np.full(n_steps + 1, np.nan) for c in TRACE_COLUMNS}
    offset = EGO_START - case.position0
    ref_time = 0.0
    leader_steps = 0

    def record(j, x):
        trace["t"][j] = j * reference.dt
        trace["ego_v_sumo"][j] = sumo.vehicle.getSpeed(EGO_ID)
        trace["ego_s_sumo"][j] = sumo.vehicle.getLanePosition(EGO_ID)
        trace["ego_a_sumo"][j] = sumo.vehicle.getAcceleration(EGO_ID)
        trace["ego_v_plant"][j] = x[1]
        trace["ego_s_plant"][j] = x[0] + offset
        trace["reference_v_sumo"][j] = sumo.vehicle.getSpeed(REFERENCE_ID)
        trace["reference_s_sumo"][j] = sumo.vehicle.getLanePosition(REFERENCE_ID)
        trace["reference_a_sumo"][j] = sumo.vehicle.getAcceleration(REFERENCE_ID)
        trace["reference_u_sumo"][j] = float(
            sumo.vehicle.getParameter(REFERENCE_ID, "carFollowModel.ccsa").split(":")[2]
        )
        others = [v for v in sumo.vehicle.getIDList() if v not in (EGO_ID, REFERENCE_ID)]
        trace["background_count"][j] = len(others)
        trace["background_mean_speed"][j] = np.mean([sumo.vehicle.getSpeed(v) for v in others]) if others else np.nan
        follower, gap = sumo.vehicle.getFollower(EGO_ID, 500.0)
        trace["follower_gap"][j] = gap if follower else np.nan

    record(0, loop.x)
    for j in range(n_steps):
        t = j * reference.dt
        if j % per_sample == 0:
            loop.sample()
        x = loop.advance(plant_steps)
        if loop.status == "failed":
            break
        target = x[0] + offset
        if target > ego_lane_length - 1.0:
            raise SpeedmpcError(
                f"the ego reaches the end of its {ego_lane_length:g} m road '{EGO_EDGE}' "
                f"at t = {t + reference.dt:.1f} s; "
                "give a shorter --duration or a longer road (--net)"
            )
        # speed mode 0: SUMO takes the plant's speed as it is; the Euler update then moves the ego by
        # v·h, so shift it first by the difference to the plant's position (a few mm, within the lane)
        sumo.vehicle.setSpeed(EGO_ID, float(x[1]))
        sumo.vehicle.moveTo(EGO_ID, ego_lane, float(target - x[1] * reference.dt))
        s_ref = trace["reference_s_sumo"][j] - offset
        desired = desired_at(t, s_ref)
        trace["reference_desired"][j] = desired
        start = time.perf_counter()
        set_desired_speed(sumo, REFERENCE_ID, desired)
        ref_time += time.perf_counter() - start
        sumo.simulationStep()
        present = sumo.vehicle.getIDList()
        if EGO_ID not in present or REFERENCE_ID not in present:
            raise SpeedmpcError(f"SUMO removed '{EGO_ID}' or '{REFERENCE_ID}' at t = {t + reference.dt:.1f} s")
        leader = sumo.vehicle.getLeader(REFERENCE_ID, 250.0)
        leader_steps += bool(leader and leader[0])
        record(j + 1, x)
        if progress:
            progress(label, j + 1, n_steps)
    if loop.status != "failed" and not loop.done:
        loop.sample()  # the last controller sample, at the end of the run
    last = int(np.max(np.nonzero(np.isfinite(trace["ego_v_sumo"]))[0]))
    trace = {c: v[: last + 1] for c, v in trace.items()}
    steps = len(trace["t"]) - 1
    desired_seq = trace["reference_desired"][:steps]
    lpf = simulate_lpf(
        reference,
        lambda tt: desired_seq[min(int(round(tt / reference.dt)), steps - 1)],
        steps * reference.dt,
        speed0=trace["reference_v_sumo"][0],
    )
    trace["reference_v_lpf"] = lpf.v[: steps + 1]
    agreement = {
        "sumo_steps": steps,
        "ego_max_abs_dv_sumo_vs_plant_mps": float(np.max(np.abs(trace["ego_v_sumo"] - trace["ego_v_plant"]))),
        "ego_max_abs_ds_sumo_vs_plant_m": float(np.max(np.abs(trace["ego_s_sumo"] - trace["ego_s_plant"]))),
        "reference_max_abs_dv_sumo_vs_lpf_mps": float(
            np.max(np.abs(trace["reference_v_sumo"] - trace["reference_v_lpf"]))
        ),
        "reference_steps_with_a_leader_within_250m": int(leader_steps),
        "background_vehicles_max_present": int(np.nanmax(trace["background_count"])),
        "follower_min_gap_m": float(np.nanmin(trace["follower_gap"]))
        if np.any(np.isfinite(trace["follower_gap"]))
        else None,
        "_reference_step_time": ref_time / max(steps, 1),
    }
    return trace, agreement


def _ego_result(plant: RunResult, trace, per_sample: int, case, model) -> RunResult:
    """The ego at the controller samples with ``t``, ``s``, ``v`` as SUMO reported them."""
    n = len(plant.series["t"])
    rows = np.arange(n) * per_sample
    rows = rows[rows < len(trace["t"])]
    series = {k: np.asarray(v)[: len(rows)] for k, v in plant.series.items()}
    series["t"] = trace["t"][rows]
    series["v"] = trace["ego_v_sumo"][rows]
    series["s"] = trace["ego_s_sumo"][rows] - EGO_START + case.position0
    metrics = result_metrics(series, case, model)
    message = f"ego driven in SUMO by the plant and its {plant.controller} controller; {plant.message}"
    return RunResult(plant.controller, series, metrics, plant.success, plant.status, message)


__all__ = ["BACKGROUND_VEHICLES", "CosimResult", "EGO_START", "TRACE_COLUMNS", "run_cosimulation"]
