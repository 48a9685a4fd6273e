"""Shared builders of cases: an audit or inspect of a faulted log, with its clean reference."""

from __future__ import annotations

import random
from typing import Any

from . import base
from .cases import Case, Link

FAST = frozenset({"fast"})


def audit(
    name: str,
    klass: str,
    seed: int,
    files: dict[str, bytes | Link],
    expected: str,
    fmt: str,
    extra: tuple[str, ...] = (),
    fast: bool = False,
    **kw: Any,
) -> Case:
    """``pocli audit LOG --json out/result.json -q`` of ``files`` against the clean run of ``fmt``."""
    argv = ("audit", base.LOG[fmt], "--json", "out/result.json", "-q", *extra)
    return Case(
        name, klass, seed, files, argv, expected, reference=f"audit-{fmt}", tags=FAST if fast else frozenset(), **kw
    )


def inspect(
    name: str,
    klass: str,
    seed: int,
    files: dict[str, bytes | Link],
    expected: str,
    fmt: str,
    fast: bool = False,
    **kw: Any,
) -> Case:
    argv = ("inspect", base.LOG[fmt], "--json", "out/result.json")
    return Case(
        name, klass, seed, files, argv, expected, reference=f"inspect-{fmt}", tags=FAST if fast else frozenset(), **kw
    )


def with_log(fmt: str, data: bytes, member: str | None = None) -> dict[str, bytes | Link]:
    """The clean files of ``fmt`` with the log (or one member of a bag directory) replaced by ``data``."""
    files: dict[str, bytes | Link] = dict(base.clean(fmt))
    files[member or base.LOG[fmt]] = data
    return files


def offsets(rng: random.Random, size: int, k: int, low: int = 1) -> list[int]:
    return sorted(rng.sample(range(low, size), k))


DB3 = "run.ros2/run.ros2.db3"
META = "run.ros2/metadata.yaml"


def references() -> dict[str, Case]:
    refs = {}
    for fmt in ("mcap", "bag", "ros2", "csv"):
        refs[f"audit-{fmt}"] = audit(f"audit-{fmt}", "reference", 0, dict(base.clean(fmt)), "same", fmt)
        refs[f"inspect-{fmt}"] = inspect(f"inspect-{fmt}", "reference", 0, dict(base.clean(fmt)), "same", fmt)
    return refs
