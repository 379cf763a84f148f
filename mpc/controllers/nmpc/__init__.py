"""Nonlinear model-predictive control on the CasADi vehicle model (multiple shooting, IPOPT or SQP/RTI)."""
