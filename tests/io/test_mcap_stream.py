"""MCAP reader: channels decoded chunk by chunk into preallocated columns (cdr.StreamDecoder).

Every array is compared with mcap_ros2's own decoder and with pocli's raw-message
path (the same file read with streaming turned off), bit for bit; files come from
mcap_ros2's writer with small chunks, so topics are split across chunks and
unused channels interleave with the wanted ones.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pocli.io import ReadOptions
from pocli.io.mcap import _recording, _Scanner, scan_mcap

T0 = 1_700_000_000_000_000_000
WRENCH, TWIST, POSE = (
    "geometry_msgs/msg/WrenchStamped",
    "geometry_msgs/msg/TwistStamped",
    "geometry_msgs/msg/PoseStamped",
)
WANTED = ("/w.wrench.force", "/w.wrench.torque.z", "/t.twist.angular")


# Every test twice: the MCAP read on worker threads and on the calling thread (tests/io/conftest.py).
pytestmark = pytest.mark.usefixtures("mcap_read_threads")


def _write(path: Path, plan: list[tuple[str, str, int]], *, chunk_size: int, frames: dict[str, Any]) -> Path:
    """Write ``(topic, type, index)`` messages in order with mcap_ros2 (random floats from the index)."""
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    rng = np.random.default_rng(len(plan))
    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=chunk_size)
        schemas = {}
        for typ in (WRENCH, TWIST, POSE):
            text, _ = store.generate_msgdef(typ, ros_version=2)
            schemas[typ] = w.register_msgdef(typ, text)
        for k, (topic, typ, i) in enumerate(plan):
            t = T0 + k * 1_000_000
            frame = frames[topic](i) if callable(frames.get(topic)) else frames.get(topic, "tool0")
            header = {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": frame}
            v = rng.normal(size=6).tolist()
            if typ == POSE:
                body: dict[str, Any] = {
                    "pose": {
                        "position": dict(zip("xyz", v[:3], strict=True)),
                        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                    }
                }
            elif typ == WRENCH:
                body = {
                    "wrench": {
                        "force": dict(zip("xyz", v[:3], strict=True)),
                        "torque": dict(zip("xyz", v[3:], strict=True)),
                    }
                }
            else:
                body = {
                    "twist": {
                        "linear": dict(zip("xyz", v[:3], strict=True)),
                        "angular": dict(zip("xyz", v[3:], strict=True)),
                    }
                }
            w.write_message(topic, schemas[typ], {"header": header, **body}, log_time=t, publish_time=t)
        w.finish()
    return path


def _theirs(path: Path) -> dict[str, np.ndarray[Any, Any]]:
    """The wanted fields as mcap_ros2's decoder gives them, plus each topic's header stamps."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list[Any]] = {k: [] for k in (*WANTED, "/w", "/t")}
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, _, m in reader.iter_decoded_messages(topics=["/w", "/t"]):
            stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
            out[channel.topic].append(stamp)
            if channel.topic == "/w":
                f = m.wrench.force
                out["/w.wrench.force"].append((f.x, f.y, f.z))
                out["/w.wrench.torque.z"].append(m.wrench.torque.z)
            else:
                a = m.twist.angular
                out["/t.twist.angular"].append((a.x, a.y, a.z))
    return {k: np.array(v) for k, v in out.items()}


def _read(path: Path, stream: bool) -> tuple[Any, Any]:
    """The Recording and the scan's contents, with or without decoding while reading."""
    opts = ReadOptions(wanted=WANTED)
    scanner = _Scanner(path, WANTED)
    if not stream:
        scanner.no_stream = set(range(1 << 16))
    contents = scanner.run()
    streamed = set(contents.streamed)
    return _recording(path, contents, opts), streamed


def _check_equal(path: Path) -> set[int]:
    """Streamed == raw path == mcap_ros2, for every array; returns the channels streamed."""
    ours, streamed = _read(path, stream=True)
    raw, none = _read(path, stream=False)
    assert none == set()
    theirs = _theirs(path)
    for name in WANTED:
        assert ours[name].values.tobytes() == raw[name].values.tobytes() == theirs[name].astype(np.float64).tobytes()
        np.testing.assert_array_equal(ours[name].t_ns, raw[name].t_ns)
        np.testing.assert_array_equal(ours[name].t_ns, theirs[name.split(".")[0]])
    assert [i.code for i in ours.issues] == [i.code for i in raw.issues]
    assert {t: i.decoder for t, i in ours.topics.items()} == {t: i.decoder for t, i in raw.topics.items()}
    assert {t: i.count for t, i in ours.topics.items()} == {t: i.count for t, i in raw.topics.items()}
    return streamed


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    order=st.lists(st.sampled_from(["/w", "/t", "/p", "/p2"]), min_size=1, max_size=400),
    chunk_size=st.sampled_from([200, 700, 2048, 1 << 20]),
    frame=st.text(alphabet="ab_/", max_size=7),
)
def test_streamed_equals_mcap_ros2_and_raw_path(tmp_path: Path, order: list[str], chunk_size: int, frame: str) -> None:
    types = {"/w": WRENCH, "/t": TWIST, "/p": POSE, "/p2": WRENCH}
    order = ["/w", "/t", *order]  # both wanted topics have messages
    counts: dict[str, int] = {}
    plan = []
    for topic in order:
        plan.append((topic, types[topic], counts.get(topic, 0)))
        counts[topic] = counts.get(topic, 0) + 1
    path = _write(tmp_path / "r.mcap", plan, chunk_size=chunk_size, frames={"/w": frame, "/t": frame[::-1]})
    assert _check_equal(path) == {1, 2}  # /w and /t; /p and /p2 are skipped, never decoded


def test_every_field_without_wanted_paths_streamed_equals_the_raw_path(tmp_path: Path) -> None:
    plan = [(topic, typ, i) for i in range(500) for topic, typ in (("/w", WRENCH), ("/t", TWIST), ("/p", POSE))]
    path = _write(tmp_path / "r.mcap", plan, chunk_size=4096, frames={"/p": "map"})
    opts = ReadOptions()
    got = {}
    for stream in (True, False):
        scanner = _Scanner(path, None)
        if not stream:
            scanner.no_stream = set(range(1 << 16))
        contents = scanner.run()
        assert (set(contents.streamed) == {1, 2, 3}) is stream
        got[stream] = _recording(path, contents, opts)
    ours, raw = got[True], got[False]
    assert set(ours.signals) == set(raw.signals) and len(ours.signals) >= 19
    for name, sig in raw.signals.items():
        assert ours[name].values.tobytes() == sig.values.tobytes(), name
        np.testing.assert_array_equal(ours[name].t_ns, sig.t_ns)
    assert ours.topics == raw.topics


def test_a_bad_wanted_path_is_the_same_error_as_without_streaming(tmp_path: Path) -> None:
    from pocli.errors import RecordingError
    from pocli.io import read

    plan = [(topic, typ, i) for i in range(50) for topic, typ in (("/w", WRENCH), ("/t", TWIST))]
    path = _write(tmp_path / "r.mcap", plan, chunk_size=4096, frames={})
    with pytest.raises(RecordingError, match=r"wrench\.forse"):
        read(path, ReadOptions(wanted=("/w.wrench.forse",)))


def test_layout_change_in_a_later_chunk_reads_the_channel_again(tmp_path: Path) -> None:
    # /w's frame_id grows after 300 messages: the first chunks streamed, then one does not fit.
    plan = [(topic, typ, i) for i in range(600) for topic, typ in (("/w", WRENCH), ("/t", TWIST))]
    path = _write(
        tmp_path / "r.mcap", plan, chunk_size=4096, frames={"/w": lambda i: "a" if i < 300 else "bbbbbbbbbbb"}
    )
    assert _check_equal(path) == {2}  # /w read raw (per message), /t still streamed
    rec, _ = _read(path, stream=True)
    assert rec.topics["/w"].decoder.startswith("per-message")
    assert rec.topics["/t"].decoder.startswith("vectorised")


def test_sizes_varying_within_the_first_chunk_read_raw(tmp_path: Path) -> None:
    plan = [(topic, typ, i) for i in range(200) for topic, typ in (("/w", WRENCH), ("/t", TWIST))]
    path = _write(tmp_path / "r.mcap", plan, chunk_size=1 << 20, frames={"/w": lambda i: "a" * (i % 3)})
    assert _check_equal(path) == {2}


def test_a_corrupt_chunk_leaves_a_shorter_stream_like_the_raw_path(tmp_path: Path) -> None:
    plan = [(topic, typ, i) for i in range(900) for topic, typ in (("/w", WRENCH), ("/t", TWIST), ("/p", POSE))]
    path = _write(tmp_path / "r.mcap", plan, chunk_size=8192, frames={})
    contents = scan_mcap(path, WANTED)
    assert not contents.issues
    # Flip one byte inside the compressed records of the 3rd chunk (its CRC then fails).
    from mcap.reader import make_reader

    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    ci = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)[2]
    data = bytearray(path.read_bytes())
    data[ci.chunk_start_offset + ci.chunk_length - 5] ^= 0x40
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    ours, streamed = _read(bad, stream=True)
    raw, _ = _read(bad, stream=False)
    assert streamed == {1, 2}
    lost = {i.code for i in ours.issues} & {"crc_mismatch", "corrupt_chunk"}
    assert lost
    assert [(i.code, i.count, i.times_s) for i in ours.issues] == [(i.code, i.count, i.times_s) for i in raw.issues]
    for name in WANTED:
        assert 0 < len(ours[name]) < 900
        assert ours[name].values.tobytes() == raw[name].values.tobytes()
        np.testing.assert_array_equal(ours[name].t_ns, raw[name].t_ns)


def test_a_topic_of_two_channels_is_merged_from_raw_messages(tmp_path: Path) -> None:
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    from pocli.io import read

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    text, _ = store.generate_msgdef(WRENCH, ros_version=2)
    path = tmp_path / "two.mcap"
    forces = []
    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=1024)
        w.start()
        sid = w.register_schema(name=WRENCH, encoding="ros2msg", data=text.encode())
        # Two publishers of one topic: two channels, merged by log time.
        cids = [w.register_channel(topic="/w", message_encoding="cdr", schema_id=sid) for _ in range(2)]
        v0 = T["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
        for i in range(100):
            t = T0 + i * 1_000_000
            f = (float(i), -float(i), 0.5 * i)
            forces.append(f)
            msg = T[WRENCH](
                T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](t // 10**9, t % 10**9), "a"),
                T["geometry_msgs/msg/Wrench"](T["geometry_msgs/msg/Vector3"](*f), v0),
            )
            data = bytes(store.serialize_cdr(msg, WRENCH))
            w.add_message(cids[i % 7 == 0], log_time=t, data=data, publish_time=t)
        w.finish()
    contents = scan_mcap(path, ("/w.wrench.force",))
    assert contents.streamed == {}
    assert sum(len(m) for m in contents.collected.values()) == 100
    got = read(path, ReadOptions(wanted=("/w.wrench.force",)))
    np.testing.assert_array_equal(got["/w.wrench.force"].values, np.array(forces))


def test_hour_style_interleaving_streams_without_collecting_bytes(tmp_path: Path) -> None:
    plan = [(topic, typ, i) for i in range(3000) for topic, typ in (("/w", WRENCH), ("/t", TWIST), ("/p", POSE))]
    path = _write(tmp_path / "r.mcap", plan, chunk_size=64 * 1024, frames={})
    contents = scan_mcap(path, WANTED)
    assert set(contents.streamed) == {1, 2}
    assert contents.collected == {}  # no raw message bytes held for any channel
    assert contents.counts == {1: 3000, 2: 3000, 3: 3000}
    _check_equal(path)


@pytest.mark.parametrize("total", [1, 2, 5])
def test_decoder_refuses_more_messages_than_the_index_counts(tmp_path: Path, total: int) -> None:
    plan = [("/w", WRENCH, i) for i in range(6)] + [("/t", TWIST, 0)]
    path = _write(tmp_path / "r.mcap", plan, chunk_size=1 << 20, frames={})
    from pocli.io.pipeline import stream_channel

    scanner = _Scanner(path, WANTED)
    contents = scanner.run()
    from pocli.io.mcap import _pipeline_channel

    got = stream_channel(_pipeline_channel(contents, contents.channels[1]), WANTED, str(path), total)
    assert got is not None
    block = np.zeros((6, 10), np.uint8)  # any bytes: the count is refused before one is read
    assert not got.decoder.feed(block, np.zeros(6, np.int64))
    assert got.decoder.filled == 0


def _raw_and_decoder(tmp_path: Path, n: int, frames: dict[str, Any]) -> tuple[Any, Any, Any]:
    """The /w channel's raw messages (a byte matrix) and log times, and a fresh decoder for ``n`` of them."""
    from pocli.io.mcap import _pipeline_channel
    from pocli.io.pipeline import stream_channel

    plan = [("/w", WRENCH, i) for i in range(n)] + [("/t", TWIST, 0)]
    path = _write(tmp_path / "r.mcap", plan, chunk_size=1 << 20, frames=frames)
    scanner = _Scanner(path, WANTED)
    scanner.no_stream = set(range(1 << 16))
    contents = scanner.run()
    log_ns, raws, mats = contents.collected[1].topic_parts()
    block = mats[0] if mats is not None else raws

    def decoder() -> Any:
        got = stream_channel(_pipeline_channel(contents, contents.channels[1]), WANTED, str(path), n)
        assert got is not None
        return got.decoder

    return block, log_ns, decoder


def test_prefilled_rows_in_any_order_then_committed_equal_feeding_in_order(tmp_path: Path) -> None:
    block, log_ns, decoder = _raw_and_decoder(tmp_path, 90, {})
    parts = [(0, 20), (20, 50), (50, 90)]
    fed = decoder()
    for a, b in parts:
        assert fed.feed(block[a:b], log_ns[a:b])
    dec = decoder()
    assert dec.prefill(block[20:50], log_ns[20:50], 20) is None  # no layout before the first feed
    assert dec.feed(block[0:20], log_ns[0:20])
    # Worker threads decode later chunks at the rows the index gives them, in any order.
    assert dec.prefill(block[50:90], log_ns[50:90], 50) is True
    assert dec.prefill(block[20:50], log_ns[20:50], 20) is True
    assert dec.filled == 20  # prefilled rows are not counted until committed
    assert not dec.commit(block[50:90], 50)  # not the next row: nothing counted
    assert dec.filled == 20
    assert dec.commit(block[20:50], 20) and dec.commit(block[50:90], 50)
    assert dec.filled == fed.filled == 90
    ours, theirs = dec.finish(), fed.finish()
    assert ours is not None and theirs is not None
    np.testing.assert_array_equal(ours[0], theirs[0])
    assert ours[1].keys() == theirs[1].keys()
    for key in ours[1]:
        assert ours[1][key].tobytes() == theirs[1][key].tobytes()
    assert ours[2] == theirs[2]
    assert dec.prefill(block[80:90], log_ns[80:90], 85) is None  # rows past the total: not tried


def test_a_prefill_that_does_not_fit_the_layout_writes_nothing(tmp_path: Path) -> None:
    # /w's frame_id changes after 30 messages to another length of the same padded size.
    block, log_ns, decoder = _raw_and_decoder(tmp_path, 60, {"/w": lambda i: "a" if i < 30 else "bcd"})
    assert isinstance(block, np.ndarray)  # one size: a byte matrix, the length prefixes differ
    dec = decoder()
    assert dec.feed(block[:10], log_ns[:10])
    before = {k: v.copy() for k, v in dec.columns.items()}
    assert dec.prefill(block[30:], log_ns[30:], 10) is False
    assert dec.prefill(block[10:30], log_ns[10:30], 10) is True
    assert all(v[30:].tobytes() == before[k][30:].tobytes() for k, v in dec.columns.items())
    assert dec.filled == 10
    assert not dec.feed(block[30:], log_ns[30:])


def _count_decoder_calls(monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    from pocli.io.cdr import StreamDecoder

    calls = {"feed": 0, "commit": 0}
    for name in calls:
        real = getattr(StreamDecoder, name)

        def spy(self: Any, *args: Any, _real: Any = real, _name: str = name) -> Any:
            calls[_name] += 1
            return _real(self, *args)

        monkeypatch.setattr(StreamDecoder, name, spy)
    return calls


def test_chunks_decoded_where_checked_are_counted_there(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from pocli.io import mcap

    plan = [(topic, typ, i) for i in range(900) for topic, typ in (("/w", WRENCH), ("/t", TWIST), ("/p", POSE))]
    path = _write(tmp_path / "r.mcap", plan, chunk_size=8192, frames={})
    calls = _count_decoder_calls(monkeypatch)
    contents = scan_mcap(path, WANTED)
    assert set(contents.streamed) == {1, 2}
    chunks = len(_chunk_indexes(path))
    assert chunks > 10
    # Each channel: every chunk counted once, by commit (decoded where it was checked) or by feed.
    assert calls["feed"] + calls["commit"] >= 2 * chunks
    if mcap._THREADED_BYTES > 1 << 40:  # on the calling thread: only each channel's first chunk is fed
        assert calls["feed"] == 2
    _check_equal(path)


def _chunk_indexes(path: Path) -> list[Any]:
    from mcap.reader import make_reader

    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)


def test_after_a_chunk_left_out_the_later_chunks_are_fed_at_their_own_rows(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from pocli.io import mcap

    plan = [(topic, typ, i) for i in range(900) for topic, typ in (("/w", WRENCH), ("/t", TWIST), ("/p", POSE))]
    path = _write(tmp_path / "r.mcap", plan, chunk_size=8192, frames={})
    ci = _chunk_indexes(path)[2]
    data = bytearray(path.read_bytes())
    data[ci.chunk_start_offset + ci.chunk_length - 5] ^= 0x40  # in the 3rd chunk's compressed records
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    calls = _count_decoder_calls(monkeypatch)
    ours, streamed = _read(bad, stream=True)
    assert streamed == {1, 2}
    assert {i.code for i in ours.issues} & {"crc_mismatch", "corrupt_chunk"}
    if mcap._THREADED_BYTES > 1 << 40:  # calling thread: the chunks after the lost one were decoded a row too far
        assert calls["feed"] > 2
    raw, _ = _read(bad, stream=False)
    for name in WANTED:
        assert ours[name].values.tobytes() == raw[name].values.tobytes()
        np.testing.assert_array_equal(ours[name].t_ns, raw[name].t_ns)
