"""A connection whose ends log copies of one signal under different names gets the sign check too."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

import pocli
from pocli.findings import SIGNAL_MATCH_RTOL, Finding
from pocli.network import Network
from pocli.recording import Recording, Signal

from .conftest import one_port

DT = 1e-3


def _run(cols: dict[str, np.ndarray], a: tuple[str, str, str], b: tuple[str, str, str]) -> pocli.AuditResult:
    t = np.arange(next(iter(cols.values())).size) * DT
    t_ns = np.rint(t * 1e9).astype(np.int64)
    rec = Recording("test", {k: Signal(k, t_ns, np.asarray(v, dtype=np.float64)) for k, v in cols.items()})
    text = one_port("damper", a[0], a[1], direction=a[2]) + one_port("device", b[0], b[1], direction=b[2])
    text += '[[connection]]\nbetween = ["damper.p1", "device.p1"]\n'
    return pocli.audit(rec, Network.from_dict(tomllib.loads(text)))


def _signals() -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, 2.0, DT)
    v = 0.1 * np.cos(2 * np.pi * t)
    return 20.0 * v, v  # a damper: f = 20 v into it


def _codes(result: pocli.AuditResult) -> dict[str, Finding]:
    return {f.code: f for f in result.findings}


@pytest.mark.parametrize("rounding", [None, np.float32])
def test_a_flipped_direction_on_copied_signals_gets_connection_sign(rounding: type | None) -> None:
    f, v = _signals()
    f2, v2 = (f, v) if rounding is None else (f.astype(rounding).astype(float), v.astype(rounding).astype(float))
    # Both ends "into": each side counts f*v as power into itself, so the energies add instead of cancelling.
    result = _run({"f_a": f, "v_a": v, "f_b": f2, "v_b": v2}, ("f_a", "v_a", "into"), ("f_b", "v_b", "into"))
    found = _codes(result).get("connection_sign")
    assert found is not None and found.block == "damper.p1~device.p1"
    assert found.evidence["shared_signals"] is False
    e = result.observation.port_energy["damper.p1"]
    assert found.evidence["sum_max_abs_J"] == pytest.approx(2 * float(np.max(np.abs(e))), rel=1e-5)


def test_copied_signals_with_the_directions_right_give_no_connection_sign() -> None:
    f, v = _signals()
    f2, v2 = f.astype(np.float32).astype(float), v.astype(np.float32).astype(float)
    result = _run({"f_a": f, "v_a": v, "f_b": f2, "v_b": v2}, ("f_a", "v_a", "into"), ("f_b", "v_b", "out"))
    assert "connection_sign" not in _codes(result)
    assert result.block("damper").verdict == "passive"


def test_a_delayed_copy_is_a_different_signal_and_gets_no_connection_sign() -> None:
    f, v = _signals()
    f2, v2 = np.roll(f, 1), np.roll(v, 1)  # one sample late: differs by ~2 pi f dt of the peak
    assert np.max(np.abs(v2 - v)) > 100 * SIGNAL_MATCH_RTOL * np.max(np.abs(v))
    for direction in ("out", "into"):
        result = _run({"f_a": f, "v_a": v, "f_b": f2, "v_b": v2}, ("f_a", "v_a", "into"), ("f_b", "v_b", direction))
        assert "connection_sign" not in _codes(result)
        assert [lk.name for lk in result.observation.links] == ["damper.p1~device.p1"]


def test_a_copy_just_outside_the_tolerance_is_not_matched_and_just_inside_is() -> None:
    f, v = _signals()
    peak = float(np.max(np.abs(v)))
    for factor, matched in ((0.5, True), (2.0, False)):
        v2 = v.copy()
        v2[700] += factor * SIGNAL_MATCH_RTOL * peak
        result = _run({"f_a": f, "v_a": v, "v_b": v2}, ("f_a", "v_a", "into"), ("f_a", "v_b", "into"))
        assert ("connection_sign" in _codes(result)) is matched


def test_the_same_names_flipped_still_get_connection_sign() -> None:
    f, v = _signals()
    result = _run({"f": f, "v": v}, ("f", "v", "into"), ("f", "v", "into"))
    found = _codes(result)["connection_sign"]
    assert found.evidence["shared_signals"] is True
