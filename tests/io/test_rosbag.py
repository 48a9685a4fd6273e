"""ROS 1 and ROS 2 bag readers: round trips through rosbags' writers, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pocli.errors import RecordingError
from pocli.io import ReadOptions, read
from pocli.io.writers import (
    joint_state_series,
    pose_series,
    twist_series,
    wrench_series,
    write_rosbag1,
    write_rosbag2,
)

T0 = 1_700_000_000_000_000_000
JOINTS = [f"j{i}" for i in range(7)]
WANTED = (
    "/wrench.wrench.force",
    "/twist.twist.angular",
    "/joints.effort",
    "/joints.velocity[6]",
    "/pose.pose.position",
)


def _series(n: int = 200):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(42)
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    f, v, w, x = (rng.normal(size=(n, 3)) for _ in range(4))
    qd, e = rng.normal(size=(n, 7)), rng.normal(size=(n, 7))
    series = [
        wrench_series("/wrench", t, f, frame_id="ee"),
        twist_series("/twist", t, v, w, frame_id="ee"),
        joint_state_series("/joints", t, JOINTS, velocity=qd, effort=e),
        pose_series("/pose", t, x, frame_id="world"),
    ]
    return series, {"t": t, "f": f, "w": w, "qd": qd, "e": e, "x": x}


def _check(rec, a) -> None:  # type: ignore[no-untyped-def]
    np.testing.assert_array_equal(rec["/wrench.wrench.force"].values, a["f"])
    np.testing.assert_array_equal(rec["/wrench.wrench.force"].t_ns, a["t"])
    np.testing.assert_array_equal(rec["/twist.twist.angular"].values, a["w"])
    assert rec["/twist.twist.angular"].unit == "rad/s"
    np.testing.assert_array_equal(rec["/joints.effort"].values, a["e"])
    assert rec["/joints.effort"].axes == tuple(JOINTS)
    np.testing.assert_array_equal(rec["/joints.velocity[6]"].values, a["qd"][:, 6])
    np.testing.assert_array_equal(rec["/pose.pose.position"].values, a["x"])
    assert rec.issues == []
    for topic in ("/wrench", "/twist", "/joints", "/pose"):
        assert rec.topics[topic].decoder.startswith("vectorised"), topic


@pytest.mark.parametrize("compression", [None, "bz2", "lz4"])
def test_rosbag1_round_trip(tmp_path: Path, compression: str | None) -> None:
    series, a = _series()
    path = write_rosbag1(tmp_path / "run.bag", series, compression=compression)
    _check(read(path, ReadOptions(wanted=WANTED)), a)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_rosbag2_round_trip(tmp_path: Path, storage: str) -> None:
    series, a = _series()
    path = write_rosbag2(tmp_path / "run", series, storage=storage)  # type: ignore[arg-type]
    _check(read(path, ReadOptions(wanted=WANTED)), a)


def test_db3_file_inside_bag(tmp_path: Path) -> None:
    series, a = _series()
    bag = write_rosbag2(tmp_path / "run", series)
    db3 = next(bag.glob("*.db3"))
    _check(read(db3, ReadOptions(wanted=WANTED)), a)


def test_db3_without_metadata(tmp_path: Path) -> None:
    series, _ = _series(10)
    bag = write_rosbag2(tmp_path / "run", series)
    db3 = next(bag.glob("*.db3"))
    lone = tmp_path / "lone.db3"
    lone.write_bytes(db3.read_bytes())
    with pytest.raises(RecordingError, match=r"no metadata\.yaml"):
        read(lone)


def test_bit_identical_to_rosbags(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    series, _ = _series()
    path = write_rosbag1(tmp_path / "run.bag", series)
    ours = read(path, ReadOptions(wanted=("/joints.effort",)))["/joints.effort"].values
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic == "/joints"]
        theirs = np.array([reader.deserialize(raw, c.msgtype).effort for c, _, raw in reader.messages(conns)])
    assert ours.tobytes() == theirs.tobytes()


def test_missing_field_rosbag1(tmp_path: Path) -> None:
    series, _ = _series(10)
    path = write_rosbag1(tmp_path / "run.bag", series)
    with pytest.raises(RecordingError, match=r"did you mean 'effort'"):
        read(path, ReadOptions(wanted=("/joints.efort",)))
    with pytest.raises(RecordingError, match=r"did you mean '/joints'"):
        read(path, ReadOptions(wanted=("/joint.effort",)))


def test_empty_bag_file(tmp_path: Path) -> None:
    p = tmp_path / "e.bag"
    p.write_bytes(b"")
    with pytest.raises(RecordingError, match="is empty"):
        read(p)


def test_not_a_bag(tmp_path: Path) -> None:
    p = tmp_path / "x.bag"
    p.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64)
    with pytest.raises(RecordingError, match="cannot be read as a ROS 1 bag"):
        read(p)


@pytest.mark.parametrize("compression", [None, "bz2", "lz4"])
def test_truncated_bag_reads_complete_messages(tmp_path: Path, compression: str | None) -> None:
    series, a = _series(3000)
    path = write_rosbag1(tmp_path / "run.bag", series, compression=compression)
    cut = tmp_path / "cut.bag"
    cut.write_bytes(path.read_bytes()[: int(path.stat().st_size * 0.7)])
    rec = read(cut, ReadOptions(wanted=("/wrench.wrench.force",)))
    issue = next(i for i in rec.issues if i.code == "truncated")
    assert "recovered" in issue.message and "rosbag reindex" in issue.message
    s = rec["/wrench.wrench.force"]
    assert 0 < len(s) < 3000
    np.testing.assert_array_equal(s.values, a["f"][: len(s)])


def test_bag_cut_inside_its_header(tmp_path: Path) -> None:
    series, _ = _series(10)
    path = write_rosbag1(tmp_path / "run.bag", series)
    cut = tmp_path / "cut.bag"
    cut.write_bytes(path.read_bytes()[:100])
    with pytest.raises(RecordingError, match=r"cut\.bag"):
        read(cut)


def test_zero_message_bags(tmp_path: Path) -> None:
    empty = [wrench_series("/w", np.empty(0, np.int64), np.empty((0, 3)))]
    with pytest.raises(RecordingError, match="holds no messages"):
        read(write_rosbag1(tmp_path / "a.bag", empty))
    with pytest.raises(RecordingError, match="holds no messages"):
        read(write_rosbag2(tmp_path / "b", empty))


def test_array_length_change_in_bag(tmp_path: Path) -> None:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    T = store.types
    path = tmp_path / "a.bag"
    with Writer(path) as w:
        c = w.add_connection("/j", "sensor_msgs/msg/JointState", typestore=store)
        for i in range(6):
            k = 3 if i < 3 else 2
            msg = T["sensor_msgs/msg/JointState"](
                T["std_msgs/msg/Header"](0, T["builtin_interfaces/msg/Time"](1, i), ""),
                ["a", "b", "c"][:k],
                np.zeros(k),
                np.zeros(k),
                np.ones(k),
            )
            w.write(c, T0 + i, store.serialize_ros1(msg, "sensor_msgs/msg/JointState"))
    with pytest.raises(RecordingError, match="changes length from 3 to 2 at message 3"):
        read(path, ReadOptions(wanted=("/j.effort",)))
    assert read(path, ReadOptions(wanted=("/j.effort[1]",)))["/j.effort[1]"].values.tolist() == [1.0] * 6


def _both_paths(path: Path, monkeypatch: pytest.MonkeyPatch, options: ReadOptions):  # type: ignore[no-untyped-def]
    import pocli.io.rosbag as rb

    fast = read(path, options)
    with monkeypatch.context() as m:

        def refuse(*args: object) -> None:
            raise rb._UnsupportedError("test")

        m.setattr(rb, "_ros1_fast", refuse)
        slow = read(path, options)
    return fast, slow


@pytest.mark.parametrize("compression", [None, "bz2", "lz4"])
def test_rosbag1_index_reader_equals_record_walk(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, compression: str | None
) -> None:
    series, _ = _series()
    path = write_rosbag1(tmp_path / "run.bag", series, compression=compression)
    fast, slow = _both_paths(path, monkeypatch, ReadOptions(wanted=WANTED))
    assert fast.metadata["container_reader"].startswith("pocli (index records")
    assert slow.metadata["container_reader"] == "pocli (record walk)"
    assert fast.issues == slow.issues == []
    for name in WANTED:
        assert fast[name].values.tobytes() == slow[name].values.tobytes()
        assert fast[name].t_ns.tobytes() == slow[name].t_ns.tobytes()


SHARED = (Path(__file__).resolve().parents[2] / ".." / "shared" / "data").resolve()


@pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/data is not present")
@pytest.mark.parametrize(
    "name",
    [
        "rosbag.js/example.bag",
        "rosbag.js/example-bz2.bag",
        "rosbag.js/example-lz4.bag",
        "rosbag.js/example-unsorted-chunks.bag",
        "CogArch-SAR-TIAGo/arm_jointstate.bag",
    ],
)
def test_fast_container_on_third_party_bags(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    fast, slow = _both_paths(SHARED / name, monkeypatch, ReadOptions())
    assert set(fast.signals) == set(slow.signals)
    for key in fast.signals:
        assert fast[key].values.tobytes() == slow[key].values.tobytes(), key
        assert fast[key].t_ns.tobytes() == slow[key].t_ns.tobytes(), key
    assert [i.code for i in fast.issues] == [i.code for i in slow.issues]


def test_db3_fast_container_equals_rosbags(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import pocli.io.rosbag as rb

    series, _ = _series()
    path = write_rosbag2(tmp_path / "run", series)
    fast = read(path, ReadOptions(wanted=WANTED))
    with monkeypatch.context() as m:
        m.setattr(rb, "_sqlite_bag", lambda *args: None)
        slow = read(path, ReadOptions(wanted=WANTED))
    assert fast.metadata["container_reader"].startswith("pocli")
    assert slow.metadata["container_reader"] == "rosbags"
    for name in WANTED:
        assert fast[name].values.tobytes() == slow[name].values.tobytes()
        assert fast[name].t_ns.tobytes() == slow[name].t_ns.tobytes()


def test_db3_messages_of_varying_size(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    path = tmp_path / "bag"
    values = np.arange(30, dtype=np.float64)
    with Writer(path, version=9) as w:
        c = w.add_connection("/w", "geometry_msgs/msg/WrenchStamped", typestore=store)
        for i, v in enumerate(values):
            msg = T["geometry_msgs/msg/WrenchStamped"](
                T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](1, i), "f" * (i % 4)),
                T["geometry_msgs/msg/Wrench"](
                    T["geometry_msgs/msg/Vector3"](v, 0.0, 0.0), T["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
                ),
            )
            w.write(c, T0 + i, store.serialize_cdr(msg, "geometry_msgs/msg/WrenchStamped"))
    rec = read(path, ReadOptions(wanted=("/w.wrench.force.x",)))
    assert rec["/w.wrench.force.x"].values.tolist() == values.tolist()
    assert rec.topics["/w"].decoder.startswith("per-message")
