"""Decoding ROS messages into arrays: a vectorised path and a per-message one.

Most robot logs hold messages whose byte layout never changes within a file:
a ``WrenchStamped`` with the same ``frame_id``, a ``JointState`` with the same
joints. For those, pocli computes the layout once from the message definition
in the file (walking the first message with the CDR or ROS 1 rules), checks
that every message has the same size and the same length prefixes (which, by
induction over the walk, proves every message has the same layout), gathers
each numeric field of all messages with one numpy view, and checks the result
against rosbags' own deserializer on the first, middle and last message (for a
standard type of :data:`pocli.io.msgdefs.STANDARD`, whose layout the tests
compare with rosbags, only the checks rosbags would make on those messages:
string terminators and UTF-8, so that no rosbags deserialiser is generated). A
topic that fails any check is decoded message by message with rosbags, so the
values are the same either way (bit for bit: both read the same IEEE bytes).
A message that rosbags cannot decode either is skipped and reported
(``message_undecodable``), never a traceback.

CDR rules (OMG DDS-XTypes, XCDR1 as ROS 2 writes it): a 4-byte encapsulation
header, then each primitive aligned to its size (at most 8) from the end of
that header; strings and sequences carry a uint32 length (a string's includes
its NUL); an empty sequence adds no padding. ROS 1 has no header, no
alignment, and strings without NUL.

This module only decodes; :mod:`pocli.io.pipeline` builds the types, merges
the channels of a topic and assembles the Recording.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from pocli.errors import RecordingError
from pocli.io.msgdefs import is_standard, strings_ok
from pocli.io.msgpath import (
    Element,
    ResolvedPath,
    chain_text,
    leaf_paths,
    parse_message_path,
    resolve,
    split_topic,
)
from pocli.recording import DataIssue

__all__ = [
    "ARRAY",
    "BASE",
    "FIXED_DECODER",
    "NAME",
    "SEQUENCE",
    "Decoded",
    "Layout",
    "Plan",
    "StreamDecoder",
    "TopicData",
    "compute_layout",
    "decode_fixed",
    "decode_topic",
    "first_frame_id",
    "has_header",
    "plans_for",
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
FIXED_DECODER = "vectorised (fixed layout, checked against rosbags)"
STANDARD_DECODER = "vectorised (fixed layout, standard type)"
# rosbags field-definition node kinds.
BASE, NAME, ARRAY, SEQUENCE = 1, 2, 3, 4
_HEADER_CHAINS: tuple[tuple[Element, ...], tuple[Element, ...]] = (
    ("header", "stamp", "sec"),
    ("header", "stamp", "nanosec"),
)
# The ``columns`` key of the header stamps as int64 ns, read straight from the messages (no field chain
# starts with "\0", and a group key has more elements): for a stamp no plan asks for as a signal.
STAMP_NS: tuple[Element, ...] = ("\0stamp_ns",)
# Stamp field types whose float64 round trip (the per-message path's columns) is exact: read as integers.
_EXACT_INTS = frozenset({"int8", "uint8", "int16", "uint16", "int32", "uint32"})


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
    decoded
        ``(columns, names)`` a :class:`StreamDecoder` already filled while the
        reader read the chunks (then ``raws`` and ``matrix`` are ``None`` and
        ``first`` is the first message).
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
    decoded: tuple[dict[tuple[Element, ...], FloatArray], dict[tuple[Element, ...], tuple[str, ...]]] | None = None
    first: bytes | None = None

    def blocks(self) -> list[ByteMatrix] | None:
        """The messages as equal-width byte matrices (in order), or ``None``."""
        if self.matrix is None:
            return None
        return self.matrix if isinstance(self.matrix, list) else [self.matrix]

    def __len__(self) -> int:
        return int(self.log_ns.shape[0])

    def raw(self, i: int) -> bytes:
        """The serialised message ``i``."""
        if self.first is not None and i == 0:
            return self.first
        blocks = self.blocks()
        if blocks is not None:
            for block in blocks:
                if i < block.shape[0]:
                    return bytes(block[i].tobytes())
                i -= block.shape[0]
            raise IndexError("message index out of range")
        assert self.raws is not None
        return bytes(self.raws[i])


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
            if node == BASE:
                if detail[0] == "string":
                    string(here)
                else:
                    base(here, detail[0], None)
            elif node == NAME:
                walk(detail, here)
            else:
                sub, length = detail
                count = int(length) if node == ARRAY else u32()
                if sub[0] == BASE and sub[1][0] != "string":
                    base(here, sub[1][0], count)
                else:
                    for i in range(count):
                        if sub[0] == BASE:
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


def _raw_view(matrix: ByteMatrix, offset: int, name: str, count: int | None, little: bool) -> npt.NDArray[Any]:
    """The field's values in their stored type, as a view of ``matrix`` (no copy)."""
    n = matrix.shape[0]
    width = 1 if count is None else count
    dtype = np.dtype(("<" if little else ">") + _DTYPES[name])
    if not width:
        return np.empty((n, 0), dtype)
    values = matrix[:, offset : offset + dtype.itemsize * width].view(dtype)
    return values[:, 0] if count is None else values


def _fill(out: FloatArray, matrix: ByteMatrix, offset: int, name: str, count: int | None, little: bool) -> None:
    """``out[:] = `` the field's values as float64 (:func:`_raw_view` converted), the same bits.

    An array of float64 already in this machine's byte order is copied as one
    opaque ``8 * count``-byte item per message: one strided copy instead of
    numpy's element loop over a short inner axis (the cast would copy the
    same bytes, NaN payloads included).
    """
    dtype = np.dtype(("<" if little else ">") + _DTYPES[name])
    if count and dtype == out.dtype and matrix.strides[1] == 1 and out.flags.c_contiguous:
        item = f"V{dtype.itemsize * count}"
        out.view(item)[:, 0] = matrix[:, offset : offset + dtype.itemsize * count].view(item)[:, 0]
        return
    out[...] = _raw_view(matrix, offset, name, count, little)


def _column(matrix: ByteMatrix, offset: int, name: str, count: int | None, little: bool) -> FloatArray:
    return np.asarray(_raw_view(matrix, offset, name, count, little), dtype=np.float64)


_WORDS = {1: "u1", 2: "<u2", 4: "<u4", 8: "<u8"}


def _repeats(block: ByteMatrix, ranges: Sequence[tuple[int, int]], head: ByteMatrix) -> bool:
    """Whether every row of ``block`` has ``head``'s bytes in each ``[a, b)`` of ``ranges``.

    A range of 1, 2, 4 or 8 bytes is compared as one unsigned word per row.
    """
    for a, b in ranges:
        word = _WORDS.get(b - a) if block.strides[1] == 1 else None
        if word is not None:
            if not bool((block[:, a:b].view(word)[:, 0] == head[a:b].view(word)[0]).all()):
                return False
        elif not np.all(block[:, a:b] == head[a:b]):
            return False
    return True


def _same_layout(matrix: ByteMatrix, layout: Layout) -> bool:
    """Whether every message of ``matrix`` has ``layout``'s size and length prefixes."""
    if matrix.shape[1] != layout.size:
        return False
    for offset, value in layout.lengths:
        got = matrix[:, offset : offset + 4].view("<u4" if layout.little_endian else ">u4")
        if not bool((got == value).all()):
            return False
    return True


def _locate(layout: Layout, chain: tuple[Element, ...]) -> tuple[int, str, int | None] | None:
    """``(offset, base type, count)`` of a chain in the layout, or ``None``."""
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
    return where


def decode_fixed(
    matrix: ByteMatrix, layout: Layout, chains: Sequence[tuple[Element, ...]]
) -> dict[tuple[Element, ...], FloatArray] | None:
    """Gather ``chains`` from messages that all share ``layout``, or ``None``.

    Returns ``None`` when any message differs in a length prefix (its layout
    differs), so the caller decodes per message.
    """
    if not _same_layout(matrix, layout):
        return None
    out: dict[tuple[Element, ...], FloatArray] = {}
    for chain in chains:
        where = _locate(layout, chain)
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
        import json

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
) -> tuple[dict[tuple[Element, ...], list[Any]], list[Any], list[int], str]:
    """Per-message decoding: ``(rows per chain, [first message], messages that fail, first error)``.

    A message that does not decode (a serde error, a JSON message that is not
    JSON, bytes that do not fit the definition) is left out of every column.
    """
    decode = _deserializer(data)
    columns: dict[tuple[Element, ...], list[Any]] = {c: [] for c, _ in chains}
    firsts: list[Any] = []
    failed: list[int] = []
    first_error = ""
    for i in range(len(data)):
        try:
            msg = decode(data.raw(i))
        except Exception as err:  # every serde/JSON error means: this message cannot be read
            if not failed:
                first_error = f"{type(err).__name__}: {str(err).strip().splitlines()[0] if str(err).strip() else ''}"
            failed.append(i)
            continue
        if not firsts:
            firsts.append(msg)
        for chain, count in chains:
            try:
                columns[chain].append(_float_row(_get(msg, chain), count))
            except (IndexError, KeyError, TypeError, AttributeError, ValueError):
                columns[chain].append(None)
    return columns, firsts, failed, first_error[:160]


def has_header(data: TopicData) -> bool:
    """Whether the topic's type has a ``header.stamp`` of ``sec``/``nanosec``."""
    if data.encoding == "json":
        return False
    fields = dict(data.typesdict.get(data.typename, ((), ()))[1])
    header = fields.get("header")
    if header is None or header[0] != NAME:
        return False
    sub = dict(data.typesdict.get(header[1], ((), ()))[1])
    stamp = sub.get("stamp")
    return (
        stamp is not None
        and stamp[0] == NAME
        and [n for n, _ in data.typesdict.get(stamp[1], ((), ()))[1]]
        == [
            "sec",
            "nanosec",
        ]
    )


@dataclass
class Plan:
    """One signal to make: its name and the message path it resolves to."""

    name: str
    resolved: ResolvedPath


def first_frame_id(data: TopicData) -> str:
    """``header.frame_id`` of the first message, or ``""`` (informative only: inspect pairs ports by it)."""
    if data.encoding in ("cdr", "ros1") and len(data) and is_standard(data.typesdict, data.typename):
        # Read from the layout when rosbags would decode the message (same bytes, no deserialiser).
        with contextlib.suppress(ValueError, KeyError, TypeError):
            raw = data.raw(0)
            layout = compute_layout(raw, data.typesdict, data.typename, data.encoding)
            where = layout.strings.get(("header", "frame_id"))
            if where is not None and strings_ok(raw, layout.strings, layout.little_endian, data.encoding == "cdr"):
                return raw[where[0] : where[0] + where[1]].decode("utf-8")
    with contextlib.suppress(Exception):
        return str(_get(_deserializer(data)(data.raw(0)), ("header", "frame_id")))
    return ""


@dataclass
class Decoded:
    """What :func:`decode_topic` made of a topic.

    ``values`` maps a plan's name to ``(values, axis labels)``; ``data`` is the
    topic without the messages that could not be decoded (``header_ns`` and
    ``values`` have its rows).
    """

    data: TopicData
    values: dict[str, tuple[FloatArray, tuple[str, ...]]]
    header_ns: IntArray | None
    decoder: str
    issues: list[DataIssue]


def plans_for(data: TopicData, wanted: Sequence[str] | None, source: str) -> list[Plan]:
    """The signals ``wanted`` asks of this topic (every numeric leaf when ``wanted`` is None).

    Raises
    ------
    RecordingError
        If a wanted path names a field the type does not have.
    """
    if wanted is None:
        plans: list[Plan] = []
        for chain, _, _ in leaf_paths(data.typesdict, data.typename):
            name = data.topic + chain_text(chain)
            path = parse_message_path(name, [data.topic])
            try:
                plans.append(Plan(name, resolve(path, data.typesdict, data.typename)))
            except RecordingError:
                continue
        return plans
    out = []
    for text in wanted:
        split = split_topic(text, [data.topic])
        if split is None:
            continue
        path = parse_message_path(text, [data.topic], source)
        out.append(Plan(text, resolve(path, data.typesdict, data.typename, source)))
    return out


def decode_topic(data: TopicData, plans: Sequence[Plan], source: str, strict: bool) -> Decoded:
    """Decode the leaves the plans need, vectorised when the layout is fixed, else per message.

    Raises
    ------
    RecordingError
        If ``strict`` and an array changes length, or no message decodes.
    """
    issues: list[DataIssue] = []
    header = has_header(data)
    chains, names_chains, groups = _wanted_chains(data, plans)
    n = len(data)
    columns: dict[tuple[Element, ...], FloatArray] | None = None
    decoder = "per-message (rosbags)" if data.encoding != "json" else "per-message (json)"
    names: dict[tuple[Element, ...], tuple[str, ...]] = {}
    if data.decoded is not None:
        columns, names = data.decoded
        lacking = [c for c in chains if c not in columns and not (STAMP_NS in columns and c in _HEADER_CHAINS)]
        if lacking:  # a StreamDecoder is built from the same plans: this cannot happen
            raise AssertionError(f"streamed columns lack {lacking[0]!r}")
        decoder = FIXED_DECODER
    elif data.encoding in ("cdr", "ros1") and n:
        columns, names = _try_fixed(data, chains, names_chains, groups, _stamp_only(data, plans))
        if columns is not None:
            decoder = FIXED_DECODER
    if columns is not None and decoder == FIXED_DECODER and is_standard(data.typesdict, data.typename):
        decoder = STANDARD_DECODER
    if columns is None:
        columns = {}
        each, firsts, failed, first_error = _decode_each(data, list(chains.items()))
        if failed:
            msg = (
                f"{source!r}: {len(failed)} of {n} messages of {data.topic!r} cannot be decoded "
                f"({first_error}); pocli skipped them"
            )
            if len(failed) == n and strict:
                raise RecordingError(msg.replace("; pocli skipped them", "; the topic gives no signal"))
            issues.append(DataIssue("message_undecodable", msg, data.topic, len(failed), tuple(failed[:5])))
            keep = np.ones(n, dtype=bool)
            keep[failed] = False
            kept = np.flatnonzero(keep)
            data = replace(data, log_ns=data.log_ns[keep], raws=[data.raw(int(i)) for i in kept], matrix=None)
            n = len(data)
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
    if header and STAMP_NS in columns:
        header_ns = cast(IntArray, columns[STAMP_NS])
    elif header:
        sec = columns[_HEADER_CHAINS[0]].astype(np.int64)
        nsec = columns[_HEADER_CHAINS[1]].astype(np.int64)
        header_ns = sec * 1_000_000_000 + nsec
    out: dict[str, tuple[FloatArray, tuple[str, ...]]] = {}
    for plan in plans:
        r = plan.resolved
        if any(leaf.chain not in columns for leaf in r.leaves):
            continue
        if r.is_array:
            values = columns[r.leaves[0].chain]
            labels = names.get(r.names_chain or ("",), ())
            if len(labels) != values.shape[1]:
                labels = tuple(str(i) for i in range(values.shape[1]))
            out[plan.name] = (values, labels)
        elif len(r.leaves) == 1:
            out[plan.name] = (columns[r.leaves[0].chain], ())
        else:
            block = columns.get(group_key(tuple(leaf.chain for leaf in r.leaves)))
            if block is None:
                block = np.column_stack([columns[leaf.chain] for leaf in r.leaves])
            out[plan.name] = (block, r.axes)
    return Decoded(data, out, header_ns, decoder, issues)


def _wanted_chains(
    data: TopicData, plans: Sequence[Plan]
) -> tuple[dict[tuple[Element, ...], int | None], set[tuple[Element, ...]], list[tuple[tuple[Element, ...], ...]]]:
    """The leaves the plans need (and the header stamp), the arrays' name chains, the multi-axis groups."""
    chains: dict[tuple[Element, ...], int | None] = {}
    for plan in plans:
        for leaf in plan.resolved.leaves:
            chains[leaf.chain] = leaf.count
    if has_header(data):
        for chain in _HEADER_CHAINS:
            chains[chain] = None
    names_chains = {p.resolved.names_chain for p in plans if p.resolved.is_array and p.resolved.names_chain is not None}
    groups = [
        tuple(leaf.chain for leaf in p.resolved.leaves)
        for p in plans
        if not p.resolved.is_array and len(p.resolved.leaves) > 1
    ]
    return chains, names_chains, groups


def group_key(group: tuple[tuple[Element, ...], ...]) -> tuple[Element, ...]:
    """The ``columns`` key of a multi-axis block (no field chain starts with ``"\0"``)."""
    return ("\0", *(chain_text(c) for c in group))


def _runs(
    layout: Layout, groups: Sequence[tuple[tuple[Element, ...], ...]]
) -> list[tuple[tuple[tuple[Element, ...], ...], int, str]]:
    """The groups whose leaves are adjacent scalars of one type: ``(group, offset, type)``."""
    out = []
    for g in groups:
        where = [layout.fields.get(c) for c in g]
        if not where or any(w is None or w[2] is not None for w in where):
            continue
        first = where[0]
        assert first is not None
        size = _SIZES[first[1]]
        if all(w is not None and w[1] == first[1] and w[0] == first[0] + k * size for k, w in enumerate(where)):
            out.append((g, first[0], first[1]))
    return out


@dataclass(frozen=True)
class _FixedPlan:
    """What the vectorised path reads of messages that share one layout (from the first message).

    ``ranges`` are byte ranges every message must repeat (the CDR encapsulation,
    the arrays' name strings); ``wanted`` the ``(column key, offset, base type,
    count)`` of every column to fill; ``runs`` the multi-axis groups gathered
    as one block.
    """

    layout: Layout
    head: ByteMatrix
    names: dict[tuple[Element, ...], tuple[str, ...]]
    ranges: list[tuple[int, int]]
    runs: list[tuple[tuple[tuple[Element, ...], ...], int, str]]
    wanted: list[tuple[tuple[Element, ...], int, str, int | None]]
    stamp: tuple[int, str, int, str] | None = None
    """``(sec offset, type, nanosec offset, type)`` of a header stamp read as int64 ns (:data:`STAMP_NS`)."""


def _fixed_plan(
    first: bytes,
    data: TopicData,
    chains: Mapping[tuple[Element, ...], int | None],
    names_chains: set[tuple[Element, ...]],
    groups: Sequence[tuple[tuple[Element, ...], ...]],
    stamp_only: bool = False,
) -> _FixedPlan | None:
    """The fixed layout of ``first`` and the columns to read, or ``None`` (decode per message).

    With ``stamp_only`` (no plan asks for the header stamp's fields as signals)
    an integer ``sec`` and ``nanosec`` become one int64 ns column
    (:data:`STAMP_NS`) instead of two float64 columns converted back after.
    """
    try:
        layout = compute_layout(first, data.typesdict, data.typename, data.encoding)
    except (ValueError, KeyError, TypeError):
        return None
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
    runs = _runs(layout, groups)
    grouped = {c for g, _, _ in runs for c in g}
    # (key, offset, base type, count) of every column to fill, each written once into its output.
    wanted: list[tuple[tuple[Element, ...], int, str, int | None]] = [
        (group_key(g), offset, name, len(g)) for g, offset, name in runs
    ]
    for c in chains:
        if c not in grouped:
            where = _locate(layout, c)
            if where is None:
                return None
            wanted.append((c, *where))
    stamp = None
    if stamp_only:
        found = {key: (offset, name) for key, offset, name, count in wanted if count is None}
        sec, nsec = (found.get(c) for c in _HEADER_CHAINS)
        if sec is not None and nsec is not None and {sec[1], nsec[1]} <= _EXACT_INTS:
            stamp = (*sec, *nsec)
            wanted = [w for w in wanted if w[0] not in _HEADER_CHAINS]
    return _FixedPlan(layout, head, names, ranges, runs, wanted, stamp)


def _stamp_only(data: TopicData, plans: Sequence[Plan]) -> bool:
    """Whether the topic's header stamp is read for its clock only (no plan names ``sec`` or ``nanosec``)."""
    asked = {leaf.chain for p in plans for leaf in p.resolved.leaves}
    return has_header(data) and not asked.intersection(_HEADER_CHAINS)


def _fill_stamps(out: IntArray, matrix: ByteMatrix, stamp: tuple[int, str, int, str], little: bool) -> None:
    """``out[:] = sec * 1_000_000_000 + nanosec`` in int64, what the float64 columns gave converted back.

    Both are integers of at most 32 bits (:data:`_EXACT_INTS`): exact in
    float64, so ``float64 -> int64`` of them is the integer itself.
    """
    sec_at, sec_name, nsec_at, nsec_name = stamp
    # Two passes: each field is widened to int64 inside the ufunc (safe casts), no copy of it first.
    np.multiply(_raw_view(matrix, sec_at, sec_name, None, little), 1_000_000_000, out=out, dtype=np.int64)
    np.add(out, _raw_view(matrix, nsec_at, nsec_name, None, little), out=out, casting="safe")


def _columns_for(plan: _FixedPlan, total: int) -> dict[tuple[Element, ...], FloatArray]:
    columns = {
        key: np.empty((total,) if count is None else (total, count), np.float64) for key, _, _, count in plan.wanted
    }
    if plan.stamp is not None:
        columns[STAMP_NS] = cast(FloatArray, np.empty(total, np.int64))  # int64 ns under its own key
    return columns


def _fill_block(plan: _FixedPlan, columns: dict[tuple[Element, ...], FloatArray], block: ByteMatrix, at: int) -> None:
    """Rows ``at:at + len(block)`` of every column from one block of messages of the plan's layout."""
    n = int(block.shape[0])
    little = plan.layout.little_endian
    for key, offset, name, count in plan.wanted:
        _fill(columns[key][at : at + n], block, offset, name, count, little)
    if plan.stamp is not None:
        _fill_stamps(cast(IntArray, columns[STAMP_NS][at : at + n]), block, plan.stamp, little)


def _split_runs(plan: _FixedPlan, columns: dict[tuple[Element, ...], FloatArray]) -> None:
    """Each grouped leaf's own column: a view of its group's block."""
    for g, _, _ in plan.runs:
        whole = columns[group_key(g)]
        for j, c in enumerate(g):
            columns[c] = whole[:, j]


def _agrees(
    data: TopicData,
    raw: bytes,
    i: int,
    chains: Mapping[tuple[Element, ...], int | None],
    columns: Mapping[tuple[Element, ...], FloatArray],
    layout: Layout,
) -> bool:
    """Whether rosbags' own deserializer gives message ``raw`` the values of row ``i`` of ``columns``.

    A standard type's fields are float64, integers and strings at the offsets
    the tests compare with rosbags (pocli/io/msgdefs.py): for it, only what
    rosbags' deserializer would still refuse is checked, a bad string, so
    rosbags is not imported.
    """
    if is_standard(data.typesdict, data.typename):
        return strings_ok(raw, layout.strings, layout.little_endian, data.encoding == "cdr")
    try:
        msg = _deserializer(data)(raw)
        for chain, count in chains.items():
            want = np.asarray(_float_row(_get(msg, chain), count), dtype=np.float64)
            got_i = columns[chain][i] if chain in columns else _value_of(raw, layout, chain)
            if want.shape != np.shape(got_i) or want.tobytes() != np.asarray(got_i).tobytes():
                return False
    except Exception:  # any disagreement means: decode per message
        return False
    return True


def _value_of(raw: bytes, layout: Layout, chain: tuple[Element, ...]) -> FloatArray:
    """A scalar field of one message as the float64 column would hold it (a stamp read as int64 ns)."""
    where = _locate(layout, chain)
    if where is None:
        raise KeyError(chain)
    column = _column(np.frombuffer(raw, np.uint8)[None, :], *where, layout.little_endian)
    return cast(FloatArray, column[0])


def _try_fixed(
    data: TopicData,
    chains: Mapping[tuple[Element, ...], int | None],
    names_chains: set[tuple[Element, ...]],
    groups: Sequence[tuple[tuple[Element, ...], ...]] = (),
    stamp_only: bool = False,
) -> tuple[dict[tuple[Element, ...], FloatArray] | None, dict[tuple[Element, ...], tuple[str, ...]]]:
    """The vectorised path, checked against rosbags; ``(None, {})`` when it does not apply.

    ``groups`` are the leaves of multi-axis signals (a Vector3's x, y, z): when
    they sit next to each other with one type, they are gathered as one
    ``(n, k)`` block, returned as ``columns[group_key(group)]`` (the leaves'
    own columns are views of it), which saves a gather per leaf and a stack.
    """
    blocks = data.blocks()
    if blocks is None:
        stacked = stack_fixed(data.raws or [])
        blocks = None if stacked is None else [stacked]
    if not blocks:
        return None, {}
    plan = _fixed_plan(blocks[0][0].tobytes(), data, chains, names_chains, groups, stamp_only)
    if plan is None:
        return None, {}
    layout, head = plan.layout, plan.head
    total = sum(int(b.shape[0]) for b in blocks)
    columns = _columns_for(plan, total)
    at = 0
    for block in blocks:
        # Encapsulation and axis names must repeat in every message, and the length prefixes.
        if not _repeats(block, plan.ranges, head):
            return None, {}
        if not _same_layout(block, layout):
            return None, {}
        _fill_block(plan, columns, block, at)
        at += int(block.shape[0])
    _split_runs(plan, columns)
    # Check against rosbags on the first, middle and last message.
    n = total
    for i in sorted({0, n // 2, n - 1}):
        raw = data.raw(i) if data.matrix is not None else blocks[0][i].tobytes()
        if not _agrees(data, raw, i, chains, columns, layout):
            return None, {}
    return columns, plan.names


class StreamDecoder:
    """The vectorised path, fed chunk by chunk: messages decoded straight into preallocated columns.

    A container reader that knows how many messages a channel has (a verified
    index) creates one per channel and calls :meth:`feed` with each chunk's
    decompressed records and the payload offsets of that channel's messages
    there (one copy of them, dropped once their fields are read), so no
    message bytes are held beyond the chunk being read. The checks are
    those of the whole-topic path: the layout from the first message, every
    message of that size with the same length prefixes, encapsulation and
    array names; rosbags' deserializer must agree on the first, middle and
    last message (:meth:`finish`). When a check fails the caller reads the
    channel's raw messages instead (:meth:`feed` and :meth:`finish` return
    ``False`` / ``None``), so the values are the same either way.
    """

    def __init__(self, shell: TopicData, plans: Sequence[Plan], total: int) -> None:
        self.shell = shell
        self.total = total
        self.chains, self.names_chains, self.groups = _wanted_chains(shell, plans)
        self.stamp_only = _stamp_only(shell, plans)
        self.plan: _FixedPlan | None = None
        self.columns: dict[tuple[Element, ...], FloatArray] = {}
        self.log_ns = np.empty(total, np.int64)
        self.filled = 0
        self.first: bytes | None = None
        # Raw messages kept for the check against rosbags: first, middle, last.
        self._kept: dict[int, bytes] = {}
        self._check = sorted({0, total // 2, total - 1}) if total else []
        self._last: tuple[int, bytes] | None = None  # the last message fed (the last one read, if chunks were lost)
        self._done: (
            tuple[IntArray, dict[tuple[Element, ...], FloatArray], dict[tuple[Element, ...], tuple[str, ...]]] | None
        ) = None
        self._finished = False

    def feed(self, block: ByteMatrix, log_ns: npt.NDArray[np.integer[Any]]) -> bool:
        """Decode one chunk's messages, an ``(n, size)`` byte matrix; ``False`` if they do not fit the layout.

        The matrix is the chunk's messages of this channel gathered in one copy
        (:func:`pocli.io.buffers.rows`): one pass over the chunk, then every
        field is read out of that small, cache-resident copy. The same as
        :meth:`prefill` at the next row, then :meth:`commit`.
        """
        n = int(block.shape[0])
        if not n:
            return True
        if self.filled + n > self.total:
            return False
        if self.plan is None:
            self.first = block[0].tobytes()
            plan = _fixed_plan(self.first, self.shell, self.chains, self.names_chains, self.groups, self.stamp_only)
            if plan is None:
                return False
            # The columns before the plan: a worker thread that sees the plan sees them (prefill).
            self.columns = _columns_for(plan, self.total)
            self.plan = plan
        return bool(self.prefill(block, log_ns, self.filled)) and self.commit(block, self.filled)

    def prefill(self, block: ByteMatrix, log_ns: npt.NDArray[np.integer[Any]], at: int) -> bool | None:
        """Check one chunk's messages and decode them into rows ``at:at + n``, without counting them.

        For a reader that decodes chunks on worker threads, each at the row
        the verified index gives it; :meth:`commit` then counts them, in file
        order. Threads may prefill disjoint rows at once. ``None``: not tried
        (no layout yet, which the first :meth:`feed` fixes, or rows past the
        total); ``False``: the messages do not fit the layout (nothing written).
        """
        plan = self.plan
        n = int(block.shape[0])
        if plan is None or at + n > self.total:
            return None
        # Encapsulation and axis names must repeat in every message, and the length prefixes.
        if not _repeats(block, plan.ranges, plan.head):
            return False
        if not _same_layout(block, plan.layout):
            return False
        _fill_block(plan, self.columns, block, at)
        self.log_ns[at : at + n] = log_ns
        return True

    def commit(self, block: ByteMatrix, at: int) -> bool:
        """Count the messages :meth:`prefill` put at row ``at`` as the next ones fed.

        ``False`` (nothing counted) if ``at`` is not the next row (a chunk
        before them was left out): then :meth:`feed` them.
        """
        if at != self.filled:
            return False
        n = int(block.shape[0])
        for i in self._check:
            if at <= i < at + n:
                self._kept[i] = block[i - at].tobytes()
        self._last = (at + n - 1, block[-1].tobytes())
        self.filled = at + n
        return True

    def finish(
        self,
    ) -> tuple[IntArray, dict[tuple[Element, ...], FloatArray], dict[tuple[Element, ...], tuple[str, ...]]] | None:
        """``(log times, columns, array names)`` of the messages fed, or ``None`` if rosbags disagrees.

        The answer is kept: the reader calls it to know whether to read the
        channel again raw, the pipeline to take the columns.
        """
        if not self._finished:
            self._done = self._finish()
            self._finished = True
        return self._done

    def _finish(
        self,
    ) -> tuple[IntArray, dict[tuple[Element, ...], FloatArray], dict[tuple[Element, ...], tuple[str, ...]]] | None:
        if self.plan is None or not self.filled:
            return None
        n = self.filled
        columns = {k: v[:n] for k, v in self.columns.items()} if n < self.total else dict(self.columns)
        _split_runs(self.plan, columns)
        kept = dict(self._kept)
        if self._last is not None:
            kept[self._last[0]] = self._last[1]
        for i, raw in sorted(kept.items()):
            if i < n and not _agrees(self.shell, raw, i, self.chains, columns, self.plan.layout):
                return None
        return self.log_ns[:n], columns, self.plan.names
