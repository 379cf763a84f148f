"""The eco MPC: the eco planner's speed over the road ahead, tracked by the MPC's real-time step.

Whenever the vehicle enters a stage of the road (or the set speed changes) the planner
(:class:`speedmpc.mpc.eco.planner.EcoPlanner`) plans the fuel-optimal speed over the
look-ahead from the measured position, speed and gear; at every sample the plan,
sampled at the positions the vehicle reaches following it, becomes the reference of the
tracking MPC (:class:`speedmpc.mpc.controllers.nmpc.controller.MPCController`), whose compiled
step, status checks, deadline and fallbacks are unchanged. The command's computation time is
the plan's and the step's together.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from speedmpc.models.dynamics import VehicleModel
from speedmpc.mpc.controllers.base import Command, Controller, Observation
from speedmpc.mpc.controllers.nmpc.controller import MPCController, MPCSettings
from speedmpc.mpc.controllers.pi.controller import PISettings
from speedmpc.mpc.eco.planner import EcoPlanner, EcoSettings
from speedmpc.scenarios.routes import Route

TRACKING_DEFAULTS = {"w_rate": 20.0, "solver": "rti"}
"""The tracking MPC's settings under the eco planner unless a scenario sets them: the plan moves in
steps of the speed grid from stage to stage, and a heavier weight on effort changes (20 against
the tracking MPC's 2) follows it with a steadier pedal instead of chasing every step; the smooth
plan needs no converged SQP, and the real-time iteration bounds the step."""


class EcoMPCController(Controller):
    """Eco-driving MPC (see the module docstring).

    Parameters
    ----------
    model : VehicleModel
    settings : MPCSettings
        The tracking MPC's settings.
    fallback : PISettings
        Its PI fallback's.
    eco : EcoSettings
    road : Route
        The road from position 0, long enough for the run and the look-ahead beyond it.
    payload : float
        [kg].
    set_speeds : tuple of float
        Set speeds [m/s] whose stages are computed before the run (others when first met).
    """

    name = "eco"

    def __init__(
        self,
        model: VehicleModel,
        settings: MPCSettings,
        fallback: PISettings,
        eco: EcoSettings,
        road: Route,
        payload: float,
        set_speeds: tuple[float, ...] = (),
    ):
        super().__init__(settings.sample_time, settings.horizon)
        self.tracking = MPCController(model, settings, fallback)
        self.planner = EcoPlanner(model, road, eco, payload)
        for set_speed in set_speeds:
            self.planner.prepare(set_speed)
        self.last_plan: tuple[np.ndarray, np.ndarray] | None = None
        self._planned: tuple[int, float] | None = None
        self.plan_times: list[float] = []
        """Wall time [s] spent planning at each step of the run (0 where it kept its plan); the
        commands' ``solve_time`` includes it."""

    def reset(self) -> None:
        self.tracking.reset()
        self.last_plan, self._planned = None, None
        self.plan_times = []

    def step(self, observation: Observation) -> Command:
        start = time.perf_counter()
        set_speed = float(observation.preview.speed_ref[0])
        position, speed = float(observation.state[0]), observation.speed
        key = (self.planner.stage_index(position), set_speed)
        planning = 0.0
        if key != self._planned:
            self.last_plan, self._planned = self.planner.plan(position, speed, set_speed, observation.gear), key
            planning = time.perf_counter() - start
        self.plan_times.append(planning)
        positions, speeds = self.last_plan
        reference = np.empty(self.horizon + 1)
        reference[0] = speed
        s = position
        for k in range(1, self.horizon + 1):
            s += float(np.interp(s, positions, speeds)) * self.sample_time
            reference[k] = np.interp(s, positions, speeds)
        preview = replace(observation.preview, speed_ref=reference)
        command = self.tracking.step(replace(observation, preview=preview))
        return replace(command, solve_time=time.perf_counter() - start)
