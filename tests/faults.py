"""Fault injection into the MPC's step, to check that every failure is caught and counted.

:class:`SolverFaults` takes the place of an :class:`speedmpc.mpc.controllers.nmpc.controller.MPCController`'s
compiled step call (``controller.compiled.step``) and, at chosen steps, hands the real C step
a broken input:

* ``"nan"``: NaN in the previewed grade;
* ``"nan_state"``: a NaN measured engine load;
* ``"gear"``: an engaged gear the gearbox does not have.

The C step rejects each as ``invalid_input`` and returns the previous plan shifted (while it
lasts) or no command; the controller applies its fallback (shifted plan, then PI) and counts
it, as for a failure that occurs on its own.
"""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np

from speedmpc.mpc.controllers.base import Observation
from speedmpc.mpc.controllers.nmpc.controller import MPCController

FAULT_KINDS = ("nan", "nan_state", "gear")


class SolverFaults:
    """Stands in for the C step call of ``controller`` and injects faults by step index.

    Parameters
    ----------
    controller : MPCController
        Its ``compiled.step`` is replaced by this object (call :meth:`remove` to undo).
    schedule : dict of int to str
        Step index (0-based, one step per sample) to fault kind of :data:`FAULT_KINDS`.

    Attributes
    ----------
    injected : collections.Counter
        Faults injected so far, by kind.
    injected_at : list of int
        Step indices at which a fault was injected.
    """

    def __init__(self, controller: MPCController, schedule: dict[int, str]):
        for index, kind in schedule.items():
            if kind not in FAULT_KINDS:
                raise ValueError(f"SolverFaults: fault {kind!r} at step {index}: must be one of {list(FAULT_KINDS)}")
        self.compiled, self.schedule = controller.compiled, dict(schedule)
        self.real = self.compiled.step
        self.calls = 0
        self.injected: Counter = Counter()
        self.injected_at: list[int] = []
        self.compiled.step = self

    def __call__(self, observation: Observation):
        kind = self.schedule.get(self.calls)
        if kind is not None:
            self.injected[kind] += 1
            self.injected_at.append(self.calls)
        self.calls += 1
        if kind == "nan":
            grade = np.array(observation.preview.grade, dtype=float)
            grade[:] = np.nan
            preview = dataclasses.replace(observation.preview, grade=grade)
            observation = dataclasses.replace(observation, preview=preview)
        elif kind == "nan_state":
            state = np.array(observation.state, dtype=float)
            state[2] = np.nan
            observation = dataclasses.replace(observation, state=state)
        elif kind == "gear":
            observation = dataclasses.replace(observation, gear=99)
        return self.real(observation)

    def remove(self) -> None:
        """Give the controller its own step back."""
        del self.compiled.step
