"""Plain message definitions without rosbags (pocli.io.msgdefs), checked against rosbags itself."""

from __future__ import annotations

import dataclasses
import keyword
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pocli.io import ReadOptions, cdr
from pocli.io.cdr import TopicData, decode_topic, first_frame_id, plans_for
from pocli.io.msgdefs import STANDARD, is_standard, normalize_msgtype, plain_typesdict, strings_ok
from pocli.io.pipeline import Channel, RawMessages, build_recording, types_for


def _rosbags_types(text: str, typename: str) -> dict[str, Any]:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, typename))
    return dict(store.fielddefs)


def _store(ros1: bool) -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


@pytest.mark.parametrize("ros1", [False, True])
def test_every_plain_standard_definition_parses_as_rosbags_parses_it(ros1: bool) -> None:
    store = _store(ros1)
    parsed = 0
    for name in sorted(store.fielddefs):
        text, _ = store.generate_msgdef(name, ros_version=1 if ros1 else 2)
        mine = plain_typesdict(text, name)
        if mine is None:
            continue  # constants, defaults, bounded types: rosbags parses those
        parsed += 1
        assert mine == _rosbags_types(text, name), name
    assert parsed > 100  # most of ROS' own messages are plain


def test_what_the_plain_parser_leaves_to_rosbags() -> None:
    ok = "float64 x\n"
    assert plain_typesdict(ok, "p/msg/T") is not None
    for text in (
        "float64 x 1.0\n",  # a default
        "int32 A=1\nfloat64 x\n",  # a constant
        "string<=5 s\n",  # a bounded string
        "float64[<=3] v\n",  # a bounded sequence
        "float64\tx\n",  # a tab
        "float64 x\r\n",  # CRLF (rosbags refuses it)
        "@verbatim x\nfloat64 x\n",  # an annotation
        "p/Other o\n",  # a type the text does not define
        "float64 x\nfloat64 x\n",  # a repeated field
        "float64 class\n",  # a Python keyword
        "",  # nothing
        "float64 x\n" + "=" * 80,  # a separator with no section after it
        "int64 sec\n" + "=" * 80 + "\nMSG: builtin_interfaces/Time\nint64 sec\nuint32 nanosec\n",  # a changed Time
    ):
        assert plain_typesdict(text, "p/msg/T") is None, text


_NAMES = st.from_regex(r"[a-z][a-z0-9_]{0,6}", fullmatch=True)
_BASES = st.sampled_from(["bool", "byte", "char", "int8", "uint16", "int32", "uint64", "float32", "float64", "string"])


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.one_of(_BASES, st.just("Sub"), st.just("time"), st.just("p/Sub"), st.just("Header")),
            st.sampled_from(["", "[]", "[3]", "[0]"]),
            _NAMES,
            st.sampled_from(["", "  # note", "#"]),
            st.sampled_from(["", " ", "  "]),
        ),
        min_size=1,
        max_size=6,
    ),
    st.lists(st.tuples(_BASES, _NAMES), min_size=1, max_size=3),
    st.sampled_from(["\n", "\n\n# a comment line\n", ""]),
)
def test_random_plain_definitions_parse_as_rosbags_parses_them(main: Any, sub: Any, tail: str) -> None:
    lines = [f"{pre}{typ}{dims} {name}{comment}" for typ, dims, name, comment, pre in main]
    text = "\n".join(lines) + "\n" + "=" * 80 + "\nMSG: p/Sub\n" + "\n".join(f"{t} {n}" for t, n in sub)
    text += "\n" + "=" * 80 + "\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id" + tail
    try:
        want = _rosbags_types(text, "p/msg/T")
    except Exception:  # rosbags refuses it (e.g. a field name twice): so must the plain parser
        want = None
    got = plain_typesdict(text, "p/msg/T")
    if got is not None:
        assert got == want
    elif want is not None:  # left to rosbags only for a repeated field or a Python keyword as a name
        names, subnames = [n for _, _, n, _, _ in main], [n for _, n in sub]
        assert any(len(set(x)) < len(x) or any(keyword.iskeyword(n) for n in x) for x in (names, subnames))


@pytest.mark.parametrize("name", ["geometry_msgs/Twist", "a/msg/B", "a/action/B", "x", "a/b/c/D", "a/msg"])
def test_normalize_msgtype_is_rosbags(name: str) -> None:
    from rosbags.typesys.msg import normalize_msgtype as rosbags_normalize

    assert normalize_msgtype(name) == rosbags_normalize(name)
    assert normalize_msgtype("a//b") is None and normalize_msgtype("/a/b") is None


def test_standard_types_are_rosbags_standard_ones_and_nothing_else() -> None:
    humble, noetic = _store(False).fielddefs, _store(True).fielddefs
    assert "geometry_msgs/msg/WrenchStamped" in STANDARD and "sensor_msgs/msg/JointState" in STANDARD
    for name in STANDARD:
        assert is_standard(humble, name) and is_standard(noetic, name), name
    for name in ("sensor_msgs/msg/Imu", "std_msgs/msg/Float32", "geometry_msgs/msg/PoseWithCovariance"):
        assert not is_standard(humble, name)
    changed = dict(humble)
    changed["geometry_msgs/msg/Vector3"] = ([], [(a, (1, ("float32", 0))) for a in "xyz"])
    assert not is_standard(changed, "geometry_msgs/msg/WrenchStamped")  # a float32 Vector3 inside
    with_const = dict(humble)
    with_const["geometry_msgs/msg/Vector3"] = ([("K", "int32", 1)], humble["geometry_msgs/msg/Vector3"][1])
    assert not is_standard(with_const, "geometry_msgs/msg/Vector3")


def _random_message(store: Any, typename: str, rng: np.random.Generator, frame: str) -> Any:
    """A message of ``typename`` with random field values (any float64 bit pattern)."""
    kwargs: dict[str, Any] = {}
    for fname, (node, detail) in store.fielddefs[typename][1]:
        if node == 2:
            kwargs[fname] = _random_message(store, detail, rng, frame)
        elif node == 1:
            base = detail[0]
            if base == "string":
                kwargs[fname] = frame
            elif base == "float64":
                kwargs[fname] = float(rng.integers(0, 2**64, dtype=np.uint64).view(np.float64))
            else:
                info = np.iinfo(np.dtype(base))
                kwargs[fname] = int(rng.integers(info.min, info.max, endpoint=True))
        else:  # sequences of JointState: 3 joints
            inner = detail[0][1][0]
            if inner == "string":
                kwargs[fname] = [f"{frame}{j}" for j in range(3)]
            else:
                kwargs[fname] = rng.integers(0, 2**64, size=3, dtype=np.uint64).view(np.float64)
    return store.types[typename](**kwargs)


@pytest.mark.parametrize("ros1", [False, True])
@pytest.mark.parametrize("typename", STANDARD)
@pytest.mark.parametrize("frame", ["", "device", "wörld"])
def test_standard_types_decode_by_layout_as_rosbags_decodes_them(ros1: bool, typename: str, frame: str) -> None:
    # The vectorised decoder of a standard type runs no rosbags deserialiser; its values must be those of
    # rosbags' per-message decoding, bit for bit, on random bit patterns, for CDR and ROS 1.
    store = _store(ros1)
    rng = np.random.default_rng(abs(hash((typename, frame, ros1))) % 2**32)
    encoding = "ros1" if ros1 else "cdr"
    msgs = [_random_message(store, typename, rng, frame) for _ in range(7)]
    raws = [bytes(store.serialize_ros1(m, typename) if ros1 else store.serialize_cdr(m, typename)) for m in msgs]
    text, _ = store.generate_msgdef(typename, ros_version=1 if ros1 else 2)
    typesdict = plain_typesdict(text, typename)
    assert typesdict is not None and is_standard(typesdict, typename)
    data = TopicData("/t", typename, encoding, typesdict, store, np.arange(7, dtype=np.int64), raws)
    plans = plans_for(data, None, "x")
    fast = decode_topic(data, plans, "x", strict=False)
    assert fast.decoder == "vectorised (fixed layout, standard type)"
    slow_data = dataclasses.replace(data, typesdict=dict(store.fielddefs))
    real_try = cdr._try_fixed
    try:
        cdr._try_fixed = lambda *a, **k: (None, {})
        slow = decode_topic(slow_data, plans_for(slow_data, None, "x"), "x", strict=False)
    finally:
        cdr._try_fixed = real_try
    assert slow.decoder.startswith("per-message")
    assert sorted(fast.values) == sorted(slow.values) and fast.values
    for key, (values, axes) in fast.values.items():
        assert values.tobytes() == slow.values[key][0].tobytes(), key
        assert axes == slow.values[key][1]
    if fast.header_ns is not None:
        assert slow.header_ns is not None and np.array_equal(fast.header_ns, slow.header_ns)
        assert first_frame_id(data) == frame == msgs[0].header.frame_id


def _wrench_channel(text: str) -> Channel:
    return Channel(1, "/w", "geometry_msgs/msg/WrenchStamped", "cdr", text, "ros2msg", 3)


def test_a_bad_frame_id_sends_a_standard_type_to_rosbags_as_before() -> None:
    # rosbags refuses a string that is not UTF-8 or lacks its NUL: the fixed-layout path must refuse it too, so
    # that the messages are decoded (and reported) by rosbags exactly as when it checked every topic.
    store = _store(False)
    typename = "geometry_msgs/msg/WrenchStamped"
    text, _ = store.generate_msgdef(typename, ros_version=2)
    rng = np.random.default_rng(3)
    good, last = (bytes(store.serialize_cdr(_random_message(store, typename, rng, "ab"), typename)) for _ in "12")
    at = good.index(b"ab\0")
    for bad in (good[:at] + b"\xff\xfe\0" + good[at + 3 :], good[:at] + b"abc" + good[at + 3 :]):
        raw = RawMessages([1, 2, 3], [good, bad, last])  # the middle message: one of the three checked
        rec = build_recording("x.mcap", [_wrench_channel(text)], {1: raw}, ReadOptions())
        assert rec.topics["/w"].decoder == "per-message (rosbags)"
        undecodable = [i for i in rec.issues if i.code == "message_undecodable"]
        assert len(undecodable) == 1 and undecodable[0].rows == (1,)
        assert len(rec["/w.wrench.force.x"]) == 2


def test_strings_ok_checks_terminator_length_and_utf8() -> None:
    layout_strings = {("s",): (8, 2)}
    raw = b"\0\1\0\0" + (3).to_bytes(4, "little") + b"ab\0"
    assert strings_ok(raw, layout_strings, True, True)
    assert not strings_ok(raw[:-1] + b"x", layout_strings, True, True)  # no NUL
    assert not strings_ok(b"\0\1\0\0" + (0).to_bytes(4, "little") + b"\0\0\0", {("s",): (8, 0)}, True, True)
    assert not strings_ok(b"\0\1\0\0" + (3).to_bytes(4, "little") + b"\xff\xfe\0", layout_strings, True, True)
    assert strings_ok(b"\x02\0\0\0ab", {("s",): (4, 2)}, True, False)  # ROS 1: no terminator


def test_types_of_a_plain_definition_build_rosbags_store_only_when_asked() -> None:
    store = _store(False)
    text, _ = store.generate_msgdef("geometry_msgs/msg/WrenchStamped", ros_version=2)
    types = types_for(_wrench_channel(text), "x.mcap")
    assert types.typesdict == _rosbags_types(text, "geometry_msgs/msg/WrenchStamped")
    assert type(types.store).__name__ == "_LazyStore" and types.store._store is None
    assert "geometry_msgs/msg/WrenchStamped" in types.store.fielddefs  # built now, by rosbags
    idl = types_for(dataclasses.replace(_wrench_channel(text), definition_encoding="ros2idl"), "x.mcap")
    assert type(idl.store).__name__ != "_LazyStore"  # not plain .msg: rosbags as before
