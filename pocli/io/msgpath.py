"""Message paths in Foxglove's syntax, resolved against a message definition.

A message path names a topic and a field chain inside its messages::

    /haptic/wrench.wrench.force      a Vector3 -> one 3-axis signal (x, y, z)
    /twist.twist.linear.x            a scalar -> one 1-axis signal
    /joint_states.velocity[2]        one element of an array
    /joint_states.effort             a numeric array -> a d-axis signal, one axis
                                     per joint, named from the message's name[]
    /tf.transforms[0].transform.translation

The topic is the longest known topic name that prefixes the path and is
followed by ``.``, ``[`` or the end. Filters (``{...}``) and slices (``[:]``)
of Foxglove's full syntax are not supported; they raise :class:`UsageError`.

Resolution works on a rosbags ``Typesdict`` (``typename -> (constants,
fields)``), so one resolver serves MCAP, ROS 1 and ROS 2 bags.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pocli.errors import RecordingError, UsageError

__all__ = [
    "NUMERIC_TYPES",
    "Element",
    "Leaf",
    "MessagePath",
    "ResolvedPath",
    "chain_text",
    "leaf_paths",
    "near_matches",
    "parse_message_path",
    "resolve",
    "split_topic",
]

# Base types pocli turns into float64 values.
NUMERIC_TYPES = frozenset(
    {
        "bool",
        "byte",
        "char",
        "octet",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "float32",
        "float64",
    }
)

# rosbags Nodetype values (rosbags.typesys.base.Nodetype), kept as ints so this
# module does not import rosbags.
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4

Element = str | int
"""A field name or an array index in a field chain."""

_TOKEN = re.compile(r"\.([A-Za-z_][A-Za-z0-9_]*)|\[(-?\d+)\]")

# SI unit of well-known fields (REP 103: ROS messages are in SI units).
_KNOWN_UNITS: dict[tuple[str, str], str] = {
    ("geometry_msgs/msg/Wrench", "force"): "N",
    ("geometry_msgs/msg/Wrench", "torque"): "N*m",
    ("geometry_msgs/msg/Twist", "linear"): "m/s",
    ("geometry_msgs/msg/Twist", "angular"): "rad/s",
    ("geometry_msgs/msg/Pose", "position"): "m",
    ("geometry_msgs/msg/Transform", "translation"): "m",
    ("geometry_msgs/msg/Accel", "linear"): "m/s^2",
    ("geometry_msgs/msg/Accel", "angular"): "rad/s^2",
}

# Fields whose string[] labels the axes of a sibling numeric array.
_NAME_FIELDS = ("name", "names", "joint_names")


@dataclass(frozen=True)
class MessagePath:
    """A parsed message path: the topic and the field chain after it."""

    text: str
    topic: str
    elements: tuple[Element, ...]

    @property
    def field_text(self) -> str:
        """The part after the topic, e.g. ``.wrench.force``."""
        return self.text[len(self.topic) :]


@dataclass(frozen=True)
class Leaf:
    """One numeric field inside a message: where it is and what it holds.

    ``chain`` goes from the message root to the field (names and indices);
    ``count`` is ``None`` for a scalar, the length for a fixed array, and
    ``-1`` for a sequence whose length each message carries.
    """

    chain: tuple[Element, ...]
    base: str
    count: int | None = None


@dataclass(frozen=True)
class ResolvedPath:
    """A message path resolved against its topic's type.

    Parameters
    ----------
    path
        The parsed path.
    typename
        The topic's message type (``geometry_msgs/msg/WrenchStamped``).
    leaves
        The numeric fields that make the signal's axes, in order. A single
        leaf with ``count`` not ``None`` is an array signal (one axis per element).
    axes
        Axis labels for a struct (``("x", "y", "z")``); for an array signal
        they come from ``names_chain`` or the element index when read.
    names_chain
        Chain to a ``string[]`` field that labels an array signal's axes.
    unit
        The SI unit ROS defines for this field (REP 103), or ``""``.
    """

    path: MessagePath
    typename: str
    leaves: tuple[Leaf, ...]
    axes: tuple[str, ...] = ()
    names_chain: tuple[Element, ...] | None = None
    unit: str = ""

    @property
    def is_array(self) -> bool:
        """Whether the signal's width comes from an array in the message."""
        return len(self.leaves) == 1 and self.leaves[0].count is not None


def split_topic(text: str, topics: Iterable[str]) -> tuple[str, str] | None:
    """Split ``text`` into (topic, rest) using the longest matching topic name."""
    best: str | None = None
    for topic in topics:
        fits = text.startswith(topic) and (len(text) == len(topic) or text[len(topic)] in ".[")
        if fits and (best is None or len(topic) > len(best)):
            best = topic
    if best is None:
        return None
    return best, text[len(best) :]


def near_matches(word: str, candidates: Iterable[str], n: int = 5) -> list[str]:
    """The candidates closest to ``word`` (difflib), for "did you mean" messages."""
    pool = list(candidates)
    import difflib

    found = difflib.get_close_matches(word, pool, n=n, cutoff=0.4)
    if not found:
        found = [c for c in pool if word.split(".", maxsplit=1)[0] and c.startswith(word.split(".", maxsplit=1)[0])][:n]
    return found


def _did_you_mean(word: str, candidates: Iterable[str]) -> str:
    near = near_matches(word, candidates)
    return f"did you mean {', '.join(repr(c) for c in near)}?" if near else "none is close"


def parse_message_path(text: str, topics: Iterable[str], source: str = "") -> MessagePath:
    """Parse a message path against the topic names a file holds.

    Parameters
    ----------
    text
        The path, e.g. ``"/joint_states.velocity[2]"``.
    topics
        The topics of the file, used to find where the topic name ends.
    source
        The file, for error messages.

    Raises
    ------
    RecordingError
        If no topic of the file prefixes ``text`` (the message lists the near matches).
    UsageError
        If the field part is not ``.name`` and ``[index]`` elements.
    """
    topic_list = list(topics)
    split = split_topic(text, topic_list)
    where = f"{source!r}: " if source else ""
    if split is None:
        head = re.split(r"[.\[]", text, maxsplit=1)[0]
        raise RecordingError(
            f"{where}message path {text!r} names no topic of the file; "
            f"{_did_you_mean(head, topic_list)} (list them with `pocli inspect`)"
        )
    topic, rest = split
    elements: list[Element] = []
    pos = 0
    while pos < len(rest):
        m = _TOKEN.match(rest, pos)
        if m is None:
            raise UsageError(
                f"{where}message path {text!r} has an element pocli cannot parse at "
                f"{rest[pos:]!r}; write fields as .name and array elements as [index]"
            )
        elements.append(m.group(1) if m.group(1) is not None else int(m.group(2)))
        pos = m.end()
    return MessagePath(text, topic, tuple(elements))


def _fields(typesdict: Mapping[str, Any], typename: str) -> list[tuple[str, Any]]:
    try:
        return list(typesdict[typename][1])
    except KeyError:
        # a damaged or partial message definition names a nested type it does not define
        raise RecordingError(
            f"the message definition uses the type {typename!r} but does not define it; "
            "the definition is damaged or incomplete, re-record or re-export the file"
        ) from None


def _chain_text(chain: Sequence[Element]) -> str:
    return "".join(f"[{e}]" if isinstance(e, int) else f".{e}" for e in chain)


def leaf_paths(
    typesdict: Mapping[str, Any], typename: str, skip_header: bool = True
) -> list[tuple[tuple[Element, ...], str, int | None]]:
    """Every numeric leaf of a type: ``(chain, base, count)``.

    Arrays and sequences of numbers are one leaf each (``count`` = length or
    ``-1``); sequences of messages are skipped (they need an index). The
    header's stamp is the clock, not a signal, so ``header`` is skipped.
    """
    out: list[tuple[tuple[Element, ...], str, int | None]] = []

    def walk(tname: str, chain: tuple[Element, ...]) -> None:
        for fname, (node, detail) in _fields(typesdict, tname):
            here = (*chain, fname)
            if skip_header and not chain and fname == "header":
                continue
            if node == _BASE:
                if detail[0] in NUMERIC_TYPES:
                    out.append((here, detail[0], None))
            elif node == _NAME:
                walk(detail, here)
            elif node in (_ARRAY, _SEQUENCE):
                sub, length = detail
                if sub[0] == _BASE and sub[1][0] in NUMERIC_TYPES:
                    out.append((here, sub[1][0], int(length) if node == _ARRAY else -1))
                elif sub[0] == _NAME and node == _ARRAY:
                    for i in range(int(length)):
                        walk(sub[1], (*here, i))

    walk(typename, ())
    return out


def _field_names(typesdict: Mapping[str, Any], typename: str) -> list[str]:
    return [name for name, _ in _fields(typesdict, typename)]


def resolve(path: MessagePath, typesdict: Mapping[str, Any], typename: str, source: str = "") -> ResolvedPath:
    """Resolve a parsed path to the numeric leaves it names.

    Raises
    ------
    RecordingError
        If a field does not exist (the message lists the near matches), or the
        path ends on something that is not numeric.
    """
    where = f"{source!r}: " if source else ""
    tname = typename
    chain: list[Element] = []
    node: int = _NAME
    detail: Any = typename
    parent_type = ""
    last_field = ""
    names_chain: tuple[Element, ...] | None = None
    for element in path.elements:
        if isinstance(element, str):
            if node != _NAME:
                raise RecordingError(
                    f"{where}message path {path.text!r}: {_chain_text(chain) or path.topic!r} "
                    f"is not a message, so it has no field {element!r}; remove '.{element}'"
                )
            tname = detail
            fields = dict(_fields(typesdict, tname))
            if element not in fields:
                raise RecordingError(
                    f"{where}message path {path.text!r}: {tname} has no field {element!r}; "
                    f"{_did_you_mean(element, fields)}"
                )
            for candidate in _NAME_FIELDS:
                sub = fields.get(candidate)
                if sub is not None and sub[0] in (_SEQUENCE, _ARRAY) and sub[1][0] == (_BASE, ("string", 0)):
                    names_chain = (*chain, candidate)
            parent_type, last_field = tname, element
            chain.append(element)
            node, detail = fields[element]
        else:
            if node not in (_ARRAY, _SEQUENCE):
                raise RecordingError(
                    f"{where}message path {path.text!r}: {_chain_text(chain)!r} is not an array, "
                    f"so it has no element [{element}]; remove the index"
                )
            sub, length = detail
            if node == _ARRAY and not -int(length) <= element < int(length):
                raise RecordingError(
                    f"{where}message path {path.text!r}: index [{element}] is outside the "
                    f"{length} elements of {_chain_text(chain)!r}"
                )
            chain.append(element)
            node, detail = sub
    unit = _KNOWN_UNITS.get((parent_type, last_field), "")
    t = tuple(chain)
    if node == _BASE:
        if detail[0] not in NUMERIC_TYPES:
            raise RecordingError(
                f"{where}message path {path.text!r} ends on a {detail[0]} field, "
                "which has no numeric value; name a number, a numeric array or a message of numbers"
            )
        return ResolvedPath(path, typename, (Leaf(t, detail[0]),), unit=unit)
    if node in (_ARRAY, _SEQUENCE):
        sub, length = detail
        if sub[0] == _BASE and sub[1][0] in NUMERIC_TYPES:
            count = int(length) if node == _ARRAY else -1
            return ResolvedPath(path, typename, (Leaf(t, sub[1][0], count),), names_chain=names_chain, unit=unit)
        raise RecordingError(
            f"{where}message path {path.text!r} ends on an array of "
            f"{sub[1] if sub[0] == _NAME else sub[1][0]}; pick one element, e.g. "
            f"{path.text}[0]"
        )
    leaves = leaf_paths(typesdict, detail, skip_header=False)
    scalars = [(c, b) for c, b, n in leaves if n is None]
    if not scalars or len(scalars) != len(leaves):
        raise RecordingError(
            f"{where}message path {path.text!r} names a {detail} message, which is not a "
            f"set of numbers; name one of its fields: {', '.join(_field_names(typesdict, detail))}"
        )
    axes = tuple(_chain_text(c)[1:] for c, _ in scalars)
    return ResolvedPath(
        path,
        typename,
        tuple(Leaf((*t, *c), b) for c, b in scalars),
        axes=axes,
        unit=unit,
    )


def chain_text(chain: Sequence[Element]) -> str:
    """``("wrench", "force")`` -> ``".wrench.force"``."""
    return _chain_text(chain)
