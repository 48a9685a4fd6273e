"""The one path from a table of numeric columns to a :class:`~pocli.recording.Recording`.

A table is columns of equal length: a CSV, a ``.npy`` array, the arrays of an
``.npz``, a Parquet or Feather file, the datasets of an HDF5 file. A column is
1-D (one value per row) or 2-D (one row per sample, one axis per column of the
array: ALOHA's ``/observations/qpos``, LeRobot's ``observation.state``). Every
table reader only lists its columns (:class:`Column`: name, shape, dtype, and
how to load it) and calls :func:`table_recording`, which

1. finds the time column (declared, or by name as for CSV) or builds the clock
   from ``rate_hz`` (a ``clock_assumed`` issue says so);
2. converts time to int64 ns exactly as the CSV reader does (the same
   :func:`time_to_ns`, unit rules and ``clean_clock``), so the same numbers in
   any table format give the same figures bit for bit;
3. loads only the wanted columns (message paths: ``qpos`` = every axis,
   ``qpos[3]`` = one) and turns them into float64 SI signals, dropping
   non-finite samples with a ``non_finite_values`` issue;
4. describes every column in ``Recording.topics`` (one :class:`TopicInfo`
   each, with its dtype and shape) and each signal's origin in
   ``signal_sources``, so ``pocli inspect`` lists them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from pocli.errors import RecordingError, UsageError
from pocli.io import ReadOptions
from pocli.io.compression import BOMB_BYTES, BOMB_RATIO
from pocli.io.msgpath import near_matches, split_topic
from pocli.recording import MAX_LOCATIONS, DataIssue, Recording, Signal, SignalSource, TopicInfo, clean_clock, median
from pocli.units import Unit, parse_unit, split_suffix

__all__ = [
    "DEFLATE_RATIO",
    "MAX_TABLE_BYTES",
    "PRECISION_LOSS_NS",
    "TIME_NAMES",
    "TIME_UNITS",
    "Column",
    "check_ratio",
    "check_size",
    "find_time_name",
    "infer_time_unit",
    "precision_loss",
    "rate_clock",
    "table_recording",
    "table_topics",
    "time_to_ns",
]

# Stems (after any unit suffix) that name a time column.
TIME_NAMES = ("t", "time", "timestamp", "stamp", "time_stamp", "sec", "seconds")
TIME_UNITS = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}
_INT64_NS = 9.2e18  # just under 2**63 ns
# A float time column whose spacing (ulp) at its largest value exceeds this many ns cannot hold pocli's
# int64 ns clock: time_precision_loss.
PRECISION_LOSS_NS = 1.0
# The most bytes a table reader loads for one column (its declared shape times its item size): a file
# declaring more is refused before anything is allocated. The float64 copy is at most 8/itemsize of this.
MAX_TABLE_BYTES = 1 << 30

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
AnyArray = npt.NDArray[np.generic]


@dataclass(frozen=True)
class Column:
    """One column of a table, before it is loaded.

    Parameters
    ----------
    name
        Its name: a CSV header cell, an ``.npz`` key, a Parquet column, an
        HDF5 dataset path (``/observations/qpos``).
    shape, dtype
        As the file declares them (``(n,)`` or ``(n, d)``; other shapes are
        listed in ``topics`` but give no signal).
    load
        Returns the values (a numpy array of ``shape``); called only for the
        columns a read needs.
    axes
        Axis labels of a 2-D column, when the file names them.
    unit
        The time unit the file's type states (an Arrow timestamp), ``""`` if none.
    stored
        Bytes the file stores for it (compressed), when known; checked by
        :func:`check_ratio` against what it would expand to.
    kind
        Its type as the file names it, when numpy's dtype does not say
        (``string``, ``external link``); shown instead of the dtype.
    note
        Why the column gives no signal even though its shape fits (e.g. an
        HDF5 virtual dataset); ``""`` if it can be read.
    """

    name: str
    shape: tuple[int, ...]
    dtype: np.dtype[np.generic]
    load: Callable[[], AnyArray]
    axes: tuple[str, ...] = ()
    unit: str = ""
    note: str = ""
    stored: int = -1
    kind: str = ""

    @property
    def numeric(self) -> bool:
        """Integers or floats (booleans, text, objects and complex numbers have no force or velocity)."""
        return self.dtype.kind in "iuf"

    @property
    def readable(self) -> bool:
        width_ok = len(self.shape) == 1 or (len(self.shape) == 2 and self.shape[1] > 0)
        return self.numeric and width_ok and not self.note

    def describe(self) -> str:
        """``float64`` or ``float64[14]`` (a 2-D column), ``uint8[480,640,3]``: its type for ``inspect``."""
        if self.kind:
            return self.kind
        tail = self.shape[1:]
        return str(self.dtype) + (f"[{','.join(str(s) for s in tail)}]" if tail else "")


def find_time_name(names: Sequence[str]) -> str | None:
    """The first name whose stem (after a unit suffix) or whole text is one of :data:`TIME_NAMES`.

    An HDF5 dataset path counts by its last part (``/observations/timestamp``).
    """
    for name in names:
        base = name.rsplit("/", 1)[-1]
        stem, _ = split_suffix(base)
        if stem.strip().lower() in TIME_NAMES or base.strip().lower() in TIME_NAMES:
            return name
    return None


def infer_time_unit(raw: FloatArray) -> tuple[str, str]:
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
    step = float(median(steps)) if steps.size else 0.0
    if integral and step >= 1e5:
        return "ns", f"integer values with a median step of {step:.6g}"
    if integral and step >= 100:
        return "us", f"integer values with a median step of {step:.6g}"
    if integral and step >= 1:
        return "ms", f"integer values with a median step of {step:.6g}"
    return "s", f"median step {step:.6g}"


def time_to_ns(source: str, raw: FloatArray, exact: IntArray | None, unit: str) -> IntArray:
    """Time in int64 ns; an integer column is scaled in integers (epoch ns exceed float64's 53 bits).

    A time beyond int64 nanoseconds (about 292 years either side of zero) is an error, not a wrapped value.
    """
    scale = TIME_UNITS[unit]
    if raw.size:
        top = max(abs(float(raw.min())), abs(float(raw.max())))
        if not top * scale < _INT64_NS:
            raise RecordingError(
                f"{source!r}: the time column holds {top:.6g} {unit}, beyond what int64 nanoseconds hold "
                f"(about 9.2e18 ns); check its unit (--time-unit) or the values"
            )
    if exact is not None:
        return exact * np.int64(scale)
    return np.rint(raw * scale).astype(np.int64)


def precision_loss(name: str, unit: str, t_ns: IntArray) -> DataIssue | None:
    """``time_precision_loss`` when a float time column cannot resolve 1 ns at its largest value.

    A float64 holds 53 bits: at 1.7e9 s (a Unix epoch in seconds) its spacing is
    238 ns, at 1.7e18 ns 256 ns; the times read are rounded to that, and so is
    every ``dt`` of eq. (3). An integer column is kept exact instead.
    """
    scale = TIME_UNITS[unit]
    top = max(abs(int(t_ns.min())), abs(int(t_ns.max())))
    ulp_ns = float(np.spacing(top / scale)) * scale
    if not ulp_ns > PRECISION_LOSS_NS:
        return None
    steps = np.diff(np.sort(t_ns))
    steps = steps[steps > 0]
    step_ns = float(np.median(steps)) if steps.size else 0.0
    share = f", {100.0 * ulp_ns / step_ns:.2g}% of the median step of {step_ns * 1e-9:.6g} s" if step_ns else ""
    return DataIssue(
        "time_precision_loss",
        f"time column {name!r} holds floating-point values up to {top / scale:.6g} {unit}, where a float64 "
        f"resolves only {ulp_ns:.3g} ns{share}: every time (and step) is rounded to that; write the time as "
        "integer nanoseconds (a t_ns column) to keep it exact",
        name,
        1,
    )


def time_unit_of(
    tname: str,
    suffix_name: str,
    options: ReadOptions,
    raw_t: FloatArray,
    issues: list[DataIssue],
    typed_unit: str | None = None,
) -> tuple[str, str]:
    """The unit of a time column and how it was chosen: declared, from the name's suffix, the type, or inferred.

    ``suffix_name`` is the part of the name whose suffix (``t_ms``) counts;
    ``typed_unit`` the unit a typed column carries (Arrow timestamps). An
    inferred unit is reported as a ``time_unit_inferred`` issue.
    """
    _, t_suffix = split_suffix(suffix_name)
    if options.time_unit is not None:
        if options.time_unit not in TIME_UNITS:
            raise UsageError(f"time unit {options.time_unit!r} is not one of s, ms, us, ns")
        return options.time_unit, "declared"
    if tname in options.units:
        tunit = options.units[tname]
        if tunit not in TIME_UNITS:
            raise UsageError(f"time unit {tunit!r} of column {tname!r} is not one of s, ms, us, ns")
        return tunit, "declared"
    if t_suffix is not None and t_suffix.quantity == "time":
        return t_suffix.name, f"from the column name {tname!r}"
    if typed_unit in TIME_UNITS:
        assert typed_unit is not None
        return typed_unit, f"from the type of column {tname!r}"
    tunit, reason = infer_time_unit(raw_t)
    issues.append(
        DataIssue(
            "time_unit_inferred",
            f"time column {tname!r} read as {tunit}: {reason}; "
            "declare it with --time-unit or a suffix such as t_ms if that is wrong",
            tname,
        )
    )
    return tunit, f"inferred ({reason})"


def clean_time(
    source: str, tname: str, raw_t: FloatArray, exact_t: IntArray | None, tunit: str, issues: list[DataIssue]
) -> tuple[IntArray, npt.NDArray[np.intp], bool, int]:
    """A time column as the run's clock: ``(t_ns, rows, identity, t0)``, its problems appended to ``issues``.

    Rows without a finite time are dropped (``non_finite_values``), the times
    converted to int64 ns (``exact_t`` when the column holds integers), and
    the clock ordered by :func:`pocli.recording.clean_clock`; issue rows refer
    to the rows of the file. ``rows`` are the file rows kept, in time order;
    ``identity`` is true when that is every row, in file order.
    """
    bad_t = ~np.isfinite(raw_t)
    any_bad_t = bool(bad_t.any())
    if any_bad_t:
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
    valid_rows = np.flatnonzero(~bad_t) if any_bad_t else np.arange(raw_t.size)
    if any_bad_t:
        t_all = time_to_ns(source, raw_t[valid_rows], exact_t[valid_rows] if exact_t is not None else None, tunit)
    else:
        t_all = time_to_ns(source, raw_t, exact_t, tunit)
    if exact_t is None and t_all.size:
        loss = precision_loss(tname, tunit, t_all)
        if loss is not None:
            issues.append(loss)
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
        raise RecordingError(f"{source!r} has no row with a finite time value")
    return t_ns, rows, identity, t0


def column_signal(
    name: str,
    raw: FloatArray,
    unit: Unit | None,
    rows: npt.NDArray[np.intp],
    identity: bool,
    t_ns: IntArray,
    t0: int,
    issues: list[DataIssue],
    axes: tuple[str, ...] = (),
) -> Signal:
    """One value column (or a 2-D one, its rows the samples) on the clock of :func:`clean_time`, in SI units.

    ``rows`` are the file rows the clock kept (every row, in order, when
    ``identity``). Samples that are not finite (for a 2-D column: a row with
    any axis not finite) are dropped and reported as ``non_finite_values``.
    """
    values = raw if identity else raw[rows]
    if unit is not None and unit.factor != 1.0:
        values = values * unit.factor
    finite = np.isfinite(values) if values.ndim == 1 else np.isfinite(values).all(axis=1)
    sig_t = t_ns
    if not finite.all():
        bad = np.flatnonzero(~finite)
        t_s = (t_ns[bad[:MAX_LOCATIONS]] - t0) * 1e-9
        issues.append(
            DataIssue(
                "non_finite_values",
                f"column {name!r} has {bad.size} NaN, empty or infinite "
                f"{'cells' if values.ndim == 1 else 'rows (an axis or more)'}; "
                "pocli dropped those samples (a port using it holds the previous value)",
                name,
                int(bad.size),
                tuple(int(rows[i]) for i in bad[:MAX_LOCATIONS]),
                tuple(float(x) for x in t_s),
            )
        )
        values = values[finite]
        sig_t = t_ns[finite]
    return Signal(
        name=name,
        t_ns=sig_t,
        values=np.ascontiguousarray(values, dtype=np.float64),
        unit=unit.si if unit is not None else "",
        source_unit=unit.name if unit is not None else "",
        axes=axes,
    )


def rate_clock(source: str, n: int, rate_hz: float) -> tuple[IntArray, DataIssue]:
    """The clock ``t_k = k / rate_hz`` (int64 ns, rounded) of ``n`` rows and the ``clock_assumed`` issue.

    The sample times are assumed, not recorded: a dropped or repeated sample in
    the file shifts every later sample by a step, which no check can see.
    """
    t_ns = np.rint(np.arange(n, dtype=np.float64) * (1e9 / rate_hz)).astype(np.int64)
    if n > 1 and not bool(np.all(np.diff(t_ns) > 0)):
        raise RecordingError(
            f"{source!r}: rate_hz = {rate_hz:g} gives steps under 1 ns, which pocli's int64 ns clock cannot "
            "hold; check the rate"
        )
    issue = DataIssue(
        "clock_assumed",
        f"{source!r} has no time column: pocli assumed a sample every {1.0 / rate_hz:.6g} s "
        f"(rate_hz = {rate_hz:g}) for its {n} rows; a dropped or repeated sample would shift every later one "
        "unseen, so record time if you can",
        "",
        n,
    )
    return t_ns, issue


def _clip(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _listing(names: Sequence[str], limit: int = 20) -> str:
    shown = ", ".join(_clip(n) for n in names[:limit])
    return shown if len(names) <= limit else f"{shown}, ... ({len(names)} columns)"


def _as_float(source: str, col: Column, values: AnyArray) -> FloatArray:
    if values.shape != col.shape:
        raise RecordingError(
            f"{source!r}: column {_clip(col.name)!r} holds {values.shape} values where the file declares "
            f"{col.shape}; the file is inconsistent (re-export it)"
        )
    return np.asarray(values, dtype=np.float64)


def _selection(source: str, columns: Mapping[str, Column], wanted: Sequence[str]) -> dict[str, tuple[str, int | None]]:
    """Each wanted path -> (column, axis or None): ``q`` is the whole column, ``q[3]`` its axis 3."""
    out: dict[str, tuple[str, int | None]] = {}
    for text in wanted:
        split = split_topic(text, columns)
        if split is None and not text.startswith("/"):  # an HDF5 path without its root slash: h5py's "fa" = "/fa"
            split = split_topic("/" + text, columns)
        if split is None:
            near = near_matches(text, columns)
            hint = f"; did you mean {', '.join(repr(c) for c in near)}?" if near else ""
            raise RecordingError(
                f"{source!r} has no column {_clip(text)!r}{hint} columns: {_listing(list(columns))} "
                "(see `pocli inspect`)"
            )
        name, rest = split
        col = columns[name]
        if not col.readable:
            why = col.note or (
                f"it holds {col.describe()} values"
                + (" with no axes" if len(col.shape) == 2 and col.shape[1] == 0 else "")
                + ("" if col.numeric else ", not numbers")
                + (f" with {len(col.shape)} dimensions (a signal has 1 or 2)" if len(col.shape) not in (1, 2) else "")
            )
            raise RecordingError(f"{source!r}: column {_clip(name)!r} gives no signal: {why}; name another column")
        if not rest:
            out[text] = (name, None)
            continue
        index: int | None = None
        if rest.startswith("[") and rest.endswith("]"):
            try:
                index = int(rest[1:-1])
            except ValueError:
                index = None
        if index is None:
            raise RecordingError(
                f"{source!r}: {_clip(text)!r} names column {_clip(name)!r} with {_clip(rest)!r} after it; "
                f"a table column takes only an index, e.g. {_clip(name)}[0]"
            )
        width = col.shape[1] if len(col.shape) == 2 else None
        if width is None:
            raise RecordingError(
                f"{source!r}: column {_clip(name)!r} has one value per row, so it has no element [{index}]; "
                "remove the index"
            )
        if not -width <= index < width:
            raise RecordingError(
                f"{source!r}: index [{index}] of {_clip(text)!r} is outside the {width} axes of column {_clip(name)!r}"
            )
        out[text] = (name, index % width)
    return out


def table_recording(
    source: str,
    fmt: str,
    columns: Sequence[Column],
    options: ReadOptions,
    *,
    issues: Sequence[DataIssue] = (),
    metadata: Mapping[str, str] | None = None,
    skip_other_lengths: bool = False,
) -> Recording:
    """A :class:`Recording` from a table's columns (see the module docstring).

    Parameters
    ----------
    source
        The file as the user named it, for messages.
    fmt
        The format name for ``metadata["format"]`` and ``TopicInfo.encoding``.
    columns
        Every column of the file, in file order.
    options
        ``time_column``, ``time_unit``, ``rate_hz``, ``units`` and ``wanted``
        (message paths: a column name, optionally with ``[k]``).
    issues, metadata
        What the reader found itself, and facts about the whole file.
    skip_other_lengths
        Without wanted paths, leave out (listed in ``topics``, no signal) the
        columns whose length is not the run's: an HDF5 file may hold
        calibration arrays beside its episode. Otherwise, and for any wanted
        column, a different length is an error.

    Raises
    ------
    RecordingError
        If the file has no rows, columns of different lengths, no time column
        (and no ``rate_hz``), or a wanted column that is missing or not numeric.
    """
    all_issues = list(issues)
    by_name: dict[str, Column] = {}
    for col in columns:
        if col.name in by_name:
            raise RecordingError(f"{source!r} repeats the column name {_clip(col.name)!r}; rename one")
        by_name[col.name] = col
    if not by_name:
        raise RecordingError(f"{source!r} holds no columns; expected a time column and value columns")
    rows_of = {c.name: c.shape[0] for c in columns if c.readable}
    lengths = sorted(set(rows_of.values()))
    if not lengths:
        raise RecordingError(
            f"{source!r} holds no numeric column of one or two dimensions (its columns: "
            f"{_listing([f'{c.name} {c.describe()}' for c in columns])}); there is no signal to read"
        )
    rate = options.rate_hz
    tname = options.time_column
    if tname is not None:
        if tname not in by_name:
            raise RecordingError(f"{source!r} has no column {tname!r} for time; columns: {_listing(list(by_name))}")
    else:
        tname = find_time_name([c.name for c in columns if c.readable and len(c.shape) == 1])
    if options.time_column is not None and rate is not None:
        raise RecordingError(
            f"{source!r}: time_column {tname!r} and rate_hz = {rate:g} were both given; keep one "
            "(rate_hz is for files without time)"
        )
    if tname is not None and rate is not None:
        raise RecordingError(
            f"{source!r} has a time column {_clip(tname)!r}, and rate_hz = {rate:g} was given as well; "
            "drop rate_hz (it is for files without time), or rename the column if it is not time"
        )
    if tname is None and rate is None:
        raise RecordingError(
            f"{source!r} has no time column (looked for {', '.join(TIME_NAMES)}, with an optional unit suffix "
            "such as t_ms); name it with [recording] time_column, or give the sampling rate with "
            "[recording] rate_hz = 200 (--rate-hz)"
        )
    metadata_out: dict[str, str] = {"format": fmt, **dict(metadata or {})}
    if tname is not None:
        tcol = by_name[tname]
        if not tcol.readable or len(tcol.shape) != 1:
            raise RecordingError(
                f"{source!r}: the time column {_clip(tname)!r} holds {tcol.describe()} values; "
                "time must be one number per row"
            )
        n = tcol.shape[0]
    wanted = options.wanted
    if wanted is not None:
        selection = _selection(source, by_name, [w for w in wanted if w != tname])
    else:
        selection = {c.name: (c.name, None) for c in columns if c.readable and c.name != tname}
    if tname is None:
        lengths_here = [by_name[name].shape[0] for name, _ in selection.values()] or list(rows_of.values())
        n = max(lengths_here, key=lengths_here.count)
    if n == 0:
        raise RecordingError(f"{source!r} has columns but no rows")
    if wanted is None and skip_other_lengths:
        selection = {k: v for k, v in selection.items() if by_name[v[0]].shape[0] == n}
    for name, _ in selection.values():
        if by_name[name].shape[0] != n:
            against = f"the time column {tname!r}" if tname is not None else "the other columns"
            raise RecordingError(
                f"{source!r}: column {_clip(name)!r} has {by_name[name].shape[0]} rows where {against} "
                f"has {n}; the columns of one table must have one row per sample (trim them to one length)"
            )
    infos = {c.name: TopicInfo(c.name, c.describe(), fmt, count=c.shape[0] if c.shape else 0) for c in columns}

    # ---- the clock: exactly the CSV reader's steps
    if tname is None:
        assert rate is not None
        t_all, assumed = rate_clock(source, n, rate)
        all_issues.append(assumed)
        metadata_out.update(time_column="", time_unit="s", time_unit_source=f"assumed (rate_hz = {rate:g})")
        clock_name = f"rate_hz = {rate:g}"
        t0 = 0
        identity = True
        rows = np.arange(n)
        t_ns = t_all
    else:
        raw_values = by_name[tname].load()
        exact_t: IntArray | None = None
        if raw_values.dtype.kind in "iu":
            if raw_values.dtype.kind == "u" and raw_values.size and int(raw_values.max()) > np.iinfo(np.int64).max:
                raise RecordingError(
                    f"{source!r}: the time column {_clip(tname)!r} holds integers beyond int64; check the values"
                )
            exact_t = np.asarray(raw_values, dtype=np.int64)
            raw_t = exact_t.astype(np.float64)
        else:
            raw_t = _as_float(source, by_name[tname], raw_values)
        del raw_values
        metadata_out["time_column"] = tname
        tunit, how = time_unit_of(
            tname, tname.rsplit("/", 1)[-1], options, raw_t, all_issues, by_name[tname].unit
        )
        metadata_out["time_unit"] = tunit
        metadata_out["time_unit_source"] = how
        clock_name = tname
        t_ns, rows, identity, t0 = clean_time(source, tname, raw_t, exact_t, tunit, all_issues)

    # ---- the signals
    signals: dict[str, Signal] = {}
    sources: dict[str, SignalSource] = {}
    loaded: dict[str, FloatArray] = {}
    for text, (name, axis) in selection.items():
        col = by_name[name]
        if name not in loaded:
            loaded[name] = _as_float(source, col, col.load())
        raw = loaded[name] if axis is None else loaded[name][:, axis]
        unit: Unit | None
        if text in options.units:
            unit = parse_unit(options.units[text], f"unit of column {text!r}")
        elif name in options.units:
            unit = parse_unit(options.units[name], f"unit of column {name!r}")
        else:
            _, unit = split_suffix(name)
        axes = col.axes if axis is None else ()
        signals[text] = column_signal(text, raw, unit, rows, identity, t_ns, t0, all_issues, axes)
        sources[text] = SignalSource(name, clock_name)
    if not signals:
        raise RecordingError(f"{source!r} has only a time column; add value columns")
    for name in {src.topic for src in sources.values()}:
        infos[name] = replace(infos[name], time_sources=(clock_name,))
    return Recording(source, signals, all_issues, metadata_out, t0, infos, sources)


def table_topics(
    fmt: str, n: int, signals: Mapping[str, Signal], clock: str
) -> tuple[dict[str, TopicInfo], dict[str, SignalSource]]:
    """``(topics, signal_sources)`` of a table read whole (CSV): one topic per value column, on ``clock``."""
    infos = {
        name: TopicInfo(
            name, "float64" if s.values.ndim == 1 else f"float64[{s.dim}]", fmt, count=n, time_sources=(clock,)
        )
        for name, s in signals.items()
    }
    return infos, {name: SignalSource(name, clock) for name in signals}


def check_size(source: str, name: str, shape: Sequence[int], itemsize: int, limit: int = MAX_TABLE_BYTES) -> None:
    """Refuse a column whose declared shape needs more than ``limit`` bytes, before anything is allocated."""
    total = itemsize
    for s in shape:
        total *= int(s)
    if total > limit:
        raise RecordingError(
            f"{source!r}: column {_clip(name)!r} declares {tuple(int(s) for s in shape)} values "
            f"({total / (1 << 30):.3g} GiB), more than the {limit / (1 << 30):.3g} GiB pocli loads per column; "
            "the file is damaged, or split the run into shorter files"
        )


# Deflate (zip, HDF5's gzip filter) cannot exceed about 1032:1, so BOMB_RATIO would never fire on it.
DEFLATE_RATIO = 100


def check_ratio(source: str, name: str, declared: int, stored: int, ratio: int = BOMB_RATIO) -> None:
    """Refuse a column that would expand more than ``BOMB_BYTES`` at over ``ratio``:1 from what the file stores.

    The rule of the message logs' chunks (pocli.io.compression): recorded numbers
    do not compress that far, a decompression bomb (or a declared shape no data
    back) does, and a file of 1 MB then never makes pocli allocate more than
    about 200 MB. ``ratio`` is :data:`DEFLATE_RATIO` for deflate-compressed
    containers (``.npz``, HDF5).
    """
    if declared > BOMB_BYTES and declared > ratio * max(stored, 0):
        raise RecordingError(
            f"{source!r}: column {_clip(name)!r} would expand to {declared / (1 << 20):.1f} MiB from "
            f"{max(stored, 0)} stored bytes, a ratio over {ratio}:1 that recorded data do not reach "
            "(a decompression bomb, or a declared shape the file does not hold); check the file"
        )
