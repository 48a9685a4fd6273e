"""Every fault case, by generator class; the fast subset is the cases tagged ``fast``."""

from __future__ import annotations

import hashlib
import importlib
from collections.abc import Sequence

from .cases import Case
from .common import references

__all__ = ["GENERATORS", "all_cases", "digest", "references"]

GENERATORS = (
    "gen_truncation",
    "gen_bitflip",
    "gen_index",
    "gen_bombs",
    "gen_strings",
    "gen_outputs",
    "gen_config",
    "gen_csv",
    "gen_special",
    "gen_tables",
)


def all_cases(full: bool = True) -> list[Case]:
    """The cases of every generator (``full=False``: only the fast subset), names unique."""
    out: list[Case] = []
    for name in GENERATORS:
        try:
            module = importlib.import_module(f"{__package__}.{name}")
        except ModuleNotFoundError as err:
            if err.name == f"{__package__}.{name}":
                continue
            raise
        out.extend(c for c in module.cases() if full or "fast" in c.tags)
    names = [c.name for c in out]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ValueError(f"duplicate case names: {sorted(dup)}")
    return out


def digest(modules: Sequence[str] = GENERATORS) -> str:
    """A SHA-256 over every case of ``modules``: names, commands, expectations and file bytes."""
    h = hashlib.sha256()
    for name in modules:
        for c in importlib.import_module(f"{__package__}.{name}").cases():
            h.update(repr((c.name, c.argv, c.expected, c.fsize, c.reference, c.outputs, c.result)).encode())
            for rel in sorted(c.files):
                v = c.files[rel]
                h.update(rel.encode() + (v if isinstance(v, bytes) else repr(v).encode()))
    return h.hexdigest()
