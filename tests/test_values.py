"""Configured numbers: finite, not booleans, bounded where asked."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from pocli._values import finite_number, is_finite_number
from pocli.errors import UsageError


@pytest.mark.parametrize("bad", [True, False, math.nan, math.inf, -math.inf, "1", None, [1]])
def test_booleans_non_finite_and_non_numbers_are_refused(bad: object) -> None:
    assert not is_finite_number(bad)
    with pytest.raises(UsageError, match=r"^net.toml: tol must be a finite number, not "):
        finite_number(bad, "net.toml: tol", UsageError)


@given(st.floats(allow_nan=False, allow_infinity=False) | st.integers(-(10**12), 10**12))
def test_every_finite_number_passes_unchanged(x: float) -> None:
    assert finite_number(x, "x", UsageError) == float(x)


def test_bounds_are_inclusive_and_positive_is_strict() -> None:
    assert finite_number(0, "x", UsageError, minimum=0) == 0.0
    with pytest.raises(UsageError, match=r"x must be >= 0, not -1e-09"):
        finite_number(-1e-9, "x", UsageError, minimum=0)
    with pytest.raises(UsageError, match=r"x must be > 0, not 0"):
        finite_number(0, "x", UsageError, positive=True)
    with pytest.raises(UsageError, match=r"x must be <= 1, not 1.5"):
        finite_number(1.5, "x", UsageError, maximum=1)
