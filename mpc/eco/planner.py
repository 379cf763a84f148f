"""The eco planner: the fuel-optimal speed over the road ahead, planned again at every sample.

Over a look-ahead of ``lookahead`` metres the planner solves the same stage problem as
:func:`speedmpc.mpc.eco.optimum.fuel_optimum` (the vehicle model's fuel, the speed band, the
shift schedule's gears) for ``fuel + time_weight · time + accel_weight · a² · time``, from the grid speed nearest the
measured speed at the start of the stage the vehicle is in to the set speed at the end of the
look-ahead (or free there where the set speed cannot be reached). Stages lie on a fixed grid of the road, so
each is computed once and reused by every later plan; a plan is one backward recursion over
the window. The eco MPC tracks the plan's speed with the tracking MPC's real-time step.

The default time weight is the one at which holding the set speed on a level road is optimal:
``λ = v² d(fuel per metre)/dv`` at the set speed, so that on a level road the plan is the set
speed and on hills it trades fuel against time at that rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from speedmpc.models.dynamics import VehicleModel
from speedmpc.models.errors import SettingError
from speedmpc.mpc.eco.optimum import GEAR_CHOICES, BackwardRecursion, OptimumSettings, StageCosts
from speedmpc.scenarios.routes import Route

LEVEL = Route(
    "level",
    "a level road",
    "the planner's reference for its default time weight",
    np.array([0.0, 1e7]),
    np.zeros(2),
    np.zeros(2),
)
"""A level road, on which the default time weight is found."""
PLANNER_GEAR_CHOICES = (*GEAR_CHOICES, "follow")
"""How the planner treats the gear (:attr:`EcoSettings.gears`)."""


@dataclass(frozen=True)
class EcoSettings:
    """What the eco planner plans with.

    Attributes
    ----------
    lookahead : float
        Distance planned ahead [m].
    band : tuple of float
        Speed band around the set speed as fractions (``(-0.08, 0.05)``: -8 % / +5 %).
    time_weight : float or None
        Fuel-equivalent of a second [kg/s]; ``None``: the weight at which the set speed is optimal on a level road.
    distance_step : float
        Stage length [m].
    speed_step : float
        Speed grid step [m/s].
    gears : str
        ``"schedule"`` and ``"free"``: the gear a decision of each stage, as
        :attr:`speedmpc.mpc.eco.optimum.OptimumSettings.gears`; ``"follow"``: the gear a state that
        starts at the engaged gear and follows the shift schedule (:meth:`StageCosts.following`), so
        that the plan pays for the gear the gearbox will be in, and can lift the throttle to make it
        upshift.
    accel_weight : float
        Weight [kg s³/m²] of ``a² Δt`` per stage (``a`` its uniform acceleration): keeps the plan from
        the stage-to-stage pulses the optimum may take, which the engine's torque lag and the shift
        schedule cannot follow.
    """

    lookahead: float = 2000.0
    band: tuple[float, float] = (-0.08, 0.05)
    time_weight: float | None = None
    distance_step: float = 50.0
    speed_step: float = 0.1
    gears: str = "schedule"
    accel_weight: float = 0.003

    def __post_init__(self):
        owner = "EcoSettings"
        if not (math.isfinite(self.lookahead) and self.lookahead >= 2 * self.distance_step):
            raise SettingError(owner, "lookahead", self.lookahead, "must be at least two distance steps")
        if self.time_weight is not None and not (math.isfinite(self.time_weight) and self.time_weight >= 0.0):
            raise SettingError(owner, "time_weight", self.time_weight, "must be a number >= 0 kg/s, or None")
        if not (math.isfinite(self.accel_weight) and self.accel_weight >= 0.0):
            raise SettingError(owner, "accel_weight", self.accel_weight, "must be a number >= 0 kg s^3/m^2")
        if self.gears not in PLANNER_GEAR_CHOICES:
            raise SettingError(owner, "gears", self.gears, f"must be one of {list(PLANNER_GEAR_CHOICES)}")
        OptimumSettings(1.0, self.band, None, self.distance_step, self.speed_step)  # checks the band and the grids


class EcoPlanner:
    """Plans the fuel-optimal speed over the road ahead (see the module docstring).

    Parameters
    ----------
    model : VehicleModel
    road : Route
        The road the vehicle drives, from position 0, long enough for the look-ahead beyond the run.
    settings : EcoSettings
    payload, headwind : float
        [kg], [m/s].
    """

    def __init__(self, model: VehicleModel, road: Route, settings: EcoSettings, payload: float, headwind: float = 0.0):
        self.model, self.road, self.settings = model, road, settings
        self.payload, self.headwind = payload, headwind
        self.window = int(round(settings.lookahead / settings.distance_step))
        self._costs: dict[float, tuple[StageCosts, float]] = {}

    def _problem(self, set_speed: float) -> tuple[StageCosts, float]:
        """The stage costs and the time weight at a set speed (made once per set speed)."""
        key = round(set_speed, 9)
        if key not in self._costs:
            s = self.settings
            decision = s.gears if s.gears in GEAR_CHOICES else "schedule"  # "follow": the default weight's gear
            optimum = OptimumSettings(
                set_speed, s.band, None, s.distance_step, s.speed_step, self.payload, self.headwind, decision
            )
            costs = StageCosts(self.model, self.road, optimum)
            weight = s.time_weight if s.time_weight is not None else level_time_weight(self.model, optimum)
            self._costs[key] = (costs, weight)
        return self._costs[key]

    def prepare(self, set_speed: float) -> None:
        """Compute every stage of the road at ``set_speed`` now, so that no plan at it waits for one."""
        costs, _ = self._problem(set_speed)
        for k in range(self.stage_count):
            costs.following(k) if self.settings.gears == "follow" else costs.stage(k)

    @property
    def stage_count(self) -> int:
        """Number of whole stages on the road."""
        return int(math.floor(self.road.length / self.settings.distance_step + 1e-9))

    def stage_index(self, position: float) -> int:
        """The stage the vehicle is in at ``position`` [m]."""
        return int(math.floor(position / self.settings.distance_step + 1e-9))

    def time_weight(self, set_speed: float) -> float:
        """The time weight [kg/s] the plans at ``set_speed`` use."""
        return self._problem(set_speed)[1]

    def recursion(self, first: int, set_speed: float, terminal: str = "set_speed") -> BackwardRecursion:
        """The plan's backward recursion over the look-ahead from stage ``first``, not yet advanced.

        ``terminal``: ``"set_speed"``, the set speed at the end of the look-ahead; ``"free"``, any speed there.
        """
        costs, weight = self._problem(set_speed)
        n = len(costs.speeds)
        step_cost = weight * costs.time + self.settings.accel_weight * costs.acceleration**2 * costs.time
        window = range(first, first + self.window)
        following = self.settings.gears == "follow"
        stages = [costs.following(k) if following else costs.stage(k)["fuel"] for k in window]
        end = int(np.argmin(np.abs(costs.speeds - set_speed)))
        cost = np.where(np.arange(n) == end, 0.0, np.inf) if terminal == "set_speed" else np.zeros(n)
        return BackwardRecursion(stages, step_cost, cost, following)

    def plan(
        self, position: float, speed: float, set_speed: float, gear: int, prepared: BackwardRecursion | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Stage boundaries [m] and planned speeds [m/s] over the look-ahead, from the stage the vehicle is in.

        The plan starts at the start of the current stage with the measured speed (the grid speed
        nearest it) and, with ``gears = "follow"``, the engaged ``gear`` (1-based), so that its speed over
        the current stage is already the planned one; the first speed returned is the measured one.
        ``prepared``: this stage's :meth:`recursion` to the set speed, advanced beforehand (what remains of
        it is advanced now).
        """
        costs, _ = self._problem(set_speed)
        first = self.stage_index(position)
        start = int(np.argmin(np.abs(costs.speeds - speed)))
        engaged = int(gear) - 1 if self.settings.gears == "follow" else 0
        path = None
        for terminal in ("set_speed", "free"):  # free there if the set speed cannot be reached
            recursion = prepared if prepared is not None and terminal == "set_speed" else None
            recursion = recursion or self.recursion(first, set_speed, terminal)
            recursion.advance()
            path = recursion.path(start, engaged)
            if path is not None:
                break
        if path is None:  # no transition from the measured speed at all: hold it
            path = np.full(self.window + 1, start, dtype=np.int32)
        positions = costs.step * np.arange(first, first + self.window + 1)
        return positions, np.concatenate([[speed], costs.speeds[path[1:]]])


def level_time_weight(model: VehicleModel, settings: OptimumSettings) -> float:
    """``v² d(fuel per metre)/dv`` at the set speed on a level road [kg/s]: the weight that makes it optimal there."""
    costs = StageCosts(model, LEVEL, replace(settings, band=(-0.08, 0.05)))
    level = costs.stage(0)
    i = int(np.argmin(np.abs(costs.speeds - settings.set_speed)))
    per_metre = np.diag(level["fuel"]) / costs.step
    v = costs.speeds
    slope = (per_metre[i + 1] - per_metre[i - 1]) / (v[i + 1] - v[i - 1])
    if not math.isfinite(slope):
        raise SettingError("EcoSettings", "time_weight", None, "give one: the set speed cannot be held on a level road")
    return max(0.0, float(v[i] ** 2 * slope))
