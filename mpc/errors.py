"""Errors of the controllers, simulation, code export and SUMO layer (:class:`SpeedmpcError` subclasses)."""

from __future__ import annotations

from speedmpc.models.errors import SpeedmpcError


class SumoNotAvailableError(SpeedmpcError):
    """SUMO (libsumo / eclipse-sumo, or one of its programs) is not installed."""
