"""Your own vehicle file: the bundled car, heavier and with more drag, against the original.

The script copies the bundled ``car.toml`` to ``--out`` (default
``results/examples/own_vehicle``) as ``heavy_car.toml``, replaces its mass and drag
coefficient by values with ``basis = "assumed"`` and a source note, loads both files and
prints the 0-100 km/h time (full throttle from rest, ``simulate`` and ``time_to_speed``) and
the top speed (``top_speed``, best gear) of each::

    python examples/own_vehicle.py [--quick] [--out DIR]
"""

import argparse
import re
from pathlib import Path

from speedmpc.models import build_vehicle, load_vehicle, simulate
from speedmpc.models.trim import top_speed
from speedmpc.models.vehicle_file import vehicle_path

KMH = 1 / 3.6
CHANGES = {
    "name": '"Car, 450 kg heavier, with a roof box (example)"',
    "mass": '{ value = 2095.0, unit = "kg", basis = "assumed", source = "bundled car + 450 kg load (example)" }',
    "drag_coefficient": '{ value = 0.36, unit = "-", basis = "assumed", source = "bundled car + roof box (example)" }',
}


def write_changed_car(path):
    """Write the bundled car's file with the fields of ``CHANGES`` replaced; return the path.

    Parameters
    ----------
    path : Path
        Where to write the new vehicle file.
    """
    text = vehicle_path("car").read_text(encoding="utf-8")
    for key, value in CHANGES.items():
        text, count = re.subn(rf"^{key} = .*$", f"{key} = {value}", text, count=1, flags=re.MULTILINE)
        if count != 1:
            raise ValueError(f"no line '{key} = ...' in car.toml")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def performance(vehicle_file, duration):
    """0-100 km/h time [s] and top speed [km/h] of a vehicle file (or bundled name)."""
    params = load_vehicle(vehicle_file)
    model = build_vehicle(params)
    run = simulate(model, duration, throttle=1.0, load0=0.0, stop_speed=100 * KMH)
    top = max(top_speed(model, gear) for gear in range(1, params.n_gears + 1))
    return params.name, run.time_to_speed(100 * KMH), top / KMH


def main(argv=None):
    """Parse the command line (``argv``, default ``sys.argv``), run the example; return the exit status."""
    parser = argparse.ArgumentParser(description="0-100 km/h and top speed of the bundled car and a changed copy.")
    parser.add_argument("--out", default="results/examples/own_vehicle", help="folder for heavy_car.toml")
    parser.add_argument("--quick", action="store_true", help="a 20 s full-throttle run instead of 60 s")
    args = parser.parse_args(argv)

    changed = write_changed_car(Path(args.out) / "heavy_car.toml")
    print(f"wrote {changed}")
    print(f"{'vehicle':<50}{'0-100 km/h [s]':>16}{'top speed [km/h]':>18}")
    for vehicle in ("car", changed):
        name, t100, top = performance(vehicle, 20.0 if args.quick else 60.0)
        print(f"{name:<50}{t100:>16.2f}{top:>18.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
