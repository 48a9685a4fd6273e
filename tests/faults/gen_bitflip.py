"""Seeded bit flips: in chunk payloads (with the chunk CRC kept, broken or recomputed) and in record headers.

- MCAP chunk payload, CRC kept: the CRC no longer matches, so the chunk must be
  excluded and reported (``crc_mismatch``; a compressed chunk that no longer
  decompresses may say ``corrupt_chunk``), or, with ``--strict``, refused.
- MCAP CRC field itself flipped (payload intact): reported as ``crc_mismatch``.
- MCAP data-section CRC (DataEnd) set wrong: reported as ``crc_mismatch``.
- payload flipped and the CRC recomputed, or a file written without CRCs: no
  reader can tell (``any``): the guarantee is that nothing worse happens.
- record headers (opcodes, lengths) in MCAP and ROS 1 bags, and ROS 1 payloads
  (ROS 1 has no checksums): ``sound``.
"""

from __future__ import annotations

import random
import struct
import zlib

from . import base, records
from .cases import Case
from .common import audit, with_log

KLASS_FLIP = "bitflip"
KLASS_CRC = "crc"


def _flip(data: bytes, pos: int, bit: int) -> bytes:
    b = bytearray(data)
    b[pos] ^= 1 << bit
    return bytes(b)


def _chunks(data: bytes) -> list[records.Chunk]:
    return [records.chunk(data, r) for r in records.mcap_records(data) if r.op == records.CHUNK]


def cases() -> list[Case]:
    out: list[Case] = []
    for k, comp in enumerate(base.MCAP_COMPRESSIONS):
        data = base.mcap_bytes(comp)
        chunks = _chunks(data)
        rng = random.Random(2000 + k)
        for i in range(10):
            c = rng.choice(chunks)
            pos = rng.randrange(c.records_at, c.records_at + c.records_len)
            bit = rng.randrange(8)
            bad = _flip(data, pos, bit)
            codes = "crc_mismatch" if comp == "none" else "crc_mismatch|corrupt_chunk"
            note = f"bit {bit} of byte {pos} (chunk at {c.rec.start})"
            out.append(
                audit(
                    f"flip-chunk-{comp}-{pos}.{bit}",
                    KLASS_CRC,
                    2000 + k,
                    with_log("mcap", bad),
                    f"issue:{codes}",
                    "mcap",
                    fast=i == 0,
                    note=note + ", CRC kept",
                )
            )
            if i < 3:
                out.append(
                    audit(
                        f"flip-chunk-{comp}-{pos}.{bit}-strict",
                        KLASS_CRC,
                        2000 + k,
                        with_log("mcap", bad),
                        "error",
                        "mcap",
                        extra=("--strict",),
                        fast=i == 0 and comp == "none",
                        note=note + ", --strict",
                    )
                )
            # the same flip with the CRC recomputed over the new content: undetectable
            if comp == "none" and i < 4:
                fixed = bytearray(bad)
                c2 = records.chunk(bytes(fixed), c.rec)
                raw = bytes(fixed[c2.records_at : c2.records_at + c2.records_len])
                records.recompute_crc(fixed, c2, raw)
                out.append(
                    audit(
                        f"flip-chunk-{comp}-{pos}.{bit}-crc-recomputed",
                        KLASS_CRC,
                        2000 + k,
                        with_log("mcap", bytes(fixed)),
                        "any",
                        "mcap",
                        note=note + ", CRC recomputed",
                    )
                )
        # the CRC field itself flipped, payload intact
        for i in range(3):
            c = rng.choice(chunks)
            pos = c.crc_at + rng.randrange(4)
            out.append(
                audit(
                    f"flip-crc-field-{comp}-{pos}",
                    KLASS_CRC,
                    2000 + k,
                    with_log("mcap", _flip(data, pos, 0)),
                    "issue:crc_mismatch",
                    "mcap",
                    fast=i == 0 and comp == "zstd",
                    note="CRC field flipped",
                )
            )
        # record headers: opcode and length fields of top-level records
        recs = records.mcap_records(data)
        for i in range(8):
            r = rng.choice(recs)
            pos = r.start + rng.randrange(9)
            bit = rng.randrange(8)
            out.append(
                audit(
                    f"flip-header-mcap-{comp}-{pos}.{bit}",
                    KLASS_FLIP,
                    2000 + k,
                    with_log("mcap", _flip(data, pos, bit)),
                    "sound",
                    "mcap",
                    fast=i == 0 and comp == "zstd",
                    note=f"record op {r.op} at {r.start}",
                )
            )
    # a file written without CRCs, payload flipped: undetectable
    nocrc = base.mcap_bytes("none", crcs=False)
    rng = random.Random(2100)
    for _ in range(3):
        c = rng.choice(_chunks(nocrc))
        pos = rng.randrange(c.records_at, c.records_at + c.records_len)
        out.append(
            audit(
                f"flip-chunk-nocrc-{pos}",
                KLASS_CRC,
                2100,
                with_log("mcap", _flip(nocrc, pos, 3)),
                "any",
                "mcap",
                note="file without CRCs",
            )
        )
    # a wrong data-section CRC in DataEnd (data intact)
    data = bytearray(base.mcap_bytes("zstd"))
    end = next(r for r in records.mcap_records(bytes(data)) if r.op == records.DATA_END)
    struct.pack_into("<I", data, end.body, zlib.crc32(b"not the data section") or 1)
    out.append(
        audit(
            "crc-data-section-wrong",
            KLASS_CRC,
            2200,
            with_log("mcap", bytes(data)),
            "issue:crc_mismatch",
            "mcap",
            fast=True,
            note="DataEnd data_section_crc wrong, data intact",
        )
    )
    # ROS 1: headers and payloads (no checksums in the format)
    for k, comp in enumerate(("none", "bz2", "lz4")):
        data = base.bag_bytes(comp)
        recs = records.bag_records(data)
        rng = random.Random(2300 + k)
        for i in range(8):
            r = rng.choice(recs)
            pos = r.start + rng.randrange(r.header_len + 8)
            bit = rng.randrange(8)
            out.append(
                audit(
                    f"flip-header-bag-{comp}-{pos}.{bit}",
                    KLASS_FLIP,
                    2300 + k,
                    with_log("bag", _flip(data, pos, bit)),
                    "sound",
                    "bag",
                    fast=i == 0 and comp == "none",
                    note=f"bag record op {r.op} at {r.start}",
                )
            )
        for i in range(5):
            r = rng.choice([r for r in recs if r.op == records.OP_CHUNK])
            pos = rng.randrange(r.data_at, r.end)
            expected = "any" if comp == "none" else "sound"
            out.append(
                audit(
                    f"flip-payload-bag-{comp}-{pos}",
                    KLASS_FLIP,
                    2300 + k,
                    with_log("bag", _flip(data, pos, 5)),
                    expected,
                    "bag",
                    fast=i == 0 and comp == "bz2",
                    note="chunk payload",
                )
            )
    # .db3: SQLite pages carry no checksum
    from .common import DB3

    db = base.ros2_files()[DB3]
    rng = random.Random(2400)
    for i in range(6):
        pos = rng.randrange(100, len(db))
        out.append(
            audit(
                f"flip-db3-{pos}",
                KLASS_FLIP,
                2400,
                with_log("ros2", _flip(db, pos, 2), DB3),
                "any",
                "ros2",
                fast=i == 0,
                note="SQLite page byte",
            )
        )
    return out
