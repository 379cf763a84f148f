"""Adaptive cruise control: following a lead vehicle at a time gap, cruising at the set speed otherwise."""
