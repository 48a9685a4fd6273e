"""pocli inspect: topic summaries, candidate ports, the network snippet."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from pocli.inspect import inspect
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


def test_joint_ports(log: Path) -> None:
    from pocli.inspect import joint_ports

    ports = joint_ports(log, "/joint_states")
    assert [(p.name, p.force, p.velocity) for p in ports] == [
        ("a", "/joint_states.effort[0]", "/joint_states.velocity[0]"),
        ("b", "/joint_states.effort[1]", "/joint_states.velocity[1]"),
    ]


@pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data is not present")
def test_joint_ports_without_efforts() -> None:
    from pocli.errors import RecordingError
    from pocli.inspect import joint_ports

    with pytest.raises(RecordingError, match="no field 'effort'"):
        joint_ports(DATA / "CogArch-SAR-TIAGo" / "arm_jointstate.bag", "/arm_right_controller/state")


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
