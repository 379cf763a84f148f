"""Without the ``sumo`` extra the SUMO entry points fail with one line naming the install command."""

import sys

import pytest

from speedmpc.models.errors import SpeedmpcError
from speedmpc.mpc.cli import main
from speedmpc.mpc.controllers.lpf.laws import SumoCC
from speedmpc.mpc.sumo.native import import_libsumo, run_sumo_cc


@pytest.fixture
def no_sumo(monkeypatch):
    for name in ("libsumo", "traci", "sumo"):
        monkeypatch.setitem(sys.modules, name, None)  # makes "import libsumo" raise ImportError


def test_import_libsumo_names_the_extra(no_sumo):
    with pytest.raises(SpeedmpcError, match=r"pip install -e '\.\[sumo\]'"):
        import_libsumo()
    with pytest.raises(SpeedmpcError, match="SUMO is not installed"):
        run_sumo_cc(SumoCC.passenger(), 10.0, 1.0)


def test_cli_sumo_without_sumo_is_one_line(no_sumo, tmp_path, capsys):
    assert main(["sumo", "car_steps", "--duration", "1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("speedmpc: error: SUMO is not installed") and err.count("\n") == 1
    assert "pip install -e '.[sumo]'" in err
