"""The audit's work after the read, shortened: the numbers of the paths it replaces, bit for bit.

- a multi-axis port's figures are computed one axis at a time in one buffer
  (:func:`pocli.observer.axis_energy`), and ``Observation.axis_energy`` forms
  the ``(n, d)`` array only when read: both equal the column-major product,
  sign and running sum the observer took before;
- the Tellegen residual written into that buffer equals ``E + 0.0 - E``;
- the sample rate reads the median step the observer's ``dt_0`` measured
  (:meth:`pocli.network.BoundNetwork.median_step_ns`): the median of the
  float64 steps is that of the int64 steps.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pocli
from pocli.network import Network
from pocli.observer import Clock, energy, figures
from pocli.recording import Recording, Signal, median


def _run(n: int, seed: int, sign: str, clock: str, dim: int = 3) -> pocli.AuditResult:
    rng = np.random.default_rng(seed)
    steps = np.full(n, 1_000_000, dtype=np.int64)
    if clock == "jitter":
        steps += rng.integers(-900, 900, n)
    elif clock == "gap":
        steps[n // 2] = 50_000_000  # split by the observer (10x the median step)
    t_ns = 1_700_000_000_000_000_000 + np.cumsum(steps)
    f = rng.standard_normal((n, dim)) * 3.0
    v = rng.standard_normal((n, dim)) * 0.1 + 0.02 * f
    rec = Recording("t", {"f": Signal("f", t_ns, f), "v": Signal("v", t_ns.copy(), v)})
    net = Network.from_port_specs([f"dev{':out' if sign == 'out' else ''}=f,v"])
    return pocli.audit(rec, net)


def _reference_axes(res: pocli.AuditResult) -> np.ndarray:
    """The per-axis PO as the observer formed it before: one (n, d) column-major product, sign, sum."""
    bp = res.bound.ports[0]
    pa = np.multiply(bp.force, bp.velocity, order="F")
    if bp.port.sign != 1.0:
        pa *= bp.port.sign
    return energy(pa, res.observation.clock, overwrite=True)


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(3, 400),
    seed=st.integers(0, 2**32 - 1),
    sign=st.sampled_from(["into", "out"]),
    clock=st.sampled_from(["uniform", "jitter", "gap"]),
    dim=st.integers(2, 4),
)
def test_axis_figures_and_lazy_axis_energy_equal_the_column_major_reference(
    n: int, seed: int, sign: str, clock: str, dim: int
) -> None:
    res = _run(n, seed, sign, clock, dim)
    obs = res.observation
    ref = _reference_axes(res)
    port = obs.ports[0]
    assert len(port.axes) == dim
    t_s = obs.clock.t_s
    for i, fig in enumerate(port.axes):
        want = figures(fig.name, "axis", np.ascontiguousarray(ref[:, i]), None, t_s, res.tolerances)
        assert fig == want
    key = res.bound.ports[0].port.key
    assert list(obs.axis_energy) == [key] and len(obs.axis_energy) == 1
    got = obs.axis_energy[key]
    np.testing.assert_array_equal(got, ref)
    assert got.flags.f_contiguous and got.shape == (n, dim)
    assert obs.axis_energy[key] is got  # formed once, then kept
    e = obs.port_energy[key]
    np.testing.assert_array_equal(obs.residual, np.add(e, 0.0) - e)
    assert not np.signbit(obs.residual).any()


def test_axis_energy_of_an_unknown_port_is_a_key_error() -> None:
    obs = _run(50, 1, "into", "uniform").observation
    with pytest.raises(KeyError, match="nope"):
        obs.axis_energy["nope"]
    assert "nope" not in obs.axis_energy and list(obs.axis_energy) == list(obs.port_energy)


def test_clock_of_the_run_is_the_one_the_axes_used() -> None:
    res = _run(1000, 3, "out", "gap")
    clock = Clock.from_bound(res.bound)
    np.testing.assert_array_equal(clock.dt_s, res.observation.clock.dt_s)
    assert res.observation.clock.gaps.size == 1


_BOUND = _run(10, 0, "into", "uniform").bound


@settings(max_examples=300, deadline=None)
@given(
    steps=st.lists(st.integers(-(2**62), 2**62) | st.integers(-3, 3) | st.just(1_000_000), min_size=0, max_size=40),
    start=st.integers(-(2**62), 2**62),
    first=st.booleans(),
)
def test_median_step_is_the_int_steps_median_whether_or_not_dt_s_ran(steps: list[int], start: int, first: bool) -> None:
    bound = replace(_BOUND, t_ns=(start + np.cumsum(np.asarray(steps, dtype=np.int64))).astype(np.int64))
    t = bound.t_ns
    want = float(median(np.diff(t))) if t.size > 1 else 0.0
    if first and t.size > 1:
        assert bound.dt_s()[0] == want * 1e-9  # dt_0 is the median step
    assert bound.median_step_ns() == want
    assert replace(bound).median_step_ns() == want  # a copy measures its own clock


def test_sample_rate_is_the_inverse_median_step() -> None:
    res = _run(5000, 9, "into", "jitter")
    step = float(median(np.diff(res.bound.t_ns))) * 1e-9
    assert res.sample_rate_hz == 1.0 / step
