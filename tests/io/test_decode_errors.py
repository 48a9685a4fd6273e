"""Every decoding failure is a one-line RecordingError or an issue for the messages skipped, never a traceback."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import pytest

from pocli.errors import RecordingError
from pocli.io import ReadOptions, read

T0 = 1_700_000_000_000_000_000


def _mcap(
    path: Path,
    schema: tuple[str, str, bytes] | None,
    encoding: str,
    payloads: list[bytes],
    schema_id: int | None = None,
) -> Path:
    from mcap.writer import Writer

    with path.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2")
        sid = w.register_schema(*schema) if schema is not None else 0
        cid = w.register_channel("/x", encoding, sid if schema_id is None else schema_id)
        for i, p in enumerate(payloads):
            w.add_message(cid, log_time=T0 + i * 1000, publish_time=T0 + i * 1000, data=p)
        w.finish()
    return path


def _cdr(value: float) -> bytes:
    return struct.pack("<BBxxd", 0, 1, value)


@pytest.mark.parametrize("definition", ["float64 value\nNode next\n", "float64 value\nmy_pkg/Node[] children\n"])
def test_a_type_that_contains_itself(tmp_path: Path, definition: str) -> None:
    p = _mcap(tmp_path / "a.mcap", ("my_pkg/msg/Node", "ros2msg", definition.encode()), "cdr", [_cdr(1.0)])
    with pytest.raises(RecordingError, match=r"contains itself \(my_pkg/msg/Node -> my_pkg/msg/Node\)"):
        read(p, ReadOptions(wanted=("/x.value",)))
    rec = read(p)  # without a wanted path: the topic is reported, the rest of the file is read
    assert [i.code for i in rec.issues] == ["topic_unreadable"] and rec.signals == {}
    assert rec.topics["/x"].msgtype == "my_pkg/msg/Node" and rec.topics["/x"].count == 1


def test_json_messages_that_are_not_json(tmp_path: Path) -> None:
    good = [b'{"v": 1}', b'{"v": 2}', b"\xff not json", b'{"v": 4}']
    p = _mcap(tmp_path / "a.mcap", ("V", "jsonschema", b"{}"), "json", good)
    rec = read(p, ReadOptions(wanted=("/x.v",)))
    assert rec["/x.v"].values.tolist() == [1.0, 2.0, 4.0]
    issue = next(i for i in rec.issues if i.code == "message_undecodable")
    assert issue.count == 1 and issue.rows == (2,)
    assert "1 of 4 messages of '/x' cannot be decoded" in issue.message
    first_bad = _mcap(tmp_path / "b.mcap", ("V", "jsonschema", b"{}"), "json", [b"oops", b'{"v": 1}'])
    with pytest.raises(RecordingError, match="says json but its first message is not JSON"):
        read(first_bad, ReadOptions(wanted=("/x.v",)))


def test_a_channel_whose_schema_is_not_in_the_file(tmp_path: Path) -> None:
    p = _mcap(tmp_path / "a.mcap", ("std_msgs/msg/Float64", "ros2msg", b"float64 data"), "cdr", [_cdr(1.0)], 42)
    with pytest.raises(RecordingError, match="has no schema, so its messages cannot be decoded"):
        read(p, ReadOptions(wanted=("/x.data",)))


def test_messages_rosbags_cannot_deserialize(tmp_path: Path) -> None:
    """A string whose length runs past the message: rosbags raises; those messages are skipped and counted."""
    schema = ("my_pkg/msg/Named", "ros2msg", b"string name\nfloat64 value\n")

    def msg(name: bytes, value: float) -> bytes:
        body = struct.pack("<I", len(name) + 1) + name + b"\0"
        body += b"\0" * (-(len(body)) % 8) + struct.pack("<d", value)
        return b"\0\x01\0\0" + body

    bad = b"\0\x01\0\0" + struct.pack("<I", 10**9) + b"ab"
    p = _mcap(tmp_path / "a.mcap", schema, "cdr", [msg(b"a", 1.5), bad, msg(b"bcd", 2.5), bad])
    rec = read(p, ReadOptions(wanted=("/x.value",)))
    assert rec["/x.value"].values.tolist() == [1.5, 2.5]
    issue = next(i for i in rec.issues if i.code == "message_undecodable")
    assert issue.count == 2 and issue.rows == (1, 3)
    assert rec.topics["/x"].decoder.startswith("per-message")


def test_a_schema_that_lies_about_the_layout(tmp_path: Path) -> None:
    """Every message is 4 bytes shorter than the definition says: no message decodes."""
    lie = ("my_pkg/msg/Wide", "ros2msg", b"float64 a\nfloat64 b\n")
    p = _mcap(tmp_path / "a.mcap", lie, "cdr", [_cdr(1.0), _cdr(2.0)])
    with pytest.raises(RecordingError, match=r"2 of 2 messages of '/x' cannot be decoded.*gives no signal"):
        read(p, ReadOptions(wanted=("/x.a",)))
    rec = read(p)
    assert {name: len(s) for name, s in rec.signals.items()} == {"/x.a": 0, "/x.b": 0}
    assert any(i.code == "message_undecodable" and i.count == 2 for i in rec.issues)


def test_a_fifo_is_refused_before_it_is_opened(tmp_path: Path) -> None:
    fifo = tmp_path / "run.mcap"
    os.mkfifo(fifo)
    with pytest.raises(RecordingError, match=r"is a FIFO \(named pipe\), not a recorded run"):
        read(fifo)  # would block forever if it were opened


def test_a_device_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    from pocli.cli import main

    with pytest.raises(RecordingError, match="is a device"):
        read("/dev/null")
    assert main(["inspect", "/dev/zero"]) == 2
    err = capsys.readouterr().err
    assert "is a device" in err and len(err.strip().splitlines()) == 1


def test_a_missing_file(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="does not exist"):
        read(tmp_path / "nope.mcap")
