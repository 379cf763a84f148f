"""Tune the PI speed controller on the CasADi-linearised plant with python-control.

The plant is linearised at a settled cruise (CasADi Jacobians of the discrete-gear model
with respect to speed and engine load, and throttle), turned into a python-control
state-space model, scaled to the force input the PI uses (:class:`speedmpc.mpc.controllers.pi.controller.ForceMap`) and
sampled with zero-order hold at the PI's sample time. The gains are chosen for a requested
crossover frequency and phase margin on the continuous loop, with the sample-and-hold
delay ``Ts/2`` accounted for; the *achieved* crossover and margins reported are
python-control's, computed on the discrete loop.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import casadi as ca
import control
import numpy as np

from speedmpc.models.checks import is_finite_real, require, require_positive
from speedmpc.models.dynamics import VehicleModel
from speedmpc.models.trim import OperatingPoint, cruise_point
from speedmpc.mpc.controllers.pi.controller import ForceMap, PISettings


@dataclass(frozen=True)
class PITuning:
    """Result of :func:`tune_pi`: settings, the loop, and python-control's margins."""

    settings: PISettings
    operating_point: OperatingPoint
    plant: control.StateSpace
    """Continuous plant from wheel-force request [N] to speed [m/s] (states: v, load)."""
    loop: control.TransferFunction
    """Discrete open loop ``C(z) P(z)`` at the sample time."""
    crossover: float
    """Achieved gain-crossover frequency [rad/s]."""
    phase_margin: float
    """Achieved phase margin [deg]."""
    gain_margin: float
    """Achieved gain margin [-] (``inf`` if the phase never reaches -180°)."""


def linearise(model: VehicleModel, op: OperatingPoint) -> control.StateSpace:
    """State-space model from throttle to speed at ``op`` (states ``[v, load]``)."""
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 2)
    ratio = model.params.driveline.overall_ratios[op.gear - 1]
    xdot = model.ode(x, u, ca.vertcat(op.grade, op.headwind, op.payload), ratio, 1.0)
    jac = ca.Function("linearisation", [x, u], [ca.jacobian(xdot[1:3], x[1:3]), ca.jacobian(xdot[1:3], u[0])])
    a, b = (np.array(m) for m in jac([0.0, op.speed, op.load], [op.load, 0.0]))
    return control.ss(a, b, [[1.0, 0.0]], [[0.0]], inputs=["throttle"], outputs=["v"], states=["v", "load"])


def tune_pi(
    model: VehicleModel,
    speed: float,
    crossover: float = 0.5,
    phase_margin: float = 60.0,
    sample_time: float = 0.1,
    grade: float = 0.0,
    **settings,
) -> PITuning:
    """Design PI gains for a crossover [rad/s] and phase margin [deg] at a cruise speed [m/s].

    Parameters
    ----------
    model : VehicleModel
    speed : float
        Cruise speed of the operating point [m/s].
    crossover : float
        Requested gain-crossover frequency [rad/s].
    phase_margin : float
        Requested phase margin [deg].
    sample_time : float
        PI sample time [s].
    grade : float
        Grade of the operating point [rad].
    **settings
        Further :class:`speedmpc.mpc.controllers.pi.controller.PISettings` fields (anti-windup, feedforward, ...).

    Raises
    ------
    ValueError
        If no PI reaches the phase margin at that crossover.
    """
    require_positive("tune_pi", "crossover", crossover, "must be a positive number [rad/s]")
    ok = is_finite_real(phase_margin) and 0 < phase_margin < 90
    require("tune_pi", "phase_margin", phase_margin, ok, "must lie in (0, 90) degrees")
    op = cruise_point(model, speed, grade=grade)
    f0, f1, m_eff = ForceMap(model).force_range(speed, op.gear)
    plant = linearise(model, op) * (1.0 / (f1 - f0))  # wheel-force request -> throttle -> speed
    response = complex(control.evalfr(plant, 1j * crossover))
    delay_phase = -crossover * sample_time / 2.0
    lead_needed = math.radians(phase_margin) - (math.pi + np.angle(response) + delay_phase)
    # PI phase is -atan(1/(w Ti)) in (-90°, 0): it can only take phase away
    if lead_needed >= 0:
        raise ValueError(
            f"tune_pi: a PI cannot reach {phase_margin}° phase margin at {crossover} rad/s "
            f"(the plant alone leaves {phase_margin - math.degrees(lead_needed):.1f}°)"
        )
    if lead_needed <= -math.pi / 2:
        raise ValueError(
            f"tune_pi: at {crossover} rad/s the plant alone leaves "
            f"{phase_margin - math.degrees(lead_needed):.1f}° of phase, more than {phase_margin}° + 90°: "
            "no PI has that phase margin there; request a higher crossover"
        )
    ti = 1.0 / (crossover * math.tan(-lead_needed))
    kp = 1.0 / (abs(response) * abs(1.0 + 1.0 / (1j * crossover * ti)))
    pi_settings = PISettings(kp=kp, ti=ti, sample_time=sample_time, design_mass=m_eff, **settings)
    z = control.tf([1.0, 0.0], [1.0], sample_time)
    controller = kp * (1.0 + sample_time / ti / (z - 1.0))  # I_{k+1} = I_k + Ts kp/ti e_k, as PIController
    with warnings.catch_warnings():
        # scipy flags the tiny leading numerator coefficients of the state-space to transfer
        # function conversion, and python-control announces when it switches to its
        # frequency-response method for accuracy; the margins are what it returns either way
        warnings.filterwarnings("ignore", message="Badly conditioned filter coefficients")
        warnings.filterwarnings("ignore", message="stability_margins: Falling back", category=UserWarning)
        plant_d = control.sample_system(control.ss2tf(plant), sample_time, method="zoh")
        loop = controller * plant_d
        gm, pm, _, wc = control.margin(loop)
    return PITuning(pi_settings, op, plant, loop, float(wc), float(pm), float(gm))
