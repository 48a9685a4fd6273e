"""ROS 1 bags and ROS 2 bags: the containers, verified; decoding is the shared pipeline's.

- ROS 1 ``.bag`` (format 2.0, uncompressed, bz2 or lz4 chunks): the index
  records (ChunkInfo, IndexData) locate the messages with numpy, and every
  record they point at is checked against them (``_index_layout``,
  ``_check_chunk``); on any disagreement, or without an index, the bag is
  walked record by record (``_ros1_walk``) and the issue reported. Chunks are
  decompressed through :func:`pocli.io.compression.decompress`, bounded by
  their stated size and ``ReadOptions.max_chunk_bytes``.
- ROS 2 bag directories (``metadata.yaml`` with SQLite3 ``.db3`` or MCAP
  storage files), or a ``.db3`` file inside one: plain SQLite3 storage is read
  with SQL (one query per wanted topic), compressed bags through
  ``rosbags.rosbag2.Reader``; MCAP storage files are read by
  :mod:`pocli.io.mcap` one by one and joined. Message counts come from the
  storage; ``metadata.yaml``'s are checked against them.

Each reader hands its connections (:class:`~pocli.io.pipeline.Channel`) and
raw messages to :func:`pocli.io.pipeline.build_recording`, which builds the
typestores, merges topics, decodes and builds the Recording.
"""

from __future__ import annotations

import functools
import struct
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from pocli.errors import RecordingError
from pocli.io import ReadOptions
from pocli.io.buffers import rows
from pocli.io.compression import DEFAULT_MAX_CHUNK_BYTES, ChunkError, ClaimError, check_claim, decompress
from pocli.io.msgdefs import normalize_msgtype
from pocli.io.pipeline import Channel, RawMessages, build_recording, error_text, join_recordings, wants_topic
from pocli.recording import DataIssue, Recording

__all__ = ["read_rosbag1", "read_rosbag2"]


class _UnsupportedError(Exception):
    """The indexed ROS 1 reader cannot use this bag; walk it record by record."""


class _MalformedError(_UnsupportedError):
    """A record's lengths or fields do not parse."""


class _IndexMismatchError(_UnsupportedError):
    """An index record disagrees with the records it points at."""


def _fields(buf: Any, pos: int, end: int) -> dict[str, bytes]:
    """The ``key=value`` fields of a record header spanning ``buf[pos:end]``."""
    out: dict[str, bytes] = {}
    while pos < end:
        if pos + 4 > end:
            raise _MalformedError("a header field length runs past the header")
        (n,) = struct.unpack_from("<I", buf, pos)
        if pos + 4 + n > end:
            raise _MalformedError("a header field runs past the header")
        item = bytes(buf[pos + 4 : pos + 4 + n])
        key, sep, value = item.partition(b"=")
        if not sep:
            raise _MalformedError("a header field has no '='")
        out[key.decode("latin-1")] = value
        pos += 4 + n
    return out


def _record(buf: Any, pos: int, end: int | None = None) -> tuple[dict[str, bytes], int, int, int]:
    """(header fields, data start, data length, next record) of the record at ``pos``.

    Raises ``_MalformedError`` when a length runs past ``end`` (default: the buffer's end).
    """
    end = len(buf) if end is None else end
    if pos < 0 or pos + 4 > end:
        raise _MalformedError("a record starts past the end")
    (hl,) = struct.unpack_from("<I", buf, pos)
    hend = pos + 4 + hl
    if hend + 4 > end:
        raise _MalformedError("a record header runs past the end")
    header = _fields(buf, pos + 4, hend)
    if "op" not in header:
        raise _MalformedError("a record header has no op field")
    (dl,) = struct.unpack_from("<I", buf, hend)
    start = hend + 4
    if start + dl > end:
        raise _MalformedError("a record runs past the end")
    return header, start, dl, start + dl


def _u32(h: dict[str, bytes], key: str) -> int:
    value = h.get(key)
    if value is None or len(value) != 4:
        raise _MalformedError(f"a record has no 4-byte {key!r} field")
    return int.from_bytes(value, "little")


def _u64(h: dict[str, bytes], key: str) -> int:
    value = h.get(key)
    if value is None or len(value) != 8:
        raise _MalformedError(f"a record has no 8-byte {key!r} field")
    return int.from_bytes(value, "little")


def _stamp(h: dict[str, bytes]) -> int:
    value = h.get("time")
    if value is None or len(value) != 8:
        raise _MalformedError("a message record has no 8-byte 'time' field")
    sec, nsec = struct.unpack("<II", value)
    return int(sec) * 1_000_000_000 + int(nsec)


def _normalize(msgtype: str) -> str:
    """``pkg/Type`` as ``pkg/msg/Type``, the name ROS 2, rosbags and MCAP use."""
    plain = normalize_msgtype(msgtype)
    if plain is not None:
        return plain
    from rosbags.typesys.msg import normalize_msgtype as rosbags_normalize

    return str(rosbags_normalize(msgtype))


def _connection(h: dict[str, bytes], body: Any) -> Channel:
    """A connection record (op 0x07) as a :class:`Channel` (its count still 0)."""
    try:
        info = _fields(body, 0, len(body))
        topic = h["topic"].decode()
        msgtype = _normalize(info["type"].decode())
        text = info.get("message_definition", b"").decode("utf-8", "replace")
    except (KeyError, UnicodeDecodeError, ValueError, TypeError) as err:
        raise _MalformedError(f"a connection record is malformed ({error_text(err)})") from err
    return Channel(_u32(h, "conn"), topic, msgtype, "ros1", text, "ros1msg")


# The header of a message data record as every ROS 1 writer lays it out: three
# fields op (=0x02), conn (uint32) and time (2 x uint32), in some fixed order
# (rosbag's C++ writer sorts them, rosbags and the Python writer keep op first).
# Record = u32 header length (38) + the fields + u32 data length: 46 bytes.
_MSG_HEAD = 46
_MSG_FIELDS = {"op": (b"op=", 1), "conn": (b"conn=", 4), "time": (b"time=", 8)}


class _Layout(NamedTuple):
    """One field order of a message record's head, as a numpy structured dtype.

    ``words`` cover every byte before the data length except the time: the
    constant bytes and the connection id, so one connection's heads must all
    equal :meth:`expected` word by word. ``time`` (sec and nsec as one uint64)
    must equal the index entry's, ``dl`` is the data length.
    """

    dtype: np.dtype[Any]
    words: tuple[tuple[str, int, int], ...]
    template: bytes
    conn_at: int

    @functools.lru_cache(maxsize=256)  # noqa: B019 (a few layouts, a few connections)
    def expected(self, cid: int) -> list[tuple[str, int]]:
        head = bytearray(self.template)
        head[self.conn_at : self.conn_at + 4] = struct.pack("<I", cid)
        return [(name, int.from_bytes(head[at : at + width], "little")) for name, at, width in self.words]

    def matches(self, row: npt.NDArray[np.uint8]) -> bool:
        """Whether one head has this layout (any connection)."""
        rec = row.view(self.dtype)[0]
        cid = int.from_bytes(bytes(row[self.conn_at : self.conn_at + 4]), "little")
        return all(int(rec[name]) == value for name, value in self.expected(cid))


def _layouts() -> list[_Layout]:
    import itertools

    out = []
    for order in itertools.permutations(_MSG_FIELDS):
        head = bytearray(_MSG_HEAD)
        head[0:4] = struct.pack("<I", _MSG_HEAD - 8)
        pos, where = 4, {}
        for name in order:
            key, size = _MSG_FIELDS[name]
            head[pos : pos + 4 + len(key)] = struct.pack("<I", len(key) + size) + key
            where[name] = pos + 4 + len(key)
            pos = where[name] + size
        head[where["op"]] = 2
        t = where["time"]
        names, formats, offsets = ["time", "dl", "conn"], ["<u8", "<u4", "<u4"], [t, pos, where["conn"]]
        words = []
        # Cover [0, 42) but the time with as few wide integers as fit.
        for lo, hi in ((0, t), (t + 8, pos)):
            at = lo
            while at < hi:
                width = next(w for w in (8, 4, 2, 1) if at + w <= hi)
                names.append(f"w{at}")
                formats.append({8: "<u8", 4: "<u4", 2: "<u2", 1: "u1"}[width])
                offsets.append(at)
                words.append((f"w{at}", at, width))
                at += width
        dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": _MSG_HEAD})
        out.append(_Layout(dtype, tuple(words), bytes(head), where["conn"]))
    return out


_LAYOUTS = _layouts()


def _layout_of(buf: npt.NDArray[np.uint8], at: int) -> _Layout | None:
    row = buf[at : at + _MSG_HEAD]
    found = next((layout for layout in _LAYOUTS if layout.matches(row)), None)
    if found is not None and found is not _LAYOUTS[0]:  # a bag keeps one order: try it first next time
        _LAYOUTS.remove(found)
        _LAYOUTS.insert(0, found)
    return found


class _ChunkIndex(NamedTuple):
    """The IndexData records that follow one chunk: per connection, (sec, nsec, offset) rows."""

    pos: int
    header: dict[str, bytes]
    start: int
    length: int
    entries: dict[int, npt.NDArray[np.uint32]]


def _index_layout(mm: Any, size: int) -> tuple[dict[int, Channel], list[_ChunkIndex], int]:
    """Connections and chunks of an indexed bag, every index record cross-checked.

    The data section is walked chunk by chunk (chunk records and the IndexData
    records after each, no decompression), so a ChunkInfo that points anywhere
    else, a chunk no ChunkInfo lists, or per-connection counts that differ
    between ChunkInfo and IndexData are seen here.

    Raises ``_UnsupportedError`` (unindexed or cut off) or ``_IndexMismatchError``.
    """
    header, _, _, first = _record(mm, 13, size)
    if header.get("op") != b"\x03":
        raise _MalformedError("the bag header record is missing")
    index_pos = _u64(header, "index_pos")
    if index_pos == 0 or index_pos > size:
        raise _UnsupportedError("the bag has no index (index_pos is 0 or past the end)")
    # Index section: connection and chunk info records up to the end of the file.
    conns: dict[int, Channel] = {}
    infos: dict[int, dict[int, int]] = {}
    pos = index_pos
    while pos < size:
        h, start, length, pos = _record(mm, pos, size)
        op = h.get("op")
        if op == b"\x07":
            conn = _connection(h, mm[start : start + length])
            conns.setdefault(conn.id, conn)
        elif op == b"\x06":
            (n,) = (_u32(h, "count"),)
            if length != 8 * n:
                raise _IndexMismatchError(f"a ChunkInfo record lists {n} connections in {length} bytes")
            pairs = np.frombuffer(mm[start : start + length], dtype="<u4").reshape(-1, 2)
            infos[_u64(h, "chunk_pos")] = dict(zip(pairs[:, 0].tolist(), pairs[:, 1].tolist(), strict=True))
        else:
            raise _IndexMismatchError(f"the index section holds a record of op {op!r} at byte {pos}")
    # Data section: chunks, each followed by its IndexData records.
    chunks: list[_ChunkIndex] = []
    pos = first
    while pos < index_pos:
        h, start, length, nxt = _record(mm, pos, index_pos)
        op = h.get("op")
        if op == b"\x05":
            chunks.append(_ChunkIndex(pos, h, start, length, {}))
        elif op == b"\x04":
            if not chunks:
                raise _IndexMismatchError(f"an IndexData record at byte {pos} follows no chunk")
            if _u32(h, "ver") != 1:
                raise _UnsupportedError("an IndexData record of a version other than 1")
            cid, n = _u32(h, "conn"), _u32(h, "count")
            if length != 12 * n:
                raise _IndexMismatchError(f"an IndexData record at byte {pos} lists {n} messages in {length} bytes")
            if cid not in conns:
                raise _IndexMismatchError(
                    f"an IndexData record at byte {pos} indexes connection {cid}, which has no connection record"
                )
            if cid in chunks[-1].entries:
                raise _IndexMismatchError(
                    f"the chunk at byte {chunks[-1].pos} has two IndexData records for connection {cid}"
                )
            chunks[-1].entries[cid] = np.frombuffer(mm[start : start + length], dtype="<u4").reshape(-1, 3)
        elif op != b"\x07":
            raise _UnsupportedError(f"the data section holds a record of op {op!r} outside a chunk")
        pos = nxt
    if pos != index_pos:
        raise _IndexMismatchError(f"the data section ends at byte {pos}, not at the index (byte {index_pos})")
    listed = {c.pos for c in chunks}
    if listed != set(infos):
        stray = sorted(set(infos) - listed)
        detail = (
            f"a ChunkInfo points at byte {stray[0]}, where no chunk starts"
            if stray
            else (f"the chunk at byte {min(listed - set(infos))} has no ChunkInfo")
        )
        raise _IndexMismatchError(detail)
    for c in chunks:
        counts = {cid: e.shape[0] for cid, e in c.entries.items()}
        if counts != {k: v for k, v in infos[c.pos].items() if v}:
            raise _IndexMismatchError(
                f"the ChunkInfo and IndexData records of the chunk at byte {c.pos} count different messages "
                f"per connection ({infos[c.pos]} against {counts})"
            )
    if _u32(header, "chunk_count") != len(chunks) or _u32(header, "conn_count") != len(conns):
        raise _IndexMismatchError(
            f"the bag header counts {_u32(header, 'chunk_count')} chunks and {_u32(header, 'conn_count')} "
            f"connections, the file holds {len(chunks)} and {len(conns)}"
        )
    return conns, chunks, index_pos


def _heads(buf: npt.NDArray[np.uint8], offs: npt.NDArray[np.int64], layout: _Layout) -> npt.NDArray[Any]:
    """The 46-byte heads of the message records at ``offs``, as a structured array.

    Interleaved topics written at fixed rates sit at a constant stride: then the
    heads are a strided view of the chunk, no copy; otherwise one gather.
    """
    n = offs.shape[0]
    first = int(offs[0])
    step = (int(offs[-1]) - first) // (n - 1) if n > 1 else _MSG_HEAD
    if step >= _MSG_HEAD and np.array_equal(offs, first + step * np.arange(n)):
        return np.ndarray((n,), dtype=layout.dtype, buffer=buf, offset=first, strides=(step,))
    if not bool(np.all(offs[1:] > offs[:-1])):
        raise _IndexMismatchError("the IndexData entries of a connection are not in file order")
    return rows(buf, offs, _MSG_HEAD).view(layout.dtype)[:, 0]


def _check_chunk(
    chunk: _ChunkIndex, buf: npt.NDArray[np.uint8], conns: dict[int, Channel], want: set[int] | None = None
) -> dict[int, tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]]:
    """Verify a decompressed chunk against its IndexData; per connection (data starts, data lengths).

    Every entry must point at a message data record of its connection with its
    time and a data length that fits, and together with the chunk's other
    records (connection records) the records must tile the chunk exactly, so no
    message is left unindexed or read twice. Raises ``_IndexMismatchError``
    naming the first disagreement. Entries of connections not in ``want``
    (``None``: all wanted) are checked for their connection id and length only:
    enough that none hides a wanted message.
    """
    total = buf.shape[0]
    where = f"the chunk at byte {chunk.pos}"
    layout: _Layout | None = None
    starts, ends = [], []
    out: dict[int, tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]] = {}
    for cid, index in chunk.entries.items():
        offs = index[:, 2].astype(np.int64)
        if offs.shape[0] == 0:
            continue
        if int(offs.min()) < 0 or int(offs.max()) + _MSG_HEAD > total:
            raise _IndexMismatchError(f"an IndexData entry of connection {cid} points past the end of {where}")
        if layout is None:
            layout = _layout_of(buf, int(offs[0]))
            if layout is None:
                raise _IndexMismatchError(
                    f"the IndexData entry of connection {cid} at offset {int(offs[0])} of {where} points at no "
                    "message data record"
                )
        rec = _heads(buf, offs, layout)
        # The entries' (sec, nsec) as one uint64 each, read in place from the (n, 3) uint32 rows.
        if want is None or cid in want:
            stamps = np.ndarray((offs.shape[0],), "<u8", buffer=index, strides=(12,))
            ok = rec["time"] == stamps
            for name, value in layout.expected(cid):
                ok &= rec[name] == value
        else:
            ok = rec["conn"] == cid
        if not ok.all():
            k = int(np.argmin(ok))
            at = int(offs[k])
            row = buf[at : at + _MSG_HEAD]
            other = int.from_bytes(bytes(row[layout.conn_at : layout.conn_at + 4]), "little")
            if not layout.matches(row):
                detail = "no message data record"
            elif other != cid:
                detail = f"a message of connection {other}"
            else:
                detail = "a message with another time"
            raise _IndexMismatchError(
                f"the IndexData entry of connection {cid} ({conns[cid].topic}) at offset {at} of {where} "
                f"points at {detail}"
            )
        dl = rec["dl"].astype(np.int64)
        begin = offs + _MSG_HEAD
        end = begin + dl
        starts.append(offs)
        ends.append(end)
        out[cid] = (begin, dl)
    _check_tiling(buf, starts, ends, conns, where)
    return out


def _check_tiling(
    buf: npt.NDArray[np.uint8],
    starts: list[npt.NDArray[np.int64]],
    ends: list[npt.NDArray[np.int64]],
    conns: dict[int, Channel],
    where: str,
) -> None:
    """The indexed records and the chunk's other records cover it exactly, once.

    In offset order each indexed record must end where the next one starts;
    where it ends earlier, the bytes between must be records other than
    messages (connection records, checked against the index section's), ending
    exactly at the next indexed record. Then no message hides unindexed, none is
    read twice, and none runs into another.
    """
    total = buf.shape[0]
    s = np.concatenate(starts) if starts else np.empty(0, np.int64)
    e = np.concatenate(ends) if ends else np.empty(0, np.int64)
    if len(starts) > 1:
        # Sort (start, length) pairs packed in one int64 (a chunk is under 4 GiB): cheaper than argsort.
        key = np.sort((s << 32) | (e - s), kind="stable")  # one sorted run per connection: merged in O(n)
        s = key >> 32
        e = s + (key & 0xFFFFFFFF)
    nxt = np.append(s[1:], total)
    if s.shape[0] and int(e[-1]) > total:
        raise _IndexMismatchError(f"a message runs past the end of {where}")
    if bool(np.any(e > nxt)):
        k = int(np.argmax(e > nxt))
        raise _IndexMismatchError(f"the message at offset {int(s[k])} of {where} overlaps the next indexed record")
    gaps = [(0, int(s[0]) if s.shape[0] else total)] if not s.shape[0] or int(s[0]) != 0 else []
    for k in np.flatnonzero(e < nxt).tolist():
        gaps.append((int(e[k]), int(nxt[k])))
    for pos, stop in gaps:
        while pos < stop:
            try:
                h, start, length, after = _record(buf, pos, stop)
            except _MalformedError as err:
                raise _IndexMismatchError(
                    f"{where} holds bytes at offset {pos} that are no record the index accounts for ({err})"
                ) from err
            op = h.get("op")
            if op == b"\x02":
                raise _IndexMismatchError(f"{where} holds a message at offset {pos} that no IndexData entry lists")
            if op == b"\x07":
                conn = _connection(h, buf[start : start + length].tobytes())
                known = conns.get(conn.id)
                if known is None or (known.topic, known.msgtype) != (conn.topic, conn.msgtype):
                    said = f"{known.topic} ({known.msgtype})" if known else "nothing"
                    raise _IndexMismatchError(
                        f"{where} defines connection {conn.id} as {conn.topic} ({conn.msgtype}), "
                        f"the index section as {said}"
                    )
            pos = after


def _max_chunk_bytes(options: ReadOptions) -> int:
    return int(options.max_chunk_bytes)


def _chunk_data(mm: Any, chunk: _ChunkIndex, limit: int, where: str, partial: bool = False) -> bytes:
    """The decompressed records of a chunk, bounded by its stated size and ``limit``.

    Raises ``RecordingError`` if the chunk claims more than ``limit`` and
    ``ChunkError`` if it is corrupt.
    """
    compression = chunk.header.get("compression", b"none").decode("latin-1")
    claimed = _u32(chunk.header, "size")
    try:
        # A claim over the limit or a bomb's ratio refuses the whole bag, not just the chunk.
        check_claim(compression, claimed, chunk.length, limit=limit, where=f"{where} (chunk at byte {chunk.pos})")
    except ClaimError as err:
        raise RecordingError(str(err)) from err
    if compression not in ("none", "bz2", "lz4"):
        raise RecordingError(
            f"{where!r} uses the chunk compression {compression!r}, which ROS 1 bags do not define; "
            "re-record or `rosbag compress` the bag with bz2 or lz4"
        )
    return decompress(
        compression, mm[chunk.start : chunk.start + chunk.length], claimed, limit=limit, where=where, partial=partial
    )


def _ros1_fast(
    path: Path, wanted: tuple[str, ...] | None, limit: int = DEFAULT_MAX_CHUNK_BYTES
) -> tuple[list[Channel], dict[int, RawMessages]]:
    """Read an indexed ROS 1 bag with numpy: index records locate every message.

    The index is a hint: every record it points at is checked (see
    ``_index_layout`` and ``_check_chunk``). Raises ``_IndexMismatchError`` on
    any disagreement and ``_UnsupportedError`` for a bag it does not handle
    (unindexed, cut off, corrupt chunk); the caller then walks the records.
    """
    import mmap

    where = str(path)
    with path.open("rb") as fh:
        # Not closed explicitly: numpy views of it (uncompressed chunks are read in place) may
        # outlive this call in a traceback; the map goes when the last view does.
        mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    size = len(mm)
    conns, chunks, _ = _index_layout(mm, size)
    counts: dict[int, int] = {}
    for c in chunks:
        for cid, e in c.entries.items():
            counts[cid] = counts.get(cid, 0) + int(e.shape[0])
    conn_list = [replace(c, count=counts.get(c.id, 0)) for c in conns.values()]
    want = {c.id for c in conn_list if wants_topic(c.topic, wanted)}
    out = {cid: RawMessages() for cid in want}
    whole = np.frombuffer(mm, dtype=np.uint8) if size else np.empty(0, np.uint8)
    # Every chunk is checked, also one whose index lists no wanted connection: an index that
    # leaves a connection out of a chunk altogether is seen only in the chunk's records.
    for chunk in sorted(chunks, key=lambda c: c.pos):
        try:
            if chunk.header.get("compression", b"none") == b"none":
                # Nothing to decompress: check the size claim, then read the records where they lie.
                _check_claim(chunk, limit, where)
                buf = whole[chunk.start : chunk.start + chunk.length]
            else:
                buf = np.frombuffer(_chunk_data(mm, chunk, limit, where), dtype=np.uint8)
        except ChunkError as err:
            raise _UnsupportedError(f"the chunk at byte {chunk.pos} is corrupt ({err})") from err
        located = _check_chunk(chunk, buf, conns, want)
        for cid, (begin, dl) in located.items():
            if cid not in want:
                continue
            index = chunk.entries[cid]
            log_ns = index[:, 0].astype(np.int64) * 1_000_000_000 + index[:, 1].astype(np.int64)
            if np.all(dl == dl[0]):
                out[cid].pieces.append((log_ns, rows(buf, begin, int(dl[0]))))
            else:
                msgs: list[bytes | memoryview] = [
                    buf[b : b + n].tobytes() for b, n in zip(begin.tolist(), dl.tolist(), strict=True)
                ]
                out[cid].pieces.append((log_ns, msgs))
    return conn_list, out


def _check_claim(chunk: _ChunkIndex, limit: int, where: str) -> None:
    """An uncompressed chunk's ``size`` must be its length (and within ``limit``)."""
    claimed = _u32(chunk.header, "size")
    if claimed > limit:
        raise RecordingError(
            f"{where!r} has a chunk (at byte {chunk.pos}) that claims {claimed} bytes, over the "
            f"limit of {limit} bytes; raise --max-chunk-bytes if the file is genuine"
        )
    if claimed != chunk.length:
        raise ChunkError(
            f"{where!r}: the uncompressed chunk at byte {chunk.pos} is {chunk.length} bytes, not {claimed}"
        )


@dataclass
class _Walk:
    """What a record-by-record walk of a ROS 1 bag found."""

    conns: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    out: dict[int, RawMessages] = field(default_factory=dict)
    messages: int = 0
    complete: int = 13
    size: int = 0
    indexed: bool = False
    corrupt: list[str] = field(default_factory=list)


def _ros1_walk(path: Path, wanted: tuple[str, ...] | None, limit: int = DEFAULT_MAX_CHUNK_BYTES) -> _Walk:
    """Read a ROS 1 bag record by record, up to its last complete message, trusting no index.

    For bags whose index is missing, cut off or wrong: connection records sit
    in the chunks, so the data section alone is enough. A partly written last
    chunk gives the messages it completes; a chunk that does not decompress or
    whose records do not parse is skipped and listed in ``corrupt``.
    """
    import mmap

    where = str(path)
    found = _Walk()
    # Messages of connections not defined yet (a connection record may follow them).
    pending: dict[int, RawMessages] = {}

    def add_conn(h: dict[str, bytes], body: Any) -> None:
        conn = _connection(h, body)
        found.conns.setdefault(conn.id, conn)

    def add_message(h: dict[str, bytes], body: bytes) -> None:
        cid = _u32(h, "conn")
        stamp = _stamp(h)
        found.messages += 1
        found.counts[cid] = found.counts.get(cid, 0) + 1
        conn = found.conns.get(cid)
        if conn is None:
            got = pending.setdefault(cid, RawMessages())
        elif wants_topic(conn.topic, wanted):
            got = found.out.setdefault(cid, RawMessages())
        else:
            return
        got.logs.append(stamp)
        got.raws.append(body)

    def walk(buf: bytes, at_byte: int, cut: bool) -> None:
        at = 0
        while at < len(buf):
            try:
                h, start, length, nxt = _record(buf, at)
                op = h.get("op")
                if op == b"\x07":
                    add_conn(h, buf[start : start + length])
                elif op == b"\x02":
                    add_message(h, buf[start : start + length])
            except _MalformedError as err:
                if not cut:
                    found.corrupt.append(
                        f"the chunk at byte {at_byte} has a malformed record at offset {at} ({err}); "
                        f"its last {len(buf) - at} bytes were skipped"
                    )
                return
            at = nxt

    with path.open("rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        size = found.size = len(mm)
        pos = 13
        while pos + 4 <= size:
            try:
                h, start, length, nxt = _record(mm, pos, size)
            except _MalformedError:
                # The last record is cut off: a chunk gives what it completes.
                try:
                    (hl,) = struct.unpack_from("<I", mm, pos)
                    h = _fields(mm, pos + 4, pos + 4 + hl) if pos + 4 + hl <= size else {}
                    if h.get("op") == b"\x05" and pos + 8 + hl <= size:
                        body = pos + 8 + hl
                        chunk = _ChunkIndex(pos, h, body, size - body, {})
                        walk(_chunk_data(mm, chunk, limit, where, partial=True), pos, True)
                except (_MalformedError, ChunkError, struct.error):
                    pass
                break
            op = h.get("op")
            try:
                if op == b"\x05":
                    try:
                        data = _chunk_data(mm, _ChunkIndex(pos, h, start, length, {}), limit, where)
                    except ChunkError as err:
                        found.corrupt.append(f"the chunk at byte {pos} does not decompress ({error_text(err)})")
                    else:
                        walk(data, pos, False)
                elif op == b"\x07":
                    add_conn(h, mm[start : start + length])
                elif op == b"\x02":
                    add_message(h, mm[start : start + length])
                elif op == b"\x03":
                    found.indexed = _u64(h, "index_pos") != 0
            except _MalformedError as err:
                found.corrupt.append(f"the record at byte {pos} is malformed ({err})")
            pos = found.complete = nxt
    for cid, got in pending.items():
        conn = found.conns.get(cid)
        if conn is not None and wants_topic(conn.topic, wanted):
            mine = found.out.setdefault(cid, RawMessages())
            mine.logs[:0], mine.raws[:0] = got.logs, got.raws
    for cid, conn in list(found.conns.items()):
        found.conns[cid] = replace(conn, count=found.counts.get(cid, 0))
    return found


def _walk_issues(where: str, found: _Walk, reason: _UnsupportedError) -> list[DataIssue]:
    """The issues of a walked bag: why the index was not used, what was lost."""
    issues: list[DataIssue] = []
    lost = found.size - found.complete
    if isinstance(reason, _IndexMismatchError):
        issues.append(
            DataIssue(
                "index_mismatch",
                f"{where!r}: the index disagrees with the records ({reason}); pocli ignored the index and read "
                f"the bag record by record ({found.messages} messages); `rosbag reindex` on a copy rebuilds it",
                "",
                found.messages,
            )
        )
    elif lost or not found.indexed:
        issues.append(
            DataIssue(
                "truncated",
                f"{where!r} has no complete index (the recording was cut off or never closed); pocli "
                f"recovered {found.messages} complete messages, and the last {lost} of {found.size} bytes "
                f"({100.0 * lost / max(found.size, 1):.3g}%) are an incomplete record; `rosbag reindex` "
                "rebuilds the index",
                "",
                found.messages,
            )
        )
    for text in found.corrupt:
        issues.append(DataIssue("corrupt_chunk", f"{where!r}: {text}; the messages in it are lost"))
    orphans = sum(n for cid, n in found.counts.items() if cid not in found.conns)
    if orphans:
        issues.append(
            DataIssue(
                "unknown_channel",
                f"{orphans} messages of {where!r} refer to a connection the bag never defines; pocli skipped them",
                "",
                orphans,
            )
        )
    return issues


def _empty_error(where: str, what: str) -> RecordingError:
    return RecordingError(f"{where!r} {what}; record some data or check that the recorder was running")


def read_rosbag1(path: Path, options: ReadOptions) -> Recording:
    """Read a ROS 1 bag into a :class:`Recording` keyed by message path.

    The index records locate the messages, and every record they point at is
    checked; a bag whose index is missing, cut off or wrong is read record by
    record instead (issues ``truncated``, ``index_mismatch``).

    Raises
    ------
    RecordingError
        If the bag is empty, not a bag, corrupt, holds no messages, a chunk
        claims more than ``max_chunk_bytes``, a container check fails under
        ``strict``, or a wanted topic or field does not exist or cannot be
        decoded.
    """
    where = str(path)
    if path.is_file() and path.stat().st_size == 0:
        raise RecordingError(f"{where!r} is empty (0 bytes); re-record or re-export it")
    with path.open("rb") as fh:
        magic = fh.read(13)
    if magic != b"#ROSBAG V2.0\n":
        raise RecordingError(
            f"{where!r} cannot be read as a ROS 1 bag (it does not start with '#ROSBAG V2.0'); "
            "check the file or its suffix (ROS 1 bags of format 1.2 need `rosbag fix`)"
        )
    limit = _max_chunk_bytes(options)
    reason: _UnsupportedError | None
    try:
        channels, collected = _ros1_fast(path, options.wanted, limit)
    except _UnsupportedError as err:
        # Drop the traceback (and what it was raised from): its frames hold the chunk just refused.
        reason = err.with_traceback(None)
        reason.__cause__ = reason.__context__ = None
    else:
        reason = None
    if reason is not None:
        return _read_walked(path, options, limit, reason)
    if sum(c.count for c in channels) == 0:
        raise _empty_error(where, "holds no messages")
    metadata = {"format": "rosbag1", "container_reader": "pocli (index records, verified, numpy)"}
    return build_recording(where, channels, collected, options, metadata=metadata)


def _read_walked(path: Path, options: ReadOptions, limit: int, reason: _UnsupportedError) -> Recording:
    """A Recording from a record-by-record walk of a bag the indexed reader refused."""
    where = str(path)
    try:
        found = _ros1_walk(path, options.wanted, limit)
    except (_MalformedError, OSError) as err:
        raise RecordingError(
            f"{where!r} cannot be read as a ROS 1 bag ({error_text(err)}); the file is corrupt "
            "or cut off, try `rosbag reindex` on a copy"
        ) from err
    issues = _walk_issues(where, found, reason)
    channels = list(found.conns.values())
    if not any(c.count for c in channels):
        detail = "; ".join(i.message for i in issues)
        raise RecordingError(
            f"{where!r} holds no complete message pocli can read"
            + (f" ({detail})" if detail else "")
            + "; check that it is a complete ROS 1 bag (`rosbag reindex` repairs an unindexed one)"
        )
    _strict(options, issues)
    metadata = {"format": "rosbag1", "container_reader": "pocli (record walk)"}
    return build_recording(where, channels, found.out, options, issues=issues, metadata=metadata)


_CONTAINER_CODES = ("index_mismatch", "corrupt_chunk", "unknown_channel")


def _strict(options: ReadOptions, issues: list[DataIssue]) -> None:
    """Under ``strict``, a failed container check is an error, not an issue."""
    if options.strict:
        for issue in issues:
            if issue.code in _CONTAINER_CODES:
                raise RecordingError(f"{issue.message} (--strict makes this an error)")


# --------------------------------------------------------------------------
# ROS 2


def _bag_dir(path: Path) -> Path:
    if path.is_dir():
        return path
    if (path.parent / "metadata.yaml").is_file():
        return path.parent
    raise RecordingError(
        f"{str(path)!r} has no metadata.yaml next to it, so pocli cannot read it as a ROS 2 bag; "
        "give the bag directory (with metadata.yaml), or run `ros2 bag reindex` on it"
    )


def read_rosbag2(path: Path, options: ReadOptions) -> Recording:
    """Read a ROS 2 bag (directory, or a ``.db3`` file in one) into a :class:`Recording`.

    Message counts come from the storage (SQLite ``count(*)``, the MCAP
    reader's records); ``metadata.yaml``'s counts are checked against them
    (issue ``index_mismatch``).

    Raises
    ------
    RecordingError
        If the bag is malformed, a ``.db3`` is not a readable SQLite database,
        the bag holds no messages, or a wanted topic or field does not exist
        or cannot be decoded.
    """
    bag = _bag_dir(path)
    where = str(bag)
    info = _bag_info(bag)
    stated = _stated_counts(bag, info)
    if str(info.get("storage_identifier", "sqlite3")) == "mcap":
        return _read_mcap_bag(bag, options, stated)
    fast = _sqlite_bag(bag, info, options.wanted)
    if fast is not None:
        channels, collected = fast
        reader = "pocli (sqlite3, one query per topic)"
    else:
        channels, collected = _rosbags_bag(bag, info, options.wanted)
        reader = "rosbags"
    if sum(c.count for c in channels) == 0:
        raise _empty_error(where, "holds no messages (its storage has no message rows)")
    issues = _count_issues(where, channels, stated)
    _strict(options, issues)
    metadata = {"format": "rosbag2", "container_reader": reader}
    return build_recording(where, channels, collected, options, issues=issues, metadata=metadata)


def _bag_info(bag: Path) -> dict[str, Any]:
    from pocli.io.bagmeta import is_yaml_error, load_metadata

    try:
        info = load_metadata((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    except Exception as err:
        if not isinstance(err, (OSError, KeyError, TypeError, UnicodeDecodeError)) and not is_yaml_error(err):
            raise
        raise RecordingError(
            f"{str(bag)!r}: metadata.yaml cannot be read ({error_text(err)}); check the bag directory"
        ) from err
    if not isinstance(info, dict):
        raise RecordingError(f"{str(bag)!r}: metadata.yaml has no rosbag2_bagfile_information; check the bag")
    return info


def _stated_counts(bag: Path, info: dict[str, Any]) -> dict[str, int]:
    """metadata.yaml's message count per topic: a hint, checked against the storage."""
    counts: dict[str, int] = {}
    try:
        for entry in info.get("topics_with_message_count", []) or []:
            name = str(entry["topic_metadata"]["name"])
            counts[name] = counts.get(name, 0) + int(entry.get("message_count", 0) or 0)
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise RecordingError(
            f"{str(bag)!r}: metadata.yaml lists its topics in a shape pocli does not know ({error_text(err)}); "
            "check the bag directory (`ros2 bag reindex` rewrites metadata.yaml)"
        ) from err
    return counts


def _count_issues(where: str, channels: list[Channel], stated: dict[str, int]) -> list[DataIssue]:
    """``index_mismatch`` for each topic whose metadata.yaml count differs from the storage's."""
    held: dict[str, int] = {}
    for c in channels:
        held[c.topic] = held.get(c.topic, 0) + c.count
    issues = []
    for topic in sorted(set(held) | set(stated)):
        said, has = stated.get(topic), held.get(topic, 0)
        if said is None or said == has:
            continue
        issues.append(
            DataIssue(
                "index_mismatch",
                f"{where!r}: metadata.yaml counts {said} messages on {topic}, but its storage holds {has}; "
                "pocli used the storage (`ros2 bag reindex` rewrites metadata.yaml)",
                topic,
                abs(said - has),
            )
        )
    return issues


def _integers(text: bytes, n: int) -> npt.NDArray[np.int64]:
    """``n`` comma-separated integers (an SQLite ``group_concat``) as an int64 array."""
    values = np.fromstring(text.decode("ascii"), dtype=np.int64, sep=",")
    if values.shape[0] != n:  # fromstring stops quietly at anything unexpected
        values = np.array(text.split(b","), dtype=np.int64)
    return values


def _connect(db_path: Path) -> Any:
    import sqlite3

    db = sqlite3.connect(f"file:{db_path}?immutable=1", uri=True)
    db.text_factory = bytes
    return db


def _db_error(db_path: Path, err: Exception) -> RecordingError:
    return RecordingError(
        f"{str(db_path)!r} is not a readable SQLite database ({error_text(err)}); the file is corrupt or cut "
        "off, restore it from the recording machine"
    )


def _file_query(db: Any, db_path: Path, topic_ids: list[int]) -> dict[int, RawMessages]:
    """The wanted topics of one .db3 file, each concatenated by SQLite in one scan.

    ``group_concat`` over a topic's rows (a table scan, so in id = recording
    order) hands back its timestamps as one text and its messages as one byte
    string, so no Python object is made per message. A topic whose messages
    differ in size is fetched row by row.
    """
    # Map the file rather than copy its pages through SQLite's cache (about 20% faster).
    db.execute(f"PRAGMA mmap_size = {max(db_path.stat().st_size, 1)}")
    out: dict[int, RawMessages] = {tid: RawMessages() for tid in topic_ids}
    for tid in topic_ids:
        n, size, stamps, data = db.execute(
            "SELECT count(*), max(length(data)), group_concat(timestamp), "
            "group_concat(data, x'') FROM messages WHERE topic_id = ?",
            (tid,),
        ).fetchone()
        if not n:
            continue
        log_ns = _integers(stamps, n)
        # No length exceeds the largest, so the total is n * largest only if all are equal.
        if size and data is not None and len(data) == n * size and log_ns.shape[0] == n:
            out[tid].pieces.append((log_ns, np.frombuffer(data, dtype=np.uint8).reshape(n, size)))
            continue
        rows_ = db.execute("SELECT timestamp, data FROM messages WHERE topic_id = ? ORDER BY id", (tid,)).fetchall()
        if len(rows_) != n:
            raise RecordingError(f"{str(db_path)!r} gave {len(rows_)} rows of topic {tid}, then {n}; it is corrupt")
        out[tid].pieces.append((np.fromiter((r[0] for r in rows_), np.int64, len(rows_)), [r[1] for r in rows_]))
    return out


def _row_counts(db: Any, topic_ids: list[int], known: dict[int, int]) -> dict[int, int]:
    """Message rows per topic id of one .db3: ``known`` ones as given, the rest counted.

    ``count(*)`` of the whole table is cheap (SQLite walks its smallest index);
    one topic left unknown is that total minus the known ones, more are
    counted one query each.
    """
    counts = {tid: known[tid] for tid in topic_ids if tid in known}
    rest = [tid for tid in topic_ids if tid not in known]
    if not rest:
        return counts
    (total,) = db.execute("SELECT count(*) FROM messages").fetchone()
    if len(rest) == 1:
        counts[rest[0]] = int(total) - sum(counts.values())
        return counts
    for tid in rest:
        (n,) = db.execute("SELECT count(*) FROM messages WHERE topic_id = ?", (tid,)).fetchone()
        counts[tid] = int(n)
    return counts


def _sqlite_bag(
    bag: Path, info: dict[str, Any], wanted: tuple[str, ...] | None
) -> tuple[list[Channel], dict[int, RawMessages]] | None:
    """Channels (counted from the storage) and raw messages of a SQLite3 bag, without rosbags.

    Returns ``None`` (use rosbags) for compressed bags or a schema it does not
    expect. A bag without stored definitions gives channels without one (the
    pipeline falls back to the standard typestore).

    Raises
    ------
    RecordingError
        If a ``.db3`` is not a readable SQLite database.
    """
    import sqlite3

    if str(info.get("compression_mode", "") or "").lower() not in ("", "none"):
        return None
    files = [bag / str(f) for f in info.get("relative_file_paths", []) or []]
    if not files or not all(f.suffix == ".db3" and f.is_file() for f in files):
        return None
    by_name: dict[str, Channel] = {}
    counts: dict[str, int] = {}
    collected: dict[int, RawMessages] = {}
    for f in files:
        try:
            db = _connect(f)
            try:
                tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
                if not {b"messages", b"topics"} <= tables:
                    return None
                defs: dict[str, tuple[str, str]] = {}
                if b"message_definitions" in tables:
                    for t, e, d in db.execute(
                        "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
                    ):
                        defs[_text(t)] = (_text(e), _text(d))
                topics = db.execute("SELECT id, name, type, serialization_format FROM topics").fetchall()
                ids: dict[int, str] = {}
                for tid, raw_name, raw_type, fmt in topics:
                    name, msgtype = _text(raw_name), _text(raw_type)
                    if name not in by_name:
                        enc, text = defs.get(msgtype, ("", ""))
                        if enc not in ("ros2msg", "ros2idl") or not text.strip():
                            enc, text = "", ""
                        by_name[name] = Channel(len(by_name), name, msgtype, _text(fmt), text, enc)
                    ids[int(tid)] = name
                want = [tid for tid, name in ids.items() if wants_topic(name, wanted)]
                got = _file_query(db, f, want) if want else {}
                rows_ = _row_counts(db, list(ids), {tid: len(raw) for tid, raw in got.items()})
            finally:
                db.close()
        except sqlite3.OperationalError:
            return None  # a schema it does not expect: rosbags may know it
        except sqlite3.DatabaseError as err:  # "file is not a database", "database disk image is malformed"
            raise _db_error(f, err) from err
        for tid, n in rows_.items():
            counts[ids[tid]] = counts.get(ids[tid], 0) + n
        for tid, raw in got.items():
            collected.setdefault(by_name[ids[tid]].id, RawMessages()).pieces.extend(raw.pieces)
    return [replace(c, count=counts.get(c.topic, 0)) for c in by_name.values()], collected


def _text(value: Any) -> str:
    return value.decode("utf-8", "replace") if isinstance(value, bytes) else str(value)


def _rosbags_bag(
    bag: Path, info: dict[str, Any], wanted: tuple[str, ...] | None
) -> tuple[list[Channel], dict[int, RawMessages]]:
    """Channels and raw messages of a ROS 2 bag through rosbags (compressed bags).

    Counts of the topics read are the messages rosbags gave; the others are
    counted with SQL where the ``.db3`` files are plain, else metadata.yaml's.
    """
    import sqlite3

    from rosbags.rosbag2 import Reader, ReaderError

    where = str(bag)
    try:
        with Reader(bag) as reader:
            conns = list(reader.connections)
            want = [c for c in conns if wants_topic(c.topic, wanted)]
            collected = _collect(reader, want)
    except ReaderError as err:
        raise RecordingError(f"{where!r} cannot be read as a ROS 2 bag ({error_text(err)}); check the bag") from err
    except sqlite3.DatabaseError as err:
        raise RecordingError(
            f"{where!r} has a storage file that is not a readable SQLite database ({error_text(err)}); "
            "the file is corrupt or cut off"
        ) from err
    except (OSError, EOFError) as err:
        raise RecordingError(f"{where!r} cannot be read ({error_text(err)}); check the bag") from err
    except RecordingError:
        raise
    except Exception as err:  # rosbags' storage plugins and decompressors raise their own types
        raise RecordingError(f"{where!r} cannot be read as a ROS 2 bag ({error_text(err)}); check the bag") from err
    counted = _plain_counts(bag, info)
    channels: list[Channel] = []
    for c in conns:
        fmt = getattr(getattr(c.msgdef, "format", None), "name", "")
        enc = {"MSG": "ros2msg", "IDL": "ros2idl"}.get(str(fmt), "")
        text = str(getattr(c.msgdef, "data", "") or "")
        ext = getattr(c, "ext", None)
        count = len(collected[c.id]) if c.id in collected else counted.get(c.topic, int(c.msgcount))
        channels.append(
            Channel(c.id, c.topic, c.msgtype, str(getattr(ext, "serialization_format", "cdr")), text, enc, count)
        )
    # Several connections of one topic: the SQL count is per topic, so keep it on the first.
    seen: set[str] = set()
    for k, ch in enumerate(channels):
        if ch.id not in collected and ch.topic in counted:
            channels[k] = replace(ch, count=0 if ch.topic in seen else counted[ch.topic])
        seen.add(ch.topic)
    return channels, collected


def _plain_counts(bag: Path, info: dict[str, Any]) -> dict[str, int]:
    """Message rows per topic name of the bag's plain ``.db3`` files (``{}`` if they are not)."""
    import sqlite3

    files = [bag / str(f) for f in info.get("relative_file_paths", []) or []]
    if not files or not all(f.suffix == ".db3" and f.is_file() for f in files):
        return {}
    counts: dict[str, int] = {}
    for f in files:
        try:
            db = _connect(f)
            try:
                for name, n in db.execute(
                    "SELECT topics.name, count(*) FROM messages JOIN topics ON topics.id = messages.topic_id "
                    "GROUP BY topics.name"
                ):
                    counts[_text(name)] = counts.get(_text(name), 0) + int(n)
            finally:
                db.close()
        except sqlite3.Error:
            return {}
    return counts


def _collect(reader: Any, conns: list[Any]) -> dict[int, RawMessages]:
    out = {c.id: RawMessages() for c in conns}
    if not conns:
        return out
    for conn, timestamp, raw in reader.messages(connections=conns):
        got = out[conn.id]
        got.logs.append(timestamp)
        got.raws.append(raw)
    return out


def _read_mcap_bag(bag: Path, options: ReadOptions, stated: dict[str, int]) -> Recording:
    """A ROS 2 bag with MCAP storage: read its files with pocli's MCAP reader and join them."""
    from pocli.io.mcap import read_mcap

    files = sorted(bag.glob("*.mcap"))
    if not files:
        raise RecordingError(f"{str(bag)!r} says MCAP storage but holds no .mcap file; check the bag")
    if len(files) == 1:
        rec = read_mcap(files[0], options)
        rec.metadata["format"] = "rosbag2 (mcap storage)"
    else:
        parts = []
        errors = []
        for f in files:
            try:
                parts.append(read_mcap(f, options))
            except RecordingError as err:
                errors.append(str(err))
        if not parts:
            raise RecordingError(f"{str(bag)!r}: none of its MCAP files can be read ({errors[0]})")
        rec = join_recordings(str(bag), parts, options, "rosbag2 (mcap storage, split)")
        for text in errors:
            rec.issues.append(DataIssue("topic_unreadable", f"{str(bag)!r}: a storage file was skipped: {text}"))
    held = [Channel(k, t, i.msgtype, i.encoding, count=i.count) for k, (t, i) in enumerate(sorted(rec.topics.items()))]
    issues = _count_issues(str(bag), held, stated)
    _strict(options, issues)
    rec.issues.extend(issues)
    return rec
