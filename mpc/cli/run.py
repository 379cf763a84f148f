"""``speedmpc run`` and ``speedmpc compare``: closed-loop runs of scenarios and the comparison study."""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.atomic import OutputFolder, shown
from speedmpc.mpc.cli import signals
from speedmpc.mpc.cli.progress import ProgressBar, finish_line
from speedmpc.mpc.reporting.runs import failures, write_compare, write_run
from speedmpc.mpc.simulation.scenario_run import run_scenario
from speedmpc.scenarios.case import MAX_SAMPLES
from speedmpc.scenarios.scenario import MAX_DURATION, Scenario, bundled_scenario_names, load_scenario

COMPARE_FILES = ("compare.csv", "compare.md", "compare.png")
"""Files ``compare`` writes beside the scenario folders."""


def names_list(text: str | None, option: str, example: str) -> list[str] | None:
    """The names of a comma-separated option (``None`` if not given); one line if empty or with an empty item."""
    if text is None:
        return None
    names = [n.strip() for n in text.split(",")]
    if not any(names):
        raise SpeedmpcError(f"{option} {text!r}: give a comma-separated list such as {example}")
    if not all(names):
        raise SpeedmpcError(f"{option} {text!r}: has an empty item; give a comma-separated list such as {example}")
    return names


def _controllers(text: str | None) -> list[str] | None:
    names = names_list(text, "--controllers", "mpc,pi,lpf")
    if names is not None and len(set(names)) != len(names):
        raise SpeedmpcError(f"--controllers {text!r}: names a controller twice")
    return names


def duration_seconds(text: str | None) -> float | None:
    """The seconds of a ``--duration`` option (``None`` if not given); one line if not a positive finite number.

    At most :data:`~speedmpc.scenarios.scenario.MAX_DURATION` (a week), as in a scenario file.
    """
    if text is None:
        return None
    try:
        seconds = float(text)
    except ValueError:
        seconds = math.nan
    if not (math.isfinite(seconds) and 0 < seconds <= MAX_DURATION):
        raise SpeedmpcError(
            f"--duration {text!r}: must be a positive number of seconds, at most {MAX_DURATION:g} (a week)"
        )
    return seconds


def with_duration(scenario: Scenario, seconds: float | None, streamed: bool = True) -> Scenario:
    """``scenario`` simulating ``seconds`` instead of its own duration (unchanged if ``None``).

    Parameters
    ----------
    scenario : Scenario
    seconds : float or None
    streamed : bool
        Whether a long closed loop may stream (``run``: up to a week); ``False`` holds every run
        in memory (``compare``), at most :data:`~speedmpc.scenarios.case.MAX_SAMPLES` samples.

    Raises
    ------
    SpeedmpcError
        If the scenario's limits refuse it: shorter than one sample time (closed loop) or one
        plant step of 0.01 s (open loop), or longer than a week or than a run held in memory holds.
    """
    if seconds is None:
        return scenario
    closed = scenario.kind == "closed_loop"
    shortest = scenario.sample_time if closed else 0.01
    longest = in_memory_limit(scenario) if not (closed and streamed) else MAX_DURATION
    if seconds < shortest - 1e-9 or seconds > longest:
        what = f"one sample time ({shortest:g} s)" if closed else f"one plant step ({shortest:g} s)"
        why = "a week"
        if longest < MAX_DURATION:
            why = f"{MAX_SAMPLES:,} samples of {scenario.sample_time:g} s in memory"
        raise SpeedmpcError(
            f"--duration {seconds:g}: {scenario.name} runs at least {what} and at most {longest:g} s ({why})"
        )
    return dataclasses.replace(scenario, case=dataclasses.replace(scenario.case, duration=seconds))


def in_memory_limit(scenario: Scenario) -> float:
    """Longest duration [s] of ``scenario`` whose runs are held in memory (a week at most)."""
    return min(MAX_DURATION, MAX_SAMPLES * scenario.sample_time)


def report_failures(results: dict, scenario: str | None = None) -> int:
    """One line on stderr per closed-loop run that did not finish; return the exit status (1 if any, else 0)."""
    failed = failures(results)
    for controller, message in failed.items():
        finish_line()
        where = f"{scenario} {controller}" if scenario else controller
        print(f"speedmpc: run failed: {where}: {message}", file=sys.stderr, flush=True)
    return 1 if failed else 0


def run_command(args) -> int:
    """Run one scenario's controllers (or its open-loop runs) and write the outputs; return the exit status."""
    seconds = duration_seconds(args.duration)
    controllers = _controllers(args.controllers)
    scenario = with_duration(load_scenario(args.scenario), seconds)
    out = args.out or f"results/runs/{scenario.name}"
    start = time.perf_counter()
    with OutputFolder(out, "run"):
        results = run_scenario(scenario, controllers, progress=ProgressBar(scenario.name), series_dir=out)
        signals.check()  # a signal that native code turned into a failed run
        paths = write_run(out, scenario, results)
    print((Path(out) / "summary.md").read_text(encoding="utf-8"))
    print(f"wrote {len(paths)} files to {out} in {time.perf_counter() - start:.1f} s")
    return 0 if scenario.kind == "open_loop" else report_failures(results)


def _scenarios(text: str | None) -> list:
    names = names_list(text, "--scenarios", "car_steps,truck_hill")
    if names is None:
        names = [n for n in bundled_scenario_names() if load_scenario(n).kind == "closed_loop"]
    scenarios = [load_scenario(n) for n in names]
    seen: dict[str, str] = {}
    for name, scenario in zip(names, scenarios):
        if scenario.name in seen:
            raise SpeedmpcError(
                f"--scenarios: {shown(seen[scenario.name])} and {shown(name)} are both named {scenario.name!r} "
                "and would share one folder; rename one of the files"
            )
        if scenario.kind != "closed_loop":
            raise SpeedmpcError(f"--scenarios: {shown(name)} is an open-loop scenario; compare runs closed-loop ones")
        if scenario.name in COMPARE_FILES:
            raise SpeedmpcError(f"--scenarios: {shown(name)}: a scenario named {scenario.name!r} clashes with a file")
        seen[scenario.name] = name
    return scenarios


def _check_controllers(scenarios: list[Scenario], controllers: list[str] | None) -> None:
    """Refuse, before anything runs, a ``--controllers`` name some scenario does not configure, or a scenario
    too long for a run held in memory (compare streams none)."""
    for scenario in scenarios:
        if scenario.case.duration > in_memory_limit(scenario):
            raise SpeedmpcError(
                f"--scenarios: {scenario.name} runs {scenario.case.duration:g} s: compare holds its runs in memory, "
                f"at most {in_memory_limit(scenario):g} s ({MAX_SAMPLES:,} samples); run it with 'speedmpc run'"
            )
        for name in controllers or ():
            if name not in scenario.controllers:
                raise SpeedmpcError(
                    f"--controllers {','.join(controllers)!r}: {scenario.name} does not configure {name!r} "
                    f"(it has {list(scenario.controllers)})"
                )


def compare_command(args) -> int:
    """Run the closed-loop scenarios with their controllers and write the comparison; return the exit status."""
    seconds = duration_seconds(args.duration)
    controllers = _controllers(args.controllers)
    scenarios = [with_duration(s, seconds, streamed=False) for s in _scenarios(args.scenarios)]
    _check_controllers(scenarios, controllers)
    start = time.perf_counter()
    runs = []
    status = 0
    with OutputFolder(args.out, "compare"):
        for index, scenario in enumerate(scenarios, start=1):
            results = run_scenario(
                scenario, controllers, progress=ProgressBar(f"[{index}/{len(scenarios)}] {scenario.name}")
            )
            signals.check()
            write_run(Path(args.out) / scenario.name, scenario, results)
            runs.append((scenario, results))
        paths = write_compare(args.out, runs)
    print((Path(args.out) / "compare.md").read_text(encoding="utf-8"))
    print(
        f"wrote {len(paths)} comparison files and {len(runs)} scenario folders to {args.out} "
        f"in {time.perf_counter() - start:.1f} s"
    )
    for scenario, results in runs:
        status = max(status, report_failures(results, scenario.name))
    return status
