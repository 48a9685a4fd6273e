"""MCAP reader: round trips through the real writers, bad input, the fast path."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pocli.errors import RecordingError
from pocli.io import ReadOptions, read
from pocli.io.writers import joint_state_series, twist_series, wrench_series, write_mcap

T0 = 1_700_000_000_000_000_000
JOINTS = [f"joint_{i}" for i in range(7)]
WANTED = (
    "/haptic/wrench.wrench.force",
    "/haptic/wrench.wrench.torque.z",
    "/twist.twist.linear",
    "/joint_states.effort",
    "/joint_states.velocity[2]",
)


def _series(n: int = 300, seed: int = 42):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    f, tq, v, w = (rng.normal(size=(n, 3)) for _ in range(4))
    q, qd, e = (rng.normal(size=(n, 7)) for _ in range(3))
    arrays = {"f": f, "tq": tq, "v": v, "w": w, "q": q, "qd": qd, "e": e, "t": t}
    series = [
        wrench_series("/haptic/wrench", t, f, tq, frame_id="tool0"),
        twist_series("/twist", t, v, w, frame_id="tool0"),
        joint_state_series("/joint_states", t, JOINTS, q, qd, e),
    ]
    return series, arrays


@pytest.fixture
def mcap_file(tmp_path: Path):  # type: ignore[no-untyped-def]
    series, arrays = _series()
    return write_mcap(tmp_path / "run.mcap", series), arrays


def test_round_trip_exact(mcap_file) -> None:  # type: ignore[no-untyped-def]
    path, a = mcap_file
    rec = read(path, ReadOptions(wanted=WANTED))
    assert set(rec.signals) == set(WANTED)
    force = rec["/haptic/wrench.wrench.force"]
    np.testing.assert_array_equal(force.values, a["f"])
    np.testing.assert_array_equal(force.t_ns, a["t"])
    assert force.axes == ("x", "y", "z")
    assert force.unit == "N"
    np.testing.assert_array_equal(rec["/haptic/wrench.wrench.torque.z"].values, a["tq"][:, 2])
    np.testing.assert_array_equal(rec["/twist.twist.linear"].values, a["v"])
    assert rec["/twist.twist.linear"].unit == "m/s"
    effort = rec["/joint_states.effort"]
    np.testing.assert_array_equal(effort.values, a["e"])
    assert effort.axes == tuple(JOINTS)
    np.testing.assert_array_equal(rec["/joint_states.velocity[2]"].values, a["qd"][:, 2])
    assert rec.signal_sources["/haptic/wrench.wrench.force"].time_source == "header"
    assert rec.topics["/haptic/wrench"].decoder.startswith("vectorised")
    assert rec.topics["/joint_states"].decoder.startswith("vectorised")
    assert rec.issues == []


def test_only_wanted_topics_are_decoded(mcap_file) -> None:  # type: ignore[no-untyped-def]
    path, _ = mcap_file
    rec = read(path, ReadOptions(wanted=("/twist.twist.angular.z",)))
    assert list(rec.signals) == ["/twist.twist.angular.z"]
    assert rec.topics["/haptic/wrench"].decoder == ""


def test_all_numeric_leaves_when_nothing_wanted(mcap_file) -> None:  # type: ignore[no-untyped-def]
    path, a = mcap_file
    rec = read(path)
    assert "/haptic/wrench.wrench.force.x" in rec
    assert "/joint_states.position" in rec
    np.testing.assert_array_equal(rec["/joint_states.position"].values, a["q"])


def test_bit_identical_to_mcap_ros2_and_rosbags(mcap_file) -> None:  # type: ignore[no-untyped-def]
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.typesys import Stores, get_typestore

    path, _ = mcap_file
    rec = read(path, ReadOptions(wanted=("/haptic/wrench.wrench.force", "/joint_states.effort")))
    store = get_typestore(Stores.ROS2_HUMBLE)
    theirs, ros = [], []
    with path.open("rb") as fh:
        for _, _, message, decoded in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=["/haptic/wrench"]
        ):
            f = decoded.wrench.force
            theirs.append((f.x, f.y, f.z))
            m = store.deserialize_cdr(message.data, "geometry_msgs/msg/WrenchStamped")
            ros.append((m.wrench.force.x, m.wrench.force.y, m.wrench.force.z))
    ours = rec["/haptic/wrench.wrench.force"].values
    assert ours.tobytes() == np.array(theirs).tobytes() == np.array(ros).tobytes()


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.tuples(*[st.floats(allow_nan=True, allow_infinity=True, width=64)] * 3), min_size=1, max_size=20),
    st.text(alphabet="abc_/", max_size=9),
)
def test_vectorised_equals_rosbags_on_any_floats(tmp_path_factory, rows, frame) -> None:  # type: ignore[no-untyped-def]
    from rosbags.typesys import Stores, get_typestore

    from pocli.io.cdr import compute_layout, decode_fixed, stack_fixed

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    raws = []
    for i, (x, y, z) in enumerate(rows):
        msg = T["geometry_msgs/msg/WrenchStamped"](
            T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](i, 7), frame),
            T["geometry_msgs/msg/Wrench"](
                T["geometry_msgs/msg/Vector3"](x, y, z), T["geometry_msgs/msg/Vector3"](z, y, x)
            ),
        )
        raws.append(bytes(store.serialize_cdr(msg, "geometry_msgs/msg/WrenchStamped")))
    matrix = stack_fixed(raws)
    assert matrix is not None
    layout = compute_layout(raws[0], store.fielddefs, "geometry_msgs/msg/WrenchStamped", "cdr")
    chains = [("wrench", "force", a) for a in "xyz"]
    cols = decode_fixed(matrix, layout, chains)
    assert cols is not None
    ours = np.column_stack([cols[c] for c in chains])
    assert ours.tobytes() == np.array(rows, dtype=np.float64).tobytes()


def test_frame_id_of_varying_length_falls_back(tmp_path: Path) -> None:
    n = 50
    rng = np.random.default_rng(1)
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    f = rng.normal(size=(n, 3))
    a = write_mcap(tmp_path / "a.mcap", [wrench_series("/w", t[:25], f[:25], frame_id="a")])
    assert read(a, ReadOptions(wanted=("/w.wrench.force",))).topics["/w"].decoder.startswith("vectorised")
    # Two channels on one topic with different frames: sizes differ, so per message.
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    text, _ = store.generate_msgdef("geometry_msgs/msg/WrenchStamped", ros_version=2)
    path = tmp_path / "b.mcap"
    with path.open("wb") as fh:
        w = Writer(fh)
        schema = w.register_msgdef("geometry_msgs/msg/WrenchStamped", text)
        for i in range(n):
            frame = "a" * (i % 5)
            msg = {
                "header": {"stamp": {"sec": int(t[i] // 10**9), "nanosec": int(t[i] % 10**9)}, "frame_id": frame},
                "wrench": {"force": dict(zip("xyz", f[i].tolist(), strict=True)), "torque": {"x": 0, "y": 0, "z": 0}},
            }
            w.write_message("/w", schema, msg, log_time=int(t[i]))
        w.finish()
    rec = read(path, ReadOptions(wanted=("/w.wrench.force",)))
    assert rec.topics["/w"].decoder.startswith("per-message")
    np.testing.assert_array_equal(rec["/w.wrench.force"].values, f)


def test_time_source_log_and_disagreement(tmp_path: Path) -> None:
    n = 100
    t = T0 + np.arange(n, dtype=np.int64) * 10_000_000
    log = t + 200_000_000  # 0.2 s transport delay
    f = np.ones((n, 3))
    path = write_mcap(tmp_path / "a.mcap", [wrench_series("/w", t, f, log_ns=log)])
    rec = read(path, ReadOptions(wanted=("/w.wrench.force",)))
    np.testing.assert_array_equal(rec["/w.wrench.force"].t_ns, t)
    assert [i.code for i in rec.issues] == ["time_source_disagreement"]
    rec = read(path, ReadOptions(wanted=("/w.wrench.force",), time_source="log"))
    np.testing.assert_array_equal(rec["/w.wrench.force"].t_ns, log)
    assert rec.signal_sources["/w.wrench.force"].time_source == "log"


def test_non_monotonic_stamps_are_issues(tmp_path: Path) -> None:
    n = 20
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    t[5], t[6] = t[6], t[5]
    t[10] = t[9]
    f = np.arange(3 * n, dtype=np.float64).reshape(n, 3)
    path = write_mcap(tmp_path / "a.mcap", [wrench_series("/w", t, f, log_ns=np.sort(t))])
    rec = read(path, ReadOptions(wanted=("/w.wrench.force",)))
    codes = {i.code for i in rec.issues}
    assert {"timestamps_unsorted", "timestamps_duplicate"} <= codes
    s = rec["/w.wrench.force"]
    assert np.all(np.diff(s.t_ns) > 0)
    assert len(s) == n - 1


def test_truncated_file_reads_complete_messages(tmp_path: Path) -> None:
    series, a = _series(n=3000)
    path = write_mcap(tmp_path / "full.mcap", series, chunk_size=64 * 1024)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    rec = read(cut, ReadOptions(wanted=("/haptic/wrench.wrench.force",)))
    issue = next(i for i in rec.issues if i.code == "truncated")
    assert "recovered" in issue.message and "could not be read" in issue.message
    s = rec["/haptic/wrench.wrench.force"]
    assert 0 < len(s) < 3000
    np.testing.assert_array_equal(s.values, a["f"][: len(s)])


def test_truncated_inside_a_chunk_recovers_its_messages(tmp_path: Path) -> None:
    series, a = _series(n=2000)
    path = write_mcap(tmp_path / "full.mcap", series, chunk_size=10 * 1024 * 1024)  # one chunk
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    rec = read(cut, ReadOptions(wanted=("/haptic/wrench.wrench.force",)))
    s = rec["/haptic/wrench.wrench.force"]
    assert len(s) > 0
    np.testing.assert_array_equal(s.values, a["f"][: len(s)])


def test_empty_file(tmp_path: Path) -> None:
    p = tmp_path / "e.mcap"
    p.write_bytes(b"")
    with pytest.raises(RecordingError, match=r"is empty \(0 bytes\)"):
        read(p)


def test_wrong_magic(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    p.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 100)
    with pytest.raises(RecordingError, match="MCAP magic"):
        read(p)


def test_header_only_file_is_truncated_and_empty(tmp_path: Path) -> None:
    series, _ = _series(n=10)
    path = write_mcap(tmp_path / "full.mcap", series)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:60])
    with pytest.raises(RecordingError, match=r"no decodable messages.*cut off"):
        read(cut)


def test_zero_messages(tmp_path: Path) -> None:
    path = write_mcap(tmp_path / "none.mcap", [wrench_series("/w", np.empty(0, np.int64), np.empty((0, 3)))])
    with pytest.raises(RecordingError, match="no decodable messages"):
        read(path)


def test_missing_topic_and_field(mcap_file) -> None:  # type: ignore[no-untyped-def]
    path, _ = mcap_file
    with pytest.raises(RecordingError, match=r"did you mean '/twist'"):
        read(path, ReadOptions(wanted=("/twists.twist.linear",)))
    with pytest.raises(RecordingError, match=r"no field 'linar'; did you mean 'linear'"):
        read(path, ReadOptions(wanted=("/twist.twist.linar",)))


def _raw_mcap(
    path: Path, schema_name: str, schema_enc: str, schema_data: bytes, msg_enc: str, payloads: list[bytes]
) -> Path:
    from mcap.writer import Writer

    with path.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2")
        sid = w.register_schema(schema_name, schema_enc, schema_data)
        cid = w.register_channel("/x", msg_enc, sid)
        for i, p in enumerate(payloads):
            w.add_message(cid, log_time=T0 + i, publish_time=T0 + i, data=p)
        w.finish()
    return path


def test_unknown_encoding(tmp_path: Path) -> None:
    p = _raw_mcap(tmp_path / "a.mcap", "foo.Bar", "protobuf", b"\x00", "protobuf", [b"\x01\x02"])
    with pytest.raises(RecordingError, match="encoding 'protobuf', which pocli does not decode"):
        read(p, ReadOptions(wanted=("/x.a",)))
    rec = read(p)  # without a wanted path the topic is an issue, not an error
    assert [i.code for i in rec.issues] == ["topic_unreadable"]


def test_missing_definition(tmp_path: Path) -> None:
    payload = struct.pack("<BBxxd", 0, 1, 1.5)
    p = _raw_mcap(tmp_path / "a.mcap", "my_pkg/msg/Thing", "ros2msg", b"", "cdr", [payload])
    with pytest.raises(RecordingError, match="definition of my_pkg/msg/Thing is missing"):
        read(p, ReadOptions(wanted=("/x.value",)))
    q = _raw_mcap(tmp_path / "b.mcap", "std_msgs/msg/Float64", "ros2msg", b"", "cdr", [payload])
    rec = read(q, ReadOptions(wanted=("/x.data",)))
    assert rec["/x.data"].values.tolist() == [1.5]
    assert [i.code for i in rec.issues] == ["definition_missing"]


def test_custom_definition_from_file(tmp_path: Path) -> None:
    payloads = [struct.pack("<BBxxf", 0, 1, v) + struct.pack("<I", 3) for v in (1.0, 2.5)]
    p = _raw_mcap(tmp_path / "a.mcap", "my_pkg/msg/Thing", "ros2msg", b"float32 value\nuint32 count\n", "cdr", payloads)
    rec = read(p, ReadOptions(wanted=("/x.value", "/x.count")))
    assert rec["/x.value"].values.tolist() == [1.0, 2.5]
    assert rec["/x.count"].values.tolist() == [3.0, 3.0]
    assert rec.signal_sources["/x.value"].time_source == "log"


def test_json_encoding(tmp_path: Path) -> None:
    p = _raw_mcap(
        tmp_path / "a.mcap",
        "Pose",
        "jsonschema",
        b"{}",
        "json",
        [b'{"p": {"x": 1, "y": 2}}', b'{"p": {"x": 3, "y": 4.5}}'],
    )
    rec = read(p, ReadOptions(wanted=("/x.p",)))
    assert rec["/x.p"].values.tolist() == [[1.0, 2.0], [3.0, 4.5]]
    assert rec["/x.p"].axes == ("x", "y")


def test_array_length_change(tmp_path: Path) -> None:
    n = 10
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    a = write_mcap(tmp_path / "a.mcap", [joint_state_series("/j", t[:5], JOINTS, effort=np.ones((5, 7)))])
    b = joint_state_series("/j", t[5:], JOINTS[:6], effort=np.ones((5, 6)))
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    text, _ = get_typestore(Stores.ROS2_HUMBLE).generate_msgdef("sensor_msgs/msg/JointState", ros_version=2)
    path = tmp_path / "b.mcap"
    with path.open("wb") as fh:
        w = Writer(fh)
        schema = w.register_msgdef("sensor_msgs/msg/JointState", text)
        for i in range(n):
            k = 7 if i < 5 else 6
            msg = {
                "header": {"stamp": {"sec": int(t[i] // 10**9), "nanosec": int(t[i] % 10**9)}, "frame_id": ""},
                "name": JOINTS[:k],
                "position": [],
                "velocity": [],
                "effort": [1.0] * k,
            }
            w.write_message("/j", schema, msg, log_time=int(t[i]))
        w.finish()
    assert a.exists() and len(b) == 5
    with pytest.raises(RecordingError, match=r"changes length from 7 to 6 at message 5.*\[0\]"):
        read(path, ReadOptions(wanted=("/j.effort",)))
    rec = read(path, ReadOptions(wanted=("/j.effort[6]",)))
    assert np.isnan(rec["/j.effort[6]"].values[5:]).all()
    assert any(i.code == "field_missing" for i in rec.issues)


def test_chunks_of_fixed_and_varying_sizes_keep_order(tmp_path: Path) -> None:
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    n = 600
    rng = np.random.default_rng(7)
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    f = rng.normal(size=(n, 3))
    text, _ = get_typestore(Stores.ROS2_HUMBLE).generate_msgdef("geometry_msgs/msg/WrenchStamped", ros_version=2)
    path = tmp_path / "mixed.mcap"
    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=4096)
        schema = w.register_msgdef("geometry_msgs/msg/WrenchStamped", text)
        for i in range(n):
            frame = "a" if i < 300 else "b" * (i % 3)  # fixed-size chunks first, then varying
            msg = {
                "header": {"stamp": {"sec": int(t[i] // 10**9), "nanosec": int(t[i] % 10**9)}, "frame_id": frame},
                "wrench": {"force": dict(zip("xyz", f[i].tolist(), strict=True)), "torque": {"x": 0, "y": 0, "z": 0}},
            }
            w.write_message("/w", schema, msg, log_time=int(t[i]))
        w.finish()
    rec = read(path, ReadOptions(wanted=("/w.wrench.force",)))
    np.testing.assert_array_equal(rec["/w.wrench.force"].values, f)
    np.testing.assert_array_equal(rec["/w.wrench.force"].t_ns, t)


def test_a_wrong_layout_is_caught_by_the_rosbags_check(mcap_file, monkeypatch: pytest.MonkeyPatch) -> None:  # type: ignore[no-untyped-def]
    import dataclasses

    from pocli.io import cdr

    real = cdr.compute_layout

    def shifted(*args: object, **kwargs: object) -> cdr.Layout:
        layout = real(*args, **kwargs)  # type: ignore[arg-type]
        fields = {c: (off + 8 if c[-1] == "x" else off, b, n) for c, (off, b, n) in layout.fields.items()}
        return dataclasses.replace(layout, fields=fields)

    monkeypatch.setattr(cdr, "compute_layout", shifted)
    # A standard type (WrenchStamped) skips the run-time comparison (tests/io/test_msgdefs.py compares its
    # layout with rosbags instead): any other type is still compared, as here.
    monkeypatch.setattr(cdr, "is_standard", lambda *_: False)
    path, a = mcap_file
    rec = read(path, ReadOptions(wanted=("/haptic/wrench.wrench.force",)))
    assert rec.topics["/haptic/wrench"].decoder.startswith("per-message")
    np.testing.assert_array_equal(rec["/haptic/wrench.wrench.force"].values, a["f"])


def test_wanted_topic_without_messages(tmp_path: Path) -> None:
    from pocli.io.writers import write_rosbag2

    t = T0 + np.arange(5, dtype=np.int64)
    path = write_rosbag2(  # rosbags registers the channel even without messages
        tmp_path / "a",
        [wrench_series("/w", t, np.ones((5, 3))), twist_series("/t", np.empty(0, np.int64), np.empty((0, 3)))],
        storage="mcap",
    )
    with pytest.raises(RecordingError, match="topic '/t' has no messages"):
        read(path, ReadOptions(wanted=("/w.wrench.force", "/t.twist.linear")))


def test_declared_units_convert(mcap_file) -> None:  # type: ignore[no-untyped-def]
    path, a = mcap_file
    rec = read(path, ReadOptions(wanted=("/twist.twist.linear",), units={"/twist.twist.linear": "mm/s"}))
    s = rec["/twist.twist.linear"]
    np.testing.assert_allclose(s.values, a["v"] * 1e-3)
    assert (s.unit, s.source_unit) == ("m/s", "mm/s")


TYPES = [
    "geometry_msgs/msg/WrenchStamped",
    "geometry_msgs/msg/TwistStamped",
    "geometry_msgs/msg/PoseStamped",
    "sensor_msgs/msg/JointState",
    "sensor_msgs/msg/Imu",
    "sensor_msgs/msg/BatteryState",
    "std_msgs/msg/Float32MultiArray",
    "nav_msgs/msg/Odometry",
    "trajectory_msgs/msg/JointTrajectoryPoint",
]
_RANGES = {
    "bool": (0, 1), "byte": (0, 255), "char": (0, 255), "octet": (0, 255), "uint8": (0, 255), "int8": (-128, 127),
    "int16": (-(2**15), 2**15 - 1), "uint16": (0, 2**16 - 1), "int32": (-(2**31), 2**31 - 1),
    "uint32": (0, 2**32 - 1), "int64": (-(2**53), 2**53), "uint64": (0, 2**53),
}


def _random_message(store, typename: str, rng, lengths: dict):  # type: ignore[no-untyped-def]
    """A random message whose sequence/string lengths come from ``lengths`` (same for all messages)."""
    import random

    assert isinstance(rng, random.Random)

    def base(name: str):  # type: ignore[no-untyped-def]
        if name == "string":
            return "s" * lengths.setdefault(("str", id(name)), rng.randrange(0, 6))
        if name in ("float32", "float64"):
            v = rng.uniform(-1e6, 1e6)
            return float(np.float32(v)) if name == "float32" else v
        lo, hi = _RANGES[name]
        v = rng.randint(lo, hi)
        return bool(v) if name == "bool" else v

    def array(name: str, n: int):  # type: ignore[no-untyped-def]
        if name == "string":
            return ["n" * (i + 1) for i in range(n)]
        dtype = {"float32": np.float32, "float64": np.float64, "bool": np.bool_}.get(name)
        if dtype is not None:
            return np.array([base(name) for _ in range(n)], dtype=dtype)
        from pocli.io.cdr import _DTYPES

        return np.array([base(name) for _ in range(n)], dtype=_DTYPES[name])

    def build(tname: str, path: tuple):  # type: ignore[no-untyped-def]
        kwargs = {}
        for fname, (node, detail) in store.fielddefs[tname][1]:
            here = (*path, fname)
            if node == 1:
                if detail[0] == "string":
                    kwargs[fname] = "s" * lengths.setdefault(here, rng.randrange(0, 6))
                else:
                    kwargs[fname] = base(detail[0])
            elif node == 2:
                kwargs[fname] = build(detail, here)
            else:
                sub, length = detail
                n = int(length) if node == 3 else lengths.setdefault(here, rng.randrange(0, 4))
                if sub[0] == 1:
                    kwargs[fname] = array(sub[1][0], n)
                else:
                    kwargs[fname] = [build(sub[1], (*here, i)) for i in range(n)]
        return store.types[tname](**kwargs)

    return build(typename, ())


@pytest.mark.parametrize("encoding", ["cdr", "ros1"])
@pytest.mark.parametrize("typename", TYPES)
def test_fixed_layout_matches_rosbags_on_standard_types(typename: str, encoding: str) -> None:
    import random

    from rosbags.typesys import Stores, get_typestore

    from pocli.io.cdr import _float_row, _get, compute_layout, decode_fixed, stack_fixed
    from pocli.io.msgpath import leaf_paths

    store = get_typestore(Stores.ROS2_HUMBLE if encoding == "cdr" else Stores.ROS1_NOETIC)
    rng = random.Random(42)
    for trial in range(5):
        lengths: dict = {}  # type: ignore[type-arg]
        msgs = [_random_message(store, typename, rng, lengths) for _ in range(8)]
        ser = store.serialize_cdr if encoding == "cdr" else store.serialize_ros1
        de = store.deserialize_cdr if encoding == "cdr" else store.deserialize_ros1
        raws = [bytes(ser(m, typename)) for m in msgs]
        matrix = stack_fixed(raws)
        assert matrix is not None, (typename, trial)
        layout = compute_layout(raws[0], store.fielddefs, typename, encoding)
        leaves = leaf_paths(store.fielddefs, typename, skip_header=False)
        chains = [c for c, _, _ in leaves]
        cols = decode_fixed(matrix, layout, chains)
        assert cols is not None, (typename, trial)
        for i, raw in enumerate(raws):
            msg = de(raw, typename)
            for chain, _, count in leaves:
                want = np.asarray(_float_row(_get(msg, chain), count), dtype=np.float64)
                assert want.tobytes() == np.asarray(cols[chain][i]).tobytes(), (typename, chain, i)
