"""MCAP verification: chunk and section CRCs, indexes checked against records, bounded decompression.

Every file here is written by the real ``mcap`` writer (or, for records no
writer produces, assembled record by record as the spec lays them out) and
then damaged the way a disk, a network copy or a hostile producer would.
"""

from __future__ import annotations

import itertools
import json
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pocli.errors import RecordingError
from pocli.io import ReadOptions, read, verification
from pocli.io.mcap import scan_mcap

T0 = 1_700_000_000_000_000_000
ROOT = Path(__file__).resolve().parents[2]
WRENCH, TWIST = "geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/TwistStamped"


# Every test twice: the MCAP read on worker threads and on the calling thread (tests/io/conftest.py).
pytestmark = pytest.mark.usefixtures("mcap_read_threads")


def _store() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _wrench(store: Any, t: int, f: np.ndarray) -> bytes:  # type: ignore[type-arg]
    T = store.types
    v = T["geometry_msgs/msg/Vector3"]
    header = T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](t // 10**9, t % 10**9), "tool")
    msg = T[WRENCH](header, T["geometry_msgs/msg/Wrench"](v(*f.tolist()), v(0.0, 0.0, 0.0)))
    return bytes(store.serialize_cdr(msg, WRENCH))


def _twist(store: Any, t: int, w: np.ndarray) -> bytes:  # type: ignore[type-arg]
    T = store.types
    v = T["geometry_msgs/msg/Vector3"]
    header = T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](t // 10**9, t % 10**9), "tool")
    msg = T[TWIST](header, T["geometry_msgs/msg/Twist"](v(*w.tolist()), v(0.0, 0.0, 0.0)))
    return bytes(store.serialize_cdr(msg, TWIST))


def write_three(
    path: Path, n: int = 400, compression: str = "zstd", chunk_size: int = 8192, data_crcs: bool = False
) -> tuple[Path, dict[str, np.ndarray]]:  # type: ignore[type-arg]
    """/wrench and /twist make a passive port (f.v > 0); /decoy is a wrench that would make it active."""
    from mcap.writer import CompressionType, Writer

    rng = np.random.default_rng(42)
    v = rng.normal(size=(n, 3))
    f = 3.0 * v + 0.1 * np.abs(rng.normal(size=(n, 3))) * np.sign(v)  # f.v > 0 every sample
    decoy = -f
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    store = _store()
    kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}[compression]
    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=chunk_size, compression=kind, enable_data_crcs=data_crcs)
        w.start(profile="ros2", library="test")
        sids = {}
        for name in (WRENCH, TWIST):
            text, _ = store.generate_msgdef(name, ros_version=2)
            sids[name] = w.register_schema(name, "ros2msg", text.encode())
        cw = w.register_channel("/wrench", "cdr", sids[WRENCH])
        ct = w.register_channel("/twist", "cdr", sids[TWIST])
        cd = w.register_channel("/decoy", "cdr", sids[WRENCH])
        for i in range(n):
            ti = int(t[i])
            w.add_message(cw, log_time=ti, publish_time=ti, data=_wrench(store, ti, f[i]))
            w.add_message(ct, log_time=ti, publish_time=ti, data=_twist(store, ti, v[i]))
            w.add_message(cd, log_time=ti, publish_time=ti, data=_wrench(store, ti, decoy[i]))
        w.finish()
    return path, {"f": f, "v": v, "decoy": decoy, "t": t}


PORT = ["dev=/wrench.wrench.force,/twist.twist.linear"]
WANTED = ("/wrench.wrench.force", "/twist.twist.linear")


# -- a small MCAP record toolkit (spec: https://mcap.dev/spec) --------------------------------


def _summary(data: bytes) -> tuple[int, int, list[tuple[int, int, int]]]:
    """(summary start, footer position, [(opcode, record start, body length)] of the summary)."""
    footer = len(data) - 8 - 29
    summary_start, offset_start, _ = struct.unpack_from("<QQI", data, footer + 9)
    end = offset_start or footer
    out = []
    pos = summary_start
    while pos < end:
        op, length = struct.unpack_from("<BQ", data, pos)
        out.append((op, pos, length))
        pos += 9 + length
    return summary_start, footer, out


def _fix_summary_crc(buf: bytearray) -> None:
    summary_start, footer, _ = _summary(bytes(buf))
    struct.pack_into("<I", buf, footer + 9 + 16, zlib.crc32(bytes(buf[summary_start : footer + 9 + 16])))


def _chunk_index_maps(data: bytes) -> list[tuple[int, dict[int, int]]]:
    """For each ChunkIndex: (position of its offset map, {channel: position of the offset field})."""
    _, _, records = _summary(data)
    out = []
    for op, pos, _ in records:
        if op != 8:
            continue
        body = pos + 9
        (nmap,) = struct.unpack_from("<I", data, body + 32)
        fields = {}
        for k in range(nmap // 10):
            (cid,) = struct.unpack_from("<H", data, body + 36 + 10 * k)
            fields[cid] = body + 36 + 10 * k + 2
        out.append((body, fields))
    return out


def _channel_ids(path: Path) -> dict[str, int]:
    return {ch.topic: cid for cid, ch in scan_mcap(path, ()).channels.items()}


def _wrench_index(clean: Path, which: int) -> tuple[bytearray, int, dict[str, int]]:
    """The file's bytes, where chunk ``which``'s MessageIndex record of /wrench starts, and the channel ids."""
    ids = _channel_ids(clean)
    buf = bytearray(clean.read_bytes())
    _, fields = _chunk_index_maps(bytes(buf))[which]
    (off,) = struct.unpack_from("<Q", buf, fields[ids["/wrench"]])
    return buf, off, ids


def _swap_message_indexes(path: Path, a: int, b: int, out: Path) -> Path:
    """Swap channels a and b in every chunk's index: a's index now lists b's messages (a consistent lie)."""
    buf = bytearray(path.read_bytes())
    for _, fields in _chunk_index_maps(bytes(buf)):
        (oa,) = struct.unpack_from("<Q", buf, fields[a])
        (ob,) = struct.unpack_from("<Q", buf, fields[b])
        struct.pack_into("<Q", buf, fields[a], ob)
        struct.pack_into("<Q", buf, fields[b], oa)
        # The MessageIndex records say which channel they index: make them agree with the lie.
        struct.pack_into("<H", buf, ob + 9, a)
        struct.pack_into("<H", buf, oa + 9, b)
    _fix_summary_crc(buf)
    out.write_bytes(bytes(buf))
    return out


# -- indexes are hints -------------------------------------------------------------------------


def test_swapped_message_index_keeps_the_clean_verdict(tmp_path: Path) -> None:
    from pocli.auditing import audit_file

    clean, a = write_three(tmp_path / "clean.mcap")
    ids = _channel_ids(clean)
    bad = _swap_message_indexes(clean, ids["/wrench"], ids["/decoy"], tmp_path / "swapped.mcap")
    # The lie is well formed: python mcap's own reader follows it without complaint.
    from mcap.reader import make_reader

    with bad.open("rb") as fh:
        assert sum(1 for _ in make_reader(fh).iter_messages(topics=["/wrench"])) == 400

    good = audit_file(clean, ports=PORT)
    lied = audit_file(bad, ports=PORT)
    assert good.verdict == "passive"
    assert lied.verdict == good.verdict
    np.testing.assert_array_equal(lied.recording["/wrench.wrench.force"].values, a["f"])
    codes = [i.code for i in lied.recording.issues]
    assert codes == ["index_mismatch"]
    assert "another channel" in lied.recording.issues[0].message
    assert lied.recording.metadata["container_reader"] == "pocli (record walk)"
    with pytest.raises(RecordingError, match=r"index disagrees with its records.*--strict"):
        read(bad, ReadOptions(wanted=WANTED, strict=True))


def test_chunk_index_pointing_elsewhere_falls_back_to_the_walk(tmp_path: Path) -> None:
    clean, a = write_three(tmp_path / "clean.mcap")
    buf = bytearray(clean.read_bytes())
    _, _, records = _summary(bytes(buf))
    first = next(pos for op, pos, _ in records if op == 8)
    (start,) = struct.unpack_from("<Q", buf, first + 9 + 16)
    struct.pack_into("<Q", buf, first + 9 + 16, start + 1)  # chunk_start_offset one byte off
    _fix_summary_crc(buf)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(buf))
    rec = read(bad, ReadOptions(wanted=WANTED))
    np.testing.assert_array_equal(rec["/wrench.wrench.force"].values, a["f"])
    assert [i.code for i in rec.issues] == ["index_mismatch"]
    assert "runs into an indexed chunk" in rec.issues[0].message  # the header before it no longer ends there


def test_a_dropped_index_entry_is_seen(tmp_path: Path) -> None:
    """A MessageIndex that leaves one message out would lose it silently: the chunk no longer tiles."""
    clean, a = write_three(tmp_path / "clean.mcap")
    buf, off, _ = _wrench_index(clean, 0)
    # Point the first entry at the second message (same channel, but another time): a duplicate, one lost.
    t1, o1 = struct.unpack_from("<QQ", buf, off + 15 + 16)
    struct.pack_into("<QQ", buf, off + 15, t1, o1)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(buf))
    rec = read(bad, ReadOptions(wanted=WANTED))
    np.testing.assert_array_equal(rec["/wrench.wrench.force"].values, a["f"])
    assert [i.code for i in rec.issues] == ["index_mismatch"]


def test_stale_statistics_are_reported_not_used(tmp_path: Path) -> None:
    clean, _ = write_three(tmp_path / "clean.mcap")
    buf = bytearray(clean.read_bytes())
    _, _, records = _summary(bytes(buf))
    stats = next(pos for op, pos, _ in records if op == 11)
    struct.pack_into("<Q", buf, stats + 9, 5)
    _fix_summary_crc(buf)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(buf))
    rec = read(bad)
    assert rec.topics["/wrench"].count == 400 and rec.topics["/decoy"].count == 400
    assert [i.code for i in rec.issues] == ["index_mismatch"]
    assert "statistics count 5 messages but its chunks hold 1200" in rec.issues[0].message
    assert rec.metadata["container_reader"] == "pocli (summary indexes, numpy)"


def test_a_summary_that_fails_its_crc_is_not_trusted(tmp_path: Path, crc_path: str) -> None:
    clean, a = write_three(tmp_path / "clean.mcap")
    buf = bytearray(clean.read_bytes())
    _, _, records = _summary(bytes(buf))
    stats = next(pos for op, pos, _ in records if op == 11)
    struct.pack_into("<Q", buf, stats + 9, 5)  # summary CRC left as it was
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(buf))
    rec = read(bad, ReadOptions(wanted=WANTED))
    np.testing.assert_array_equal(rec["/twist.twist.linear"].values, a["v"])
    assert [i.code for i in rec.issues] == ["index_mismatch"]
    assert "summary section does not match its CRC" in rec.issues[0].message


# -- CRCs ----------------------------------------------------------------------------------------


def _flip_in_chunk(path: Path, out: Path, back: int = 200, which: int = 0) -> Path:
    """Flip one byte inside a chunk's records (an uncompressed chunk: the bytes are the records)."""
    buf = bytearray(path.read_bytes())
    _, _, records = _summary(bytes(buf))
    first = [pos for op, pos, _ in records if op == 8][which]
    start, length = struct.unpack_from("<QQ", buf, first + 9 + 16)
    buf[start + length - back] ^= 0x40
    out.write_bytes(bytes(buf))
    return out


@pytest.fixture(params=["zlib", "isal"])
def crc_path(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Each CRC check once with zlib's CRC and once with ISA-L's (pocli._crc; the files here are small)."""
    from pocli import _crc

    monkeypatch.setattr(_crc, "_loaded", [])
    if request.param == "isal":
        _crc.load(_crc.LOAD_BYTES)
        monkeypatch.setattr(_crc, "FAST_BYTES", 0)
        monkeypatch.setattr(_crc, "LOAD_BYTES", 0)
    return str(request.param)


@pytest.mark.parametrize("indexed", [True, False])
def test_a_chunk_that_fails_its_crc_is_left_out_and_reported(tmp_path: Path, indexed: bool, crc_path: str) -> None:
    clean, a = write_three(tmp_path / "clean.mcap", compression="")
    # Indexed: the first chunk (it holds the schemas and channels, which the summary repeats).
    # Walked (summary cut off): the second, since without the first no channel is defined at all.
    which = 0 if indexed else 1
    bad = _flip_in_chunk(clean, tmp_path / "bad.mcap", which=which)
    if not indexed:
        data = bad.read_bytes()
        bad.write_bytes(data[: _summary(data)[0]])
    rec = read(bad, ReadOptions(wanted=WANTED))
    force = rec["/wrench.wrench.force"]
    crc = [i for i in rec.issues if i.code == "crc_mismatch"]
    assert len(crc) == 1
    kept = np.isin(a["t"], force.t_ns)
    lost = np.flatnonzero(~kept)
    assert 0 < lost.size < 400 and np.all(np.diff(lost) == 1)  # one contiguous chunk's worth
    # What is kept is exactly the messages of the other chunks, values intact.
    np.testing.assert_array_equal(force.values, a["f"][kept])
    np.testing.assert_array_equal(rec["/twist.twist.linear"].t_ns, force.t_ns)
    t0 = int(force.t_ns[0]) if indexed else int(a["t"][0])
    span = crc[0].times_s
    assert span == pytest.approx(((a["t"][lost[0]] - t0) * 1e-9, (a["t"][lost[-1]] - t0) * 1e-9))
    if indexed:
        assert crc[0].count == 3 * lost.size
        assert f"{3 * lost.size} messages" in crc[0].message
    with pytest.raises(RecordingError, match=r"do not match their CRC.*--strict"):
        read(bad, ReadOptions(wanted=WANTED, strict=True))
    with verification(strict=True), pytest.raises(RecordingError, match="CRC"):
        read(bad, ReadOptions(wanted=WANTED))


def test_a_zstd_chunk_with_corrupt_bytes_never_gives_wrong_numbers(tmp_path: Path) -> None:
    clean, a = write_three(tmp_path / "clean.mcap")
    bad = _flip_in_chunk(clean, tmp_path / "bad.mcap", back=300)
    rec = read(bad, ReadOptions(wanted=WANTED))
    force = rec["/wrench.wrench.force"]
    assert {i.code for i in rec.issues} <= {"crc_mismatch", "corrupt_chunk"} and rec.issues
    keep = np.isin(a["t"], force.t_ns)
    np.testing.assert_array_equal(force.values, a["f"][keep])


@pytest.mark.parametrize("step", [1, 1 << 62], ids=["a step a chunk", "one step"])
@pytest.mark.parametrize("indexed", [True, False])
def test_data_section_crc(
    tmp_path: Path, indexed: bool, crc_path: str, step: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    from pocli.io import mcap

    # The indexed read computes it behind the chunks read, in steps of _PASS_STEP bytes.
    monkeypatch.setattr(mcap, "_PASS_STEP", step)
    clean, a = write_three(tmp_path / "clean.mcap", data_crcs=True)
    if not indexed:  # cut off the summary: the walk meets DataEnd and checks it
        data = clean.read_bytes()
        clean.write_bytes(data[: _summary(data)[0]])
    assert read(clean, ReadOptions(wanted=WANTED)).issues == []
    buf = bytearray(clean.read_bytes())
    # The Header record's library string: covered by the data-section CRC and by nothing else.
    at = bytes(buf).index(b"test", 8)
    buf[at] ^= 0x20
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(buf))
    rec = read(bad, ReadOptions(wanted=WANTED))
    np.testing.assert_array_equal(rec["/wrench.wrench.force"].values, a["f"])
    assert [i.code for i in rec.issues] == ["crc_mismatch"]
    assert "data section" in rec.issues[0].message
    assert rec.metadata["container_reader"].endswith("(summary indexes, numpy)" if indexed else "(record walk)")
    with pytest.raises(RecordingError, match="data section"):
        read(bad, ReadOptions(wanted=WANTED, strict=True))


# -- bounded decompression -----------------------------------------------------------------------


def _rec(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _s(text: str) -> bytes:
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def _chunk(records: bytes, compression: str, data: bytes, claimed: int | None = None, t: int = T0) -> bytes:
    usize = len(records) if claimed is None else claimed
    body = struct.pack("<QQQI", t, t, usize, 0) + _s(compression) + struct.pack("<Q", len(data)) + data
    return _rec(6, body)


def _assemble(*chunks: bytes) -> bytes:
    """An unindexed ROS 2 MCAP with one std_msgs/Float64 channel and the given chunks."""
    header = _rec(1, _s("ros2") + _s("test"))
    schema = _rec(3, struct.pack("<H", 1) + _s("std_msgs/msg/Float64") + _s("ros2msg") + _s("float64 data"))
    channel = _rec(4, struct.pack("<HH", 1, 1) + _s("/x") + _s("cdr") + struct.pack("<I", 0))
    tail = _rec(15, struct.pack("<I", 0)) + _rec(2, struct.pack("<QQI", 0, 0, 0))
    magic = b"\x89MCAP0\r\n"
    return magic + header + schema + channel + b"".join(chunks) + tail + magic


def _messages(values: list[float], t0: int = T0) -> bytes:
    out = b""
    for i, v in enumerate(values):
        body = struct.pack("<HIQQ", 1, i, t0 + i * 1000, t0 + i * 1000) + struct.pack("<BBxxd", 0, 1, v)
        out += _rec(5, body)
    return out


def _good_chunk() -> bytes:
    records = _messages([1.0, 2.0, 3.0])
    return _chunk(records, "", records)


def _zstd_frame_claiming(size: int) -> bytes:
    """A zstd frame whose header claims ``size`` bytes (only a small frame's blocks follow)."""
    import zstandard

    small = zstandard.ZstdCompressor(write_content_size=True).compress(b"\0" * 100_000)
    fhd = small[4]
    single, fcs_flag, did_flag = (fhd >> 5) & 1, fhd >> 6, fhd & 3
    pos = 5 + (0 if single else 1) + (0, 1, 2, 4)[did_flag]
    fcs = ((1 if single else 0), 2, 4, 8)[fcs_flag]
    return small[:4] + bytes([(fhd & 0x3F) | 0xC0]) + small[5:pos] + struct.pack("<Q", size) + small[pos + fcs :]


def _bombs(tmp_path: Path) -> dict[str, Path]:
    import lz4.frame
    import zstandard

    assert zstandard.frame_content_size(_zstd_frame_claiming(6 << 30)) == 6 << 30
    zeros = b"\0" * (64 << 20)
    z = zstandard.ZstdCompressor(level=1, write_content_size=False).compressobj()
    honest = b"".join([z.compress(zeros) for _ in range(32)] + [z.flush()])  # 2 GiB once decompressed
    lz = lz4.frame.compress(b"\0" * (200 << 20))  # 200 MiB once decompressed
    cases = {
        "clean": _assemble(_good_chunk()),
        "zstd-header-6GB": _assemble(
            _good_chunk(), _chunk(b"", "zstd", _zstd_frame_claiming(6 << 30), 1 << 20, T0 + 10**6)
        ),
        "chunk-claims-6GB": _assemble(_good_chunk(), _chunk(b"", "zstd", honest, 6 << 30, T0 + 10**6)),
        "zstd-expands-past-claim": _assemble(_good_chunk(), _chunk(b"", "zstd", honest, 1 << 20, T0 + 10**6)),
        "lz4-expands-past-claim": _assemble(_good_chunk(), _chunk(b"", "lz4", lz, 1 << 20, T0 + 10**6)),
        "partial-zstd-bomb": _assemble(_good_chunk(), _chunk(b"", "zstd", honest, 1 << 20, T0 + 10**6))[:-60],
    }
    out = {}
    for name, data in cases.items():
        assert len(data) < 1_000_000, name
        p = tmp_path / f"{name}.mcap"
        p.write_bytes(data)
        out[name] = p
    return out


_PEAK = """
import json, resource, sys
from pocli.io import ReadOptions, read
try:
    rec = read(sys.argv[1], ReadOptions(wanted=("/x.data",)))
    out = {"values": rec["/x.data"].values.tolist(), "codes": [i.code for i in rec.issues]}
except Exception as err:
    out = {"error": type(err).__name__ + ": " + str(err)}
out["peak_kb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps(out))
"""


def _peak(path: Path) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-c", _PEAK, str(path)], capture_output=True, text=True, env=env, timeout=120, check=True
    )
    return dict(json.loads(done.stdout))


def test_decompression_bombs_stay_small(tmp_path: Path) -> None:
    files = _bombs(tmp_path)
    base = _peak(files["clean"])
    assert base["values"] == [1.0, 2.0, 3.0] and base["codes"] == []
    for name, path in files.items():
        got = _peak(path)
        assert "error" not in got, (name, got)
        assert got["values"] == [1.0, 2.0, 3.0], name  # the good chunk is kept, the bomb left out
        if name.startswith("partial"):  # the file ends inside the bomb: what it completes, never more
            assert got["codes"] == ["truncated"], (name, got["codes"])
        elif name != "clean":
            assert "corrupt_chunk" in got["codes"], (name, got["codes"])
        extra_mb = (got["peak_kb"] - base["peak_kb"]) / 1024
        assert extra_mb < 200, (name, extra_mb)


def test_bomb_messages_and_strict(tmp_path: Path) -> None:
    files = _bombs(tmp_path)
    rec = read(files["chunk-claims-6GB"], ReadOptions(wanted=("/x.data",)))
    issue = next(i for i in rec.issues if i.code == "corrupt_chunk")
    assert "over the limit of 1073741824 bytes" in issue.message and "--max-chunk-bytes" in issue.message
    rec = read(files["lz4-expands-past-claim"], ReadOptions(wanted=("/x.data",)))
    assert "more than the 1048576 bytes it claims" in next(i for i in rec.issues if i.code == "corrupt_chunk").message
    with pytest.raises(RecordingError, match="claims"):
        read(files["zstd-header-6GB"], ReadOptions(wanted=("/x.data",), strict=True))
    # A lower limit refuses honest chunks too, and says how to raise it.
    clean = write_three(tmp_path / "c.mcap")[0]
    with pytest.raises(RecordingError, match=r"no decodable messages.*over the limit of 1000 bytes.*max-chunk-bytes"):
        read(clean, ReadOptions(wanted=WANTED, max_chunk_bytes=1000))


def test_cli_strict_and_max_chunk_bytes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from pocli.cli import main

    clean, _ = write_three(tmp_path / "clean.mcap", compression="")
    bad = _flip_in_chunk(clean, tmp_path / "bad.mcap", which=1)
    # inspect samples the first, middle and last chunk of each topic: a bad first chunk is reported, ...
    first_bad = _flip_in_chunk(clean, tmp_path / "first.mcap", which=0)
    assert main(["inspect", str(first_bad), "--json", "-"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [i["code"] for i in doc["issues"]].count("crc_mismatch") == 1
    # ... the second is not read (nor reported) by a sampled inspect, and --strict reads every chunk.
    assert main(["inspect", str(bad), "--json", "-"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert "crc_mismatch" not in [i["code"] for i in doc["issues"]]
    assert [t["count"] for t in doc["topics"]] == [400, 400, 400]
    assert main(["inspect", str(bad), "--strict"]) == 2
    err = capsys.readouterr().err
    assert "do not match their CRC" in err and len(err.strip().splitlines()) == 1
    assert main(["audit", str(bad), "--port", PORT[0], "--strict", "-q"]) == 2
    assert "--strict" in capsys.readouterr().err
    assert main(["audit", str(clean), "--port", PORT[0], "--max-chunk-bytes", "100", "-q"]) == 2
    assert "over the limit of 100 bytes" in capsys.readouterr().err
    assert main(["audit", str(clean), "--port", PORT[0], "--strict", "-q"]) == 0


def test_a_bad_chunk_and_a_lying_index_are_each_reported_once(tmp_path: Path) -> None:
    clean, a = write_three(tmp_path / "clean.mcap", compression="")
    crc_bad = _flip_in_chunk(clean, tmp_path / "crc.mcap", which=0)
    ids = _channel_ids(clean)
    both = _swap_message_indexes(crc_bad, ids["/wrench"], ids["/decoy"], tmp_path / "both.mcap")
    rec = read(both, ReadOptions(wanted=WANTED))
    codes = sorted(i.code for i in rec.issues)
    assert codes == ["crc_mismatch", "index_mismatch"]
    force = rec["/wrench.wrench.force"]
    np.testing.assert_array_equal(force.values, a["f"][np.isin(a["t"], force.t_ns)])
    assert 0 < len(force) < 400


@pytest.mark.parametrize("compression", ["zstd", "", "lz4"])
def test_seeded_damage_never_gives_a_traceback_or_a_wrong_number(tmp_path: Path, compression: str) -> None:
    """Bit flips, zeroed words and truncation: a one-line error, or values equal to the clean file's."""
    import random

    from pocli.errors import PocliError

    clean, a = write_three(tmp_path / "clean.mcap", n=60, compression=compression, chunk_size=2048)
    data = clean.read_bytes()
    rng = random.Random(7)
    outcomes = {"read": 0, "error": 0}
    for _ in range(40):
        buf = bytearray(data)
        kind = rng.choice(["flip", "flip", "cut", "zero"])
        if kind == "flip":
            for _ in range(rng.randint(1, 3)):
                buf[rng.randrange(len(buf))] ^= 1 << rng.randrange(8)
        elif kind == "cut":
            buf = buf[: rng.randrange(len(buf))]
        else:
            at = rng.randrange(len(buf))
            buf[at : at + 8] = b"\0" * 8
        bad = tmp_path / "bad.mcap"
        bad.write_bytes(bytes(buf))
        for options in (ReadOptions(wanted=WANTED), ReadOptions()):
            try:
                rec = read(bad, options)
            except PocliError as err:
                assert "\n" not in str(err) and "bad.mcap" in str(err)
                outcomes["error"] += 1
                continue
            outcomes["read"] += 1
            if options.wanted is not None:
                force = rec["/wrench.wrench.force"]
                kept = np.isin(a["t"], force.t_ns)
                assert int(kept.sum()) == len(force)
                np.testing.assert_array_equal(force.values, a["f"][kept])
    assert outcomes["read"] > outcomes["error"] > 0


# -- strided runs: the checks in a few numpy calls (mcap._run_of, mcap._tiling) -------------------


def _read_damaged(tmp_path: Path, buf: bytearray) -> Any:
    """Write the damaged bytes to a file and read its wanted paths."""
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(buf))
    return read(bad, ReadOptions(wanted=WANTED))


def _chunk_records_at(buf: bytearray, which: int) -> tuple[int, int]:
    """(start of the records, position of the CRC) of an uncompressed chunk."""
    _, _, records = _summary(bytes(buf))
    first = [pos for op, pos, _ in records if op == 8][which]
    (start,) = struct.unpack_from("<Q", buf, first + 9 + 16)
    (n,) = struct.unpack_from("<I", buf, start + 9 + 28)
    return start + 9 + 32 + n + 8, start + 9 + 24


def test_every_chunk_of_an_interleaved_file_checks_as_strided_runs(tmp_path: Path) -> None:
    """The fast checks apply to the recorder's layout and give what the entry-by-entry checks give."""
    import mmap

    from pocli.io.mcap import _Scanner

    clean, _ = write_three(tmp_path / "clean.mcap", n=1000)
    s = _Scanner(clean, WANTED)
    size = clean.stat().st_size
    with clean.open("rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        found_summary = s.summary(mm, size)
        assert found_summary is not None
        chunks = sorted(found_summary[0], key=lambda c: c.start)
        heads = s.verify_layout(mm, size, chunks)
        assert len(chunks) > 3
        for ci in chunks:
            records, why = s.unpack(mm, heads[ci.start])
            assert records is not None, why
            buf = np.frombuffer(records, np.uint8)
            entries = s.message_indexes(mm, ci)
            found = s.verify_entries(buf, records, ci.start, entries)
            assert all(f.run is not None for f in found.values())
            for cid, f in found.items():
                one = s.entries_of(buf, records, ci.start, cid, entries[cid])
                np.testing.assert_array_equal(f.offs, one.offs)
                np.testing.assert_array_equal(f.lens, one.lens)
                np.testing.assert_array_equal(f.log_ns, one.log_ns)


def test_tiling_of_runs_needs_them_to_follow_each_other() -> None:
    from pocli.io.mcap import _Found, _tiling

    def run(first: int, step: int, rec: int, n: int) -> _Found:
        return _Found(np.zeros((n, 2), np.uint64), (first, step, rec))

    # Three channels written in turn, 40 + 50 + 60 bytes a round, the last round cut after two.
    assert _tiling([run(10, 150, 40, 5), run(50, 150, 50, 5), run(100, 150, 60, 4)]) == (
        10,
        10 + 5 * 40 + 5 * 50 + 4 * 60,
    )
    assert _tiling([run(10, 150, 40, 5), run(50, 150, 50, 4), run(100, 150, 60, 4)]) == (10, 10 + 200 + 200 + 240)
    assert _tiling([run(0, 40, 40, 7)]) == (0, 280)
    assert _tiling([run(0, 48, 40, 7)]) is None  # 8 bytes between messages of one channel
    assert _tiling([run(10, 150, 40, 5), run(52, 150, 48, 5), run(100, 150, 60, 5)]) is None  # a 2-byte hole
    assert _tiling([run(10, 150, 40, 5), run(50, 150, 50, 5), run(100, 150, 60, 3)]) is None  # one round short
    assert _tiling([run(10, 150, 40, 4), run(50, 150, 50, 5), run(100, 150, 60, 5)]) is None  # counts rise
    assert _tiling([run(10, 150, 40, 5), run(50, 151, 50, 5), run(100, 150, 60, 5)]) is None  # strides differ
    assert _tiling([run(10, 150, 40, 5), _Found(np.zeros((1, 2), np.uint64), None)]) is None


def test_an_entry_with_another_time_inside_a_strided_run_is_seen(tmp_path: Path) -> None:
    clean, a = write_three(tmp_path / "clean.mcap")
    buf, off, _ = _wrench_index(clean, 1)
    (nbytes,) = struct.unpack_from("<I", buf, off + 11)
    k = nbytes // 32  # the middle entry: the offsets stay a constant stride
    (t,) = struct.unpack_from("<Q", buf, off + 15 + 16 * k)
    struct.pack_into("<Q", buf, off + 15 + 16 * k, t + 1)
    rec = _read_damaged(tmp_path, buf)
    np.testing.assert_array_equal(rec["/wrench.wrench.force"].values, a["f"])
    assert [i.code for i in rec.issues] == ["index_mismatch"]
    assert "another time than its message" in rec.issues[0].message


def test_a_message_of_another_channel_inside_a_strided_run_is_seen(tmp_path: Path) -> None:
    """A record re-labelled to another channel (chunk CRC made to match): the index no longer holds."""
    clean, a = write_three(tmp_path / "clean.mcap", compression="")
    buf, off, ids = _wrench_index(clean, 1)
    records_at, crc_at = _chunk_records_at(buf, 1)
    (nbytes,) = struct.unpack_from("<I", buf, off + 11)
    (_, moff) = struct.unpack_from("<QQ", buf, off + 15 + 16 * (nbytes // 32))
    struct.pack_into("<H", buf, records_at + moff + 9, ids["/decoy"])
    (usize,) = struct.unpack_from("<Q", buf, crc_at - 8)  # the chunk's uncompressed size, before its CRC
    struct.pack_into("<I", buf, crc_at, zlib.crc32(bytes(buf[records_at : records_at + usize])))
    rec = _read_damaged(tmp_path, buf)
    assert [i.code for i in rec.issues] == ["index_mismatch"]
    assert "another channel" in rec.issues[0].message
    force = rec["/wrench.wrench.force"]
    assert force.values.shape == (399, 3)  # the walk reads the re-labelled record as /decoy's
    np.testing.assert_array_equal(force.values, a["f"][np.isin(a["t"], force.t_ns)])


@pytest.mark.parametrize("step", [1, 7, 4096, 1 << 30])
@pytest.mark.parametrize("crc_end", [None, 0, 1, 5000, 20_000])
def test_the_bytes_passed_behind_the_chunks_have_the_crc_of_the_bytes_before_data_end(
    tmp_path: Path, step: int, crc_end: int | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    import mmap

    from pocli.io import mcap

    data = np.random.default_rng(step).integers(0, 256, 20_000, dtype=np.uint8).tobytes()
    path = tmp_path / "bytes"
    path.write_bytes(data)
    monkeypatch.setattr(mcap, "_PASS_STEP", step)
    with path.open("rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        passed = mcap._Passed(mm, crc_end)
        for end in (0, 3, 3, 900, 12_000, 19_999):  # chunk starts, in file order
            passed.to(end)
            assert passed.pos <= end
        passed.to(20_000, final=True)
        assert passed.pos == 20_000
        assert passed.crc == (zlib.crc32(data[:crc_end]) if crc_end is not None else 0)
        assert bytes(mm[:]) == data  # dropped pages read back from the file


@pytest.mark.parametrize("crc_end", [None, 10_000, 20_000])
def test_a_long_stretch_passed_is_checked_and_dropped_in_pieces(
    tmp_path: Path, crc_end: int | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Chunks not read (another topic's) between two read ones: never mapped all at once, and the same CRC.
    import mmap

    from pocli.io import mcap

    data = np.random.default_rng(5).integers(0, 256, 20_000, dtype=np.uint8).tobytes()
    path = tmp_path / "bytes"
    path.write_bytes(data)
    monkeypatch.setattr(mcap, "_CRC_PIECE", 4096)
    dropped: list[tuple[int, int]] = []
    real = mcap._release
    monkeypatch.setattr(mcap, "_release", lambda mm, a, b: (dropped.append((a, b)), real(mm, a, b))[1])
    with path.open("rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        passed = mcap._Passed(mm, crc_end)
        passed.to(20_000, final=True)
        assert passed.crc == (zlib.crc32(data[:crc_end]) if crc_end is not None else 0)
    assert dropped[0][0] == 0 and dropped[-1][1] == 20_000
    assert all(b - a <= 4096 for a, b in dropped)
    assert all(b == c for (_, b), (c, _) in itertools.pairwise(dropped))  # they tile the stretch
