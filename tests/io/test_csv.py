"""The CSV reader: time units, unit suffixes, data-quality issues, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pocli.errors import RecordingError, UsageError
from pocli.io import ReadOptions, read


def _write(tmp_path: Path, text: str, name: str = "run.csv") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("header", "values", "unit", "t1_ns"),
    [
        ("t", ["0", "0.001"], "s", 1_000_000),
        ("t_ms", ["0", "1"], "ms", 1_000_000),
        ("time_us", ["0", "1000"], "us", 1_000_000),
        ("stamp_ns", ["0", "1000000"], "ns", 1_000_000),
        ("time", ["1700000000000000000", "1700000000001000000"], "ns", 1_700_000_000_001_000_000),
        ("time", ["0", "1"], "ms", 1_000_000),  # integer steps of 1: inferred ms, and said so
    ],
)
def test_time_units(tmp_path: Path, header: str, values: list[str], unit: str, t1_ns: int) -> None:
    p = _write(tmp_path, f"{header},f\n{values[0]},1\n{values[1]},2\n")
    rec = read(p)
    assert rec.metadata["time_unit"] == unit
    assert rec["f"].t_ns[1] == t1_ns


def test_inferred_time_unit_is_reported_and_declared_one_wins(tmp_path: Path) -> None:
    p = _write(tmp_path, "time,f\n0,1\n1,2\n2,3\n")
    rec = read(p)
    assert [i.code for i in rec.issues] == ["time_unit_inferred"]
    rec_s = read(p, ReadOptions(time_unit="s"))
    assert rec_s.issues == [] and rec_s["f"].t_ns[1] == 1_000_000_000
    with pytest.raises(UsageError, match="time unit 'min' is not one of"):
        read(p, ReadOptions(time_unit="min"))


def test_unit_suffixes_convert_to_si(tmp_path: Path) -> None:
    p = _write(tmp_path, "t_s,x_mm,v_mm_s,f_kN,a_deg,plain\n0,1,2,3,180,5\n0.001,2,4,6,90,6\n")
    rec = read(p)
    assert_allclose(rec["x_mm"].values, [1e-3, 2e-3])
    assert rec["x_mm"].unit == "m" and rec["x_mm"].source_unit == "mm"
    assert_allclose(rec["v_mm_s"].values, [2e-3, 4e-3])
    assert rec["v_mm_s"].unit == "m/s"
    assert_allclose(rec["f_kN"].values, [3e3, 6e3])
    assert_allclose(rec["a_deg"].values, [np.pi, np.pi / 2])
    assert rec["plain"].unit == ""
    assert_array_equal(rec["plain"].values, [5, 6])


def test_declared_units_win_over_suffixes(tmp_path: Path) -> None:
    p = _write(tmp_path, "t,x_m\n0,1\n1e-3,2\n")
    rec = read(p, ReadOptions(units={"x_m": "mm"}))
    assert_allclose(rec["x_m"].values, [1e-3, 2e-3])


def test_unsorted_duplicate_nan_and_gaps_are_reported_with_locations(tmp_path: Path) -> None:
    rows = ["t,f"] + [f"{i * 0.001:.3f},{i}" for i in range(20)]
    rows[5], rows[6] = rows[6], rows[5]  # data rows 4 and 5 swapped: row 5 (4 ms) comes after 5 ms
    rows.insert(10, rows[9])  # data row 9 repeats data row 8 (8 ms)
    rows[13] = rows[13].split(",")[0] + ",nan"  # data row 12
    rows.append("0.100,99")  # a gap of 81 ms
    p = _write(tmp_path, "\n".join(rows) + "\n")
    before = p.read_bytes()
    rec = read(p)
    codes = {i.code: i for i in rec.issues}
    assert codes["timestamps_unsorted"].count == 1 and codes["timestamps_unsorted"].rows == (5,)
    assert codes["timestamps_duplicate"].count == 1 and codes["timestamps_duplicate"].rows == (9,)
    assert codes["non_finite_values"].count == 1 and codes["non_finite_values"].rows == (12,)
    assert codes["time_gap"].count == 1 and codes["time_gap"].times_s == (pytest.approx(0.1),)
    f = rec["f"]
    assert np.all(np.diff(f.t_ns) > 0)
    assert f.values.size == 22 - 1 - 1  # 20 rows + a duplicate + the late row; duplicate and NaN dropped, both reported
    assert p.read_bytes() == before  # the input is never changed


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "is empty"),
        ("t,f\n", "has a header but no data rows"),
        ("t,f\n0,1\n0.001,x1\n", r"line 3, column 2 \('f'\): 'x1' is not a number"),
        ("a,f\n0,1\n", "has no time column"),
        ("t,f,f\n0,1,2\n", "repeats the column name"),
        ("t\n0\n1\n", "has only a time column"),
        ("t,f\n0,1,2,3\n", "not a well-formed CSV"),
    ],
)
def test_bad_csv_files(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(RecordingError, match=match):
        read(_write(tmp_path, text))


def test_missing_and_unknown_suffix(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="does not exist"):
        read(tmp_path / "nope.csv")
    with pytest.raises(RecordingError, match=r"suffix '\.xlsx'"):
        read(_write(tmp_path, "x", "run.xlsx"))


def test_non_numeric_cell_line_skips_blank_lines(tmp_path: Path) -> None:
    p = _write(tmp_path, "t,f\n\n0,1\n\n0.001,oops\n")
    with pytest.raises(RecordingError, match=r"line 5, column 2"):
        read(p)
