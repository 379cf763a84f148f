"""Real SUMO, headless: the bundled road and SUMO's own CC cruise-control vehicle (docs/lpf_sumo.md).

This module drives the real thing, SUMO 1.28 through ``libsumo`` (the optional extra
``sumo``: ``pip install -e '.[sumo]'``), so that :mod:`speedmpc.mpc.controllers.lpf.laws` can be checked against
it and the co-simulation (:mod:`speedmpc.mpc.sumo.cosim`) can run a SUMO-native CC vehicle beside
the speedmpc vehicle. Without the extra every entry point raises
:class:`SumoNotAvailableError` (a :class:`~speedmpc.models.errors.SpeedmpcError`) saying how to
install it.

The bundled network (``mpc/sumo/files/road.net.xml``, made by SUMO's ``netconvert``
from ``road.nod.xml`` and ``road.edg.xml`` beside it; :func:`build_network` remakes it)
has two parallel straight single-lane roads, 25 km long, speed limit 36.11 m/s: ``ego``
(the co-simulated vehicle and SUMO background traffic) and ``reference`` (SUMO's CC
vehicle, alone, so that its ACC never sees a leader within its 250 m radar range and
acts as the pure cruise control of docs/lpf_sumo.md).

:func:`run_sumo_cc` runs one CC vehicle configured from a :class:`speedmpc.mpc.controllers.lpf.laws.SumoCC`
and returns its per-step speeds with the indexing of :func:`speedmpc.mpc.controllers.lpf.laws.simulate_lpf`
(``v[k]`` at the start of the k-th controlled step; SUMO's insertion step left out), so
the two are compared sample by sample.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from speedmpc.mpc.controllers.lpf.laws import SUMO_ACC_SPACING, SumoCC
from speedmpc.mpc.errors import SumoNotAvailableError

INSTALL_HINT = "pip install -e '.[sumo]'"
"""How to install the optional SUMO extra (eclipse-sumo and libsumo 1.28 from PyPI)."""

EGO_EDGE = "ego"
"""Edge of the bundled network for the co-simulated vehicle and background traffic."""
REFERENCE_EDGE = "reference"
"""Edge of the bundled network for SUMO's own CC vehicle, which drives it alone."""
ROAD_LENGTH = 25000.0
"""Length of each bundled road [m]."""
LANE_SPEED = 36.11
"""Speed limit of the bundled lanes [m/s] (130 km/h)."""

_QUIET = ["--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true"]


def import_libsumo():
    """Import and return ``libsumo``, or raise :class:`SumoNotAvailableError` with the install hint."""
    try:
        import libsumo
    except ImportError as exc:
        raise SumoNotAvailableError(f"SUMO is not installed (libsumo: {exc}); install it with {INSTALL_HINT}") from None
    return libsumo


def import_traci():
    """Import and return ``traci`` (SUMO's socket client, needed for ``sumo-gui``), or raise."""
    try:
        import traci
    except ImportError as exc:
        raise SumoNotAvailableError(f"SUMO is not installed (traci: {exc}); install it with {INSTALL_HINT}") from None
    return traci


def sumo_home() -> Path:
    """SUMO's installation folder from the ``eclipse-sumo`` package (``sumo.SUMO_HOME``)."""
    try:
        import sumo
    except ImportError as exc:
        raise SumoNotAvailableError(
            f"SUMO is not installed (eclipse-sumo: {exc}); install it with {INSTALL_HINT}"
        ) from None
    return Path(sumo.SUMO_HOME)


def sumo_binary(name: str) -> Path:
    """Path of one of SUMO's programs (``sumo``, ``sumo-gui``, ``netconvert``) in eclipse-sumo's ``bin``.

    Raises
    ------
    SumoNotAvailableError
        If eclipse-sumo is missing or does not ship that program.
    """
    path = sumo_home() / "bin" / name
    if not path.exists():
        found = shutil.which(name)
        if found is None:
            raise SumoNotAvailableError(f"SUMO's program '{name}' is not installed ({path} does not exist)")
        path = Path(found)
    return path


def sumo_version() -> str:
    """The version of the installed ``libsumo`` (e.g. ``"1.28.0"``)."""
    libsumo = import_libsumo()
    return str(getattr(libsumo, "__version__", "unknown"))


def bundled_network() -> Path:
    """Path of the bundled network ``road.net.xml`` (two parallel straight roads, see module docstring)."""
    return Path(str(resources.files("speedmpc.mpc.sumo") / "files" / "road.net.xml"))


def build_network(out_dir: str | Path) -> Path:
    """Make the bundled network again with SUMO's ``netconvert`` into ``out_dir``; return its path."""
    source = Path(str(resources.files("speedmpc.mpc.sumo") / "files"))
    out = Path(out_dir) / "road.net.xml"
    out.parent.mkdir(parents=True, exist_ok=True)
    command = [
        str(sumo_binary("netconvert")),
        "--node-files", str(source / "road.nod.xml"),
        "--edge-files", str(source / "road.edg.xml"),
        "--no-turnarounds", "true",
        "--output-file", str(out),
    ]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, check=False, env=_sumo_env())
    if done.returncode != 0:
        raise SumoNotAvailableError(f"netconvert failed ({done.returncode}): {done.stderr.strip()[-500:]}")
    return out


def _sumo_env() -> dict:
    import os

    env = dict(os.environ)
    env.setdefault("SUMO_HOME", str(sumo_home()))
    return env


def _xml_number(value: float) -> str:
    return repr(float(value))


def cc_vtype_xml(vtype_id: str, settings: SumoCC, **extra: float) -> str:
    """A ``<vType>`` of SUMO's CC model with the settings of ``settings`` (docs/lpf_sumo.md).

    ``accel``, ``decel``, ``maxSpeed``, ``tauEngine``, ``ccAccel``, ``ccDecel`` and ``kp`` are
    vType attributes; ``speedFactor = 1`` with ``speedDev = 0`` makes ``laneMaxV`` before the
    first controlled step the lane speed limit, as :mod:`speedmpc.mpc.controllers.lpf.laws` assumes. ``uMin`` and
    ``uMax`` are vehicle parameters (:func:`activate_cc`). ``extra`` adds attributes (e.g.
    ``minGap``, ``length``).
    """
    s = settings
    attributes = {
        "id": vtype_id,
        "carFollowModel": "CC",
        "lanesCount": "1",
        "accel": _xml_number(s.accel),
        "decel": _xml_number(s.decel),
        "emergencyDecel": _xml_number(max(s.decel, 9.0)),
        "maxSpeed": _xml_number(s.vtype_max_speed),
        "tauEngine": _xml_number(s.tau_engine),
        "ccAccel": _xml_number(s.cc_accel),
        "ccDecel": _xml_number(s.cc_decel),
        "kp": _xml_number(s.kp),
        "speedFactor": "1",
        "speedDev": "0",
        "color": "0,160,0",
        **{key: _xml_number(value) for key, value in extra.items()},
    }
    return "<vType " + " ".join(f'{k}="{v}"' for k, v in attributes.items()) + "/>"


def activate_cc(traci, vehicle_id: str, settings: SumoCC, desired: float) -> None:
    """Switch SUMO's cruise control on for a vehicle just inserted (docs/lpf_sumo.md).

    ACC (``carFollowModel.ccac = 1``: pure CC with no leader within 250 m), the engine lag
    ``cctau``, the clip ``ccumin``/``ccumax``, the first desired speed ``ccds``, no lane
    changes, and speed mode 0 when ``settings.speed_checks`` is false.
    """
    vehicle = traci.vehicle
    vehicle.setParameter(vehicle_id, "carFollowModel.ccac", "1")
    vehicle.setParameter(vehicle_id, "carFollowModel.cctau", _xml_number(settings.tau_engine))
    vehicle.setParameter(vehicle_id, "carFollowModel.ccumin", _xml_number(settings.u_min))
    vehicle.setParameter(vehicle_id, "carFollowModel.ccumax", _xml_number(settings.u_max))
    vehicle.setParameter(vehicle_id, "carFollowModel.ccds", _xml_number(desired))
    vehicle.setLaneChangeMode(vehicle_id, 0)
    if not settings.speed_checks:
        vehicle.setSpeedMode(vehicle_id, 0)


def set_desired_speed(traci, vehicle_id: str, desired: float) -> None:
    """Set the CC's desired speed ``ccds`` [m/s]; it acts from the next simulation step."""
    traci.vehicle.setParameter(vehicle_id, "carFollowModel.ccds", _xml_number(desired))


@dataclass
class SumoCCRun:
    """Per-step record of a SUMO CC vehicle, indexed like :class:`speedmpc.mpc.controllers.lpf.laws.LpfResult`.

    Attributes
    ----------
    t : numpy.ndarray
        Time [s] from the first controlled step (``t[0] = 0``), ``n + 1`` values.
    v : numpy.ndarray
        Speed SUMO reports at ``t`` [m/s], ``n + 1`` values.
    a : numpy.ndarray
        Acceleration SUMO reports at ``t[k + 1]``, the one applied over step ``k`` [m/s²], ``n`` values.
    controller_accel : numpy.ndarray
        The CC's controller acceleration ``u`` of step ``k`` (``carFollowModel.ccsa``) [m/s²], ``n`` values.
    s : numpy.ndarray
        Lane position SUMO reports at ``t`` [m], ``n + 1`` values.
    desired : numpy.ndarray
        Desired speed in force during step ``k`` [m/s], ``n`` values.
    sumo_time0 : float
        SUMO's time at ``t[0]`` [s] (the end of the insertion step).
    """

    t: np.ndarray
    v: np.ndarray
    a: np.ndarray
    controller_accel: np.ndarray
    s: np.ndarray
    desired: np.ndarray
    sumo_time0: float


def run_sumo_cc(
    settings: SumoCC,
    desired_speed: float | Callable[[float], float],
    duration: float,
    speed0: float = 0.0,
    network: str | Path | None = None,
) -> SumoCCRun:
    """Run one SUMO CC vehicle headless on the bundled ``reference`` road and record every step.

    The vehicle (a vType from :func:`cc_vtype_xml`) is inserted at the road's start with
    ``departSpeed = speed0``; the lane's speed limit is set to ``settings.lane_speed_limit``
    (``laneMaxV`` of the first controlled step) and SUMO's step length to ``settings.dt``.
    After the insertion step the cruise control is switched on (:func:`activate_cc`) and
    step ``k`` runs with ``ccds = desired_speed(t[k])``, written just before it.

    Parameters
    ----------
    settings : SumoCC
    desired_speed : float or callable
        Desired speed [m/s], constant or a function of time [s] from the first controlled step.
    duration : float
        Simulated time [s] after the insertion step; ``ceil(duration / dt)`` steps.
    speed0 : float
        Departure speed [m/s]; at most the lane speed limit and the vType's ``maxSpeed``
        (SUMO refuses a faster departure).
    network : path, optional
        A network with an edge ``reference`` (default: the bundled one).

    Returns
    -------
    SumoCCRun
    """
    libsumo = import_libsumo()
    if not isinstance(settings, SumoCC):
        raise ValueError(f"run_sumo_cc: settings = {settings!r}: must be a SumoCC")
    if not (0 < duration < math.inf):
        raise ValueError(f"run_sumo_cc: duration = {duration!r}: must be a positive finite number of seconds")
    if not (0 <= speed0 <= min(settings.lane_speed_limit, settings.vtype_max_speed)):
        raise ValueError(
            f"run_sumo_cc: speed0 = {speed0!r}: must be in [0, min(lane_speed_limit, vtype_max_speed)] "
            "(SUMO refuses a faster departure)"
        )
    desired_fn = desired_speed if callable(desired_speed) else (lambda t, c=float(desired_speed): c)
    dt = settings.dt
    n = int(math.ceil(duration / dt - 1e-9))
    length = ROAD_LENGTH if network is None else math.inf
    vid = "cc"
    with tempfile.TemporaryDirectory(prefix="speedmpc_sumo_") as tmp:
        routes = Path(tmp) / "cc.rou.xml"
        routes.write_text(
            "<routes>\n"
            f"    {cc_vtype_xml('cc_type', settings)}\n"
            f'    <route id="reference_route" edges="{REFERENCE_EDGE}"/>\n'
            f'    <vehicle id="{vid}" type="cc_type" route="reference_route" depart="0" departPos="0" '
            f'departSpeed="{_xml_number(speed0)}" departLane="0"/>\n'
            "</routes>\n",
            encoding="utf-8",
        )
        command = [
            "sumo",
            "--net-file", str(network or bundled_network()),
            "--route-files", str(routes),
            "--step-length", _xml_number(dt),
            *_QUIET,
        ]  # fmt: skip
        libsumo.start(command)
        try:
            libsumo.lane.setMaxSpeed(f"{REFERENCE_EDGE}_0", settings.lane_speed_limit)
            libsumo.simulationStep()
            if vid not in libsumo.vehicle.getIDList():
                raise RuntimeError("run_sumo_cc: SUMO did not insert the CC vehicle in its first step")
            time0 = libsumo.simulation.getTime()
            activate_cc(libsumo, vid, settings, float(desired_fn(0.0)))
            t = np.arange(n + 1) * dt
            v, s = np.zeros(n + 1), np.zeros(n + 1)
            a, u, desired = np.zeros(n), np.zeros(n), np.zeros(n)
            v[0], s[0] = libsumo.vehicle.getSpeed(vid), libsumo.vehicle.getLanePosition(vid)
            for k in range(n):
                desired[k] = float(desired_fn(float(t[k])))
                set_desired_speed(libsumo, vid, desired[k])
                libsumo.simulationStep()
                if vid not in libsumo.vehicle.getIDList():
                    raise RuntimeError(
                        f"run_sumo_cc: the CC vehicle left the {length:g} m road at t = {t[k + 1]:.2f} s; "
                        "shorten the run"
                    )
                v[k + 1] = libsumo.vehicle.getSpeed(vid)
                s[k + 1] = libsumo.vehicle.getLanePosition(vid)
                a[k] = libsumo.vehicle.getAcceleration(vid)
                u[k] = float(libsumo.vehicle.getParameter(vid, "carFollowModel.ccsa").split(":")[2])
        finally:
            libsumo.close()
    return SumoCCRun(t=t, v=v, a=a, controller_accel=u, s=s, desired=desired, sumo_time0=time0)


@dataclass
class SumoPlatoonRun:
    """Per-step record of a SUMO platoon: the leader (row 0) and the CC followers with their ACC, in order.

    Attributes
    ----------
    t : numpy.ndarray
        Time [s] from the first controlled step, ``n + 1`` values.
    speeds, positions : numpy.ndarray
        ``(followers + 1, n + 1)``: speeds [m/s] and lane positions of the fronts [m] SUMO reports.
    """

    t: np.ndarray
    speeds: np.ndarray
    positions: np.ndarray


def run_sumo_acc_platoon(settings: SumoCC, headway: float, leader_speed: Callable[[float], float], followers: int,
                         duration: float, speed0: float, desired: float, length: float, min_gap: float,
                         network: str | Path | None = None) -> SumoPlatoonRun:
    """Run a platoon of SUMO CC vehicles with their ACC (``ccac = 1``, ``ccaht = headway``) behind a leader.

    The leader (SUMO's default model, speed mode 0) is driven by ``setSpeed(leader_speed(t[k]))``
    before step ``k``; the followers start at ``speed0`` at the ACC's equilibrium gap
    ``min_gap + 2 + headway speed0`` with the desired speed ``desired``. Every vehicle is ``length``
    long; the followers' ``minGap`` is ``min_gap``.
    """
    libsumo = import_libsumo()
    dt = settings.dt
    n = int(math.ceil(duration / dt - 1e-9))
    spacing = min_gap + SUMO_ACC_SPACING + headway * speed0 + length
    ids = ["leader"] + [f"f{i}" for i in range(1, followers + 1)]
    with tempfile.TemporaryDirectory(prefix="speedmpc_sumo_") as tmp:
        routes = Path(tmp) / "platoon.rou.xml"
        vehicles = [f'    <vehicle id="{vid}" type="{"lead_type" if i == 0 else "cc_type"}" route="reference_route" '
                    f'depart="0" departPos="{_xml_number((followers - i) * spacing + length)}" '
                    f'departSpeed="{_xml_number(speed0)}" departLane="0"/>' for i, vid in enumerate(ids)]
        routes.write_text(
            "<routes>\n"
            f"    {cc_vtype_xml('cc_type', settings, minGap=min_gap, length=length)}\n"
            f'    <vType id="lead_type" accel="10" decel="10" emergencyDecel="10" sigma="0" maxSpeed="60" '
            f'speedFactor="1" speedDev="0" length="{_xml_number(length)}"/>\n'
            f'    <route id="reference_route" edges="{REFERENCE_EDGE}"/>\n' + "\n".join(vehicles) + "\n</routes>\n",
            encoding="utf-8",
        )
        command = ["sumo", "--net-file", str(network or bundled_network()), "--route-files", str(routes),
                   "--step-length", _xml_number(dt), "--collision.action", "none", *_QUIET]
        libsumo.start(command)
        try:
            libsumo.lane.setMaxSpeed(f"{REFERENCE_EDGE}_0", settings.lane_speed_limit)
            libsumo.simulationStep()
            if set(libsumo.vehicle.getIDList()) != set(ids):
                raise RuntimeError("run_sumo_acc_platoon: SUMO did not insert every vehicle in its first step")
            libsumo.vehicle.setSpeedMode("leader", 0)
            for vid in ids[1:]:
                activate_cc(libsumo, vid, settings, desired)
                libsumo.vehicle.setParameter(vid, "carFollowModel.ccaht", _xml_number(headway))
            t = np.arange(n + 1) * dt
            speeds, positions = np.zeros((len(ids), n + 1)), np.zeros((len(ids), n + 1))
            for k in range(n + 1):
                for i, vid in enumerate(ids):
                    speeds[i, k] = libsumo.vehicle.getSpeed(vid)
                    positions[i, k] = libsumo.vehicle.getLanePosition(vid)
                if k < n:
                    libsumo.vehicle.setSpeed("leader", float(leader_speed(float(t[k]))))
                    libsumo.simulationStep()
        finally:
            libsumo.close()
    return SumoPlatoonRun(t, speeds, positions)


__all__ = [
    "EGO_EDGE",
    "INSTALL_HINT",
    "LANE_SPEED",
    "REFERENCE_EDGE",
    "ROAD_LENGTH",
    "SumoCCRun",
    "SumoPlatoonRun",
    "SumoNotAvailableError",
    "activate_cc",
    "build_network",
    "bundled_network",
    "cc_vtype_xml",
    "run_sumo_acc_platoon",
    "import_libsumo",
    "import_traci",
    "run_sumo_cc",
    "set_desired_speed",
    "sumo_binary",
    "sumo_home",
    "sumo_version",
]
