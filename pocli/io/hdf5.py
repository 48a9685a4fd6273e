"""HDF5 reader (h5py, the optional extra ``pocli[hdf5]``).

Every dataset is a table column named by its path: ``/observations/qpos`` of
an ALOHA episode is a 2-D dataset, one row per sample and one axis per joint,
so it is one multi-axis signal (``/observations/qpos[0]`` one joint). 1-D and
2-D numeric datasets whose first dimension is the run's rows give signals; the
others (images, scalars, text) are listed in ``Recording.topics`` and never
read. A dataset named like time (``/timestamp``, ``/observations/t``) is the
clock; otherwise ``[recording] rate_hz`` gives one.

Only what the file itself holds is read: external links, soft links, virtual
datasets and datasets stored in external raw files are listed with a note and
not followed (they point at other files); a declared shape larger than
:data:`~pocli.io.table.MAX_TABLE_BYTES` is refused before it is read.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from pocli.errors import RecordingError
from pocli.io import ReadOptions
from pocli.io.msgpath import split_topic
from pocli.io.table import DEFLATE_RATIO, Column, check_ratio, check_size, table_recording
from pocli.recording import DataIssue, Recording

__all__ = ["read_hdf5"]

# A walk deeper than this, or over more objects, is not a recorded run (or loops through hard links).
MAX_DEPTH = 32
MAX_OBJECTS = 100_000


def _first(err: BaseException) -> str:
    text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return text[:160]


def _h5py(source: str) -> Any:
    try:
        import h5py
    except ImportError as err:
        raise RecordingError(
            f"reading the HDF5 file {source!r} needs h5py, which is not installed; install pocli[hdf5] "
            "(pip install 'pocli[hdf5]')"
        ) from err
    return h5py


def _walk(source: str, h5py: Any, root: Any, options: ReadOptions) -> tuple[list[Column], list[DataIssue]]:
    columns: list[Column] = []
    issues: list[DataIssue] = []
    seen = 0
    stack: list[tuple[Any, int]] = [(root, 0)]
    while stack:
        group, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise RecordingError(
                f"{source!r} nests groups more than {MAX_DEPTH} deep (or a group holds itself); "
                "this is not a recorded run pocli reads"
            )
        for key in sorted(group.keys()):
            seen += 1
            if seen > MAX_OBJECTS:
                raise RecordingError(
                    f"{source!r} holds more than {MAX_OBJECTS} objects; this is not a recorded run pocli reads"
                )
            path = f"{group.name.rstrip('/')}/{key}"
            link = group.get(key, getlink=True)
            if isinstance(link, h5py.ExternalLink | h5py.SoftLink):
                where = (
                    f"an external link to {link.filename!r}:{link.path!r}"
                    if isinstance(link, h5py.ExternalLink)
                    else f"a soft link to {link.path!r}"
                )
                note = f"it is {where}, which pocli does not follow; name the dataset it points at"
                kind = "external link" if isinstance(link, h5py.ExternalLink) else "soft link"
                columns.append(Column(path, (), np.dtype(object), lambda: np.empty(0), note=note, kind=kind))
                continue
            obj = group.get(key)
            if isinstance(obj, h5py.Group):
                stack.append((obj, depth + 1))
                continue
            if not isinstance(obj, h5py.Dataset):
                continue
            shape = tuple(int(s) for s in obj.shape) if obj.shape is not None else ()
            dtype = obj.dtype
            note = ""
            if obj.is_virtual:
                note = "it is a virtual dataset (its data live in other files), which pocli does not follow"
            elif obj.external:
                note = "its data are stored in external files, which pocli does not follow"
            columns.append(Column(path, shape, dtype, functools.partial(_load, obj), note=note, stored=_stored(obj)))
    return columns, issues


def _stored(dataset: Any) -> int:
    """Bytes the file allocates for the dataset (0 for chunks never written)."""
    try:
        return int(dataset.id.get_storage_size())
    except (OSError, ValueError, RuntimeError, AttributeError):
        return 0


def _load(dataset: Any) -> np.ndarray[Any, Any]:
    return np.asarray(dataset[()])


def read_hdf5(path: Path, options: ReadOptions) -> Recording:
    """Read an HDF5 file as a table of its datasets (see the module docstring)."""
    source = str(path)
    h5py = _h5py(source)
    try:
        fh = h5py.File(path, "r")
    except (OSError, ValueError) as err:
        raise RecordingError(f"{source!r} is not a readable HDF5 file ({_first(err)}); check the file") from err
    with fh:
        try:
            columns, issues = _walk(source, h5py, fh, options)
        except (OSError, ValueError, KeyError, RuntimeError) as err:
            raise RecordingError(f"{source!r}: the HDF5 structure cannot be read ({_first(err)})") from err
        names = [c.name for c in columns]
        needed = (
            None
            if options.wanted is None
            else {s[0] for w in options.wanted if (s := split_topic(w if w.startswith("/") else "/" + w, names))}
        )
        for c in columns:
            if c.readable and (needed is None or c.name in needed):
                check_size(source, c.name, c.shape, c.dtype.itemsize)
                nbytes = c.dtype.itemsize * int(np.prod(c.shape, dtype=np.float64))
                check_ratio(source, c.name, nbytes, c.stored, DEFLATE_RATIO)
        # the shallowest datasets first, so that /t is the clock rather than /calibration/t
        wrapped = [_guarded(source, c) for c in sorted(columns, key=lambda c: (c.name.count("/"), c.name))]
        return table_recording(source, "hdf5", wrapped, options, issues=issues, skip_other_lengths=True)


def _guarded(source: str, col: Column) -> Column:
    """The column with its load's h5py errors (a filter not available, a damaged chunk) as RecordingError."""
    inner = col.load

    def load() -> np.ndarray[Any, Any]:
        try:
            return inner()
        except (OSError, ValueError, RuntimeError, KeyError) as err:
            raise RecordingError(
                f"{source!r}: the dataset {col.name!r} cannot be read ({_first(err)}); the file is damaged or "
                "uses a compression filter h5py does not have"
            ) from err

    return Column(col.name, col.shape, col.dtype, load, col.axes, col.unit, col.note, col.stored, col.kind)
