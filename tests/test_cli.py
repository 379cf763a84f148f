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
