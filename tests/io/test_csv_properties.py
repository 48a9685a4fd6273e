"""CSV reader properties: generated tables round-trip exactly; any bytes give a Recording or a RecordingError."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pocli.errors import RecordingError
from pocli.io import read
from pocli.io.csv import TIME_NAMES
from pocli.recording import Recording
from pocli.units import split_suffix

# (suffix, SI factor) of value columns; "" = no suffix.
SUFFIXES = [("", 1.0), ("m", 1.0), ("mm", 1e-3), ("mm_s", 1e-3), ("N", 1.0), ("mN", 1e-3), ("kN", 1e3)]
SUFFIXES += [("deg", np.pi / 180.0), ("rad_s", 1.0), ("Nm", 1.0), ("um_s", 1e-6)]
# (time column name, unit, ns per unit).
TIME_COLUMNS = [("t", "s", 1e9), ("time_s", "s", 1e9), ("t_ms", "ms", 1e6), ("time_us", "us", 1e3)]
TIME_COLUMNS += [("stamp_ns", "ns", 1)]

stems = st.text(alphabet="abcdefghijklmnopqrstuvwxyzFXV", min_size=1, max_size=8).filter(
    lambda s: s.lower() not in TIME_NAMES and split_suffix(s)[1] is None
)
# Bounded so that the SI conversion (factor up to 1e3) cannot overflow to inf (which is dropped and reported).
values = st.floats(min_value=-1e300, max_value=1e300, allow_nan=False, width=64)


@st.composite
def tables(draw: st.DrawFn) -> tuple[str, str, list[str], dict[str, float], list[list[float]], str, float, str]:
    delim = draw(st.sampled_from([",", "\t", ";"]))
    tname, tunit, scale = draw(st.sampled_from(TIME_COLUMNS))
    n = draw(st.integers(min_value=1, max_value=30))
    ncols = draw(st.integers(min_value=1, max_value=5))
    names: dict[str, float] = {}  # column name -> its SI factor
    for _ in range(ncols):
        stem = draw(stems)
        suffix, factor = draw(st.sampled_from(SUFFIXES))
        name = f"{stem}_{suffix}" if suffix else stem
        if name not in names and name != tname:
            names[name] = factor
    # Time: strictly increasing integer steps in its unit (seconds get decimals).
    steps = draw(st.lists(st.integers(min_value=1, max_value=10**6), min_size=n, max_size=n))
    ticks = np.cumsum(steps) - steps[0]
    times = [f"{k / 1000:.3f}" for k in ticks] if tunit == "s" else [str(int(k)) for k in ticks]
    cols = [draw(st.lists(values, min_size=n, max_size=n)) for _ in names]
    return delim, tname, times, names, cols, tunit, scale, draw(st.sampled_from([".csv", ".tsv"]))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tables())
def test_generated_numeric_tables_round_trip_exactly(
    table: tuple[str, str, list[str], dict[str, float], list[list[float]], str, float, str],
) -> None:
    delim, tname, times, names, cols, tunit, scale, suffix = table
    if suffix == ".tsv":
        delim = "\t"
    lines = [delim.join([tname, *names])]
    for i, t in enumerate(times):
        lines.append(delim.join([t, *(repr(c[i]) for c in cols)]))
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"run{suffix}"
        path.write_text("\n".join(lines) + "\n", encoding="utf-8")
        rec = read(path)
    assert rec.metadata["time_unit"] == tunit
    t_ns = np.array([round(float(t) * scale) if tunit == "s" else int(t) * int(scale) for t in times], dtype=np.int64)
    assert sorted(rec.signals) == sorted(names)
    for (name, factor), col in zip(names.items(), cols, strict=True):
        expected = np.asarray(col, dtype=np.float64)
        if factor != 1.0:
            expected = expected * factor
        sig = rec[name]
        np.testing.assert_array_equal(sig.t_ns, t_ns)
        np.testing.assert_array_equal(sig.values, expected)


def _read_bytes(data: bytes, suffix: str = ".csv") -> Recording | RecordingError:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"run{suffix}"
        path.write_bytes(data)
        try:
            return read(path)
        except RecordingError as err:
            msg = str(err)
            assert "\n" not in msg and str(path) in msg and len(msg) < 2000, msg
            return err


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400), st.sampled_from([".csv", ".tsv"]))
def test_arbitrary_bytes_give_a_recording_or_a_recording_error(data: bytes, suffix: str) -> None:
    _read_bytes(data, suffix)


VALID = b"t,x_mm,f_N\n0,1.5,2\n0.001,1.25,-3e-3\n0.002,,4\n0.003,2,5\n"


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(min_value=0, max_value=len(VALID)), st.binary(min_size=0, max_size=4), st.booleans()),
        min_size=1,
        max_size=6,
    )
)
def test_mutated_csv_gives_a_recording_or_a_recording_error(edits: list[tuple[int, bytes, bool]]) -> None:
    data = bytearray(VALID)
    for pos, chunk, replace in edits:
        pos = min(pos, len(data))
        if replace:
            data[pos : pos + len(chunk)] = chunk
        else:
            data[pos:pos] = chunk
    out = _read_bytes(bytes(data))
    if isinstance(out, Recording):
        for sig in out.signals.values():
            assert np.all(np.diff(sig.t_ns) > 0) and np.isfinite(sig.values).all()


_cells = st.one_of(st.none(), st.floats(allow_nan=False, width=64))
_ints = st.one_of(st.none(), st.integers(min_value=-(2**63), max_value=2**63 - 1))


@given(
    chunks=st.lists(st.lists(_cells | _ints, max_size=20), min_size=1, max_size=4),
    as_int=st.booleans(),
    cut=st.integers(min_value=0, max_value=5),
)
def test_numeric_columns_read_as_pyarrow_converts_them(
    chunks: list[list[float | int | None]], as_int: bool, cut: int
) -> None:
    """The buffer reader gives pyarrow's own float64 conversion (nulls as NaN), for any chunking, offset and nulls."""
    import pyarrow as pa

    from pocli.io.csv import _integer_time, _numeric

    typ = pa.int64() if as_int else pa.float64()
    arrays = []
    for cells in chunks:
        kept = [
            c if c is None else (int(c) if as_int else float(c))
            for c in cells
            if c is None or as_int == isinstance(c, int)
        ]
        arrays.append(pa.array(kept, type=typ).slice(min(cut, len(kept))))  # a sliced chunk has an offset
    column = pa.chunked_array(arrays, type=typ)
    want = column.cast(pa.float64(), safe=False).combine_chunks().to_numpy(zero_copy_only=False)
    got = _numeric(Path("x.csv"), "c", 0, column)
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, want)
    exact = _integer_time(column)
    if as_int:
        assert exact is not None
        ints, empty = exact
        assert ints.tolist() == [0 if c is None else c for c in column.to_pylist()]
        assert (empty if empty is not None else np.zeros(len(column), bool)).tolist() == [
            c is None for c in column.to_pylist()
        ]
    else:
        assert exact is None
