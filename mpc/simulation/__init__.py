"""Closed-loop simulation: a controller on the plant, its metrics, long drives in segments, scenario runs."""
