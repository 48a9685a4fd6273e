"""Record-level views of MCAP and ROS 1 bag bytes, for generators that lie in them.

Only what the generators need: where each record is, the fields of a chunk, a
message index, a chunk index, and a ROS 1 record's header fields. Written from
the MCAP specification (mcap.dev/spec) and the ROS 1 bag format 2.0 page.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

MAGIC = b"\x89MCAP0\r\n"
HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = 1, 2, 3, 4, 5, 6, 7, 8
STATISTICS, SUMMARY_OFFSET, DATA_END = 0x0B, 0x0E, 0x0F


@dataclass(frozen=True)
class Rec:
    op: int
    start: int  # offset of the opcode byte
    body: int  # offset of the body
    length: int  # body length

    @property
    def end(self) -> int:
        return self.body + self.length


def mcap_records(data: bytes, start: int = 8, stop: int | None = None) -> list[Rec]:
    """The top-level records of an MCAP file (or of a chunk's records, with ``start=0``)."""
    out, pos, stop = (
        [],
        start,
        len(data) - (8 if stop is None and data.endswith(MAGIC) else 0) if stop is None else stop,
    )
    while pos + 9 <= stop:
        op, length = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + length > stop:
            break
        out.append(Rec(op, pos, pos + 9, length))
        pos += 9 + length
        if op == FOOTER:
            break
    return out


def _string(data: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", data, pos)
    return data[pos + 4 : pos + 4 + n].decode(), pos + 4 + n


@dataclass(frozen=True)
class Chunk:
    rec: Rec
    start_time: int
    end_time: int
    uncompressed_size: int
    crc: int
    compression: str
    records_at: int  # offset of the compressed records
    records_len: int

    @property
    def crc_at(self) -> int:
        return self.rec.body + 24

    @property
    def size_at(self) -> int:
        return self.rec.body + 16


def chunk(data: bytes, rec: Rec) -> Chunk:
    b = rec.body
    t0, t1, size, crc = struct.unpack_from("<QQQI", data, b)
    comp, pos = _string(data, b + 28)
    (n,) = struct.unpack_from("<Q", data, pos)
    return Chunk(rec, t0, t1, size, crc, comp, pos + 8, n)


def build_chunk(t0: int, t1: int, size: int, crc: int, compression: str, payload: bytes) -> bytes:
    """A whole chunk record (opcode, length, body)."""
    c = compression.encode()
    body = struct.pack("<QQQI", t0, t1, size, crc) + struct.pack("<I", len(c)) + c
    body += struct.pack("<Q", len(payload)) + payload
    return struct.pack("<BQ", CHUNK, len(body)) + body


def channels(data: bytes) -> dict[str, int]:
    """Topic -> channel id, from the Channel records (data section or chunks)."""
    import lz4.frame
    import zstandard

    out: dict[str, int] = {}

    def scan(buf: bytes, recs: list[Rec]) -> None:
        for r in recs:
            if r.op == CHANNEL:
                (cid,) = struct.unpack_from("<H", buf, r.body)
                topic, _ = _string(buf, r.body + 4)
                out[topic] = cid
            elif r.op == CHUNK and buf is data:
                c = chunk(data, r)
                raw = data[c.records_at : c.records_at + c.records_len]
                if c.compression == "zstd":
                    raw = zstandard.ZstdDecompressor().decompress(raw, max_output_size=c.uncompressed_size)
                elif c.compression == "lz4":
                    raw = lz4.frame.decompress(raw)
                scan(raw, mcap_records(raw, 0, len(raw)))

    scan(data, mcap_records(data))
    return out


def recompute_crc(data: bytearray, c: Chunk, uncompressed: bytes) -> None:
    struct.pack_into("<I", data, c.crc_at, zlib.crc32(uncompressed))


# ---- ROS 1 bag 2.0 -------------------------------------------------------------

BAG_MAGIC = b"#ROSBAG V2.0\n"
OP_MSG, OP_BAG_HEADER, OP_INDEX, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 2, 3, 4, 5, 6, 7


@dataclass(frozen=True)
class BagRec:
    start: int
    header_at: int
    header_len: int
    data_at: int
    data_len: int
    fields: dict[str, tuple[int, bytes]]  # name -> (offset of the value, value)

    @property
    def op(self) -> int:
        return self.fields["op"][1][0] if "op" in self.fields else -1

    @property
    def end(self) -> int:
        return self.data_at + self.data_len


def bag_fields(data: bytes, pos: int, end: int) -> dict[str, tuple[int, bytes]]:
    out = {}
    while pos + 4 <= end:
        (n,) = struct.unpack_from("<I", data, pos)
        raw = data[pos + 4 : pos + 4 + n]
        name, _, value = raw.partition(b"=")
        out[name.decode("latin-1")] = (pos + 4 + len(name) + 1, value)
        pos += 4 + n
    return out


def bag_records(data: bytes, start: int = len(BAG_MAGIC), stop: int | None = None) -> list[BagRec]:
    out, pos = [], start
    stop = len(data) if stop is None else stop
    while pos + 8 <= stop:
        (hl,) = struct.unpack_from("<I", data, pos)
        if pos + 4 + hl + 4 > stop:
            break
        (dl,) = struct.unpack_from("<I", data, pos + 4 + hl)
        if pos + 8 + hl + dl > stop:
            break
        out.append(BagRec(pos, pos + 4, hl, pos + 8 + hl, dl, bag_fields(data, pos + 4, pos + 4 + hl)))
        pos += 8 + hl + dl
    return out


def bag_record(fields: list[tuple[str, bytes]], payload: bytes) -> bytes:
    header = b"".join(struct.pack("<I", len(k) + 1 + len(v)) + k.encode() + b"=" + v for k, v in fields)
    return struct.pack("<I", len(header)) + header + struct.pack("<I", len(payload)) + payload
