"""Properties of D = E - (S - S0) + E0 with a storage signal (no model needed)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import pocli
from pocli.network import Network

N = 64
finite = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)
nonneg = st.floats(0.0, 5.0, allow_nan=False, allow_infinity=False)
# A lossless power the storage signal can hold: s0 + 1e-3 * p must differ from s0 (|s0| <= 50), else the
# recorded storage does not move and the block did hand out that energy as far as the log shows (found by
# hypothesis: p = -1.2e-38 for 63 samples, S stays 1.0, D = -7.4e-40 J, verdict marginal).
storable = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False).filter(lambda x: x == 0.0 or abs(x) >= 1e-6)


def _audit(p_total: np.ndarray, s: np.ndarray, extra: dict | None = None) -> pocli.AuditResult:
    t_ns = np.arange(N, dtype=np.int64) * 1_000_000  # 1 kHz
    rec = pocli.Recording(
        "prop",
        {
            "f": pocli.Signal("f", t_ns, p_total, "N"),
            "v": pocli.Signal("v", t_ns, np.ones(N), "m/s"),
            "S": pocli.Signal("S", t_ns, s, "J"),
        },
    )
    block = {"name": "b", "storage": "S", "port": [{"force": "f", "velocity": "v", "direction": "into"}]}
    block.update(extra or {})
    if block["storage"] is None:
        del block["storage"]
    return pocli.audit(rec, Network.from_dict({"block": [block]}))


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, N, elements=storable), arrays(np.float64, N, elements=nonneg), finite)
def test_a_lossless_part_cancels_and_d_is_the_dissipation(p_c: np.ndarray, p_d: np.ndarray, s0: float) -> None:
    dt = 1e-3
    p_c[0] = 0.0
    s = s0 + np.cumsum(p_c) * dt  # the storage the lossless power fills, sample for sample
    res = _audit(p_c + p_d, s)
    d = res.observation.block_dissipated["b"]
    scale = max(1.0, float(np.sum(np.abs(p_c) + p_d)) * dt)
    np.testing.assert_allclose(d, np.cumsum(p_d) * dt, rtol=0, atol=1e-9 * scale)
    fig = res.block("b")
    assert fig.verdict == "passive" and fig.active_intervals == []
    assert fig.storage is not None and fig.storage.storage_start_J == s[0]
    # the raw PO's figures are those of a block without a storage
    raw = _audit(p_c + p_d, s, {"storage": None}).block("b")
    assert raw.storage is None and fig.storage.raw_verdict == raw.verdict
    assert (fig.energy_min_J, fig.energy_final_J, fig.flow_J) == (raw.energy_min_J, raw.energy_final_J, raw.flow_J)


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, N, elements=finite), arrays(np.float64, N, elements=finite), finite, nonneg)
def test_only_s_minus_s0_matters_and_e0_is_an_offset(p: np.ndarray, s: np.ndarray, shift: float, e0: float) -> None:
    a = _audit(p, s).block("b")
    b = _audit(p, s + shift, {"initial_energy_J": e0}).block("b")
    assert a.storage is not None and b.storage is not None
    assert abs(b.storage.dissipated_min_J - (a.storage.dissipated_min_J + e0)) <= 1e-9 * (1 + abs(e0) + abs(shift))
    assert abs(b.generated_max_J - a.generated_max_J) <= 1e-9 * (1 + abs(shift) + float(np.abs(s).max()))
    assert len(b.active_intervals) == len(a.active_intervals)
