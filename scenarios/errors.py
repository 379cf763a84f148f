"""Errors of scenario, study and route files (:class:`speedmpc.models.errors.InputFileError` subclasses)."""

from __future__ import annotations

from speedmpc.models.errors import InputFileError


class ScenarioFileError(InputFileError):
    """A scenario or study file is malformed or inconsistent."""

    def __init__(self, path, field: str, value, allowed: str):
        super().__init__(path, field, value, allowed, kind="scenario file")


class StudyFileError(InputFileError):
    """A study file is malformed, or one of its parameter values makes a scenario invalid."""

    def __init__(self, path, field: str, value, allowed: str):
        super().__init__(path, field, value, allowed, kind="study file")


class RouteFileError(InputFileError):
    """A route file is malformed."""

    def __init__(self, path, field: str, value, allowed: str):
        super().__init__(path, field, value, allowed, kind="route file")
