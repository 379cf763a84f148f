"""Open-loop validation against the published real-world figures, and the validate command."""

import csv
import math

import pytest

from speedmpc.models.validation import REFERENCES
from speedmpc.mpc.cli import main
from speedmpc.mpc.reporting.validation import CSV_COLUMNS

FIGURES = {
    "0-100 km/h",
    "0-200 km/h",
    "top speed",
    "30-50 km/h",
    "50-80 km/h",
    "70-120 km/h",
    "0-20 km/h",
    "80-125 km/h",
    "0-135.2 km/h",
}
# Rows whose source states its test conditions clearly (docs/validation.md): the model must be within 10 %.
CLEAR_ROWS = {
    ("car", "0-100 km/h", 6.3),
    ("car", "0-200 km/h", 24.3),
    ("car", "top speed", 249.4),
    ("truck", "0-135.2 km/h", 40.0),
    ("truck", "top speed", 135.2),
}


@pytest.fixture(scope="module")
def validation_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("validation")
    assert main(["validate", "--out", str(out)]) == 0
    return out


def _rows(path):
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def test_validate_writes_every_file(validation_dir):
    names = {p.name for p in validation_dir.iterdir()}
    assert {
        "validation.csv",
        "validation.md",
        "validation_thesis_engine.csv",
        "car_full_throttle.png",
        "truck_full_throttle.png",
        "car_ranged.png",
        "truck_ranged.png",
    } <= names
    assert not [n for n in names if n.endswith(".tmp")]


def test_csv_has_the_documented_columns_and_every_row(validation_dir):
    with open(validation_dir / "validation.csv", encoding="utf-8") as handle:
        assert handle.readline().strip() == ",".join(CSV_COLUMNS)
    rows = _rows(validation_dir / "validation.csv")
    assert len(rows) == len(REFERENCES)
    assert {r["vehicle"] for r in rows} == {"car", "truck"}
    assert {r["figure"] for r in rows} <= FIGURES
    for row, ref in zip(rows, REFERENCES):
        assert (row["vehicle"], row["figure"]) == (ref.vehicle, ref.figure)
        assert (row["real_world"] == "") == math.isnan(ref.real_world)
        assert float(row["model"]) > 0
        if row["real_world"]:
            expected = 100 * (float(row["model"]) - float(row["real_world"])) / float(row["real_world"])
            assert float(row["error_pct"]) == pytest.approx(expected, abs=0.1)


def test_clearly_sourced_figures_are_within_ten_percent(validation_dir):
    rows = _rows(validation_dir / "validation.csv")
    checked = 0
    for r in rows:
        if r["real_world"] and (r["vehicle"], r["figure"], float(r["real_world"])) in CLEAR_ROWS:
            assert abs(float(r["error_pct"])) <= 10.0, r
            checked += 1
    assert checked == len(CLEAR_ROWS)


def test_markdown_states_calibration_and_rows_that_stay_off(validation_dir):
    text = (validation_dir / "validation.md").read_text(encoding="utf-8")
    assert "## Calibration" in text and "## Rows that stay off, and why" in text
    assert "thesis model" in text


def test_unknown_option_is_a_clean_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        main(["validate", "--bogus"])
    assert info.value.code == 2
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err
