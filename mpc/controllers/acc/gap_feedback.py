"""The classical adaptive cruise control: constant-time-gap feedback on the radar's gap and relative speed.

With a vehicle ahead the law asks for the acceleration ::

    a_follow = k_gap (gap - s0 - T v) + k_speed (v_lead - v)

towards the desired gap ``s0 + T v`` (standstill gap ``s0``, time gap ``T``); cruising it asks
for ``a_cruise = k_cruise (v_set - v)``; it applies the lower of the two (the set speed is an
upper target). The request is held within ISO 15622's envelope at the measured speed
(:func:`speedmpc.mpc.simulation.following.envelope`: acceleration, deceleration and, from one
sample to the next, :data:`JERK_MARGIN` of its jerk, as the plant's torque lag and brakes turn
a ramped request into a slightly steeper acceleration) and the comfort acceleration, then turned into throttle or brake
by the static inverse of the vehicle model the PI uses
(:class:`speedmpc.mpc.controllers.pi.controller.ForceMap`): the wheel force is the road load
(aero, rolling, grade at the previewed grade and wind) plus the effective mass times the
acceleration. Below :data:`~speedmpc.mpc.controllers.pi.controller.HOLD_SPEED` a request to slow down
holds the vehicle at rest as the PI does (the brake force that stops it at
:data:`~speedmpc.mpc.controllers.pi.controller.HOLD_DECEL`, more against a downhill grade).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from speedmpc.models.checks import require_positive
from speedmpc.models.dynamics import VehicleModel
from speedmpc.mpc.controllers.base import OK, Command, Controller, Observation
from speedmpc.mpc.controllers.pi.controller import HOLD_DECEL, HOLD_SPEED, ForceMap
from speedmpc.mpc.simulation.following import envelope
from speedmpc.scenarios.case import ComfortLimits

TIME_GAP = 1.5
"""Default time gap T of the desired gap ``s0 + T v`` [s] (this ACC's and the lead-following MPC's)."""
STANDSTILL_GAP = 5.0
"""Default standstill gap s0 of the desired gap [m] (this ACC's and the lead-following MPC's)."""
JERK_MARGIN = 0.8
"""Share of the envelope's jerk the request changes by per second at most."""


@dataclass(frozen=True)
class GapFeedbackSettings:
    """Gap policy and gains of :class:`GapFeedbackACC` (see the module docstring)."""

    sample_time: float = 0.2
    """Ts [s]."""
    time_gap: float = TIME_GAP
    """T [s]."""
    standstill_gap: float = STANDSTILL_GAP
    """s0 [m]."""
    k_gap: float = 0.2
    """Gain on the gap error [1/s²]."""
    k_speed: float = 0.6
    """Gain on the relative speed [1/s]."""
    k_cruise: float = 0.4
    """Gain on the set-speed error [1/s]."""
    comfort: ComfortLimits = ComfortLimits.car()
    """The acceleration request stays at or below ``comfort.accel``."""

    def __post_init__(self):
        for name in ("sample_time", "time_gap", "standstill_gap", "k_gap", "k_speed", "k_cruise"):
            require_positive("GapFeedbackSettings", name, getattr(self, name))


class GapFeedbackACC(Controller):
    """Constant-time-gap feedback ACC (see the module docstring)."""

    name = "acc"

    def __init__(self, model: VehicleModel, settings: GapFeedbackSettings):
        super().__init__(settings.sample_time, horizon=1)
        self.model, self.settings = model, settings
        self.map = ForceMap(model)
        self.reset()

    def reset(self) -> None:
        self.requested = None
        """The acceleration asked for at the last sample [m/s²] (the jerk limit's reference)."""

    def desired_acceleration(self, observation: Observation) -> float:
        """The law's acceleration request before the envelope [m/s²]."""
        s, v = self.settings, observation.speed
        accel = s.k_cruise * (observation.preview.speed_ref[0] - v)
        lead = observation.lead
        if lead is not None:
            follow = s.k_gap * (lead.gap - s.standstill_gap - s.time_gap * v) + s.k_speed * (lead.speed - v)
            accel = min(accel, follow)
        return accel

    def step(self, observation: Observation) -> Command:
        start = time.perf_counter()
        s, v = self.settings, observation.speed
        a_max, d_max, j_max = (float(x) for x in envelope(v))
        accel = min(max(self.desired_acceleration(observation), -d_max), min(a_max, s.comfort.accel))
        if self.requested is not None:
            step = JERK_MARGIN * j_max * s.sample_time
            accel = min(max(accel, self.requested - step), self.requested + step)
        self.requested = accel
        preview = observation.preview
        f0, f1, m_eff = self.map.force_range(v, observation.gear, observation.payload)
        load = self.map.road_load(v, preview.grade[0], preview.headwind[0], observation.payload)
        brake_range = self.map.brake_range(v, observation.gear, preview.grade[0], observation.payload)
        if v < HOLD_SPEED and accel < 0.0:
            hold = m_eff * HOLD_DECEL + max(0.0, -load)
            return Command(0.0, min(1.0, hold / max(brake_range[0], 1e-9)), OK, time.perf_counter() - start)
        throttle, brake, _ = self.map.command(load + m_eff * accel, f0, f1, brake_range)
        return Command(throttle, brake, OK, time.perf_counter() - start)
