"""Index lies: MCAP MessageIndex/ChunkIndex/Statistics, ROS 1 IndexData/ChunkInfo, ROS 2 metadata.yaml counts.

An index is a hint: a record it points at must be the record it claims
(channel, time, length); on any disagreement a reader falls back to a linear
scan and reports ``index_mismatch``, with the clean run's verdicts (the data is
all there). The two force topics have the same type and count, so reading
through a swapped index flips both blocks' verdicts.
"""

from __future__ import annotations

import struct

import yaml

from . import base, records
from .cases import Case
from .common import META, audit, inspect, with_log

KLASS = "index"
EXPECT = "same+issue:index_mismatch"


def _mcap_lies(comp: str) -> dict[str, bytes]:
    data = base.mcap_bytes(comp)
    ch = records.channels(data)
    fa, fb = ch["/fa"], ch["/fb"]
    recs = records.mcap_records(data)
    lies: dict[str, bytes] = {}

    # 1. every MessageIndex of /fa says /fb and vice versa
    b = bytearray(data)
    for r in recs:
        if r.op == records.MESSAGE_INDEX:
            (cid,) = struct.unpack_from("<H", b, r.body)
            if cid in (fa, fb):
                struct.pack_into("<H", b, r.body, fb if cid == fa else fa)
    lies["msgindex-channels-swapped"] = bytes(b)

    # 2. ChunkIndex message_index_offsets: /fa's entry points at /fb's index and back
    b = bytearray(data)
    for r in recs:
        if r.op == records.CHUNK_INDEX:
            (n,) = struct.unpack_from("<I", b, r.body + 32)
            entries = {}
            for k in range(n // 10):
                at = r.body + 36 + 10 * k
                cid, off = struct.unpack_from("<HQ", b, at)
                entries[cid] = (at, off)
            if fa in entries and fb in entries:
                struct.pack_into("<Q", b, entries[fa][0] + 2, entries[fb][1])
                struct.pack_into("<Q", b, entries[fb][0] + 2, entries[fa][1])
    lies["chunkindex-msgindex-offsets-swapped"] = bytes(b)

    # 3. MessageIndex offsets shifted by one entry within /fa (each points at the next message)
    b = bytearray(data)
    for r in recs:
        if r.op == records.MESSAGE_INDEX:
            (cid,) = struct.unpack_from("<H", b, r.body)
            (n,) = struct.unpack_from("<I", b, r.body + 2)
            if cid == fa and n >= 32:
                pairs = [struct.unpack_from("<QQ", b, r.body + 6 + 16 * k) for k in range(n // 16)]
                for k, (t, _) in enumerate(pairs):
                    struct.pack_into("<QQ", b, r.body + 6 + 16 * k, t, pairs[(k + 1) % len(pairs)][1])
    lies["msgindex-offsets-rotated"] = bytes(b)

    # 4. two ChunkIndex records swap where their chunks are (offset, length, sizes), keeping their times
    b = bytearray(data)
    cis = [r for r in recs if r.op == records.CHUNK_INDEX]
    first, last = cis[0], cis[-1]
    fa_at, fb_at = first.body + 16, last.body + 16
    span_a, span_b = bytes(b[fa_at : fa_at + 16]), bytes(b[fb_at : fb_at + 16])
    b[fa_at : fa_at + 16], b[fb_at : fb_at + 16] = span_b, span_a
    lies["chunkindex-chunks-swapped"] = bytes(b)

    # 5. one ChunkIndex points at the chunk of its neighbour (a chunk read twice, one never)
    b = bytearray(data)
    b[cis[1].body + 16 : cis[1].body + 32] = bytes(b[cis[2].body + 16 : cis[2].body + 32])
    lies["chunkindex-duplicate"] = bytes(b)

    # 6. ChunkIndex message times lie (chunk 0 claims the time range of the last chunk)
    b = bytearray(data)
    b[first.body : first.body + 16] = bytes(b[last.body : last.body + 16])
    lies["chunkindex-times"] = bytes(b)

    # 7. Statistics: message counts per channel stale (doubled /fa, zero /fb)
    b = bytearray(data)
    st = next(r for r in recs if r.op == records.STATISTICS)
    # message_count u64, schema u16, channel u32, attachment u32, metadata u32, chunk u32, start u64, end u64, map
    at = st.body + 8 + 2 + 4 * 4 + 16
    (n,) = struct.unpack_from("<I", b, at)
    for k in range(n // 10):
        cid, count = struct.unpack_from("<HQ", b, at + 4 + 10 * k)
        if cid == fa:
            struct.pack_into("<Q", b, at + 6 + 10 * k, count * 2)
        elif cid == fb:
            struct.pack_into("<Q", b, at + 6 + 10 * k, 0)
    lies["statistics-counts"] = bytes(b)
    return lies


def _bag_lies(comp: str) -> dict[str, bytes]:
    data = base.bag_bytes(comp)
    recs = records.bag_records(data)
    conns = {
        r.fields["topic"][1].decode(): struct.unpack("<I", r.fields["conn"][1])[0]
        for r in recs
        if r.op == records.OP_CONNECTION
    }
    fa, fb = conns["/fa"], conns["/fb"]
    lies: dict[str, bytes] = {}

    b = bytearray(data)
    for r in recs:
        if r.op == records.OP_INDEX:
            at, raw = r.fields["conn"]
            cid = struct.unpack("<I", raw)[0]
            if cid in (fa, fb):
                struct.pack_into("<I", b, at, fb if cid == fa else fa)
    lies["indexdata-conns-swapped"] = bytes(b)

    b = bytearray(data)
    infos = [r for r in recs if r.op == records.OP_CHUNK_INFO]
    a_at, b_at = infos[0].fields["chunk_pos"][0], infos[-1].fields["chunk_pos"][0]
    pa, pb = bytes(b[a_at : a_at + 8]), bytes(b[b_at : b_at + 8])
    b[a_at : a_at + 8], b[b_at : b_at + 8] = pb, pa
    lies["chunkinfo-pos-swapped"] = bytes(b)

    b = bytearray(data)
    b[infos[1].fields["chunk_pos"][0] : infos[1].fields["chunk_pos"][0] + 8] = infos[2].fields["chunk_pos"][1]
    lies["chunkinfo-duplicate"] = bytes(b)

    b = bytearray(data)
    for r in infos:  # per-connection counts in the ChunkInfo data: (conn u32, count u32) pairs
        for k in range(r.data_len // 8):
            cid, count = struct.unpack_from("<II", b, r.data_at + 8 * k)
            if cid == fa:
                struct.pack_into("<I", b, r.data_at + 8 * k + 4, count + 5)
    lies["chunkinfo-counts"] = bytes(b)

    b = bytearray(data)
    for r in recs:  # IndexData offsets rotated within each /fa index
        if r.op == records.OP_INDEX and struct.unpack("<I", r.fields["conn"][1])[0] == fa:
            n = r.data_len // 12
            entries = [struct.unpack_from("<III", b, r.data_at + 12 * k) for k in range(n)]
            for k, (s, ns, _) in enumerate(entries):
                struct.pack_into("<III", b, r.data_at + 12 * k, s, ns, entries[(k + 1) % n][2])
    lies["indexdata-offsets-rotated"] = bytes(b)
    return lies


def _metadata_lies() -> dict[str, bytes]:
    meta = yaml.safe_load(base.ros2_files()[META])
    info = meta["rosbag2_bagfile_information"]
    lies = {}

    def variant(fn: object) -> bytes:
        m = yaml.safe_load(base.ros2_files()[META])
        fn(m["rosbag2_bagfile_information"])  # type: ignore[operator]
        return yaml.safe_dump(m, sort_keys=False).encode()

    def topic(i: dict, name: str) -> dict:
        return next(t for t in i["topics_with_message_count"] if t["topic_metadata"]["name"] == name)

    lies["metadata-count-high"] = variant(lambda i: topic(i, "/fa").__setitem__("message_count", 10 * base.N))
    lies["metadata-count-zero"] = variant(lambda i: topic(i, "/fb").__setitem__("message_count", 0))
    lies["metadata-count-low"] = variant(lambda i: topic(i, "/v").__setitem__("message_count", 7))
    lies["metadata-total-stale"] = variant(lambda i: i.__setitem__("message_count", 1))
    del info
    return lies


def cases() -> list[Case]:
    out: list[Case] = []
    fast = {
        "msgindex-channels-swapped",
        "chunkindex-chunks-swapped",
        "indexdata-conns-swapped",
        "metadata-count-high",
        "statistics-counts",
    }
    for k, comp in enumerate(base.MCAP_COMPRESSIONS):
        for name, data in _mcap_lies(comp).items():
            files = with_log("mcap", data)
            out.append(
                audit(
                    f"index-mcap-{comp}-{name}",
                    KLASS,
                    3000 + k,
                    files,
                    EXPECT,
                    "mcap",
                    fast=comp == "zstd" and name in fast,
                )
            )
            if name == "statistics-counts" or k == 0:
                out.append(
                    inspect(
                        f"index-mcap-{comp}-{name}-inspect",
                        KLASS,
                        3000 + k,
                        files,
                        EXPECT,
                        "mcap",
                        fast=comp == "zstd" and name == "statistics-counts",
                    )
                )
    for k, comp in enumerate(("none", "bz2", "lz4")):
        for name, data in _bag_lies(comp).items():
            out.append(
                audit(
                    f"index-bag-{comp}-{name}",
                    KLASS,
                    3100 + k,
                    with_log("bag", data),
                    EXPECT,
                    "bag",
                    fast=comp == "none" and name in fast,
                )
            )
    for name, data in _metadata_lies().items():
        files = with_log("ros2", data, META)
        # the bag-wide total is read by neither audit nor inspect: a stale one must not change anything,
        # and issue 9 leaves open whether it is reported
        expect = "same" if name == "metadata-total-stale" else EXPECT
        out.append(audit(f"index-ros2-{name}", KLASS, 3200, files, expect, "ros2", fast=name in fast))
        out.append(inspect(f"index-ros2-{name}-inspect", KLASS, 3200, files, expect, "ros2", fast=name in fast))
    return out
