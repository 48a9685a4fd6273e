"""Passivity controller kernels against the paper's guarantees (DESIGN.md §3).

Guarantees are property tests on random f2/v/dt with sign changes, exact zeros
and tiny values; analytic cases are the paper's simulation 1 (Figs. 6-7) run
open-loop, a dual admittance example and a trajectory that stops.
"""

from __future__ import annotations

import dataclasses
import math
import re
import subprocess
import sys
import tomllib
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal

from pocli import controller
from pocli.controller import Engine, PCTrace, PCVariant, kernel_is_compiled, run
from pocli.errors import UsageError

DT = 1e-3
FIELDS = (
    "fpc",
    "vpc",
    "f_out",
    "v_out",
    "alpha",
    "conductance",
    "energy_J",
    "threshold_J",
    "carried_J",
    "dissipated_po_J",
    "saturated",
    "mode",
)
ENGINES: list[Engine] = ["python", "numba"] if kernel_is_compiled() else ["python"]


# ---- strategies ------------------------------------------------------------

# Exact zeros, tiny values and sign changes. Magnitudes below ~1e-150, where
# |v|^2 dt underflows, are the overflow deadband (test_overflow_deadband).
_value = st.one_of(
    st.just(0.0),
    st.floats(1e-9, 50.0).flatmap(lambda x: st.sampled_from([x, -x])),
    st.floats(1e-9, 1e-6).flatmap(lambda x: st.sampled_from([x, -x])),
)


@st.composite
def signals(draw: st.DrawFn, dim: int | None = 1, max_n: int = 60) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(f2, v, dt): shape (n,) for dim None... (n,) when dim == 1 is drawn as 1-D."""
    n = draw(st.integers(1, max_n))
    d = dim if dim is not None else draw(st.integers(1, 3))
    size = n * d
    f2 = np.array(draw(st.lists(_value, min_size=size, max_size=size))).reshape(n, d)
    v = np.array(draw(st.lists(_value, min_size=size, max_size=size))).reshape(n, d)
    dt = np.array(draw(st.lists(st.floats(1e-5, 1e-2), min_size=n, max_size=n)))
    if d == 1 and draw(st.booleans()):
        return f2[:, 0], v[:, 0], dt
    return f2, v, dt


_causality = st.sampled_from(["series", "parallel", "hybrid"])
_beta = st.one_of(st.just(0.0), st.floats(0.01, 100.0))


@st.composite
def unlimited_variants(draw: st.DrawFn) -> PCVariant:
    causality = draw(_causality)
    beta = draw(_beta)
    z_ref = draw(st.floats(0.1, 100.0)) if causality == "hybrid" else None
    return PCVariant(causality=causality, beta=beta, z_ref=z_ref, axes=draw(st.sampled_from(["total", "per_axis"])))


@st.composite
def any_variants(draw: st.DrawFn) -> PCVariant:
    """Every option, limits and deadbands of the right causality included."""
    causality = draw(_causality)
    opt = st.one_of(st.none(), st.floats(1e-3, 50.0))
    kw: dict[str, Any] = {"causality": causality, "beta": draw(_beta)}
    if causality != "parallel":
        kw |= {"f_max": draw(opt), "alpha_max": draw(opt), "v_min": draw(st.sampled_from([0.0, 1e-3, 0.5]))}
    if causality != "series":
        kw |= {"v_max": draw(opt), "g_max": draw(opt), "f_min": draw(st.sampled_from([0.0, 1e-3, 0.5]))}
    if causality == "hybrid":
        kw["z_ref"] = draw(st.floats(0.1, 100.0))
    kw["f_max_mode"] = draw(st.sampled_from(["norm", "per_axis"]))
    kw["axes"] = draw(st.sampled_from(["total", "per_axis"]))
    if draw(st.booleans()):
        kw |= {"reset": "free_motion", "f_free": draw(st.floats(0.01, 10.0)), "t_free": draw(st.floats(0.0, 0.05))}
    kw["window_s"] = draw(st.one_of(st.none(), st.floats(1e-4, 0.1)))
    return PCVariant(**kw)


def _per_po(trace: PCTrace, x: np.ndarray) -> np.ndarray:
    """Power per PO: total over axes, or per axis, as trace.energy_J is shaped."""
    if x.ndim == 1 or x.shape == trace.energy_J.shape:
        return x
    total: np.ndarray = x.sum(axis=1)
    return total


def _energy(trace: PCTrace, power: np.ndarray, dt: np.ndarray) -> np.ndarray:
    p = _per_po(trace, power)
    energy: np.ndarray = np.cumsum(p * (dt if p.ndim == 1 else dt[:, None]), axis=0)
    return energy


def _controlled_energy(trace: PCTrace, dt: np.ndarray) -> np.ndarray:
    """sum f1·v1 dt at every n, computed here from the outputs (eqs. 18-19, 22)."""
    return _energy(trace, trace.f_out * trace.v_out, dt)


def _tolerance(trace: PCTrace, f2: np.ndarray, v: np.ndarray, dt: np.ndarray) -> np.ndarray:
    scale = _energy(trace, np.abs(f2 * v), dt) + _energy(trace, np.abs(trace.f_out * trace.v_out), dt)
    tol: np.ndarray = 1e-9 * (1e-12 + scale + np.abs(trace.threshold_J))
    return tol


# ---- guarantees (property tests) ---------------------------------------------


@settings(max_examples=300, deadline=None)
@given(unlimited_variants(), signals(dim=None))
def test_without_limits_controlled_port_stays_above_threshold(
    variant: PCVariant, sig: tuple[np.ndarray, np.ndarray, np.ndarray]
) -> None:
    f2, v, dt = sig
    trace = run(variant, f2, v, dt)
    controlled = _controlled_energy(trace, dt)
    tol = _tolerance(trace, f2, v, dt)
    assert np.all(controlled >= trace.threshold_J - tol)
    assert np.all(trace.threshold_J <= 0.0)
    assert not trace.saturated.any()
    assert np.all(trace.carried_J <= tol)  # only rounding is ever left over


@settings(max_examples=300, deadline=None)
@given(any_variants(), signals(dim=None))
def test_with_limits_gains_are_nonnegative_and_forces_bounded(
    variant: PCVariant, sig: tuple[np.ndarray, np.ndarray, np.ndarray]
) -> None:
    f2, v, dt = sig
    trace = run(variant, f2, v, dt)
    assert np.all(trace.alpha >= 0.0)
    assert np.all(trace.conductance >= 0.0)
    assert np.all(trace.dissipated_J >= 0.0)
    assert np.all(trace.carried_J >= 0.0)
    if variant.f_max is not None:
        assert np.all(np.abs(trace.fpc) <= variant.f_max)
        if trace.fpc.ndim == 2 and variant.f_max_mode == "norm":
            assert np.all(np.linalg.norm(trace.fpc, axis=1) <= variant.f_max * (1 + 1e-12))
    if variant.alpha_max is not None:
        assert np.all(trace.alpha <= variant.alpha_max)
    if variant.v_max is not None:
        assert np.all(np.abs(trace.vpc) <= variant.v_max)
    if variant.g_max is not None:
        assert np.all(trace.conductance <= variant.g_max)
    # Where a limit held the PC back, the energy is carried, not lost (Sec. III).
    if variant.window_s is None and variant.reset == "none":
        controlled = _controlled_energy(trace, dt)
        tol = _tolerance(trace, f2, v, dt)
        assert np.all(controlled + trace.carried_J >= trace.threshold_J - tol)


@settings(max_examples=200, deadline=None)
@given(any_variants(), signals(dim=None, max_n=40))
def test_batch_kernel_equals_step_api_sample_for_sample(
    variant: PCVariant, sig: tuple[np.ndarray, np.ndarray, np.ndarray]
) -> None:
    f2, v, dt = sig
    dim = 1 if f2.ndim == 1 else f2.shape[1]
    batch = {engine: run(variant, f2, v, dt, engine=engine) for engine in ENGINES}
    state = variant.initial_state(dim)
    for k in range(len(dt)):
        state, out = variant.step(state, f2[k], v[k], float(dt[k]))
        for name in FIELDS:
            name = "dissipated_J" if name == "dissipated_po_J" else name  # the step reports the total
            for trace in batch.values():
                assert_array_equal(getattr(out, name), getattr(trace, name)[k], err_msg=f"{name} at {k}")
    for trace in batch.values():
        assert_array_equal(trace.final_state.control_J, state.control_J)
        assert_array_equal(trace.final_state.credit_J, state.credit_J)


def _bits(x: Any) -> Any:
    """x as its exact bit pattern (so that -0.0 differs from 0.0), for floats; else x."""
    return np.float64(x).view(np.int64).item() if isinstance(x, float) else x


@settings(max_examples=300, deadline=None)
@given(any_variants(), signals(dim=1, max_n=40))
def test_scalar_step_equals_the_batch_kernel_bit_for_bit(
    variant: PCVariant, sig: tuple[np.ndarray, np.ndarray, np.ndarray]
) -> None:
    f2, v, dt = (x.reshape(-1) for x in sig)
    batch = {engine: run(variant, f2, v, dt, engine=engine) for engine in ENGINES}
    state = variant.initial_state()
    for k in range(len(dt)):
        # Python floats: the scalar path (a windowed variant takes the batch path).
        state, out = variant.step(state, f2[k].item(), v[k].item(), dt[k].item())
        for name in FIELDS:
            name = "dissipated_J" if name == "dissipated_po_J" else name
            got = getattr(out, name)
            assert type(got) is {"saturated": bool, "mode": int}.get(name, float), name
            for trace in batch.values():
                want = getattr(trace, name)[k].item()
                if variant.window_s is None:
                    assert _bits(got) == _bits(want), f"{name} at {k}: {got!r} != {want!r}"
                else:  # the batch path: equal values (0.0 == -0.0)
                    assert got == want, f"{name} at {k}: {got!r} != {want!r}"
        assert type(state.time_s) is float and type(state.quiet_s) is float
    for trace in batch.values():
        final = trace.final_state
        assert [_bits(x) for x in (*final.control_J, *final.credit_J, final.time_s, final.quiet_s)] == [
            _bits(x) for x in (*state.control_J, *state.credit_J, state.time_s, state.quiet_s)
        ]


@settings(max_examples=200, deadline=None)
@given(any_variants(), signals(dim=None, max_n=40))
def test_carried_final_is_the_last_carried_energy_bit_for_bit(
    variant: PCVariant, sig: tuple[np.ndarray, np.ndarray, np.ndarray]
) -> None:
    # replay's undissipated_J reads it instead of forming carried_J over the whole run.
    trace = run(variant, *sig)
    carried = trace.carried_J if trace.carried_J.ndim == 1 else trace.carried_J.sum(axis=1)
    assert _bits(trace.carried_final_J) == _bits(float(carried[-1]))
    assert run(variant, np.zeros(0), np.zeros(0), np.zeros(0)).carried_final_J == 0.0


def test_scalar_step_rejects_what_run_rejects() -> None:
    pc = PCVariant.from_spec("hybrid:beta=35,f_max=20,v_max=0.05")
    s0 = pc.initial_state()
    with pytest.raises(UsageError, match="f2 and v must be finite"):
        pc.step(s0, math.nan, 0.1, DT)
    with pytest.raises(UsageError, match="f2 and v must be finite"):
        pc.step(s0, 1.0, math.inf, DT)
    with pytest.raises(UsageError, match=r"dt must be > 0 and finite"):
        pc.step(s0, 1.0, 0.1, 0.0)
    with pytest.raises(UsageError, match=r"dt must be > 0 and finite"):
        pc.step(s0, 1.0, 0.1, math.inf)
    with pytest.raises(UsageError, match=r"must have 2 component\(s\)"):
        pc.step(pc.initial_state(2), 1.0, 0.1, DT)


@settings(max_examples=100, deadline=None)
@given(any_variants(), signals(dim=None, max_n=40), st.integers(0, 40))
def test_a_run_in_two_pieces_equals_one_run(
    variant: PCVariant, sig: tuple[np.ndarray, np.ndarray, np.ndarray], cut: int
) -> None:
    f2, v, dt = sig
    cut = min(cut, len(dt))
    whole = run(variant, f2, v, dt)
    first = run(variant, f2[:cut], v[:cut], dt[:cut])
    second = run(variant, f2[cut:], v[cut:], dt[cut:], state=first.final_state)
    for name in FIELDS:
        assert_array_equal(np.concatenate([getattr(first, name), getattr(second, name)]), getattr(whole, name))


@settings(max_examples=200, deadline=None)
@given(any_variants(), signals(dim=1))
def test_per_axis_on_a_1d_signal_equals_total(
    variant: PCVariant, sig: tuple[np.ndarray, np.ndarray, np.ndarray]
) -> None:
    f2, v, dt = (np.ravel(a) for a in sig)
    kw = variant.to_dict() | {"name": ""}
    total = run(PCVariant.from_dict(kw | {"axes": "total"}), f2, v, dt)
    per_axis = run(PCVariant.from_dict(kw | {"axes": "per_axis"}), f2, v, dt)
    for name in FIELDS:
        assert_array_equal(getattr(per_axis, name), getattr(total, name), err_msg=name)


@settings(max_examples=100, deadline=None)
@given(any_variants(), signals(dim=3, max_n=40))
def test_per_axis_with_per_axis_limits_is_one_pc_per_axis(
    variant: PCVariant, sig: tuple[np.ndarray, np.ndarray, np.ndarray]
) -> None:
    f2, v, dt = sig
    # The free-motion detector looks at the whole force vector, so it couples axes.
    kw = variant.to_dict() | {"name": "", "axes": "per_axis", "f_max_mode": "per_axis", "reset": "none"}
    kw.pop("f_free", None)
    kw.pop("t_free", None)
    vector = run(PCVariant.from_dict(kw), f2, v, dt)
    assert_array_equal(vector.dissipated_J, vector.dissipated_po_J.sum(axis=1))
    for i in range(3):
        axis = run(PCVariant.from_dict(kw), f2[:, i], v[:, i], dt)
        for name in FIELDS:
            assert_array_equal(getattr(vector, name)[:, i], getattr(axis, name), err_msg=name)


@settings(max_examples=100, deadline=None)
@given(any_variants(), signals(dim=None))
def test_a_window_or_reset_that_never_triggers_changes_nothing(
    variant: PCVariant, sig: tuple[np.ndarray, np.ndarray, np.ndarray]
) -> None:
    f2, v, dt = sig
    kw = variant.to_dict() | {"name": "", "reset": "none", "window_s": None}
    kw.pop("f_free", None)
    kw.pop("t_free", None)
    plain = run(PCVariant.from_dict(kw), f2, v, dt)
    windowed = run(PCVariant.from_dict(kw | {"window_s": 1e9}), f2, v, dt)
    resetting = run(PCVariant.from_dict(kw | {"reset": "free_motion", "f_free": 1.0, "t_free": 1e9}), f2, v, dt)
    for name in FIELDS:
        assert_array_equal(getattr(windowed, name), getattr(plain, name), err_msg=name)
        assert_array_equal(getattr(resetting, name), getattr(plain, name), err_msg=name)


@settings(max_examples=200, deadline=None)
@given(signals(dim=1), _beta)
def test_unlimited_series_pc_is_a_lindley_recursion(
    sig: tuple[np.ndarray, np.ndarray, np.ndarray], beta: float
) -> None:
    # G(n) = C(n) - Eth(n) obeys G(n) = max(G(n-1) + q(n), 0) with q = (f2·v + beta|v|^2) dt,
    # whose closed form is S(n) - min(0, min_{k<=n} S(k)), S = cumsum(q).
    f2, v, dt = (np.ravel(a) for a in sig)
    trace = run(PCVariant(beta=beta), f2, v, dt)
    s = np.cumsum((f2 * v + beta * v * v) * dt)
    expected = s - np.minimum(0.0, np.minimum.accumulate(s))
    scale = 1e-9 * (1e-12 + np.cumsum(np.abs(f2 * v) * dt + beta * v * v * dt))
    assert np.all(np.abs(trace.controlled_energy_J - trace.threshold_J - expected) <= scale)


def _design_reference(
    f2: np.ndarray, v: np.ndarray, dt: np.ndarray, beta: float, f_max: float, alpha_max: float, v_min: float
) -> tuple[np.ndarray, np.ndarray]:
    """DESIGN.md §3 transcribed literally (1-D series PC), as an independent check."""
    n = len(dt)
    fpc = np.zeros(n)
    alpha = np.zeros(n)
    e = 0.0
    credit = 0.0
    for k in range(n):
        e += f2[k] * v[k] * dt[k] + (fpc[k - 1] * v[k - 1] * dt[k - 1] if k else 0.0)
        credit += beta * v[k] ** 2 * dt[k]
        eth = -credit
        if e < eth and abs(v[k]) > v_min:
            a = (eth - e) / (v[k] ** 2 * dt[k])
            a = min(a, alpha_max, f_max / abs(v[k]))
            alpha[k] = a
            fpc[k] = a * v[k]
    return fpc, alpha


@settings(max_examples=200, deadline=None)
@given(
    signals(dim=1),
    _beta,
    st.floats(0.05, 50.0),
    st.floats(0.5, 1e4),
    st.sampled_from([0.0, 1e-3, 0.1]),
)
def test_series_pc_matches_the_design_recursion(
    sig: tuple[np.ndarray, np.ndarray, np.ndarray], beta: float, f_max: float, alpha_max: float, v_min: float
) -> None:
    f2, v, dt = (np.ravel(a) for a in sig)
    v = np.where(np.abs(v) < 1e-6, 0.0, v)  # the literal recursion has no overflow guard
    trace = run(PCVariant(beta=beta, f_max=f_max, alpha_max=alpha_max, v_min=v_min), f2, v, dt)
    fpc, alpha = _design_reference(f2, v, dt, beta, f_max, alpha_max, v_min)
    # Compared as energies: a deficit is a small difference of two sums, so
    # its damper is only as precise as the sums' rounding, scale * 1e-16.
    scale = 1e-9 * (1e-12 + np.cumsum(np.abs(f2 * v) * dt + beta * v * v * dt + np.abs(fpc * v) * dt))
    assert np.all(np.abs(trace.fpc * v * dt - fpc * v * dt) <= scale)
    assert np.all(np.abs(trace.alpha * v * v * dt - alpha * v * v * dt) <= scale)
    assert np.all(np.abs(trace.fpc) <= f_max) and np.all(trace.alpha <= alpha_max)


# ---- the paper's simulation 1, open loop (Figs. 6-7) --------------------------


def _wall(b: float, periods: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Wall f = kx + bv for x > 0 (k = 710 N/m), probed by v = 0.1 sin(2 pi t) m/s at 1 kHz."""
    t = np.arange(0.0, float(periods), DT)
    w = 2 * np.pi
    v = 0.1 * np.sin(w * t)
    x = 0.01 - (0.1 / w) * np.cos(w * t)
    f = np.where(x > 0, 710.0 * x + b * v, 0.0)
    return x, v, f, np.full(t.shape, DT)


def test_active_wall_po_falls_after_every_bounce_without_pc() -> None:
    x, v, f, dt = _wall(-50.0)
    po = np.cumsum(f * v * dt)
    exits = np.flatnonzero((x[:-1] > 0) & (x[1:] <= 0)) + 1
    assert len(exits) == 5
    assert po.min() < 0
    assert np.all(po[exits] < 0)
    assert np.all(np.diff(po[exits]) < 0)


def test_series_pc_keeps_wall_plus_pc_passive_and_dissipates_what_the_wall_generated() -> None:
    _x, v, f, dt = _wall(-50.0)
    trace = run(PCVariant.from_spec("series"), f, v, dt)
    controlled = np.cumsum(trace.f_out * trace.v_out * dt)
    assert controlled.min() >= -1e-12
    wall_po = np.cumsum(f * v * dt)
    # Without threshold, the PC dissipates exactly the largest drop of the wall's PO below 0.
    assert_allclose(trace.dissipated_J.sum(), -wall_po.min(), rtol=1e-12)
    assert np.all(trace.alpha >= 0)
    assert trace.mode.any()


def test_passive_wall_never_triggers_the_pc() -> None:
    _x, v, f, dt = _wall(+50.0)
    trace = run(PCVariant.from_spec("series"), f, v, dt)
    assert np.cumsum(f * v * dt).min() >= 0
    assert np.all(trace.alpha == 0.0)
    assert np.all(trace.fpc == 0.0)
    assert_array_equal(trace.f_out, f)


def test_force_limit_spreads_the_same_dissipation_over_more_samples() -> None:
    _x, v, f, dt = _wall(-50.0)
    free = run(PCVariant.from_spec("series"), f, v, dt)
    limited = run(PCVariant.from_spec("series:f_max=10"), f, v, dt)
    assert np.abs(free.fpc).max() > 10
    assert np.all(np.abs(limited.fpc) <= 10.0)
    assert limited.saturated.any()
    assert (limited.mode > 0).sum() > (free.mode > 0).sum()
    assert limited.carried_J.max() > 0
    assert limited.carried_J[-1] == 0.0
    assert_allclose(limited.dissipated_J.sum(), free.dissipated_J.sum(), rtol=1e-12)
    # Too tight a limit cannot keep up on this trajectory: the energy stays carried.
    tight = run(PCVariant.from_spec("series:f_max=1"), f, v, dt)
    assert tight.carried_J[-1] > 0.5
    assert_allclose(tight.controlled_energy_J[-1] + tight.carried_J[-1], 0.0, atol=1e-12)


def test_threshold_lets_the_load_absorb_part_of_the_energy() -> None:
    _x, v, f, dt = _wall(-50.0)
    free = run(PCVariant.from_spec("series"), f, v, dt)
    trusting = run(PCVariant.from_spec("series:beta=10"), f, v, dt)
    assert trusting.dissipated_J.sum() < free.dissipated_J.sum()
    assert_allclose(trusting.threshold_J, -10.0 * np.cumsum(v * v * dt), rtol=1e-12)
    assert np.all(trusting.controlled_energy_J >= trusting.threshold_J - 1e-12)


# ---- parallel form, admittance causality ---------------------------------------


def test_parallel_pc_on_an_active_admittance_adds_the_missing_conductance() -> None:
    # A VE with admittance causality: force in, v2 = -g0 f out (a negative
    # conductance, active: f·v2 = -g0 f^2). Eq. (20): 1/alpha = g0 at every sample.
    rng = np.random.default_rng(42)
    f = rng.normal(0.0, 5.0, 2000)
    g0 = 0.02
    v2 = -g0 * f
    dt = np.full(f.shape, DT)
    trace = run(PCVariant.from_spec("parallel"), f, v2, dt)
    assert_allclose(trace.conductance, g0, rtol=1e-9)
    assert_allclose(trace.v_out, 0.0, atol=1e-15)  # v1 = v2 + f/alpha
    assert_array_equal(trace.f_out, f)  # force conserving
    assert np.all(trace.fpc == 0.0)
    # With the threshold of eq. (24), -(1/beta) sum f^2 dt: only g0 - 1/beta is added.
    beta = 100.0
    trusting = run(PCVariant(causality="parallel", beta=beta), f, v2, dt)
    # (compared as energies: where f is small its g comes from a small
    # difference of two large sums, so only the energy is precise)
    assert_allclose(trusting.dissipated_J, (g0 - 1 / beta) * f * f * dt, rtol=1e-9, atol=1e-13)
    assert_allclose(np.median(trusting.conductance), g0 - 1 / beta, rtol=1e-12)
    assert_allclose(trusting.threshold_J, -np.cumsum(f * f * dt) / beta, rtol=1e-12)


def test_parallel_velocity_limit_and_deadband() -> None:
    f = np.array([0.0, 1e-4, 2.0, -2.0, 3.0])
    v2 = -0.5 * f
    dt = np.full(f.shape, DT)
    trace = run(PCVariant.from_spec("parallel:v_max=0.4,f_min=1e-3"), f, v2, dt)
    assert np.all(np.abs(trace.vpc) <= 0.4)
    assert trace.mode[1] == 0 and trace.carried_J[1] > 0  # under the force deadband
    assert trace.saturated[2:].all()


# ---- hybrid: a trajectory that stops ------------------------------------------


def _stopping_trajectory() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Velocity through zero, then stopped with 1e-6 m/s sensor noise and exact zeros.

    The force is an over-compensated Coulomb friction (Sec. VI), -A sgn(v):
    active, f2·v = -A|v|, and not proportional to v, so a series PC needs
    alpha = A/|v|, which explodes as v -> 0.
    """
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 1.0, DT)
    v = np.where(t < 0.5, 0.2 * np.cos(2 * np.pi * t), 0.0)
    v[t >= 0.5] = 1e-6 * rng.normal(size=int((t >= 0.5).sum()))
    v[::50] = 0.0
    f = -2.0 * np.sign(v) - 0.5 * (v == 0)
    return f, v, np.full(t.shape, DT)


@pytest.mark.parametrize("engine", ENGINES)
def test_hybrid_on_a_stopping_trajectory_neither_divides_by_zero_nor_injects_noise(engine: Engine) -> None:
    f, v, dt = _stopping_trajectory()
    stopped = np.arange(len(v)) >= 500
    with np.errstate(all="raise"):  # the python engine raises on a float division by 0 too
        hybrid = run(PCVariant.from_spec("hybrid:z_ref=35"), f, v, dt, engine=engine)
        series = run(PCVariant.from_spec("series"), f, v, dt, engine=engine)
    for trace in (hybrid, series):
        for name in FIELDS:
            assert np.all(np.isfinite(getattr(trace, name).astype(float))), name
    # The series PC turns sensor noise into full-size force pulses (Fig. 16) ...
    assert np.abs(series.fpc[stopped]).max() >= 1.9
    assert series.alpha[stopped].max() > 1e5
    # ... the hybrid switches to the parallel element: no force noise, and the
    # velocity it adds is no larger than the noise itself.
    assert np.all(hybrid.fpc[stopped] == 0.0)
    assert np.all(hybrid.mode[stopped] != 1)
    assert np.all(np.abs(hybrid.vpc[stopped]) <= np.abs(v[stopped]) + 1e-15)
    assert (hybrid.mode == 1).any() and (hybrid.mode == 2).any()
    controlled = np.cumsum(hybrid.f_out * hybrid.v_out * dt)
    assert controlled.min() >= -1e-12


def test_hybrid_switches_by_impedance() -> None:
    # z_ref |v| >= |f2| -> series, else parallel; both acting on an active port.
    f = np.array([-1.0, -1.0, -1.0])
    v = np.array([1.0, 0.02, 0.0])
    trace = run(PCVariant.from_spec("hybrid:z_ref=10"), f, v, np.full(3, DT))
    assert_array_equal(trace.mode, [1, 2, 0])  # at v = 0 nothing is generated
    assert trace.alpha[0] > 0 and trace.conductance[1] > 0


# ---- resetting and windows (Sec. VI) --------------------------------------------


def _x_then_y() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """1 s very dissipative at X (b = +200), 0.3 s free motion, 1 s active at Y (b = -50)."""
    t = np.arange(0.0, 2.3, DT)
    v = 0.1 * np.sin(2 * np.pi * 3 * t)
    f = np.where(t < 1.0, 200.0 * v, np.where(t < 1.3, 0.0, -50.0 * v))
    return f, v, np.full(t.shape, DT)


def test_stored_dissipation_hides_activity_unless_reset_or_windowed() -> None:
    f, v, dt = _x_then_y()
    at_y = np.arange(len(v)) >= 1300
    plain = run(PCVariant.from_spec("series"), f, v, dt)
    assert not plain.mode[at_y].any()  # the energy banked at X pays for Y
    reset = run(PCVariant.from_spec("series:reset=free_motion,f_free=0.1,t_free=0.1"), f, v, dt)
    assert reset.mode[at_y].any()
    in_free_motion = (np.arange(len(v)) >= 1100) & (np.arange(len(v)) < 1300)
    assert np.all(reset.energy_J[in_free_motion] == 0.0)
    assert np.all(reset.threshold_J[in_free_motion] == 0.0)
    assert np.cumsum(f * v * dt)[-1] > 0  # the whole run is passive overall
    windowed = run(PCVariant.from_spec("series:window_s=0.2"), f, v, dt)
    assert windowed.mode[at_y].any()


@settings(max_examples=150, deadline=None)
@given(unlimited_variants(), signals(dim=1), st.floats(1e-4, 0.1))
def test_window_keeps_every_window_above_its_threshold(
    variant: PCVariant, sig: tuple[np.ndarray, np.ndarray, np.ndarray], window_s: float
) -> None:
    f2, v, dt = (np.ravel(a) for a in sig)
    trace = run(PCVariant.from_dict(variant.to_dict() | {"name": "", "window_s": window_s}), f2, v, dt)
    power = trace.f_out * trace.v_out * dt
    q = (
        variant.beta * v * v
        if variant.causality == "series"
        else (f2 * f2 / variant.beta if variant.beta else 0 * f2)
        if variant.causality == "parallel"
        else np.minimum(variant.beta * v * v, f2 * f2 / variant.beta if variant.beta else 0 * f2)
    ) * dt
    t = np.cumsum(dt)
    for n in range(len(dt)):
        inside = (t > t[n] - window_s) & (np.arange(len(dt)) <= n)
        scale = 1e-9 * (1e-12 + np.sum(np.abs(f2 * v * dt)[: n + 1] + np.abs(power[: n + 1]) + q[: n + 1]))
        # When absorbed energy leaves the window at a sample with v = 0 (or
        # f2 = 0 for parallel), the PC cannot act there and carries the deficit.
        assert power[inside].sum() + trace.carried_J[n] >= -q[inside].sum() - scale
        assert_allclose(trace.threshold_J[n], -q[inside].sum(), rtol=1e-9, atol=1e-12 + scale)


# ---- the step API ------------------------------------------------------------------


def test_step_with_floats_returns_floats_and_leaves_the_old_state_alone() -> None:
    pc = PCVariant.from_spec("series:beta=1")
    s0 = pc.initial_state()
    s1, out = pc.step(s0, -2.0, 0.5, DT)
    assert isinstance(out.fpc, float) and isinstance(out.alpha, float)
    assert isinstance(out.saturated, bool) and isinstance(out.mode, int)
    assert out.alpha > 0 and out.f_out == pytest.approx(-2.0 + out.fpc)
    assert s0.control_J[0] == 0.0 and s1.control_J[0] != 0.0


def test_step_with_vectors_total_and_per_axis() -> None:
    total = PCVariant.from_spec("series")
    _, out = total.step(total.initial_state(3), np.array([-1.0, 0.0, 1.0]), np.array([1.0, 1.0, -1.0]), DT)
    assert out.fpc.shape == (3,) and isinstance(out.alpha, float)
    assert_allclose(out.fpc, out.alpha * np.array([1.0, 1.0, -1.0]))  # a vector damper
    per_axis = PCVariant.from_spec("series:axes=per_axis")
    _state, out = per_axis.step(per_axis.initial_state(3), np.array([-1.0, 0.0, 1.0]), np.array([1.0, 1.0, -1.0]), DT)
    assert out.alpha.shape == (3,) and out.alpha[1] == 0.0


# ---- serialisation ----------------------------------------------------------------


def test_spec_dict_and_toml_round_trips() -> None:
    v = PCVariant.from_spec("series:beta=35,f_max=20")
    assert v.name == "series:beta=35,f_max=20"
    assert v == PCVariant(beta=35.0, f_max=20.0)
    assert PCVariant(beta=35.0, f_max=20.0).name == "series:beta=35,f_max=20"
    assert PCVariant.from_spec(v.to_spec()) == v
    assert PCVariant.from_dict(v.to_dict()) == v
    hybrid = PCVariant.from_spec(
        "hybrid:z_ref=50,v_max=0.05,f_max=20,axes=per_axis,f_max_mode=per_axis,"
        "reset=free_motion,f_free=0.5,t_free=0.2,window_s=2,name=mine"
    )
    assert hybrid.name == "mine"
    assert PCVariant.from_dict(hybrid.to_dict()) == hybrid
    assert PCVariant.from_spec(hybrid.to_spec()) == hybrid
    table = tomllib.loads(
        '[[variant]]\ncausality = "parallel"\nbeta = 35\nv_max = 0.1\n\n[[variant]]\nname = "plain"\n'
    )
    variants = [PCVariant.from_dict(d) for d in table["variant"]]
    assert variants[0] == PCVariant(causality="parallel", beta=35.0, v_max=0.1)
    assert variants[0].name == "parallel:beta=35,v_max=0.1"
    assert variants[1] == PCVariant() and variants[1].name == "plain"
    assert PCVariant.from_spec("series:window_s=none").window_s is None


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("series:beta=-1", r"^variant 'series:beta=-1': beta must be >= 0, not -1.0$"),
        ("damper:beta=1", r"must start with one of series, parallel, hybrid"),
        ("series:beta", r"'beta' must have the form key=value"),
        ("series:bta=3", r"unknown key 'bta'; known keys are"),
        ("series:beta=lots", r"beta must be a number, not 'lots'"),
        ("series:f_max=0", r"f_max must be > 0, not 0.0 \(leave it out for no limit\)"),
        ("series:f_max=inf", r"f_max must be a finite number, not inf \(leave it out for no limit\)"),
        ("series:alpha_max=nan", r"alpha_max must be a finite number, not nan"),
        ("series:v_min=-1", r"v_min must be >= 0"),
        ("series:f_max_mode=max", r"f_max_mode must be one of norm, per_axis, not 'max'"),
        ("series:axes=x", r"axes must be one of total, per_axis"),
        ("series:reset=always", r"reset must be one of none, free_motion"),
        ("series:v_max=1", r"v_max limits the parallel PC; use f_max for a series PC"),
        ("series:g_max=1", r"g_max limits the parallel PC; use alpha_max for a series PC"),
        ("series:f_min=1", r"f_min is the parallel PC deadband; use v_min"),
        ("parallel:f_max=1", r"f_max limits the series PC; use v_max for a parallel PC"),
        ("parallel:alpha_max=1", r"alpha_max limits the series PC; use g_max"),
        ("parallel:v_min=1", r"v_min is the series PC deadband; use f_min"),
        ("series:z_ref=3", r"z_ref applies to the hybrid PC only"),
        ("hybrid", r"hybrid needs z_ref .* or beta > 0"),
        ("series:reset=free_motion,f_free=1", r"reset=free_motion needs f_free \(N\) and t_free \(s\)"),
        ("series:f_free=1", r"f_free and t_free apply to reset=free_motion only"),
        ("series:window_s=0", r"window_s must be > 0"),
        ("series:t_free=-1,reset=free_motion,f_free=1", r"t_free must be >= 0"),
    ],
)
def test_bad_variant_specs_raise_usage_errors(spec: str, match: str) -> None:
    with pytest.raises(UsageError, match=match):
        PCVariant.from_spec(spec)


def test_bad_variant_tables_raise_usage_errors() -> None:
    with pytest.raises(UsageError, match=r"variant 'stiff': unknown key 'fmax'; known keys are"):
        PCVariant.from_dict({"name": "stiff", "fmax": 20})
    with pytest.raises(UsageError, match=r"variant 'stiff': beta must be a finite number, not '35'"):
        PCVariant.from_dict({"name": "stiff", "beta": "35"})
    with pytest.raises(UsageError, match=r"beta must be a finite number, not True"):
        PCVariant.from_dict({"beta": True})
    with pytest.raises(UsageError, match=r"causality must be one of"):
        PCVariant.from_dict({"causality": 3})
    with pytest.raises(UsageError, match=r"name must be a string"):
        PCVariant.from_dict({"name": 3})


@pytest.mark.parametrize("key", controller._FLOAT_FIELDS)
@pytest.mark.parametrize("value", [True, False, math.nan, math.inf, -math.inf, "1", [1.0]])
def test_every_variant_number_refuses_what_is_not_a_finite_number(key: str, value: object) -> None:
    with pytest.raises(UsageError, match=rf"^variant 'v': {key} must be a finite number, not {re.escape(repr(value))}"):
        PCVariant.from_dict({"name": "v", key: value})


@pytest.mark.parametrize(
    ("spec", "key"),
    [
        ("series:beta=1,beta=2", "beta"),
        ("series:beta=1,beta=1", "beta"),  # even the same value: one of them is a typo
        ("series:name=a,f_max=2,name=b", "name"),
        ("hybrid:z_ref=5, z_ref = none", "z_ref"),
        ("series:axes=total,axes=per_axis", "axes"),
    ],
)
def test_a_key_given_twice_in_a_spec_is_refused(spec: str, key: str) -> None:
    with pytest.raises(
        UsageError, match=rf"^variant {re.escape(repr(spec))}: {key} is given twice; give each key once$"
    ):
        PCVariant.from_spec(spec)


_SPEC_WORDS = st.sampled_from(
    ["series", "parallel", "hybrid", ":", ",", "=", "beta", "f_max", "z_ref", "name", "reset", "free_motion",
     "nan", "inf", "-inf", "none", "1", "0", "-1", "1e999", "true", "f_free", "t_free", "axes", "per_axis", " "]
)  # fmt: skip


@settings(max_examples=400, deadline=None)
@given(spec=st.one_of(st.text(max_size=30), st.lists(_SPEC_WORDS, max_size=12).map("".join)))
def test_any_spec_is_a_variant_or_a_usage_error(spec: str) -> None:
    try:
        v = PCVariant.from_spec(spec)
    except UsageError as err:
        assert str(err).startswith("variant ")
        return
    for key in controller._FLOAT_FIELDS:
        value = getattr(v, key)
        assert value is None or (type(value) is float and math.isfinite(value))
    assert PCVariant.from_spec(v.to_spec()) == v


def test_bad_run_inputs_raise_usage_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    pc = PCVariant()
    ok = np.ones(4)
    with pytest.raises(UsageError, match=r"f2 and v must have the same shape, got \(4,\) and \(3,\)"):
        run(pc, ok, np.ones(3), ok)
    with pytest.raises(UsageError, match=r"dt must have shape \(4,\) like f2 and v, got \(3,\)"):
        run(pc, ok, ok, np.ones(3))
    with pytest.raises(UsageError, match=r"f2 must have shape \(n,\) or \(n, d\)"):
        run(pc, np.ones((2, 2, 2)), np.ones((2, 2, 2)), np.ones(2))
    with pytest.raises(UsageError, match=r"f2 and v must be finite"):
        run(pc, np.array([1.0, np.nan, 1.0, 1.0]), ok, ok)
    with pytest.raises(UsageError, match=r"dt must be > 0 and finite at every sample"):
        run(pc, ok, ok, np.array([1e-3, 0.0, 1e-3, 1e-3]))
    with pytest.raises(UsageError, match=r"engine must be auto, numba or python, not 'gpu'"):
        run(pc, ok, ok, ok, engine="gpu")  # type: ignore[arg-type]
    with pytest.raises(UsageError, match=r"the state is for 3 axes but f2 has 1"):
        run(pc, ok, ok, ok, state=pc.initial_state(3))
    with pytest.raises(UsageError, match=r"f2 and v must have 2 component\(s\) like the state, got 3 and 3"):
        pc.step(pc.initial_state(2), np.ones(3), np.ones(3), DT)
    with pytest.raises(UsageError, match=r"dim must be a positive integer, not 0"):
        pc.initial_state(0)
    monkeypatch.setattr(controller, "_compiled_kernel", lambda: None)
    with pytest.raises(UsageError, match=r"engine 'numba' needs the numba package \(pip install numba\)"):
        run(pc, ok, ok, ok, engine="numba")
    assert len(run(pc, ok, ok, ok, engine="auto")) == 4  # falls back to plain Python


def test_importing_the_controller_does_not_import_numba() -> None:
    code = "import sys, pocli.controller; print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_overflow_deadband() -> None:
    # |v|^2 dt underflows to 0: the PC cannot act (it would need an infinite
    # damper); the energy is carried instead of producing inf or NaN.
    trace = run(PCVariant(), np.array([-1.0]), np.array([1e-200]), np.array([DT]))
    assert trace.mode[0] == 0 and trace.alpha[0] == 0.0
    assert trace.carried_J[0] > 0 and np.isfinite(trace.fpc).all()


def test_large_outputs_start_at_a_huge_page_boundary() -> None:
    # So that Linux backs every page the kernel writes with a 2 MiB page (docs/controller.md).
    big = controller._huge_empty((1_000_000, 3), np.float64)
    assert big.shape == (1_000_000, 3) and big.dtype == np.float64 and big.flags.c_contiguous
    assert big.ctypes.data % (2 << 20) == 0
    big[:] = 1.5  # writable, and as long as it says
    assert big.sum() == 4.5e6
    flags = controller._huge_empty((5_000_000, 1), np.int8)
    assert flags.ctypes.data % (2 << 20) == 0 and flags.shape == (5_000_000, 1)
    small = controller._huge_empty((10, 2), np.float64)
    assert small.shape == (10, 2) and small.base is None  # a plain np.empty
    trace = run(PCVariant(beta=1.0), np.ones(400_000), np.ones(400_000), np.full(400_000, DT))
    assert trace.energy_J.ctypes.data % (2 << 20) == 0


LEAN_THRESHOLDS = ["series:beta=35,f_max=20", "parallel:beta=35,v_max=0.05", "hybrid:beta=35", "hybrid:beta=3,z_ref=4"]


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("dim", [1, 3])
@pytest.mark.parametrize("spec", LEAN_THRESHOLDS)
def test_a_threshold_formed_from_the_inputs_is_the_kernels_bit_for_bit(engine: Engine, dim: int, spec: str) -> None:
    """One PO without window or reset: run() writes no threshold column, PCTrace forms it when read."""
    n = 20_000 if engine == "numba" else 2_000
    rng = np.random.default_rng(dim)
    v = 0.2 * rng.standard_normal((n, dim))
    f2 = -50.0 * v + 5.0 * rng.standard_normal((n, dim))
    dt = rng.uniform(1e-4, 2e-3, n)
    dt[n // 3 : n // 3 + 50] = 0.0  # a split time gap: no step
    if dim == 1:
        f2, v = f2[:, 0], v[:, 0]
    variant = PCVariant.from_spec(spec)
    # the same PO through the full loop, which writes the threshold column (a window longer than the run)
    ref = run(PCVariant.from_spec(spec + ",window_s=1e9"), f2, v, dt, engine=engine, check=False)
    got = run(variant, f2, v, dt, engine=engine, check=False)
    assert got.threshold_column is None and ref.threshold_column is not None
    assert ref.threshold_J.min() < -0.1  # a threshold that grows: not all zeros
    assert_array_equal(got.threshold_J, ref.threshold_J)
    assert_array_equal(got.carried_J, ref.carried_J)
    assert got.carried_final_J == ref.carried_final_J
    # continued from a state: the second piece starts from the first's threshold sum
    k = n // 2
    one = run(variant, f2[:k], v[:k], dt[:k], engine=engine, check=False)
    two = run(variant, f2[k:], v[k:], dt[k:], engine=engine, check=False, state=one.final_state)
    assert two.credit_start_J == one.final_state.credit_J[0] > 0.0
    assert_array_equal(np.concatenate([one.threshold_J, two.threshold_J]), ref.threshold_J)
    with pytest.raises(UsageError, match="without threshold_column needs dt"):
        _ = dataclasses.replace(got, dt=None).threshold_J


def test_empty_input() -> None:
    trace = run(PCVariant(), np.zeros(0), np.zeros(0), np.zeros(0))
    assert len(trace) == 0 and trace.energy_J.shape == (0,)
    thr = run(PCVariant(beta=2.0), np.zeros(0), np.zeros(0), np.zeros(0))
    assert thr.threshold_J.shape == (0,) and thr.carried_final_J == 0.0
    assert math.isclose(trace.final_state.time_s, 0.0)


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize(
    "spec",
    [
        "series",
        "series:beta=35,f_max=20",
        "parallel:beta=35,v_max=0.05",
        "hybrid:beta=35,f_max=20,v_max=0.05",
        "series:beta=1,window_s=0.002",
        "series:axes=per_axis,beta=1",
        "series:reset=free_motion,f_free=0.5,t_free=0.001",
    ],
)
@pytest.mark.parametrize(
    ("where", "bad"),
    [("f2", math.nan), ("v", math.inf), ("v", -math.inf), ("dt", math.inf), ("dt", 0.0), ("dt", -1e-3)],
)
def test_a_non_finite_sample_anywhere_raises_and_a_finite_overflow_does_not(
    spec: str, engine: Engine, where: str, bad: float
) -> None:
    # The check comes after the kernel where it can (a NaN or inf stays in the
    # final energy, the kernel returns the smallest dt): it must still catch
    # one sample, wherever it is, and 2-D too.
    pc = PCVariant.from_spec(spec)
    rng = np.random.default_rng(3)
    for shape in [(50,), (50, 2)]:
        sig = {"f2": rng.standard_normal(shape), "v": rng.standard_normal(shape), "dt": np.full(50, DT)}
        for k in (0, 25, 49):
            bad_sig = {key: x.copy() for key, x in sig.items()}
            bad_sig[where][k] = bad
            msg = "dt must be > 0" if where == "dt" else "f2 and v must be finite"
            with pytest.raises(UsageError, match=msg):
                run(pc, bad_sig["f2"], bad_sig["v"], bad_sig["dt"], engine=engine)
    # Finite inputs whose energy overflows to inf are not an error.
    with np.errstate(all="ignore"):  # the Python kernel's numpy scalars warn on the overflow
        trace = run(pc, np.full(4, 1e200), np.full(4, 1e200), np.full(4, 1e10), engine=engine)
    assert np.isinf(trace.energy_J).any()
