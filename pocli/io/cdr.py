"""Decoding ROS messages into arrays: a vectorised path and a per-message one.

Most robot logs hold messages whose byte layout never changes within a file:
a ``WrenchStamped`` with the same ``frame_id``, a ``JointState`` with the same
joints. For those, pocli computes the layout once from the message definition
in the file (walking the first message with the CDR or ROS 1 rules), checks
that every message has the same size and the same length prefixes (which, by
induction over the walk, proves every message has the same layout), gathers
each numeric field of all messages with one numpy view, and checks the result
against rosbags' own deserializer on the first, middle and last message. A
topic that fails any check is decoded message by message with rosbags, so the
values are the same either way (bit for bit: both read the same IEEE bytes).

CDR rules (OMG DDS-XTypes, XCDR1 as ROS 2 writes it): a 4-byte encapsulation
header, then each primitive aligned to its size (at most 8) from the end of
that header; strings and sequences carry a uint32 length (a string's includes
its NUL); an empty sequence adds no padding. ROS 1 has no header, no
alignment, and strings without NUL.

This module also holds the part every reader shares: turning the raw messages
of each topic into :class:`~pocli.recording.Signal` objects keyed by message
path, choosing the clock (header stamp or log time), and reporting clock issues.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from pocli.errors import RecordingError, UsageError
from pocli.io import ReadOptions
from pocli.io.msgpath import (
    Element,
    ResolvedPath,
    chain_text,
    leaf_paths,
    parse_message_path,
    resolve,
    split_topic,
)
from pocli.recording import DataIssue, Recording, Signal, clean_clock
from pocli.units import parse_unit

__all__ = [
    "Layout",
    "RawMessages",
    "TopicData",
    "build_recording",
    "compute_layout",
    "decode_fixed",
    "error_text",
    "select_topics",
    "stack_fixed",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
ByteMatrix = npt.NDArray[np.uint8]

_SIZES: dict[str, int] = {
    "bool": 1,
    "byte": 1,
    "char": 1,
    "octet": 1,
    "int8": 1,
    "uint8": 1,
    "int16": 2,
    "uint16": 2,
    "int32": 4,
    "uint32": 4,
    "float32": 4,
    "int64": 8,
    "uint64": 8,
    "float64": 8,
}
_DTYPES: dict[str, str] = {
    "bool": "u1",
    "byte": "u1",
    "char": "u1",
    "octet": "u1",
    "int8": "i1",
    "uint8": "u1",
    "int16": "i2",
    "uint16": "u2",
    "int32": "i4",
    "uint32": "u4",
    "float32": "f4",
    "int64": "i8",
    "uint64": "u8",
    "float64": "f8",
}
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4

# Header and log time may differ by transport latency; beyond this it is a finding.
TIME_SOURCE_TOLERANCE_S = 0.05
_HEADER_CHAINS: tuple[tuple[Element, ...], tuple[Element, ...]] = (
    ("header", "stamp", "sec"),
    ("header", "stamp", "nanosec"),
)


@dataclass
class TopicData:
    """The raw messages of one topic, as a reader collected them.

    Parameters
    ----------
    topic, typename
        Topic name and normalised message type (``pkg/msg/Type``).
    encoding
        ``"cdr"``, ``"ros1"`` or ``"json"``.
    typesdict
        rosbags field definitions of every type the messages use.
    typestore
        A rosbags ``Typestore`` with those types registered (per-message path).
    log_ns
        Log (receive) time of each message, int64 ns, in file order.
    raws
        The serialised messages, in file order (``None`` if ``matrix`` is given).
    matrix
        The messages as an ``(n, size)`` uint8 array when the reader already
        gathered equal-sized messages in bulk.
    """

    topic: str
    typename: str
    encoding: str
    typesdict: Mapping[str, Any]
    typestore: Any
    log_ns: IntArray
    raws: Sequence[bytes | memoryview] | None = None
    matrix: ByteMatrix | list[ByteMatrix] | None = None
    issues: list[DataIssue] = field(default_factory=list)

    def blocks(self) -> list[ByteMatrix] | None:
        """The messages as equal-width byte matrices (in order), or ``None``."""
        if self.matrix is None:
            return None
        return self.matrix if isinstance(self.matrix, list) else [self.matrix]

    def __len__(self) -> int:
        return int(self.log_ns.shape[0])

    def raw(self, i: int) -> bytes:
        """The serialised message ``i``."""
        blocks = self.blocks()
        if blocks is not None:
            for block in blocks:
                if i < block.shape[0]:
                    return bytes(block[i].tobytes())
                i -= block.shape[0]
            raise IndexError("message index out of range")
        assert self.raws is not None
        return bytes(self.raws[i])


def error_text(err: BaseException, limit: int = 160) -> str:
    """The first line of a library's error message, shortened, for one-sentence errors."""
    text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclass
class RawMessages:
    """The raw messages of one channel or connection, in file order.

    ``pieces`` are ``(log times, messages)`` where messages is an ``(n, size)``
    byte matrix (equal-sized messages gathered in bulk) or a list of bytes;
    ``logs``/``raws`` collect message-by-message readers.
    """

    logs: list[int] = field(default_factory=list)
    raws: list[bytes | memoryview] = field(default_factory=list)
    pieces: list[tuple[IntArray, ByteMatrix | list[bytes | memoryview]]] = field(default_factory=list)

    def topic_parts(
        self,
    ) -> tuple[npt.NDArray[np.int64], list[bytes | memoryview] | None, list[npt.NDArray[np.uint8]] | None]:
        """``(log times, messages or None, byte matrices or None)`` in file order."""
        pieces = list(self.pieces)
        if self.logs:
            pieces.append((np.array(self.logs, dtype=np.int64), self.raws))
        if not pieces:
            return np.empty(0, np.int64), [], None
        log_ns = np.concatenate([p[0] for p in pieces])
        mats = [p[1] for p in pieces if isinstance(p[1], np.ndarray)]
        if len(mats) == len(pieces) and len({m.shape[1] for m in mats}) == 1:
            return log_ns, None, mats
        raws: list[bytes | memoryview] = []
        for _, msgs in pieces:
            if isinstance(msgs, np.ndarray):
                raws.extend(r.tobytes() for r in msgs)
            else:
                raws.extend(msgs)
        return log_ns, raws, None


# --------------------------------------------------------------------------
# Layout of a fixed-size message


@dataclass(frozen=True)
class Layout:
    """Where each numeric field of a message sits, valid for one byte size.

    ``fields`` maps a chain to ``(byte offset in the message, base type,
    count or None)``; ``lengths`` are the ``(offset, value)`` uint32 length
    prefixes that every message must repeat; ``strings`` maps a string's chain
    to the byte range of its characters.
    """

    size: int
    little_endian: bool
    fields: dict[tuple[Element, ...], tuple[int, str, int | None]]
    lengths: tuple[tuple[int, int], ...]
    strings: dict[tuple[Element, ...], tuple[int, int]]


def compute_layout(raw: bytes, typesdict: Mapping[str, Any], typename: str, encoding: str) -> Layout:
    """Walk one serialised message with the CDR or ROS 1 rules and record its layout.

    Raises
    ------
    ValueError
        If the message is shorter than its definition says, or uses a type
        the walker does not handle (then the caller decodes per message).
    """
    cdr = encoding == "cdr"
    origin = 4 if cdr else 0
    if cdr:
        if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
            raise ValueError("unsupported CDR encapsulation")
        little = raw[1] == 1
    else:
        little = True
    order = "<" if little else ">"
    fields: dict[tuple[Element, ...], tuple[int, str, int | None]] = {}
    lengths: list[tuple[int, int]] = []
    strings: dict[tuple[Element, ...], tuple[int, int]] = {}
    pos = 0

    def align(n: int) -> None:
        nonlocal pos
        if cdr and n > 1:
            pos = (pos + n - 1) & -n

    def u32() -> int:
        nonlocal pos
        align(4)
        start = origin + pos
        if start + 4 > len(raw):
            raise ValueError("message shorter than its definition")
        value = int(np.frombuffer(raw, dtype=order + "u4", count=1, offset=start)[0])
        lengths.append((start, value))
        pos += 4
        return value

    def string(chain: tuple[Element, ...]) -> None:
        nonlocal pos
        n = u32()
        strings[chain] = (origin + pos, n - 1 if cdr and n else n)
        pos += n

    def base(chain: tuple[Element, ...], name: str, count: int | None) -> None:
        nonlocal pos
        if name not in _SIZES:
            raise ValueError(f"unsupported base type {name}")
        size = _SIZES[name]
        if count != 0:
            align(size)
        fields[chain] = (origin + pos, name, count)
        pos += size * (1 if count is None else count)

    def walk(tname: str, chain: tuple[Element, ...]) -> None:
        for fname, (node, detail) in typesdict[tname][1]:
            here = (*chain, fname)
            if node == _BASE:
                if detail[0] == "string":
                    string(here)
                else:
                    base(here, detail[0], None)
            elif node == _NAME:
                walk(detail, here)
            else:
                sub, length = detail
                count = int(length) if node == _ARRAY else u32()
                if sub[0] == _BASE and sub[1][0] != "string":
                    base(here, sub[1][0], count)
                else:
                    for i in range(count):
                        if sub[0] == _BASE:
                            string((*here, i))
                        else:
                            walk(sub[1], (*here, i))

    walk(typename, ())
    end = origin + pos
    # rosbags accepts up to 3 bytes of CDR tail padding; ROS 1 must match exactly.
    if end > len(raw) or (cdr and len(raw) - end > 3) or (not cdr and end != len(raw)):
        raise ValueError("message size does not match its definition")
    return Layout(len(raw), little, fields, tuple(lengths), strings)


def stack_fixed(raws: Sequence[bytes | memoryview]) -> ByteMatrix | None:
    """Stack equal-sized messages into an ``(n, size)`` uint8 array, or ``None``."""
    if not raws:
        return None
    size = len(raws[0])
    if any(len(r) != size for r in raws):
        return None
    return np.frombuffer(b"".join(raws), dtype=np.uint8).reshape(len(raws), size)


def _column(matrix: ByteMatrix, offset: int, name: str, count: int | None, little: bool) -> FloatArray:
    n = matrix.shape[0]
    width = 1 if count is None else count
    nbytes = _SIZES[name] * width
    block = np.ascontiguousarray(matrix[:, offset : offset + nbytes])
    dtype = np.dtype(("<" if little else ">") + _DTYPES[name])
    values = block.view(dtype).reshape(n, width) if width else np.empty((n, 0), dtype)
    out = values.astype(np.float64, copy=False)
    return out[:, 0] if count is None else out


def decode_fixed(
    matrix: ByteMatrix, layout: Layout, chains: Sequence[tuple[Element, ...]]
) -> dict[tuple[Element, ...], FloatArray] | None:
    """Gather ``chains`` from messages that all share ``layout``, or ``None``.

    Returns ``None`` when any message differs in a length prefix (its layout
    differs), so the caller decodes per message.
    """
    if matrix.shape[1] != layout.size:
        return None
    for offset, value in layout.lengths:
        got = np.ascontiguousarray(matrix[:, offset : offset + 4]).view("<u4" if layout.little_endian else ">u4")
        if not np.all(got == value):
            return None
    out: dict[tuple[Element, ...], FloatArray] = {}
    for chain in chains:
        where = layout.fields.get(chain)
        if where is None and chain and isinstance(chain[-1], int):
            # One element of a numeric array: [i] of the array's bytes.
            whole = layout.fields.get(chain[:-1])
            if whole is None or whole[2] is None:
                return None
            index = chain[-1] + whole[2] if chain[-1] < 0 else chain[-1]
            if not 0 <= index < whole[2]:
                return None
            where = (whole[0] + index * _SIZES[whole[1]], whole[1], None)
        if where is None:
            return None
        out[chain] = _column(matrix, where[0], where[1], where[2], layout.little_endian)
    return out


# --------------------------------------------------------------------------
# Per-message decoding


def _get(obj: Any, chain: Sequence[Element]) -> Any:
    for element in chain:
        if isinstance(element, int) or isinstance(obj, dict):
            obj = obj[element]
        else:
            obj = getattr(obj, element)
    return obj


def _deserializer(data: TopicData) -> Callable[[bytes], Any]:
    if data.encoding == "json":
        return json.loads
    store = data.typestore
    fn = store.deserialize_cdr if data.encoding == "cdr" else store.deserialize_ros1
    typename = data.typename
    return lambda raw: fn(raw, typename)


def _float_row(value: Any, count: int | None) -> Any:
    if count is None:
        return float(value)
    return np.asarray(value, dtype=np.float64)


def _decode_each(
    data: TopicData, chains: Sequence[tuple[tuple[Element, ...], int | None]]
) -> tuple[dict[tuple[Element, ...], list[Any]], list[Any]]:
    decode = _deserializer(data)
    columns: dict[tuple[Element, ...], list[Any]] = {c: [] for c, _ in chains}
    firsts: list[Any] = []
    for i in range(len(data)):
        msg = decode(data.raw(i))
        if i == 0:
            firsts.append(msg)
        for chain, count in chains:
            try:
                columns[chain].append(_float_row(_get(msg, chain), count))
            except (IndexError, KeyError, TypeError):
                columns[chain].append(None)
    return columns, firsts


# --------------------------------------------------------------------------
# From topics to a Recording


def select_topics(wanted: Sequence[str] | None, topics: Sequence[str], source: str) -> set[str]:
    """The topics that ``wanted`` message paths need (all when ``wanted`` is None).

    Raises
    ------
    RecordingError
        If a path names no topic of the file (with the near matches).
    """
    if wanted is None:
        return set(topics)
    out: set[str] = set()
    for text in wanted:
        split = split_topic(text, topics)
        if split is None:
            parse_message_path(text, topics, source)  # raises with near matches
        else:
            out.add(split[0])
    return out


def _has_header(data: TopicData) -> bool:
    if data.encoding == "json":
        return False
    fields = dict(data.typesdict.get(data.typename, ((), ()))[1])
    header = fields.get("header")
    if header is None or header[0] != _NAME:
        return False
    sub = dict(data.typesdict[header[1]][1])
    stamp = sub.get("stamp")
    return (
        stamp is not None
        and stamp[0] == _NAME
        and [n for n, _ in data.typesdict[stamp[1]][1]]
        == [
            "sec",
            "nanosec",
        ]
    )


def _json_typesdict(sample: Any, typename: str) -> dict[str, Any]:
    """Field definitions inferred from one JSON message (numbers become float64)."""
    types: dict[str, Any] = {}

    def struct(obj: dict[str, Any], name: str) -> str:
        fields: list[tuple[str, Any]] = []
        for key, value in obj.items():
            if isinstance(value, bool | int | float):
                fields.append((key, (_BASE, ("float64", 0))))
            elif isinstance(value, str):
                fields.append((key, (_BASE, ("string", 0))))
            elif isinstance(value, dict):
                fields.append((key, (_NAME, struct(value, f"{name}/{key}"))))
            elif isinstance(value, list):
                if value and isinstance(value[0], dict):
                    fields.append((key, (_SEQUENCE, ((_NAME, struct(value[0], f"{name}/{key}")), 0))))
                elif all(isinstance(v, bool | int | float) for v in value):
                    fields.append((key, (_SEQUENCE, ((_BASE, ("float64", 0)), 0))))
                else:
                    fields.append((key, (_SEQUENCE, ((_BASE, ("string", 0)), 0))))
        types[name] = ([], fields)
        return name

    struct(sample if isinstance(sample, dict) else {}, typename)
    return types


@dataclass
class _Plan:
    name: str
    resolved: ResolvedPath


def _plans(data: TopicData, wanted: Sequence[str] | None, source: str) -> list[_Plan]:
    if wanted is None:
        plans: list[_Plan] = []
        for chain, _, _ in leaf_paths(data.typesdict, data.typename):
            name = data.topic + chain_text(chain)
            path = parse_message_path(name, [data.topic])
            try:
                plans.append(_Plan(name, resolve(path, data.typesdict, data.typename)))
            except RecordingError:
                continue
        return plans
    out = []
    for text in wanted:
        split = split_topic(text, [data.topic])
        if split is None:
            continue
        path = parse_message_path(text, [data.topic], source)
        out.append(_Plan(text, resolve(path, data.typesdict, data.typename, source)))
    return out


def _decode_topic(
    data: TopicData, plans: Sequence[_Plan], source: str, strict: bool
) -> tuple[dict[str, tuple[FloatArray, tuple[str, ...], IntArray | None]], IntArray | None, str, list[DataIssue]]:
    """Decode the leaves the plans need; returns values per plan, header times, decoder name."""
    issues: list[DataIssue] = []
    header = _has_header(data)
    chains: dict[tuple[Element, ...], int | None] = {}
    for plan in plans:
        for leaf in plan.resolved.leaves:
            chains[leaf.chain] = leaf.count
    if header:
        for chain in _HEADER_CHAINS:
            chains[chain] = None
    n = len(data)
    names_chains = {
        p.resolved.names_chain for p in plans if p.resolved.is_array and p.resolved.names_chain is not None
    }
    columns: dict[tuple[Element, ...], FloatArray] | None = None
    decoder = "per-message (rosbags)" if data.encoding != "json" else "per-message (json)"
    names: dict[tuple[Element, ...], tuple[str, ...]] = {}
    if data.encoding in ("cdr", "ros1") and n:
        columns, names = _try_fixed(data, chains, names_chains)
        if columns is not None:
            decoder = "vectorised (fixed layout, checked against rosbags)"
    if columns is None:
        columns = {}
        each, firsts = _decode_each(data, list(chains.items()))
        for nchain in names_chains:
            if firsts:
                with contextlib.suppress(AttributeError, IndexError, KeyError, TypeError):
                    names[nchain] = tuple(str(x) for x in _get(firsts[0], nchain))
        for chain, count in chains.items():
            rows = each[chain]
            missing = [i for i, r in enumerate(rows) if r is None]
            if count is None:
                if missing:
                    issues.append(
                        DataIssue(
                            "field_missing",
                            f"{len(missing)} messages of {data.topic!r} lack {chain_text(chain)!r} "
                            "(an index beyond the array); their values are NaN",
                            data.topic + chain_text(chain),
                            len(missing),
                            tuple(missing[:5]),
                        )
                    )
                columns[chain] = np.array([np.nan if r is None else r for r in rows], dtype=np.float64)
                continue
            widths = {r.shape[0] for r in rows if r is not None}
            if len(widths) > 1:
                first = rows[0].shape[0] if rows and rows[0] is not None else 0
                change = next(i for i, r in enumerate(rows) if r is not None and r.shape[0] != first)
                msg = (
                    f"{source!r}: the array {data.topic + chain_text(chain)!r} changes length from "
                    f"{first} to {rows[change].shape[0]} at message {change}; name one element "
                    f"instead, e.g. {data.topic + chain_text(chain)}[0]"
                )
                if strict:
                    raise RecordingError(msg)
                issues.append(DataIssue("array_length_changed", msg, data.topic + chain_text(chain), 1, (change,)))
                continue
            width = widths.pop() if widths else 0
            columns[chain] = np.stack(rows).reshape(n, width) if n else np.empty((0, width))
    header_ns: IntArray | None = None
    if header:
        sec = columns[_HEADER_CHAINS[0]].astype(np.int64)
        nsec = columns[_HEADER_CHAINS[1]].astype(np.int64)
        header_ns = sec * 1_000_000_000 + nsec
    out: dict[str, tuple[FloatArray, tuple[str, ...], IntArray | None]] = {}
    for plan in plans:
        r = plan.resolved
        if any(leaf.chain not in columns for leaf in r.leaves):
            continue
        if r.is_array:
            values = columns[r.leaves[0].chain]
            labels = names.get(r.names_chain or ("",), ())
            if len(labels) != values.shape[1]:
                labels = tuple(str(i) for i in range(values.shape[1]))
            out[plan.name] = (values, labels, header_ns)
        elif len(r.leaves) == 1:
            out[plan.name] = (columns[r.leaves[0].chain], (), header_ns)
        else:
            out[plan.name] = (np.column_stack([columns[leaf.chain] for leaf in r.leaves]), r.axes, header_ns)
    return out, header_ns, decoder, issues


def _try_fixed(
    data: TopicData,
    chains: Mapping[tuple[Element, ...], int | None],
    names_chains: set[tuple[Element, ...]],
) -> tuple[dict[tuple[Element, ...], FloatArray] | None, dict[tuple[Element, ...], tuple[str, ...]]]:
    """The vectorised path, checked against rosbags; ``(None, {})`` when it does not apply."""
    blocks = data.blocks()
    if blocks is None:
        stacked = stack_fixed(data.raws or [])
        blocks = None if stacked is None else [stacked]
    if not blocks:
        return None, {}
    first = blocks[0][0].tobytes()
    try:
        layout = compute_layout(first, data.typesdict, data.typename, data.encoding)
    except (ValueError, KeyError, TypeError):
        return None, {}
    head = np.frombuffer(first, np.uint8)
    names: dict[tuple[Element, ...], tuple[str, ...]] = {}
    ranges: list[tuple[int, int]] = [(0, 2)] if data.encoding == "cdr" else []
    for nchain in names_chains:
        labels = []
        i = 0
        while (*nchain, i) in layout.strings:
            start, length = layout.strings[(*nchain, i)]
            ranges.append((start, start + length))
            labels.append(first[start : start + length].decode("utf-8", "replace"))
            i += 1
        names[nchain] = tuple(labels)
    parts: list[dict[tuple[Element, ...], FloatArray]] = []
    for block in blocks:
        # Encapsulation and axis names must repeat in every message.
        for a, b in ranges:
            if not np.all(block[:, a:b] == head[a:b]):
                return None, {}
        got = decode_fixed(block, layout, list(chains))
        if got is None:
            return None, {}
        parts.append(got)
    columns = {c: np.concatenate([p[c] for p in parts]) if len(parts) > 1 else parts[0][c] for c in chains}
    # Check against rosbags on the first, middle and last message.
    decode = _deserializer(data)
    n = sum(b.shape[0] for b in blocks)
    for i in sorted({0, n // 2, n - 1}):
        try:
            msg = decode(data.raw(i) if data.matrix is not None else blocks[0][i].tobytes())
            for chain, count in chains.items():
                want = np.asarray(_float_row(_get(msg, chain), count), dtype=np.float64)
                got_i = columns[chain][i]
                if want.shape != np.shape(got_i) or want.tobytes() != np.asarray(got_i).tobytes():
                    return None, {}
        except Exception:  # any disagreement means: decode per message
            return None, {}
    return columns, names


def _clock(
    data: TopicData,
    header_ns: IntArray | None,
    options: ReadOptions,
    source: str,
) -> tuple[IntArray, str, list[DataIssue], dict[str, str]]:
    issues: list[DataIssue] = []
    meta: dict[str, str] = {}
    want = options.time_source
    if want not in (None, "header", "log"):
        raise UsageError(f"time source {want!r} is not known; use 'header' or 'log'")
    if header_ns is not None and len(header_ns):
        offset = data.log_ns - header_ns
        median = float(np.median(offset)) * 1e-9
        worst = float(np.max(np.abs(offset))) * 1e-9
        meta[f"header_log_offset_s:{data.topic}"] = f"{median:.9g}"
        zero = bool(np.all(header_ns == 0))
        if want == "log":
            return data.log_ns, "log", issues, meta
        if zero:
            issues.append(
                DataIssue(
                    "header_stamp_zero",
                    f"every header.stamp of {data.topic!r} is 0, so pocli used the log time",
                    data.topic,
                    len(header_ns),
                )
            )
            return data.log_ns, "log", issues, meta
        if worst > TIME_SOURCE_TOLERANCE_S:
            issues.append(
                DataIssue(
                    "time_source_disagreement",
                    f"header.stamp and log time of {data.topic!r} differ by up to {worst:.6g} s "
                    f"(median {median:.6g} s, tolerance {TIME_SOURCE_TOLERANCE_S:g} s); "
                    "pocli used header.stamp (choose with time_source)",
                    data.topic,
                    int(np.count_nonzero(np.abs(offset) > TIME_SOURCE_TOLERANCE_S * 1e9)),
                )
            )
        return header_ns, "header", issues, meta
    if want == "header" and len(data):
        issues.append(
            DataIssue(
                "time_source_fallback",
                f"{data.topic!r} ({data.typename}) has no header, so pocli used the log time "
                "although header time was asked for",
                data.topic,
            )
        )
    return data.log_ns, "log", issues, meta


def build_recording(
    source: str,
    topics: Sequence[TopicData],
    options: ReadOptions,
    issues: Sequence[DataIssue] = (),
    metadata: Mapping[str, str] | None = None,
) -> Recording:
    """Decode the topics' messages into a :class:`Recording` keyed by message path.

    With ``options.wanted`` each path becomes one signal under its exact text;
    without it every numeric leaf of every topic does (topics that cannot be
    decoded become issues). The clock of each signal is header.stamp when the
    message has a header and ``time_source`` is not ``"log"``, else log time;
    ``metadata["time_source:<signal>"]`` says which.

    Raises
    ------
    RecordingError
        If a wanted path names a missing topic or field, or an array that
        changes length.
    """
    wanted = options.wanted
    strict = wanted is not None
    all_issues = list(issues)
    meta = dict(metadata or {})
    by_topic = {t.topic: t for t in topics}
    if wanted is not None:
        for text in wanted:
            if split_topic(text, list(by_topic)) is None:
                parse_message_path(text, list(by_topic), source)
    pending: list[tuple[str, FloatArray, tuple[str, ...], IntArray, str, str, str]] = []
    for data in topics:
        all_issues.extend(data.issues)
        if wanted is not None and not len(data):
            raise RecordingError(
                f"{source!r}: topic {data.topic!r} has no messages, so "
                f"{next(w for w in wanted if split_topic(w, [data.topic]))!r} has no samples; "
                "choose a topic that was recorded (see `pocli inspect`)"
            )
        try:
            plans = _plans(data, wanted, source)
        except RecordingError:
            if strict:
                raise
            continue
        if not plans:
            continue
        values_by, header_ns, decoder, topic_issues = _decode_topic(data, plans, source, strict)
        if header_ns is not None and len(data):
            # A frame id is only informative (inspect pairs ports by it).
            with contextlib.suppress(Exception):
                meta[f"frame_id:{data.topic}"] = str(_get(_deserializer(data)(data.raw(0)), ("header", "frame_id")))
        all_issues.extend(topic_issues)
        meta[f"decoder:{data.topic}"] = decoder
        t_ns, clock, clock_issues, clock_meta = _clock(data, header_ns, options, source)
        all_issues.extend(clock_issues)
        meta.update(clock_meta)
        for plan in plans:
            if plan.name not in values_by:
                continue
            values, axes, _ = values_by[plan.name]
            pending.append((plan.name, values, axes, t_ns, clock, plan.resolved.unit, data.topic))
    starts = [int(t.min()) for _, _, _, t, _, _, _ in pending if len(t)]
    t0 = min(starts) if starts else 0
    signals: dict[str, Signal] = {}
    for name, values, axes, t_ns, clock, unit, topic in pending:
        if values.ndim == 2 and values.shape[1] == 0 and values.shape[0]:
            msg = (
                f"{source!r}: the array {name!r} is empty in every message (the recorder did not "
                "fill it), so it gives no signal; use another field or topic"
            )
            if strict:
                raise RecordingError(msg)
            all_issues.append(DataIssue("empty_array", msg, name, int(values.shape[0])))
            continue
        rows, clock_issues = clean_clock(t_ns, name, t0)
        all_issues.extend(clock_issues)
        in_order = rows.shape[0] == t_ns.shape[0] and not clock_issues
        vals = values if in_order else values[rows]
        source_unit = ""
        declared = options.units.get(name)
        if declared:
            u = parse_unit(declared, f"{source}: {name}")
            if u.factor != 1.0:
                vals = vals * u.factor
            unit, source_unit = u.si, declared
        bad = int(np.count_nonzero(~np.isfinite(vals).all(axis=-1) if vals.ndim > 1 else ~np.isfinite(vals)))
        if bad:
            all_issues.append(
                DataIssue("non_finite_values", f"{bad} samples of {name!r} are NaN or infinite", name, bad)
            )
        signals[name] = Signal(
            name,
            np.ascontiguousarray(t_ns if in_order else t_ns[rows], dtype=np.int64),
            np.ascontiguousarray(vals, dtype=np.float64),
            unit,
            source_unit,
            axes,
        )
        meta[f"time_source:{name}"] = clock
        meta[f"topic:{name}"] = topic
    return Recording(source, signals, all_issues, meta, t0 if signals else None)
