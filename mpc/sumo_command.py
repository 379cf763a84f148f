"""``speedmpc sumo``: co-simulate a scenario in SUMO and write its outputs like ``speedmpc run``.

Writes into the output folder (default ``results/sumo/<scenario>``), atomically: the
``speedmpc run`` files (``<controller>.csv`` for the ego as SUMO reports it, ``sumo_cc.csv``
for SUMO's own CC vehicle, ``metrics.csv``/``.json``, the figures), a ``summary.md`` with
the measured agreement, ``sumo_trace.csv`` (every SUMO step, :data:`mpc.sumo_cosim.TRACE_COLUMNS`)
and ``agreement.json``.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import time
from pathlib import Path

import numpy as np

from models.errors import SpeedmpcError
from mpc.atomic import write_text
from mpc.report import summary_markdown, write_run
from mpc.sumo_cosim import TRACE_COLUMNS, CosimResult, run_cosimulation


def trace_csv(trace: dict[str, np.ndarray]) -> str:
    """The per-step trace as CSV (columns :data:`TRACE_COLUMNS`, ``%.10g``; empty where undefined)."""
    buffer = io.StringIO()
    buffer.write(",".join(TRACE_COLUMNS) + "\n")
    for k in range(len(trace["t"])):
        cells = []
        for name in TRACE_COLUMNS:
            value = float(trace[name][k])
            cells.append("" if not math.isfinite(value) else f"{value:.10g}")
        buffer.write(",".join(cells) + "\n")
    return buffer.getvalue()


def agreement_markdown(agreement: dict) -> str:
    """The co-simulation section of ``summary.md``."""
    a = agreement
    gap = a["follower_min_gap_m"]
    lines = [
        "## SUMO co-simulation",
        "",
        f"SUMO {a['sumo_version']}, step {a['step_length_s']:g} s ({a['sumo_steps']} steps), network "
        f"{a['network']}; the ego is driven by the plant and its `{a['controller']}` controller (sample time "
        f"{a['sample_time_s']:g} s), {a['background_vehicles_inserted']} background vehicles follow SUMO's Krauss "
        "model behind it, and `sumo_cc` is SUMO's own CC vehicle on its own road with the same desired speed.",
        "",
        "| measured | value |",
        "|---|---|",
        f"| ego speed, SUMO vs plant, max abs difference | {a['ego_max_abs_dv_sumo_vs_plant_mps']:.3g} m/s |",
        f"| ego position, SUMO vs plant, max abs difference | {a['ego_max_abs_ds_sumo_vs_plant_m']:.3g} m |",
        f"| SUMO CC vs models.lpf, max abs speed difference | {a['reference_max_abs_dv_sumo_vs_lpf_mps']:.3g} m/s |",
        f"| steps with a leader within 250 m of SUMO's CC | {a['reference_steps_with_a_leader_within_250m']} |",
        f"| background vehicles present (max) | {a['background_vehicles_max_present']} |",
        f"| smallest gap of the ego's follower | {'–' if gap is None else f'{gap:.1f} m'} |",
        "",
        "Every SUMO step is in `sumo_trace.csv`; these figures are in `agreement.json`.",
        "",
    ]
    return "\n".join(lines)


def write_cosimulation(out_dir: str | Path, scenario, cosim: CosimResult) -> list[Path]:
    """Write every output of one co-simulation into ``out_dir``; return the paths written."""
    out = Path(out_dir)
    written = write_run(out, scenario, cosim.results)
    summary = summary_markdown(scenario, cosim.results) + "\n" + agreement_markdown(cosim.agreement)
    written.append(write_text(out / "summary.md", summary))
    written.append(write_text(out / "sumo_trace.csv", trace_csv(cosim.trace)))
    written.append(write_text(out / "agreement.json", json.dumps(cosim.agreement, indent=2) + "\n"))
    return sorted(set(written))


def _sumo(args) -> int:
    from mpc.cli import ProgressBar
    from scenarios.scenario import load_scenario

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise SpeedmpcError(f"--duration {args.duration!r}: must be a positive number of seconds")
    scenario = load_scenario(args.scenario)
    out = args.out or f"results/sumo/{scenario.name}"
    start = time.perf_counter()
    cosim = run_cosimulation(
        scenario,
        args.controller,
        duration=args.duration,
        network=args.net,
        sumocfg=args.sumocfg,
        gui=args.gui,
        progress=ProgressBar(f"{scenario.name} in SUMO"),
    )
    paths = write_cosimulation(out, dataclasses.replace(scenario, duration=cosim.agreement["duration_s"]), cosim)
    print((Path(out) / "summary.md").read_text(encoding="utf-8"))
    print(f"wrote {len(paths)} files to {out} in {time.perf_counter() - start:.1f} s")
    return 0


def add_sumo_command(subparsers) -> None:
    """Add the ``sumo`` sub-command to the ``speedmpc`` parser."""
    sumo = subparsers.add_parser(
        "sumo",
        help="co-simulate a scenario in SUMO: the speedmpc vehicle among SUMO traffic, beside SUMO's own CC",
        description="Co-simulate a closed-loop scenario in SUMO (needs the extra: pip install -e '.[sumo]'). The "
        "ego vehicle moves each SUMO step as the speedmpc plant and the scenario's controller say; background "
        "traffic follows SUMO's own models; a SUMO-native CC vehicle gets the same desired speed. Outputs as "
        "'speedmpc run', plus sumo_trace.csv and agreement.json.",
    )
    sumo.add_argument("scenario", help="bundled scenario name (see 'speedmpc list') or path to a scenario file")
    sumo.add_argument("--net", metavar="FILE", help="SUMO network with edges 'ego' and 'reference' (default: bundled)")
    sumo.add_argument("--sumocfg", metavar="FILE", help="SUMO configuration (its network and traffic) instead of --net")
    sumo.add_argument("--controller", metavar="NAME", help="mpc or pi (default: the scenario's mpc, else its pi)")
    sumo.add_argument("--duration", type=float, metavar="SECONDS", help="simulated time (default: the scenario's)")
    sumo.add_argument("--gui", action="store_true", help="run sumo-gui instead of headless SUMO (needs a display)")
    sumo.add_argument("--out", metavar="DIR", help="output folder (default: results/sumo/<scenario>)")
    sumo.set_defaults(handler=_sumo)
