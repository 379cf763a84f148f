"""Your own controller beside the MPC: a proportional law with feedforward on the same plant.

``FeedforwardP`` subclasses :class:`speedmpc.mpc.controllers.base.Controller`: its throttle is
the one that holds the next reference speed on a flat road (tabulated once with
``cruise_point``) plus a proportional correction of the speed error. It and the scenario's
MPC drive the bundled ``car_steps`` scenario through ``run_closed_loop``; the script prints
RMS speed error, fuel and solve time of both and writes the standard run outputs (CSV series,
metrics, summary.md, figures) into ``--out`` (default ``results/examples/own_controller``)::

    python examples/own_controller.py [--quick] [--out DIR]
"""

import argparse
import time

import numpy as np

from speedmpc.models import build_vehicle
from speedmpc.models.trim import cruise_point
from speedmpc.mpc.controllers.base import Command, Controller, split_effort
from speedmpc.mpc.controllers.registry import build_controller
from speedmpc.mpc.reporting.runs import write_run
from speedmpc.mpc.simulation.closed_loop import run_closed_loop
from speedmpc.scenarios.scenario import load_scenario, parse_scenario


class FeedforwardP(Controller):
    """Throttle = flat-road cruise throttle of the reference + ``gain`` x speed error.

    Parameters
    ----------
    model : VehicleModel
        The vehicle model the feedforward table is computed from.
    sample_time : float
        Controller sample time [s].
    gain : float
        Throttle per m/s of speed error; negative efforts brake.
    """

    name = "p_ff"

    def __init__(self, model, sample_time, gain=0.3):
        super().__init__(sample_time, horizon=1)  # previews the reference one sample ahead
        self.gain = gain
        self.speeds = np.linspace(5.0, 50.0, 46)
        self.loads = np.array([cruise_point(model, v).load for v in self.speeds])

    def step(self, observation):
        """Command for the next interval: feedforward at the next reference + proportional correction."""
        start = time.perf_counter()
        target = observation.preview.speed_ref[1]
        effort = np.interp(target, self.speeds, self.loads) + self.gain * (target - observation.speed)
        throttle, brake = split_effort(effort)
        return Command(throttle, brake, solve_time=time.perf_counter() - start)


def main(argv=None):
    """Parse the command line (``argv``, default ``sys.argv``), run the example; return the exit status."""
    parser = argparse.ArgumentParser(description="Run your own controller and the MPC on car_steps.")
    parser.add_argument("--out", default="results/examples/own_controller", help="output folder")
    parser.add_argument("--quick", action="store_true", help="20 s and an MPC horizon of 10 (runs in seconds)")
    args = parser.parse_args(argv)

    scenario = load_scenario("car_steps")
    if args.quick:
        raw = {**scenario.raw, "duration": 20.0, "controllers": {"mpc": {"solver": "sqp", "horizon": 10}}}
        scenario = parse_scenario(raw, scenario.path)
    model = build_vehicle(scenario.vehicle)
    case = scenario.case
    controllers = {"p_ff": FeedforwardP(model, scenario.sample_time), "mpc": build_controller(scenario, model, "mpc")}
    results = {name: run_closed_loop(model, controller, case) for name, controller in controllers.items()}

    print(f"{'controller':<12}{'RMS error [m/s]':>16}{'fuel [l/100 km]':>17}{'median solve [ms]':>19}")
    for name, result in results.items():
        m = result.metrics
        print(f"{name:<12}{m['rms_speed_error_mps']:>16.3f}{m['fuel_l_per_100km']:>17.2f}"
              f"{m['solve_time_median_ms']:>19.3f}")  # fmt: skip
    paths = write_run(args.out, scenario, results)
    print(f"wrote {len(paths)} files to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
