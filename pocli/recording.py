"""The in-memory form of a recorded run that every reader produces.

A :class:`Recording` is a set of named :class:`Signal` objects, each with its own
clock (int64 nanoseconds, strictly increasing) and float64 values in SI units,
plus the data-quality :class:`DataIssue` list the reader found while cleaning.
No reader knows about energy; nothing downstream re-reads a file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "ClockAlignment",
    "DataIssue",
    "Recording",
    "Signal",
    "SignalSource",
    "TopicInfo",
    "clean_clock",
    "clock_rows",
    "distinct_count",
    "median",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def median(x: npt.NDArray[Any]) -> np.float64:
    """``np.median(x)`` of a non-empty 1-D array, the same number, without importing ``numpy.ma``.

    np.median imports numpy.ma for a floating-point array (8 ms, a tenth of numpy's own import, at every
    start); this is its algorithm: partition at the middle one or two order statistics and the last (a NaN
    sorts last, and makes the median NaN), then the mean of the middle ones.
    """
    n = x.shape[0]
    if x.ndim == 1 and n:
        held = _majority(x)
        if held is not None:
            return held
    if x.ndim != 1 or n == 0 or x.dtype.kind != "f":
        return np.float64(np.median(x))  # integers, and the edge cases, do not reach numpy.ma
    h = n // 2
    kth = [h - 1, h, n - 1] if n % 2 == 0 else [h, n - 1]
    part = np.partition(x, kth)
    if np.isnan(part[-1]):
        return np.float64(part[-1])
    return np.float64(np.mean(part[h - 1 : h + 1] if n % 2 == 0 else part[h : h + 1]))


def distinct_count(x: npt.NDArray[Any]) -> int:
    """``np.unique(x).size`` of a 1-D array (NaNs count as one value, as there), without importing ``numpy.ma``.

    np.unique imports numpy.ma (8 ms at every start) to check for a masked array; sorting and counting the
    changes gives the same count.
    """
    s = np.sort(x)
    nan = int(np.count_nonzero(np.isnan(s))) if s.dtype.kind == "f" else 0  # NaNs sort last
    s = s[: s.size - nan]
    return (1 + int(np.count_nonzero(s[1:] != s[:-1])) if s.size else 0) + (1 if nan else 0)


def _majority(x: npt.NDArray[Any]) -> np.float64 | None:
    """The median of ``x`` when its middle element fills more than half of it (a steady clock), else ``None``.

    Equal values more than half the array long hold both middle order
    statistics, so ``np.median`` is their mean ``(v + v) / 2 = v``: one
    comparison pass instead of a partition. Not for a float ``0`` (``-0.0``
    and ``0.0`` compare equal but need not give ``np.median``'s sign), a huge
    float (``v + v`` would overflow) or an array holding a NaN.
    """
    if x.dtype.kind not in "iu" and x.dtype != np.float64:
        return None
    v = x[x.shape[0] // 2]
    if x.dtype.kind == "f" and not (v != 0.0 and abs(v) < 1e300):  # also refuses a NaN middle
        return None
    if 2 * int(np.count_nonzero(x == v)) <= x.shape[0]:
        return None
    if x.dtype.kind == "f" and np.isnan(x.max()):
        return None
    return np.float64(v)


@dataclass(frozen=True)
class Signal:
    """One sampled quantity.

    Parameters
    ----------
    name
        The name the network file refers to (a CSV column, a message path).
    t_ns
        Sample times, int64 nanoseconds, strictly increasing.
    values
        float64, shape ``(n,)`` or ``(n, d)`` for a d-axis quantity, in SI units.
    unit
        SI unit of ``values`` after conversion (``"m"``, ``"m/s"``, ``"N"``,
        ``"N*m"``, ``"rad"``, ``"rad/s"``); ``""`` when the source declared none.
    source_unit
        The unit the source stored, before conversion (``"mm"``); ``""`` if none.
    axes
        Axis labels for a d-axis signal (``("x", "y", "z")``, joint names).
    """

    name: str
    t_ns: IntArray
    values: FloatArray
    unit: str = ""
    source_unit: str = ""
    axes: tuple[str, ...] = ()
    _step_ns: float | None = field(default=None, init=False, repr=False, compare=False)

    def median_step_ns(self) -> float:
        """The median of ``np.diff(t_ns)`` in ns (0 with fewer than 2 samples).

        Kept from the reader's clock check (:func:`clock_rows`) when it made
        the signal, so the clock is not differenced again.
        """
        if self.t_ns.shape[0] < 2:
            return 0.0
        step = self._step_ns
        if step is None:
            step = float(median(np.diff(self.t_ns)))
            object.__setattr__(self, "_step_ns", step)
        return step

    def knows_step(self, step_ns: float | None) -> Signal:
        """This signal, told the median step of its clock (what :meth:`median_step_ns` would compute)."""
        if step_ns is not None and self.t_ns.shape[0] >= 2:
            object.__setattr__(self, "_step_ns", float(step_ns))
        return self

    def __post_init__(self) -> None:
        if self.t_ns.dtype != np.int64:
            raise TypeError(f"signal {self.name!r}: t_ns must be int64, got {self.t_ns.dtype}")
        if self.values.dtype != np.float64:
            raise TypeError(f"signal {self.name!r}: values must be float64, got {self.values.dtype}")
        if self.values.shape[0] != self.t_ns.shape[0]:
            raise ValueError(f"signal {self.name!r}: {self.t_ns.shape[0]} times but {self.values.shape[0]} values")

    @property
    def dim(self) -> int:
        """Number of axes (1 for a scalar signal)."""
        return 1 if self.values.ndim == 1 else int(self.values.shape[1])

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


@dataclass(frozen=True)
class DataIssue:
    """A data-quality problem a reader found and how it dealt with it.

    ``code`` is one of ``timestamps_unsorted``, ``timestamps_duplicate``,
    ``non_finite_values``, ``time_gap``, ``time_unit_inferred`` (reader modules
    may add their own, documented in docs/schema.md). ``rows`` are 0-based data
    row (or message) indices and ``times_s`` the matching times, at most a few
    of each (the first ones); ``count`` is the full count.
    """

    code: str
    message: str
    signal: str = ""
    count: int = 0
    rows: tuple[int, ...] = ()
    times_s: tuple[float, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {
            "code": self.code,
            "message": self.message,
            "signal": self.signal,
            "count": self.count,
            "rows": list(self.rows),
            "times_s": list(self.times_s),
        }


@dataclass(frozen=True)
class TopicInfo:
    """What a message log says about one topic (all its channels merged).

    Parameters
    ----------
    topic, msgtype
        Topic name and message type as the file names it.
    encoding
        Message encoding: ``"cdr"`` (ROS 2), ``"ros1"``, ``"json"`` (or what
        the file says, when pocli cannot decode it).
    definition, definition_encoding
        The message definition stored in the file and its format
        (``"ros2msg"``, ``"ros2idl"``, ``"ros1msg"``, ``"jsonschema"``; ``""``
        when the file stores none).
    count
        Messages the file holds for the topic (counted from the records read,
        not from an index).
    channels
        How many channels/connections of the file carry the topic.
    time_sources
        The clocks its messages offer: ``"header"`` (header.stamp) and ``"log"``.
    frame_id
        ``header.frame_id`` of the first message (``""`` if none or not decoded).
    decoder
        How its messages were decoded (``""`` if they were not).
    header_log_offset_s
        Median of log time minus header.stamp (``None`` unless both exist).
    rate_hz
        Message rate, when the container states it (``None`` otherwise).
    """

    topic: str
    msgtype: str
    encoding: str
    definition: str = ""
    definition_encoding: str = ""
    count: int = 0
    channels: int = 1
    time_sources: tuple[str, ...] = ()
    frame_id: str = ""
    decoder: str = ""
    header_log_offset_s: float | None = None
    rate_hz: float | None = None


@dataclass(frozen=True)
class SignalSource:
    """Where a signal of a message log came from: its topic and the clock used."""

    topic: str
    time_source: str


@dataclass(frozen=True)
class ClockAlignment:
    """How one recording's clock was put on the first's: the JSON ``clocks`` entry (docs/schema.md)."""

    recording: str
    path: str
    how: str
    """``"first"`` (the run's clock), ``"declared"``, ``"shared"`` (no offset: one time source) or ``"estimated"``."""
    offset_s: float
    uncertainty_s: float = 0.0
    method: str = ""
    """For an estimate: ``"reference"`` (one quantity at one instant) or ``"round_trip"`` (NTP rule)."""
    correlation: float | None = None
    round_trip_s: float | None = None
    """For a round-trip estimate: the delay there and back, which no clock offset changes."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "recording": self.recording,
            "path": self.path,
            "how": self.how,
            "offset_s": self.offset_s,
            "uncertainty_s": self.uncertainty_s,
            "method": self.method,
            "correlation": self.correlation,
            "round_trip_s": self.round_trip_s,
        }


@dataclass
class Recording:
    """A recorded run: named signals, where they came from, and what was wrong.

    ``t0_ns`` is the time that reports call 0 s (the earliest sample of any
    signal unless the reader sets it). ``metadata`` holds facts about the whole
    file (``format``, ``time_unit``...); message logs describe each topic in
    ``topics`` and the origin of each signal in ``signal_sources``.
    """

    source: str
    signals: dict[str, Signal]
    issues: list[DataIssue] = field(default_factory=list)
    metadata: dict[str, str] = field(default_factory=dict)
    t0_ns: int | None = None
    topics: dict[str, TopicInfo] = field(default_factory=dict)
    signal_sources: dict[str, SignalSource] = field(default_factory=dict)
    clocks: list[ClockAlignment] = field(default_factory=list)
    """A run merged from several logs (:func:`pocli.multilog.read_recordings`): how each clock was aligned."""

    def __post_init__(self) -> None:
        if self.t0_ns is None:
            starts = [int(s.t_ns[0]) for s in self.signals.values() if len(s)]
            self.t0_ns = min(starts) if starts else 0

    @classmethod
    def from_frame(
        cls,
        df: Any,
        time: str | None = None,
        time_unit: str | None = None,
        units: dict[str, str] | None = None,
        source: str = "<DataFrame>",
    ) -> Recording:
        """A recording from a pandas DataFrame, exactly as :func:`pocli.read` makes one from the same CSV.

        >>> rec = pocli.Recording.from_frame(df, time="t", time_unit="ms", units={"v": "mm/s"})  # doctest: +SKIP

        ``time`` is the time column (default: inferred from the names, as for a
        CSV; a datetime column is read in ns), ``time_unit`` its unit (``s``,
        ``ms``, ``us``, ``ns``; default: the name's suffix, else inferred and
        reported), ``units`` a unit per column (``mm/s``, ``deg``...): what a
        network file's ``[recording]`` table says. See
        :func:`pocli.io.frames.recording_from_frame`.
        """
        from pocli.io.frames import recording_from_frame

        return recording_from_frame(df, time, time_unit, units, source)

    @classmethod
    def from_arrays(
        cls,
        t: Any,
        *,
        time_unit: str = "s",
        units: dict[str, str] | None = None,
        source: str = "<arrays>",
        **signals: Any,
    ) -> Recording:
        """A recording from a time array and named arrays: ``Recording.from_arrays(t, v=v, f=f)``.

        A ``(n, d)`` array is one d-axis signal. ``time_unit`` is the unit of
        ``t`` (default s), ``units`` a unit per signal. ``time_unit``, ``units``
        and ``source`` cannot be signal names. See
        :func:`pocli.io.frames.recording_from_arrays`.
        """
        from pocli.io.frames import recording_from_arrays

        return recording_from_arrays(t, signals, time_unit, units, source)

    def __getitem__(self, name: str) -> Signal:
        return self.signals[name]

    def __contains__(self, name: object) -> bool:
        return name in self.signals

    @property
    def names(self) -> list[str]:
        return list(self.signals)

    @property
    def duration_s(self) -> float:
        ends = [int(s.t_ns[-1]) for s in self.signals.values() if len(s)]
        if not ends:
            return 0.0
        return (max(ends) - int(self.t0_ns or 0)) * 1e-9


# How many locations an issue lists before it only counts.
MAX_LOCATIONS = 5
# A gap larger than this many median steps is reported.
GAP_FACTOR = 5.0


def _locations(idx: npt.NDArray[np.intp], t_ns: IntArray, t0_ns: int) -> tuple[tuple[int, ...], tuple[float, ...]]:
    """The first rows of an issue and their times in seconds from ``t0_ns``.

    The times are converted for these rows only, with the same operations the
    whole clock would take (``(t_ns - t0_ns) * 1e-9``), so they are the same floats.
    """
    first = idx[:MAX_LOCATIONS]
    t_s = np.asarray((t_ns[first] - t0_ns) * 1e-9, dtype=np.float64)
    return tuple(int(i) for i in first), tuple(float(x) for x in t_s)


def clean_clock(t_ns: IntArray, name: str, t0_ns: int) -> tuple[npt.NDArray[np.intp], list[DataIssue]]:
    """Order a clock and find its problems, dropping nothing silently.

    Returns the row indices to keep, in time order (a stable sort, so rows with
    equal times keep their file order and the first of each duplicate is kept),
    and one :class:`DataIssue` per kind of problem: rows out of order (sorted),
    duplicate timestamps (later copies dropped), and gaps larger than
    ``GAP_FACTOR`` times the median step (kept, reported).

    A clean clock costs one ``diff``, its minimum and maximum and the median
    step: no copy of the clock and no conversion to seconds (only an issue's
    first rows are converted).
    """
    rows, issues, _ = clock_rows(t_ns, name, t0_ns)
    return (np.arange(t_ns.shape[0]) if rows is None else rows), issues


def clock_rows(
    t_ns: IntArray, name: str, t0_ns: int
) -> tuple[npt.NDArray[np.intp] | None, list[DataIssue], float | None]:
    """:func:`clean_clock` with ``None`` for the rows when every row is kept in order (no index array).

    The third item is the median step of the cleaned clock in ns (``None``
    below 2 samples): ``median(np.diff(t_ns[rows]))``, for
    :meth:`Signal.knows_step`.
    """
    issues: list[DataIssue] = []
    n = t_ns.shape[0]
    rows: npt.NDArray[np.intp] | None = None
    median_step: float | None = None
    if n < 2:
        return rows, issues, median_step
    steps = np.diff(t_ns)
    ts_sorted = t_ns
    lo = steps.min()
    if lo <= 0:
        lo = None  # the steps change below
        back = np.flatnonzero(steps < 0) + 1
        if back.size:
            r, ts = _locations(back, t_ns, t0_ns)
            issues.append(
                DataIssue(
                    "timestamps_unsorted",
                    f"{back.size} rows have a timestamp earlier than the row before; pocli sorted the rows by time",
                    name,
                    int(back.size),
                    r,
                    ts,
                )
            )
            rows = np.argsort(t_ns, kind="stable")
            ts_sorted = t_ns[rows]
            steps = np.diff(ts_sorted)
        dup = np.flatnonzero(steps == 0) + 1
        if dup.size:
            r, ts = _locations(dup if rows is None else rows[dup], t_ns, t0_ns)
            issues.append(
                DataIssue(
                    "timestamps_duplicate",
                    f"{dup.size} rows repeat the timestamp of the row before; pocli kept the first and dropped "
                    "the repeats",
                    name,
                    int(dup.size),
                    r,
                    ts,
                )
            )
            keep = np.ones(n, dtype=bool)
            keep[dup] = False
            rows = np.flatnonzero(keep) if rows is None else rows[keep]
            ts_sorted = ts_sorted[keep]
            steps = np.diff(ts_sorted)
    if ts_sorted.shape[0] >= 2:
        hi = steps.max()
        # One step throughout (a steady clock): that is the median, without a pass to find it.
        median_step = float(hi) if lo is not None and lo == hi else float(median(steps))
        if float(hi) > GAP_FACTOR * median_step:
            gaps = np.flatnonzero(steps > GAP_FACTOR * median_step) + 1
            r, ts = _locations(gaps if rows is None else rows[gaps], t_ns, t0_ns)
            longest = float(hi) * 1e-9
            issues.append(
                DataIssue(
                    "time_gap",
                    f"{gaps.size} gaps longer than {GAP_FACTOR:g}x the median step "
                    f"({median_step * 1e-9:.6g} s), the longest {longest:.6g} s; "
                    "the audit integrates across a gap only when it is shorter than [audit] max_gap_s "
                    "(default 10x the median step); longer gaps are split (time_gap_split)",
                    name,
                    int(gaps.size),
                    r,
                    ts,
                )
            )
    return rows, issues, median_step
