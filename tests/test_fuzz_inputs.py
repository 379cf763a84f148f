"""Fuzzing of vehicle, scenario and study files: every malformed input is one clear error.

Seeded, generated cases: each takes a valid file and breaks it once, in the parsed content
(a value of the wrong type, non-finite or far out of range, a key removed or added, a table
replaced by a value, a list emptied) or in the text (truncated, garbage, invalid UTF-8, a
repeated key). Every loader call must either accept the file (some mutations leave it valid,
e.g. removing an optional key) or raise a :class:`SpeedmpcError` naming the file, on one
line; a sample of the rejected files goes through the command line as well.
"""

import math
import random
import subprocess
import sys
import tomllib
from importlib import resources

import pytest

from speedmpc.models.errors import InputFileError, SpeedmpcError
from speedmpc.models.vehicle_file import load_vehicle
from speedmpc.mpc.cli import main
from speedmpc.scenarios.scenario import load_scenario
from speedmpc.scenarios.study import load_study

CASES_PER_KIND = 120
CLI_SAMPLE_EVERY = 8

VEHICLE = (resources.files("speedmpc.models") / "vehicles" / "car.toml").read_text(encoding="utf-8")
SCENARIO = (resources.files("speedmpc.scenarios") / "files" / "car_speed_zones.toml").read_text(encoding="utf-8")
STUDY = """
description = "fuzz base"
controllers = ["pi", "lpf"]
duration = 10.0
[[part]]
scenario = "car_steps"
grid = { payload_kg = [0, 300] }
[part.monte_carlo]
samples = 2
seed = 1
[part.monte_carlo.draw]
headwind_mps = { uniform = [-2.0, 2.0] }
body.drag_coefficient = { normal = [0.31, 0.005] }
"""
LOADERS = {"vehicle": load_vehicle, "scenario": load_scenario, "study": load_study}
BASES = {"vehicle": VEHICLE, "scenario": SCENARIO, "study": STUDY}


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return "{ " + ", ".join(f'"{k}" = {_toml_value(v)}' for k, v in value.items()) + " }"


def to_toml(content: dict) -> str:
    """TOML text of a parsed document (tables inline; enough for round trips)."""
    return "\n".join(f'"{k}" = {_toml_value(v)}' for k, v in content.items()) + "\n"


def _locations(node, path=()):
    """Every (path, value) below ``node``: table entries and list items."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, value in items:
        yield (*path, key), value
        yield from _locations(value, (*path, key))


def _set(content, path, value=None, delete=False):
    node = content
    for key in path[:-1]:
        node = node[key]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value


def mutate(text: str, rng: random.Random) -> tuple[str | bytes, str]:
    """One malformed variant of a valid TOML file, and what was done."""
    kind = rng.choice(
        ["type", "non_finite", "magnitude", "delete", "unknown_key", "table_to_value", "empty_list", "text"]
    )
    if kind == "text":
        how = rng.choice(["truncate", "garbage", "utf8", "repeat"])
        if how == "truncate":
            return text[: rng.randrange(1, len(text) // 2)] + " = [", "text truncated"
        if how == "garbage":
            lines = text.splitlines()
            lines.insert(rng.randrange(len(lines)), rng.choice(["= = =", "[[", "x = ", "key = 'open", "]]x"]))
            return "\n".join(lines), "garbage line"
        if how == "utf8":
            return text.encode("utf-8") + b"\nname2 = '\xff\xfe'\n", "invalid UTF-8"
        first = next(line for line in text.splitlines() if "=" in line and not line.startswith("#"))
        return first + "\n" + text, "repeated key"
    content = tomllib.loads(text)
    places = list(_locations(content))
    if kind in ("type", "non_finite", "magnitude"):
        numbers = [(p, v) for p, v in places if isinstance(v, (int, float)) and not isinstance(v, bool)]
        if kind != "type" and numbers:
            path, value = rng.choice(numbers)
            new = rng.choice([math.nan, math.inf, -math.inf]) if kind == "non_finite" else rng.choice(
                [-abs(value) - 1e6, abs(value) * 1e9 + 1e9]
            )
        else:
            path, value = rng.choice([(p, v) for p, v in places if not isinstance(v, (dict, list))] or places)
            new = "not-a-number" if isinstance(value, (int, float)) else rng.choice([12.5, True, [1, "a"]])
        _set(content, path, new)
        return to_toml(content), f"{kind} at {path}: {new!r}"
    if kind == "delete":
        path, _ = rng.choice([(p, v) for p, v in places if isinstance(p[-1], str)])
        _set(content, path, delete=True)
        return to_toml(content), f"deleted {path}"
    tables = [(p, v) for p, v in places if isinstance(v, dict)]
    if kind == "unknown_key":
        path, table = rng.choice(tables + [((), content)])
        table["surplus_key"] = 1.0
        return to_toml(content), f"unknown key under {path}"
    if kind == "table_to_value" and tables:
        path, _ = rng.choice(tables)
        _set(content, path, rng.choice([3, "table", [1, 2]]))
        return to_toml(content), f"table {path} replaced by a value"
    lists = [(p, v) for p, v in places if isinstance(v, list)]
    path, _ = rng.choice(lists or places)
    _set(content, path, [])
    return to_toml(content), f"emptied {path}"


def _write(path, data):
    if isinstance(data, bytes):
        path.write_bytes(data)
    else:
        path.write_text(data, encoding="utf-8")


def _cli_args(kind, path, out):
    if kind == "vehicle":
        return ["calibrate", str(path), "--class", "car", "--params", "body.mass", "--fit", "top speed"]
    if kind == "scenario":
        return ["run", str(path), "--out", str(out)]
    return ["sweep", str(path), "--out", str(out)]


@pytest.mark.parametrize("kind", list(LOADERS))
def test_malformed_files_give_one_clear_error_through_loader_and_cli(kind, tmp_path, capsys):
    rng = random.Random(f"speedmpc-{kind}")
    rejected, accepted, tracebacks, cli_checked = 0, 0, [], 0
    for case in range(CASES_PER_KIND):
        data, what = mutate(BASES[kind], rng)
        path = tmp_path / f"{kind}_{case}.toml"
        _write(path, data)
        try:
            LOADERS[kind](path)
        except SpeedmpcError as exc:
            rejected += 1
            message = str(exc)
            if str(path) not in message or "\n" in message:
                tracebacks.append((what, f"unclear: {message}"))
            if isinstance(exc, InputFileError) and not exc.field and "TOML" not in message and "read" not in message:
                tracebacks.append((what, f"no field named: {message}"))
            if rejected % CLI_SAMPLE_EVERY == 0:
                capsys.readouterr()
                status = main(_cli_args(kind, path, tmp_path / "out"))
                err = capsys.readouterr().err
                cli_checked += 1
                if status != 2 or not err.startswith("speedmpc: error: ") or err.count("\n") != 1:
                    tracebacks.append((what, f"CLI: status {status}, stderr {err!r}"))
        except Exception as exc:  # noqa: BLE001 - what the test exists to catch
            tracebacks.append((what, f"{type(exc).__name__}: {exc}"))
        else:
            accepted += 1
    print(f"\n{kind}: {CASES_PER_KIND} malformed inputs tried, {rejected} rejected with a clear error, "
          f"{accepted} still valid, {cli_checked} of the rejected also through the CLI, {len(tracebacks)} bad")
    assert not tracebacks, tracebacks[:5]
    assert rejected >= 0.8 * CASES_PER_KIND
    assert cli_checked >= CASES_PER_KIND // CLI_SAMPLE_EVERY // 2


@pytest.mark.parametrize("kind", list(LOADERS))
def test_a_malformed_file_through_the_console_script_prints_no_traceback(kind, tmp_path):
    rng = random.Random(f"subprocess-{kind}")
    data, _ = mutate(BASES[kind], rng)
    path = tmp_path / "bad.toml"
    while True:  # the first mutation the loader rejects
        _write(path, data)
        try:
            LOADERS[kind](path)
        except SpeedmpcError:
            break
        data, _ = mutate(BASES[kind], rng)
    done = subprocess.run(
        [sys.executable, "-m", "speedmpc.mpc.cli", *_cli_args(kind, path, tmp_path / "out")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.startswith("speedmpc: error: ") and str(path) in done.stderr and done.stderr.count("\n") == 1


@pytest.mark.parametrize("argv, message", [
    (["--workers", "0"], "--workers 0: must be an integer in [1, 256]"),
])
def test_bad_sweep_arguments_are_one_clear_error(tmp_path, capsys, argv, message):
    path = tmp_path / "study.toml"
    path.write_text(STUDY, encoding="utf-8")
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
