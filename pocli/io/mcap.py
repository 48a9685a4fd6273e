"""MCAP reader: ROS 2 (CDR), ROS 1 and JSON message encodings, verified as it is read.

pocli parses the MCAP records itself (the format is a flat sequence of
``opcode, length, body`` records; https://mcap.dev/spec) rather than through
``mcap.reader``, for three reasons:

- speed: with a summary (ChunkIndex + MessageIndex records) the messages of a
  wanted channel are located with numpy from the index and gathered out of each
  decompressed chunk in one step, without a Python object per message;
- robustness: files without a summary, with schemas and channels only in the
  data section, with padded records, or cut off by a crash are read by one
  linear walk, which stops at the last complete message and says how much it
  recovered (python ``mcap`` 1.6 raises on several of these);
- trust: nothing the file says is taken on faith.

What is verified (all on by default; ``ReadOptions.strict`` turns every failed
check into an error):

- every chunk's ``uncompressed_crc`` (CRC-32 of its decompressed records; 0 =
  not set), on the worker threads that decompress it; a chunk that fails is
  left out and reported (``crc_mismatch``, with the time span and messages
  lost), as is one that does not decompress (``corrupt_chunk``); the
  data-section CRC of the DataEnd record and the summary CRC of the Footer,
  when set;
- decompression is bounded (:func:`pocli.io.compression.decompress`): a chunk
  may claim at most ``ReadOptions.max_chunk_bytes`` and gives no more than it
  claims; at most a few chunks (and 256 MiB of claims) are in flight at once;
- indexes are hints: each ChunkIndex must point at a Chunk record with the
  same length, times, compression and sizes; each MessageIndex at a
  MessageIndex record of its channel behind its chunk; each index entry at a
  Message record inside the chunk of that channel with that log time and a
  length that fits; the indexed messages and the Schema/Channel records between
  them must tile each chunk, and the chunks and their indexes the data section
  (so no message is outside the index). All of it is checked with numpy over
  the offsets, each chunk's entries on the worker thread that decompressed it
  (which also decodes its streamed channels), taken in file order by the
  calling thread, which raises the first error where a one-thread read
  would. On any disagreement pocli reads the file by the linear walk instead
  and reports ``index_mismatch`` saying what disagreed. Statistics counts are
  compared, never used.

Message definitions come from the file's Schema records; typestores, topic
merging and the Recording are :mod:`pocli.io.pipeline`, decoding
:mod:`pocli.io.cdr`.
"""

from __future__ import annotations

import contextlib
import itertools
import mmap
import os
import struct
from collections import deque
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field, replace
from enum import IntEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from concurrent.futures import Future

from pocli._crc import crc32
from pocli._crc import load as load_crc
from pocli.errors import RecordingError
from pocli.io import ReadOptions
from pocli.io.buffers import rows
from pocli.io.cdr import ByteMatrix, StreamDecoder
from pocli.io.compression import DEFAULT_MAX_CHUNK_BYTES, ChunkError, decompress
from pocli.io.pipeline import Channel, RawMessages, Streamed, build_recording, stream_channel, wants_topic
from pocli.recording import DataIssue, Recording

__all__ = ["McapContents", "Opcode", "read_mcap", "sample_mcap", "scan_mcap"]


_T = TypeVar("_T")
MAGIC = b"\x89MCAP0\r\n"


class Opcode(IntEnum):
    """MCAP record opcodes (https://mcap.dev/spec#records)."""

    HEADER = 0x01
    FOOTER = 0x02
    SCHEMA = 0x03
    CHANNEL = 0x04
    MESSAGE = 0x05
    CHUNK = 0x06
    MESSAGE_INDEX = 0x07
    CHUNK_INDEX = 0x08
    ATTACHMENT = 0x09
    ATTACHMENT_INDEX = 0x0A
    STATISTICS = 0x0B
    METADATA = 0x0C
    METADATA_INDEX = 0x0D
    SUMMARY_OFFSET = 0x0E
    DATA_END = 0x0F


# Plain ints for the record loops (an IntEnum comparison costs an attribute lookup).
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL = 1, 2, 3, 4
_OP_MESSAGE, _OP_CHUNK, _OP_MESSAGE_INDEX, _OP_CHUNK_INDEX = 5, 6, 7, 8
_OP_STATISTICS, _OP_DATA_END = 11, 15
_IN_CHUNK = (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE)
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")  # channel, sequence, log_time, publish_time
_MSG_HEAD = 9 + 22  # record header + message fields before the payload
# Decompressed chunks held at once (besides the one being gathered): count and bytes.
_AHEAD = 4
_AHEAD_BYTES = 256 << 20
# The file bytes behind the chunks read are checked (CRC) and their pages dropped in steps of this.
_PASS_STEP = 8 << 20
# ... and at most this much at once (a stretch of chunks not read, e.g. a camera topic's, included).
_CRC_PIECE = 64 << 20
# Less than this to decompress and check is read on the calling thread (no pool to start, no
# concurrent.futures to import: a small file's start-up).
_THREADED_BYTES = 8 << 20


@dataclass(frozen=True)
class _Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class _Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str


@dataclass(frozen=True)
class _ChunkIndex:
    message_start_time: int
    message_end_time: int
    start: int
    length: int
    message_index_offsets: dict[int, int]
    message_index_length: int
    compression: str
    compressed_size: int
    uncompressed_size: int


@dataclass(frozen=True)
class _Chunk:
    """A Chunk record's header, and where its compressed records lie in the file."""

    message_start_time: int
    message_end_time: int
    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    data_start: int
    data_end: int
    cut: bool = False  # the file ends inside the chunk


@dataclass
class McapContents:
    """What a scan of an MCAP file found, before decoding.

    ``counts`` is messages per channel id (of the chunks read and verified, or
    of the verified index for chunks no wanted channel needed); ``collected``
    holds the raw messages of the channels that were asked for.
    """

    profile: str = ""
    schemas: dict[int, _Schema] = field(default_factory=dict)
    channels: dict[int, _Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    collected: dict[int, RawMessages] = field(default_factory=dict)
    issues: list[DataIssue] = field(default_factory=list)
    unknown_channel_messages: int = 0
    indexed: bool = False
    # (index into ``issues``, first and last log time lost), made relative to t0 later.
    lost_spans: list[tuple[int, int, int]] = field(default_factory=list)
    # A sampled read (``sample_mcap``): per channel id, the log-time spans of the chunks read.
    sampled: dict[int, list[tuple[int, int]]] | None = None
    # Channels decoded chunk by chunk while read (instead of ``collected``), by channel id.
    streamed: dict[int, Streamed] = field(default_factory=dict)


class _IndexMismatchError(Exception):
    """The summary's indexes disagree with the records: read the data section instead."""


class _StreamFallbackError(Exception):
    """A channel decoded while read turned out not to have one fixed layout: read it again, raw."""

    def __init__(self, cid: int) -> None:
        super().__init__(cid)
        self.cid = cid


def _string(buf: Any, pos: int, end: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    if pos + 4 + n > end:
        raise ValueError("a string runs past the end of its record")
    return bytes(buf[pos + 4 : pos + 4 + n]).decode("utf-8", "replace"), pos + 4 + n


def _schema(body: Any) -> _Schema:
    end = len(body)
    (sid,) = struct.unpack_from("<H", body, 0)
    name, pos = _string(body, 2, end)
    encoding, pos = _string(body, pos, end)
    (n,) = struct.unpack_from("<I", body, pos)
    if pos + 4 + n > end:
        raise ValueError("a schema's data runs past the end of its record")
    return _Schema(sid, name, encoding, bytes(body[pos + 4 : pos + 4 + n]))


def _channel(body: Any) -> _Channel:
    end = len(body)
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, pos = _string(body, 4, end)
    encoding, pos = _string(body, pos, end)
    return _Channel(cid, sid, topic, encoding)


def _chunk_index(body: Any) -> _ChunkIndex:
    end = len(body)
    t0, t1, start, length, nmap = struct.unpack_from("<QQQQI", body, 0)
    pos = 36
    if pos + nmap > end or nmap % 10:
        raise ValueError("a chunk index's offset map runs past its record")
    offsets: dict[int, int] = {}
    stop = pos + nmap
    while pos < stop:
        cid, off = struct.unpack_from("<HQ", body, pos)
        offsets[cid] = off
        pos += 10
    (index_length,) = struct.unpack_from("<Q", body, pos)
    compression, pos = _string(body, pos + 8, end)
    csize, usize = struct.unpack_from("<QQ", body, pos)
    return _ChunkIndex(t0, t1, start, length, offsets, index_length, compression, csize, usize)


def _chunk_header(buf: Any, body: int, end: int) -> _Chunk:
    """The header of the Chunk record whose body starts at ``body`` and ends at ``end`` (or the file's end)."""
    t0, t1, usize, crc = struct.unpack_from("<QQQI", buf, body)
    compression, pos = _string(buf, body + 28, end)
    (n,) = struct.unpack_from("<Q", buf, pos)
    stop = pos + 8 + n
    return _Chunk(t0, t1, usize, crc, compression, pos + 8, min(stop, end), stop > end)


class _Scanner:
    """One pass over an MCAP file that collects what the caller wants, verifying it."""

    def __init__(
        self,
        path: Path,
        wanted: tuple[str, ...] | None,
        *,
        strict: bool = False,
        max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES,
        sample: bool = False,
    ) -> None:
        self.path = path
        # Read only a few chunks per channel (first, middle, last): ``pocli inspect``.
        self.sample = sample
        self._rank: dict[int, dict[int, int]] = {}
        self._last_rank: dict[int, int] = {}
        self.where = str(path)
        self.wanted_paths = wanted
        self.strict = strict
        self.limit = max_chunk_bytes
        self.out = McapContents()
        self._wanted: dict[int, bool] = {}
        # (position, CRC) of the DataEnd record, found while verifying the layout.
        self.data_end: tuple[int, int] | None = None
        # Schemas and channels of a summary not used, for channels whose record a bad chunk took.
        self.seed: tuple[dict[int, _Schema], dict[int, _Channel]] = ({}, {})
        # Channels not to decode while reading (a fixed layout did not hold for them).
        self.no_stream: set[int] = set()

    def wanted(self, cid: int) -> bool:
        known = self._wanted.get(cid)
        if known is not None:
            return known
        ch = self.out.channels.get(cid)
        if ch is None:
            return False
        answer = wants_topic(ch.topic, self.wanted_paths)
        self._wanted[cid] = answer
        return answer

    def collected(self, cid: int) -> RawMessages:
        got = self.out.collected.get(cid)
        if got is None:
            got = self.out.collected[cid] = RawMessages()
        return got

    def problem(self, code: str, message: str, count: int = 0, span: tuple[int, int] | None = None) -> None:
        """A failed check: an issue, or with ``strict`` an error."""
        if self.strict:
            raise RecordingError(f"{message} (--strict makes this an error; without it pocli reports it and goes on)")
        if span is not None:
            self.out.lost_spans.append((len(self.out.issues), span[0], span[1]))
        self.out.issues.append(DataIssue(code, message, "", count))

    # -- chunks ---------------------------------------------------------------

    def unpack(self, mm: Any, chunk: _Chunk, keep_pages: bool = False) -> tuple[bytes | None, str]:
        """The verified records of a chunk, or ``(None, why)``; runs on worker threads.

        Decompression and the CRC both release the GIL, so chunks are checked
        while the main thread gathers the previous one. The chunk's file pages
        are dropped after, unless ``keep_pages`` (the caller drops them).
        """
        # A view of the mapped file, not a copy; released before the map can be closed.
        data = memoryview(mm)[chunk.data_start : chunk.data_end]
        try:
            records = decompress(
                chunk.compression, data, chunk.uncompressed_size, limit=self.limit, where=self.where, partial=chunk.cut
            )
        except ChunkError as err:
            return None, str(err)
        finally:
            data.release()
            if not keep_pages:
                _release(mm, chunk.data_start, chunk.data_end)
        if chunk.uncompressed_crc and not chunk.cut and crc32(records) != chunk.uncompressed_crc:
            return None, "crc"
        return records, ""

    def excluded(self, chunk: _Chunk, why: str, count: int | None) -> None:
        """Report a chunk left out (CRC mismatch, or it does not decompress)."""
        span_s = (chunk.message_end_time - chunk.message_start_time) * 1e-9
        lost = f"{count} messages" if count is not None else "its messages"
        times = (
            f"log time {chunk.message_start_time} to {chunk.message_end_time} ns, {span_s:.6g} s; "
            "a gap in every topic it holds"
        )
        if why == "crc":
            self.problem(
                "crc_mismatch",
                f"{self.where!r} has a chunk whose records do not match their CRC (corrupt bytes); "
                f"pocli left out {lost} ({times})",
                count or 0,
                (chunk.message_start_time, chunk.message_end_time),
            )
        else:
            self.problem(
                "corrupt_chunk",
                f"{why}; pocli left out {lost} ({times})",
                count or 0,
                (chunk.message_start_time, chunk.message_end_time),
            )

    # -- linear walk -------------------------------------------------------

    def inner(self, buf: Any, start: int, end: int) -> tuple[int, bool]:
        """Walk records in ``buf[start:end]``; return (messages read, cut short or malformed)."""
        pos = start
        count = 0
        counts = self.out.counts
        channels = self.out.channels
        while pos < end:
            if pos + 9 > end:
                return count, True
            op, length = _REC.unpack_from(buf, pos)
            body = pos + 9
            if body + length > end or op == 0:
                return count, True
            if op == _OP_MESSAGE:
                if length < 22:
                    return count, True
                cid, _, log_time, _ = _MSG.unpack_from(buf, body)
                count += 1
                if cid not in channels and cid in self.seed[1]:
                    channels[cid] = self.seed[1][cid]
                if cid not in channels:
                    self.out.unknown_channel_messages += 1
                else:
                    counts[cid] = counts.get(cid, 0) + 1
                    if self.wanted(cid):
                        got = self.collected(cid)
                        got.logs.append(log_time)
                        got.raws.append(buf[body + 22 : body + length])
            elif op == _OP_SCHEMA:
                s = _schema(buf[body : body + length])
                self.out.schemas.setdefault(s.id, s)
            elif op == _OP_CHANNEL:
                c = _channel(buf[body : body + length])
                channels.setdefault(c.id, c)
            pos = body + length
        return count, False

    def walk(self, mm: Any, size: int) -> None:
        pos = 8
        messages = 0
        truncated_at: int | None = None
        ended = False
        data_crc = 0
        while pos < size:
            if pos + 9 > size:
                truncated_at = pos
                break
            op, length = _REC.unpack_from(mm, pos)
            body = pos + 9
            if op in (_OP_FOOTER, _OP_DATA_END):
                if op == _OP_DATA_END and length >= 4 and body + 4 <= size:
                    (data_crc,) = struct.unpack_from("<I", mm, body)
                    self.check_data_crc(mm, pos, data_crc)
                ended = True
                break
            if body + length > size:
                truncated_at = pos
                if op == _OP_CHUNK and size - body > 40:
                    messages += self.partial_chunk(mm, body, size)
                break
            if op == _OP_HEADER:
                self.out.profile, _ = _string(mm, body, body + length)
            elif op == _OP_CHUNK:
                messages += self.chunk(mm, body, length)
            elif op in (_OP_MESSAGE, _OP_SCHEMA, _OP_CHANNEL):
                n, bad = self.inner(mm, pos, body + length)
                if bad:
                    raise ValueError(f"a record at byte {pos} is malformed")
                messages += n
            pos = body + length
        if truncated_at is None and not ended:
            truncated_at = pos
        if truncated_at is not None:
            lost = size - truncated_at
            self.out.issues.append(
                DataIssue(
                    "truncated",
                    f"{self.where!r} ends without its footer (the recording was cut off); pocli "
                    f"recovered {messages} complete messages from the first "
                    f"{truncated_at} of {size} bytes, and the last {lost} bytes "
                    f"({100.0 * lost / size:.3g}%) could not be read",
                    "",
                    messages,
                )
            )

    def chunk_records(self, mm: Any, body: int, length: int, partial: bool = False) -> tuple[bytes, int]:
        """The decompressed records of the chunk whose body starts at ``body`` (no CRC check)."""
        chunk = _chunk_header(mm, body, body + length)
        records = decompress(
            chunk.compression,
            mm[chunk.data_start : chunk.data_end],
            chunk.uncompressed_size,
            limit=self.limit,
            where=self.where,
            partial=partial or chunk.cut,
        )
        return records, chunk.uncompressed_size

    def chunk(self, mm: Any, body: int, length: int) -> int:
        try:
            chunk = _chunk_header(mm, body, body + length)
        except (struct.error, ValueError):
            self.problem("corrupt_chunk", f"{self.where!r} has a chunk with a malformed header; pocli left it out")
            return 0
        records, why = self.unpack(mm, chunk)
        if records is None:
            self.excluded(chunk, why, None)
            return 0
        try:
            n, cut = self.inner(records, 0, len(records))
        except (struct.error, ValueError):
            n, cut = 0, True
        if cut:
            self.problem(
                "corrupt_chunk",
                f"{self.where!r} has a chunk whose records are malformed after message {n}; "
                "pocli kept the messages before that",
            )
        return n

    def partial_chunk(self, mm: Any, body: int, size: int) -> int:
        try:
            chunk = _chunk_header(mm, body, size)
            records, _ = self.unpack(mm, replace(chunk, cut=True))
        except (RecordingError, struct.error, ValueError):
            return 0
        if records is None:
            return 0
        n, _ = self.inner(records, 0, len(records))
        return n

    def check_data_crc(self, mm: Any, data_end: int, crc: int) -> None:
        """The DataEnd record's CRC of every byte before it (0 = not set)."""
        if crc and _file_crc(mm, data_end) != crc:
            self.problem(
                "crc_mismatch",
                f"{self.where!r}: the data section does not match the CRC of its DataEnd record "
                "(corrupt bytes outside the chunks, or in a chunk's compressed bytes); the chunks "
                "pocli read passed their own checks",
            )

    # -- indexed path -------------------------------------------------------

    def summary(self, mm: Any, size: int) -> tuple[list[_ChunkIndex], int | None] | None:
        """Parse the summary section; ``None`` when the file has none.

        Raises
        ------
        _IndexMismatchError
            If the summary is malformed or fails its CRC.
        """
        if size < 8 + 9 + 20 + 8 or bytes(mm[size - 8 : size]) != MAGIC:
            return None
        footer = size - 8 - 29
        op, length = _REC.unpack_from(mm, footer)
        if op != _OP_FOOTER or length < 20:
            return None
        summary_start, offset_start, summary_crc = struct.unpack_from("<QQI", mm, footer + 9)
        if summary_start == 0:
            return None
        if not 8 <= summary_start <= footer or (offset_start and not summary_start <= offset_start <= footer):
            raise _IndexMismatchError("the footer points outside the file")
        if summary_crc and crc32(mm[summary_start : footer + 9 + 16]) != summary_crc:
            raise _IndexMismatchError("the summary section does not match its CRC")
        end = offset_start if offset_start else footer
        chunks: list[_ChunkIndex] = []
        message_count: int | None = None
        pos = summary_start
        try:
            while pos + 9 <= end:
                op, length = _REC.unpack_from(mm, pos)
                body = pos + 9
                if body + length > end:
                    raise _IndexMismatchError(f"a summary record at byte {pos} runs past the summary")
                rec = mm[body : body + length]
                if op == _OP_SCHEMA:
                    s = _schema(rec)
                    self.out.schemas.setdefault(s.id, s)
                elif op == _OP_CHANNEL:
                    c = _channel(rec)
                    self.out.channels.setdefault(c.id, c)
                elif op == _OP_CHUNK_INDEX:
                    chunks.append(_chunk_index(rec))
                elif op == _OP_STATISTICS:
                    (message_count,) = struct.unpack_from("<Q", rec, 0)
                pos = body + length
        except (struct.error, ValueError) as err:
            raise _IndexMismatchError(f"a summary record is malformed ({err})") from err
        return chunks, message_count

    def verify_layout(self, mm: Any, size: int, chunks: list[_ChunkIndex]) -> dict[int, _Chunk]:
        """Check each ChunkIndex against its Chunk record and that chunks + indexes tile the data section.

        Returns the chunk headers by start offset.

        Raises
        ------
        _IndexMismatchError
            On the first disagreement.
        """
        heads: dict[int, _Chunk] = {}
        pos = 8
        for ci in chunks:
            if ci.start < pos or ci.length < 9 or ci.start + ci.length + ci.message_index_length > size:
                raise _IndexMismatchError(f"a chunk index points at byte {ci.start}, outside the data section")
            self.gap(mm, pos, ci.start)
            op, length = _REC.unpack_from(mm, ci.start)
            if op != _OP_CHUNK or 9 + length != ci.length:
                raise _IndexMismatchError(f"the chunk index for byte {ci.start} points at no chunk of its length")
            try:
                head = _chunk_header(mm, ci.start + 9, ci.start + 9 + length)
            except (struct.error, ValueError) as err:
                raise _IndexMismatchError(f"the chunk at byte {ci.start} is malformed ({err})") from err
            if head.cut or (head.message_start_time, head.message_end_time, head.compression) != (
                ci.message_start_time,
                ci.message_end_time,
                ci.compression,
            ):
                raise _IndexMismatchError(f"the chunk at byte {ci.start} has other times or compression than its index")
            if (head.data_end - head.data_start, head.uncompressed_size) != (ci.compressed_size, ci.uncompressed_size):
                raise _IndexMismatchError(f"the chunk at byte {ci.start} has other sizes than its index")
            index_start = ci.start + 9 + length
            index_end = index_start + ci.message_index_length
            for cid, off in ci.message_index_offsets.items():
                if not index_start <= off <= index_end - 15:
                    raise _IndexMismatchError(
                        f"the message index of channel {cid} for the chunk at byte {ci.start} lies outside "
                        "the chunk's index records"
                    )
                op, ilen = _REC.unpack_from(mm, off)
                (icid,) = struct.unpack_from("<H", mm, off + 9)
                (n,) = struct.unpack_from("<I", mm, off + 11)
                if op != _OP_MESSAGE_INDEX or icid != cid or n % 16 or ilen < 6 + n or off + 9 + ilen > index_end:
                    raise _IndexMismatchError(
                        f"the message index of channel {cid} for the chunk at byte {ci.start} points at "
                        "another record (or another channel's index)"
                    )
            heads[ci.start] = head
            pos = index_end
        # Between the last chunk's indexes and DataEnd: only records that hold no message.
        self.gap(mm, pos, size, stop_at_end=True)
        return heads

    def gap(self, mm: Any, start: int, end: int, stop_at_end: bool = False) -> None:
        """The records in ``[start, end)`` between indexed chunks: none may be a message or a chunk."""
        pos = start
        while pos < end:
            if pos + 9 > end:
                raise _IndexMismatchError(f"the record at byte {pos} runs into an indexed chunk")
            op, length = _REC.unpack_from(mm, pos)
            if stop_at_end and op == _OP_DATA_END:
                if length >= 4:
                    self.data_end = (pos, struct.unpack_from("<I", mm, pos + 9)[0])
                return
            if op in (_OP_MESSAGE, _OP_CHUNK) or op == 0:
                kind = "message" if op == _OP_MESSAGE else "chunk" if op == _OP_CHUNK else "malformed record"
                raise _IndexMismatchError(f"a {kind} at byte {pos} is in no chunk index")
            if pos + 9 + length > end:
                raise _IndexMismatchError(f"the record at byte {pos} runs into an indexed chunk")
            if op == _OP_HEADER:
                with contextlib.suppress(struct.error, ValueError):
                    self.out.profile, _ = _string(mm, pos + 9, pos + 9 + length)
            pos += 9 + length
        if stop_at_end:
            raise _IndexMismatchError("the data section has no DataEnd record after its last chunk")

    def index_sizes(self, mm: Any, ci: _ChunkIndex) -> dict[int, int]:
        """Index entries per channel of a chunk, from its MessageIndex headers (checked by :meth:`verify_layout`)."""
        return {cid: struct.unpack_from("<I", mm, off + 11)[0] // 16 for cid, off in ci.message_index_offsets.items()}

    @staticmethod
    def message_indexes(mm: Any, ci: _ChunkIndex) -> dict[int, npt.NDArray[np.uint64]]:
        """``(log_time, offset)`` rows of each channel of a chunk (verified by :meth:`verify_layout`).

        The rows are copied out of the map (its pages are dropped by :class:`_Passed`).
        """
        out: dict[int, npt.NDArray[np.uint64]] = {}
        for cid, off in ci.message_index_offsets.items():
            (n,) = struct.unpack_from("<I", mm, off + 11)
            out[cid] = np.frombuffer(mm[off + 15 : off + 15 + n], dtype="<u8").reshape(-1, 2)
        return out

    def verify_entries(
        self, buf: npt.NDArray[np.uint8], records: bytes, start: int, entries: dict[int, npt.NDArray[np.uint64]]
    ) -> dict[int, _Found]:
        """Check every index entry against the decompressed chunk (numpy over the offsets).

        The 31 header bytes of every indexed message are read (a strided view
        when a channel's messages repeat at a constant stride, else one gather);
        each must be a Message record of the indexed channel and time whose
        length fits, and the indexed messages plus the Schema/Channel records
        between them must tile the chunk. Returns the verified entries per channel.

        Raises
        ------
        _IndexMismatchError
            On the first disagreement.
        """
        size = buf.shape[0]
        out: dict[int, _Found] = {}
        for cid, rows_ in entries.items():
            if rows_.shape[0]:
                run = _run_of(records, size, cid, rows_)
                out[cid] = _Found(rows_, run) if run is not None else self.entries_of(buf, records, start, cid, rows_)
        # The indexed messages and the Schema/Channel records between them must tile the chunk.
        if not out:
            self.walk_holes(records, [(0, size)], start)
            return out
        tiled = _tiling(list(out.values()))
        if tiled is not None:
            self.walk_holes(records, [(0, tiled[0]), (tiled[1], size)], start)
            return out
        starts = [f.offs for f in out.values()]
        stops = [f.offs + (9 + 22) + f.lens for f in out.values()]
        first = np.concatenate(starts) if len(starts) > 1 else starts[0]
        last = np.concatenate(stops) if len(stops) > 1 else stops[0]
        order = np.argsort(first, kind="stable")
        first, last = first[order], last[order]
        if int(last[-1]) > size or np.any(first[1:] < last[:-1]):
            raise _IndexMismatchError(f"indexed messages overlap or run past the chunk at byte {start}")
        gaps = np.flatnonzero(first[1:] != last[:-1])
        holes = [(0, int(first[0]))] + [(int(last[i]), int(first[i + 1])) for i in gaps.tolist()]
        holes.append((int(last[-1]), size))
        self.walk_holes(records, holes, start)
        return out

    @staticmethod
    def entries_of(
        buf: npt.NDArray[np.uint8], records: bytes, start: int, cid: int, rows_: npt.NDArray[np.uint64]
    ) -> _Found:
        """One channel's index entries checked one by one (any layout); see :meth:`verify_entries`."""
        size = buf.shape[0]
        if int(rows_[:, 1].max()) > size - _MSG_HEAD:
            raise _IndexMismatchError(f"an index entry of channel {cid} points past the chunk at byte {start}")
        offs = rows_[:, 1].astype(np.int64)
        op, lens, chans, log_ns = _message_heads(records, buf, offs)
        if not (np.all(op == _OP_MESSAGE) and np.all(chans == cid)):
            raise _IndexMismatchError(
                f"the index of channel {cid} points at messages of another channel, or at no message "
                f"(chunk at byte {start})"
            )
        if not np.array_equal(log_ns, rows_[:, 0]):
            raise _IndexMismatchError(
                f"an index entry of channel {cid} has another time than its message (chunk at byte {start})"
            )
        if int(lens.min()) < 22 or int(lens.max()) > size:
            raise _IndexMismatchError(
                f"an indexed message of channel {cid} has a length that does not fit (chunk at byte {start})"
            )
        return _Found(rows_, None, offs, lens.astype(np.int64) - 22, log_ns.astype(np.int64))

    @staticmethod
    def walk_holes(records: bytes, holes: list[tuple[int, int]], start: int) -> None:
        """The bytes of a chunk no index entry covers: only whole Schema and Channel records."""
        for a, b in holes:
            pos = a
            while pos < b:
                if pos + 9 > b:
                    raise _IndexMismatchError(f"the chunk at byte {start} has records the index does not account for")
                op, length = _REC.unpack_from(records, pos)
                if op not in (_OP_SCHEMA, _OP_CHANNEL) or pos + 9 + length > b:
                    what = "a message" if op == _OP_MESSAGE else "records"
                    raise _IndexMismatchError(f"the chunk at byte {start} holds {what} no index entry points at")
                pos += 9 + length

    def indexed(self, mm: Any, size: int) -> bool:
        """Read through the summary's indexes; ``False`` if the file has none.

        Raises
        ------
        _IndexMismatchError
            If they disagree with the records (the caller walks instead).
        """
        found = self.summary(mm, size)
        if found is None:
            return False
        chunks, message_count = found
        if not chunks:
            return False
        chunks = sorted(chunks, key=lambda c: c.start)
        if any(not ci.message_index_offsets for ci in chunks) or any(
            cid not in self.out.channels for ci in chunks for cid in ci.message_index_offsets
        ):
            return False  # chunks without message indexes, or channels only in the data section: walk
        heads = self.verify_layout(mm, size, chunks)
        # The data-section CRC (of every byte before DataEnd) in file order, behind the chunks read.
        check_crc = self.data_end is not None and self.data_end[1] and not self.sample
        passed = _Passed(mm, self.data_end[0] if check_crc and self.data_end is not None else None)
        self.indexed_chunks(mm, chunks, heads, message_count, passed)
        last = chunks[-1]
        passed.to(max(last.start + last.length + last.message_index_length, passed.crc_end or 0), final=True)
        crc_ok = not check_crc or self.data_end is None or passed.crc == self.data_end[1]
        if not crc_ok:
            self.problem(
                "crc_mismatch",
                f"{self.where!r}: the data section does not match the CRC of its DataEnd record "
                "(corrupt bytes outside the chunks, or in a chunk's compressed bytes); the chunks "
                "pocli read passed their own checks",
            )
        self.out.indexed = True
        return True

    def indexed_chunks(
        self,
        mm: Any,
        chunks: list[_ChunkIndex],
        heads: dict[int, _Chunk],
        message_count: int | None,
        passed: _Passed,
    ) -> None:
        # Entries per channel of each chunk from its MessageIndex headers; the entries themselves
        # are read chunk by chunk as each is checked (not all held at once).
        sizes = [self.index_sizes(mm, ci) for ci in chunks]
        counts = self.out.counts
        total = 0
        todo: list[tuple[int, _ChunkIndex]] = []
        chosen = self.sampled_chunks(sizes) if self.sample else None
        for k, (ci, size_k) in enumerate(zip(chunks, sizes, strict=True)):
            if chosen is not None and k not in chosen:
                read_it = False
            else:
                read_it = any(self.wanted(cid) and n for cid, n in size_k.items())
            if read_it:
                todo.append((k, ci))
            else:  # not read: its counts are the (layout-verified) index's
                for cid, n in size_k.items():
                    counts[cid] = counts.get(cid, 0) + n
                    total += n

        streams = self.streams(todo, sizes)
        # The row of each streamed channel's first message in each chunk read, if no chunk is left out.
        places: dict[int, list[tuple[int, StreamDecoder, int]]] = {}
        rows_at = dict.fromkeys(streams, 0)
        for k, _ in todo:
            places[k] = [(cid, streams[cid].decoder, rows_at[cid]) for cid in streams if sizes[k].get(cid)]
            for cid in streams:
                rows_at[cid] += sizes[k].get(cid, 0)

        def check(item: tuple[int, _ChunkIndex]) -> _Checked:
            # On the worker thread that decompressed the chunk, while it is in that core's cache.
            k, ci = item
            records, why = self.unpack(mm, heads[ci.start], keep_pages=True)
            if records is None:
                return _Checked(None, why)
            ent = self.message_indexes(mm, ci)
            buf = np.frombuffer(records, dtype=np.uint8)
            found = self.verify_entries(buf, records, ci.start, ent)
            blocks: dict[int, _Prefilled] = {}
            for cid, decoder, at in places[k]:
                entry = found.get(cid)
                got = _block(buf, records, entry) if entry is not None else None
                if got is not None:
                    blocks[cid] = (*got, at if decoder.prefill(*got, at) else None)
            return _Checked(records, why, ent, buf, found, blocks)

        jobs = _prefetch(check, todo, weight=lambda item: item[1].uncompressed_size)
        try:
            for (k, ci), checked in zip(todo, jobs, strict=True):
                passed.to(ci.start)
                n_chunk = sum(sizes[k].values())
                records = checked.records
                if records is None:
                    self.excluded(heads[ci.start], checked.why, n_chunk)
                    continue
                buf = checked.buf
                for cid, e in checked.entries.items():
                    counts[cid] = counts.get(cid, 0) + int(e.shape[0])
                total += n_chunk
                for cid, entry in checked.found.items():
                    if self.wanted(cid):
                        st = streams.get(cid)
                        if st is not None:
                            if _feed(st, buf, records, entry, checked.blocks.get(cid)):
                                continue
                            if st.decoder.filled:  # decoded in bulk so far, but not this chunk: read it again raw
                                raise _StreamFallbackError(cid)
                            del streams[cid]
                            self.no_stream.add(cid)
                        log_ns = entry.log_ns
                        self.gather(cid, buf, records, entry.offs, entry.lens, log_ns)
                        if self.out.sampled is not None and log_ns.shape[0]:
                            self.sampled_span(cid, k, int(log_ns.min()), int(log_ns.max()))
        finally:
            jobs.close()
        for cid, st in list(streams.items()):
            if not st.decoder.filled:  # every chunk of it was left out: no messages, as without streaming
                del streams[cid]
            elif st.decoder.finish() is None:  # rosbags disagrees with the layout: read it again raw
                raise _StreamFallbackError(cid)
        lost = sum(i.count for i in self.out.issues if i.code in ("crc_mismatch", "corrupt_chunk"))
        if message_count is not None and message_count != total + lost:
            self.problem(
                "index_mismatch",
                f"{self.where!r}: its statistics count {message_count} messages but its chunks hold "
                f"{total + lost}; pocli used the messages it found (the statistics are stale)",
            )

    def streams(self, todo: list[tuple[int, _ChunkIndex]], sizes: list[dict[int, int]]) -> dict[int, Streamed]:
        """Decoders for the wanted channels to decode chunk by chunk (sized from the verified index).

        Not for a sampled read, a topic of several channels (merged by time
        from raw messages) or a channel that failed to stream before.
        """
        if self.sample:
            return self.out.streamed
        totals: dict[int, int] = {}
        for k, _ in todo:
            for cid, n in sizes[k].items():
                totals[cid] = totals.get(cid, 0) + n
        per_topic: dict[str, int] = {}
        for ch in self.out.channels.values():
            per_topic[ch.topic] = per_topic.get(ch.topic, 0) + 1
        for cid, total in totals.items():
            chan = self.out.channels.get(cid)
            if chan is None or cid in self.no_stream or not self.wanted(cid) or per_topic[chan.topic] != 1:
                continue
            st = stream_channel(_pipeline_channel(self.out, chan), self.wanted_paths, self.where, total)
            if st is not None:
                self.out.streamed[cid] = st
        return self.out.streamed

    def sampled_chunks(self, sizes: list[dict[int, int]]) -> set[int]:
        """The chunks a sampled read decompresses: each wanted channel's first, middle and last."""
        self.out.sampled = {}
        having: dict[int, list[int]] = {}
        for k, size_k in enumerate(sizes):
            for cid, n in size_k.items():
                if n and self.wanted(cid):
                    having.setdefault(cid, []).append(k)
        chosen: set[int] = set()
        for ks in having.values():
            chosen.update((ks[0], ks[len(ks) // 2], ks[-1]))
        # Each channel's chunks in order: a run of sampled chunks that follow each other is one window.
        self._rank = {cid: {k: r for r, k in enumerate(ks)} for cid, ks in having.items()}
        self._last_rank = {}
        return chosen

    def sampled_span(self, cid: int, k: int, first: int, last: int) -> None:
        """Note that chunk ``k`` gave channel ``cid`` messages from ``first`` to ``last`` (log ns)."""
        if self.out.sampled is None:
            return
        spans = self.out.sampled.setdefault(cid, [])
        rank = self._rank.get(cid, {}).get(k)
        if spans and rank is not None and self._last_rank.get(cid) == rank - 1:
            spans[-1] = (min(spans[-1][0], first), max(spans[-1][1], last))
        else:
            spans.append((first, last))
        if rank is not None:
            self._last_rank[cid] = rank

    def gather(
        self,
        cid: int,
        buf: npt.NDArray[np.uint8],
        records: bytes,
        offs: npt.NDArray[np.int64],
        lens: npt.NDArray[np.int64],
        log_ns: npt.NDArray[np.int64],
    ) -> None:
        got = self.collected(cid)
        start = offs + _MSG_HEAD
        if np.all(lens == lens[0]):
            got.pieces.append((log_ns, rows(buf, start, int(lens[0]))))
        else:
            pairs = zip(start.tolist(), lens.tolist(), strict=True)
            msgs: list[bytes | memoryview] = [records[s : s + n] for s, n in pairs]
            got.pieces.append((log_ns, msgs))

    def indexed_streaming(self, mm: Any, size: int) -> bool:
        """:meth:`indexed`, again with a channel read raw if decoding it while read turned out not to apply."""
        while True:
            try:
                return self.indexed(mm, size)
            except _StreamFallbackError as err:
                self.no_stream.add(err.cid)
                self.out = McapContents()
                self._wanted.clear()
                self.data_end = None

    def run(self) -> McapContents:
        try:
            size = self.path.stat().st_size
        except OSError as err:
            raise RecordingError(f"{self.where!r} cannot be read ({err.strerror}); check the path") from err
        if size == 0:
            raise RecordingError(f"{self.where!r} is empty (0 bytes); re-record or re-export it")
        load_crc(size)
        with self.path.open("rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            if size < 8 or bytes(mm[:8]) != MAGIC:
                raise RecordingError(
                    f"{self.where!r} does not start with the MCAP magic bytes, so it is not an "
                    "MCAP file; check the file or its suffix"
                )
            try:
                try:
                    done = self.indexed_streaming(mm, size)
                except (_IndexMismatchError, struct.error) as err:
                    # What the indexed attempt reported (a bad chunk) the walk finds again. The
                    # summary's schemas and channels stand in for ones lost with a bad chunk.
                    self.seed = (dict(self.out.schemas), dict(self.out.channels))
                    self.out = McapContents()
                    self._wanted.clear()
                    self.problem(
                        "index_mismatch",
                        f"{self.where!r}: its index disagrees with its records ({err}); pocli read the "
                        "records one by one instead",
                    )
                    done = False
                if not done:
                    kept = self.out.issues
                    spans = self.out.lost_spans
                    self.out = McapContents(issues=kept, lost_spans=spans)
                    self._wanted.clear()
                    self.walk(mm, size)
                    for sid, schema in self.seed[0].items():
                        self.out.schemas.setdefault(sid, schema)
            except RecordingError:
                raise
            except (struct.error, ValueError, IndexError) as err:
                raise RecordingError(
                    f"{self.where!r} has a malformed MCAP record ({err}); the file is corrupt, "
                    "re-record or re-export it"
                ) from err
        return self.out


_Prefilled = tuple[ByteMatrix, npt.NDArray[np.integer[Any]], int | None]
"""A channel's messages in a chunk (:func:`_block`) and the row a worker thread decoded them at, if it did."""


class _Checked:
    """A chunk as a worker thread left it: its records (``None``: left out, and why), checked index entries."""

    __slots__ = ("blocks", "buf", "entries", "found", "records", "why")

    def __init__(
        self,
        records: bytes | None,
        why: str,
        entries: dict[int, npt.NDArray[np.uint64]] | None = None,
        buf: npt.NDArray[np.uint8] | None = None,
        found: dict[int, _Found] | None = None,
        blocks: dict[int, _Prefilled] | None = None,
    ) -> None:
        self.records, self.why = records, why
        self.entries = entries or {}
        self.buf = buf if buf is not None else np.empty(0, np.uint8)
        self.found = found or {}
        self.blocks = blocks or {}


class _Found:
    """One channel's verified index entries in a chunk: payload offsets, lengths and log times.

    ``run`` is ``(first record, stride, record length)`` when the channel's
    messages are equal-sized at a constant stride (then the arrays are made
    only if asked for: a streamed channel reads its payloads as a strided view).
    """

    __slots__ = ("_lens", "_log", "_offs", "rows", "run")

    def __init__(
        self,
        rows_: npt.NDArray[np.uint64],
        run: tuple[int, int, int] | None,
        offs: npt.NDArray[np.int64] | None = None,
        lens: npt.NDArray[np.int64] | None = None,
        log_ns: npt.NDArray[np.int64] | None = None,
    ) -> None:
        self.rows = rows_
        self.run = run
        self._offs, self._lens, self._log = offs, lens, log_ns

    @property
    def n(self) -> int:
        return int(self.rows.shape[0])

    @property
    def offs(self) -> npt.NDArray[np.int64]:
        """Record offsets of the messages in the chunk."""
        if self._offs is None:
            self._offs = self.rows[:, 1].astype(np.int64)
        return self._offs

    @property
    def lens(self) -> npt.NDArray[np.int64]:
        """Payload lengths."""
        if self._lens is None:
            assert self.run is not None
            self._lens = np.full(self.n, self.run[2] - _MSG_HEAD, np.int64)
        return self._lens

    @property
    def log_ns(self) -> npt.NDArray[np.int64]:
        """Log times (ns)."""
        if self._log is None:
            self._log = self.rows[:, 0].astype(np.int64)
        return self._log


def _run_of(records: bytes, size: int, cid: int, rows_: npt.NDArray[np.uint64]) -> tuple[int, int, int] | None:
    """``(first record, stride, record length)`` if channel ``cid``'s entries check out as one strided run.

    Every entry must then point at a Message record of ``cid`` with the
    entry's log time, all of one length, at a constant stride inside the
    chunk: the checks of :meth:`_Scanner.entries_of` in a few calls over
    strided views. ``None``: not such a run (or a check failed), so the
    entries are checked one by one, which raises the precise error.
    """
    n = int(rows_.shape[0])
    offs = rows_[:, 1]
    first, last = int(offs[0]), int(offs[-1])
    if n < 2 or last <= first or (last - first) % (n - 1) or last > size - _MSG_HEAD:
        return None
    step = (last - first) // (n - 1)
    op, length = _REC.unpack_from(records, first)
    (chan,) = struct.unpack_from("<H", records, first + 9)
    if op != _OP_MESSAGE or chan != cid or length < 22 or 9 + length > step or last + 9 + length > size:
        return None
    if not bool((np.diff(offs) == step).all()):
        return None
    # Opcode, length and channel: the same 11 bytes at every entry (as two overlapping 8-byte words).
    for at in (0, 3):
        word = np.ndarray((n,), "<u8", buffer=records, offset=first + at, strides=(step,))
        if not bool((word == word[0]).all()):
            return None
    log_ns = np.ndarray((n,), "<u8", buffer=records, offset=first + 15, strides=(step,))
    if not bool((log_ns == rows_[:, 0]).all()):
        return None
    return first, step, 9 + length


def _tiling(found: Sequence[_Found]) -> tuple[int, int] | None:
    """``(start, end)`` of the bytes the channels' runs tile without a gap, or ``None`` (check in general).

    Runs of one stride whose first messages follow each other and fill one
    stride, with counts that fall by at most one along it (the recorder wrote
    the channels in turn), cover ``[start, start + their bytes)`` exactly.
    """
    runs = sorted((f.run[0], f.run[2], f.n, f.run[1]) for f in found if f.run is not None)
    if len(runs) != len(found) or len({r[3] for r in runs}) != 1:
        return None
    step = runs[0][3]
    for (a, rec, n, _), (b, _, m, _) in itertools.pairwise(runs):
        if a + rec != b or m > n:
            return None
    head, tail = runs[0], runs[-1]
    if tail[0] + tail[1] != head[0] + step or tail[2] < head[2] - 1:
        return None
    return head[0], head[0] + sum(rec * n for _, rec, n, _ in runs)


def _message_heads(
    records: bytes, buf: npt.NDArray[np.uint8], offs: npt.NDArray[np.int64]
) -> tuple[npt.NDArray[Any], npt.NDArray[Any], npt.NDArray[Any], npt.NDArray[Any]]:
    """Opcode, length, channel id and log time of the records at ``offs`` (all within ``buf``).

    Messages of one channel interleaved at a fixed rate sit at a constant stride:
    then the fields are strided views of the chunk (no copy); else one gather.
    """
    n = offs.shape[0]
    first = int(offs[0])
    step = (int(offs[-1]) - first) // (n - 1) if n > 1 else 1
    if step > 0 and (n == 1 or np.array_equal(offs, first + step * np.arange(n))):

        def view(at: int, dtype: str) -> npt.NDArray[Any]:
            return np.ndarray((n,), dtype, buffer=records, offset=first + at, strides=(step,))

        return view(0, "u1"), view(1, "<u8"), view(9, "<u2"), view(15, "<u8")
    head = np.lib.stride_tricks.sliding_window_view(buf, _MSG_HEAD)[offs]
    return (
        head[:, 0],
        np.ascontiguousarray(head[:, 1:9]).view("<u8")[:, 0],
        np.ascontiguousarray(head[:, 9:11]).view("<u2")[:, 0],
        np.ascontiguousarray(head[:, 15:23]).view("<u8")[:, 0],
    )


def _block(
    buf: npt.NDArray[np.uint8], records: bytes, found: _Found
) -> tuple[ByteMatrix, npt.NDArray[np.integer[Any]]] | None:
    """A channel's messages in a chunk as an ``(n, size)`` byte matrix, and their log times.

    ``None`` if they are not all of one size. A strided run is a view of the
    chunk; other messages are gathered in one copy.
    """
    n = found.n
    if found.run is not None:
        first, step, rec = found.run
        block = np.ndarray((n, rec - _MSG_HEAD), np.uint8, buffer=records, offset=first + _MSG_HEAD, strides=(step, 1))
        return block, found.rows[:, 0]
    lens = found.lens
    size = int(lens[0])
    if int(lens.min()) != size or int(lens.max()) != size:
        return None
    return rows(buf, found.offs + _MSG_HEAD, size), found.log_ns


def _feed(
    st: Streamed,
    buf: npt.NDArray[np.uint8],
    records: bytes,
    found: _Found,
    done: _Prefilled | None = None,
) -> bool:
    """One chunk's messages of a channel into its decoder; ``False`` if they are not all of one size.

    ``done``: what a worker thread made of them (:func:`_block`, and the row
    :meth:`StreamDecoder.prefill` put them at, if it did); they are counted
    there if that is the next row, else fed here.
    """
    if not found.n:
        return True
    if done is None:
        got = _block(buf, records, found)
        return got is not None and st.decoder.feed(*got)
    block, log_ns, at = done
    if at is not None and st.decoder.commit(block, at):
        return True
    return st.decoder.feed(block, log_ns)


def _pipeline_channel(contents: McapContents, ch: _Channel) -> Channel:
    """The pipeline's view of a channel: topic, type, encoding, stored definition, messages counted."""
    schema = contents.schemas.get(ch.schema_id) if ch.schema_id else None
    return Channel(
        ch.id,
        ch.topic,
        schema.name if schema is not None else "",
        ch.message_encoding,
        schema.data.decode("utf-8", "replace") if schema is not None else "",
        schema.encoding if schema is not None else "",
        contents.counts.get(ch.id, 0),
    )


def _file_crc(mm: Any, end: int, step: int = 64 << 20) -> int:
    """CRC-32 of ``mm[:end]``, read in steps through a view (no copy of the file, pages dropped after)."""
    crc = 0
    with memoryview(mm) as view:
        for a in range(0, end, step):
            b = min(a + step, end)
            with view[a:b] as piece:
                crc = crc32(piece, crc)
            _release(mm, a, b)
    return crc


class _Passed:
    """The bytes of a mapped file behind the chunks read, in file order: their CRC, then their pages dropped.

    The worker threads leave each chunk's pages mapped; the calling thread
    passes over them in order, in steps of at least ``_PASS_STEP`` bytes (so a
    few dozen ``madvise`` calls for the hour, not two a chunk), computing the
    data-section CRC over ``[0, crc_end)`` on the way (``crc_end=None``: no
    CRC). The bytes are then read once, while mapped, instead of a second time
    by a pass of their own.
    """

    def __init__(self, mm: Any, crc_end: int | None) -> None:
        self.mm = mm
        self.crc_end = crc_end
        self.pos = 0
        self.crc = 0

    def to(self, end: int, final: bool = False) -> None:
        """Pass over ``[pos, end)``, if that is a step or ``final``."""
        if end - self.pos < _PASS_STEP and not (final and end > self.pos):
            return
        while self.pos < end:  # in pieces: a long stretch of chunks not read is never mapped all at once
            nxt = min(end, self.pos + _CRC_PIECE)
            stop = min(nxt, self.crc_end) if self.crc_end is not None else self.pos
            if stop > self.pos:
                with memoryview(self.mm) as view, view[self.pos : stop] as piece:
                    self.crc = crc32(piece, self.crc)
            _release(self.mm, self.pos, nxt)
            self.pos = nxt


def _release(mm: Any, start: int, end: int) -> None:
    """Drop the file pages of ``mm[start:end]`` from this process's memory once read.

    A mapped file's pages count as resident memory; without this, reading a
    large file would look (and, under memory pressure, be) as big as the file.
    """
    advise = getattr(mm, "madvise", None)
    flag = getattr(mmap, "MADV_DONTNEED", None)
    if advise is None or flag is None:
        return
    first = start - start % mmap.PAGESIZE
    with contextlib.suppress(OSError, ValueError):
        advise(flag, first, end - first)


def _prefetch(
    fn: Callable[[_T], Any], items: Sequence[_T], weight: Callable[[_T], int], ahead: int = _AHEAD
) -> Generator[Any, None, None]:
    """``map(fn, items)`` with a few items worked on ahead on worker threads.

    zstd, lz4 and zlib's CRC release the GIL (ISA-L's CRC is fast enough not
    to need to), so the next chunks decompress and are checked while the
    current one is gathered; at most ``ahead`` chunks and
    ``_AHEAD_BYTES`` of claimed output (at least one chunk) are in flight, which
    bounds the memory.
    """
    workers = min(ahead, os.cpu_count() or 1)
    if workers < 2 or len(items) < 2 or sum(weight(item) for item in items) < _THREADED_BYTES:
        yield from (fn(item) for item in items)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=workers) as pool:
        pending: deque[tuple[Future[Any], int]] = deque()
        it = iter(items)
        held = 0
        nxt = next(it, None)
        while nxt is not None or pending:
            while nxt is not None and (not pending or (len(pending) < ahead and held + weight(nxt) <= _AHEAD_BYTES)):
                w = weight(nxt)
                pending.append((pool.submit(fn, nxt), w))
                held += w
                nxt = next(it, None)
            future, w = pending.popleft()
            held -= w
            try:
                yield future.result()
            except BaseException:  # the caller stops, or the item failed: the items queued are not worked on
                for f, _ in pending:
                    f.cancel()
                raise


def scan_mcap(
    path: Path,
    wanted: tuple[str, ...] | None = None,
    *,
    strict: bool = False,
    max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES,
) -> McapContents:
    """Read an MCAP file's records, collecting the raw messages ``wanted`` paths need.

    ``wanted=None`` collects every message. See the module docstring for what is verified.

    Raises
    ------
    RecordingError
        If the file is empty, not MCAP, corrupt beyond its last complete record,
        or (with ``strict``) fails a check.
    """
    return _Scanner(path, wanted, strict=strict, max_chunk_bytes=max_chunk_bytes).run()


def sample_mcap(path: Path, options: ReadOptions) -> tuple[Recording, dict[str, list[tuple[int, int]]]]:
    """Read a few chunks per topic of an MCAP file: what ``pocli inspect`` needs, fast.

    With a summary whose indexes pass the layout checks, every topic's count is
    the verified index's, and only the first, middle and last chunk holding each
    channel are decompressed (CRC-checked, every index entry checked against
    the records) and decoded; the data-section CRC, which reads the whole file,
    is not computed. Without a usable index the whole file is read, as by
    :func:`read_mcap`.

    Returns the Recording (signals hold the sampled messages only) and, per
    topic, the sorted log-time spans ``(first, last)`` in ns of the chunks its
    messages came from (empty when the whole file was read).

    Raises
    ------
    RecordingError
        As :func:`read_mcap`.
    """
    contents = _Scanner(
        path, options.wanted, strict=options.strict, max_chunk_bytes=options.max_chunk_bytes, sample=True
    ).run()
    rec = _recording(path, contents, options)
    spans: dict[str, list[tuple[int, int]]] = {}
    for cid, got in (contents.sampled or {}).items():
        ch = contents.channels.get(cid)
        if ch is not None:
            spans.setdefault(ch.topic, []).extend(got)
    windows: dict[str, list[tuple[int, int]]] = {}
    for topic, got in spans.items():
        merged: list[tuple[int, int]] = []
        for a, b in sorted(got):  # channels of one topic: overlapping spans are one window
            if merged and a <= merged[-1][1]:
                merged[-1] = (merged[-1][0], max(merged[-1][1], b))
            else:
                merged.append((a, b))
        windows[topic] = merged
    return rec, windows


def read_mcap(path: Path, options: ReadOptions) -> Recording:
    """Read an MCAP file into a :class:`Recording` keyed by message path.

    Parameters
    ----------
    path
        The ``.mcap`` file.
    options
        ``wanted`` message paths (only their topics are decoded; ``None``
        reads every numeric field of every decodable topic), ``time_source``,
        ``units``, ``strict``, ``max_chunk_bytes``.

    Raises
    ------
    RecordingError
        If the file is empty, not MCAP, corrupt, holds no messages, a wanted
        topic or field does not exist or cannot be decoded, or (``strict``)
        a chunk or index fails its check.
    """
    contents = scan_mcap(path, options.wanted, strict=options.strict, max_chunk_bytes=options.max_chunk_bytes)
    return _recording(path, contents, options)


def _recording(path: Path, contents: McapContents, options: ReadOptions) -> Recording:
    where = str(path)
    issues = list(contents.issues)
    if contents.unknown_channel_messages:
        issues.append(
            DataIssue(
                "unknown_channel",
                f"{contents.unknown_channel_messages} messages of {where!r} refer to a channel the "
                "file never defines; pocli skipped them",
                "",
                contents.unknown_channel_messages,
            )
        )
    total = sum(contents.counts.values())
    if total == 0:
        detail = "; ".join(i.message for i in issues)
        raise RecordingError(
            f"{where!r} holds no decodable messages"
            + (f" ({detail})" if detail else "")
            + "; record some data or check that the recorder was running"
        )
    metadata: dict[str, str] = {
        "format": "mcap",
        "profile": contents.profile,
        "container_reader": "pocli (summary indexes, numpy)" if contents.indexed else "pocli (record walk)",
    }
    channels = [_pipeline_channel(contents, ch) for _, ch in sorted(contents.channels.items())]
    rec = build_recording(
        where,
        channels,
        contents.collected,
        options,
        issues=issues,
        metadata=metadata,
        release=True,
        streamed=contents.streamed,
    )
    t0 = int(rec.t0_ns or 0)
    for i, first, last in contents.lost_spans:
        rec.issues[i] = replace(rec.issues[i], times_s=((first - t0) * 1e-9, (last - t0) * 1e-9))
    return rec
