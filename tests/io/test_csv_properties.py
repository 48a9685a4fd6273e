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


# ---- the plain path (small files of plain numbers, no pyarrow) against pyarrow's -----------------------------

_DIGITS = st.text(alphabet="0123456789", min_size=1, max_size=20)
plain_cells = st.one_of(
    st.builds(lambda neg, d: ("-" if neg else "") + d, st.booleans(), _DIGITS),  # integers, leading zeros, -0
    st.builds(
        lambda neg, i, f, e: ("-" if neg else "") + i + ("." + f if f else "") + e,
        st.booleans(),
        _DIGITS,
        st.text(alphabet="0123456789", max_size=20),
        st.sampled_from(["", "e5", "E-3", "e+308", "e-330", "e400", "E+0", "e-7"]),
    ),
    st.floats(allow_nan=False, allow_infinity=False, width=64).map(repr).filter(lambda s: "inf" not in s),
    st.floats(allow_nan=False, allow_infinity=False, width=32).map(lambda x: f"{x:.9g}"),
)
OFF_GRAMMAR = ("", "nan", "+1", ".5", "5.", "1e", " 1", "inf", '"1"', "1_0", "0x1", "true", "1.5.2", "--1", "1e5e5")
off_grammar = st.sampled_from(OFF_GRAMMAR)


def _read_both(path: Path) -> tuple[Recording | str, Recording | str, bool]:
    """The Recording (or the error) by the plain path and by pyarrow, and whether the plain path applied."""
    import pocli.io.csv as csvmod
    from pocli.io import ReadOptions

    def run() -> Recording | str:
        try:
            return csvmod.read_csv(path, ReadOptions())
        except RecordingError as err:
            return str(err)

    plain = run()
    real = csvmod._plain_table
    used = []
    csvmod._plain_table = lambda *a: used.append(real(*a) is not None)  # type: ignore[assignment]
    try:
        arrow = run()
    finally:
        csvmod._plain_table = real
    return plain, arrow, bool(used and used[0])


def _same(a: Recording | str, b: Recording | str) -> None:
    if isinstance(a, str) or isinstance(b, str):
        assert a == b
        return
    assert list(a.signals) == list(b.signals) and a.metadata == b.metadata and a.t0_ns == b.t0_ns
    assert [(i.code, i.message, i.signal, i.count, i.rows) for i in a.issues] == [
        (i.code, i.message, i.signal, i.count, i.rows) for i in b.issues
    ]
    for name, s in a.signals.items():
        assert s.t_ns.tobytes() == b.signals[name].t_ns.tobytes(), name
        assert s.values.dtype == b.signals[name].values.dtype and s.values.tobytes() == b[name].values.tobytes(), name
        assert (s.unit, s.source_unit) == (b[name].unit, b[name].source_unit)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(["t", "t_ms", "time_ns", "stamp"]),
    st.integers(1, 4),
    st.integers(1, 12),
    st.data(),
    st.sampled_from([",", ";", "\t"]),
    st.booleans(),
)
def test_the_plain_path_reads_what_pyarrow_reads(
    tname: str, ncols: int, nrows: int, data: st.DataObject, delim: str, newline: bool
) -> None:
    # Every cell of the plain grammar, in any column mix (integer and float columns, the time column either),
    # gives the same Recording with and without pyarrow, bit for bit; a cell off the grammar leaves it to pyarrow.
    cells = st.one_of(plain_cells, off_grammar) if data.draw(st.booleans()) else plain_cells
    rows = [[data.draw(cells) for _ in range(ncols + 1)] for _ in range(nrows)]
    names = [tname] + [f"c{j}_N" if j % 2 else f"c{j}" for j in range(ncols)]
    text = delim.join(names) + "\n" + "\n".join(delim.join(r) for r in rows) + ("\n" if newline else "")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.csv"
        path.write_text(text, encoding="ascii")
        plain, arrow, used = _read_both(path)
    grammar = all(c not in OFF_GRAMMAR for r in rows for c in r)
    long_int = False  # an integer column with a cell int64 may not hold: pyarrow decides its type
    for col in zip(*rows, strict=True):
        if all("." not in c and "e" not in c.lower() for c in col):
            long_int = long_int or any(len(c.lstrip("-")) > 18 for c in col)
    assert used == (grammar and not long_int)
    _same(plain, arrow)


def test_the_plain_path_reads_the_sample_logs_as_pyarrow_does() -> None:
    for path in sorted((Path(__file__).resolve().parents[2] / "sample_logs").glob("*.csv")):
        plain, arrow, used = _read_both(path)
        assert used, path  # the samples are plain: a small audit imports no pyarrow
        _same(plain, arrow)
