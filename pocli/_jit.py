"""Optional numba compilation of pocli's sequential loops.

A loop that numpy cannot vectorise (the PC recursion, the zig-zag of active
intervals) is written once as plain Python over arrays. :func:`compiled` returns
its numba version (``cache=True``: compiled once per install, then loaded) when
numba is installed, else the Python function itself, which stays the reference
the tests compare against. numba is imported only on the first call.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

__all__ = ["compiled"]

_CACHE: dict[Callable[..., Any], Callable[..., Any]] = {}


def compiled(fn: F) -> F:
    """numba.njit(cache=True)(fn) if numba is installed (and POCLI_NO_JIT is unset), else ``fn``."""
    if fn in _CACHE:
        return _CACHE[fn]  # type: ignore[return-value]
    out: Callable[..., Any] = fn
    if not os.environ.get("POCLI_NO_JIT"):
        try:
            import numba
        except ImportError:
            pass
        else:
            out = numba.njit(cache=True, nogil=True)(fn)
    _CACHE[fn] = out
    return out  # type: ignore[return-value]
