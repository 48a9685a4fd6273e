"""The ingest pipeline every message-log reader shares: channels + raw messages -> Recording.

A container reader (MCAP, ROS 1 bag, ROS 2 bag) does only what is specific to
its container: it finds the channels (:class:`Channel`: topic, type, message
encoding, stored definition, message count) and the raw serialised messages
of the channels it was asked for (:class:`RawMessages`), verifying what it
reads. It then calls :func:`build_recording`, which

1. builds the types of each distinct definition (``ros1msg``, ``ros2msg``,
   ``ros2idl``): a plain ``.msg`` definition with :mod:`pocli.io.msgdefs` and
   a rosbags typestore built only if a per-message decode needs one, any other
   with rosbags; a missing or unreadable definition of a standard type falls
   back to rosbags' standard typestore with a ``definition_missing`` issue; a
   JSON channel's fields are inferred from its first message;
2. merges the channels of one topic (same type) into one time-ordered stream;
3. decodes the wanted message paths with :mod:`pocli.io.cdr`, chooses each
   signal's clock (header.stamp or log time) and cleans it;
4. returns a :class:`~pocli.recording.Recording` whose ``topics`` describe
   every topic of the file (:class:`~pocli.recording.TopicInfo`) and whose
   ``signal_sources`` say which topic and clock each signal came from.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from pocli._threads import halves
from pocli.errors import RecordingError, UsageError
from pocli.io import ReadOptions
from pocli.io.cdr import (
    BASE,
    NAME,
    SEQUENCE,
    Plan,
    StreamDecoder,
    TopicData,
    decode_topic,
    first_frame_id,
    has_header,
    plans_for,
)
from pocli.io.msgdefs import normalize_msgtype, plain_typesdict
from pocli.io.msgpath import parse_message_path, split_topic
from pocli.recording import DataIssue, Recording, Signal, SignalSource, TopicInfo, clean_clock, clock_rows
from pocli.recording import median as median_of
from pocli.units import parse_unit

__all__ = [
    "DECODED_ENCODINGS",
    "Channel",
    "RawMessages",
    "Streamed",
    "Types",
    "build_recording",
    "error_text",
    "join_recordings",
    "select_topics",
    "stream_channel",
    "types_for",
    "wants_topic",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
ByteMatrix = npt.NDArray[np.uint8]

# Message encoding -> the definition encodings pocli parses for it.
DECODED_ENCODINGS: dict[str, tuple[str, ...]] = {
    "cdr": ("ros2msg", "ros2idl", ""),
    "ros1": ("ros1msg", ""),
    "json": ("jsonschema", ""),
}
_IDL_SEPARATOR = "=" * 80 + "\n"
# Header and log time may differ by transport latency; beyond this it is a finding.
TIME_SOURCE_TOLERANCE_S = 0.05


def error_text(err: BaseException, limit: int = 160) -> str:
    """The first line of a library's error message, shortened, for one-sentence errors."""
    text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclass(frozen=True)
class Channel:
    """One channel (MCAP) or connection (bag) as a container reader found it.

    Parameters
    ----------
    id
        The container's id for it (unique within one call of :func:`build_recording`).
    topic, msgtype
        Topic name and message type as the file names them.
    encoding
        Message encoding: ``"cdr"``, ``"ros1"``, ``"json"``, or what the file
        says (then the topic is reported as unreadable).
    definition, definition_encoding
        The stored message definition and its format (``"ros2msg"``,
        ``"ros2idl"``, ``"ros1msg"``, ``"jsonschema"``; ``""`` = unknown, then
        IDL is recognised by its separator lines).
    count
        Messages the container holds for it, as counted from records the
        reader verified (an index's count is a hint, not this).
    """

    id: int
    topic: str
    msgtype: str
    encoding: str
    definition: str = ""
    definition_encoding: str = ""
    count: int = 0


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

    def __len__(self) -> int:
        return len(self.logs) + sum(int(p[0].shape[0]) for p in self.pieces)

    def topic_parts(self) -> tuple[IntArray, list[bytes | memoryview] | None, list[ByteMatrix] | None]:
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


def wants_topic(topic: str, wanted: Sequence[str] | None) -> bool:
    """Whether a reader must collect ``topic``'s messages for the ``wanted`` paths."""
    return wanted is None or any(split_topic(p, [topic]) is not None for p in wanted)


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


# --------------------------------------------------------------------------
# Typestores from stored definitions


@dataclass(frozen=True)
class Types:
    """The decoding types of one definition: ``typename`` within ``typesdict``/``store``."""

    typename: str
    typesdict: Mapping[str, Any]
    store: Any
    issues: tuple[DataIssue, ...] = ()


def _normalize(msgtype: str) -> str:
    if "/" not in msgtype:
        return msgtype
    plain = normalize_msgtype(msgtype)
    if plain is not None:
        return plain
    from rosbags.typesys.msg import normalize_msgtype as rosbags_normalize

    return rosbags_normalize(msgtype)


def _is_idl(text: str, encoding: str) -> bool:
    return encoding == "ros2idl" or (encoding == "" and text.lstrip().startswith("=") and "IDL: " in text[:200])


def _parse_definition(text: str, encoding: str, typename: str) -> dict[str, Any]:
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    if not text.strip():
        raise ValueError("no definition stored")
    if not _is_idl(text, encoding):
        return dict(get_types_from_msg(text, typename))
    typs: dict[str, Any] = {}
    if text.startswith(f"{_IDL_SEPARATOR}IDL: "):
        for part in text.split(_IDL_SEPARATOR)[1:]:
            typs.update(get_types_from_idl(part.split("\n", 1)[1] if "\n" in part else ""))
    else:
        typs.update(get_types_from_idl(text))
    return typs


class _LazyStore:
    """rosbags' typestore of one plain definition, built when a per-message decode first asks for it.

    The fixed-layout decoder of a standard type never does, so a small audit imports no rosbags.
    """

    def __init__(self, text: str, encoding: str, typename: str) -> None:
        self._args = (text, encoding, typename)
        self._store: Any = None

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):  # copy/pickle probing, or _store before __init__: not the typestore's
            raise AttributeError(name)
        if self._store is None:
            from rosbags.typesys import Stores, get_typestore

            store = get_typestore(Stores.EMPTY)
            store.register(_parse_definition(*self._args))
            self._store = store
        return getattr(self._store, name)


def _plain_types(channel: Channel, typename: str) -> Types | None:
    """The types of a plain ``.msg`` definition without rosbags (:mod:`pocli.io.msgdefs`), or ``None``."""
    text, encoding = channel.definition, channel.definition_encoding
    if encoding not in ("ros2msg", "ros1msg", "") or _is_idl(text, encoding):
        return None
    typesdict = plain_typesdict(text, typename)
    if typesdict is None or _cycle(typesdict, typename) is not None:
        return None  # rosbags parses it (and reports what is wrong with it)
    return Types(typename, typesdict, _LazyStore(text, encoding, typename))


def _cycle(typesdict: Mapping[str, Any], typename: str) -> list[str] | None:
    """A chain of types from ``typename`` back to a type on it, or ``None`` (no recursion)."""
    state: dict[str, int] = {}  # 1 = on the current path, 2 = done
    path: list[str] = []

    def refs(tname: str) -> list[str]:
        out = []
        for _, (node, detail) in typesdict.get(tname, ((), ()))[1]:
            if node == NAME:
                out.append(detail)
            elif node != BASE and detail[0][0] == NAME:
                out.append(detail[0][1])
        return out

    stack: list[tuple[str, list[str]]] = [(typename, refs(typename))]
    state[typename] = 1
    path.append(typename)
    while stack:
        tname, todo = stack[-1]
        if not todo:
            stack.pop()
            path.pop()
            state[tname] = 2
            continue
        nxt = todo.pop()
        if state.get(nxt) == 1:
            return [*path[path.index(nxt) :], nxt]
        if nxt not in state:
            state[nxt] = 1
            path.append(nxt)
            stack.append((nxt, refs(nxt)))
    return None


def _json_typesdict(sample: Any, typename: str) -> dict[str, Any]:
    """Field definitions inferred from one JSON message (numbers become float64)."""
    types: dict[str, Any] = {}

    def struct(obj: dict[str, Any], name: str) -> str:
        fields: list[tuple[str, Any]] = []
        for key, value in obj.items():
            if isinstance(value, bool | int | float):
                fields.append((key, (BASE, ("float64", 0))))
            elif isinstance(value, str):
                fields.append((key, (BASE, ("string", 0))))
            elif isinstance(value, dict):
                fields.append((key, (NAME, struct(value, f"{name}/{key}"))))
            elif isinstance(value, list):
                if value and isinstance(value[0], dict):
                    fields.append((key, (SEQUENCE, ((NAME, struct(value[0], f"{name}/{key}")), 0))))
                elif all(isinstance(v, bool | int | float) for v in value):
                    fields.append((key, (SEQUENCE, ((BASE, ("float64", 0)), 0))))
                else:
                    fields.append((key, (SEQUENCE, ((BASE, ("string", 0)), 0))))
        types[name] = ([], fields)
        return name

    struct(sample if isinstance(sample, dict) else {}, typename)
    return types


def types_for(channel: Channel, where: str, sample: bytes | memoryview | None = None) -> Types:
    """The decoding types of a channel, from its stored definition.

    ``sample`` is the first message of a JSON channel (its fields are inferred
    from it). A definition that is missing or unreadable falls back to rosbags'
    standard typestore (ROS 1 Noetic, ROS 2 Humble) when the type is a standard
    one, with a ``definition_missing`` issue.

    Raises
    ------
    RecordingError
        If the encoding is not decoded, the definition format does not fit the
        encoding, the definition is unreadable and no standard type matches,
        a type contains itself, or a JSON channel's first message is not JSON.
    """
    enc = channel.encoding
    if enc not in DECODED_ENCODINGS:
        raise RecordingError(
            f"{where!r}: topic {channel.topic!r} uses the message encoding {enc!r}, which pocli does "
            "not decode; pocli reads cdr (ROS 2), ros1 and json"
        )
    if channel.definition_encoding not in DECODED_ENCODINGS[enc]:
        raise RecordingError(
            f"{where!r}: topic {channel.topic!r} has {enc} messages with a {channel.definition_encoding!r} "
            "schema; pocli reads ros2msg/ros2idl for cdr, ros1msg for ros1 and jsonschema for json"
        )
    if not channel.msgtype and enc != "json":
        raise RecordingError(
            f"{where!r}: the {enc} topic {channel.topic!r} has no schema, so its messages cannot be "
            "decoded; re-record with message definitions"
        )
    if enc == "json":
        name = channel.msgtype or channel.topic
        obj: Any = {}
        if sample is not None:
            try:
                import json

                obj = json.loads(bytes(sample))
            except (ValueError, UnicodeDecodeError) as err:
                raise RecordingError(
                    f"{where!r}: topic {channel.topic!r} says json but its first message is not JSON "
                    f"({error_text(err)}); re-export the topic"
                ) from err
        return Types(name, _json_typesdict(obj, name), None)
    typename = _normalize(channel.msgtype)
    plain = _plain_types(channel, typename)
    if plain is not None:
        return plain
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.EMPTY)
    issues: tuple[DataIssue, ...] = ()
    try:
        store.register(_parse_definition(channel.definition, channel.definition_encoding, typename))
        if typename not in store.fielddefs:
            raise ValueError(f"the definition does not define {typename} itself")
    except Exception as err:  # rosbags raises several error types on a bad definition
        ros1 = enc == "ros1"
        default = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if typename not in default.fielddefs:
            raise RecordingError(
                f"{where!r}: the message definition of {channel.msgtype} is missing or unreadable "
                f"({error_text(err)}); re-record with the definition stored in the file"
            ) from err
        store = default
        issues = (
            DataIssue(
                "definition_missing",
                f"{where!r}: the definition of {channel.msgtype} in the file is missing or "
                f"unreadable ({error_text(err)}); pocli used the standard "
                f"{'ROS 1 Noetic' if ros1 else 'ROS 2 Humble'} definition",
            ),
        )
    typesdict = dict(store.fielddefs)
    loop = _cycle(typesdict, typename)
    if loop is not None:
        raise RecordingError(
            f"{where!r}: the definition of {channel.msgtype} contains itself ({' -> '.join(loop)}), "
            "which pocli does not decode; re-record with a non-recursive message type"
        )
    return Types(typename, typesdict, store, issues)


@dataclass
class Streamed:
    """A channel decoded while its container was read: its types and the :class:`StreamDecoder` filled."""

    types: Types
    decoder: StreamDecoder


def stream_channel(channel: Channel, wanted: Sequence[str] | None, where: str, total: int) -> Streamed | None:
    """A decoder to feed a channel's messages chunk by chunk, or ``None`` (collect its raw messages).

    Only for ROS 2 / ROS 1 channels whose types and wanted fields resolve; any
    error here is left for :func:`build_recording` to raise (or report) from
    the raw messages, exactly as without streaming.
    """
    if channel.encoding not in ("cdr", "ros1") or total <= 0:
        return None
    try:
        types = types_for(channel, where)
        shell = TopicData(
            channel.topic, types.typename, channel.encoding, types.typesdict, types.store, np.empty(0, np.int64)
        )
        plans = plans_for(shell, wanted, where)
    except Exception:  # whatever fails here fails the same way later, from the raw messages
        return None
    if not plans:
        return None
    return Streamed(types, StreamDecoder(shell, plans, total))


# --------------------------------------------------------------------------
# Channels of one topic -> one stream


def _merge(
    topic: str, channels: Sequence[Channel], messages: Mapping[int, RawMessages], types: Types, encoding: str
) -> TopicData:
    """The channels of one topic (same type) as one stream, ordered by log time."""
    parts = [messages[c.id].topic_parts() for c in channels if c.id in messages]
    if not parts:
        parts = [RawMessages().topic_parts()]
    if len(parts) == 1:
        log_ns, raws, matrix = parts[0]
    else:
        log_ns = np.concatenate([p[0] for p in parts])
        order = np.argsort(log_ns, kind="stable")
        log_ns = log_ns[order]
        mats = [m for p in parts for m in (p[2] or [])]
        if all(p[2] is not None for p in parts) and len({m.shape[1] for m in mats}) == 1:
            raws, matrix = None, [np.concatenate(mats)[order]]
        else:
            flat: list[bytes | memoryview] = []
            for _, rw, ms in parts:
                flat.extend(rw if rw is not None else [r.tobytes() for m in ms or [] for r in m])
            raws, matrix = [flat[i] for i in order.tolist()], None
    return TopicData(
        topic, types.typename, encoding, types.typesdict, types.store, log_ns, raws, matrix, list(types.issues)
    )


def _max_abs(x: IntArray, lo: np.int64, hi: np.int64) -> np.int64:
    """``np.max(np.abs(x))`` of a non-empty int64 array from its minimum and maximum (no ``abs`` copy).

    An ``INT64_MIN`` (whose ``abs`` wraps to itself) takes numpy's own path.
    """
    if lo == np.iinfo(np.int64).min:
        return np.int64(np.max(np.abs(x)))
    return np.int64(max(hi, -lo))


def _clock(
    data: TopicData, header_ns: IntArray | None, options: ReadOptions
) -> tuple[IntArray, str, list[DataIssue], float | None]:
    """``(times, "header" | "log", issues, median log - header offset in s)`` of one topic."""
    issues: list[DataIssue] = []
    want = options.time_source
    if want not in (None, "header", "log"):
        raise UsageError(f"time source {want!r} is not known; use 'header' or 'log'")
    if header_ns is not None and len(header_ns):
        offset = data.log_ns - header_ns
        lo, hi = offset.min(), offset.max()
        # One offset throughout (stamps taken at logging): that is the median, without a pass to find it.
        median = (float(lo) if lo == hi else float(median_of(offset))) * 1e-9
        worst = float(_max_abs(offset, lo, hi)) * 1e-9
        if want == "log":
            return data.log_ns, "log", issues, median
        if header_ns[0] == 0 and not header_ns.any():  # every stamp 0 (the first decides most topics)
            issues.append(
                DataIssue(
                    "header_stamp_zero",
                    f"every header.stamp of {data.topic!r} is 0, so pocli used the log time",
                    data.topic,
                    len(header_ns),
                )
            )
            return data.log_ns, "log", issues, median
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
        return header_ns, "header", issues, median
    if want == "header" and len(data):
        issues.append(
            DataIssue(
                "time_source_fallback",
                f"{data.topic!r} ({data.typename}) has no header, so pocli used the log time "
                "although header time was asked for",
                data.topic,
            )
        )
    return data.log_ns, "log", issues, None


# --------------------------------------------------------------------------
# From channels to a Recording


def build_recording(
    source: str,
    channels: Sequence[Channel],
    messages: Mapping[int, RawMessages],
    options: ReadOptions,
    *,
    issues: Sequence[DataIssue] = (),
    metadata: Mapping[str, str] | None = None,
    release: bool = False,
    streamed: Mapping[int, Streamed] | None = None,
) -> Recording:
    """Decode the channels' messages into a :class:`Recording` keyed by message path.

    Parameters
    ----------
    source
        The file (or bag directory) as the user named it, for messages.
    channels
        Every channel of the file (those not collected still become ``topics``).
    messages
        Raw messages by channel id, for the channels the wanted paths need
        (every channel when ``options.wanted`` is None).
    options
        ``wanted`` paths (each becomes one signal under its exact text; without
        them every numeric leaf of every decodable topic does), ``time_source``,
        ``units``.
    issues, metadata
        What the container reader found (truncation, CRC, index mismatches) and
        whole-file facts (``format``, ``container_reader``).
    release
        Take the raw messages out of ``messages`` (a dict) as each topic is
        merged, and drop each topic's merged bytes once it is decoded, so that
        the bytes of one topic are freed before the next is decoded (peak
        memory); for a reader that does not use ``messages`` afterwards.
    streamed
        Channels the reader already decoded (:func:`stream_channel`), by
        channel id; a topic of one such channel is taken from its decoder
        instead of ``messages`` (with ``release``, taken out of the dict).

    Raises
    ------
    RecordingError
        If a wanted path names a missing topic or field, a topic that cannot
        be decoded, or an array that changes length.
    """
    wanted = options.wanted
    all_issues = list(issues)
    by_topic: dict[str, list[Channel]] = {}
    for ch in sorted(channels, key=lambda c: c.id):
        by_topic.setdefault(ch.topic, []).append(ch)
    select_topics(wanted, sorted(by_topic), source)
    infos: dict[str, TopicInfo] = {}
    cache: dict[tuple[str, str, str, str], Types] = {}
    datas: list[TopicData] = []
    for topic in sorted(by_topic):
        chans = by_topic[topic]
        first = chans[0]
        count = sum(c.count for c in chans)
        infos[topic] = TopicInfo(
            topic, first.msgtype, first.encoding, first.definition, first.definition_encoding, count, len(chans)
        )
        wanted_here = wanted is not None and wants_topic(topic, wanted)
        done = _streamed_topic(topic, chans, streamed, release)
        if done is not None:
            infos[topic] = replace(infos[topic], time_sources=("header", "log") if has_header(done) else ("log",))
            datas.append(done)
            continue
        if not wanted_here and not any(c.id in messages for c in chans):
            continue
        try:
            types = _topic_types(source, topic, chans, messages, cache)
        except RecordingError as err:
            if wanted is not None:
                raise
            all_issues.append(DataIssue("topic_unreadable", str(err), topic, count))
            continue
        data = _merge(topic, chans, messages, types, first.encoding)
        if release and isinstance(messages, dict):
            for c in chans:
                messages.pop(c.id, None)
        infos[topic] = replace(infos[topic], time_sources=("header", "log") if has_header(data) else ("log",))
        datas.append(data)
    signals, sources = _decode(source, datas, infos, options, all_issues)
    t0 = min((int(s.t_ns.min()) for s in signals.values() if len(s)), default=None)
    return Recording(source, signals, all_issues, dict(metadata or {}), t0, infos, sources)


def _streamed_topic(
    topic: str, chans: Sequence[Channel], streamed: Mapping[int, Streamed] | None, release: bool
) -> TopicData | None:
    """The topic as its (one) channel's decoder filled it, or ``None``."""
    if not streamed or len(chans) != 1 or chans[0].id not in streamed:
        return None
    got = streamed[chans[0].id]
    if release and isinstance(streamed, dict):
        streamed.pop(chans[0].id, None)
    done = got.decoder.finish()
    if done is None:
        return None
    log_ns, columns, names = done
    types = got.types
    return TopicData(
        topic,
        types.typename,
        chans[0].encoding,
        types.typesdict,
        types.store,
        log_ns,
        issues=list(types.issues),
        decoded=(columns, names),
        first=got.decoder.first,
    )


def _topic_types(
    source: str,
    topic: str,
    chans: Sequence[Channel],
    messages: Mapping[int, RawMessages],
    cache: dict[tuple[str, str, str, str], Types],
) -> Types:
    found: list[Types] = []
    for ch in chans:
        key = (ch.msgtype, ch.encoding, ch.definition_encoding, ch.definition)
        if ch.encoding == "json":
            key = (*key[:3], f"{key[3]}\0{ch.id}")
        if key not in cache:
            sample = None
            if ch.encoding == "json" and ch.id in messages:
                _, raws, mats = messages[ch.id].topic_parts()
                sample = raws[0] if raws else (mats[0][0].tobytes() if mats else None)
            cache[key] = types_for(ch, source, sample)
        found.append(cache[key])
    if len({t.typename for t in found}) > 1 or len({c.encoding for c in chans}) > 1:
        raise RecordingError(
            f"{source!r}: topic {topic!r} is recorded with different message types or encodings "
            f"({', '.join(sorted({c.msgtype for c in chans}))}), so its messages cannot form one signal; "
            "re-record each type on its own topic"
        )
    return found[0]


def _decode(
    source: str,
    datas: Sequence[TopicData],
    infos: dict[str, TopicInfo],
    options: ReadOptions,
    all_issues: list[DataIssue],
) -> tuple[dict[str, Signal], dict[str, SignalSource]]:
    wanted = options.wanted
    strict = wanted is not None
    pending: list[_Pending] = []
    for k in range(len(datas)):
        data = datas[k]
        if isinstance(datas, list):
            # Decoded below: drop the bytes (and columns decoded while reading).
            datas[k] = replace(data, log_ns=data.log_ns[:0], raws=None, matrix=None, decoded=None)
        if wanted is not None and not len(data):
            raise RecordingError(
                f"{source!r}: topic {data.topic!r} has no messages, so "
                f"{next(w for w in wanted if split_topic(w, [data.topic]))!r} has no samples; "
                "choose a topic that was recorded (see `pocli inspect`)"
            )
        all_issues.extend(data.issues)
        try:
            plans = plans_for(data, wanted, source)
        except RecordingError:
            if strict:
                raise
            continue
        if not plans:
            continue
        decoded = decode_topic(data, plans, source, strict)
        all_issues.extend(decoded.issues)
        data = decoded.data
        t_ns, clock, clock_issues, offset = _clock(data, decoded.header_ns, options)
        all_issues.extend(clock_issues)
        frame = first_frame_id(data) if decoded.header_ns is not None and len(data) else ""
        infos[data.topic] = replace(
            infos[data.topic], decoder=decoded.decoder, frame_id=frame, header_log_offset_s=offset
        )
        for plan in plans:
            got = decoded.values.get(plan.name)
            if got is not None:
                pending.append((plan, got[0], got[1], t_ns, clock, data.topic))
        del decoded, data  # this topic's bytes are not needed while the next topic is decoded
    starts = [int(t.min()) for _, _, _, t, _, _ in pending if len(t)]
    t0 = min(starts) if starts else 0
    # Each signal's clock and values are checked on their own: two halves on two threads for a long run.
    longest = max((p[3].shape[0] for p in pending), default=0)
    checked = halves(longest, pending, lambda p: _signal_of(source, p, t0, options, strict))
    signals: dict[str, Signal] = {}
    sources: dict[str, SignalSource] = {}
    for sig, sig_issues, src in checked:
        all_issues.extend(sig_issues)
        if sig is not None:
            signals[sig.name] = sig
            sources[sig.name] = src
    return signals, sources


_Pending = tuple[Plan, FloatArray, tuple[str, ...], IntArray, str, str]


def _signal_of(
    source: str, pending: _Pending, t0: int, options: ReadOptions, strict: bool
) -> tuple[Signal | None, list[DataIssue], SignalSource]:
    """One decoded signal with its clock cleaned and values checked (``None`` for an empty array), its issues."""
    plan, values, axes, t_ns, clock, topic = pending
    issues: list[DataIssue] = []
    name, unit = plan.name, plan.resolved.unit
    if values.ndim == 2 and values.shape[1] == 0 and values.shape[0]:
        msg = (
            f"{source!r}: the array {name!r} is empty in every message (the recorder did not "
            "fill it), so it gives no signal; use another field or topic"
        )
        if strict:
            raise RecordingError(msg)
        issues.append(DataIssue("empty_array", msg, name, int(values.shape[0])))
        return None, issues, SignalSource(topic, clock)
    rows, clock_issues, step = clock_rows(t_ns, name, t0)
    issues.extend(clock_issues)
    vals = values if rows is None else values[rows]
    source_unit = ""
    declared = options.units.get(name)
    if declared:
        u = parse_unit(declared, f"{source}: {name}")
        if u.factor != 1.0:
            vals = vals * u.factor
        unit, source_unit = u.si, declared
    bad = 0
    if not np.isfinite(vals).all():  # one pass over all values; only then count the rows
        bad = int(np.count_nonzero(~np.isfinite(vals).all(axis=-1) if vals.ndim > 1 else ~np.isfinite(vals)))
    if bad:
        issues.append(DataIssue("non_finite_values", f"{bad} samples of {name!r} are NaN or infinite", name, bad))
    sig = Signal(
        name,
        np.ascontiguousarray(t_ns if rows is None else t_ns[rows], dtype=np.int64),
        np.ascontiguousarray(vals, dtype=np.float64),
        unit,
        source_unit,
        axes,
    ).knows_step(step)
    return sig, issues, SignalSource(topic, clock)


def join_recordings(source: str, parts: Sequence[Recording], options: ReadOptions, fmt: str) -> Recording:
    """One Recording from the files of a split log (a ROS 2 bag of several MCAP files).

    Signals of the same name are concatenated and their clock cleaned again;
    topics are merged (counts added); ``metadata`` is the first part's with
    ``format`` set to ``fmt``.

    Raises
    ------
    RecordingError
        If a wanted path is in none of the parts.
    """
    names = sorted({n for p in parts for n in p.signals})
    topics: dict[str, TopicInfo] = {}
    for p in parts:
        for topic, info in p.topics.items():
            have = topics.get(topic)
            topics[topic] = info if have is None else replace(have, count=have.count + info.count)
    if options.wanted is not None:
        missing = [w for w in options.wanted if w not in names]
        if missing:
            select_topics(missing, sorted(topics), source)
            raise RecordingError(f"{source!r} has no field for {missing[0]!r}; see `pocli inspect`")
        names = list(options.wanted)
    issues: list[DataIssue] = [i for p in parts for i in p.issues]
    metadata = {**(parts[0].metadata if parts else {}), "format": fmt}
    t0 = min(int(p.t0_ns or 0) for p in parts)
    signals: dict[str, Signal] = {}
    sources: dict[str, SignalSource] = {}
    for name in names:
        pieces = [p.signals[name] for p in parts if name in p.signals]
        t = np.concatenate([s.t_ns for s in pieces])
        v = np.concatenate([s.values for s in pieces])
        rows, more = clean_clock(t, name, t0)
        issues.extend(more)
        s0 = pieces[0]
        signals[name] = Signal(name, t[rows], v[rows], s0.unit, s0.source_unit, s0.axes)
        src = next((p.signal_sources[name] for p in parts if name in p.signal_sources), None)
        if src is not None:
            sources[name] = src
    return Recording(source, signals, issues, metadata, t0, topics, sources)
