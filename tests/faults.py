"""Fault injection into the MPC's solver, to check that every failure is caught and counted.

:class:`SolverFaults` takes the place of an :class:`speedmpc.mpc.controllers.nmpc.controller.MPCController`'s solve
(:meth:`speedmpc.mpc.controllers.nmpc.controller.SpeedTrackingOCP.solve`) and, at chosen solves, hands the real solve a
broken problem:

* ``"nan"``: NaN in the previewed grade, so the model evaluates to NaN inside the solver;
* ``"infeasible"``: an initial state with a negative speed while speed is bounded at zero
  (bounds and constraints each well-formed, together infeasible);
* ``"iteration_limit"``: the same problem solved by a copy of the OCP limited to one
  iteration, with tolerances no iterate meets (so the limit is always what stops it).

(In ``rti`` mode a capped iteration count is normal operation, so ``"iteration_limit"`` is a
fault there only if the capped iterate leaves the shooting gaps open.) The controller itself
is unchanged: it checks the solver status, applies its fallback
(shifted plan, then PI) and counts it, as for a failure that occurs on its own.
"""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np

from speedmpc.mpc.controllers.nmpc.controller import MPCController, SpeedTrackingOCP

FAULT_KINDS = ("nan", "infeasible", "iteration_limit")
INFEASIBLE_SPEED_MARGIN = 5.0
"""The injected initial state has a speed this far below zero [m/s]."""


class SolverFaults:
    """Stands in for the solve of ``controller`` and injects faults by solve index.

    Parameters
    ----------
    controller : MPCController
        Its ``ocp.solve`` is replaced by this object (call :meth:`remove` to undo).
    schedule : dict of int to str
        Solve index (0-based, one solve per sample) to fault kind of :data:`FAULT_KINDS`.

    Attributes
    ----------
    injected : collections.Counter
        Faults injected so far, by kind.
    injected_at : list of int
        Solve indices at which a fault was injected.
    """

    def __init__(self, controller: MPCController, schedule: dict[int, str]):
        for index, kind in schedule.items():
            if kind not in FAULT_KINDS:
                raise ValueError(f"SolverFaults: fault {kind!r} at solve {index}: must be one of {list(FAULT_KINDS)}")
        self.controller, self.schedule = controller, dict(schedule)
        self.ocp = controller.ocp
        self.real = self.ocp.solve
        self.limited = None
        if "iteration_limit" in self.schedule.values():
            settings = dataclasses.replace(
                self.ocp.settings, max_iter=1, rti_iterations=1, tolerance=1e-300, dual_tolerance=1e-300
            )
            self.limited = SpeedTrackingOCP(controller.model, settings, self.ocp.symbolic)
        self.calls = 0
        self.injected: Counter = Counter()
        self.injected_at: list[int] = []
        self.ocp.solve = self

    def __call__(self, params, guess, lam_x=None, lam_g=None):
        kind = self.schedule.get(self.calls)
        if kind is not None:
            self.injected[kind] += 1
            self.injected_at.append(self.calls)
        self.calls += 1
        if kind == "nan":
            n = self.ocp.settings.horizon
            params = np.array(params, dtype=float)
            params[6 + n + 1 : 6 + 2 * n + 1] = np.nan  # the grade preview, see SpeedTrackingOCP.parameters
        elif kind == "infeasible":
            params = np.array(params, dtype=float)
            params[0] = -abs(float(params[0])) - INFEASIBLE_SPEED_MARGIN  # X0 = x0 with X0 >= 0: no solution
        elif kind == "iteration_limit":
            return self.limited.solve(params, guess, lam_x, lam_g)
        return self.real(params, guess, lam_x, lam_g)

    def remove(self) -> None:
        """Give the controller its own solve back."""
        del self.ocp.solve
