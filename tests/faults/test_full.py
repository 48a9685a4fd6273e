"""The full fault sweep (several hundred cases, minutes): ``pytest -m faults_full tests/faults``."""

from __future__ import annotations

import pytest

from .test_fast import _check


@pytest.mark.faults_full
def test_full_fault_sweep() -> None:
    _check(full=True)
