"""Property tests of the CSV reader and the network TOML loader (hypothesis, derandomized).

- Arbitrary bytes or CSV-like text as a ``.csv`` file: :func:`pocli.io.read`
  returns a :class:`~pocli.recording.Recording` or raises a ``PocliError``,
  nothing else (no ``KeyError``, ``IndexError``, ``UnicodeDecodeError`` ...).
- A CSV of finite float64 columns written with 17 significant digits and an
  integer ns time column reads back bit for bit.
- Arbitrary text as a network file, and arbitrary tables built from the network
  vocabulary, load (and bind to a clean run) as a Network or raise a
  ``PocliError``.
"""

from __future__ import annotations

import functools
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pocli.errors import PocliError
from pocli.io import read
from pocli.network import Network
from pocli.recording import Recording

from . import base

SETTINGS = settings(
    max_examples=80, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow], database=None
)


def _read_bytes(data: bytes, name: str = "run.csv") -> Recording | None:
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / name
        p.write_bytes(data)
        try:
            return read(p)
        except PocliError:
            return None


CSV_ALPHABET = "0123456789,.;\t\n\r -+eEnaifINF\"'xtv_s#\x00\xff\u00e9"
csv_text = st.text(alphabet=CSV_ALPHABET, max_size=300)
csv_lines = st.lists(
    st.lists(st.one_of(st.floats(allow_nan=True), st.integers(), st.text(max_size=4)), min_size=1, max_size=4),
    min_size=1,
    max_size=12,
).map(lambda rows: "t,a,b,c\n" + "\n".join(",".join(str(c) for c in r) for r in rows) + "\n")


# A numpy RuntimeWarning inside a reader (an invalid cast of inf or 1e300 to int64 ns) is a silently wrong
# number, so it fails these properties.
@pytest.mark.filterwarnings("error::RuntimeWarning")
@SETTINGS
@given(st.binary(max_size=400))
def test_csv_reader_bytes(data: bytes) -> None:
    rec = _read_bytes(data)
    assert rec is None or isinstance(rec, Recording)


@pytest.mark.filterwarnings("error::RuntimeWarning")
@SETTINGS
@given(st.one_of(csv_text, csv_lines))
def test_csv_reader_text(text: str) -> None:
    rec = _read_bytes(text.encode("utf-8", "surrogatepass"))
    assert rec is None or isinstance(rec, Recording)


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@SETTINGS
@given(
    st.integers(min_value=3, max_value=40).flatmap(
        lambda n: st.tuples(
            st.lists(st.integers(min_value=1, max_value=10**9), min_size=n, max_size=n),
            st.lists(finite, min_size=n, max_size=n),
            st.lists(finite, min_size=n, max_size=n),
        )
    ),
    st.integers(min_value=0, max_value=2**62),
)
def test_csv_numbers_round_trip(columns: tuple[list[int], list[float], list[float]], t0: int) -> None:
    steps, a, b = columns
    t = t0 + np.cumsum(np.asarray(steps, dtype=np.int64))
    rows = ["t_ns,a,b"] + [f"{t[i]},{a[i]!r},{b[i]!r}" for i in range(len(a))]
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "run.csv"
        p.write_text("\n".join(rows) + "\n", encoding="utf-8")
        rec = read(p)
    for name, want in (("a", a), ("b", b)):
        sig = rec.signals[name]
        np.testing.assert_array_equal(sig.t_ns, t)
        np.testing.assert_array_equal(sig.values, np.asarray(want, dtype=np.float64))


@functools.cache
def _clean_recording() -> Recording:
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "run.csv"
        p.write_text(base.csv_text(), encoding="utf-8")
        return read(p)


def _load(text: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "net.toml"
        p.write_text(text, encoding="utf-8")
        try:
            net = Network.from_toml(p)
            net.bind(_clean_recording())
        except PocliError:
            return


TOML_ALPHABET = "[]{}=\"'.,#\n abcdefklmnoprstuvwxyz0123456789_-+"
toml_text = st.text(alphabet=TOML_ALPHABET, max_size=300)


@SETTINGS
@given(st.one_of(toml_text, st.sampled_from([base.CSV_NETWORK]).map(lambda s: s.replace("into", "out"))))
def test_network_loader_text(text: str) -> None:
    _load(text)


KEYS = (
    "name",
    "kind",
    "port",
    "force",
    "velocity",
    "direction",
    "position",
    "controls",
    "beta",
    "from",
    "derive",
    "scale",
    "columns",
    "unit",
    "between",
    "tol_abs_J",
    "tol_rel",
    "clock",
    "time_unit",
    "units",
)
NAMES = ("v", "fa", "fb", "t", "damper", "pump", "into", "out", "scale", "velocity", "other", "device", "a.b", "")
scalar = st.one_of(
    st.sampled_from(NAMES),
    st.booleans(),
    st.integers(-3, 3),
    st.floats(allow_nan=True, allow_infinity=True),
)
value: Any = st.recursive(
    scalar,
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.sampled_from(KEYS), inner, max_size=4)),
    max_leaves=12,
)
port = st.fixed_dictionaries(
    {
        "force": st.sampled_from(("fa", "fb", "v", "x")),
        "velocity": st.sampled_from(("v", "fa")),
        "direction": st.sampled_from(("into", "out", "up")),
    },
    optional={"name": st.sampled_from(("p", "q", "1")), "position": value},
)
block = st.fixed_dictionaries(
    {"name": st.sampled_from(("damper", "pump", "pc", "9x")), "port": st.lists(port, min_size=0, max_size=2)},
    optional={
        "kind": st.sampled_from(("other", "device", "passivity_controller", "nope")),
        "beta": scalar,
        "controls": value,
    },
)
network = st.fixed_dictionaries(
    {"block": st.lists(block, min_size=0, max_size=3)},
    optional={
        "signals": st.dictionaries(st.sampled_from(("a", "b", "v", "fa2")), value, max_size=3),
        "audit": st.dictionaries(st.sampled_from(("tol_abs_J", "tol_rel", "tol_residual_rel", "clock")), scalar),
        "connection": st.lists(st.fixed_dictionaries({"between": value}), max_size=2),
        "recording": st.dictionaries(st.sampled_from(("time_column", "time_unit", "units")), value, max_size=2),
    },
)


@SETTINGS
@given(network)
def test_network_loader_tables(data: dict[str, Any]) -> None:
    try:
        net = Network.from_dict(data, source="prop.toml")
        net.bind(_clean_recording())
    except PocliError:
        return


def test_round_trip_examples_are_exact() -> None:
    """The numbers the round trip uses are the ones a float64 can hold (a guard on the property itself)."""
    for x in (0.1, 1e-308, 5e-324, -0.0, 1.7976931348623157e308):
        assert float(repr(x)) == x or math.isnan(x)
