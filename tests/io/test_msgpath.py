"""Message paths: parsing, resolution against ROS types, error messages."""

from __future__ import annotations

import pytest

from pocli.errors import RecordingError, UsageError
from pocli.io.msgpath import leaf_paths, parse_message_path, resolve, split_topic

TOPICS = ["/haptic/wrench", "/joint_states", "/twist", "/haptic"]


@pytest.fixture(scope="module")
def types() -> dict:  # type: ignore[type-arg]
    from rosbags.typesys import Stores, get_typestore

    return dict(get_typestore(Stores.ROS2_HUMBLE).fielddefs)


def test_topic_is_longest_prefix() -> None:
    assert split_topic("/haptic/wrench.wrench.force", TOPICS) == ("/haptic/wrench", ".wrench.force")
    assert split_topic("/haptic.x", TOPICS) == ("/haptic", ".x")
    assert split_topic("/hapticx.y", TOPICS) is None


def test_parse_fields_and_indices() -> None:
    p = parse_message_path("/joint_states.velocity[2]", TOPICS)
    assert p.topic == "/joint_states"
    assert p.elements == ("velocity", 2)
    assert parse_message_path("/twist", TOPICS).elements == ()
    assert parse_message_path("/twist.a[-1].b", TOPICS).elements == ("a", -1, "b")


def test_unknown_topic_lists_near_matches() -> None:
    with pytest.raises(RecordingError, match=r"did you mean '/joint_states'"):
        parse_message_path("/joint_state.velocity", TOPICS, "run.mcap")


@pytest.mark.parametrize("text", ["/twist.twist[:]", "/twist.{x==1}", "/twist..x", "/twist.1x"])
def test_unsupported_syntax(text: str) -> None:
    with pytest.raises(UsageError, match="cannot parse"):
        parse_message_path(text, TOPICS)


def test_vector3_is_three_axes(types: dict) -> None:  # type: ignore[type-arg]
    p = parse_message_path("/haptic/wrench.wrench.force", TOPICS)
    r = resolve(p, types, "geometry_msgs/msg/WrenchStamped")
    assert r.axes == ("x", "y", "z")
    assert [leaf.chain for leaf in r.leaves] == [("wrench", "force", a) for a in "xyz"]
    assert r.unit == "N"
    assert not r.is_array


def test_wrench_is_six_axes(types: dict) -> None:  # type: ignore[type-arg]
    r = resolve(parse_message_path("/haptic/wrench.wrench", TOPICS), types, "geometry_msgs/msg/WrenchStamped")
    assert r.axes == ("force.x", "force.y", "force.z", "torque.x", "torque.y", "torque.z")


def test_scalar_and_units(types: dict) -> None:  # type: ignore[type-arg]
    r = resolve(parse_message_path("/twist.twist.linear.x", TOPICS), types, "geometry_msgs/msg/TwistStamped")
    assert [leaf.chain for leaf in r.leaves] == [("twist", "linear", "x")]
    assert r.leaves[0].count is None


def test_array_named_from_name_field(types: dict) -> None:  # type: ignore[type-arg]
    r = resolve(parse_message_path("/joint_states.effort", TOPICS), types, "sensor_msgs/msg/JointState")
    assert r.is_array
    assert r.leaves[0].count == -1
    assert r.names_chain == ("name",)
    one = resolve(parse_message_path("/joint_states.velocity[2]", TOPICS), types, "sensor_msgs/msg/JointState")
    assert one.leaves[0].chain == ("velocity", 2)
    assert one.leaves[0].count is None


def test_missing_field_lists_near_matches(types: dict) -> None:  # type: ignore[type-arg]
    p = parse_message_path("/joint_states.efort", TOPICS)
    with pytest.raises(RecordingError, match=r"has no field 'efort'; did you mean 'effort'"):
        resolve(p, types, "sensor_msgs/msg/JointState", "run.mcap")


def test_string_field_is_not_numeric(types: dict) -> None:  # type: ignore[type-arg]
    p = parse_message_path("/joint_states.header.frame_id", TOPICS)
    with pytest.raises(RecordingError, match="no numeric value"):
        resolve(p, types, "sensor_msgs/msg/JointState")


def test_index_on_non_array(types: dict) -> None:  # type: ignore[type-arg]
    p = parse_message_path("/twist.twist[0]", TOPICS)
    with pytest.raises(RecordingError, match="is not an array"):
        resolve(p, types, "geometry_msgs/msg/TwistStamped")


def test_fixed_array_index_bounds(types: dict) -> None:  # type: ignore[type-arg]
    p = parse_message_path("/imu.orientation_covariance[9]", ["/imu"])
    with pytest.raises(RecordingError, match="outside the 9 elements"):
        resolve(p, types, "sensor_msgs/msg/Imu")


def test_leaf_paths_skip_header(types: dict) -> None:  # type: ignore[type-arg]
    leaves = leaf_paths(types, "sensor_msgs/msg/JointState")
    assert [c for c, _, _ in leaves] == [("position",), ("velocity",), ("effort",)]


def test_undefined_nested_type_is_a_recording_error() -> None:
    """A definition that names a type it does not define (a fuzzed bag did) is a RecordingError, not a KeyError."""
    from rosbags.typesys import get_types_from_msg

    types = get_types_from_msg("geometry_msgs/Vector3 force\n", "x/msg/W")
    with pytest.raises(RecordingError, match="uses the type 'geometry_msgs/msg/Vector3' but does not define it"):
        leaf_paths(types, "x/msg/W")
