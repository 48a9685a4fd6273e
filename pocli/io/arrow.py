"""Parquet and Feather (Arrow IPC) readers.

Each top-level column is a table column: integers and floats are 1-D signals
(nulls are NaN, reported and dropped as CSV's empty cells are); a list column
of numbers whose rows all have one length (LeRobot's ``observation.state``,
``action``) is a 2-D signal, one axis per element (``observation.state[2]`` one
of them); an Arrow ``timestamp``/``duration`` column states its own time unit.
Other columns (text, booleans, structs, ragged lists) are listed in
``Recording.topics`` and give no signal. Only the columns a read needs are
read; the file's own metadata (row count, uncompressed column sizes) is checked
against :data:`~pocli.io.table.MAX_TABLE_BYTES` first. pyarrow is imported only
when such a file is read.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from pocli.errors import RecordingError
from pocli.io import ReadOptions
from pocli.io.msgpath import split_topic
from pocli.io.table import MAX_TABLE_BYTES, Column, check_ratio, check_size, table_recording
from pocli.recording import Recording

__all__ = ["read_feather", "read_parquet"]

_TIME_UNIT = {"s": "s", "ms": "ms", "us": "us", "ns": "ns"}


def _first(err: BaseException) -> str:
    text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return text[:160]


def _numeric_type(typ: Any) -> bool:
    import pyarrow as pa

    return bool(pa.types.is_integer(typ) or pa.types.is_floating(typ))


def _valid(arr: Any) -> np.ndarray[Any, Any] | None:
    """Which rows of an Arrow array hold a value (``None``: all), from its validity bitmap."""
    if not arr.null_count:
        return None
    bitmap = arr.buffers()[0]
    bits = np.unpackbits(np.frombuffer(bitmap, dtype=np.uint8), bitorder="little")
    return np.asarray(bits[arr.offset : arr.offset + len(arr)], dtype=bool)


def _to_numpy(arr: Any) -> np.ndarray[Any, Any]:
    """A numeric (or timestamp, duration) Arrow array as numpy; nulls become NaN (then float64).

    Read from the Arrow buffers, as the CSV reader does: pyarrow's ``to_numpy``,
    ``cast`` and ``is_null`` would import pandas and pyarrow.compute.
    """
    import pyarrow as pa

    typ = arr.type
    kind = "f" if pa.types.is_floating(typ) else "u" if pa.types.is_unsigned_integer(typ) else "i"
    dtype = np.dtype(f"<{kind}{typ.bit_width // 8}")
    n, offset = len(arr), arr.offset
    data = arr.buffers()[1]
    vals = np.frombuffer(data, dtype=dtype, count=offset + n)[offset:] if n else np.empty(0, dtype=dtype)
    valid = _valid(arr)
    if valid is None:
        return vals
    out = vals.astype(np.float64)
    out[~valid] = np.nan
    return out


def _list_width(source: str, name: str, arr: Any) -> tuple[int | None, str]:
    """``(width, "")`` of a list column whose non-null rows all have one length, else ``(None, why)``."""
    import pyarrow as pa

    if pa.types.is_fixed_size_list(arr.type):
        return int(arr.type.list_size), ""
    lengths = np.diff(np.asarray(_to_numpy(arr.offsets), dtype=np.int64))
    valid = _valid(arr)
    rows = np.flatnonzero(valid) if valid is not None else np.arange(lengths.size)
    widths = np.unique(lengths[rows])
    if widths.size == 0:
        return 0, ""
    if widths.size > 1:
        first = int(rows[0])
        row = int(rows[np.flatnonzero(lengths[rows] != lengths[first])[0]])
        return None, (
            f"its rows have {widths.size} different lengths ({', '.join(str(int(w)) for w in widths[:5])}; "
            f"row {row} differs from row {first}), so they are not the axes of one signal"
        )
    return int(widths[0]), ""


def _list_values(arr: Any, width: int) -> np.ndarray[Any, Any]:
    """A list column of one width as an ``(n, width)`` float64 array (null rows NaN)."""
    import pyarrow as pa

    n = len(arr)
    valid = _valid(arr)
    if pa.types.is_fixed_size_list(arr.type):
        # every row has its slots in the child array, null or not
        flat = np.asarray(_to_numpy(arr.values.slice(arr.offset * width, n * width)), dtype=np.float64)
        out = flat.reshape(n, width)
        if valid is not None:
            out = out.copy()
            out[~valid] = np.nan
        return out
    # a list: row r is values[offsets[r] : offsets[r] + width] (offsets index the whole child array;
    # ListArray.flatten would import pyarrow.compute)
    starts = np.asarray(_to_numpy(arr.offsets), dtype=np.int64)[:-1]
    child = np.asarray(_to_numpy(arr.values), dtype=np.float64)
    rows = np.flatnonzero(valid) if valid is not None else np.arange(n)
    out = np.full((n, width), np.nan)
    out[rows] = child[starts[rows, None] + np.arange(width)]
    return out


def _read_numeric(read: Any, name: str) -> np.ndarray[Any, Any]:
    return _to_numpy(read(name))


def _read_list(read: Any, name: str, width: int) -> np.ndarray[Any, Any]:
    return _list_values(read(name), width)


def _columns(
    source: str, schema: Any, num_rows: int, read: Any, sizes: dict[str, int], stored: dict[str, int], needed: Any
) -> list[Column]:
    """The table columns of an Arrow schema; ``read(name)`` returns one column as a combined Array.

    ``sizes`` are the uncompressed and ``stored`` the stored bytes per column, where the file states them.
    """
    import pyarrow as pa

    out: list[Column] = []
    for fld in schema:
        name, typ = str(fld.name), fld.type
        if name in sizes and sizes[name] > MAX_TABLE_BYTES:
            check_size(source, name, (sizes[name],), 1)
        if _numeric_type(typ) or pa.types.is_timestamp(typ) or pa.types.is_duration(typ):
            unit = _TIME_UNIT.get(str(typ.unit), "") if hasattr(typ, "unit") else ""
            dtype = np.dtype(np.int64) if unit else np.dtype(typ.to_pandas_dtype())
            check_size(source, name, (num_rows,), 8)
            if name in stored and needed(name):
                check_ratio(source, name, num_rows * 8, stored[name])
            out.append(Column(name, (num_rows,), dtype, functools.partial(_read_numeric, read, name), unit=unit))
            continue
        if (pa.types.is_list(typ) or pa.types.is_large_list(typ) or pa.types.is_fixed_size_list(typ)) and (
            _numeric_type(typ.value_type)
        ):
            dtype = np.dtype(typ.value_type.to_pandas_dtype())
            if pa.types.is_fixed_size_list(typ):
                width: int | None = int(typ.list_size)
                why = ""
            elif needed(name):
                width, why = _list_width(source, name, read(name))
            else:  # its width is only known once read: a column no path needs is listed as a list
                out.append(Column(name, (num_rows, 0), dtype, lambda: np.empty(0), note="not read", kind=str(typ)))
                continue
            if width is None:
                out.append(Column(name, (num_rows, 0), dtype, lambda: np.empty(0), note=why, kind=str(typ)))
                continue
            check_size(source, name, (num_rows, width), 8)
            if name in stored and needed(name):
                check_ratio(source, name, num_rows * width * 8, stored[name])
            out.append(Column(name, (num_rows, width), dtype, functools.partial(_read_list, read, name, width)))
            continue
        out.append(
            Column(
                name, (num_rows,), np.dtype(object), lambda: np.empty(0), note=f"it holds {typ} values", kind=str(typ)
            )
        )
    return out


def _needed(options: ReadOptions, names: list[str]) -> Any:
    if options.wanted is None:
        return lambda name: True
    wanted = {s[0] for w in options.wanted if (s := split_topic(w, names)) is not None}
    return lambda name: name in wanted


def _numeric_names(schema: Any, needed: Any) -> list[str]:
    """The needed columns that can give a signal (numbers, times, lists of numbers): read in one call."""
    import pyarrow as pa

    out = []
    for fld in schema:
        typ = fld.type
        listed = pa.types.is_list(typ) or pa.types.is_large_list(typ) or pa.types.is_fixed_size_list(typ)
        timed = pa.types.is_timestamp(typ) or pa.types.is_duration(typ)
        if needed(str(fld.name)) and (_numeric_type(typ) or timed or (listed and _numeric_type(typ.value_type))):
            out.append(str(fld.name))
    return out


def _reader(source: str, read_columns: Any, batch: list[str]) -> Any:
    """``read(name)``: one column as a combined Array; the first call reads every column of ``batch`` at once."""
    import pyarrow as pa

    cache: dict[str, Any] = {}

    def read(name: str) -> Any:
        if name not in cache:
            cols = [c for c in batch if c not in cache] if name in batch else [name]
            try:
                table = read_columns(cols)
                for i, c in enumerate(cols):
                    cache[c] = table.column(i).combine_chunks()
            except (pa.ArrowException, OSError, ValueError) as err:
                raise RecordingError(
                    f"{source!r}: column {name!r} cannot be read ({_first(err)}); the file is damaged"
                ) from err
        return cache[name]

    return read


def _column_sizes(meta: Any, names: list[str]) -> tuple[dict[str, int], dict[str, int]]:
    """Uncompressed and stored bytes per top-level column, summed over row groups, from the Parquet footer.

    A leaf's ``path_in_schema`` is its top-level name and the nested parts
    (``observation.state.list.element``), and a top-level name may hold dots
    itself: each leaf counts for the longest name it starts with.
    """
    import pyarrow as pa

    sizes = dict.fromkeys(names, 0)
    stored = dict.fromkeys(names, 0)
    by_length = sorted(names, key=len, reverse=True)
    try:
        for g in range(meta.num_row_groups):
            rg = meta.row_group(g)
            for c in range(rg.num_columns):
                col = rg.column(c)
                leaf = str(col.path_in_schema)
                top = next((n for n in by_length if leaf == n or leaf.startswith(n + ".")), None)
                if top is not None:
                    sizes[top] += max(int(col.total_uncompressed_size), 0)
                    stored[top] += max(int(col.total_compressed_size), 0)
    except (pa.ArrowException, OSError, ValueError):  # the sizes are a bound to check, not needed to read
        return {}, {}
    return sizes, stored


def read_parquet(path: Path, options: ReadOptions) -> Recording:
    """Read a Parquet file as a table (see the module docstring)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    source = str(path)
    try:
        pf = pq.ParquetFile(path)
        schema = pf.schema_arrow
        meta = pf.metadata
    except (pa.ArrowException, OSError, ValueError) as err:
        raise RecordingError(f"{source!r} is not a readable Parquet file ({_first(err)}); check the file") from err
    names = [str(f.name) for f in schema]
    sizes, stored = _column_sizes(meta, names)
    read = _reader(source, lambda cols: pf.read(columns=cols), _numeric_names(schema, _needed(options, names)))

    columns = _columns(source, schema, int(meta.num_rows), read, sizes, stored, _needed(options, names))
    return table_recording(source, "parquet", columns, options)


def read_feather(path: Path, options: ReadOptions) -> Recording:
    """Read a Feather (v2, Arrow IPC file) as a table (see the module docstring)."""
    import pyarrow as pa
    import pyarrow.feather as pf

    source = str(path)
    try:
        schema = pa.ipc.open_file(pa.memory_map(str(path), "r")).schema
        num_rows = int(pf.read_table(path, columns=[], memory_map=True).num_rows)  # no column is decompressed
    except (pa.ArrowException, OSError, ValueError) as err:
        raise RecordingError(
            f"{source!r} is not a readable Feather v2 (Arrow IPC) file ({_first(err)}); "
            "re-save it with pyarrow.feather.write_feather"
        ) from err
    names = [str(f.name) for f in schema]
    # only the named columns' buffers are read (and decompressed)
    read = _reader(
        source,
        lambda cols: pf.read_table(path, columns=cols, memory_map=True),
        _numeric_names(schema, _needed(options, names)),
    )

    # the file bounds what any column can hold once decompressed, short of a bomb
    file_bytes = dict.fromkeys(names, path.stat().st_size)
    columns = _columns(source, schema, num_rows, read, {}, file_bytes, _needed(options, names))
    return table_recording(source, "feather", columns, options)
