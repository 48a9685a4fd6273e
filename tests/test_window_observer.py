"""The windowed and resetting POs of the audit ([audit] window_s / reset): numpy reference, analytic, the PC's."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

import pocli
from pocli.controller import PCVariant, run
from pocli.errors import NetworkFileError
from pocli.network import Network
from pocli.recording import Recording, Signal

DT = 1e-3


def _recording(t: np.ndarray, **cols: np.ndarray) -> Recording:
    t_ns = np.rint(t * 1e9).astype(np.int64)
    return Recording("test", {k: Signal(k, t_ns, np.asarray(v, dtype=np.float64)) for k, v in cols.items()})


def _net(audit: str = "", block: str = "") -> Network:
    text = (
        f"[audit]\n{audit}\n"
        f'[[block]]\nname = "ve"\n{block}\n[[block.port]]\nforce = "f"\nvelocity = "v"\ndirection = "into"\n'
    )
    return Network.from_dict(tomllib.loads(text))


def _reference(p: np.ndarray, dt: np.ndarray, w: float) -> np.ndarray:
    """E_W(n) = sum over t_n - W < t_k <= t_n of p dt, term by term (t = the integrated time)."""
    time = np.cumsum(dt)
    out = np.empty_like(p)
    for n in range(p.size):
        inside = (time[: n + 1] > time[n] - w) & (time[: n + 1] <= time[n])
        out[n] = float(np.sum(p[: n + 1][inside] * dt[: n + 1][inside]))
    return out


@settings(max_examples=60, deadline=None)
@given(
    st.integers(2, 150),
    st.integers(0, 2**31 - 1),
    st.floats(0.2e-3, 60e-3),
)
def test_windowed_po_matches_a_numpy_reference(n: int, seed: int, w: float) -> None:
    rng = np.random.default_rng(seed)
    t = np.concatenate(([0.0], np.cumsum(rng.uniform(0.5e-3, 1.5e-3, n - 1))))  # random steps, no gap
    f = rng.standard_normal(n)
    v = rng.standard_normal(n)
    result = pocli.audit(_recording(t, f=f, v=v), _net(f"window_s = {w!r}"))
    dt = result.observation.clock.dt_s
    ew = result.observation.window_energy["ve"]
    ref = _reference(f * v, dt, w)
    scale = float(np.sum(np.abs(f * v) * dt))
    assert np.max(np.abs(ew - ref)) <= 1e-12 * scale
    fig = result.block("ve")
    assert fig.window is not None
    assert fig.window.energy_min_J == pytest.approx(float(ref.min()), abs=1e-12 * scale)


def test_a_passive_spring_reads_active_over_a_quarter_period_window() -> None:
    # f = K x, v = dx/dt: E(t) = K x^2 / 2 (>= 0, passive), but over the window of a quarter period that ends
    # when x returns to 0 the spring gave back everything: min E_W = -K A^2 / 2 (to the rectangle rule's O(dt)).
    k, amp, freq = 500.0, 0.02, 1.0
    t = np.arange(0.0, 2.0, DT)
    x = amp * np.sin(2 * np.pi * freq * t)
    v = amp * 2 * np.pi * freq * np.cos(2 * np.pi * freq * t)
    result = pocli.audit(_recording(t, f=k * x, v=v), _net("window_s = 0.25"))
    fig = result.block("ve")
    assert fig.verdict == "passive"
    assert fig.window is not None
    assert fig.window.energy_min_J == pytest.approx(-k * amp**2 / 2, rel=2e-2)
    assert fig.window.verdict == "active"
    assert fig.window.resets == 0
    doc = json.loads(result.to_json())["blocks"][0]
    assert doc["window_s"] == 0.25
    assert doc["window_verdict"] == "active"
    assert doc["window_energy_min_J"] == fig.window.energy_min_J


@pytest.mark.parametrize("window", [None, 0.05])
def test_windowed_and_resetting_po_is_the_pcs(window: float | None) -> None:
    # A PC that never acts (v_min above every speed) leaves its PO alone: its energy_J is the windowed and
    # resetting PO of the same definitions, which the audit must reproduce sample by sample.
    rng = np.random.default_rng(7)
    n = 3000
    t = np.arange(n) * DT
    f = rng.standard_normal(n) * (np.sin(2 * np.pi * 2 * t) > 0)  # half the time in free motion (f = 0)
    v = rng.standard_normal(n)
    audit = 'reset = "free_motion"\nf_free = 0.5\nt_free = 0.02' + (f"\nwindow_s = {window}" if window else "")
    result = pocli.audit(_recording(t, f=f, v=v), _net(audit))
    kw = {"window_s": window} if window else {}
    pc = PCVariant(v_min=1e30, reset="free_motion", f_free=0.5, t_free=0.02, **kw)
    trace = run(pc, f, v, result.observation.clock.dt_s, engine="python")
    assert_allclose(result.observation.window_energy["ve"], trace.energy_J, rtol=0, atol=1e-12)
    fig = result.block("ve")
    assert fig.window is not None
    assert fig.window.resets == 6  # one quiet half-period of the 2 Hz gate in each of the 6 periods
    assert fig.window.energy_min_J == pytest.approx(float(trace.energy_J.min()), abs=1e-12)


def test_a_blocks_own_window_replaces_the_audits() -> None:
    t = np.arange(0.0, 1.0, DT)
    f = np.ones_like(t)
    v = -np.ones_like(t)  # constant power -1 W: E_W = -W at its lowest
    result = pocli.audit(_recording(t, f=f, v=v), _net("window_s = 0.5", "window_s = 0.1"))
    fig = result.block("ve")
    assert fig.window is not None and fig.window.window.window_s == 0.1
    assert fig.window.energy_min_J == pytest.approx(-0.1, rel=1e-9)


def test_no_window_means_no_window_figures() -> None:
    t = np.arange(0.0, 0.1, DT)
    result = pocli.audit(_recording(t, f=np.ones_like(t), v=np.ones_like(t)), _net())
    assert result.block("ve").window is None
    assert "window_s" not in json.loads(result.to_json())["blocks"][0]


@pytest.mark.parametrize(
    ("audit", "message"),
    [
        ("window_s = 0", r"\[audit\] window_s must be > 0"),
        ("window_s = true", r"\[audit\] window_s must be a finite number"),
        ('reset = "always"', r'reset = \'always\'; use "free_motion"'),
        ('reset = "free_motion"\nf_free = 1.0', r'reset = "free_motion" needs f_free \(N\) and t_free \(s\)'),
        ("f_free = 1.0\nt_free = 0.1\nwindow_s = 1.0", r"f_free and t_free apply to reset = \"free_motion\" only"),
        ("f_free = 1.0\nt_free = 0.1", r"f_free and t_free apply"),
    ],
)
def test_bad_window_settings_are_refused(audit: str, message: str) -> None:
    with pytest.raises(NetworkFileError, match=message):
        _net(audit)


def test_a_block_window_key_is_checked_too() -> None:
    with pytest.raises(NetworkFileError, match=r"block 've' window_s must be > 0"):
        _net(block="window_s = -1.0")


def test_energy_frame_has_the_windowed_po() -> None:
    t = np.arange(0.0, 0.2, DT)
    result = pocli.audit(_recording(t, f=np.ones_like(t), v=np.ones_like(t)), _net("window_s = 0.01"))
    frame = result.energy_frame()
    assert frame["window:ve"].iloc[-1] == pytest.approx(0.01, rel=1e-9)  # 10 samples of 1 W * 1 ms


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.5e-3, 30e-3))
def test_window_only_is_the_pcs_window_on_random_steps(seed: int, w: float) -> None:
    # Random steps: the window's start by a sorted search equals the PC kernel's _window_start walk.
    rng = np.random.default_rng(seed)
    n = 120
    t = np.concatenate(([0.0], np.cumsum(rng.uniform(0.5e-3, 1.5e-3, n - 1))))
    f = rng.standard_normal(n)
    v = rng.standard_normal(n)
    result = pocli.audit(_recording(t, f=f, v=v), _net(f"window_s = {w!r}"))
    trace = run(PCVariant(v_min=1e30, window_s=w), f, v, result.observation.clock.dt_s, engine="python")
    assert_allclose(result.observation.window_energy["ve"], trace.energy_J, rtol=0, atol=1e-12)
