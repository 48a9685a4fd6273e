"""Every third-party log in ../shared/data reads without a traceback.

Each file gives a Recording or a RecordingError whose one-sentence message names
the file; the known cases are checked for what they should say.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pocli.errors import RecordingError
from pocli.io import ReadOptions, read

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
DATA = DATA.resolve()
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data is not present")


def _files() -> list[Path]:
    if not DATA.is_dir():
        return []
    found = [p for p in sorted(DATA.rglob("*")) if p.suffix in (".mcap", ".bag", ".db3")]
    found += sorted(p.parent for p in DATA.rglob("metadata.yaml"))
    return found


@pytest.mark.parametrize("path", _files(), ids=lambda p: str(p.relative_to(DATA)))
def test_reads_without_traceback(path: Path) -> None:
    try:
        rec = read(path)
    except RecordingError as err:
        text = str(err)
        assert str(path.name) in text or str(path.parent.name) in text
        assert "\n" not in text.strip() and "Traceback" not in text
        return
    for s in rec.signals.values():
        assert s.values.dtype == np.float64
        assert np.all(np.diff(s.t_ns) > 0)


def test_tiago_force_has_a_wrench_and_no_velocity() -> None:
    path = DATA / "CogArch-SAR-TIAGo" / "force_sensor.bag"
    rec = read(path, ReadOptions(wanted=("/wrist_right_ft.wrench.force",)))
    force = rec["/wrist_right_ft.wrench.force"]
    assert len(force) == 576
    assert force.unit == "N"
    assert -43.7 < force.values[:, 2].min() < -43.5 and 57.6 < force.values[:, 2].max() < 57.8
    with pytest.raises(RecordingError, match=r"names no topic"):
        read(path, ReadOptions(wanted=("/wrist_right_ft_velocity.twist.linear",)))


def test_tiago_joint_state_has_velocity_but_no_effort() -> None:
    path = DATA / "CogArch-SAR-TIAGo" / "arm_jointstate.bag"
    rec = read(path, ReadOptions(wanted=("/arm_right_controller/state.actual.velocities",)))
    vel = rec["/arm_right_controller/state.actual.velocities"]
    assert vel.values.shape == (2206, 7)
    assert vel.axes == tuple(f"arm_right_{i}_joint" for i in range(1, 8))
    with pytest.raises(RecordingError, match="is empty in every message"):
        read(path, ReadOptions(wanted=("/arm_right_controller/state.actual.effort",)))


def test_conformance_ten_messages_unsorted_log_time() -> None:
    for name in ("TenMessages.mcap", "TenMessages-ch-chx-mx-st-sum.mcap", "TenMessages-pad-st.mcap"):
        rec = read(DATA / "mcap-conformance" / name)
        codes = {i.code for i in rec.issues}
        assert "topic_unreadable" in codes  # its encoding 'a' is no ROS encoding


def test_zstd_chunk_without_channel() -> None:
    with pytest.raises(RecordingError, match="never defines"):
        read(DATA / "mcap-rust-testdata" / "zstd_chunk_with_padding.mcap")


def test_compressed_ros1_profile_mcap() -> None:
    rec = read(
        DATA / "mcap-rust-testdata" / "compressed.mcap",
        ReadOptions(wanted=("/tf.transforms[0].transform.translation",)),
    )
    s = rec["/tf.transforms[0].transform.translation"]
    assert s.axes == ("x", "y", "z") and len(s) > 0


def test_ros2_cdr_test_mcap_and_db3_agree() -> None:
    root = DATA / "rosbag2" / "rosbag2_tests" / "resources"
    a = read(root / "mcap" / "cdr_test")
    b = read(root / "sqlite3" / "cdr_test")
    assert set(a.signals) == set(b.signals) and a.signals
    for name in a.signals:
        np.testing.assert_array_equal(a[name].values, b[name].values)


def test_wrong_serialization_format_is_explained() -> None:
    with pytest.raises(RecordingError, match="wrong_format"):
        read(
            DATA / "rosbag2" / "rosbag2_tests" / "resources" / "mcap" / "wrong_rmw_test",
            ReadOptions(wanted=("/test_topic.int32_value",)),
        )


def test_split_bag_is_joined() -> None:
    rec = read(DATA / "rosbag2" / "rosbag2_py" / "test" / "resources" / "mcap" / "wbag")
    assert rec.metadata["format"].startswith("rosbag2")


def _conformance() -> list[Path]:
    root = DATA / "mcap-conformance"
    return sorted(root.glob("*.mcap")) if root.is_dir() else []


@pytest.mark.parametrize("path", _conformance(), ids=lambda p: p.name)
def test_conformance_messages_match_the_upstream_listing(path: Path) -> None:
    """The scanner finds exactly the Message records of the upstream .json listing."""
    import json

    from pocli.io.mcap import scan_mcap

    listing = json.loads(path.with_suffix(".json").read_text())["records"]
    want = [
        (int(f["channel_id"]), int(f["log_time"]), bytes(int(b) for b in f["data"]))
        for r in listing
        if r["type"] == "Message"
        for f in [dict(r["fields"])]
    ]
    got_channels = {
        int(dict(r["fields"])["id"]): dict(r["fields"])["topic"] for r in listing if r["type"] == "Channel"
    }
    contents = scan_mcap(path)
    assert {cid: ch.topic for cid, ch in contents.channels.items()} == got_channels
    found = []
    for cid, raw in contents.collected.items():
        log_ns, raws, blocks = raw.topic_parts()
        msgs = raws if raws is not None else [r.tobytes() for b in blocks or [] for r in b]
        found += [(cid, int(t), bytes(m)) for t, m in zip(log_ns.tolist(), msgs, strict=True)]
    assert sorted(found) == sorted(want)
    assert not [i for i in contents.issues if i.code == "truncated"]
