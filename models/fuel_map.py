"""The engine's fuel rate from a brake-specific fuel consumption (BSFC) map.

A vehicle file may give a BSFC map ``b(ω, T)`` [kg/J] on a grid of engine speeds and brake
torques (``[fuel] bsfc_speeds``, ``bsfc_torques``, ``bsfc``) and choose it with
``[fuel] model = "bsfc_map"``. The engine's brake torque at load ``l`` is
``T = l (T_full(ω) + T_fric(ω)) - T_fric(ω)``; the fuel rate is

* ``b(ω, T) T ω`` for ``T`` at or above the map's lowest torque ``T₁`` (``b`` bilinear between
  the grid points, held beyond the grid's speeds and torques);
* linear in ``T`` below it, from the idle fuel rate at ``l = 0`` (``T = -T_fric``, no
  indicated work; overrun fuel cut is not modelled, as in the Willans model) to the map's
  rate at ``T₁``: a BSFC map says nothing where the brake torque is near zero, where its
  value grows without bound.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from speedmpc.models.params import Fuel


def bilinear(x, y, xs, ys, table):
    """CasADi expression of the bilinear interpolation of ``table[i][j]`` at ``(xs[i], ys[j])``, held outside.

    Written with ``pw_lin`` alone (the hat function of each ``xs`` node times the row's
    piecewise-linear curve in ``y``), so that it works on ``SX`` and generates plain C.
    """
    xs, ys, table = np.asarray(xs, dtype=float), np.asarray(ys, dtype=float), np.asarray(table, dtype=float)
    xc = ca.fmin(ca.fmax(x, xs[0]), xs[-1]) + ca.SX(0)  # pw_lin takes symbols only
    yc = ca.fmin(ca.fmax(y, ys[0]), ys[-1]) + ca.SX(0)
    total = 0.0
    for i, row in enumerate(table):
        hat = ca.pw_lin(xc, ca.DM(xs), ca.DM(np.eye(len(xs))[i]))
        total += hat * ca.pw_lin(yc, ca.DM(ys), ca.DM(row))
    return total


def map_fuel_rate(fuel: Fuel, engine_speed, indicated_torque, friction_torque):
    """Fuel rate [kg/s] from the BSFC map at engine speed [rad/s] and indicated torque ``l (T_full + T_fric)``."""
    speeds, torques = fuel.bsfc_speeds, fuel.bsfc_torques
    lowest = torques[0]
    brake_torque = indicated_torque - friction_torque
    held = ca.fmax(brake_torque, lowest)
    on_map = bilinear(engine_speed, held, speeds, torques, fuel.bsfc) * held * engine_speed
    at_lowest = bilinear(engine_speed, lowest, speeds, torques, fuel.bsfc) * lowest * engine_speed
    share = indicated_torque / (lowest + friction_torque)
    below = fuel.idle_fuel_rate + share * (at_lowest - fuel.idle_fuel_rate)
    return ca.if_else(brake_torque >= lowest, on_map, below)
