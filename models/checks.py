"""Checks of setting values, one definition each, raising :class:`~speedmpc.models.errors.SettingError`.

Every settings dataclass of the project (MPC, PI, LPF, comfort limits, controllers) checks
its fields with these in ``__post_init__``, so a bad value is refused with one message
naming the owner, the field, the value and what is allowed, and the field travels with the
error as data (``error.field``) for callers that map it back onto a file's field.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from speedmpc.models.errors import SettingError


def is_real(value) -> bool:
    """Whether ``value`` is a real number (Python or NumPy; ``bool`` is not a number here)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def is_integer(value) -> bool:
    """Whether ``value`` is a Python ``int`` (``bool`` is not an integer here)."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_finite_real(value) -> bool:
    """Whether ``value`` is a finite real number (see :func:`is_real`)."""
    if not is_real(value):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an int too large for a float
        return False


def require(owner: str, field: str, value, ok: bool, allowed: str) -> None:
    """Raise :class:`SettingError` unless ``ok``."""
    if not ok:
        raise SettingError(owner, field, value, allowed)


def require_positive(owner: str, field: str, value, allowed: str = "must be a positive number") -> None:
    """``value`` must be a finite real number > 0."""
    require(owner, field, value, is_finite_real(value) and value > 0, allowed)


def require_nonnegative(owner: str, field: str, value, allowed: str = "must be a number >= 0") -> None:
    """``value`` must be a finite real number >= 0."""
    require(owner, field, value, is_finite_real(value) and value >= 0, allowed)


def require_integer(owner: str, field: str, value, low: int) -> None:
    """``value`` must be a Python ``int`` (not ``bool``) of at least ``low``."""
    require(owner, field, value, is_integer(value) and value >= low, f"must be an integer >= {low}")


def require_flag(owner: str, field: str, value, allowed: str = "must be true or false") -> None:
    """``value`` must be a boolean."""
    require(owner, field, value, isinstance(value, (bool, np.bool_)), allowed)


def require_choice(owner: str, field: str, value, choices: Iterable) -> None:
    """``value`` must be one of ``choices``."""
    choices = list(choices)
    require(owner, field, value, value in choices, f"must be one of {choices}")
