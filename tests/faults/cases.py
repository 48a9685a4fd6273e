"""What a fault case is and what a correct outcome of it is.

A case is ``(name, files to create, argv, expected)``: the runner writes
``files`` into an empty directory, runs ``python -m pocli *argv`` there and
classifies what happened against ``expected``. Generators (``gen_*.py``) build
cases; a lead adding a case needs nothing else.

Expected outcomes (``Case.expected``):

``error``
    exit 2 with one ``pocli: error:`` line, inputs untouched.
``same``
    exit 0 with the verdicts and energies of the clean run (``reference``).
``issue:A|B``
    exit 0 and one of the data-issue codes A, B reported (verdicts free).
``same+issue:A|B``
    both: the clean run's verdicts and one of the codes.
``issue-or-error:A|B``
    a clean error, or a run that reports one of the codes.
``either``
    a clean error, or a run with the clean run's verdicts.
``sound``
    a clean error, or the clean run's verdicts, or a run that reports a data
    issue the clean run did not: never a different number without a word.
``any``
    anything but the bad classes (traceback, hang, memory, data loss): for
    corruption no reader can detect (a CSV cut at a line end, a recomputed CRC).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

KINDS = ("error", "same", "issue", "same+issue", "issue-or-error", "either", "sound", "any")


@dataclass(frozen=True)
class Link:
    """A symbolic link to create (``target`` relative to the link's directory)."""

    target: str


@dataclass(frozen=True)
class Fifo:
    """A named pipe to create (nobody writes to it)."""


@dataclass(frozen=True)
class Expect:
    kind: str
    codes: tuple[str, ...] = ()

    @classmethod
    def parse(cls, text: str) -> Expect:
        kind, _, codes = text.partition(":")
        if kind not in KINDS:
            raise ValueError(f"unknown expectation {text!r}; kinds: {', '.join(KINDS)}")
        if kind in ("issue", "same+issue", "issue-or-error") and not codes:
            raise ValueError(f"expectation {text!r} needs codes")
        return cls(kind, tuple(c for c in codes.split("|") if c))

    @property
    def allows_error(self) -> bool:
        return self.kind in ("error", "issue-or-error", "either", "sound", "any")

    @property
    def allows_run(self) -> bool:
        return self.kind != "error"


@dataclass(frozen=True)
class Case:
    """One fault case.

    ``files`` maps a relative path to its bytes (or a :class:`Link`); ``argv`` is
    pocli's arguments, run in the case directory; ``result`` the JSON the run
    writes (compared with the ``reference`` case's); ``outputs`` files that
    exist before the run and must afterwards be intact or complete (not inputs);
    ``fsize`` a RLIMIT_FSIZE for the run (bytes, SIGXFSZ ignored); ``check`` a
    further test of a run (workdir, result JSON -> what is wrong, or None);
    ``stdout`` ``"full"`` to run with stdout on /dev/full; ``error_must_not`` a
    word an error message must not use (a valid CSV is not "empty").
    """

    name: str
    klass: str
    seed: int
    files: dict[str, bytes | Link | Fifo]
    argv: tuple[str, ...]
    expected: str
    reference: str | None = None
    result: str | None = "out/result.json"
    outputs: tuple[str, ...] = ()
    fsize: int | None = None
    timeout_s: float = 30.0
    note: str = ""
    exit_ok: tuple[int, ...] = (0,)
    tags: frozenset[str] = field(default_factory=frozenset)
    check: Callable[[Path, Any], str | None] | None = None
    stdout: str | None = None
    error_must_not: str | None = None

    @property
    def expect(self) -> Expect:
        return Expect.parse(self.expected)
