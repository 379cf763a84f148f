"""Files and figures of runs, the comparison study, the validation and sweeps."""
