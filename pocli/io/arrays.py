"""NumPy ``.npy`` and ``.npz`` readers.

A ``.npz`` is a table whose columns are its arrays: ``np.savez("run.npz", t=t,
q=q, tau=tau)`` gives the signals ``t`` (time), ``q`` and ``tau`` (2-D arrays:
one axis per column, ``q[3]`` one of them). A ``.npy`` holds one array: a
structured array is a table of its fields; a plain 1-D or 2-D array needs its
column names (``[recording] columns = ["t", "x", "f"]``).

Nothing is unpickled: every array is read with ``allow_pickle=False``, and an
array of Python objects is refused. Each array's header (dtype, shape) is read
first and checked against :data:`~pocli.io.table.MAX_TABLE_BYTES` and against
the bytes the file holds, so a declared ``(10**12, 7)`` array allocates
nothing.
"""

from __future__ import annotations

import functools
import os
import tokenize
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from pocli.errors import RecordingError, UsageError
from pocli.io import ReadOptions
from pocli.io.table import DEFLATE_RATIO, Column, check_ratio, check_size, table_recording
from pocli.recording import Recording

__all__ = ["read_npy", "read_npz"]

# numpy parses an .npy header as a Python literal: a damaged one raises the parser's errors too.
_READ_ERRORS = (
    ValueError,
    OSError,
    EOFError,
    zipfile.BadZipFile,
    zlib.error,
    NotImplementedError,
    KeyError,
    SyntaxError,
    tokenize.TokenError,
    TypeError,
    OverflowError,
    RecursionError,
)


def _header(source: str, what: str, fh: IO[bytes]) -> tuple[tuple[int, ...], bool, np.dtype[Any]]:
    """``(shape, fortran_order, dtype)`` from an ``.npy`` header, without reading the data."""
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(fh)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = fmt.read_array_header_2_0(fh)
        else:
            raise ValueError(f"unknown .npy format version {version}")
    except _READ_ERRORS as err:
        raise RecordingError(f"{source!r}: {what} is not a readable .npy array ({_first(err)}); re-save it") from err
    if dtype.hasobject:
        raise RecordingError(
            f"{source!r}: {what} holds Python objects, which pocli does not unpickle (they can run code); "
            "save the numbers as a numeric array (e.g. np.asarray(x, dtype=float))"
        )
    return tuple(int(s) for s in shape), bool(fortran), dtype


def _first(err: BaseException) -> str:
    text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return text[:160]


def _field(whole: Callable[[], np.ndarray[Any, Any]], name: str) -> np.ndarray[Any, Any]:
    return np.asarray(whole()[name])


def _part(whole: Callable[[], np.ndarray[Any, Any]], k: int) -> np.ndarray[Any, Any]:
    return np.asarray(whole()[:, k])


def _columns_of(
    source: str,
    what: str,
    name: str | None,
    shape: tuple[int, ...],
    dtype: np.dtype[Any],
    load: Callable[[], np.ndarray[Any, Any]],
    options: ReadOptions,
) -> list[Column]:
    """The table columns of one array: its fields (structured), its named columns, or itself."""
    check_size(source, name or what, shape, dtype.itemsize)
    cache: list[np.ndarray[Any, Any]] = []

    def whole() -> np.ndarray[Any, Any]:
        if not cache:
            cache.append(load())
        return cache[0]

    if dtype.names:
        if len(shape) != 1:
            raise RecordingError(
                f"{source!r}: {what} is a structured array of shape {shape}; a table is one row per sample "
                "(save a 1-D structured array)"
            )
        out = []
        for field in dtype.names:
            sub = dtype.fields[field][0] if dtype.fields else dtype
            base, tail = sub.base, tuple(int(s) for s in sub.shape)
            fname = field if name is None else f"{name}.{field}"
            out.append(Column(fname, (shape[0], *tail), base, functools.partial(_field, whole, field)))
        return out
    if name is not None:  # an .npz member
        return [Column(name, shape, dtype, whole)]
    if options.columns is None:
        raise RecordingError(
            f"{source!r} holds one {dtype} array of shape {shape} without column names; name its columns in "
            '[recording] columns = ["t", "x", "f"] (or save a structured array or an .npz)'
        )
    width = 1 if len(shape) == 1 else (shape[1] if len(shape) == 2 else -1)
    if width != len(options.columns):
        raise RecordingError(
            f"{source!r} holds an array of shape {shape}, but [recording] columns names {len(options.columns)} "
            f"columns; name one per column of the array"
        )
    if len(shape) == 1:
        return [Column(options.columns[0], shape, dtype, whole)]
    return [
        Column(col, (shape[0],), dtype, functools.partial(_part, whole, k)) for k, col in enumerate(options.columns)
    ]


def _nbytes(shape: tuple[int, ...], dtype: np.dtype[Any]) -> int:
    total = dtype.itemsize
    for s in shape:
        total *= s
    return total


def _data_check(source: str, what: str, shape: tuple[int, ...], dtype: np.dtype[Any], have: int) -> None:
    need = _nbytes(shape, dtype)
    if have < need:
        raise RecordingError(
            f"{source!r}: {what} declares {shape} {dtype} values ({need} bytes) but holds only {have} bytes; "
            "the file is cut short or damaged: re-save it"
        )


def read_npy(path: Path, options: ReadOptions) -> Recording:
    """Read a ``.npy`` array as a table (see the module docstring)."""
    source = str(path)
    try:
        fh = path.open("rb")
    except OSError as err:
        raise RecordingError(f"{source!r} cannot be read: {err.strerror}") from err
    with fh:
        shape, _, dtype = _header(source, "the file", fh)
        start = fh.tell()
        _data_check(source, "the array", shape, dtype, os.fstat(fh.fileno()).st_size - start)

    def load() -> np.ndarray[Any, Any]:
        try:
            with path.open("rb") as f:
                return np.asarray(np.lib.format.read_array(f, allow_pickle=False))
        except _READ_ERRORS as err:
            raise RecordingError(f"{source!r} is not a readable .npy array ({_first(err)}); re-save it") from err

    columns = _columns_of(source, "the array", None, shape, dtype, load, options)
    return table_recording(source, "npy", columns, options)


def read_npz(path: Path, options: ReadOptions) -> Recording:
    """Read a ``.npz`` archive as a table whose columns are its arrays."""
    source = str(path)
    if options.columns is not None:
        raise UsageError(
            f"[recording] columns names the columns of a headerless CSV or of one .npy array; {source!r} is an "
            ".npz whose arrays have their names: drop columns"
        )
    try:
        archive = zipfile.ZipFile(path)
    except _READ_ERRORS as err:
        raise RecordingError(f"{source!r} is not a readable .npz (zip) archive ({_first(err)}); re-save it") from err
    with archive:
        columns: list[Column] = []
        for info in archive.infolist():
            if info.is_dir():
                continue
            if not info.filename.endswith(".npy"):
                raise RecordingError(
                    f"{source!r} holds {info.filename!r}, which is not a .npy array; an .npz holds only arrays "
                    "(np.savez)"
                )
            name = info.filename[: -len(".npy")]
            what = f"the array {name!r}"
            try:
                with archive.open(info) as fh:
                    shape, _, dtype = _header(source, what, fh)
                    header_bytes = fh.tell()
            except _READ_ERRORS as err:
                raise RecordingError(f"{source!r}: {what} cannot be read ({_first(err)}); re-save it") from err
            # A member's stated size bounds what it can hold; its data are read no further than its header says.
            _data_check(source, what, shape, dtype, info.file_size - header_bytes)
            check_size(source, name, shape, dtype.itemsize)
            check_ratio(source, name, _nbytes(shape, dtype), info.compress_size, DEFLATE_RATIO)

            def load(info: zipfile.ZipInfo = info, what: str = what) -> np.ndarray[Any, Any]:
                try:
                    with zipfile.ZipFile(path) as z, z.open(info) as f:
                        return np.asarray(np.lib.format.read_array(f, allow_pickle=False))
                except _READ_ERRORS as err:
                    raise RecordingError(f"{source!r}: {what} cannot be read ({_first(err)}); re-save it") from err

            columns.extend(_columns_of(source, what, name, shape, dtype, load, options))
    return table_recording(source, "npz", columns, options)
