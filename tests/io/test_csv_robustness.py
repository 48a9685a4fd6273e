"""The CSV reader on hostile but valid input: encodings, long cells and headers, wide files, float epochs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

import pocli.io.csv as csv_reader
from pocli.errors import RecordingError
from pocli.io import ReadOptions, read, table


def _write(tmp_path: Path, data: bytes | str, name: str = "run.csv") -> Path:
    p = tmp_path / name
    p.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
    return p


def _one_line(err: pytest.ExceptionInfo[RecordingError], path: Path) -> str:
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg and len(msg) < 600, msg
    return msg


# ---- encodings ----------------------------------------------------------------


def test_latin1_header_is_read_with_a_fallback_issue_naming_the_byte(tmp_path: Path) -> None:
    p = _write(tmp_path, "t,f_\xb5N,x_mm\n0,1,2\n0.001,3,4\n".encode("latin-1"))
    rec = read(p)
    assert sorted(rec.signals) == ["f_\xb5N", "x_mm"]
    assert_array_equal(rec["x_mm"].values, [0.002, 0.004])
    (issue,) = [i for i in rec.issues if i.code == "encoding_fallback"]
    assert "byte 0xb5 at byte offset 4 of line 1" in issue.message and "Latin-1" in issue.message
    assert rec.metadata["encoding"] == "latin1"


@pytest.mark.parametrize("encoding", ["utf-16", "utf-32", "utf-8-sig"])
def test_byte_order_marked_text_is_read(tmp_path: Path, encoding: str) -> None:
    p = _write(tmp_path, "t,f_N\n0,1.5\n0.001,-2\n".encode(encoding))
    rec = read(p)
    assert_array_equal(rec["f_N"].values, [1.5, -2.0])
    assert_array_equal(rec["f_N"].t_ns, [0, 1_000_000])
    assert not [i for i in rec.issues if i.code == "encoding_fallback"]


def test_a_non_utf8_cell_under_a_utf8_header_is_a_one_line_error_naming_line_and_column(tmp_path: Path) -> None:
    p = _write(tmp_path, b"t,f,v\n0,1,2\n0.001,\xb5,2\n")
    with pytest.raises(RecordingError, match=r"line 3, column 2 \('f'\): b'\\xb5' is not a number") as err:
        read(p)
    _one_line(err, p)


# ---- long cells, long headers, wide files ------------------------------------------


def test_a_5_mb_numeric_cell_is_read(tmp_path: Path) -> None:
    # 1.000...0 with five million zeros is a valid number; pyarrow's 1 MiB block cannot hold its row.
    p = _write(tmp_path, "t,f\n0,1." + "0" * 5_000_000 + "\n0.001,2\n")
    rec = read(p)
    assert_array_equal(rec["f"].values, [1.0, 2.0])


def test_a_5_mb_text_cell_is_named_not_called_empty(tmp_path: Path) -> None:
    p = _write(tmp_path, "t,f,note\n0,1," + "x" * 5_000_000 + "\n0.001,2,y\n")
    with pytest.raises(RecordingError, match=r"line 2, column 3 \('note'\): 'x{60}\.\.\. \(5000000 characters\)'") as e:
        read(p)
    _one_line(e, p)


def test_a_long_row_is_refused_with_its_line_and_size(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(csv_reader, "MAX_ROW_BYTES", 2 << 20)
    p = _write(tmp_path, "t,f\n0,1\n0.001,1." + "0" * (3 << 20) + "\n")
    with pytest.raises(RecordingError, match=r"line 3: the row is 3\.0 MiB long, over the 2 MiB") as err:
        read(p)
    _one_line(err, p)


def test_a_header_over_the_limit_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(csv_reader, "MAX_ROW_BYTES", 1 << 20)
    p = _write(tmp_path, "t," + "f" * (2 << 20) + "\n0,1\n")
    with pytest.raises(RecordingError, match=r"line 1: the header is longer than 1 MiB") as err:
        read(p)
    _one_line(err, p)


def test_a_header_longer_than_the_parser_block_is_read(tmp_path: Path) -> None:
    # 60 names of 30 000 characters: a 1.8 MB header, more than pyarrow's default block (main said "empty").
    names = [f"{c}" * 30_000 for c in "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ01234567"]
    p = _write(tmp_path, "t," + ",".join(names) + "\n0," + ",".join("1" for _ in names) + "\n")
    rec = read(p)
    assert len(rec.signals) == len(names)


def test_a_very_wide_header_is_read_only_for_the_wanted_columns(tmp_path: Path) -> None:
    n = 200_000
    header = "t," + ",".join(f"c{i}" for i in range(n))
    p = _write(tmp_path, header + "\n" + "\n".join(f"{k * 0.001:.3f}," + ",".join(["7"] * n) for k in range(3)) + "\n")
    with pytest.raises(RecordingError, match=rf"has {n + 1} columns, more than the 4096 pocli reads") as err:
        read(p)
    _one_line(err, p)
    rec = read(p, ReadOptions(wanted=("c5", f"c{n - 1}", "derived_not_a_column")))
    assert sorted(rec.signals) == ["c199999", "c5"]
    assert_array_equal(rec["c5"].values, [7.0, 7.0, 7.0])
    with pytest.raises(RecordingError, match="none of the signals asked for"):
        read(p, ReadOptions(wanted=("nope",)))
    with pytest.raises(RecordingError, match=r"no column 'tt' for time; columns: t, c0, .*\(200001 columns\)") as e:
        read(p, ReadOptions(wanted=("c5",), time_column="tt"))
    _one_line(e, p)


def test_a_ragged_row_names_its_line(tmp_path: Path) -> None:
    p = _write(tmp_path, "t,f,v\n0,1,2\n\n0.001,1\n0.002,1,2\n")
    with pytest.raises(RecordingError, match=r"line 4 has 2 fields where the header has 3; fix that row") as err:
        read(p)
    _one_line(err, p)


def test_integer_time_with_an_empty_cell_stays_exact(tmp_path: Path) -> None:
    p = _write(tmp_path, "t_ns,f\n1700000000000000001,1\n,2\n1700000000000000003,3\n")
    rec = read(p)
    assert_array_equal(rec["f"].t_ns - rec.t0_ns, [0, 2])
    assert rec.t0_ns == 1_700_000_000_000_000_001
    assert [i.count for i in rec.issues if i.code == "non_finite_values"] == [1]


@pytest.mark.parametrize(("header", "value"), [("t", "1e30"), ("t_ms", "10000000000000000")])
def test_times_beyond_int64_ns_are_an_error_not_a_wrapped_clock(tmp_path: Path, header: str, value: str) -> None:
    p = _write(tmp_path, f"{header},f\n0,1\n{value},2\n")
    with pytest.raises(RecordingError, match="beyond what int64 nanoseconds hold") as err:
        read(p)
    _one_line(err, p)


def test_large_integers_in_a_value_column_are_read_as_the_nearest_float(tmp_path: Path) -> None:
    p = _write(tmp_path, "t,f\n0,9007199254740993\n0.001,\n0.002,1\n")
    rec = read(p)
    assert_array_equal(rec["f"].values, [9007199254740992.0, 1.0])


# ---- float epoch time: precision loss -------------------------------------------------


def test_float_epoch_seconds_warn_with_the_size_of_the_loss(tmp_path: Path) -> None:
    rows = "".join(f"{1.7e9 + k * 1e-3:.6f},{k}\n" for k in range(50))
    rec = read(_write(tmp_path, "t,f\n" + rows))
    (issue,) = [i for i in rec.issues if i.code == "time_precision_loss"]
    # float64 spacing at 1.7e9 is 2**-22 s = 238.4 ns.
    assert "resolves only 238 ns" in issue.message and "integer nanoseconds" in issue.message
    assert "0.024% of the median step" in issue.message


def test_float_epoch_nanoseconds_warn_256_ns(tmp_path: Path) -> None:
    rows = "".join(f"{1.7e18 + k * 1e6:.1f},{k}\n" for k in range(50))
    rec = read(_write(tmp_path, "t_ns,f\n" + rows))
    (issue,) = [i for i in rec.issues if i.code == "time_precision_loss"]
    assert "resolves only 256 ns" in issue.message


def test_integer_epoch_ns_and_small_float_times_do_not_warn(tmp_path: Path) -> None:
    exact = read(_write(tmp_path, "t_ns,f\n1700000000000000001,1\n1700000000001000003,2\n", "a.csv"))
    assert exact.t0_ns == 1_700_000_000_000_000_001
    assert_array_equal(exact["f"].t_ns - exact.t0_ns, [0, 1_000_002])
    small = read(_write(tmp_path, "t,f\n" + "".join(f"{k * 1e-3:.3f},{k}\n" for k in range(3600)), "b.csv"))
    assert not [i for i in (*exact.issues, *small.issues) if i.code == "time_precision_loss"]


def test_precision_threshold_is_one_nanosecond(tmp_path: Path) -> None:
    # 2**23 s: float64 spacing 2**-29 s = 1.86 ns (warn); 2**22 s: 0.93 ns (no warning).
    above = read(_write(tmp_path, f"t,f\n{2.0**23:.6f},1\n{2.0**23 + 0.001:.6f},2\n", "a.csv"))
    below = read(_write(tmp_path, f"t,f\n{2.0**22:.6f},1\n{2.0**22 + 0.001:.6f},2\n", "b.csv"))
    assert [i.code for i in above.issues].count("time_precision_loss") == 1
    assert [i.code for i in below.issues].count("time_precision_loss") == 0
    assert np.spacing(2.0**23) * 1e9 > table.PRECISION_LOSS_NS > np.spacing(2.0**22) * 1e9


@pytest.mark.parametrize(
    "data",
    [
        b'"f\n"0","1\x8d\n"2"\n',  # found by fuzzing: a quoted name that runs into a non-UTF-8 line
        b'"t""\n"\x00-\xc30",""\n\n\x00"1",e2"\n',
        b"t_ns\tf\n1700000000000000000\t1\r\t\r\n170000000000100\t2\n",
    ],
)
def test_fuzz_regressions_are_one_line_errors_or_recordings(tmp_path: Path, data: bytes) -> None:
    p = _write(tmp_path, data)
    try:
        rec = read(p)
    except RecordingError as err:
        msg = str(err)
        assert "\n" not in msg and str(p) in msg
    else:
        assert all(np.all(np.diff(s.t_ns) > 0) for s in rec.signals.values())


def test_empty_lines_before_the_header_are_skipped_as_the_parser_does(tmp_path: Path) -> None:
    rec = read(_write(tmp_path, "\n\r\nt,f_N\n0,1\n0.001,2\n"))
    assert_array_equal(rec["f_N"].values, [1.0, 2.0])
    with pytest.raises(RecordingError, match="is empty"):
        read(_write(tmp_path, "\n\n", "b.csv"))
