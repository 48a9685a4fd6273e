"""replay()'s compiled figures pass against the committed numpy formulas (issue 10: bit for bit)."""

from __future__ import annotations

import json
import math
import tempfile
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import pocli
import pocli._jit
import pocli.replay
from pocli.controller import PCVariant, _params
from pocli.observer import figures, flow
from pocli.replay import (
    ReplayResult,
    VariantResult,
    _compiled_passes,
    _figures_only,
    _Scratch,
    open_ports,
    replay,
)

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
                saturation_time_s=float(np.sum(np.where(sat, dt, 0.0))),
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
    first, flow_pass, plan = passes[0], passes[1], passes[3]
    rng = np.random.default_rng(n)

    def wild() -> np.ndarray:
        return rng.standard_normal(n) * 10.0 ** rng.integers(-8, 8, n)

    gain, v, energy, diss, thr = np.abs(wild()), wild(), wild(), wild(), wild()
    flags = np.ones(n, np.int8)  # the series element acts everywhere: fpc = gain * v
    flags[rng.random(n) < 0.3] = 5  # and is clamped at some samples
    margin, controlled, res = np.empty(n), np.empty(n), np.empty(10)
    dt = np.abs(wild())
    inf = np.inf
    from numba.core.errors import NumbaIRAssumptionWarning  # inlining _leaf_sum warns once, harmlessly

    plans = []
    for size in (n, n - 1):
        lens, merges = np.empty(size // 64 + 2, np.int64), np.empty(size // 64 + 2, np.int64)
        k = plan(size, lens, merges)
        assert lens[:k].sum() == size and merges[:k].sum() == k - 1  # every number once; k leaves, k - 1 additions
        plans.append((lens[:k], merges[:k]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumbaIRAssumptionWarning)
        first(
            gain,
            energy,
            thr,
            diss,
            flags,
            v,
            v,
            dt,
            True,
            False,
            True,
            False,
            inf,
            inf,
            *plans[0],
            margin,
            controlled,
            res,
        )
    assert res[7] == np.add.reduce((gain * v) ** 2)
    assert res[8] == np.add.reduce(diss)
    assert res[9] == np.add.reduce(np.where(flags >= 4, dt, 0.0))  # the saturation time
    assert np.array_equal(controlled, energy + diss) and np.array_equal(margin, (energy + diss) - thr)
    assert flow_pass(controlled, *plans[1]) == np.abs(np.diff(energy + diss)).sum()
    # The orders differ on these numbers: a sequential sum is another number (the test can fail).
    if n >= 1000:
        assert float(res[8]) != math.fsum(diss) or float(res[8]) != sum(diss.tolist())


# ------------------------------------------------------------------ figures without a trace (issue 10)

LOGS = Path(__file__).parent.parent / "sample_logs"
SOURCES = sorted(
    p
    for p in LOGS.iterdir()
    if not p.name.endswith(".toml")
    and p.name not in {"regenerate", "budget.toml"}
    and (p.is_file() or (p / "metadata.yaml").is_file())  # not sample_logs/quickstart/ (no sidecar on purpose)
)
SAMPLE_SPECS = [
    "series",
    "series:beta=35,f_max=20,name=limited",
    "parallel:v_max=0.05,name=parallel",
    "hybrid:beta=35,f_max=20,v_max=0.05,name=hybrid",
    "series:alpha_max=5,name=amax",
]


@contextmanager
def _compiled_from(n: int) -> Iterator[None]:
    """Every run of at least n samples takes the compiled kernels (and so the figures-only pass)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(pocli._jit.JIT_MIN_SAMPLES, "pc", n)
        yield


def _with_traces(result: pocli.AuditResult, blocks: list[str], variants: list[PCVariant]) -> str:
    """replay's JSON through the trace (run() and the figures' passes over its arrays), the path before issue 10."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pocli.replay, "_lean", lambda *a: False)
        return replay(result, blocks, variants).to_json()


def _one_port_blocks(result: pocli.AuditResult) -> list[str]:
    return [b.name for b in result.network.blocks if len(open_ports(result, [b.name])) == 1]


@pytest.mark.skipif(_compiled_passes() is None, reason="numba not installed")
@pytest.mark.parametrize("path", SOURCES, ids=[p.name for p in SOURCES])
def test_figures_only_replay_json_is_byte_identical_on_every_sample_log(path: Path) -> None:
    result = pocli.audit_file(path)
    blocks = _one_port_blocks(result)
    assert blocks
    variants = [PCVariant.from_spec(s) for s in SAMPLE_SPECS]
    with _compiled_from(2):
        for block in blocks:
            got = replay(result, [block], variants)
            # the figures came from the one-pass kernel: no variant has run its trace
            assert all("trace" not in v.__dict__ for v in got.variants)
            assert got.to_json() == _with_traces(result, [block], variants)


@pytest.mark.skipif(_compiled_passes() is None, reason="numba not installed")
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(2, 3000),
    seed=st.integers(0, 2**31),
    gap=st.booleans(),
    axes=st.sampled_from([1, 1, 3]),
    spec=st.sampled_from(
        [
            "series",
            "series:beta=20",
            "series:f_max=3",
            "series:beta=35,f_max=2,alpha_max=40",
            "parallel",
            "parallel:beta=5,v_max=0.01",
            "parallel:g_max=0.001",
            "hybrid:beta=35,f_max=2,v_max=0.01",
            "hybrid:z_ref=30",
            "series:v_min=0.05",
            "series:axes=per_axis,f_max=1",
        ]
    ),
    scale=st.sampled_from([1e-6, 1.0, 1e4]),
    still=st.booleans(),
)
def test_figures_only_replay_is_byte_identical_on_random_runs(
    n: int, seed: int, gap: bool, axes: int, spec: str, scale: float, still: bool
) -> None:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    if gap and n > 4:
        t[n // 2 :] += 1.0  # a time gap: dt = 0 over it
    v = scale * (0.2 * np.sin(2 * np.pi * 1.3 * t[:, None] + rng.uniform(0, 6, axes)) + rng.standard_normal((n, axes)))
    f = -50.0 * v + scale * rng.standard_normal((n, axes))
    if still:  # a port at rest for a while: zero power, so +0.0 and -0.0 PC powers
        v[: n // 3] = 0.0
        f[: n // 4] = 0.0
    result = _audit_arrays(t, f, v)
    variants = [PCVariant.from_spec(spec)]
    with _compiled_from(2):
        got = replay(result, ["ve"], variants).to_json()
        want = _with_traces(result, ["ve"], variants)
    assert got == want
    assert json.loads(got)["variants"][0]["name"] == variants[0].name


def _audit_arrays(t: np.ndarray, f: np.ndarray, v: np.ndarray) -> pocli.AuditResult:
    """An audit of a one-port recording (``f``, ``v`` of shape (n, axes)) built in memory."""
    from pocli.network import Network
    from pocli.recording import Recording, Signal

    t_ns = np.round(t * 1e9).astype(np.int64)
    axes = f.shape[1]
    sig = {f"f{j}": Signal(f"f{j}", t_ns, f[:, j]) for j in range(axes)} | {
        f"v{j}": Signal(f"v{j}", t_ns, v[:, j]) for j in range(axes)
    }
    fs = ", ".join(f'"f{j}"' for j in range(axes))
    vs = ", ".join(f'"v{j}"' for j in range(axes))
    text = (
        '[[block]]\nname = "ve"\nkind = "virtual_environment"\n[[block.port]]\nname = "p"\n'
        f'force = [{fs}]\nvelocity = [{vs}]\ndirection = "into"\n'
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.pocli.toml"
        path.write_text(text)
        net = Network.from_toml(path)
    return pocli.auditing.audit(Recording("run", sig), net)


@pytest.mark.skipif(_compiled_passes() is None, reason="numba not installed")
@pytest.mark.parametrize(
    "spec",
    [
        "series:beta=35,f_max=20",
        "series:beta=35,f_max=2",
        "hybrid:beta=35,f_max=20,v_max=0.05",
        "parallel",
        "parallel:beta=35,v_max=0.05",
    ],
)
def test_the_compiled_figures_pass_is_the_plain_python_one(spec: str) -> None:
    """The kernel's plain-Python source (the reference) and its compiled version give the same bits."""
    f2 = _cols(3000, False)["fx"]
    v = _cols(3000, False)["vx"]
    dt = np.full(3000, 1e-3)
    variant = PCVariant.from_spec(spec)
    ipar, fpar = _params(variant)
    plans = _Scratch().plans(3000)
    outs = []
    for fn in (_figures_only, _compiled_passes()[2]):  # type: ignore[index]
        margin, res = np.zeros(3000), np.empty(22)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fn(f2, v, dt, ipar, fpar, plans, False, margin, np.empty(0), res)
        outs.append((margin, res))
    assert all(np.array_equal(a, b) for a, b in zip(*outs, strict=True))
    res = outs[0][1]
    tr = pocli.controller.run(variant, f2, v, dt, engine="python")
    if res[5] == 0:  # a PC that never acts (its threshold is never crossed): a peak power of zero, and its sign
        power = tr.dissipated_J / dt
        assert res[3] == 0.0 and not power.any() and res[21] == np.count_nonzero(np.signbit(power))
    else:
        assert spec != "parallel:beta=35,v_max=0.05" and res[3] > 0.0
    # the saturation time: numpy's pairwise sum of dt over the clamped samples (zeros elsewhere)
    sat = tr.saturated
    assert res[6] == sat.sum() and res[20] == np.sum(np.where(sat, dt, 0.0))
    assert sat.any() or "f_max=2," not in spec + ","  # f_max=2 clamps on this run


def test_a_figures_only_variant_runs_its_trace_when_read(write_run: WriteRun) -> None:
    result = pocli.audit_file(write_run(_cols(4000, False), _net("into", False)))
    variant = PCVariant.from_spec("series:beta=35,f_max=20")
    with _compiled_from(2):
        got = replay(result, ["ve"], [variant])
    (vr,) = got.variants
    if _compiled_passes() is not None:
        assert "trace" not in vr.__dict__
    ref = pocli.controller.run(variant, result.bound.port("ve.p").force[:, 0], result.bound.port("ve.p").velocity[:, 0],
                               result.observation.clock.dt_s)  # fmt: skip
    assert np.array_equal(vr.trace.fpc, ref.fpc) and vr.trace is vr.trace  # run once, then kept
    assert np.array_equal(vr.pc_force(), ref.fpc)
    series = got.to_dict(series=True)["variants"][0]["series"]
    assert series["pc_force_N"] == ref.fpc.tolist()
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        vr.nothing  # noqa: B018


@pytest.mark.parametrize("spec", ["series:beta=35,f_max=2", "parallel", "hybrid:beta=35,f_max=20,v_max=0.05"])
def test_the_figures_pass_scans_its_margin_as_the_observer_does(spec: str) -> None:
    """replay._figures_loop and observer._scan share _scan_step: the same minimum and largest fall of the margin."""
    from pocli.observer import _scan

    cols = _cols(3000, False, seed=11)
    f2, v, dt = cols["fx"], cols["vx"], np.full(3000, 1e-3)
    ipar, fpar = _params(PCVariant.from_spec(spec))
    margin, res, out = np.zeros(3000), np.empty(22), np.empty(6)
    _figures_only(f2, v, dt, ipar, fpar, _Scratch().plans(3000), False, margin, np.empty(0), res)
    _scan(margin, out)
    assert (out[0], out[1], out[2], out[3], out[4]) == (res[11], res[10], res[12], res[13], res[14])
    assert res[12] > 0.0  # the margin falls somewhere (the test can fail on the fall's ends)


def test_inline_into_lets_compiled_inline_a_plain_helper() -> None:
    pytest.importorskip("numba")
    from pocli._jit import compiled, inline_into

    inline_into(_sum_twice, _twice)
    fn = compiled(_sum_twice)
    a = np.array([1.0, -2.5, 4.0])
    assert fn is not _sum_twice and fn(a) == _sum_twice(a) == 5.0


def _twice(x: float) -> float:
    return 2.0 * x


def _sum_twice(a: np.ndarray) -> float:
    s = 0.0
    for x in a:
        s += _twice(x)
    return s


def test_pick_is_a_conditional_expression() -> None:
    from pocli.controller import _pick

    assert _pick(True, 1.5, -0.0) == 1.5 and math.copysign(1.0, _pick(False, 1.5, -0.0)) == -1.0
