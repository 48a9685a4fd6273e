"""Recordings from data already in memory: a pandas DataFrame, or numpy arrays (notebooks).

Both go through the CSV reader's column logic (:func:`pocli.io.csv.table_recording`),
so a DataFrame holding the numbers of a CSV file gives the same Recording, and
the same audit, bit for bit: the same time unit rule (declared, from the column
name's suffix, else inferred and reported), the same unit suffixes and declared
units, the same cleaning and issues. pandas is imported by neither function: a
DataFrame brings it, and :func:`recording_from_arrays` never needs it.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pocli.errors import RecordingError
from pocli.io import ReadOptions
from pocli.io.csv import table_recording
from pocli.recording import Recording, Signal

__all__ = ["recording_from_arrays", "recording_from_frame"]

# The name of the time column from_arrays builds (its first parameter is ``t``, so no signal can have it).
_T = "t"


def _column(values: npt.NDArray[Any]) -> Any:
    """A 1-D numeric numpy array as a pyarrow Array over its buffer (``pa.array`` would import pandas)."""
    import pyarrow as pa

    a = np.ascontiguousarray(values)
    if a.dtype.kind == "f":
        a = a.astype(np.float64, copy=False)
        typ = pa.float64()
    elif a.dtype.kind == "u" and a.dtype.itemsize == 8:
        typ = pa.uint64()
    else:
        a = a.astype(np.int64, copy=False)
        typ = pa.int64()
    return pa.Array.from_buffers(typ, a.shape[0], [None, pa.py_buffer(a)])


def _check_units(units: Mapping[str, str] | None, names: list[str], where: str) -> dict[str, str]:
    out = dict(units or {})
    for name, unit in out.items():
        if not (isinstance(unit, str) and unit):
            raise RecordingError(f'{where}: units[{name!r}] = {unit!r}; give a unit name such as "mm/s"')
        if name not in names:
            raise RecordingError(f"{where}: units names {name!r}, which is not a column; columns: {', '.join(names)}")
    return out


def recording_from_frame(
    df: Any,
    time: str | None = None,
    time_unit: str | None = None,
    units: Mapping[str, str] | None = None,
    source: str = "<DataFrame>",
) -> Recording:
    """A :class:`Recording` from a pandas DataFrame, as :func:`pocli.read` makes one from a CSV file.

    ``time`` is the time column (default: inferred from the names, as for a
    CSV); a ``datetime64`` or ``timedelta64`` column is read as integer
    nanoseconds. ``time_unit`` (``s``, ``ms``, ``us``, ``ns``) and ``units``
    (column -> unit, e.g. ``{"v": "mm/s"}``) are what a network file's
    ``[recording]`` says. The index is ignored (``df.reset_index()`` makes it a
    column).

    Raises
    ------
    RecordingError
        If a column is not numeric, names repeat, or a unit names no column.
    """
    import pyarrow as pa

    where = f"DataFrame {source!r}"
    names = [str(c) for c in df.columns]
    if len(set(names)) != len(names):
        raise RecordingError(f"{where} repeats column names; rename them (df.columns = [...])")
    if time is not None and time not in names:
        raise RecordingError(f"{where} has no column {time!r} for time; columns: {', '.join(names)}")
    cols: dict[str, Any] = {}
    unit_of_time = time_unit
    for col, name in zip(df.columns, names, strict=True):
        series = df[col]
        kind = np.dtype(series.dtype).kind if isinstance(series.dtype, np.dtype) else ""
        if kind in "Mm" and kind:
            if name != time:
                raise RecordingError(
                    f"{where}: column {name!r} holds times, not numbers; drop it or pass time={name!r}"
                )
            values = series.to_numpy()
            if kind == "M":
                values = values.astype("datetime64[ns]").astype(np.int64)
            else:
                values = values.astype("timedelta64[ns]").astype(np.int64)
            if time_unit not in (None, "ns"):
                raise RecordingError(
                    f"{where}: time column {name!r} holds datetimes: its unit is ns, not {time_unit!r}"
                )
            unit_of_time = "ns"
            cols[name] = pa.array(values)
            continue
        try:
            arr = pa.array(series, from_pandas=True)
        except (pa.ArrowInvalid, pa.ArrowTypeError) as err:
            raise RecordingError(
                f"{where}: column {name!r} is not numeric ({err}); convert it with pd.to_numeric"
            ) from err
        if not (pa.types.is_integer(arr.type) or pa.types.is_floating(arr.type) or pa.types.is_null(arr.type)):
            raise RecordingError(
                f"{where}: column {name!r} holds {arr.type} values, not numbers; "
                "convert it with pd.to_numeric or drop it"
            )
        cols[name] = arr
    if not cols:
        raise RecordingError(f"{where} has no columns")
    table = pa.table(cols)
    options = ReadOptions(time_column=time, time_unit=unit_of_time, units=_check_units(units, names, where))
    return table_recording(table, Path(source), options, metadata={"format": "dataframe"})


def recording_from_arrays(
    t: npt.ArrayLike,
    signals: Mapping[str, npt.ArrayLike],
    time_unit: str = "s",
    units: Mapping[str, str] | None = None,
    source: str = "<arrays>",
) -> Recording:
    """A :class:`Recording` from a time array and named value arrays (``(n,)``, or ``(n, d)`` for d axes).

    The 1-D signals are columns of a table read as a CSV would be (so unit
    suffixes in the names and ``units`` convert to SI); a ``(n, d)`` array is one
    d-axis signal with axes ``0 .. d-1``, a sample kept where all of its axes
    are finite. ``time_unit`` is the unit of ``t`` (default s).

    Raises
    ------
    RecordingError
        If an array's length differs from ``t``'s, or a signal is not numeric.
    """
    import pyarrow as pa

    where = f"arrays {source!r}"
    time = np.asarray(t)
    if time.ndim != 1 or time.dtype.kind not in "iuf":
        raise RecordingError(f"{where}: t must be a 1-D array of numbers, not shape {time.shape} of {time.dtype}")
    if not signals:
        raise RecordingError(f"{where}: give at least one signal, e.g. Recording.from_arrays(t, v=v, f=f)")
    cols: dict[str, Any] = {_T: _column(time)}
    stacked: dict[str, int] = {}
    for name, raw in signals.items():
        a = np.asarray(raw)
        if a.dtype.kind not in "iuf" or a.ndim not in (1, 2):
            raise RecordingError(
                f"{where}: signal {name!r} must be a 1-D or 2-D numeric array, not {a.dtype} {a.shape}"
            )
        if a.shape[0] != time.shape[0]:
            raise RecordingError(f"{where}: signal {name!r} has {a.shape[0]} samples but t has {time.shape[0]}")
        if a.ndim == 1:
            cols[name] = _column(a)
            continue
        stacked[name] = a.shape[1]
        for i in range(a.shape[1]):
            cols[f"{name}[{i}]"] = _column(a[:, i])
    declared = dict(units or {})
    for name in declared:
        if name not in signals:
            raise RecordingError(f"{where}: units names {name!r}, which is not a signal; signals: {', '.join(signals)}")
    column_units = {
        (f"{name}[{i}]" if name in stacked else name): unit
        for name, unit in declared.items()
        for i in range(stacked.get(name, 1))
    }
    options = ReadOptions(time_column=_T, time_unit=time_unit, units=_check_units(column_units, list(cols), where))
    table = pa.Table.from_arrays(list(cols.values()), names=list(cols))
    rec = table_recording(table, Path(source), options, metadata={"format": "arrays"})
    for name, d in stacked.items():
        parts = [rec.signals.pop(f"{name}[{i}]") for i in range(d)]
        t_ns = parts[0].t_ns
        for p in parts[1:]:
            t_ns = np.intersect1d(t_ns, p.t_ns, assume_unique=True)
        values = np.column_stack([p.values[np.searchsorted(p.t_ns, t_ns)] for p in parts])
        rec.signals[name] = Signal(
            name, t_ns, np.ascontiguousarray(values), parts[0].unit, parts[0].source_unit, tuple(map(str, range(d)))
        )
    return rec
