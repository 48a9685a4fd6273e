"""ROS 1 and ROS 2 bags whose index, chunks or metadata lie: checked, bounded, reported.

Every bag here is written by rosbags' real writers, then patched byte by byte
the way a faulty recorder, a broken copy or a hostile file would.
"""

from __future__ import annotations

import bz2
import re
import sqlite3
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pocli.auditing import audit_file
from pocli.errors import RecordingError
from pocli.inspect import inspect
from pocli.io import ReadOptions, read
from pocli.io.writers import twist_series, wrench_series, write_rosbag1, write_rosbag2

ROOT = Path(__file__).resolve().parents[2]
T0 = 1_700_000_000_000_000_000
N = 400
PORT = ["ve=/force.wrench.force,/vel.twist.linear"]
WANTED = ("/force.wrench.force", "/vel.twist.linear")


def _signals(n: int = N) -> tuple[Any, np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    s = np.sin(np.linspace(0.0, 6.0, n))
    v = np.stack([s, 0.5 * s, np.zeros(n)], axis=1)
    f = -2.0 * v  # p = f.v = -2|v|^2 < 0: the block generates energy, verdict "active"
    return [wrench_series("/force", t, f, frame_id="ee"), twist_series("/vel", t, v, frame_id="ee")], f, v


def _bag(tmp_path: Path, compression: str | None = None, n: int = N, name: str = "run.bag") -> Path:
    series, _, _ = _signals(n)
    return write_rosbag1(tmp_path / name, series, compression=compression)


# --------------------------------------------------------------------------
# A small ROS 1 record parser for the tests (independent of pocli's)


def _records(buf: bytes | bytearray, pos: int = 13, end: int | None = None) -> list[dict[str, Any]]:
    out = []
    end = len(buf) if end is None else end
    while pos < end:
        (hl,) = struct.unpack_from("<I", buf, pos)
        fields: dict[str, tuple[int, bytes]] = {}
        at = pos + 4
        while at < pos + 4 + hl:
            (n,) = struct.unpack_from("<I", buf, at)
            key, _, value = bytes(buf[at + 4 : at + 4 + n]).partition(b"=")
            fields[key.decode()] = (at + 4 + len(key) + 1, value)
            at += 4 + n
        (dl,) = struct.unpack_from("<I", buf, pos + 4 + hl)
        start = pos + 8 + hl
        out.append({"pos": pos, "fields": fields, "op": fields["op"][1], "start": start, "len": dl})
        pos = start + dl
    return out


def _conn_ids(buf: bytes | bytearray) -> dict[str, int]:
    return {
        r["fields"]["topic"][1].decode(): struct.unpack("<I", r["fields"]["conn"][1])[0]
        for r in _records(buf)
        if r["op"] == b"\x07"
    }


def _index_data(buf: bytes | bytearray) -> list[dict[str, Any]]:
    return [r for r in _records(buf) if r["op"] == b"\x04"]


def _verdict(path: Path) -> tuple[str, float]:
    d = audit_file(path, ports=PORT).to_dict()
    return d["verdict"], d["blocks"][0]["energy_final_J"]


def _codes(rec: Any) -> list[str]:
    return [i.code for i in rec.issues]


# --------------------------------------------------------------------------
# ROS 1: index records are hints


@pytest.mark.parametrize("lie", ["swap_labels", "force_points_at_velocity", "swap_entries"])
@pytest.mark.parametrize("compression", [None, "bz2"])
def test_lying_index_keeps_the_verdict(tmp_path: Path, lie: str, compression: str | None) -> None:
    clean = _bag(tmp_path, compression)
    verdict, energy = _verdict(clean)
    assert verdict == "active" and energy < 0
    buf = bytearray(clean.read_bytes())
    ids = _conn_ids(buf)
    by_conn = {struct.unpack("<I", r["fields"]["conn"][1])[0]: r for r in _index_data(buf)}
    force, vel = by_conn[ids["/force"]], by_conn[ids["/vel"]]
    assert force["len"] == vel["len"]  # same count in the one chunk
    if lie == "swap_labels":  # each IndexData record claims the other connection
        fa, va = force["fields"]["conn"][0], vel["fields"]["conn"][0]
        buf[fa : fa + 4], buf[va : va + 4] = buf[va : va + 4], buf[fa : fa + 4]
    elif lie == "force_points_at_velocity":  # the force entries locate the velocity messages
        buf[force["start"] : force["start"] + force["len"]] = buf[vel["start"] : vel["start"] + vel["len"]]
    else:  # the two connections' entries swapped wholesale
        f_bytes = bytes(buf[force["start"] : force["start"] + force["len"]])
        buf[force["start"] : force["start"] + force["len"]] = buf[vel["start"] : vel["start"] + vel["len"]]
        buf[vel["start"] : vel["start"] + vel["len"]] = f_bytes
    lying = tmp_path / "lying.bag"
    lying.write_bytes(bytes(buf))
    assert _verdict(lying) == (verdict, energy)
    rec = read(lying, ReadOptions(wanted=WANTED))
    assert _codes(rec) == ["index_mismatch"]
    assert "connection" in rec.issues[0].message and "record by record" in rec.issues[0].message
    assert rec.metadata["container_reader"] == "pocli (record walk)"
    _, f, v = _signals()
    np.testing.assert_array_equal(rec["/force.wrench.force"].values, f)
    np.testing.assert_array_equal(rec["/vel.twist.linear"].values, v)
    with pytest.raises(RecordingError, match=r"index disagrees.*--strict"):
        read(lying, ReadOptions(wanted=WANTED, strict=True))


def test_index_that_omits_a_message(tmp_path: Path) -> None:
    """IndexData and ChunkInfo both drop the last force message: the chunk's records give it away."""
    clean = _bag(tmp_path)
    buf = bytearray(clean.read_bytes())
    ids = _conn_ids(buf)
    force = next(r for r in _index_data(buf) if struct.unpack("<I", r["fields"]["conn"][1])[0] == ids["/force"])
    count_at = force["fields"]["count"][0]
    buf[count_at : count_at + 4] = struct.pack("<I", N - 1)
    len_at = force["pos"] + 4 + struct.unpack_from("<I", buf, force["pos"])[0]
    buf[len_at : len_at + 4] = struct.pack("<I", 12 * (N - 1))
    # Drop the last entry: move everything after it 12 bytes down and fix the index position.
    cut = force["start"] + 12 * (N - 1)
    del buf[cut : cut + 12]
    header = _records(buf)[0]
    at = header["fields"]["index_pos"][0]
    (index_pos,) = struct.unpack_from("<Q", buf, at)
    buf[at : at + 8] = struct.pack("<Q", index_pos - 12)
    for info in (r for r in _records(buf) if r["op"] == b"\x06"):
        pairs = np.frombuffer(bytes(buf[info["start"] : info["start"] + info["len"]]), "<u4").reshape(-1, 2).copy()
        pairs[pairs[:, 0] == ids["/force"], 1] -= 1
        buf[info["start"] : info["start"] + info["len"]] = pairs.tobytes()
    lying = tmp_path / "short.bag"
    lying.write_bytes(bytes(buf))
    rec = read(lying, ReadOptions(wanted=WANTED))
    assert _codes(rec) == ["index_mismatch"]
    assert "no IndexData entry lists" in rec.issues[0].message
    assert len(rec["/force.wrench.force"]) == N
    assert rec.topics["/force"].count == N


def test_chunk_info_pointing_elsewhere(tmp_path: Path) -> None:
    clean = _bag(tmp_path)
    buf = bytearray(clean.read_bytes())
    info = next(r for r in _records(buf) if r["op"] == b"\x06")
    at = info["fields"]["chunk_pos"][0]
    (pos,) = struct.unpack_from("<Q", buf, at)
    buf[at : at + 8] = struct.pack("<Q", pos + 8)
    lying = tmp_path / "moved.bag"
    lying.write_bytes(bytes(buf))
    rec = read(lying, ReadOptions(wanted=WANTED))
    assert _codes(rec) == ["index_mismatch"]
    assert "ChunkInfo points at byte" in rec.issues[0].message
    assert len(rec["/force.wrench.force"]) == N


def test_index_connection_record_renamed(tmp_path: Path) -> None:
    """The index section's connection records swap topic names: the chunk's own records disagree."""
    clean = _bag(tmp_path)
    data = clean.read_bytes()
    head, sep, tail = data.rpartition(b"topic=/force")  # the last one is in the index section
    lying = tmp_path / "renamed.bag"
    lying.write_bytes(head + sep + tail.replace(b"topic=/vel\x00", b"topic=/vel\x00", 1))
    assert read(lying, ReadOptions(wanted=WANTED)).issues == []  # unchanged bytes: no issue
    index_pos = struct.unpack_from("<Q", data, _records(data)[0]["fields"]["index_pos"][0])[0]
    section = bytearray(data[index_pos:])
    a, b = section.find(b"topic=/force"), section.find(b"topic=/vel")
    assert a > 0 and b > 0
    # Same length names keep every length field valid: /force -> /vvvvv is not a topic of the bag.
    section[a + 6 : a + 12] = b"/vvvvv"
    lying.write_bytes(data[:index_pos] + bytes(section))
    rec = read(lying, ReadOptions(wanted=WANTED))
    assert _codes(rec) == ["index_mismatch"]
    assert "defines connection" in rec.issues[0].message


def test_messages_of_an_undefined_connection(tmp_path: Path) -> None:
    """A message whose conn id has no connection record: skipped and reported, never dropped silently."""
    clean = _bag(tmp_path, n=50)
    buf = bytearray(clean.read_bytes())
    chunk = next(r for r in _records(buf) if r["op"] == b"\x05")
    inner = _records(buf, chunk["start"], chunk["start"] + chunk["len"])
    msg = [r for r in inner if r["op"] == b"\x02"][-1]
    at = msg["fields"]["conn"][0]
    buf[at : at + 4] = struct.pack("<I", 77)
    bad = tmp_path / "orphan.bag"
    bad.write_bytes(bytes(buf))
    rec = read(bad, ReadOptions(wanted=WANTED))
    assert sorted(_codes(rec)) == ["index_mismatch", "unknown_channel"]
    orphan = next(i for i in rec.issues if i.code == "unknown_channel")
    assert orphan.count == 1
    assert len(rec["/force.wrench.force"]) + len(rec["/vel.twist.linear"]) == 2 * 50 - 1


def test_malformed_record_inside_a_chunk(tmp_path: Path) -> None:
    clean = _bag(tmp_path, n=50)
    buf = bytearray(clean.read_bytes())
    chunk = next(r for r in _records(buf) if r["op"] == b"\x05")
    inner = _records(buf, chunk["start"], chunk["start"] + chunk["len"])
    msg = [r for r in inner if r["op"] == b"\x02"][60]
    buf[msg["pos"] : msg["pos"] + 4] = struct.pack("<I", 10**6)  # a header length past the chunk
    bad = tmp_path / "bad.bag"
    bad.write_bytes(bytes(buf))
    rec = read(bad, ReadOptions(wanted=WANTED))
    assert sorted(_codes(rec)) == ["corrupt_chunk", "index_mismatch"]
    assert "malformed record" in next(i.message for i in rec.issues if i.code == "corrupt_chunk")
    got = len(rec["/force.wrench.force"]) + len(rec["/vel.twist.linear"])
    assert 0 < got == 60  # the messages before the damage, and only those


@pytest.mark.parametrize("compression", [None, "bz2", "lz4"])
def test_seeded_damage_never_crashes_or_lies(tmp_path: Path, compression: str | None) -> None:
    """Truncations and bit flips: a clean error or a recording; a prefix cut keeps values exact."""
    clean = _bag(tmp_path, compression, n=3000)
    data = clean.read_bytes()
    _, f, _ = _signals(3000)
    rng = np.random.default_rng(7)
    for k, cut in enumerate(sorted(rng.integers(14, len(data), 12).tolist())):
        p = tmp_path / f"cut{k}.bag"
        p.write_bytes(data[:cut])
        try:
            rec = read(p, ReadOptions(wanted=("/force.wrench.force",)))
        except RecordingError as err:
            assert str(p) in str(err) and "\n" not in str(err)
            continue
        s = rec["/force.wrench.force"]
        np.testing.assert_array_equal(s.values, f[: len(s)])
    for k in range(20):
        buf = bytearray(data)
        for at in rng.integers(13, len(buf), 3).tolist():
            buf[at] ^= 1 << int(rng.integers(8))
        p = tmp_path / f"flip{k}.bag"
        p.write_bytes(bytes(buf))
        try:
            read(p, ReadOptions(wanted=("/force.wrench.force",)))
        except RecordingError as err:
            assert str(p) in str(err) and "\n" not in str(err)


# --------------------------------------------------------------------------
# ROS 1: bounded decompression


def _peak_mb(path: Path, options: str = "") -> tuple[float, str]:
    """Peak memory (MB) of a fresh process reading ``path``, above its peak after imports; and its outcome."""
    code = "\n".join(
        [
            f"import sys; sys.path.insert(0, {str(ROOT)!r})",
            "def vm():",
            "    for line in open('/proc/self/status'):",
            "        if line.startswith('VmHWM'):",
            "            return int(line.split()[1]) / 1024",
            "from pocli.io import read, ReadOptions",
            "from pocli.errors import RecordingError",
            "import pocli.io.rosbag, pocli.io.pipeline, rosbags.typesys, bz2, lz4.frame",
            "base = vm()",
            "try:",
            f"    rec = read({str(path)!r}, ReadOptions({options}))",
            "    out = 'ok ' + ','.join(i.code for i in rec.issues)",
            "except RecordingError as err:",
            "    out = 'error ' + str(err)",
            "print(vm() - base)",
            "print(out)",
        ]
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    mb, outcome = done.stdout.split("\n", 1)
    return float(mb), outcome.strip()


def _bomb_bag(tmp_path: Path, codec: str, payload: bytes, claim: int | None) -> Path:
    """A real compressed bag whose first chunk's data is replaced by ``payload`` (and its size claim)."""
    clean = _bag(tmp_path, codec, n=6000, name=f"clean-{codec}.bag")
    data = clean.read_bytes()
    recs = _records(data)
    chunk = next(r for r in recs if r["op"] == b"\x05")
    size_at = chunk["fields"]["size"][0]
    head = bytearray(data[: chunk["start"] - 4])
    if claim is not None:
        head[size_at : size_at + 4] = struct.pack("<I", claim)
    shift = len(payload) - chunk["len"]
    rest = bytearray(data[chunk["start"] + chunk["len"] :])
    out = bytearray(head + struct.pack("<I", len(payload)) + payload + rest)
    # Everything after the chunk moved by ``shift``: fix the bag header's index_pos and the ChunkInfo positions.
    at = recs[0]["fields"]["index_pos"][0]
    (index_pos,) = struct.unpack_from("<Q", out, at)
    out[at : at + 8] = struct.pack("<Q", index_pos + shift)
    for r in _records(out):
        if r["op"] == b"\x06":
            p_at = r["fields"]["chunk_pos"][0]
            (cpos,) = struct.unpack_from("<Q", out, p_at)
            if cpos > chunk["pos"]:
                out[p_at : p_at + 8] = struct.pack("<Q", cpos + shift)
    bomb = tmp_path / f"bomb-{codec}.bag"
    bomb.write_bytes(bytes(out))
    assert bomb.stat().st_size < 1 << 20
    return bomb


def _gib_of_zeros_bz2() -> bytes:
    """1 GiB of zeros, bz2-compressed: 785 bytes (built once with ``bz2.BZ2Compressor(9)``, 10 s)."""
    cache = Path(__file__).with_name("data") / "zeros-1GiB.bz2"
    return cache.read_bytes()


def test_bz2_bomb_fixture_is_what_it_says() -> None:
    raw = _gib_of_zeros_bz2()
    assert len(raw) < 1000
    dec = bz2.BZ2Decompressor()
    first = dec.decompress(raw, max_length=1 << 20)
    assert first == b"\0" * (1 << 20) and not dec.eof  # more follows: a stream of 1 GiB


@pytest.mark.parametrize("claim", ["small", "honest", "over_limit"])
def test_bz2_bomb_is_bounded(tmp_path: Path, claim: str) -> None:
    claims = {"small": 4096, "honest": (1 << 30) - 1, "over_limit": (1 << 32) - 1}
    bomb = _bomb_bag(tmp_path, "bz2", _gib_of_zeros_bz2(), claims[claim])
    mb, outcome = _peak_mb(bomb)
    assert mb < 200, outcome
    if claim == "small":  # the chunk's output is capped at its claim: reported, the other chunks read
        assert outcome.startswith("ok") and "corrupt_chunk" in outcome and "index_mismatch" not in outcome
    elif claim == "honest":
        assert outcome.startswith("error") and "ratio over 1000:1" in outcome
    else:
        assert outcome.startswith("error") and "raise --max-chunk-bytes" in outcome


@pytest.mark.parametrize("claim", ["small", "honest"])
def test_lz4_bomb_is_bounded(tmp_path: Path, claim: str) -> None:
    import lz4.frame

    comp = lz4.frame.LZ4FrameCompressor()
    zeros = b"\0" * (10 << 20)
    payload = comp.begin() + b"".join(comp.compress(zeros) for _ in range(15)) + comp.flush()
    bomb = _bomb_bag(tmp_path, "lz4", payload, 4096 if claim == "small" else 150 << 20)
    mb, outcome = _peak_mb(bomb)
    # lz4 cannot beat ~255:1, so an honest claim of this < 1 MB file stays near 150 MB. The lz4
    # package grows its output buffer and copies it once at the end: the peak is twice the output.
    # Its zeros are no records: the chunk is reported, the bag's other chunks are read.
    assert mb < (50 if claim == "small" else 2 * 150 + 30), outcome
    assert outcome.startswith("ok") and "corrupt_chunk" in outcome


def test_cut_off_bomb_chunk_is_bounded(tmp_path: Path) -> None:
    """The partial last chunk of a truncated bag is capped at its claim too."""
    bomb = _bomb_bag(tmp_path, "bz2", _gib_of_zeros_bz2(), 4096)
    data = bomb.read_bytes()
    chunk = next(r for r in _records(data) if r["op"] == b"\x05")
    cut = tmp_path / "cut-bomb.bag"
    cut.write_bytes(data[: chunk["start"] + 500])
    mb, outcome = _peak_mb(cut)
    assert mb < 50, outcome
    assert outcome.startswith("error") and "no complete message" in outcome


def test_max_chunk_bytes_option(tmp_path: Path) -> None:
    bag = _bag(tmp_path, "lz4")
    with pytest.raises(RecordingError, match=r"claims \d+ bytes once decompressed, over the limit of 1000 bytes"):
        read(bag, ReadOptions(wanted=WANTED, max_chunk_bytes=1000))
    assert len(read(bag, ReadOptions(wanted=WANTED))["/force.wrench.force"]) == N


# --------------------------------------------------------------------------
# ROS 1: definitions that lie


def test_definition_that_lies_about_the_layout(tmp_path: Path) -> None:
    """A connection record whose definition declares float32 where the bytes are float64."""
    clean = _bag(tmp_path, n=50)
    data = clean.read_bytes()
    assert data.count(b"float64 x\nfloat64 y\nfloat64 z") >= 2
    bad = tmp_path / "lies.bag"
    bad.write_bytes(data.replace(b"float64 x\nfloat64 y\nfloat64 z", b"float32 x\nfloat32 y\nfloat32 z"))
    with pytest.raises(
        RecordingError, match=re.escape(str(bad)) + r".*50 of 50 messages of '/force' cannot be decoded"
    ):
        read(bad, ReadOptions(wanted=WANTED))


def test_definition_that_recurses(tmp_path: Path) -> None:
    clean = _bag(tmp_path, n=20)
    data = clean.read_bytes()
    # Vector3 made to contain itself: same byte count, so every length field stays right.
    patched = data.replace(b"\nfloat64 x\nfloat64 y\nfloat64 z", b"\nVector3 x\nfloat64 y\nfloat64 z")
    assert patched != data and len(patched) == len(data)
    bad = tmp_path / "recursive.bag"
    bad.write_bytes(patched)
    with pytest.raises(RecordingError, match=re.escape(str(bad)) + r".*contains itself"):
        read(bad, ReadOptions(wanted=WANTED))
    rec = inspect(bad)  # not wanted: each topic is reported unreadable, nothing crashes
    assert {i.code for i in rec.issues} >= {"topic_unreadable"}


# --------------------------------------------------------------------------
# ROS 2: metadata.yaml counts are hints


def _ros2(tmp_path: Path, storage: str = "sqlite3") -> Path:
    series, _, _ = _signals()
    return write_rosbag2(tmp_path / f"run-{storage}", series, storage=storage)  # type: ignore[arg-type]


def _edit_counts(bag: Path, counts: dict[str, int], total: int | None = None) -> None:
    """Rewrite metadata.yaml's per-topic (and total) message counts, as a stale copy would have them."""
    import yaml

    meta = bag / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    info = doc["rosbag2_bagfile_information"]
    for entry in info["topics_with_message_count"]:
        name = entry["topic_metadata"]["name"]
        if name in counts:
            entry["message_count"] = counts.pop(name)
    assert not counts
    if total is not None:
        info["message_count"] = total
    meta.write_text(yaml.safe_dump(doc))


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_metadata_counting_zero_does_not_refuse_a_full_bag(tmp_path: Path, storage: str) -> None:
    bag = _ros2(tmp_path, storage)
    verdict = _verdict(bag)
    _edit_counts(bag, {"/force": 0, "/vel": 0}, total=0)
    assert _verdict(bag) == verdict
    rec = read(bag, ReadOptions(wanted=WANTED))
    assert sorted(_codes(rec)) == ["index_mismatch", "index_mismatch"]
    assert all("metadata.yaml counts 0 messages" in i.message and f"holds {N}" in i.message for i in rec.issues)
    assert rec.topics["/force"].count == N


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_metadata_counting_more_than_the_storage(tmp_path: Path, storage: str) -> None:
    bag = _ros2(tmp_path, storage)
    _edit_counts(bag, {"/vel": 5 * N})
    result = inspect(bag)
    counts = {t.topic: t.count for t in result.topics}
    assert counts == {"/force": N, "/vel": N}
    issue = next(i for i in result.issues if i.code == "index_mismatch")
    assert issue.signal == "/vel" and issue.count == 4 * N and f"counts {5 * N} messages on /vel" in issue.message


def test_db3_without_messages_but_metadata_counting_some(tmp_path: Path) -> None:
    bag = _ros2(tmp_path)
    db3 = next(bag.glob("*.db3"))
    with sqlite3.connect(db3) as db:
        db.execute("DELETE FROM messages")
    with pytest.raises(RecordingError, match=r"holds no messages \(its storage has no message rows\)"):
        read(bag)


def test_unwanted_topics_are_counted_from_the_storage(tmp_path: Path) -> None:
    """With several unwanted topics, each is counted by its own query, not taken from metadata.yaml."""
    t = T0 + np.arange(30, dtype=np.int64) * 1_000_000
    z = np.zeros((30, 3))
    series = [wrench_series(f"/w{k}", t[: 10 + k], z[: 10 + k]) for k in range(3)]
    bag = write_rosbag2(tmp_path / "three", series)
    _edit_counts(bag, {"/w1": 99, "/w2": 98})
    rec = read(bag, ReadOptions(wanted=("/w0.wrench.force",)))
    assert {t: i.count for t, i in rec.topics.items()} == {"/w0": 10, "/w1": 11, "/w2": 12}
    assert sorted(i.signal for i in rec.issues if i.code == "index_mismatch") == ["/w1", "/w2"]


# --------------------------------------------------------------------------
# ROS 2: a corrupt .db3


@pytest.mark.parametrize("damage", ["header", "truncated", "pages"])
def test_corrupt_db3_is_a_one_line_error(tmp_path: Path, damage: str) -> None:
    bag = _ros2(tmp_path)
    db3 = next(bag.glob("*.db3"))
    data = bytearray(db3.read_bytes())
    if damage == "header":
        data[:16] = b"not a database!!"
    elif damage == "truncated":
        data = data[: len(data) // 2]
    else:  # every b-tree page header overwritten
        for at in range(4096, len(data), 4096):
            data[at : at + 8] = b"\xff" * 8
    db3.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=re.escape(str(db3)) + r".* is not a readable SQLite database") as info:
        read(bag, ReadOptions(wanted=WANTED))
    assert "\n" not in str(info.value)


# --------------------------------------------------------------------------
# The CLI: exit codes


def _lying_bag(tmp_path: Path) -> Path:
    clean = _bag(tmp_path)
    buf = bytearray(clean.read_bytes())
    ids = _conn_ids(buf)
    by_conn = {struct.unpack("<I", r["fields"]["conn"][1])[0]: r for r in _index_data(buf)}
    force, vel = by_conn[ids["/force"]], by_conn[ids["/vel"]]
    buf[force["start"] : force["start"] + force["len"]] = buf[vel["start"] : vel["start"] + vel["len"]]
    lying = tmp_path / "lying.bag"
    lying.write_bytes(bytes(buf))
    return lying


def test_cli_lying_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from pocli.cli import main

    lying = _lying_bag(tmp_path)
    out = tmp_path / "a.json"
    assert main(["audit", str(lying), "--port", PORT[0], "--json", str(out), "-q"]) != 2
    doc = json.loads(out.read_text())
    assert doc["verdict"] == "active"
    capsys.readouterr()
    assert main(["audit", str(lying), "--port", PORT[0], "--strict", "-q"]) == 2
    err = capsys.readouterr().err
    assert "index disagrees" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_cli_inspect_uses_storage_counts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from pocli.cli import main

    bag = _ros2(tmp_path)
    _edit_counts(bag, {"/force": 0, "/vel": 7}, total=7)
    out = tmp_path / "i.json"
    assert main(["inspect", str(bag), "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    counts = {t["topic"]: t["count"] for t in doc["topics"]}
    assert counts == {"/force": N, "/vel": N}


def test_index_that_leaves_a_connection_out_of_a_chunk(tmp_path: Path) -> None:
    """The force topic's IndexData record and its ChunkInfo pair removed from a chunk: its messages are still read."""
    clean = _bag(tmp_path, n=6000)  # several chunks
    buf = bytearray(clean.read_bytes())
    ids = _conn_ids(buf)
    recs = _records(buf)
    chunk_at = [r["pos"] for r in recs if r["op"] == b"\x05"]
    assert len(chunk_at) >= 2
    # The IndexData record of /force after the second chunk goes; everything after it moves down.
    target = next(
        r
        for r in recs
        if r["op"] == b"\x04"
        and r["pos"] > chunk_at[1]
        and struct.unpack("<I", r["fields"]["conn"][1])[0] == ids["/force"]
    )
    gone = target["start"] + target["len"] - target["pos"]
    del buf[target["pos"] : target["start"] + target["len"]]
    header = _records(buf)[0]
    at = header["fields"]["index_pos"][0]
    (index_pos,) = struct.unpack_from("<Q", buf, at)
    buf[at : at + 8] = struct.pack("<Q", index_pos - gone)
    for info in [r for r in _records(buf) if r["op"] == b"\x06"]:
        p_at = info["fields"]["chunk_pos"][0]
        (cpos,) = struct.unpack_from("<Q", buf, p_at)
        if cpos > target["pos"]:
            buf[p_at : p_at + 8] = struct.pack("<Q", cpos - gone)
    # Then the second chunk's ChunkInfo loses its /force pair (the one edit that changes a length).
    info = next(
        r
        for r in _records(buf)
        if r["op"] == b"\x06" and struct.unpack("<Q", r["fields"]["chunk_pos"][1])[0] == chunk_at[1]
    )
    pairs = np.frombuffer(bytes(buf[info["start"] : info["start"] + info["len"]]), "<u4").reshape(-1, 2)
    kept = pairs[pairs[:, 0] != ids["/force"]]
    c_at = info["fields"]["count"][0]
    buf[c_at : c_at + 4] = struct.pack("<I", kept.shape[0])
    buf[info["start"] - 4 : info["start"]] = struct.pack("<I", kept.nbytes)
    buf[info["start"] : info["start"] + info["len"]] = kept.tobytes()
    lying = tmp_path / "left-out.bag"
    lying.write_bytes(bytes(buf))
    rec = read(lying, ReadOptions(wanted=("/force.wrench.force",)))
    assert _codes(rec) == ["index_mismatch"]
    assert "that no IndexData entry lists" in rec.issues[0].message
    assert rec.topics["/force"].count == 6000 and len(rec["/force.wrench.force"]) == 6000
