"""Every fault case, by generator class; the fast subset is the cases tagged ``fast``."""

from __future__ import annotations

import importlib

from .cases import Case
from .common import references

__all__ = ["GENERATORS", "all_cases", "references"]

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
