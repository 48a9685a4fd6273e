"""The shared ingest pipeline: channels + raw messages -> Recording with typed topics."""

from __future__ import annotations

import numpy as np
import pytest

from pocli.errors import RecordingError
from pocli.io import ReadOptions
from pocli.io.pipeline import Channel, RawMessages, build_recording
from pocli.recording import SignalSource

T0 = 1_700_000_000_000_000_000
WRENCH = "geometry_msgs/msg/WrenchStamped"


def _store():  # type: ignore[no-untyped-def]
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _wrench(store, t: int, fx: float, frame: str = "tool") -> bytes:  # type: ignore[no-untyped-def]
    T = store.types
    v = T["geometry_msgs/msg/Vector3"]
    header = T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](t // 10**9, t % 10**9), frame)
    msg = T[WRENCH](header, T["geometry_msgs/msg/Wrench"](v(fx, 0.0, 0.0), v(0.0, 0.0, 0.0)))
    return bytes(store.serialize_cdr(msg, WRENCH))


def _channel(cid: int, topic: str, definition: str, count: int, msgtype: str = WRENCH) -> Channel:
    return Channel(cid, topic, msgtype, "cdr", definition, "ros2msg", count)


def test_two_channels_of_one_topic_merge_in_log_time_order() -> None:
    store = _store()
    text, _ = store.generate_msgdef(WRENCH, ros_version=2)
    a, b = RawMessages(), RawMessages()
    for i in range(10):  # channel 1 has the even ticks, channel 2 the odd ones
        t = T0 + i * 1_000_000
        got = a if i % 2 == 0 else b
        got.logs.append(t)
        got.raws.append(_wrench(store, t, float(i)))
    chans = [_channel(1, "/w", text, 5), _channel(2, "/w", text, 5)]
    rec = build_recording("x.mcap", chans, {1: a, 2: b}, ReadOptions(wanted=("/w.wrench.force.x",)))
    s = rec["/w.wrench.force.x"]
    assert s.values.tolist() == [float(i) for i in range(10)]
    assert rec.topics["/w"].count == 10 and rec.topics["/w"].channels == 2
    assert rec.topics["/w"].frame_id == "tool" and rec.topics["/w"].time_sources == ("header", "log")
    assert rec.signal_sources["/w.wrench.force.x"] == SignalSource("/w", "header")
    assert rec.metadata == {}


def test_every_topic_is_described_even_when_not_decoded() -> None:
    store = _store()
    text, _ = store.generate_msgdef(WRENCH, ros_version=2)
    raw = RawMessages([T0], [_wrench(store, T0, 1.0)])
    chans = [_channel(1, "/w", text, 1), Channel(2, "/cam", "sensor_msgs/msg/Image", "cdr", "", "ros2msg", 7)]
    rec = build_recording("x.mcap", chans, {1: raw}, ReadOptions(wanted=("/w.wrench.force",)))
    assert set(rec.topics) == {"/w", "/cam"}
    cam = rec.topics["/cam"]
    assert (cam.msgtype, cam.count, cam.decoder, cam.frame_id) == ("sensor_msgs/msg/Image", 7, "", "")
    assert rec.topics["/w"].decoder.startswith("vectorised")
    assert rec.topics["/w"].header_log_offset_s == pytest.approx(0.0)


def test_one_topic_with_two_types_is_an_error() -> None:
    store = _store()
    text, _ = store.generate_msgdef(WRENCH, ros_version=2)
    other, _ = store.generate_msgdef("geometry_msgs/msg/TwistStamped", ros_version=2)
    chans = [_channel(1, "/w", text, 1), _channel(2, "/w", other, 1, "geometry_msgs/msg/TwistStamped")]
    raws = {1: RawMessages([T0], [_wrench(store, T0, 1.0)]), 2: RawMessages([T0 + 1], [b"\0\1\0\0"])}
    with pytest.raises(RecordingError, match="different message types"):
        build_recording("x.mcap", chans, raws, ReadOptions(wanted=("/w.wrench.force",)))
    rec = build_recording("x.mcap", chans, raws, ReadOptions())
    assert [i.code for i in rec.issues] == ["topic_unreadable"]


def test_missing_definition_of_a_standard_type_falls_back() -> None:
    store = _store()
    raw = RawMessages([T0, T0 + 1000], [_wrench(store, T0, 1.0), _wrench(store, T0 + 1000, 2.0)])
    rec = build_recording("x.bag", [_channel(1, "/w", "", 2)], {1: raw}, ReadOptions(wanted=("/w.wrench.force.x",)))
    assert rec["/w.wrench.force.x"].values.tolist() == [1.0, 2.0]
    assert [i.code for i in rec.issues] == ["definition_missing"]
    np.testing.assert_array_equal(rec["/w.wrench.force.x"].t_ns, [T0, T0 + 1000])


def test_ros2idl_definitions_are_parsed() -> None:
    idl = (
        "=" * 80 + "\nIDL: my_pkg/msg/Thing\n"
        "module my_pkg { module msg { struct Thing { double value; uint32 count; }; }; };\n"
    )
    import struct

    payloads = [b"\0\1\0\0" + struct.pack("<dI", v, 3) for v in (1.0, 2.5)]
    chan = Channel(1, "/x", "my_pkg/msg/Thing", "cdr", idl, "ros2idl", 2)
    rec = build_recording("x.mcap", [chan], {1: RawMessages([T0, T0 + 1], payloads)}, ReadOptions(wanted=("/x.value",)))
    assert rec["/x.value"].values.tolist() == [1.0, 2.5]
    assert rec.issues == []
