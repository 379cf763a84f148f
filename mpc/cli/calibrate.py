"""``speedmpc calibrate``: fit vehicle parameters to validation rows inside their documented ranges."""

from __future__ import annotations

from speedmpc.models.calibration import calibrate
from speedmpc.models.errors import SpeedmpcError
from speedmpc.models.vehicle_file import load_vehicle
from speedmpc.mpc.cli.progress import report
from speedmpc.mpc.cli.run import names_list


def calibrate_command(args) -> int:
    """Fit the named parameters and print them; return the exit status."""
    names = names_list(args.params, "--params", "shifting.shift_duration,engine.torque_time_constant")
    figures = names_list(args.fit, "--fit", "'0-200 km/h'")
    for option, items in (("--params", names), ("--fit", figures)):
        if len(set(items)) != len(items):
            raise SpeedmpcError(f"{option}: names {sorted(i for i in items if items.count(i) > 1)[0]!r} twice")
    params = load_vehicle(args.vehicle)
    report(f"calibrating {names} of {args.vehicle} to {figures} (one validation run per evaluation)")
    result = calibrate(params, args.vehicle_class, names, figures)
    for name, value in result.values.items():
        print(f"{name} = {value:.4g}")
    for before, after in zip(result.before, result.after):
        print(
            f"{after.reference.figure} (real {after.reference.real_world:g}): "
            f"{before.model:.3f} -> {after.model:.3f} ({before.error_pct:+.1f} % -> {after.error_pct:+.1f} %)"
        )
    print(f'{result.evaluations} evaluations; write the values into the vehicle file with basis = "calibrated"')
    return 0
