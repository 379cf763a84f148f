"""A platoon of speedmpc vehicles inside a running SUMO: each follower's plant and controller co-simulated.

As in the single-vehicle co-simulation (:mod:`speedmpc.mpc.sumo.cosim`), every SUMO step of
:data:`STEP` each follower's closed loop advances its plant, whose speed and position are then
imposed on its SUMO vehicle (speed mode 0, ``setSpeed`` and a ``moveTo`` correction). Here the
followers' radars read SUMO (:class:`SumoRadar`: ``getLeader`` and ``getSpeed`` of the vehicle
ahead), and SUMO drives the leader along the leader's speed profile (``setSpeed``). The result is a
:class:`speedmpc.mpc.simulation.platoon.PlatoonRun`, comparable with speedmpc's own platoon.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from speedmpc.models.dynamics import VehicleModel
from speedmpc.models.simulate import Profile
from speedmpc.mpc.controllers.base import Controller
from speedmpc.mpc.simulation.closed_loop import PLANT_DT, ClosedLoop
from speedmpc.mpc.simulation.platoon import VEHICLE_LENGTH, PlatoonRun
from speedmpc.mpc.sumo.native import EGO_EDGE, bundled_network, import_libsumo
from speedmpc.scenarios.case import ComfortLimits, DrivingCase
from speedmpc.scenarios.lead import LeadMeasurement, LeadTruth, LeadVehicle

STEP = 0.1
"""SUMO's step length [s]."""
_QUIET = ["--no-step-log", "true", "--no-warnings", "true", "--collision.action", "none"]


class SumoRadar:
    """A follower's radar reading SUMO: the vehicle ahead's gap (``minGap`` 0: bumper to bumper) and speed."""

    def __init__(self, sumo, vehicle_id: str, sample_time: float):
        self.sumo, self.vehicle_id, self.sample_time = sumo, vehicle_id, sample_time
        self._speed_before: float | None = None

    def measure(self, t: float, ego_position: float) -> tuple[LeadTruth | None, LeadMeasurement | None]:
        """The vehicle ahead as SUMO has it now (truth and report: no delay, no noise)."""
        ahead = self.sumo.vehicle.getLeader(self.vehicle_id, 1000.0)
        if not ahead or not ahead[0]:
            return None, None
        speed = float(self.sumo.vehicle.getSpeed(ahead[0]))
        before = speed if self._speed_before is None else self._speed_before
        self._speed_before = speed
        truth = LeadTruth(float(ahead[1]), speed, (speed - before) / self.sample_time, -1)
        return truth, LeadMeasurement(truth.gap, truth.speed, truth.accel)


def run_platoon_in_sumo(model: VehicleModel, controllers: list[Controller], leader: LeadVehicle, set_speed: float,
                        duration: float, desired_gap, comfort: ComfortLimits | None = None,
                        length: float = VEHICLE_LENGTH) -> PlatoonRun:
    """The platoon of :func:`speedmpc.mpc.simulation.platoon.run_platoon`, each follower co-simulated in SUMO.

    Parameters are those of :func:`~speedmpc.mpc.simulation.platoon.run_platoon`; the followers start
    at the same places and speeds, on the bundled network's ``ego`` road.
    """
    sumo = import_libsumo()
    comfort = comfort or ComfortLimits.car()
    gap = float(desired_gap(leader.speed0))
    n = len(controllers)
    ts = controllers[0].sample_time
    per_sample, plant_steps = round(ts / STEP), round(STEP / PLANT_DT)
    ids = ["leader"] + [f"f{i}" for i in range(1, n + 1)]
    fronts = [n * (gap + length) + length] + [(n - i) * (gap + length) + length for i in range(1, n + 1)]
    times, speeds, _ = leader.kinematics(duration + STEP)
    with tempfile.TemporaryDirectory(prefix="speedmpc_sumo_") as tmp:
        routes = Path(tmp) / "platoon.rou.xml"
        vehicles = [f'    <vehicle id="{vid}" type="car" route="r" depart="0" departPos="{front!r}" '
                    f'departSpeed="{leader.speed0!r}" departLane="0"/>' for vid, front in zip(ids, fronts)]
        routes.write_text(
            "<routes>\n"
            f'    <vType id="car" accel="10" decel="10" emergencyDecel="10" sigma="0" maxSpeed="60" speedFactor="1" '
            f'speedDev="0" length="{length!r}" minGap="0"/>\n'
            f'    <route id="r" edges="{EGO_EDGE}"/>\n' + "\n".join(vehicles) + "\n</routes>\n",
            encoding="utf-8",
        )
        sumo.start(["sumo", "--net-file", str(bundled_network()), "--route-files", str(routes),
                    "--step-length", repr(STEP), *_QUIET])
        try:
            sumo.lane.setMaxSpeed(f"{EGO_EDGE}_0", 60.0)
            sumo.simulationStep()
            if set(sumo.vehicle.getIDList()) != set(ids):
                raise RuntimeError("run_platoon_in_sumo: SUMO did not insert every vehicle in its first step")
            lane = sumo.vehicle.getLaneID("f1")
            loops = []
            for vid, controller in zip(ids[1:], controllers):
                sumo.vehicle.setSpeedMode(vid, 0)
                sumo.vehicle.setLaneChangeMode(vid, 0)
                # the plant's position is the SUMO front's on the lane
                case = DrivingCase(duration, Profile.constant(set_speed), speed0=leader.speed0, comfort=comfort,
                                   position0=float(sumo.vehicle.getLanePosition(vid)))
                loops.append(ClosedLoop(model, controller, case, radar=SumoRadar(sumo, vid, ts)))
            sumo.vehicle.setSpeedMode("leader", 0)
            steps = round(duration / STEP)
            leader_speed = []
            for j in range(steps):
                if j % per_sample == 0:
                    leader_speed.append(float(sumo.vehicle.getSpeed("leader")))
                    for loop in loops:
                        loop.sample()
                for vid, loop in zip(ids[1:], loops):
                    x = loop.advance(plant_steps)
                    sumo.vehicle.setSpeed(vid, float(x[1]))
                    sumo.vehicle.moveTo(vid, lane, float(x[0] - x[1] * STEP))
                sumo.vehicle.setSpeed("leader", float(np.interp((j + 1) * STEP, times, speeds)))
                sumo.simulationStep()
            leader_speed.append(float(sumo.vehicle.getSpeed("leader")))
            for loop in loops:
                loop.sample()
        finally:
            sumo.close()
    results = [loop.result() for loop in loops]
    return PlatoonRun(results[0].series["t"], np.array(leader_speed), results)
