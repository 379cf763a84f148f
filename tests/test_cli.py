"""The command line: one clear line and exit status 2 on bad input, never a traceback."""

import subprocess
import sys

import pytest

from speedmpc.mpc.cli import main


def test_bad_vehicle_file_gives_one_line_and_status_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[body\n", encoding="utf-8")
    assert main(["calibrate", str(bad), "--class", "car", "--params", "x.y", "--fit", "top speed"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"speedmpc: error: vehicle file '{bad}'") and "is not valid TOML" in err
    assert "Traceback" not in err and err.count("\n") == 1


def test_unknown_bundled_vehicle_names_the_choices(capsys):
    assert main(["calibrate", "bus", "--class", "car", "--params", "x.y", "--fit", "top speed"]) == 2
    assert "choose one of ['car', 'car_thesis_engine', 'truck']" in capsys.readouterr().err


@pytest.mark.parametrize("params, fit, message", [
    ("body.mass", "top speed", "has no documented range"),
    ("shifting.shift_duration", "70-120 km/h", "has no real-world value"),
])
def test_calibrate_refuses_what_it_cannot_do(params, fit, message, capsys):
    assert main(["calibrate", "car", "--class", "car", "--params", params, "--fit", fit]) == 2
    assert message in capsys.readouterr().err


def test_console_entry_point_runs_help():
    command = [sys.executable, "-m", "speedmpc.mpc.cli", "--help"]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    assert done.returncode == 0 and "validate" in done.stdout and "calibrate" in done.stdout


HEAVY = ("casadi", "scipy", "matplotlib")


def _imported_after(code: str) -> set[str]:
    """Top-level packages among :data:`HEAVY` that ``code`` imported, run in a fresh interpreter."""
    probe = f"import sys\n{code}\nprint('imported:', *sorted(m for m in {HEAVY!r} if m in sys.modules))"
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return set(done.stdout.splitlines()[-1].split()[1:])


def test_help_imports_no_heavy_package():
    code = (
        "from speedmpc.mpc.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit as exit:\n    assert exit.code == 0\n"
    )
    assert _imported_after(code) == set()


def test_building_the_parser_imports_no_command_module():
    code = (
        "from speedmpc.mpc.cli import build_parser\nbuild_parser()\n"
        "assert 'speedmpc.mpc.cli.run' not in sys.modules and 'speedmpc.mpc.simulation.closed_loop' not in sys.modules"
    )
    assert _imported_after(code) == set()


def test_list_imports_no_heavy_package():
    code = "from speedmpc.mpc.cli import main\nassert main(['list']) == 0"
    assert _imported_after(code) == set()


def test_a_command_module_loads_when_its_command_runs():
    code = (
        "from speedmpc.mpc.cli import main\nimport contextlib, io\n"
        "with contextlib.redirect_stderr(io.StringIO()):\n"
        "    assert main(['run', 'no_such_scenario']) == 2\n"
        "assert 'speedmpc.mpc.cli.run' in sys.modules"
    )
    assert "casadi" in _imported_after(code)


def test_entry_point_commands_still_join_the_parser():
    from speedmpc.mpc.cli import build_parser

    help_text = build_parser().format_help()
    assert "bench" in help_text and "run" in help_text and "sweep" in help_text
