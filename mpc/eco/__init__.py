"""Eco-driving: the fuel-optimal bound over a route."""
