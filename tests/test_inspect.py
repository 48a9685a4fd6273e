"""pocli inspect: topic summaries, candidate ports, the network snippet."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from pocli.inspect import inspect
from pocli.io import ReadOptions
from pocli.io.writers import joint_state_series, twist_series, wrench_series, write_mcap, write_rosbag1

T0 = 1_700_000_000_000_000_000
DATA = (Path(__file__).resolve().parents[1] / ".." / "shared" / "data").resolve()


@pytest.fixture
def log(tmp_path: Path) -> Path:
    n = 1000
    rng = np.random.default_rng(42)
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    slow = T0 + np.arange(66, dtype=np.int64) * 15_000_000
    return write_mcap(
        tmp_path / "run.mcap",
        [
            wrench_series("/ve/wrench", slow, rng.normal(size=(66, 3)), frame_id="tool"),
            twist_series("/device/twist", t, rng.normal(size=(n, 3)), frame_id="tool"),
            wrench_series("/other/wrench", t, rng.normal(size=(n, 3)), frame_id="base"),
            joint_state_series("/joint_states", t, ["a", "b"], velocity=np.ones((n, 2)), effort=np.ones((n, 2))),
        ],
    )


def test_topics_rates_and_clocks(log: Path) -> None:
    res = inspect(log)
    by = {t.topic: t for t in res.topics}
    assert by["/device/twist"].count == 1000
    assert by["/device/twist"].rate_hz == pytest.approx(1000.0)
    assert by["/device/twist"].jitter_s == pytest.approx(0.0, abs=1e-12)
    assert by["/ve/wrench"].rate_hz == pytest.approx(66.6667, rel=1e-4)
    assert by["/ve/wrench"].time_sources == ("header", "log")
    assert by["/ve/wrench"].frame_id == "tool"
    assert res.duration_s == pytest.approx(0.999)


def test_candidate_ports(log: Path) -> None:
    res = inspect(log)
    names = {p.name: p for p in res.ports}
    assert names["ve_wrench_linear"].force == "/ve/wrench.wrench.force"
    assert names["ve_wrench_linear"].velocity == "/device/twist.twist.linear"
    assert names["joint_states"].dim == 2
    assert any("/other/wrench" in n and "no velocity" in n for n in res.notes)


def test_snippet_is_valid_toml(log: Path) -> None:
    snippet = inspect(log).network_snippet()
    data = tomllib.loads(snippet)
    ports = [p for b in data["block"] for p in b["port"]]
    assert {p["force"] for p in ports} >= {"/ve/wrench.wrench.force", "/joint_states.effort"}
    assert all(p["direction"] == "into" for p in ports)
    assert "CHECK" in snippet


def test_text_and_dict(log: Path) -> None:
    res = inspect(log)
    text = res.to_text()
    assert "/device/twist" in text and "candidate ports:" in text
    d = res.to_dict()
    assert d["format"] == "mcap" and len(d["topics"]) == 4


def test_rosbag1(tmp_path: Path) -> None:
    t = T0 + np.arange(10, dtype=np.int64) * 1_000_000
    p = write_rosbag1(tmp_path / "a.bag", [joint_state_series("/js", t, ["a"], velocity=np.ones((10, 1)))])
    res = inspect(p)
    assert res.ports == []
    assert any("velocities without efforts" in n for n in res.notes)


@pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data is not present")
def test_tiago_negative_cases() -> None:
    force = inspect(DATA / "CogArch-SAR-TIAGo" / "force_sensor.bag")
    assert force.ports == [] and any("no velocity for this wrench" in n for n in force.notes)
    arm = inspect(DATA / "CogArch-SAR-TIAGo" / "arm_jointstate.bag")
    assert arm.ports == [] and any("without efforts" in n for n in arm.notes)


def test_joint_ports_audit_the_arm_as_one_block(log: Path) -> None:
    from pocli.auditing import audit_file

    result = audit_file(log, joint_ports=["/joint_states"])
    assert [(b.name, b.kind) for b in result.blocks] == [("joint_states", "robot")]
    assert [a.name for a in result.ports[0].axes] == ["joint_states.joints[a]", "joint_states.joints[b]"]


@pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data is not present")
def test_joint_ports_without_efforts() -> None:
    from pocli.auditing import audit_file
    from pocli.errors import RecordingError

    with pytest.raises(RecordingError, match="no field 'effort'"):
        audit_file(DATA / "CogArch-SAR-TIAGo" / "arm_jointstate.bag", joint_ports=["/arm_right_controller/state"])


def test_emitted_network_loads_when_a_wrench_has_several_twists(tmp_path: Path) -> None:
    """The simulator's MCAP has two twists in the wrenches' frame: every candidate port gets its own name."""
    from pocli.cli import main
    from pocli.network import Network

    log = Path(__file__).parent.parent / "sample_logs" / "excalibur-contact-nopc.mcap"
    out = tmp_path / "net.toml"
    assert main(["inspect", str(log), "--emit-network", str(out)]) == 0
    net = Network.from_toml(out)
    names = [b.name for b in net.blocks]
    assert len(names) == len(set(names)) > 2
    assert main(["inspect", str(log), "--emit-network", str(out)]) == 2  # never overwrites


def test_counts_come_from_the_records_not_the_statistics(log: Path, tmp_path: Path) -> None:
    """The Statistics record is a hint: a stale one is reported, and inspect shows what the file holds."""
    import struct
    import zlib

    buf = bytearray(log.read_bytes())
    footer = len(buf) - 8 - 29
    start, offsets, _ = struct.unpack_from("<QQI", buf, footer + 9)
    pos = start
    while pos < (offsets or footer):
        op, length = struct.unpack_from("<BQ", buf, pos)
        if op == 0x0B:  # Statistics: message_count first
            struct.pack_into("<Q", buf, pos + 9, 999_999)
        pos += 9 + length
    struct.pack_into("<I", buf, footer + 25, zlib.crc32(bytes(buf[start : footer + 25])))
    stale = tmp_path / "stale.mcap"
    stale.write_bytes(bytes(buf))
    res = inspect(stale)
    by = {t.topic: t.count for t in res.topics}
    assert by == {"/ve/wrench": 66, "/device/twist": 1000, "/other/wrench": 1000, "/joint_states": 1000}
    stale_issues = [i for i in res.issues if i.code == "index_mismatch"]
    assert len(stale_issues) == 1
    assert "statistics count 999999 messages but its chunks hold 3066" in stale_issues[0].message


def test_topics_are_typed_not_parsed_from_metadata(log: Path) -> None:
    from pocli.io import read

    rec = read(log)
    assert not [k for k in rec.metadata if ":" in k]  # no "type:/t", "count:/t" string keys
    assert rec.topics["/ve/wrench"].msgtype == "geometry_msgs/msg/WrenchStamped"
    assert rec.signal_sources["/ve/wrench.wrench.force.x"].topic == "/ve/wrench"


def test_port_names_from_topics_and_joints_are_valid_block_names() -> None:
    """Topic and joint names become block names: digits first or non-ASCII letters must not make a bad network."""
    from pocli.inspect import _slug
    from pocli.network import parse_port_spec

    for raw in ["/2d/force", "/wrench", "joint_1", "1", "/épaule/état", "///", "a-b.c"]:
        name = _slug(raw)
        assert parse_port_spec(f"{name}=f,v").name == name
    assert _slug("/2d/force") == "p_2d_force"
    assert _slug("/épaule") == "paule"


def _many_chunks(tmp_path: Path, jitter_ns: int = 0) -> Path:
    """~50 chunks: a 1 kHz twist and a 1 kHz wrench in one frame, a 66.7 Hz wrench, joint states."""
    n = 6000
    rng = np.random.default_rng(7)
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    if jitter_ns:
        t = t + rng.integers(-jitter_ns, jitter_ns + 1, size=n)
    slow = T0 + np.arange(n // 15, dtype=np.int64) * 15_000_000
    return write_mcap(
        tmp_path / "many.mcap",
        [
            wrench_series("/ve/wrench", slow, rng.normal(size=(n // 15, 3)), frame_id="tool"),
            twist_series("/device/twist", t, rng.normal(size=(n, 3)), frame_id="tool"),
            wrench_series("/other/wrench", t, rng.normal(size=(n, 3)), frame_id="base"),
            joint_state_series("/joint_states", t, ["a", "b"], velocity=np.ones((n, 2)), effort=np.ones((n, 2))),
        ],
        chunk_size=16 * 1024,
    )


def _full(path: Path) -> tuple[list, float]:  # type: ignore[type-arg]
    """What inspect reported before it sampled: every message of every topic decoded."""
    from pocli.inspect import _summaries
    from pocli.io import read

    rec = read(path)
    return _summaries(rec), rec.duration_s


def test_a_sampled_inspect_reports_what_a_full_read_does(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    from pocli.io.mcap import sample_mcap

    log = _many_chunks(tmp_path)
    with log.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 20
    _, windows = sample_mcap(log, ReadOptions())
    assert all(len(w) == 3 for w in windows.values())  # first, middle and last chunk: three windows
    res = inspect(log)
    topics, duration = _full(log)
    assert res.duration_s == duration
    for got, want in zip(res.topics, topics, strict=True):
        assert got.count == want.count and got.count > 0
        assert got.rate_hz == pytest.approx(want.rate_hz, rel=1e-12)
        assert got.jitter_s == pytest.approx(want.jitter_s, abs=1e-12)
        assert (got.start_s, got.end_s) == (want.start_s, want.end_s)
        assert (got.msgtype, got.time_sources, got.frame_id, got.signals) == (
            want.msgtype,
            want.time_sources,
            want.frame_id,
            want.signals,
        )
    assert {t.topic: t.count for t in res.topics} == {
        "/device/twist": 6000,
        "/joint_states": 6000,
        "/other/wrench": 6000,
        "/ve/wrench": 400,
    }
    assert not [i for i in res.issues if i.code == "time_gap"]  # the steps between samples are no gaps
    assert any("sampled read" in n for n in res.notes)
    assert [p.name for p in res.ports] == ["ve_wrench_linear", "ve_wrench_angular", "joint_states"]


def test_a_sampled_inspect_of_a_jittered_clock_is_close_to_the_full_read(tmp_path: Path) -> None:
    log = _many_chunks(tmp_path, jitter_ns=200_000)
    res = inspect(log)
    topics, _ = _full(log)
    for got, want in zip(res.topics, topics, strict=True):
        assert got.count == want.count
        assert got.rate_hz == pytest.approx(want.rate_hz, rel=0.02)
        if want.topic != "/ve/wrench":  # 15 ms steps: no jitter
            assert want.jitter_s > 1e-4
            assert got.jitter_s == pytest.approx(want.jitter_s, rel=0.25)


def test_strict_inspect_reads_every_chunk(tmp_path: Path) -> None:
    from pocli.io import verification

    log = _many_chunks(tmp_path)
    with verification(strict=True):
        res = inspect(log)
    assert not any("sampled read" in n for n in res.notes)
    topics, _ = _full(log)
    assert [(t.count, t.rate_hz, t.jitter_s) for t in res.topics] == [(t.count, t.rate_hz, t.jitter_s) for t in topics]


def test_a_real_gap_inside_a_sampled_chunk_is_still_reported(tmp_path: Path) -> None:
    n = 3000
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    t[5:] += 50_000_000  # a 50 ms gap in the first chunk
    log = write_mcap(tmp_path / "gap.mcap", [twist_series("/tw", t, np.ones((n, 3)))], chunk_size=16 * 1024)
    res = inspect(log)
    assert any("sampled read" in note for note in res.notes)
    assert res.topics[0].count == n
    gaps = [i for i in res.issues if i.code == "time_gap"]
    assert gaps and all(i.count == 1 for i in gaps)  # the 50 ms gap, once per signal; no gap between samples
    assert "the longest 0.051 s" in gaps[0].message


def test_joint_state_candidates_are_one_robot_block(log: Path) -> None:
    """--emit-network writes a JointState topic as the block --joint-ports makes: kind robot, port joints."""
    from pocli.network import Network

    res = inspect(log)
    (arm,) = [p for p in res.ports if p.name == "joint_states"]
    assert arm.kind == "robot" and arm.to_dict()["kind"] == "robot"
    assert all(p.kind == "device" for p in res.ports if p is not arm)
    data = tomllib.loads(res.network_snippet())
    (block,) = [b for b in data["block"] if b["name"] == "joint_states"]
    assert block["kind"] == "robot" and [p["name"] for p in block["port"]] == ["joints"]
    net = Network.from_dict(data)
    assert [b.kind for b in net.blocks if b.name == "joint_states"] == ["robot"]
