"""Plain ROS message definitions without rosbags: a strict parser and the standard types pocli trusts.

Importing ``rosbags.typesys`` and letting rosbags generate its deserialisers costs about 60 ms at
every start, more than the rest of a small audit. Most logs only hold plain ``.msg`` definitions
(``type name`` lines, arrays, nested types), for which this module gives the same field definitions
rosbags would (:func:`plain_typesdict`, checked against rosbags' parser in the tests); anything
else (constants, defaults, bounded types, annotations, IDL, a tab, a type the text does not define)
returns ``None`` and the caller uses rosbags as before.

:func:`is_standard` says whether a type and everything it contains are the standard ROS definitions
of :data:`STANDARD` (header, time, the geometry_msgs vectors, poses, twists and wrenches, JointState,
Float64) made only of float64, integer and string fields. For those, the fixed-layout decoder of
:mod:`pocli.io.cdr` needs no run-time comparison with rosbags' deserialiser: the tests compare the
two on random values for every such type, in CDR and ROS 1, and the few checks rosbags' deserialiser
makes on such a message (string terminators and UTF-8) are made by :func:`strings_ok`.
"""

from __future__ import annotations

import functools
import keyword
import re
from collections.abc import Mapping
from typing import Any

__all__ = ["STANDARD", "is_standard", "normalize_msgtype", "plain_typesdict", "strings_ok"]

# rosbags Nodetype values (rosbags.typesys.base.Nodetype), kept as ints: they compare equal.
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4
_BASE_TYPES = frozenset(
    {
        "bool",
        "byte",
        "char",
        "int8",
        "int16",
        "int32",
        "int64",
        "uint8",
        "uint16",
        "uint32",
        "uint64",
        "float32",
        "float64",
        "string",
    }
)
_SEPARATOR = "=" * 80
# One field line, after its comment is cut: type, optional [N] or [], name.
_FIELD = re.compile(r" *([A-Za-z0-9_/]+)(\[[0-9]*\])? +([A-Za-z][A-Za-z0-9_]*) *")
# rosbags' MSG grammar for a message type: lower_snake packages, then a MixedCamel name.
_MSGTYPE = re.compile(r"(?:[a-z](?:_?[a-z0-9]+)*/)*[A-Za-z](?:_?[A-Za-z0-9]+)*")
_TYPENAME = re.compile(r"[A-Za-z0-9_]+(?:/[A-Za-z0-9_]+)*")
_ALIASES = {
    "time": "builtin_interfaces/msg/Time",
    "duration": "builtin_interfaces/msg/Duration",
    "Header": "std_msgs/msg/Header",
}
# What rosbags' empty typestore already holds (a definition may repeat them, not change them).
_BUILTIN: dict[str, tuple[list[Any], list[tuple[str, Any]]]] = {
    name: ([], [("sec", (_BASE, ("int32", 0))), ("nanosec", (_BASE, ("uint32", 0)))])
    for name in ("builtin_interfaces/msg/Duration", "builtin_interfaces/msg/Time")
}


def normalize_msgtype(name: str) -> str | None:
    """``pkg/Type`` as ``pkg/msg/Type`` (as rosbags' ``normalize_msgtype``), or ``None`` for an unusual name."""
    if not _TYPENAME.fullmatch(name):
        return None
    parts = name.split("/")
    if len(parts) < 2 or parts[-2] not in ("msg", "action"):
        parts.insert(len(parts) - 1, "msg")
    return "/".join(parts)


def _field_type(token: str, owner: str) -> Any:
    if token in _BASE_TYPES:
        return (_BASE, (token, 0))
    if token in _ALIASES:
        return (_NAME, _ALIASES[token])
    if not _MSGTYPE.fullmatch(token):
        return None
    if "/" not in token:
        return (_NAME, f"{owner.rsplit('/', 1)[0]}/{token}")
    return (_NAME, normalize_msgtype(token))


def _sections(text: str, typename: str) -> dict[str, Any] | None:
    """The ``MSG:`` sections of a plain definition as ``name -> ([], fields)``, or ``None``."""
    if "\t" in text or "\r" in text or not text.strip():
        return None
    out: dict[str, Any] = {}
    lines = text.split("\n")
    name = typename
    fields: list[tuple[str, Any]] = []
    i = 0

    def close() -> bool:
        if not fields or name in out or len({f for f, _ in fields}) != len(fields):
            return False
        out[name] = ([], list(fields))
        return True

    while i < len(lines):
        line = lines[i]
        i += 1
        if line == _SEPARATOR:
            if not close() or i >= len(lines):
                return None
            head = lines[i].rstrip(" ")
            i += 1
            if not head.startswith("MSG: "):
                return None
            sub = normalize_msgtype(head[5:])
            if sub is None:
                return None
            name, fields = sub, []
            continue
        code = line.split("#", 1)[0]
        if not code.strip(" "):
            continue
        m = _FIELD.fullmatch(code)
        if m is None:
            return None
        token, dims, fname = m.groups()
        if keyword.iskeyword(fname):
            return None
        inner = _field_type(token, name)
        if inner is None:
            return None
        if dims is None:
            desc = inner
        elif dims == "[]":
            desc = (_SEQUENCE, (inner, 0))
        else:
            desc = (_ARRAY, (inner, int(dims[1:-1])))
        fields.append((fname, desc))
    return out if close() else None


def plain_typesdict(text: str, typename: str) -> dict[str, Any] | None:
    """Field definitions of a plain ``.msg`` definition (ROS 1 or ROS 2), or ``None`` to let rosbags parse it.

    The result is what rosbags' ``get_types_from_msg(text, typename)`` registered in an empty
    typestore gives (``typename -> (constants, fields)``, the builtin time types included); ``None``
    whenever the text uses anything but field lines, comments, blank lines and ``MSG:`` sections, or
    refers to a type it does not define.
    """
    out = _sections(text, typename)
    if out is None:
        return None
    for builtin, entry in _BUILTIN.items():
        if builtin in out and out[builtin] != entry:
            return None  # rosbags refuses to change a type its store holds
    types = {**_BUILTIN, **out}
    for _, fdefs in out.values():
        for _, (node, detail) in fdefs:
            ref = detail if node == _NAME else (detail[0][1] if node != _BASE and detail[0][0] == _NAME else None)
            if ref is not None and ref not in types:
                return None  # a type the text does not define: rosbags decides
    return types


# The standard definitions pocli decodes without rosbags' deserialiser (ROS 2 Humble; std_msgs/Header
# also in its ROS 1 form, with seq). Each is tested equal to rosbags' standard typestore.
_STANDARD_TEXT = """
builtin_interfaces/msg/Time: int32 sec; uint32 nanosec
builtin_interfaces/msg/Duration: int32 sec; uint32 nanosec
std_msgs/msg/Header: builtin_interfaces/msg/Time stamp; string frame_id
std_msgs/msg/Header: uint32 seq; builtin_interfaces/msg/Time stamp; string frame_id
std_msgs/msg/Float64: float64 data
geometry_msgs/msg/Vector3: float64 x; float64 y; float64 z
geometry_msgs/msg/Point: float64 x; float64 y; float64 z
geometry_msgs/msg/Quaternion: float64 x; float64 y; float64 z; float64 w
geometry_msgs/msg/Pose: geometry_msgs/msg/Point position; geometry_msgs/msg/Quaternion orientation
geometry_msgs/msg/Twist: geometry_msgs/msg/Vector3 linear; geometry_msgs/msg/Vector3 angular
geometry_msgs/msg/Wrench: geometry_msgs/msg/Vector3 force; geometry_msgs/msg/Vector3 torque
geometry_msgs/msg/Accel: geometry_msgs/msg/Vector3 linear; geometry_msgs/msg/Vector3 angular
geometry_msgs/msg/Transform: geometry_msgs/msg/Vector3 translation; geometry_msgs/msg/Quaternion rotation
geometry_msgs/msg/Vector3Stamped: std_msgs/msg/Header header; geometry_msgs/msg/Vector3 vector
geometry_msgs/msg/PointStamped: std_msgs/msg/Header header; geometry_msgs/msg/Point point
geometry_msgs/msg/PoseStamped: std_msgs/msg/Header header; geometry_msgs/msg/Pose pose
geometry_msgs/msg/TwistStamped: std_msgs/msg/Header header; geometry_msgs/msg/Twist twist
geometry_msgs/msg/WrenchStamped: std_msgs/msg/Header header; geometry_msgs/msg/Wrench wrench
geometry_msgs/msg/AccelStamped: std_msgs/msg/Header header; geometry_msgs/msg/Accel accel
sensor_msgs/msg/JointState: std_msgs/msg/Header header; string[] name; float64[] position; float64[] velocity; \
float64[] effort
"""
STANDARD: tuple[str, ...] = tuple(
    sorted({ln.split(":", 1)[0] for ln in _STANDARD_TEXT.replace("\\\n", "").splitlines() if ln})
)
"""The type names :func:`is_standard` knows."""


@functools.cache
def _standard() -> dict[str, list[list[tuple[str, Any]]]]:
    table: dict[str, list[list[tuple[str, Any]]]] = {}
    for ln in _STANDARD_TEXT.replace("\\\n", "").splitlines():
        if not ln:
            continue
        name, body = ln.split(": ", 1)
        parsed = _sections("\n".join(body.split("; ")), name)
        assert parsed is not None, name
        table.setdefault(name, []).append(parsed[name][1])
    return table


def is_standard(typesdict: Mapping[str, Any], typename: str) -> bool:
    """Whether ``typename`` and every type inside it are standard definitions of :data:`STANDARD`."""
    table = _standard()
    todo, seen = [typename], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        entry = typesdict.get(name)
        if entry is None or name not in table or list(entry[0]) or list(entry[1]) not in table[name]:
            return False
        for _, (node, detail) in entry[1]:
            if node == _NAME:
                todo.append(detail)
            elif node != _BASE and detail[0][0] == _NAME:
                todo.append(detail[0][1])
    return True


def strings_ok(raw: bytes, strings: Mapping[Any, tuple[int, int]], little: bool, cdr: bool) -> bool:
    """Whether every string of one message passes rosbags' checks: a NUL terminator (CDR) and UTF-8 text.

    ``strings`` maps each string to ``(first byte, length without the terminator)``, as
    :class:`pocli.io.cdr.Layout` holds them for this message's layout (its length prefix is the 4
    bytes before the first byte).
    """
    for start, length in strings.values():
        if cdr:
            stated = int.from_bytes(raw[start - 4 : start], "little" if little else "big")
            if stated < 1 or raw[start + stated - 1 : start + stated] != b"\0":
                return False
        try:
            raw[start : start + length].decode("utf-8")
        except UnicodeDecodeError:
            return False
    return True
