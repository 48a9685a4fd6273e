"""Coulomb compensation or negative damping: the better fit wins, also on a quantised velocity."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import pocli
from pocli.network import Network
from pocli.recording import Recording, Signal

from .conftest import one_port

LOGS = Path(__file__).parent.parent / "sample_logs"
DT = 1e-3


def _audit(t: np.ndarray, v: np.ndarray, f: np.ndarray) -> list[str]:
    t_ns = np.rint(t * 1e9).astype(np.int64)
    rec = Recording("test", {"v": Signal("v", t_ns, v), "f": Signal("f", t_ns, f)})
    net = Network.from_dict(tomllib.loads(one_port("w", "f", "v", direction="out")))
    return [f.code for f in pocli.audit(rec, net).findings if f.block == "w"]


def _sample_velocity() -> tuple[np.ndarray, np.ndarray]:
    import csv

    with (LOGS / "excalibur-contact-nopc.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t"]) for r in rows])
    v = np.array([float(r["v_m_s"]) for r in rows])
    return t, v


def test_the_sample_logs_velocity_is_quantised_to_seven_levels() -> None:
    _, v = _sample_velocity()
    assert np.unique(v).size == 7  # the case of the false positive: -0.3 ... 0.3 in steps of 0.1


def test_a_negative_damper_on_the_quantised_sample_velocity_reads_negative_damping() -> None:
    t, v = _sample_velocity()
    codes = _audit(t, v, 50.0 * v)  # pushes along the motion: power into the block -50 v^2
    assert "negative_damping" in codes
    assert "friction_compensation_signature" not in codes


def test_a_coulomb_compensator_on_the_quantised_sample_velocity_still_reads_friction() -> None:
    t, v = _sample_velocity()
    codes = _audit(t, v, 3.0 * np.sign(v))
    assert "friction_compensation_signature" in codes
    assert "negative_damping" not in codes


def test_the_friction_finding_reports_both_fits() -> None:
    t, v = _sample_velocity()
    t_ns = np.rint(t * 1e9).astype(np.int64)
    rec = Recording("test", {"v": Signal("v", t_ns, v), "f": Signal("f", t_ns, 3.0 * np.sign(v))})
    net = Network.from_dict(tomllib.loads(one_port("w", "f", "v", direction="out")))
    (fc,) = [f for f in pocli.audit(rec, net).findings if f.code == "friction_compensation_signature"]
    assert fc.evidence["r2"] == pytest.approx(1.0)
    # speeds 0.1, 0.2, 0.3: a line through the origin fits a square wave with R^2 (sum|v|)^2 / (n sum v^2)
    moving = v != 0
    speed = np.abs(v[moving])
    assert fc.evidence["r2_viscous"] == pytest.approx(speed.sum() ** 2 / (speed.size * np.dot(speed, speed)))
    assert fc.evidence["speed_levels"] == 3


def test_a_velocity_with_one_speed_level_cannot_tell_the_laws_apart_and_claims_no_friction() -> None:
    # v = +-0.1 only: A sgn(v) and (A/0.1) v are the same series, so the tie goes to the viscous law.
    t = np.arange(0.0, 4.0, DT)
    v = 0.1 * np.sign(np.sin(2 * np.pi * t))
    assert "friction_compensation_signature" not in _audit(t, v, 3.0 * np.sign(v))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    coulomb=st.booleans(),
    b=st.floats(5.0, 200.0),
    amp=st.floats(0.5, 10.0),
    levels=st.integers(2, 60),
    noise=st.floats(0.0, 0.03),
    freq=st.floats(0.3, 2.0),
    seed=st.integers(0, 2**16),
)
def test_the_law_that_made_the_data_wins(
    coulomb: bool, b: float, amp: float, levels: int, noise: float, freq: float, seed: int
) -> None:
    t = np.arange(0.0, 3.0 / freq, DT)
    vmax = 0.05 * 2 * np.pi * freq
    q = vmax / levels
    v = q * np.round(vmax * np.cos(2 * np.pi * freq * t) / q)  # quantised to `levels` speeds each way
    rng = np.random.default_rng(seed)
    if coulomb:
        f = amp * np.sign(v) + noise * amp * rng.standard_normal(t.size)
    else:
        f = b * v + noise * b * vmax * rng.standard_normal(t.size)
    codes = _audit(t, v, f)
    if coulomb:
        assert "friction_compensation_signature" in codes
        assert "negative_damping" not in codes
    else:
        assert "negative_damping" in codes
        assert "friction_compensation_signature" not in codes
