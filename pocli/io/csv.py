"""CSV (and TSV) reader.

One time column (s, ms, us or ns: declared, from its name's suffix, or inferred
from its values, and always reported) and any number of numeric value columns.
A unit suffix in a column name (``x_mm``, ``v_mm_s``, ``f_N``) or a declared unit
converts the column to SI. Unsorted or duplicate timestamps, non-finite cells and
gaps are reported as :class:`~pocli.recording.DataIssue`, never dropped silently.
"""

from __future__ import annotations

import codecs
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pocli.errors import RecordingError
from pocli.io import ReadOptions
from pocli.io.table import TIME_NAMES, clean_time, column_signal, rate_clock, table_topics, time_unit_of
from pocli.recording import DataIssue, Recording, Signal
from pocli.units import Unit, parse_unit, split_suffix

__all__ = ["TIME_NAMES", "read_csv", "table_recording"]


def _delimiter(path: Path, header: str) -> str:
    if path.suffix.lower() == ".tsv":
        return "\t"
    for cand in (",", "\t", ";"):
        if cand in header:
            return cand
    return ","


def _line_of_row(path: Path, row: int, headerless: bool = False) -> int:
    """1-based file line of 0-based data row ``row`` (blank lines are skipped by the parser)."""
    seen = 0 if headerless else -1  # the header is row -1
    with path.open("r", encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, start=1):
            if line.strip():
                if seen == row:
                    return lineno
                seen += 1
    return row + (1 if headerless else 2)


def _primitive(column: Any) -> tuple[npt.NDArray[Any], npt.NDArray[np.bool_] | None]:
    """An integer or floating-point column's values as numpy (empty cells hold arbitrary values) and its empty cells.

    Read from the Arrow buffers: pyarrow's own ``to_numpy``, ``cast`` and ``is_null`` would import pandas and
    pyarrow.compute (a quarter of a second at start-up, more than the whole audit of a small file).
    """
    import pyarrow as pa

    arr = column.combine_chunks()
    typ = arr.type
    kind = "f" if pa.types.is_floating(typ) else ("i" if pa.types.is_signed_integer(typ) else "u")
    dtype = np.dtype(f"<{kind}{typ.bit_width // 8}")
    n, offset = len(arr), arr.offset
    validity, data = arr.buffers()[:2]
    vals = np.frombuffer(data, dtype=dtype, count=offset + n)[offset:] if n else np.empty(0, dtype=dtype)
    empty = None
    if arr.null_count and validity is not None:
        bits = np.unpackbits(np.frombuffer(validity, dtype=np.uint8), bitorder="little")
        empty = bits[offset : offset + n] == 0
    return vals, empty


def _numeric(
    path: Path, name: str, col_index: int, column: object, headerless: bool = False
) -> npt.NDArray[np.float64]:
    """The column as float64, or a RecordingError naming the first bad cell."""
    if isinstance(column, np.ndarray):  # a small plain file, parsed without pyarrow
        return np.array(column, dtype=np.float64)
    import pyarrow as pa

    assert isinstance(column, pa.ChunkedArray)
    typ = column.type
    if pa.types.is_null(typ):
        return np.full(len(column), np.nan)
    if pa.types.is_integer(typ) or pa.types.is_floating(typ):
        # Integers beyond 2**53 round to the nearest float64 (as a C cast does); empty cells are NaN.
        vals, empty = _primitive(column)
        out = vals.astype(np.float64)
        if empty is not None:
            out[empty] = np.nan
        return out
    if pa.types.is_boolean(typ):
        raise RecordingError(
            f"{str(path)!r}: column {col_index + 1} ({_clip(name)!r}) holds true/false values, "
            "not numbers; remove it or give it numeric values"
        )
    if not (pa.types.is_string(typ) or pa.types.is_large_string(typ) or pa.types.is_binary(typ)):
        raise RecordingError(
            f"{str(path)!r}: column {col_index + 1} ({_clip(name)!r}) holds {typ} values, not numbers; "
            "remove it or give it numeric values"
        )
    # Text: find the first cell that is not a number (empty cells become NaN). A column that is not valid
    # text in the file's encoding arrives as bytes, which float() parses the same way.
    values = np.empty(len(column), dtype=np.float64)
    pos = 0
    for chunk in column.chunks:
        for cell in chunk.to_pylist():
            if cell is None or not cell.strip():
                values[pos] = np.nan
            else:
                try:
                    values[pos] = float(cell)
                except ValueError:
                    line = _line_of_row(path, pos, headerless)
                    if isinstance(cell, bytes):  # not text in the file's encoding: show the bytes
                        shown = repr(cell.strip()[:60]) + (f" ({len(cell)} bytes)" if len(cell) > 60 else "")
                    else:
                        shown = repr(_clip(cell.strip()))
                    raise RecordingError(
                        f"{str(path)!r}, line {line}, column {col_index + 1} ({_clip(name)!r}): "
                        f"{shown} is not a number; fix the cell or drop the column"
                    ) from None
            pos += 1
    return values


def _integer_time(column: object) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_] | None] | None:
    """An integer time column as int64, exactly (empty cells as 0), and the mask of its empty cells."""
    if isinstance(column, np.ndarray):  # a small plain file, parsed without pyarrow
        return (column.copy(), None) if column.dtype == np.int64 else None
    import pyarrow as pa

    assert isinstance(column, pa.ChunkedArray)
    if not pa.types.is_integer(column.type):
        return None
    vals, empty = _primitive(column)
    out = vals.astype(np.int64)
    if empty is not None:
        out[empty] = 0
    return out, empty


def _find_time_column(path: Path, names: list[str], options: ReadOptions) -> int:
    """The index of the time column; -1 for none when ``rate_hz`` gives the clock."""
    if options.time_column is not None:
        if options.rate_hz is not None:
            raise RecordingError(
                f"{str(path)!r}: time_column {options.time_column!r} and rate_hz = {options.rate_hz:g} were both "
                "given; keep one (rate_hz is for files without time)"
            )
        if options.time_column not in names:
            raise RecordingError(
                f"{str(path)!r} has no column {options.time_column!r} for time; columns: {_names(names)}"
            )
        return names.index(options.time_column)
    for i, name in enumerate(names):
        stem, _ = split_suffix(name)
        if stem.strip().lower() in TIME_NAMES or name.strip().lower() in TIME_NAMES:
            if options.rate_hz is not None:
                raise RecordingError(
                    f"{str(path)!r} has a time column {_clip(name)!r}, and rate_hz = {options.rate_hz:g} was given "
                    "as well; drop rate_hz (it is for files without time), or rename the column if it is not time"
                )
            return i
    if options.rate_hz is not None:
        return -1
    raise RecordingError(
        f"{str(path)!r} has no time column (looked for {', '.join(TIME_NAMES)}, with an "
        "optional unit suffix such as t_ms); rename it or pass --time-column, or give the sampling rate "
        "with [recording] rate_hz (--rate-hz)"
    )


# A file up to this size made only of plain numbers is parsed without pyarrow (_plain_table): importing
# pyarrow costs more than parsing such a file in Python. Not above pyarrow's block, so that pyarrow's
# type inference saw the whole file too.
PLAIN_MAX_BYTES = 1 << 20
_PLAIN_CELL = r"-?[0-9]+(?:\.[0-9]+)?(?:[eE][-+]?[0-9]+)?"
_TO_ZERO = str.maketrans("123456789", "000000000")
# pyarrow's default block; a block must hold the header and any one row, so it grows with them.
DEFAULT_BLOCK_BYTES = 1 << 20
# The longest row (physical line) read: a longer one is refused, as is a longer header line.
MAX_ROW_BYTES = 256 << 20
# Columns read without being told which are needed; a wider file is read only for options.wanted.
MAX_COLUMNS = 4096

_BOMS = (
    (codecs.BOM_UTF32_LE, "utf-32"),
    (codecs.BOM_UTF32_BE, "utf-32"),
    (codecs.BOM_UTF8, "utf8"),
    (codecs.BOM_UTF16_LE, "utf-16"),
    (codecs.BOM_UTF16_BE, "utf-16"),
)


def _clip(text: str, limit: int = 60) -> str:
    """``text`` cut to ``limit`` characters for a one-line message (with its full length when cut)."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _names(names: list[str], limit: int = 20) -> str:
    """Column names for a message: the first ``limit`` of them, each cut short."""
    shown = ", ".join(_clip(n) for n in names[:limit])
    return shown if len(names) <= limit else f"{shown}, ... ({len(names)} columns)"


def _read_header(path: Path, issues: list[DataIssue]) -> tuple[str, str, int]:
    """The header line as text, the file's encoding (pyarrow's name) and the header's length in bytes."""
    line = 1
    try:
        with path.open("rb") as fh:
            raw = fh.readline(MAX_ROW_BYTES + 1)
            while raw in (b"\n", b"\r\n"):  # the parser skips empty lines before the header too
                line += 1
                raw = fh.readline(MAX_ROW_BYTES + 1)
    except OSError as err:
        raise RecordingError(f"{str(path)!r} cannot be read: {err.strerror}") from err
    if len(raw) > MAX_ROW_BYTES:
        raise RecordingError(
            f"{str(path)!r}, line {line}: the header is longer than {MAX_ROW_BYTES >> 20} MiB; "
            "this is not a CSV header pocli can read (check the file is the run's CSV)"
        )
    for bom, enc in _BOMS:
        if raw.startswith(bom):
            if enc == "utf8":
                raw = raw[len(bom) :]
                break
            try:
                with path.open("r", encoding=enc, newline="") as fh:
                    text = fh.readline(MAX_ROW_BYTES)
            except (UnicodeDecodeError, OSError) as err:
                raise RecordingError(f"{str(path)!r}, line 1: not readable as {enc.upper()} text ({err})") from err
            return text, enc, len(text.encode(enc))
    try:
        return raw.decode("utf-8"), "utf8", len(raw)
    except UnicodeDecodeError as err:
        byte = raw[err.start]
        issues.append(
            DataIssue(
                "encoding_fallback",
                f"the header is not UTF-8 (byte 0x{byte:02x} at byte offset {err.start} of line {line}); pocli read "
                "the file as Latin-1 (ISO-8859-1): check the column names, or save the file as UTF-8",
                "",
                1,
            )
        )
        return raw.decode("latin-1"), "latin1", len(raw)


def _header_names(header: str, delim: str) -> list[str]:
    """Column names of the header line, split as the CSV parser will (quotes honoured)."""
    import csv

    try:
        return next(csv.reader([header.rstrip("\r\n")], delimiter=delim), [])
    except csv.Error:
        return header.rstrip("\r\n").split(delim)


def _wanted_columns(path: Path, names: list[str], options: ReadOptions) -> list[str]:
    """The columns to read from a header wider than MAX_COLUMNS: the time column and those wanted."""
    if options.wanted is None:
        raise RecordingError(
            f"{str(path)!r} has {len(names)} columns, more than the {MAX_COLUMNS} pocli reads without being told "
            "which it needs; name the signals in a network file or with --port"
        )
    ti = _find_time_column(path, names, options)
    wanted = set(options.wanted)
    keep = [n for i, n in enumerate(names) if i == ti or n in wanted]
    if len(keep) < 2:
        raise RecordingError(
            f"{str(path)!r} has {len(names)} columns but none of the signals asked for "
            f"({', '.join(_clip(w) for w in list(options.wanted)[:5])}); check the column names"
        )
    return keep


def _longest_line(path: Path) -> tuple[int, int]:
    """``(length in bytes, 1-based line number)`` of the file's longest physical line, in bounded memory."""
    best, best_line, line, carry = 0, 1, 1, 0
    with path.open("rb") as fh:
        while chunk := fh.read(16 << 20):
            nl = np.flatnonzero(np.frombuffer(chunk, dtype=np.uint8) == 10)
            if nl.size == 0:
                carry += len(chunk)
                continue
            lengths = np.diff(nl, prepend=-1)
            lengths[0] += carry
            i = int(np.argmax(lengths))
            if int(lengths[i]) > best:
                best, best_line = int(lengths[i]), line + i
            line += int(nl.size)
            carry = len(chunk) - 1 - int(nl[-1])
    if carry > best:
        best, best_line = carry, line
    return best, best_line


def _locate(path: Path, delim: str, encoding: str, ncols: int) -> str:
    """Where the first malformed row is (``"line N: ..."``), found with the csv module; "" if not found."""
    import csv

    py_enc = {"utf8": "utf-8", "latin1": "latin-1"}.get(encoding, encoding)
    limit = csv.field_size_limit()
    csv.field_size_limit(MAX_ROW_BYTES)
    line = 1
    try:
        with path.open("r", encoding=py_enc, errors="replace", newline="") as fh:
            reader = csv.reader(fh, delimiter=delim)
            for row in reader:
                line = reader.line_num
                if row and len(row) != ncols and line > 1:
                    return f"line {line} has {len(row)} fields where the header has {ncols}"
    except csv.Error as err:
        return f"line {line + 1}: {err}"  # e.g. a field over the size limit
    except (OSError, UnicodeError):
        return ""
    finally:
        csv.field_size_limit(limit)
    return ""


def _parse(
    path: Path,
    delim: str,
    encoding: str,
    block: int,
    include: list[str] | None,
    ncols: int,
    column_names: list[str] | None = None,
) -> Any:
    """The file as a pyarrow Table; a row longer than the block is retried once with a block that holds it."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    for attempt in range(2):
        try:
            return pacsv.read_csv(
                path,
                read_options=pacsv.ReadOptions(block_size=block, encoding=encoding, column_names=column_names),
                parse_options=pacsv.ParseOptions(delimiter=delim),
                convert_options=pacsv.ConvertOptions(strings_can_be_null=True, include_columns=include),
            )
        except pa.ArrowInvalid as err:
            text = str(err)
            if "straddl" in text and attempt == 0:
                longest, line = _longest_line(path)
                if longest > MAX_ROW_BYTES:
                    raise RecordingError(
                        f"{str(path)!r}, line {line}: the row is {longest / (1 << 20):.1f} MiB long, over the "
                        f"{MAX_ROW_BYTES >> 20} MiB pocli reads as one row; split the cell or drop the column"
                    ) from err
                block = max(block, 2 * longest + 4096)
                continue
            reason = _clip(text.splitlines()[0] if text else "unknown error", 200)
            where = _locate(path, delim, encoding, ncols)
            if where:
                raise RecordingError(
                    f"{str(path)!r} is not a well-formed CSV file: {where}; fix that row ({reason})"
                ) from err
            raise RecordingError(f"{str(path)!r} is not a well-formed CSV file: {reason}") from err
        except (pa.ArrowException, UnicodeDecodeError, LookupError) as err:
            raise RecordingError(f"{str(path)!r} is not a well-formed CSV file: {_clip(str(err), 200)}") from err
        except OSError as err:
            raise RecordingError(f"{str(path)!r} cannot be read: {err.strerror or err}") from err
    raise RecordingError(f"{str(path)!r}: a row is longer than the block pocli read it in; check the quoting")


class _PlainTable:
    """The columns of a small plain CSV as pyarrow would type them: int64 or float64 numpy arrays."""

    def __init__(self, names: list[str], columns: list[npt.NDArray[Any]]) -> None:
        self.column_names = names
        self.num_rows = int(columns[0].shape[0])
        self._columns = columns

    def column(self, i: int) -> npt.NDArray[Any]:
        return self._columns[i]


def _plain_table(path: Path, header: str, encoding: str, delim: str, names: list[str]) -> _PlainTable | None:
    """A file of at most PLAIN_MAX_BYTES of plain numbers, parsed without pyarrow; ``None`` for any other file.

    Plain: ASCII, one header line, no quotes, no blank line, every row with every cell, each cell a
    decimal number (``-12``, ``0.5``, ``1e-3``, ``-2.5E+07``; no sign +, no empty cell, no NaN).
    pyarrow types such a column int64 when no cell has a ``.`` or an exponent, else float64, and
    both parse a number to the nearest float64 as Python's ``float`` does (a property test compares
    the two), so the values are the same; anything else is read by pyarrow.
    """
    if encoding != "utf8" or not names or "" in names or len(names) > MAX_COLUMNS or not header.endswith("\n"):
        return None
    try:
        if path.stat().st_size > PLAIN_MAX_BYTES:
            return None
        data = path.read_bytes()
    except OSError:
        return None  # _parse says why
    head = header.encode()
    body = data[len(head) :]
    if not data.startswith(head) or not data.isascii() or b'"' in head or not body:
        return None
    if body.translate(None, b"0123456789.eE+-\n" + delim.encode()):
        return None
    text = body.decode("ascii")
    text = text[:-1] if text.endswith("\n") else text
    lines = text.split("\n")
    k = len(names)
    if any(line.count(delim) != k - 1 for line in lines):
        return None
    cells = text.replace("\n", delim).split(delim)
    # The shape of a cell (digits as 0) is what the grammar checks; a file has a few dozen shapes.
    shapes = text.translate(_TO_ZERO).replace("\n", delim).split(delim)
    import re

    cell = re.compile(_PLAIN_CELL)
    if not all(cell.fullmatch(s) for s in set(shapes)):
        return None
    n = len(lines)
    floats = np.fromiter(map(float, cells), np.float64, count=n * k).reshape(n, k)
    columns: list[npt.NDArray[Any]] = []
    for j in range(k):
        kinds = set(shapes[j::k])
        if any("." in s or "e" in s or "E" in s for s in kinds):
            columns.append(np.ascontiguousarray(floats[:, j]))
        elif any(len(s) > 18 + s.startswith("-") for s in kinds):
            return None  # an integer int64 may not hold: pyarrow decides its type
        else:
            columns.append(np.fromiter(map(int, cells[j::k]), np.int64, count=n))
    return _PlainTable(names, columns)


def read_csv(path: Path, options: ReadOptions) -> Recording:
    """Read a CSV/TSV run into a :class:`Recording` (SI units, int64 ns clocks).

    The header is read first, in bytes: UTF-8 (with or without a byte-order
    mark), UTF-16/32 with a byte-order mark, and otherwise Latin-1 with an
    ``encoding_fallback`` issue. Rows of any length up to ``MAX_ROW_BYTES`` are
    read; a header of more than ``MAX_COLUMNS`` columns is read only for the
    columns the caller wants (``options.wanted``). Every failure is one
    :class:`~pocli.errors.RecordingError` naming the file and, where it has one,
    the line and column.
    """
    issues: list[DataIssue] = []
    header, encoding, header_bytes = _read_header(path, issues)
    if not header.strip():
        raise RecordingError(f"{str(path)!r} is empty; expected a header line and data rows")
    delim = _delimiter(path, header)
    header_names = _header_names(header, delim)
    given: list[str] | None = None
    if options.columns is not None:  # a headerless file: the first line is data
        given = list(options.columns)
        if len(header_names) != len(given):
            raise RecordingError(
                f"{str(path)!r}: its first line has {len(header_names)} fields, but [recording] columns names "
                f"{len(given)}; name one column per field (or drop columns if the file has a header)"
            )
        header_names = given
    include: list[str] | None = None
    if len(header_names) > MAX_COLUMNS:
        include = _wanted_columns(path, header_names, options)
    block = max(DEFAULT_BLOCK_BYTES, 2 * header_bytes + 4096)
    plain = include is None and given is None
    table: Any = _plain_table(path, header, encoding, delim, header_names) if plain else None
    if table is None:
        table = _parse(path, delim, encoding, block, include, len(header_names), given)
    try:
        names = [str(n) for n in table.column_names]
    except UnicodeDecodeError as err:  # a quoted header name running into later lines
        raise RecordingError(
            f"{str(path)!r}: the column names are not {encoding} text (byte offset {err.start} of a name); "
            "check the header line and its quotes"
        ) from err
    metadata: dict[str, str] = {"format": "csv"}
    if encoding != "utf8":
        metadata["encoding"] = encoding
    return table_recording(
        table, path, options, header_names if include is not None else names, metadata=metadata, issues=issues
    )


def table_recording(
    table: Any,
    path: Path,
    options: ReadOptions,
    every: list[str] | None = None,
    *,
    metadata: dict[str, str] | None = None,
    issues: list[DataIssue] | None = None,
) -> Recording:
    """A :class:`Recording` from a pyarrow Table of columns: one time column and numeric value columns.

    What :func:`read_csv` does once the file is parsed, and what
    :meth:`pocli.recording.Recording.from_frame` does with a DataFrame, so both
    give the same signals from the same numbers: the time column and its unit
    (declared, from the name's suffix, else inferred and reported), units from
    suffixes or ``options.units``, cleaning (sorted, duplicates, gaps,
    non-finite cells) reported as issues. ``path`` names the source in messages
    (a text cell's line is looked up in it when it is a file); ``every`` is the
    full list of column names when ``table`` holds only some; ``metadata`` is
    extended with ``time_column``, ``time_unit`` and ``time_unit_source``.
    """
    issues = [] if issues is None else issues
    names = [str(n) for n in table.column_names]
    every = names if every is None else every
    if len(set(every)) != len(every):
        dup = sorted(n for n, c in Counter(every).items() if c > 1)
        shown = ", ".join(_clip(d) for d in dup[:5])
        raise RecordingError(f"{str(path)!r} repeats the column name(s) {shown}; rename them")
    if table.num_rows == 0:
        raise RecordingError(f"{str(path)!r} has a header but no data rows")
    ti = _find_time_column(path, names, options)
    if ti < 0:
        return _rate_recording(path, table, names, options, issues, metadata)
    tname = names[ti]
    tcol = table.column(ti)
    int_t = _integer_time(tcol)
    exact_t = int_t[0] if int_t is not None else None
    headerless = options.columns is not None
    raw_t = exact_t.astype(np.float64) if exact_t is not None else _numeric(path, tname, ti, tcol, headerless)
    if int_t is not None and int_t[1] is not None:
        raw_t[int_t[1]] = np.nan

    metadata = {"format": "csv", **(metadata or {}), "time_column": tname}
    tunit, how = time_unit_of(tname, tname, options, raw_t, issues)
    metadata["time_unit"] = tunit
    metadata["time_unit_source"] = how

    t_ns, rows, identity, t0 = clean_time(str(path), tname, raw_t, exact_t, tunit, issues)

    signals = _value_signals(path, table, names, ti, options, t_ns, rows, identity, t0, issues)
    topics, sources = table_topics("csv", int(table.num_rows), signals, tname)
    return Recording(str(path), signals, issues, metadata, t0, topics, sources)


def _value_signals(
    path: Path,
    table: Any,
    names: list[str],
    ti: int,
    options: ReadOptions,
    t_ns: npt.NDArray[np.int64],
    rows: npt.NDArray[np.intp],
    identity: bool,
    t0: int,
    issues: list[DataIssue],
) -> dict[str, Signal]:
    """The value columns as signals on the clock ``t_ns`` (rows ``rows`` of the file, unless ``identity``)."""
    signals: dict[str, Signal] = {}
    for ci, name in enumerate(names):
        if ci == ti:
            continue
        raw = _numeric(path, name, ci, table.column(ci), options.columns is not None)
        unit: Unit | None
        if name in options.units:
            unit = parse_unit(options.units[name], f"unit of column {name!r}")
        else:
            _, unit = split_suffix(name)
        signals[name] = column_signal(name, raw, unit, rows, identity, t_ns, t0, issues)
    if not signals:
        raise RecordingError(f"{str(path)!r} has only a time column; add value columns")
    return signals


def _rate_recording(
    path: Path,
    table: Any,
    names: list[str],
    options: ReadOptions,
    issues: list[DataIssue],
    metadata: dict[str, str] | None,
) -> Recording:
    """A file without a time column, on the clock ``k / rate_hz`` (a ``clock_assumed`` issue)."""
    assert options.rate_hz is not None
    n = int(table.num_rows)
    t_ns, assumed = rate_clock(str(path), n, options.rate_hz)
    issues.append(assumed)
    metadata = {
        "format": "csv",
        **(metadata or {}),
        "time_column": "",
        "time_unit": "s",
        "time_unit_source": f"assumed (rate_hz = {options.rate_hz:g})",
    }
    rows = np.arange(n)
    signals = _value_signals(path, table, names, -1, options, t_ns, rows, True, 0, issues)
    topics, sources = table_topics("csv", n, signals, f"rate_hz = {options.rate_hz:g}")
    return Recording(str(path), signals, issues, metadata, 0, topics, sources)
