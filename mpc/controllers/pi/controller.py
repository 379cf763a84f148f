"""Discrete PI speed control in wheel force, with anti-windup and road-load feedforward.

The PI law asks for a wheel force ``F = F_ff + Kp e + I`` (``e = v_ref - v``). A static
map inverts the vehicle model at the measured speed and engaged gear to turn the force into
throttle (between closed-throttle drag ``F0`` and full-load traction ``F1``, engine load
being affine in the force) or brake. Working in force makes the loop gain the same in every
gear; ``gain_schedule`` additionally scales the gains by the effective mass of the engaged
gear (engine inertia seen through the gearbox). Anti-windup is back-calculation (the
integrator is driven by the difference between the saturated and the requested force with
tracking time ``Tt``) or conditional integration; ``"none"`` is there for comparison.

Standstill hold: while the reference is at rest now and at the next sample and the vehicle
is slower than :data:`HOLD_SPEED`, the controller closes the throttle, brakes with the force
that stops it at :data:`HOLD_DECEL` and holds it against a downhill grade, and the
integrator is held (it cannot wind up at rest into a creep; the launch resumes from the
integral of before the stop: resetting it to 0 instead raised the NEDC's RMS speed error
from 0.0822 to 0.0848 m/s). Anywhere else the PI law is unchanged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from speedmpc.models.checks import is_real, require, require_choice, require_flag, require_positive
from speedmpc.models.compiled import NumpyCall
from speedmpc.models.dynamics import VehicleModel
from speedmpc.mpc.controllers.base import OK, Command, Controller, Observation
from speedmpc.scenarios.case import ComfortLimits

ANTI_WINDUP = ("back_calculation", "conditional", "none")
HOLD_SPEED = 0.5
"""Speed [m/s] below which a reference at rest engages the standstill hold."""
HOLD_DECEL = 1.0
"""Deceleration [m/s²] the standstill hold brakes with on a flat road (more on a downhill)."""


@dataclass(frozen=True)
class PISettings:
    """Gains and options of :class:`PIController`."""

    kp: float
    """Proportional gain [N per m/s]."""
    ti: float
    """Integral time [s]."""
    sample_time: float = 0.1
    """Controller sample time Ts [s]."""
    anti_windup: str = "back_calculation"
    """``back_calculation``, ``conditional`` or ``none``."""
    tracking_time: float | None = None
    """Back-calculation tracking time Tt [s]; default ``ti``."""
    feedforward: bool = True
    """Add the road load (aero, rolling, grade at the previewed grade and wind) and the
    reference acceleration times the effective mass."""
    gain_schedule: bool = True
    """Scale the gains by the effective mass of the engaged gear relative to ``design_mass``."""
    design_mass: float | None = None
    """Effective mass [kg] the gains were designed for (set by the tuning)."""
    comfort: ComfortLimits | None = None
    """If set, the force request is limited so that the acceleration it asks for (force minus
    road load, over the effective mass) stays within the comfort limits; the limit counts as
    saturation for the anti-windup."""

    def __post_init__(self):
        owner = "PISettings"
        for name in ("kp", "ti", "sample_time"):
            require_positive(owner, name, getattr(self, name))
        for name in ("feedforward", "gain_schedule"):
            require_flag(owner, name, getattr(self, name))
        require_choice(owner, "anti_windup", self.anti_windup, ANTI_WINDUP)
        tt = self.tracking_time
        require(owner, "tracking_time", tt, tt is None or (is_real(tt) and tt > 0), "must be a positive number or None")


BRAKE_PROBE = 0.01
"""Pedal [-] at which :meth:`ForceMap.brake_range` measures the fall of the wheel force per pedal."""
_PEDALS = np.array([[0.0, 0.0, 0.0], [0.0, BRAKE_PROBE, 1.0]])
"""Closed throttle and the brake pedals of :meth:`ForceMap.brake_range` (free, probe, full)."""


class ForceMap:
    """Static inverse of the vehicle model: wheel force <-> throttle and brake."""

    def __init__(self, model: VehicleModel):
        self.model = model
        self._names = model.outputs.name_out()
        self._three_pedals = NumpyCall(model.outputs.map(3))
        """The model outputs at the three brake pedals of :meth:`brake_range`, in one call."""

    def outputs(self, speed, load, gear, grade=0.0, wind=0.0, payload=0.0) -> dict[str, float]:
        """Model outputs at a settled engine load (throttle = load) in ``gear``."""
        ratio = self.model.params.driveline.overall_ratios[gear - 1]
        values = self.model.outputs([0.0, speed, load], [load, 0.0], [grade, wind, payload], ratio, 1.0, gear)
        return {n: float(v) for n, v in zip(self._names, values)}

    def force_range(self, speed, gear, payload=0.0) -> tuple[float, float, float]:
        """``(F0, F1, m_eff)``: wheel force at closed and full throttle, effective mass."""
        closed = self.outputs(speed, 0.0, gear, payload=payload)
        full = self.outputs(speed, 1.0, gear, payload=payload)
        return closed["traction_force"], full["traction_force"], full["effective_mass"]

    def brake_range(self, speed, gear, grade=0.0, payload=0.0) -> tuple[float, float]:
        """``(per_pedal, most)``: how much the wheel force [N] falls per unit of brake pedal, and at full pedal.

        At closed throttle in ``gear``; the wheel force is what accelerates the vehicle (the
        model's traction minus brake force). Per unit of pedal below the tyres' limit it falls
        by the brakes' maximum less the share that decelerates the engine and the wheels
        through the driveline; at full pedal the tyre friction may cap it.
        """
        ratio = self.model.params.driveline.overall_ratios[gear - 1]
        x = np.tile([[0.0], [max(speed, 1.0)], [0.0]], 3)
        d = np.tile([[grade], [0.0], [payload]], 3)
        held = np.ones((1, 3))
        out = self._three_pedals(x, _PEDALS, d, ratio * held, held, gear * held)
        free, light, full = (out[self._names.index("traction_force")] - out[self._names.index("brake_force")]).ravel()
        return float((free - light) / BRAKE_PROBE), float(free - full)

    def road_load(self, speed, grade, wind, payload=0.0) -> float:
        """Aero + rolling + grade force [N]."""
        o = self.outputs(speed, 0.0, self.model.params.launch.start_gear, grade, wind, payload)
        return o["aero_force"] + o["rolling_force"] + o["grade_force"]

    def command(self, force, f0, f1, brake=None) -> tuple[float, float, float]:
        """``(throttle, brake, achieved_force)`` for a requested wheel force.

        ``brake`` is ``(per_pedal, most)`` as :meth:`brake_range` gives it (default: the
        brakes' maximum for both, as if the brake force lowered the wheel force one for one
        without a tyre limit). The reduction is taken linear in the pedal up to ``most``; a
        request beyond ``most`` gets full pedal.
        """
        per_pedal, most = brake if brake is not None else (self.model.params.brakes.max_force,) * 2
        if force >= f0:
            throttle = min(1.0, (force - f0) / max(f1 - f0, 1e-9))
            return throttle, 0.0, f0 + throttle * (f1 - f0)
        if f0 - force >= most:  # beyond what the brakes (or the tyres) give: full pedal
            return 0.0, 1.0, f0 - most
        pedal = min(1.0, (f0 - force) / per_pedal)
        return 0.0, pedal, f0 - min(pedal * per_pedal, most)


class PIController(Controller):
    """Discrete PI on speed error acting through :class:`ForceMap` (see module docstring)."""

    name = "pi"

    def __init__(self, model: VehicleModel, settings: PISettings):
        super().__init__(settings.sample_time, horizon=1)
        self.model, self.settings = model, settings
        self.map = ForceMap(model)
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def step(self, observation: Observation) -> Command:
        start = time.perf_counter()
        s = self.settings
        v = observation.speed
        preview = observation.preview
        f0, f1, m_eff = self.map.force_range(v, observation.gear, observation.payload)
        scale = m_eff / s.design_mass if (s.gain_schedule and s.design_mass) else 1.0
        kp = s.kp * scale
        error = preview.speed_ref[0] - v
        load = self.map.road_load(v, preview.grade[0], preview.headwind[0], observation.payload)
        feedforward = 0.0
        if s.feedforward:
            accel_ref = (preview.speed_ref[1] - preview.speed_ref[0]) / s.sample_time
            feedforward = load + m_eff * accel_ref
        brake_range = self.map.brake_range(v, observation.gear, preview.grade[0], observation.payload)
        if preview.speed_ref[0] <= 0 and preview.speed_ref[1] <= 0 and v < HOLD_SPEED:
            hold = m_eff * HOLD_DECEL + max(0.0, -load)  # load < 0: the downhill force to hold
            brake = min(1.0, hold / max(brake_range[0], 1e-9))
            return Command(0.0, brake, OK, time.perf_counter() - start)
        requested = feedforward + kp * error + self.integral
        limited = requested
        if s.comfort is not None:
            limited = min(max(requested, load - m_eff * s.comfort.decel), load + m_eff * s.comfort.accel)
        throttle, brake, achieved = self.map.command(limited, f0, f1, brake_range)
        gain = kp / s.ti
        if s.anti_windup == "back_calculation":
            tt = s.tracking_time or s.ti
            self.integral += s.sample_time * (gain * error + (achieved - requested) / tt)
        elif s.anti_windup == "conditional":
            saturated = abs(achieved - requested) > 1e-6
            if not saturated or np.sign(error) != np.sign(requested - achieved):
                self.integral += s.sample_time * gain * error
        else:
            self.integral += s.sample_time * gain * error
        return Command(throttle, brake, OK, time.perf_counter() - start)
