r"""A ROS 2 bag's ``metadata.yaml``, parsed without importing PyYAML when it is plain.

``import yaml`` takes about 9 ms (a fifth of what a small bag audit adds to numpy's
import), most of it compiling the reader's and resolver's regular expressions.
rosbag2 and rosbags write ``metadata.yaml`` in a small block style: mappings and
sequences by indentation, plain names and numbers, empty or one-line quoted
strings. :func:`load_metadata` parses exactly that subset itself and hands any
other text, including every malformed one, to PyYAML's safe loader (libyaml's
when built with it, as before), so the result and every error are PyYAML's.

What the subset accepts, and what PyYAML makes of it (the same, tested on
generated and edited documents): a key ``[A-Za-z_][A-Za-z0-9_]*``; a plain scalar
that starts with a letter, ``_`` or ``/`` and holds only letters, digits and
``_ . / -`` (a string; ``true``/``false`` in three spellings are booleans and
``null``/``~`` None); a decimal integer without leading zeros; ``''``, ``""``, a
one-line single-quoted string; a double-quoted string with the escapes
``\\`` ``\"`` ``\n`` ``\t`` ``\/`` and ``\ ``, on one line or wrapped by escaped line
breaks (as PyYAML writes a long one); ``[]`` and ``{}``; a plain string alone on
the line after its key (a long value the writer wrapped); and the null of an
empty value. Anything else (comments, tabs, anchors, tags, block scalars, flow
collections with items, other spellings of booleans, floats, timestamps, a key
that is a boolean word, non-ASCII text) goes to PyYAML, and so does a text
past the subset's bounds (over 1 MiB, mappings nested over 32 deep, a string
wrapped over more than 64 lines), which a writer never produces and a hostile
bag could use to make a recursive, re-matching parser slow or crash.
"""

from __future__ import annotations

import re
import sys
from typing import Any

__all__ = ["is_yaml_error", "load_metadata"]

_KEY = re.compile(r"([A-Za-z_][A-Za-z0-9_]*):(?: +(.*))?")
_PLAIN = re.compile(r"[A-Za-z_/][A-Za-z0-9_./-]*")
_INT = re.compile(r"-?(?:0|[1-9][0-9]*)")
_DOUBLE = re.compile(r'"((?:[^"\\]|\\[\\"nt/ ])*)"')
_ESCAPES = {"\\\\": "\\", '\\"': '"', "\\n": "\n", "\\t": "\t", "\\/": "/", "\\ ": " "}
_WORDS = {"true": True, "True": True, "TRUE": True, "false": False, "False": False, "FALSE": False}
_NULLS = ("null", "Null", "NULL", "~")
# Words PyYAML resolves to something other than a string (YAML 1.1 booleans, null, merge): never a plain string here.
_SPECIAL = {w.lower() for w in ("yes", "no", "on", "off", "y", "n", "true", "false", "null", "<<", "=")}


# Bounds of what the subset takes on (anything past them is PyYAML's, whose C loader has no such
# limits): a writer's metadata.yaml is a few kB, a few levels deep, with short wrapped strings.
_MAX_CHARS = 1 << 20
_MAX_DEPTH = 32
_MAX_WRAPS = 64


class _NotPlainError(Exception):
    """The text is outside the subset: PyYAML reads it."""


def load_metadata(text: str | bytes) -> Any:
    """The data of a ``metadata.yaml`` text (or its bytes), as ``yaml.load(text, Loader=CSafeLoader)`` gives it.

    Raises
    ------
    yaml.YAMLError
        If PyYAML cannot parse the text (the subset never raises).
    """
    try:
        return _Lines(text.decode("ascii") if isinstance(text, bytes) else text).document()
    except (_NotPlainError, UnicodeDecodeError):
        pass
    import yaml

    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    return yaml.load(text, Loader=loader)


def is_yaml_error(err: BaseException) -> bool:
    """Whether ``err`` is PyYAML's (``yaml.YAMLError``), without importing it: only PyYAML raises one."""
    yaml = sys.modules.get("yaml")
    return yaml is not None and isinstance(err, yaml.YAMLError)


def _scalar(value: str) -> Any:
    """A one-line value (trailing spaces removed) in the subset, or _NotPlainError."""
    if value in _WORDS:
        return _WORDS[value]
    if value in _NULLS:
        return None
    if value in ("''", '""'):
        return ""
    if value in ("[]", "{}"):
        return [] if value == "[]" else {}
    if _INT.fullmatch(value):
        return int(value)
    if _PLAIN.fullmatch(value) and value.lower() not in _SPECIAL:
        return value
    if len(value) > 2 and value[0] == value[-1] == "'" and "'" not in value[1:-1].replace("''", ""):
        return value[1:-1].replace("''", "'")
    m = _DOUBLE.fullmatch(value)
    if m is not None:
        return re.sub(r"\\.", lambda e: _ESCAPES[e.group(0)], m.group(1))
    raise _NotPlainError


class _Lines:
    """The lines of a document as (indent, content), parsed block by block."""

    def __init__(self, text: str) -> None:
        # Printable ASCII only (PyYAML refuses some other characters), no tabs, CRs or comments.
        if len(text) > _MAX_CHARS or not text.isascii() or not text.replace("\n", "").isprintable() or "#" in text:
            raise _NotPlainError
        self.rows: list[tuple[int, str]] = []
        self.escaped: list[bool] = []
        for line in (text[:-1] if text.endswith("\n") else text).split("\n"):  # yaml-cpp ends without one
            content = line.lstrip(" ").rstrip(" ")
            if not content:
                raise _NotPlainError  # blank lines: PyYAML's rules, not ours
            self.rows.append((len(line) - len(line.lstrip(" ")), content))
            self.escaped.append((len(line) - len(line.rstrip("\\"))) % 2 == 1)  # ends in an escaped line break
        self.pos = 0
        self.depth = 0

    def document(self) -> dict[str, Any]:
        if not self.rows or self.rows[0][0] != 0:
            raise _NotPlainError
        out = self.mapping(0)
        if self.pos != len(self.rows):
            raise _NotPlainError
        return out

    def mapping(self, indent: int, first: str | None = None) -> dict[str, Any]:
        """A block mapping whose keys sit at ``indent``; ``first``: its first line's content, already taken."""
        if self.depth >= _MAX_DEPTH:
            raise _NotPlainError  # deeper than a writer nests (and never near Python's recursion limit)
        self.depth += 1
        try:
            return self._mapping(indent, first)
        finally:
            self.depth -= 1

    def _mapping(self, indent: int, first: str | None) -> dict[str, Any]:
        out: dict[str, Any] = {}
        while True:
            if first is None:
                if self.pos == len(self.rows) or self.rows[self.pos][0] != indent:
                    return out
                content = self.rows[self.pos][1]
                if content.startswith("-"):
                    return out
                self.pos += 1
            else:
                content, first = first, None
            m = _KEY.fullmatch(content)
            if m is None or m.group(1).lower() in _SPECIAL:
                raise _NotPlainError
            out[m.group(1)] = self.value(indent) if m.group(2) is None else self.inline(m.group(2), indent)
    def inline(self, value: str, indent: int) -> Any:
        """A value on its key's (or dash's) line: a scalar, or a double-quoted string the writer wrapped.

        PyYAML wraps a long double-quoted string by escaping the line break (a ``\\`` at
        the end of the line), which drops the break and the next line's indentation;
        any other line break inside quotes folds to a space, which is PyYAML's to do.
        """
        wraps = 0
        while value.startswith('"') and self.escaped[self.pos - 1] and _DOUBLE.fullmatch(value) is None:
            wraps += 1
            if wraps > _MAX_WRAPS or self.pos == len(self.rows) or self.rows[self.pos][0] <= indent:
                raise _NotPlainError  # (a string wrapped over more lines than a writer wraps: PyYAML's, linear)
            value = value[:-1] + self.rows[self.pos][1]
            self.pos += 1
        return _scalar(value)

    def value(self, indent: int) -> Any:
        """The value of a key at ``indent`` with nothing after its colon: a block below, a wrapped string, or null."""
        if self.pos == len(self.rows):
            return None
        at, content = self.rows[self.pos]
        if at == indent and content.startswith("- "):
            return self.sequence(indent)  # a sequence at its key's indent, as rosbags writes them
        if at <= indent:
            return None
        if content.startswith("- "):
            return self.sequence(at)
        if _KEY.fullmatch(content) is not None:
            return self.mapping(at)
        # A plain string alone on the next line (the writer wrapped a long value); it must end there.
        self.pos += 1
        if not _PLAIN.fullmatch(content) or content.lower() in _SPECIAL:
            raise _NotPlainError
        if self.pos < len(self.rows) and self.rows[self.pos][0] > indent:
            raise _NotPlainError
        return content

    def sequence(self, indent: int) -> list[Any]:
        """A block sequence whose dashes sit at ``indent``."""
        out: list[Any] = []
        while self.pos < len(self.rows) and self.rows[self.pos][0] == indent:
            content = self.rows[self.pos][1]
            if not content.startswith("- "):
                break
            self.pos += 1
            item = content[2:]
            if _KEY.fullmatch(item) is not None:
                out.append(self.mapping(indent + 2, first=item))
            else:
                out.append(self.inline(item, indent))
            if self.pos < len(self.rows) and self.rows[self.pos][0] > indent and not _KEY.fullmatch(item):
                raise _NotPlainError  # a scalar item with more below it
        if self.pos < len(self.rows) and self.rows[self.pos][0] > indent:
            raise _NotPlainError
        return out
