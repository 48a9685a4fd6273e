"""Decompression bombs of each codec, every file under 1 MB.

- MCAP zstd / lz4: a chunk that claims a huge uncompressed size (2**40 bytes)
  over its real payload; a chunk whose real output (512 MiB of zeros for zstd,
  160 MiB for lz4, each with and without the size in the frame header) far
  exceeds what it claims.
- ROS 1 bz2 / lz4: a chunk whose ``size`` claims 4 GiB; a chunk whose real output
  (512 MiB of bz2 zeros, 160 MiB of lz4 zeros) exceeds its claim.

Correct: the run stays within ``MEMORY_MARGIN`` of a normal run, and the bomb is
refused or its chunk reported (``sound``).
"""

from __future__ import annotations

import bz2
import functools
import struct

from . import base, records
from .cases import Case
from .common import audit, with_log

KLASS = "bomb"
ZERO_MB = bytes(1 << 20)


@functools.cache
def zstd_zeros(mib: int, with_size: bool) -> bytes:
    import zstandard

    c = zstandard.ZstdCompressor(level=3, write_content_size=with_size).compressobj(size=mib << 20 if with_size else -1)
    return b"".join(c.compress(ZERO_MB) for _ in range(mib)) + c.flush()


@functools.cache
def lz4_zeros(mib: int, with_size: bool) -> bytes:
    import lz4.frame

    c = lz4.frame.LZ4FrameCompressor(compression_level=16, content_checksum=False)
    head = c.begin(source_size=(mib << 20) if with_size else 0)
    return head + b"".join(c.compress(ZERO_MB) for _ in range(mib)) + c.flush()


@functools.cache
def bz2_zeros(mib: int) -> bytes:
    c = bz2.BZ2Compressor(9)
    return b"".join(c.compress(ZERO_MB) for _ in range(mib)) + c.flush()


def _mcap_with_chunk(data: bytes, index: int, make: object) -> bytes:
    """``data`` with its ``index``-th chunk replaced by ``make(chunk)`` (bytes of a whole record).

    The summary section (chunk indexes) still points at the old offsets: a reader
    that follows it meets a different record there and must not trust it either.
    """
    chunks = [r for r in records.mcap_records(data) if r.op == records.CHUNK]
    r = chunks[index]
    new = make(records.chunk(data, r))  # type: ignore[operator]
    return data[: r.start] + new + data[r.end :]


def _mcap_bombs() -> dict[str, bytes]:
    out = {}
    for comp in ("zstd", "lz4"):
        data = base.mcap_bytes(comp)

        def claim(c: records.Chunk, data: bytes = data) -> bytes:
            payload = data[c.records_at : c.records_at + c.records_len]
            return records.build_chunk(c.start_time, c.end_time, 1 << 40, c.crc, c.compression, payload)

        out[f"mcap-{comp}-claims-1TiB"] = _mcap_with_chunk(data, 1, claim)
        for with_size in (True, False):
            payload = zstd_zeros(512, with_size) if comp == "zstd" else lz4_zeros(160, with_size)

            def real(c: records.Chunk, payload: bytes = payload) -> bytes:
                return records.build_chunk(c.start_time, c.end_time, c.uncompressed_size, c.crc, c.compression, payload)

            tag = "sized" if with_size else "unsized"
            out[f"mcap-{comp}-real-output-{tag}"] = _mcap_with_chunk(data, 1, real)
            # the same bomb as the last chunk (a reader may treat a trailing chunk as partial)
            out[f"mcap-{comp}-real-output-{tag}-last"] = _mcap_with_chunk(data, -1, real)
    return out


def _bag_with_chunk(data: bytes, size: int | None, payload: bytes | None) -> bytes:
    recs = records.bag_records(data)
    r = next(r for r in recs if r.op == records.OP_CHUNK)
    comp = r.fields["compression"][1]
    fields = [
        ("op", bytes([records.OP_CHUNK])),
        ("compression", comp),
        ("size", struct.pack("<I", size if size is not None else struct.unpack("<I", r.fields["size"][1])[0])),
    ]
    body = payload if payload is not None else data[r.data_at : r.end]
    return data[: r.start] + records.bag_record(fields, body) + data[r.end :]


def _bag_bombs() -> dict[str, bytes]:
    out = {}
    for comp in ("bz2", "lz4"):
        data = base.bag_bytes(comp)
        out[f"bag-{comp}-claims-4GiB"] = _bag_with_chunk(data, 0xFFFFFFFF, None)
        payload = bz2_zeros(512) if comp == "bz2" else lz4_zeros(160, True)
        out[f"bag-{comp}-real-output"] = _bag_with_chunk(data, None, payload)
    return out


def cases() -> list[Case]:
    out: list[Case] = []
    fast = {
        "mcap-zstd-real-output-sized",
        "mcap-lz4-real-output-unsized",
        "bag-bz2-real-output",
        "bag-lz4-claims-4GiB",
    }
    for name, data in _mcap_bombs().items():
        assert len(data) < 1 << 20, (name, len(data))
        out.append(
            audit(
                f"bomb-{name}",
                KLASS,
                4000,
                with_log("mcap", data),
                "sound",
                "mcap",
                fast=name in fast,
                note=f"{len(data)} bytes",
            )
        )
    for name, data in _bag_bombs().items():
        assert len(data) < 1 << 20, (name, len(data))
        out.append(
            audit(
                f"bomb-{name}",
                KLASS,
                4100,
                with_log("bag", data),
                "sound",
                "bag",
                fast=name in fast,
                note=f"{len(data)} bytes",
            )
        )
    return out
