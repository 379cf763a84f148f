"""Scenario files (TOML) and their loader; the plant-side open-loop runs live in ``models``."""
