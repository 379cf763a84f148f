"""Errors raised for bad user input.

Every error that reaches a user names the file (or call), the field, the offending
value and what is allowed, so the command line can print it as one line instead of
a traceback.
"""

from __future__ import annotations


class SpeedmpcError(Exception):
    """Base class of all errors caused by user input; the CLI prints these as one line."""


class InputFileError(SpeedmpcError, ValueError):
    """A field of an input file (vehicle, scenario, study) has an invalid value.

    Parameters
    ----------
    path : str
        The file that was read.
    field : str
        Dotted name of the offending field (``""`` for the whole file).
    value : object
        The value found (``None`` when the field is missing).
    allowed : str
        What would have been accepted.
    kind : str
        What sort of file this is, used in the message (``"vehicle file"``).
    """

    def __init__(self, path, field: str, value, allowed: str, kind: str = "input file"):
        self.path = str(path)
        self.field = field
        self.value = value
        self.allowed = allowed
        self.kind = kind
        where = f"{kind} '{self.path}'"
        what = f"field '{field}'" if field else "file"
        shown = "missing" if value is None else repr(value)
        if len(shown) > 120:
            shown = shown[:117] + "..."
        super().__init__(f"{where}: {what} = {shown}: {allowed}")


class VehicleFileError(InputFileError):
    """A vehicle file is malformed or physically inconsistent."""

    def __init__(self, path, field: str, value, allowed: str):
        super().__init__(path, field, value, allowed, kind="vehicle file")


class SettingError(SpeedmpcError, ValueError):
    """A setting (a field of a settings object, or an argument of a call) has an invalid value.

    Parameters
    ----------
    owner : str
        The settings class or call (``"MPCSettings"``, ``"tune_pi"``).
    field : str
        The offending setting.
    value : object
        The value given.
    allowed : str
        What would have been accepted.
    """

    def __init__(self, owner: str, field: str, value, allowed: str):
        self.owner, self.field, self.value, self.allowed = owner, field, value, allowed
        super().__init__(f"{owner}: {field} = {value!r}: {allowed}")


class CompileError(SpeedmpcError, RuntimeError):
    """No C compiler was found, or it failed on the generated code."""
