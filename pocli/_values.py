"""One rule for configured numbers: finite, not a boolean, optionally bounded.

TOML and JSON both let ``true`` stand where a number is expected, and Python's
``bool`` is an ``int``; ``nan`` and ``inf`` are valid TOML floats. A configured
tolerance, scale, budget, threshold or limit that is any of these would turn a
verdict silently, so every loader checks its numbers here.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

__all__ = ["finite_number", "is_finite_number"]


def is_finite_number(value: Any) -> bool:
    """Whether ``value`` is an int or float (not a bool) with a finite value."""
    return not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(float(value))


def finite_number(
    value: Any,
    what: str,
    error: Callable[[str], Exception],
    *,
    minimum: float | None = None,
    positive: bool = False,
    maximum: float | None = None,
) -> float:
    """``value`` as a float, or ``error`` raised with one sentence naming ``what``.

    ``what`` names the setting and where it stands (``"net.toml: [audit] tol_abs_J"``).
    ``minimum``/``maximum`` are inclusive bounds; ``positive`` asks for ``> 0``.
    """
    if not is_finite_number(value):
        raise error(f"{what} must be a finite number, not {value!r}")
    x = float(value)
    if positive and not x > 0:
        raise error(f"{what} must be > 0, not {value!r}")
    if minimum is not None and x < minimum:
        raise error(f"{what} must be >= {minimum:g}, not {value!r}")
    if maximum is not None and x > maximum:
        raise error(f"{what} must be <= {maximum:g}, not {value!r}")
    return x
