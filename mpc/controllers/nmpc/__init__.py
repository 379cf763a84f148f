"""Nonlinear MPC on the CasADi vehicle model: the problem defined once, the step written once in C."""
