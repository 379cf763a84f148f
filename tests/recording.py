"""A test helper: the Python MPC keeping every observation and command it saw."""

from __future__ import annotations

from speedmpc.mpc.controllers.nmpc.controller import MPCController


class RecordingMPC(MPCController):
    """The Python MPC, keeping every observation and command in ``log``."""

    def reset(self):
        super().reset()
        self.log = []

    def step(self, observation):
        command = super().step(observation)
        self.log.append((observation, command))
        return command
