"""replay()'s compiled figures pass against the committed numpy formulas (issue 10: bit for bit)."""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

import pocli
from pocli.controller import PCVariant
from pocli.observer import figures, flow
from pocli.replay import ReplayResult, VariantResult, _compiled_passes, replay

from .conftest import WriteRun

N = 300_000  # above JIT_MIN_SAMPLES["pc"]: replay takes the compiled pass
SPECS = [
    "series",
    "series:beta=35,f_max=20,name=limited",
    "series:alpha_max=30,name=amax",
    "parallel:v_max=0.1,name=parallel",
    "hybrid:beta=35,f_max=20,v_max=0.05,name=hybrid",
    "series:beta=10,window_s=0.5,name=windowed",
    "series:reset=free_motion,f_free=0.5,t_free=0.2,name=reset",
]
AXIS_SPECS = [*SPECS, "series:axes=per_axis,name=pa", "series:axes=per_axis,f_max=5,f_max_mode=per_axis,name=pa2"]


def _cols(n: int, gap: bool, seed: int = 3) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    if gap:
        t[n // 2 :] += 0.5  # a time gap (dt = 0 over it)
    cols = {"t": t}
    for ax in ("x", "y", "z"):
        v = 0.2 * np.sin(2 * np.pi * 1.3 * t + rng.uniform(0, 6)) + 0.01 * rng.standard_normal(n)
        cols[f"v{ax}"] = v
        cols[f"f{ax}"] = -50.0 * v + 5.0 * rng.standard_normal(n)
    return cols


def _net(direction: str, axes: bool) -> str:
    f, v = ('["fx", "fy", "fz"]', '["vx", "vy", "vz"]') if axes else ('"fx"', '"vx"')
    return (
        '[[block]]\nname = "ve"\nkind = "virtual_environment"\n[[block.port]]\nname = "p"\n'
        f'force = {f}\nvelocity = {v}\ndirection = "{direction}"\n'
    )


def _reference(result: pocli.AuditResult, variants: list[PCVariant]) -> dict[str, Any]:
    """The replay as the committed code computed it: figures again, every figure with numpy from the trace."""
    key = "ve.p"
    bp = result.bound.port(key)
    sign = bp.port.sign
    clock = result.observation.clock
    dt = clock.dt_s
    f2 = (bp.force * sign) if bp.dim > 1 else bp.force[:, 0] * sign
    v = bp.velocity if bp.dim > 1 else bp.velocity[:, 0]
    before = figures("ve", "subnetwork", result.observation.port_energy[key], None, clock.t_s, result.tolerances)
    gapped = clock.gaps.size > 0
    live = dt > 0.0
    out = []
    for variant in variants:
        tr = pocli.controller.run(variant, f2, v, dt, check=not gapped)
        fpc = tr.fpc if tr.fpc.ndim == 1 else np.linalg.norm(tr.fpc, axis=1)
        vpc = tr.vpc if tr.vpc.ndim == 1 else np.linalg.norm(tr.vpc, axis=1)
        controlled = tr.energy_J + tr.dissipated_po_J
        threshold = tr.threshold_J
        if controlled.ndim > 1:
            controlled = controlled.sum(axis=1)
            threshold = threshold.sum(axis=1)
        sat = tr.saturated if tr.saturated.ndim == 1 else tr.saturated.any(axis=1)
        d = tr.dissipated_J
        out.append(
            VariantResult(
                variant=variant,
                trace=tr,
                sign=sign,
                pc_force_peak_N=float(np.max(np.abs(fpc))),
                pc_force_rms_N=float(np.sqrt(np.mean(fpc**2))),
                pc_velocity_peak=float(np.max(np.abs(vpc))),
                pc_power_peak_W=float(np.max(d[live] / dt[live])),
                pc_energy_dissipated_J=float(np.sum(d)),
                active_fraction=float(np.count_nonzero(tr.mode)) / len(tr),
                saturation_time_s=float(np.dot(sat.astype(np.float64), dt)),
                undissipated_J=tr.carried_final_J,
                after=figures(
                    variant.name, "controlled", controlled - threshold, flow(controlled), clock.t_s, result.tolerances
                ),
            )
        )
    return ReplayResult(result, ["ve"], key, before, out).to_dict()


CASES = [("into", False, False), ("out", False, True), ("into", True, True)]


@pytest.mark.parametrize(("direction", "axes", "gap"), CASES)
def test_replay_is_bit_for_bit_the_numpy_figures(write_run: WriteRun, direction: str, axes: bool, gap: bool) -> None:
    cols = _cols(N, gap)
    if direction == "out":  # the same active port, with the force logged the other way
        cols |= {k: -c for k, c in cols.items() if k.startswith("f")}
    result = pocli.audit_file(write_run(cols, _net(direction, axes)))
    assert (result.observation.clock.gaps.size > 0) == gap
    variants = [PCVariant.from_spec(s) for s in (AXIS_SPECS if axes else SPECS)]
    got = replay(result, ["ve"], variants)
    # The variants act and clamp, so every figure is exercised (not all zeros).
    by = {v.name: v for v in got.variants}
    assert by["limited"].saturation_time_s > 0 and by["series"].active_fraction > 0.1
    assert by["parallel"].pc_velocity_peak > 0 and by["hybrid"].pc_force_rms_N > 0
    # Byte for byte the JSON (json.dumps writes each float's repr); the per-sample series are the trace's own.
    assert json.dumps(got.to_dict()) == json.dumps(_reference(result, variants))


def test_before_figures_are_recomputed_when_the_tolerances_differ(write_run: WriteRun) -> None:
    result = pocli.audit_file(write_run(_cols(2000, False), _net("into", False)))
    tol = replace(result.tolerances, tol_rel=0.5)
    other = replace(result, tolerances=tol)
    rep = replay(other, ["ve"], [PCVariant.from_spec("series")])
    clock = result.observation.clock
    want = figures("ve", "subnetwork", result.observation.port_energy["ve.p"], None, clock.t_s, tol)
    assert rep.before == want
    assert rep.before.tol_J != result.observation.ports[0].tol_J


def test_per_axis_saturation_time_counts_a_sample_once(write_run: WriteRun) -> None:
    result = pocli.audit_file(write_run(_cols(3000, False), _net("into", True)))
    spec = "series:axes=per_axis,f_max=1,f_max_mode=per_axis,name=pa"
    (v,) = replay(result, ["ve"], [PCVariant.from_spec(spec)]).variants
    per_sample = v.trace.saturated.any(axis=1)
    assert v.trace.saturated.sum() > per_sample.sum() > 0  # several axes clamp at once
    assert v.saturation_time_s == pytest.approx(per_sample.sum() * 1e-3, rel=1e-9)


@pytest.mark.parametrize("n", [2, 7, 8, 9, 127, 128, 129, 136, 255, 1000, 4097, 100_003])
def test_compiled_sums_are_numpy_pairwise_sums(n: int) -> None:
    """Numbers over 16 decades, where any other order of summation gives other bits."""
    passes = _compiled_passes()
    if passes is None:
        pytest.skip("numba not installed")
    first, flow_pass, _ = passes
    rng = np.random.default_rng(n)

    def wild() -> np.ndarray:
        return rng.standard_normal(n) * 10.0 ** rng.integers(-8, 8, n)

    gain, v, energy, diss, thr = np.abs(wild()), wild(), wild(), wild(), wild()
    flags = np.ones(n, np.int8)  # the series element acts everywhere: fpc = gain * v
    margin, controlled, res = np.empty(n), np.empty(n), np.empty(10)
    dt = np.full(n, 1e-3)
    inf = np.inf
    from numba.core.errors import NumbaIRAssumptionWarning  # inlining _leaf_sum warns once, harmlessly

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumbaIRAssumptionWarning)
        first(gain, energy, thr, diss, flags, v, v, dt, True, False, True, False, inf, inf, margin, controlled, res)
    assert res[7] == np.add.reduce((gain * v) ** 2)
    assert res[8] == np.add.reduce(diss)
    assert np.array_equal(controlled, energy + diss) and np.array_equal(margin, (energy + diss) - thr)
    assert flow_pass(controlled) == np.abs(np.diff(energy + diss)).sum()
    # The orders differ on these numbers: a sequential sum is another number (the test can fail).
    if n >= 1000:
        assert float(res[8]) != math.fsum(diss) or float(res[8]) != sum(diss.tolist())
