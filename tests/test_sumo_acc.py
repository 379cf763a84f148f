"""SUMO's ACC (its CC model with ``ccac = 1``) in Python, step for step against a running SUMO 1.28.

A CC vehicle with its ACC active follows a leader that SUMO drives by ``setSpeed`` along a
speed profile; the leader's SUMO state at each step is the input of
:func:`speedmpc.mpc.controllers.lpf.laws.sumo_acc_step`, whose speeds must equal SUMO's to 1e-9 m/s
(positions by SUMO's Euler update ``x += v_next dt``), in both speed modes.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest

libsumo = pytest.importorskip("libsumo", reason="SUMO is not installed: pip install -e '.[sumo]'")

from speedmpc.mpc.controllers.lpf.laws import SumoACC, SumoCC, sumo_acc_step  # noqa: E402
from speedmpc.mpc.sumo.native import bundled_network, cc_vtype_xml  # noqa: E402

TOLERANCE = 1e-9
MIN_GAP, LENGTH = 2.5, 5.0


def _profile(kind: str):
    if kind == "brake_to_stop":
        return lambda t: max(0.0, 20.0 - 3.0 * max(t - 5.0, 0.0))
    if kind == "stop_and_go":
        return lambda t: float(np.interp(t, [0, 5, 12, 18, 26, 40], [20, 20, 0, 0, 15, 15]))
    if kind == "oscillation":
        return lambda t: 20.0 + 3.0 * np.sin(2 * np.pi * t / 12.0)
    raise ValueError(kind)


def _run_sumo(settings: SumoCC, headway: float, lead, lead_position: float, steps: int, desired: float):
    vtype = cc_vtype_xml("cc", settings).replace("/>", f' minGap="{MIN_GAP!r}" length="{LENGTH!r}"/>', 1)
    routes = f"""<routes>
{vtype}
<vType id="lead" accel="10" decel="10" emergencyDecel="10" sigma="0" maxSpeed="60" speedFactor="1" speedDev="0"
 length="{LENGTH!r}"/>
<route id="r" edges="reference"/>
<vehicle id="L" type="lead" route="r" depart="0" departPos="{lead_position!r}" departSpeed="20" departLane="0"/>
<vehicle id="F" type="cc" route="r" depart="0" departPos="0" departSpeed="20" departLane="0"/>
</routes>"""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "acc.rou.xml"
        path.write_text(routes)
        libsumo.start(["sumo", "-n", str(bundled_network()), "-r", str(path), "--step-length", repr(settings.dt),
                       "--no-step-log", "true", "--no-warnings", "true", "--collision.action", "none"])
        try:
            libsumo.lane.setMaxSpeed("reference_0", settings.lane_speed_limit)
            libsumo.simulationStep()
            libsumo.vehicle.setSpeedMode("L", 0)
            for key, value in (("ccac", 1), ("cctau", settings.tau_engine), ("ccds", desired), ("ccaht", headway)):
                libsumo.vehicle.setParameter("F", f"carFollowModel.{key}", repr(value))
            libsumo.vehicle.setLaneChangeMode("F", 0)
            if not settings.speed_checks:
                libsumo.vehicle.setSpeedMode("F", 0)
            record = []
            for k in range(steps + 1):
                vehicle = libsumo.vehicle
                record.append([vehicle.getLanePosition(n) for n in ("F", "L")] +
                              [vehicle.getSpeed(n) for n in ("F", "L")] + [vehicle.getAcceleration("F")])
                if k < steps:
                    vehicle.setSpeed("L", lead(k * settings.dt))
                    libsumo.simulationStep()
        finally:
            libsumo.close()
    return np.array(record)


@pytest.mark.parametrize("speed_checks", [True, False])
@pytest.mark.parametrize(
    ("kind", "headway", "lead_position", "desired"),
    [("brake_to_stop", 1.5, 45.0, 30.0), ("stop_and_go", 1.0, 40.0, 25.0), ("oscillation", 1.5, 60.0, 30.0),
     ("brake_to_stop", 1.5, 380.0, 30.0)],  # the last starts beyond the ACC's 250 m: cruise, then follow
)
def test_sumo_acc_equals_real_sumo(kind, headway, lead_position, desired, speed_checks):
    settings = SumoCC(dt=0.1, speed_checks=speed_checks, lane_speed_limit=36.0)
    steps = 500
    record = _run_sumo(settings, headway, _profile(kind), lead_position, steps, desired)
    x, v, a = record[0, 0], record[0, 2], record[0, 4]
    lane_max = settings.lane_speed_limit
    speeds, positions = [v], [x]
    for k in range(steps):
        x_lead, v_lead = record[k, 1], record[k, 3]
        gap = x_lead - LENGTH - x - MIN_GAP
        v, a = sumo_acc_step(settings, SumoACC(headway), v, a, desired, lane_max, gap, v_lead)
        x += v * settings.dt
        lane_max = desired
        speeds.append(v)
        positions.append(x)
    assert np.max(np.abs(np.array(speeds) - record[:, 2])) <= TOLERANCE
    assert np.max(np.abs(np.array(positions) - record[:, 0])) <= 1e3 * TOLERANCE
    following = record[:, 1] - LENGTH - record[:, 0] < 250.0
    assert np.any(following)  # the ACC law, not the cruise law alone, was exercised
