"""The fast fault subset (tagged ``fast``): runs in the default test run and fails on any bad outcome.

Each case runs the real CLI in a subprocess (tests/faults/runner.py); the failure
message lists every bad case with its generator, seed, command, outcome class
and the tail of its stderr, so that a failure says what to fix.
"""

from __future__ import annotations

import pytest

from .registry import all_cases, references
from .runner import BAD, run_all, table


def _check(full: bool) -> None:
    cases = all_cases(full=full)
    outcomes = run_all(cases, references())
    bad = [o for o in outcomes if o.klass in BAD]
    if bad:
        lines = "\n".join(f"- {o.describe()}" for o in bad)
        pytest.fail(f"{len(bad)} of {len(cases)} fault cases ended badly:\n{lines}\n\n{table(outcomes)}", pytrace=False)


def test_fast_fault_subset() -> None:
    _check(full=False)
