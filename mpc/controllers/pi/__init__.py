"""The PI speed controller (wheel force by model inversion) and its tuning with python-control."""
