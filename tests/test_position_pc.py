"""A PC driven by the position-based PO (``observer=position``), against a plain-Python reference."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from numpy.testing import assert_allclose

import pocli
from pocli.controller import PCVariant, run
from pocli.errors import UsageError
from pocli.network import Network
from pocli.recording import Recording, Signal
from pocli.replay import replay

T = 1e-3


def _reference_series(f2: np.ndarray, v: np.ndarray, x: np.ndarray, dt: np.ndarray, beta: float) -> tuple:
    """Series PC on E(n) = C(n-1) + f2(n-1) (x(n) - x(n-1)), written out sample by sample (no limits)."""
    c = 0.0
    q = 0.0
    energies, alphas, diss = [], [], []
    for n in range(len(f2)):
        w = float(f2[n - 1]) * (float(x[n]) - float(x[n - 1])) if n > 0 else 0.0
        e = c + w
        q += beta * float(v[n]) ** 2 * dt[n]
        deficit = -q - e
        den = float(v[n]) ** 2 * dt[n]
        if deficit > 0.0 and den > 0.0:
            d, alpha = deficit, deficit / den
        else:
            d, alpha = 0.0, 0.0
        energies.append(e)
        alphas.append(alpha)
        diss.append(d)
        c = e + d
    return np.array(energies), np.array(alphas), np.array(diss)


def _spring_run(n: int = 400) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(n) * T
    x = 2e-3 * np.sin(2 * np.pi * 10 * t)
    v = np.concatenate(([0.0], np.diff(x) / T))
    return 90e3 * x, v, x, np.full(n, T)


@pytest.mark.parametrize("beta", [0.0, 5.0])
def test_position_pc_equals_the_plain_python_reference(beta: float) -> None:
    f2, v, x, dt = _spring_run()
    # f2 . v > 0 is power into the network: the held spring generates, so f2 = -K x is what the network gives
    f2 = -f2
    e, alpha, d = _reference_series(f2, v, x, dt, beta)
    tr = run(PCVariant(beta=beta, observer="position"), f2, v, dt, x=x, engine="python")
    assert_allclose(tr.energy_J, e, rtol=1e-12, atol=1e-15)
    assert_allclose(tr.gain, alpha, rtol=1e-12, atol=1e-12)
    assert_allclose(tr.dissipated_po_J, d, rtol=1e-12, atol=1e-15)
    assert float(np.max(tr.gain)) > 0.0


def test_position_pc_acts_where_the_eq3_pc_does_not() -> None:
    # The case (90 kN/m, 1 ms): eq. 3 reads the held spring as passive, so its PC never acts;
    # the position-based PO sees the held force's work and its PC dissipates it.
    f2, v, x, dt = _spring_run(101)
    eq3 = run(PCVariant(), f2, v, dt, engine="python")
    pos = run(PCVariant(observer="position"), f2, v, dt, x=x, engine="python")
    assert float(eq3.dissipated_po_J.sum()) == 0.0
    assert float(pos.dissipated_po_J.sum()) > 0.03


def test_position_pc_compiled_equals_python_per_axis_too() -> None:
    pytest.importorskip("numba")
    rng = np.random.default_rng(2)
    n = 500
    f2 = rng.standard_normal((n, 2))
    x = np.cumsum(rng.standard_normal((n, 2)), axis=0) * 1e-3
    v = rng.standard_normal((n, 2))
    dt = np.full(n, T)
    for variant in (
        PCVariant(beta=1.0, observer="position"),
        PCVariant(beta=1.0, observer="position", axes="per_axis"),
        PCVariant(observer="position", window_s=0.05),
        PCVariant(causality="parallel", beta=1.0, observer="position"),
    ):
        a = run(variant, f2, v, dt, x=x, engine="python")
        b = run(variant, f2, v, dt, x=x, engine="numba")
        assert_allclose(a.energy_J, b.energy_J, rtol=1e-12, atol=1e-12)
        assert_allclose(a.gain, b.gain, rtol=1e-12, atol=1e-12)
    # total: the PO's increment is the sum over the axes of f2(n-1) dx(n)
    e = run(PCVariant(v_min=1e30, observer="position"), f2, v, dt, x=x, engine="python").energy_J
    ref = np.concatenate(([0.0], np.cumsum(np.sum(f2[:-1] * np.diff(x, axis=0), axis=1))))
    assert_allclose(e, ref, rtol=1e-12, atol=1e-14)


def test_spec_round_trips_and_errors() -> None:
    variant = PCVariant.from_spec("series:beta=2,observer=position")
    assert variant.observer == "position"
    assert PCVariant.from_spec(variant.to_spec()) == variant
    assert "observer" not in PCVariant().to_spec()
    with pytest.raises(UsageError, match="observer must be one of velocity, position"):
        PCVariant(observer="force")
    f2, v, x, dt = _spring_run(10)
    with pytest.raises(UsageError, match=r"observer=position needs the port position: run\(\.\.\., x=\.\.\.\)"):
        run(variant, f2, v, dt)
    velocity_state = run(PCVariant.from_spec("series:beta=2"), f2, v, dt).final_state
    with pytest.raises(UsageError, match="observer=position needs the force of the sample before the first"):
        run(variant, f2, v, dt, x=x, state=velocity_state)
    with pytest.raises(UsageError, match=r"needs the port position: step\(state, f2, v, dt, x=\.\.\.\)"):
        variant.step(variant.initial_state(1), 1.0, 1.0, T)
    with pytest.raises(UsageError, match="x must have the shape of v"):
        run(variant, f2, v, dt, x=x[:5])


def _audit(position: bool) -> pocli.AuditResult:
    f2, v, x, _ = _spring_run(200)
    t_ns = np.rint(np.arange(200) * T * 1e9).astype(np.int64)
    rec = Recording("t", {k: Signal(k, t_ns, a) for k, a in {"f": f2, "v": v, "x": x}.items()})
    pos = 'position = "x"\n' if position else ""
    text = f'[[block]]\nname = "ve"\n[[block.port]]\nforce = "f"\nvelocity = "v"\n{pos}direction = "into"\n'
    return pocli.audit(rec, Network.from_dict(tomllib.loads(text)))


def test_replay_runs_a_position_pc_as_the_reference() -> None:
    result = _audit(position=True)
    variant = PCVariant(observer="position", name="pos")
    out = replay(result, ["ve"], [PCVariant(name="eq3"), variant])
    bp = result.bound.port("ve.p1")
    f2 = bp.force[:, 0]  # direction into: f2 . v is the power into the wall
    e, _, d = _reference_series(f2, bp.velocity[:, 0], bp.position[:, 0], result.observation.clock.dt_s, 0.0)
    got = out.variants[1]
    assert_allclose(got.trace.energy_J, e, rtol=1e-12, atol=1e-15)
    assert got.pc_energy_dissipated_J == pytest.approx(float(d.sum()), rel=1e-12)
    assert out.variants[0].pc_energy_dissipated_J == 0.0  # eq. 3 reads the held spring as passive
    assert got.pc_energy_dissipated_J > 0.0
    assert got.verdict_after == "passive"


def test_replay_position_pc_needs_the_ports_position() -> None:
    result = _audit(position=False)
    with pytest.raises(UsageError, match=r"observer=position needs the position of the port 've.p1'; add position"):
        replay(result, ["ve"], [PCVariant(observer="position")])


def test_step_equals_run_sample_for_sample_on_a_recorded_trace() -> None:
    """step(..., x=...) carries the last force and position, so stepping a shipped log gives run(..., x=...)."""
    data = np.genfromtxt("sample_logs/excalibur-delay-nopc.csv", delimiter=",", names=True)
    n = 1500
    # The PO of the VE + compensators, as the scenario's PC sees it: f2 = -(f_ve + f_fc + f_gc), power in > 0.
    f2 = -(data["f_ve_N"] + data["f_fc_N"] + data["f_gc_N"])[:n]
    v = data["v_m_s"][:n]
    x = data["xq_m"][:n]
    dt = np.full(n, T)
    variant = PCVariant.from_spec("series:beta=35,f_max=200,observer=position")
    whole = run(variant, f2, v, dt, x=x, engine="python")
    assert float(np.max(whole.gain)) > 0.0  # the PC acts on this trace
    state = variant.initial_state(1)
    fpc, energy = [], []
    for k in range(n):
        state, out = variant.step(state, float(f2[k]), float(v[k]), T, x=float(x[k]))
        fpc.append(out.fpc)
        energy.append(out.energy_J)
    assert_allclose(energy, whole.energy_J, rtol=0, atol=1e-12)
    assert_allclose(fpc, whole.fpc, rtol=0, atol=1e-9)
    # and a run split in two pieces is the whole run
    first = run(variant, f2[:700], v[:700], dt[:700], x=x[:700], engine="python")
    second = run(variant, f2[700:], v[700:], dt[700:], x=x[700:], state=first.final_state, engine="python")
    assert_allclose(np.concatenate([first.energy_J, second.energy_J]), whole.energy_J, rtol=0, atol=1e-12)
