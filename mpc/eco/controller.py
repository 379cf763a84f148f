"""The eco MPC: the eco planner's speed over the road ahead, tracked by the MPC's real-time step.

Whenever the vehicle enters a stage of the road (or the set speed changes) the planner
(:class:`speedmpc.mpc.eco.planner.EcoPlanner`) plans the fuel-optimal speed over the
look-ahead from the measured position, speed and gear; at every sample the plan,
sampled at the positions the vehicle reaches following it, becomes the reference of the
tracking MPC (:class:`speedmpc.mpc.controllers.nmpc.controller.MPCController`), whose compiled
step, status checks, deadline and fallbacks are unchanged.

A plan's backward recursion does not depend on the measured state, so it is prepared ahead,
as the real-time iteration prepares its QP: after each command the controller advances the
recursion of the next stage's plan by :attr:`EcoMPCController.preparation_slice` stages,
enough to finish it within the fewest samples a stage can take inside the band. On entering
the stage only the forward pass from the measured speed and gear remains; a plan whose
recursion was not ready (the first of a run, after a change of set speed, or a stage crossed
faster than the band allows) is completed at once and counted
(:attr:`EcoMPCController.unprepared_plans`), and where the set speed is out of reach at the end of
the look-ahead the plan's recursion to a free end is computed at once. The command's
computation time is everything done at its sample: the forward pass, the step and the
preparation.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from speedmpc.models.dynamics import VehicleModel
from speedmpc.mpc.controllers.base import Command, Controller, Observation
from speedmpc.mpc.controllers.nmpc.controller import MPCController, MPCSettings
from speedmpc.mpc.controllers.pi.controller import PISettings
from speedmpc.mpc.eco.optimum import BackwardRecursion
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
        fastest = (1.0 + eco.band[1]) * max(set_speeds, default=0.0)
        samples = math.floor(eco.distance_step / (fastest * settings.sample_time)) if fastest > 0 else 1
        self.preparation_slice = math.ceil(self.planner.window / max(samples, 1))
        """Stages of the next plan's recursion advanced after each command."""
        self.reset()

    def reset(self) -> None:
        self.tracking.reset()
        self.last_plan: tuple[np.ndarray, np.ndarray] | None = None
        self._planned: tuple[int, float] | None = None
        self._prepared: tuple[tuple[int, float], BackwardRecursion] | None = None
        self.plan_times: list[float] = []
        """Wall time [s] spent planning at each step of the run, preparing included (0 where it did
        neither); the commands' ``solve_time`` includes it."""
        self.feedback_times: list[float] = []
        """Wall time [s] from the observation to the command at each step (the forward pass and the step)."""
        self.unprepared_plans = 0
        """Plans computed at once because their recursion was not ready."""

    def step(self, observation: Observation) -> Command:
        start = time.perf_counter()
        set_speed = float(observation.preview.speed_ref[0])
        position, speed = float(observation.state[0]), observation.speed
        stage = self.planner.stage_index(position)
        key = (stage, set_speed)
        planning = 0.0
        if key != self._planned:
            prepared = self._prepared[1] if self._prepared and self._prepared[0] == key else None
            if prepared is None or not prepared.done:
                self.unprepared_plans += 1
            self.last_plan = self.planner.plan(position, speed, set_speed, observation.gear, prepared)
            self._planned = key
            planning = time.perf_counter() - start
        positions, speeds = self.last_plan
        reference = np.empty(self.horizon + 1)
        reference[0] = speed
        s = position
        for k in range(1, self.horizon + 1):
            s += float(np.interp(s, positions, speeds)) * self.sample_time
            reference[k] = np.interp(s, positions, speeds)
        preview = replace(observation.preview, speed_ref=reference)
        command = self.tracking.step(replace(observation, preview=preview))
        self.feedback_times.append(time.perf_counter() - start)
        preparing = time.perf_counter()
        upcoming = (stage + 1, set_speed)
        if self._prepared is None or self._prepared[0] != upcoming:
            self._prepared = (upcoming, self.planner.recursion(stage + 1, set_speed))
        self._prepared[1].advance(self.preparation_slice)
        self.plan_times.append(planning + time.perf_counter() - preparing)
        return replace(command, solve_time=time.perf_counter() - start)
