"""MCAP reader: ROS 2 (CDR), ROS 1 and JSON message encodings.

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
- decoding only what is asked: only the chunks and channels of wanted topics are
  touched.

Message definitions come from the file's Schema records and are parsed with
rosbags (``get_types_from_msg``, ``get_types_from_idl``); decoding is
:mod:`pocli.io.cdr`.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import struct
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from pocli.errors import RecordingError
from pocli.io import ReadOptions
from pocli.io.buffers import rows, untyped_module, values_at
from pocli.io.pipeline import Channel, RawMessages, build_recording, wants_topic
from pocli.recording import DataIssue, Recording

__all__ = ["McapContents", "read_mcap", "scan_mcap"]


_T = TypeVar("_T")
MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_STATISTICS, _OP_DATA_END = 7, 8, 11, 15
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")  # channel, sequence, log_time, publish_time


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


@dataclass
class _ChunkIndex:
    start: int
    length: int
    message_index_offsets: dict[int, int]
    compression: str


@dataclass
class McapContents:
    """What a scan of an MCAP file found, before decoding.

    ``counts`` is messages per channel id; ``collected`` holds the raw
    messages of the channels that were asked for.
    """

    profile: str = ""
    schemas: dict[int, _Schema] = field(default_factory=dict)
    channels: dict[int, _Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    collected: dict[int, RawMessages] = field(default_factory=dict)
    issues: list[DataIssue] = field(default_factory=list)
    unknown_channel_messages: int = 0
    indexed: bool = False


def _string(buf: Any, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return bytes(buf[pos + 4 : pos + 4 + n]).decode("utf-8", "replace"), pos + 4 + n


def _schema(body: Any) -> _Schema:
    (sid,) = struct.unpack_from("<H", body, 0)
    name, pos = _string(body, 2)
    encoding, pos = _string(body, pos)
    (n,) = struct.unpack_from("<I", body, pos)
    return _Schema(sid, name, encoding, bytes(body[pos + 4 : pos + 4 + n]))


def _channel(body: Any) -> _Channel:
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, pos = _string(body, 4)
    encoding, pos = _string(body, pos)
    return _Channel(cid, sid, topic, encoding)


def _chunk_index(body: Any) -> _ChunkIndex:
    _, _, start, length, nmap = struct.unpack_from("<QQQQI", body, 0)
    pos = 36
    offsets: dict[int, int] = {}
    end = pos + nmap
    while pos < end:
        cid, off = struct.unpack_from("<HQ", body, pos)
        offsets[cid] = off
        pos += 10
    pos += 8  # message_index_length
    compression, _ = _string(body, pos)
    return _ChunkIndex(start, length, offsets, compression)


def _decompress(compression: str, data: Any, size: int, where: str, partial: bool = False) -> bytes:
    if compression == "":
        return bytes(data)
    try:
        if compression == "zstd":
            import zstandard

            if partial:
                return zstandard.ZstdDecompressor().decompressobj().decompress(bytes(data))
            return zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=max(size, 1))
        if compression == "lz4":
            lz4_frame = untyped_module("lz4.frame")

            if partial:
                return bytes(lz4_frame.LZ4FrameDecompressor().decompress(bytes(data)))
            return bytes(lz4_frame.decompress(bytes(data)))
    except ImportError as err:
        raise RecordingError(
            f"{where!r} has {compression}-compressed chunks, but the {err.name} package is not "
            f"installed; install it (pip install {err.name})"
        ) from err
    except Exception as err:
        if partial:
            return b""
        raise RecordingError(
            f"{where!r} has a {compression} chunk that does not decompress ({err}); "
            "the file is corrupt, re-record or re-export it"
        ) from err
    raise RecordingError(
        f"{where!r} uses the chunk compression {compression!r}, which pocli does not know; "
        "re-export the file with zstd, lz4 or no compression"
    )


class _Scanner:
    """One pass over an MCAP file that collects what the caller wants."""

    def __init__(self, path: Path, wanted: tuple[str, ...] | None) -> None:
        self.path = path
        self.where = str(path)
        self.wanted_paths = wanted
        self.out = McapContents()
        self._wanted: dict[int, bool] = {}

    def wanted(self, cid: int) -> bool:
        known = self._wanted.get(cid)
        if known is not None:
            return known
        ch = self.out.channels.get(cid)
        if ch is None:
            return False
        paths = self.wanted_paths
        answer = wants_topic(ch.topic, paths)
        self._wanted[cid] = answer
        return answer

    def collected(self, cid: int) -> RawMessages:
        got = self.out.collected.get(cid)
        if got is None:
            got = self.out.collected[cid] = RawMessages()
        return got

    # -- linear walk -------------------------------------------------------

    def inner(self, buf: Any, start: int, end: int) -> tuple[int, bool]:
        """Walk records in ``buf[start:end]``; return (messages read, cut short)."""
        pos = start
        count = 0
        counts = self.out.counts
        while pos < end:
            if pos + 9 > end:
                return count, True
            op, length = _REC.unpack_from(buf, pos)
            body = pos + 9
            if body + length > end:
                return count, True
            if op == _OP_MESSAGE:
                cid, _, log_time, _ = _MSG.unpack_from(buf, body)
                count += 1
                if cid not in self.out.channels:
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
                self.out.channels.setdefault(c.id, c)
            pos = body + length
        return count, False

    def walk(self, mm: Any, size: int) -> None:
        pos = 8
        messages = 0
        truncated_at: int | None = None
        ended = False
        while pos < size:
            if pos + 9 > size:
                truncated_at = pos
                break
            op, length = _REC.unpack_from(mm, pos)
            body = pos + 9
            if op in (_OP_FOOTER, _OP_DATA_END):
                ended = True
                break
            if body + length > size:
                truncated_at = pos
                if op == _OP_CHUNK and size - body > 40:
                    messages += self.partial_chunk(mm, body, size)
                break
            if op == _OP_HEADER:
                self.out.profile, _ = _string(mm, body)
            elif op == _OP_CHUNK:
                messages += self.chunk(mm, body, length)
            elif op in (_OP_MESSAGE, _OP_SCHEMA, _OP_CHANNEL):
                n, _ = self.inner(mm, pos, body + length)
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
        _, _, usize, _ = struct.unpack_from("<QQQI", mm, body)
        compression, pos = _string(mm, body + 28)
        (n,) = struct.unpack_from("<Q", mm, pos)
        end = min(pos + 8 + n, body + length)
        data = mm[pos + 8 : end]
        _release(mm, body, end)
        return _decompress(compression, data, usize, self.where, partial), usize

    def chunk(self, mm: Any, body: int, length: int) -> int:
        records, _ = self.chunk_records(mm, body, length)
        n, cut = self.inner(records, 0, len(records))
        if cut:
            self.out.issues.append(
                DataIssue("corrupt_chunk", f"{self.where!r} has a chunk whose last record is incomplete")
            )
        return n

    def partial_chunk(self, mm: Any, body: int, size: int) -> int:
        try:
            records, _ = self.chunk_records(mm, body, size - body, partial=True)
        except (RecordingError, struct.error):
            return 0
        n, _ = self.inner(records, 0, len(records))
        return n

    # -- indexed path -------------------------------------------------------

    def summary(self, mm: Any, size: int) -> tuple[list[_ChunkIndex], int | None] | None:
        """Parse the summary section; ``None`` when the file has none."""
        if size < 8 + 9 + 20 + 8 or bytes(mm[size - 8 : size]) != MAGIC:
            return None
        footer = size - 8 - 29
        op, length = _REC.unpack_from(mm, footer)
        if op != _OP_FOOTER or length < 20:
            return None
        summary_start, offset_start = struct.unpack_from("<QQ", mm, footer + 9)
        if summary_start == 0:
            return None
        end = offset_start if offset_start else footer
        chunks: list[_ChunkIndex] = []
        message_count: int | None = None
        pos = summary_start
        while pos + 9 <= end:
            op, length = _REC.unpack_from(mm, pos)
            body = pos + 9
            if body + length > end:
                return None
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
        return chunks, message_count

    def message_index(self, mm: Any, offset: int) -> npt.NDArray[np.uint64]:
        op, _ = _REC.unpack_from(mm, offset)
        if op != _OP_MESSAGE_INDEX:
            raise ValueError("not a message index")
        (n,) = struct.unpack_from("<I", mm, offset + 11)
        arr = np.frombuffer(mm[offset + 15 : offset + 15 + n], dtype="<u8")
        return arr.reshape(-1, 2)

    def indexed(self, mm: Any, size: int) -> bool:
        """Read through the summary's indexes; ``False`` if they cannot be trusted."""
        found = self.summary(mm, size)
        if found is None:
            return False
        chunks, message_count = found
        if not chunks or message_count is None:
            return False
        # Every channel a chunk indexes must be known, and the indexes must account
        # for every message (else messages sit outside chunks: walk instead).
        total = 0
        for ci in chunks:
            for cid, off in ci.message_index_offsets.items():
                if cid not in self.out.channels or off + 15 > size:
                    return False
                (n,) = struct.unpack_from("<I", mm, off + 11)
                total += n // 16
                self.out.counts[cid] = self.out.counts.get(cid, 0) + n // 16
        if total != message_count:
            self.out.counts.clear()
            return False
        todo = []
        for ci in sorted(chunks, key=lambda c: c.start):
            wanted = [cid for cid in ci.message_index_offsets if self.wanted(cid)]
            if not wanted:
                continue
            op, length = _REC.unpack_from(mm, ci.start)
            if op != _OP_CHUNK:
                return False
            todo.append((ci, wanted, length))

        def unpack(item: tuple[_ChunkIndex, list[int], int]) -> bytes:
            return self.chunk_records(mm, item[0].start + 9, item[2])[0]

        for (ci, wanted, _), records in zip(todo, _prefetch(unpack, todo), strict=True):
            buf = np.frombuffer(records, dtype=np.uint8)
            for cid in wanted:
                index = self.message_index(mm, ci.message_index_offsets[cid])
                if not index.shape[0]:
                    continue
                self.gather(cid, buf, records, index[:, 1].astype(np.int64))
        self.out.indexed = True
        return True

    def gather(self, cid: int, buf: npt.NDArray[np.uint8], records: bytes, offs: npt.NDArray[np.int64]) -> None:
        got = self.collected(cid)
        lens = values_at(buf, offs + 1, "<u8").astype(np.int64) - 22
        log_ns = values_at(buf, offs + 15, "<u8").astype(np.int64)
        start = offs + 31
        if int((start + lens).max()) > buf.shape[0]:
            raise ValueError("a message index points past its chunk")
        if np.all(lens == lens[0]):
            got.pieces.append((log_ns, rows(buf, start, int(lens[0]))))
        else:
            pairs = zip(start.tolist(), lens.tolist(), strict=True)
            msgs: list[bytes | memoryview] = [records[s : s + n] for s, n in pairs]
            got.pieces.append((log_ns, msgs))

    def run(self) -> McapContents:
        try:
            size = self.path.stat().st_size
        except OSError as err:
            raise RecordingError(f"{self.where!r} cannot be read ({err.strerror}); check the path") from err
        if size == 0:
            raise RecordingError(f"{self.where!r} is empty (0 bytes); re-record or re-export it")
        with self.path.open("rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            if size < 8 or bytes(mm[:8]) != MAGIC:
                raise RecordingError(
                    f"{self.where!r} does not start with the MCAP magic bytes, so it is not an "
                    "MCAP file; check the file or its suffix"
                )
            try:
                if not self.indexed(mm, size):
                    self.out = McapContents(issues=self.out.issues)
                    self._wanted.clear()
                    self.walk(mm, size)
            except (struct.error, ValueError) as err:
                raise RecordingError(
                    f"{self.where!r} has a malformed MCAP record ({err}); the file is corrupt, "
                    "re-record or re-export it"
                ) from err
        return self.out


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


def _prefetch(fn: Callable[[_T], bytes], items: Sequence[_T], ahead: int = 4) -> Iterator[bytes]:
    """``map(fn, items)`` with a few items decompressed ahead on worker threads.

    zstd and lz4 release the GIL while they decompress, so the next chunks
    decompress while the current one is gathered; at most ``ahead`` chunks are
    held at once, which bounds the memory.
    """
    workers = min(ahead, os.cpu_count() or 1)
    if workers < 2 or len(items) < 2:
        yield from (fn(item) for item in items)
        return
    with ThreadPoolExecutor(max_workers=workers) as pool:
        pending: deque[Future[bytes]] = deque()
        it = iter(items)
        for item in it:
            pending.append(pool.submit(fn, item))
            if len(pending) >= ahead:
                break
        while pending:
            done = pending.popleft().result()
            nxt = next(it, None)
            if nxt is not None:
                pending.append(pool.submit(fn, nxt))
            yield done


def scan_mcap(path: Path, wanted: tuple[str, ...] | None = None) -> McapContents:
    """Read an MCAP file's records, collecting the raw messages ``wanted`` paths need.

    ``wanted=None`` collects every message.

    Raises
    ------
    RecordingError
        If the file is empty, not MCAP, or corrupt beyond its last complete record.
    """
    return _Scanner(path, wanted).run()


def read_mcap(path: Path, options: ReadOptions) -> Recording:
    """Read an MCAP file into a :class:`Recording` keyed by message path.

    Parameters
    ----------
    path
        The ``.mcap`` file.
    options
        ``wanted`` message paths (only their topics are decoded; ``None``
        reads every numeric field of every decodable topic), ``time_source``,
        ``units``.

    Raises
    ------
    RecordingError
        If the file is empty, not MCAP, corrupt, holds no messages, or a wanted
        topic or field does not exist or cannot be decoded.
    """
    contents = scan_mcap(path, options.wanted)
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
    channels = []
    for cid, ch in sorted(contents.channels.items()):
        schema = contents.schemas.get(ch.schema_id)
        channels.append(
            Channel(
                cid,
                ch.topic,
                schema.name if schema is not None else "",
                ch.message_encoding,
                schema.data.decode("utf-8", "replace") if schema is not None else "",
                schema.encoding if schema is not None else "",
                contents.counts.get(cid, 0),
            )
        )
    return build_recording(where, channels, contents.collected, options, issues=issues, metadata=metadata)
