"""CSV (and TSV) reader.

One time column (s, ms, us or ns: declared, from its name's suffix, or inferred
from its values, and always reported) and any number of numeric value columns.
A unit suffix in a column name (``x_mm``, ``v_mm_s``, ``f_N``) or a declared unit
converts the column to SI. Unsorted or duplicate timestamps, non-finite cells and
gaps are reported as :class:`~pocli.recording.DataIssue`, never dropped silently.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from pocli.errors import RecordingError, UsageError
from pocli.io import ReadOptions
from pocli.recording import MAX_LOCATIONS, DataIssue, Recording, Signal, clean_clock
from pocli.units import Unit, parse_unit, split_suffix

__all__ = ["TIME_NAMES", "read_csv"]

# Stems (after any unit suffix) that name a time column.
TIME_NAMES = ("t", "time", "timestamp", "stamp", "time_stamp", "sec", "seconds")
_TIME_UNITS = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}


def _delimiter(path: Path, header: str) -> str:
    if path.suffix.lower() == ".tsv":
        return "\t"
    for cand in (",", "\t", ";"):
        if cand in header:
            return cand
    return ","


def _line_of_row(path: Path, row: int) -> int:
    """1-based file line of 0-based data row ``row`` (blank lines are skipped by the parser)."""
    seen = -1  # the header is row -1
    with path.open("r", encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, start=1):
            if line.strip():
                if seen == row:
                    return lineno
                seen += 1
    return row + 2


def _numeric(path: Path, name: str, col_index: int, column: object) -> npt.NDArray[np.float64]:
    """The column as float64, or a RecordingError naming the first bad cell."""
    import pyarrow as pa
    import pyarrow.compute as pc

    assert isinstance(column, pa.ChunkedArray)
    typ = column.type
    if pa.types.is_integer(typ) or pa.types.is_floating(typ) or pa.types.is_null(typ):
        # combine_chunks: ChunkedArray.to_numpy would import pandas (half a second).
        arr = column.cast(pa.float64()).combine_chunks().to_numpy(zero_copy_only=False)
        return np.asarray(arr, dtype=np.float64)
    if pa.types.is_boolean(typ):
        raise RecordingError(
            f"{str(path)!r}: column {col_index + 1} ({name!r}) holds true/false values, "
            "not numbers; remove it or give it numeric values"
        )
    # Strings: find the first cell that is not a number (empty cells become NaN).
    text = column.cast(pa.string())
    stripped = pc.utf8_trim_whitespace(text)
    values = np.empty(len(text), dtype=np.float64)
    pos = 0
    for chunk in stripped.chunks:
        for cell in chunk.to_pylist():
            if cell is None or cell == "":
                values[pos] = np.nan
            else:
                try:
                    values[pos] = float(cell)
                except ValueError:
                    line = _line_of_row(path, pos)
                    raise RecordingError(
                        f"{str(path)!r}, line {line}, column {col_index + 1} ({name!r}): "
                        f"{cell!r} is not a number; fix the cell or drop the column"
                    ) from None
            pos += 1
    return values


def _infer_time_unit(raw: npt.NDArray[np.float64]) -> tuple[str, str]:
    """Guess the unit of an unsuffixed time column; returns (unit, reason)."""
    finite = raw[np.isfinite(raw)]
    if finite.size == 0:
        return "s", "no finite values"
    top = float(np.max(np.abs(finite)))
    for unit, limit in (("ns", 1e17), ("us", 1e14), ("ms", 1e11), ("s", 1e8)):
        if top > limit:
            return unit, f"values up to {top:.6g} look like a Unix epoch in {unit}"
    integral = bool(np.all(finite == np.round(finite)))
    steps = np.diff(finite)
    steps = steps[steps > 0]
    step = float(np.median(steps)) if steps.size else 0.0
    if integral and step >= 1e5:
        return "ns", f"integer values with a median step of {step:.6g}"
    if integral and step >= 100:
        return "us", f"integer values with a median step of {step:.6g}"
    if integral and step >= 1:
        return "ms", f"integer values with a median step of {step:.6g}"
    return "s", f"median step {step:.6g}"


def _time_to_ns(raw: npt.NDArray[np.float64], exact: npt.NDArray[np.int64] | None, unit: str) -> npt.NDArray[np.int64]:
    """Time in int64 ns; an integer column is scaled in integers (epoch ns exceed float64's 53 bits)."""
    scale = _TIME_UNITS[unit]
    if exact is not None:
        return exact * np.int64(scale)
    return np.rint(raw * scale).astype(np.int64)


def _integer_time(column: object) -> npt.NDArray[np.int64] | None:
    import pyarrow as pa

    assert isinstance(column, pa.ChunkedArray)
    if pa.types.is_integer(column.type) and column.null_count == 0:
        return np.asarray(column.cast(pa.int64()).combine_chunks().to_numpy(zero_copy_only=False), dtype=np.int64)
    return None


def _find_time_column(path: Path, names: list[str], options: ReadOptions) -> int:
    if options.time_column is not None:
        if options.time_column not in names:
            raise RecordingError(
                f"{str(path)!r} has no column {options.time_column!r} for time; columns: {', '.join(names)}"
            )
        return names.index(options.time_column)
    for i, name in enumerate(names):
        stem, _ = split_suffix(name)
        if stem.strip().lower() in TIME_NAMES or name.strip().lower() in TIME_NAMES:
            return i
    raise RecordingError(
        f"{str(path)!r} has no time column (looked for {', '.join(TIME_NAMES)}, with an "
        "optional unit suffix such as t_ms); rename it or pass --time-column"
    )


def read_csv(path: Path, options: ReadOptions) -> Recording:
    """Read a CSV/TSV run into a :class:`Recording` (SI units, int64 ns clocks)."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    try:
        with path.open("r", encoding="utf-8", errors="replace") as fh:
            header = fh.readline()
    except OSError as err:
        raise RecordingError(f"{str(path)!r} cannot be read: {err.strerror}") from err
    if not header.strip():
        raise RecordingError(f"{str(path)!r} is empty; expected a header line and data rows")
    delim = _delimiter(path, header)
    try:
        table = pacsv.read_csv(
            path,
            parse_options=pacsv.ParseOptions(delimiter=delim),
            convert_options=pacsv.ConvertOptions(strings_can_be_null=True),
        )
    except pa.ArrowInvalid as err:
        raise RecordingError(f"{str(path)!r} is not a well-formed CSV file: {err}") from err
    names = [str(n) for n in table.column_names]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise RecordingError(f"{str(path)!r} repeats the column name(s) {', '.join(dup)}; rename them")
    if table.num_rows == 0:
        raise RecordingError(f"{str(path)!r} has a header but no data rows")
    ti = _find_time_column(path, names, options)
    tname = names[ti]
    exact_t = _integer_time(table.column(ti))
    raw_t = exact_t.astype(np.float64) if exact_t is not None else _numeric(path, tname, ti, table.column(ti))

    issues: list[DataIssue] = []
    metadata: dict[str, str] = {"format": "csv", "time_column": tname}
    _, t_suffix = split_suffix(tname)
    if options.time_unit is not None:
        if options.time_unit not in _TIME_UNITS:
            raise UsageError(f"time unit {options.time_unit!r} is not one of s, ms, us, ns")
        tunit, how = options.time_unit, "declared"
    elif tname in options.units:
        tunit, how = options.units[tname], "declared"
        if tunit not in _TIME_UNITS:
            raise UsageError(f"time unit {tunit!r} of column {tname!r} is not one of s, ms, us, ns")
    elif t_suffix is not None and t_suffix.quantity == "time":
        tunit, how = t_suffix.name, f"from the column name {tname!r}"
    else:
        tunit, reason = _infer_time_unit(raw_t)
        how = f"inferred ({reason})"
        issues.append(
            DataIssue(
                "time_unit_inferred",
                f"time column {tname!r} read as {tunit}: {reason}; "
                "declare it with --time-unit or a suffix such as t_ms if that is wrong",
                tname,
            )
        )
    metadata["time_unit"] = tunit
    metadata["time_unit_source"] = how

    bad_t = ~np.isfinite(raw_t)
    if bad_t.any():
        idx = np.flatnonzero(bad_t)
        issues.append(
            DataIssue(
                "non_finite_values",
                f"{idx.size} rows have no finite time; pocli dropped them",
                tname,
                int(idx.size),
                tuple(int(i) for i in idx[:MAX_LOCATIONS]),
            )
        )
    any_bad_t = bool(bad_t.any())
    valid_rows = np.flatnonzero(~bad_t) if any_bad_t else np.arange(raw_t.size)
    if any_bad_t:
        t_all = _time_to_ns(raw_t[valid_rows], exact_t[valid_rows] if exact_t is not None else None, tunit)
    else:
        t_all = _time_to_ns(raw_t, exact_t, tunit)
    t0 = int(t_all.min()) if t_all.size else 0
    order, clock_issues = clean_clock(t_all, tname, t0)
    # Issue rows refer to data rows of the file, not to the rows left after dropping.
    for issue in clock_issues:
        issues.append(
            DataIssue(
                issue.code,
                issue.message,
                issue.signal,
                issue.count,
                tuple(int(valid_rows[r]) for r in issue.rows),
                issue.times_s,
            )
        )
    # clean_clock reorders or drops rows only when it reports unsorted or repeated timestamps.
    reordered = any(i.code in ("timestamps_unsorted", "timestamps_duplicate") for i in clock_issues)
    identity = not any_bad_t and not reordered
    rows = valid_rows if identity else valid_rows[order]
    t_ns = t_all if identity else np.ascontiguousarray(t_all[order])
    if t_ns.size == 0:
        raise RecordingError(f"{str(path)!r} has no row with a finite time value")

    signals: dict[str, Signal] = {}
    for ci, name in enumerate(names):
        if ci == ti:
            continue
        raw = _numeric(path, name, ci, table.column(ci))
        unit: Unit | None
        if name in options.units:
            unit = parse_unit(options.units[name], f"unit of column {name!r}")
        else:
            _, unit = split_suffix(name)
        values = raw if identity else raw[rows]
        if unit is not None and unit.factor != 1.0:
            values = values * unit.factor
        finite = np.isfinite(values)
        sig_t = t_ns
        if not finite.all():
            bad = np.flatnonzero(~finite)
            t_s = (t_ns[bad[:MAX_LOCATIONS]] - t0) * 1e-9
            issues.append(
                DataIssue(
                    "non_finite_values",
                    f"column {name!r} has {bad.size} NaN, empty or infinite cells; "
                    "pocli dropped those samples (a port using it holds the previous value)",
                    name,
                    int(bad.size),
                    tuple(int(rows[i]) for i in bad[:MAX_LOCATIONS]),
                    tuple(float(x) for x in t_s),
                )
            )
            values = values[finite]
            sig_t = t_ns[finite]
        signals[name] = Signal(
            name=name,
            t_ns=sig_t,
            values=np.ascontiguousarray(values, dtype=np.float64),
            unit=unit.si if unit is not None else "",
            source_unit=unit.name if unit is not None else "",
        )
    if not signals:
        raise RecordingError(f"{str(path)!r} has only a time column; add value columns")
    return Recording(source=str(path), signals=signals, issues=issues, metadata=metadata, t0_ns=t0)
