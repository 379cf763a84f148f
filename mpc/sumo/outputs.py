"""Outputs of a SUMO co-simulation, written like ``speedmpc run``'s.

Into the output folder, atomically: the ``speedmpc run`` files (``<controller>.csv`` for the
ego as SUMO reports it, ``sumo_cc.csv`` for SUMO's own CC vehicle, ``metrics.csv``/``.json``,
the figures), a ``summary.md`` with the measured agreement, ``sumo_trace.csv`` (every SUMO
step, :data:`speedmpc.mpc.sumo.cosim.TRACE_COLUMNS`) and ``agreement.json``.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np

from speedmpc.mpc.atomic import write_text
from speedmpc.mpc.reporting.runs import summary_markdown, write_run
from speedmpc.mpc.sumo.cosim import TRACE_COLUMNS, CosimResult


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
        f"| SUMO CC vs the LPF model, max abs speed difference | {a['reference_max_abs_dv_sumo_vs_lpf_mps']:.3g} m/s |",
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
