"""Eco-driving: the fuel-optimal bound over a route, the eco MPC that plans over the road ahead, the study."""
