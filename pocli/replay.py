"""Offline replay of passivity-controller variants on a recorded run (DESIGN.md §3).

The PC sits at the one open port of the chosen block or sub-network (Sec. II-B:
one PC at the input port of an open-ended network); its PO is the energy into
the sub-network through that port, which equals the sum of the blocks' observers
(eqs. 10-12).

**Replay is open-loop**: the recorded motion does not respond to the PC force.
The figures say what each variant would have done on *this* trajectory (how hard
it pushes, how much it dissipates, whether its limits let energy through), not how
the closed loop would then have moved; closed-loop effects come from
``pocli simulate``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, cast

import numpy as np
import numpy.typing as npt

from pocli._jit import compiled, use_compiled
from pocli._toml import read_toml
from pocli.auditing import SCHEMA_VERSION, AuditResult, audit_file, network_origin
from pocli.controller import (
    PCTrace,
    PCVariant,
    TwoPortTrace,
    _check_inputs,
    _compiled_kernel,
    _huge_empty,
    _lean_step,
    _params,
    _pick,
    check_two_port_variant,
    run,
    run_two_port,
)
from pocli.errors import UsageError
from pocli.observer import (
    Figures,
    Interval,
    Tolerances,
    _scan_step,
    active_intervals,
    energy,
    figures,
    flow,
    port_power,
    verdict,
)

if TYPE_CHECKING:
    import pandas as pd

    from pocli.counterfactual import ClosedLoopResult

__all__ = [
    "BEST_RULE",
    "ReplayResult",
    "TwoPortReplayResult",
    "TwoPortVariantResult",
    "VariantResult",
    "load_variants",
    "open_ports",
    "replay",
    "replay_file",
    "replay_two_port",
    "select_port",
]

FloatArray = npt.NDArray[np.float64]

BEST_RULE = (
    "the variants whose controlled port stays passive (above its threshold) qualify; among them the one with "
    "the lowest peak PC power wins (comparable across series and parallel PCs), then the least energy "
    "dissipated (the PC should only take what it must)"
)
_VERDICT_RANK = {"passive": 0, "marginal": 1, "active": 2}


@dataclass
class VariantResult:
    """What one PC variant would have done on the recorded trajectory.

    ``trace`` is the variant's :class:`PCTrace`. :func:`replay` computes most
    variants' figures in one pass without it (``rerun`` set); it is then run
    again, with the same numbers, when first read (``--series``, ``--html``).
    """

    variant: PCVariant
    trace: PCTrace = field(repr=False, compare=False)
    sign: float
    pc_force_peak_N: float
    pc_force_rms_N: float
    pc_velocity_peak: float
    pc_power_peak_W: float
    pc_energy_dissipated_J: float
    active_fraction: float
    saturation_time_s: float
    undissipated_J: float
    after: Figures
    rerun: Callable[[], PCTrace] | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.rerun is not None:
            del self.__dict__["trace"]  # run on first read (__getattr__)

    def __getattr__(self, name: str) -> Any:
        rerun = self.__dict__.get("rerun")
        if name != "trace" or rerun is None:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        tr = rerun()
        self.__dict__["trace"] = tr
        return tr

    @property
    def name(self) -> str:
        return self.variant.name

    @property
    def verdict_after(self) -> str:
        return self.after.verdict

    def pc_force(self) -> FloatArray:
        """The PC force in the log's force convention (the port's declared direction)."""
        return self.trace.fpc * self.sign

    def to_dict(self, series: bool = False, t_s: FloatArray | None = None) -> dict[str, Any]:
        d: dict[str, Any] = {
            "name": self.name,
            "variant": self.variant.to_dict(),
            "spec": self.variant.to_spec(),
            "pc_force_peak_N": self.pc_force_peak_N,
            "pc_force_rms_N": self.pc_force_rms_N,
            "pc_velocity_peak": self.pc_velocity_peak,
            "pc_power_peak_W": self.pc_power_peak_W,
            "pc_energy_dissipated_J": self.pc_energy_dissipated_J,
            "active_fraction": self.active_fraction,
            "saturation_time_s": self.saturation_time_s,
            "undissipated_J": self.undissipated_J,
            "energy_min_after_J": self.after.energy_min_J,
            "generated_max_after_J": self.after.generated_max_J,
            "verdict_after": self.verdict_after,
            "after": self.after.to_dict(),
        }
        if series:
            tr = self.trace
            d["series"] = {
                "t_s": _list(t_s) if t_s is not None else [],
                "pc_force_N": _list(self.pc_force()),
                "alpha": _list(tr.alpha),
                "po_J": _list(tr.energy_J),
                "controlled_energy_J": _list(tr.controlled_energy_J),
                "threshold_J": _list(tr.threshold_J),
                "carried_J": _list(tr.carried_J),
            }
        return d


def _list(a: npt.NDArray[Any] | None) -> list[Any]:
    return [] if a is None else np.asarray(a).tolist()


@dataclass
class ReplayResult:
    """Variants replayed at one port; ``audit`` is the audit of the same run without them."""

    audit: AuditResult
    blocks: list[str]
    port: str
    before: Figures
    variants: list[VariantResult]
    closed_loop: ClosedLoopResult | None = None
    """The variants re-simulated in the loop identified from the run (``pocli replay --closed-loop``)."""

    @property
    def best(self) -> VariantResult | None:
        """The best variant by :data:`BEST_RULE`, or None when none keeps the port passive."""
        return _best(self.variants)

    def to_dict(self, series: bool = False) -> dict[str, Any]:
        doc = _document(self.audit, self.blocks, {"port": self.port}, self.before, self.variants, series)
        if self.closed_loop is not None:
            self.closed_loop.annotate(doc)
        return doc

    def to_json(self, series: bool = False, indent: int | None = 2) -> str:
        return _json(self.to_dict(series), indent)

    def to_frame(self) -> pd.DataFrame:
        """One row per variant with its figures (pandas)."""
        import pandas as pd

        rows = []
        for v in self.variants:
            d = v.to_dict()
            d.pop("variant")
            d.pop("after")
            rows.append(d)
        return pd.DataFrame(rows).set_index("name")


_V = TypeVar("_V", "VariantResult", "TwoPortVariantResult")


def _best(variants: list[_V]) -> _V | None:
    """The best of ``variants`` by :data:`BEST_RULE`, or None when none keeps its port(s) passive."""
    ok = [v for v in variants if v.verdict_after != "active"]
    if not ok:
        return None
    return min(ok, key=lambda v: (_VERDICT_RANK[v.verdict_after], v.pc_power_peak_W, v.pc_energy_dissipated_J))


def _document(
    audit: AuditResult,
    blocks: list[str],
    where: dict[str, Any],
    before: Figures,
    variants: list[_V],
    series: bool,
) -> dict[str, Any]:
    """The replay JSON (docs/schema.md): ``where`` names the port (one-port) or the ports (two-port)."""
    clock = audit.observation.clock
    best = _best(variants)
    return {
        "schema_version": SCHEMA_VERSION,
        "kind": "replay",
        "source": audit.source,
        "network_source": audit.network.source,
        "network_origin": network_origin(audit.network),
        "open_loop": True,
        "note": "open-loop replay: the recorded motion does not respond to the PC force",
        "blocks": list(blocks),
        **where,
        "duration_s": audit.duration_s,
        "samples": audit.samples,
        "max_gap_s": clock.max_gap_s if np.isfinite(clock.max_gap_s) else None,
        "gaps_split": int(clock.gaps.size),
        "before": before.to_dict(),
        "best": best.name if best else None,
        "best_rule": BEST_RULE,
        "variants": [v.to_dict(series, clock.t_s if series else None) for v in variants],
    }


def _json(doc: dict[str, Any], indent: int | None) -> str:
    import json

    return json.dumps(doc, indent=indent, allow_nan=False)


def open_ports(result: AuditResult, blocks: list[str]) -> list[tuple[str, float]]:
    """The open ports of the sub-network ``blocks``, each with its sign (+1 ``into``, -1 ``out``)."""
    net = result.network
    names = {b.name for b in net.blocks}
    for b in blocks:
        if b not in names:
            from difflib import get_close_matches

            close = get_close_matches(b, sorted(names), n=3)
            hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
            raise UsageError(
                f"--block {b!r}: no such block in {net.source!r}{hint}; blocks: {', '.join(sorted(names))}"
            )
    chosen = set(blocks)
    inside: set[str] = set()
    for c in net.connections:
        if c.a.split(".")[0] in chosen and c.b.split(".")[0] in chosen:
            inside.update((c.a, c.b))
    return [(p.key, p.sign) for b in net.blocks if b.name in chosen for p in b.ports if p.key not in inside]


def _port_count_error(blocks: list[str], ports: list[tuple[str, float]], want: str) -> UsageError:
    listed = ", ".join(k for k, _ in ports) or "none"
    return UsageError(
        f"--block {','.join(blocks)}: {want}, found {len(ports)} open ports ({listed}); add the blocks "
        "connected to the others (--block a,b) so that one or two ports remain"
    )


def select_port(result: AuditResult, blocks: list[str]) -> tuple[str, float]:
    """The one open port of the sub-network ``blocks`` and its sign (+1 ``into``, -1 ``out``)."""
    ports = open_ports(result, blocks)
    if len(ports) != 1:
        raise _port_count_error(blocks, ports, "a one-port PC needs exactly one open port of the chosen sub-network")
    return ports[0]


def replay(result: AuditResult, blocks: list[str], variants: list[PCVariant]) -> ReplayResult:
    """Replay each variant at the open port of ``blocks`` of an audited run (open-loop)."""
    if not variants:
        raise UsageError("no PC variant to replay; give --variant SPEC or --variants FILE.toml")
    names = [v.name for v in variants]
    for n in names:
        if names.count(n) > 1:
            raise UsageError(f"two variants are named {n!r}; give each a distinct name")
    key, sign = select_port(result, blocks)
    bound = result.bound
    bp = bound.port(key)
    obs = result.observation
    clock = obs.clock
    dt = clock.dt_s
    f2 = bp.force if bp.dim > 1 else bp.force[:, 0]
    if sign != 1.0:  # x * 1.0 == x exactly: no copy for an "into" port
        f2 = f2 * sign
    v = bp.velocity if bp.dim > 1 else bp.velocity[:, 0]
    e_sub = obs.port_energy[key]
    if bp.port.observer != "velocity":
        # The replayed PC runs on the eq. 3 PO (a position-based PC is a variant's choice): its "before" is that PO
        # too, not the audit's position-based figures of the port.
        e_sub = energy(port_power(bp.force[:, 0] if bp.dim == 1 else bp.force, v, sign), clock, overwrite=True)
        before = figures(",".join(blocks), "subnetwork", e_sub, None, clock.t_s, result.tolerances)
    else:
        before = _before(result, key, ",".join(blocks), e_sub)
    # Over a time gap the clock's dt is 0 (docs/method.md): the kernel takes it as "no step" (no energy, no PC
    # action), but run's own dt > 0 check would refuse it, so the finiteness half of that check is made here.
    gapped = clock.gaps.size > 0
    if gapped and not (np.isfinite(f2).all() and np.isfinite(v).all()):
        raise UsageError("f2 and v must be finite; clean the recording (NaN or inf found)")
    live = dt > 0.0 if gapped else None
    scratch = _Scratch()
    out = []
    for variant in variants:
        x = None
        if variant.observer == "position":
            if bp.position is None:
                raise UsageError(
                    f"variant {variant.name!r}: observer=position needs the position of the port {key!r}; "
                    f'add position = "x" to it in {result.network.source!r}'
                )
            x = bp.position[:, 0] if bp.dim == 1 else bp.position

        def trace(variant: PCVariant = variant, x: FloatArray | None = x) -> PCTrace:
            return run(variant, f2, v, dt, check=not gapped, x=x)

        # Figures only (no per-sample array) where the one-pass kernel applies; the trace is run when first read.
        lean = _lean(variant, x, f2, len(dt))
        tol = result.tolerances
        only = _figures_without_trace(variant, f2, v, dt, gapped, scratch, clock.t_s, tol) if lean else None
        if only is not None:
            (_, _, peak_f, rms_f, peak_v, power, n_acting, sat_s, dissipated), after, carried = only
            acting = float(n_acting) / max(len(dt), 1)
            no_trace = cast(PCTrace, None)
            row = (variant, no_trace, sign, peak_f, rms_f, peak_v, power, dissipated, acting, sat_s, carried, after)
            out.append(VariantResult(*row, rerun=trace))
            continue
        tr = trace()
        # the fused passes are checked against the numpy reference for the eq. 3 PC; a position-based PC takes the
        # reference itself
        fast = _figures_fused(variant, tr, dt, gapped, scratch) if x is None else None
        if fast is None:
            fast = _figures_numpy(tr, dt, live)
        margin, flow_J, peak_f, rms_f, peak_v, power, n_acting, sat_s, dissipated = fast
        after = figures(variant.name, "controlled", margin, flow_J, clock.t_s, result.tolerances)
        del margin, fast
        out.append(
            VariantResult(
                variant=variant,
                trace=tr,
                sign=sign,
                pc_force_peak_N=peak_f,
                pc_force_rms_N=rms_f,
                pc_velocity_peak=peak_v,
                pc_power_peak_W=power,
                pc_energy_dissipated_J=dissipated,
                active_fraction=float(n_acting) / max(len(tr), 1),
                saturation_time_s=sat_s,
                undissipated_J=tr.carried_final_J,
                after=after,
            )
        )
    return ReplayResult(result, list(blocks), key, before, out)


def _before(result: AuditResult, key: str, name: str, e_sub: FloatArray) -> Figures:
    """The sub-network's figures before control: the audit's own figures of port ``key`` when they apply.

    The sub-network's PO is the energy through its one open port, which the
    audit has already scanned (``figures(key, "port", e_sub, ...)``); those
    figures depend on the tolerances only through ``tol_J`` and the verdict, so
    they are reused, renamed, when both agree with ``result.tolerances`` (the
    same numbers as computing them again, without two passes over the run).
    """
    tol = result.tolerances
    fig = next((f for f in result.observation.ports if f.name == key), None)
    if (
        fig is not None
        and fig.storage is None
        and fig.tol_J == tol.tol_J(fig.flow_J)
        and fig.verdict == verdict(fig.energy_min_J, fig.flow_J, tol)
    ):
        intervals = list(fig.active_intervals)
        # only the figures `figures()` computes: none of the port's extras (axes, observer, window, storage)
        return Figures(
            name, "subnetwork", fig.verdict, fig.energy_final_J, fig.energy_min_J, fig.energy_min_time_s,
            fig.generated_max_J, fig.generated_max_start_s, fig.generated_max_end_s, fig.flow_J, fig.tol_J, intervals,
        )  # fmt: skip
    return figures(name, "subnetwork", e_sub, None, result.observation.clock.t_s, tol)


# The figures of one variant: (margin E + d - Eth, flow of E + d, peak |fpc|, RMS fpc, peak |vpc|,
# peak PC power, samples acting, saturated time, energy dissipated).
_Fig = tuple[FloatArray, float, float, float, float, float, int, float, float]


def _figures_numpy(tr: PCTrace, dt: FloatArray, live: npt.NDArray[np.bool_] | None) -> _Fig:
    """A variant's figures from the trace's arrays with numpy (any shape; the reference for the fused pass)."""
    fpc = tr.fpc if tr.fpc.ndim == 1 else np.linalg.norm(tr.fpc, axis=1)
    vpc = tr.vpc if tr.vpc.ndim == 1 else np.linalg.norm(tr.vpc, axis=1)
    controlled = tr.controlled_energy_J
    threshold = tr.threshold_J
    if controlled.ndim > 1:  # per-axis POs: the port's total against the summed thresholds
        controlled = controlled.sum(axis=1)
        threshold = threshold.sum(axis=1)
    margin = controlled - threshold
    saturated = tr.saturated if tr.saturated.ndim == 1 else tr.saturated.any(axis=1)  # per axis: any clamped
    return (
        margin,
        flow(controlled),
        float(np.max(np.abs(fpc))) if fpc.size else 0.0,
        float(np.sqrt(np.mean(fpc**2))) if fpc.size else 0.0,
        float(np.max(np.abs(vpc))) if vpc.size else 0.0,
        _peak_power(tr.dissipated_J, dt, live),
        int(np.count_nonzero(tr.mode)),
        float(np.sum(np.where(saturated, dt, 0.0))),
        float(np.sum(tr.dissipated_J)),
    )


class _Scratch:
    """Work arrays of n floats, allocated once per replay and shared by its variants."""

    def __init__(self) -> None:
        self.arrays: dict[str, FloatArray] = {}
        self.plan: tuple[npt.NDArray[np.int64], ...] = ()
        self.plan_n = -1
        self.falls = False  # the last figures-only variant's margin fell by more than its tolerance

    def get(self, name: str, n: int, dtype: type[np.generic] = np.float64) -> Any:
        a = self.arrays.get(name)
        if a is None or a.shape[0] != n:
            a = _huge_empty((n, 1), dtype)[:, 0]
            self.arrays[name] = a
        return a

    def plans(self, n: int) -> tuple[npt.NDArray[np.int64], ...]:
        """The pairwise plans (:func:`_pairwise_plan`) of n numbers and of n - 1: ``(lens, merges, ...)``."""
        if self.plan_n != n:
            fns = _compiled_passes()
            make = fns[3] if fns is not None else _pairwise_plan
            out = []
            for size in (n, n - 1):
                lens = np.empty(size // 64 + 2, np.int64)
                merges = np.empty(size // 64 + 2, np.int64)
                k = make(size, lens, merges)
                out += [lens[:k], merges[:k]]
            self.plan = tuple(out)
            self.plan_n = n
        return self.plan


def _figures_fused(variant: PCVariant, tr: PCTrace, dt: FloatArray, gapped: bool, scratch: _Scratch) -> _Fig | None:
    """:func:`_figures_numpy` in two compiled passes over a one-PO, one-axis trace (None: not that case).

    Every per-sample number is the same float operation as numpy's, and each
    sum that numpy computes pairwise (the RMS, the energy dissipated, the flow)
    is numpy's pairwise summation of the same numbers in the same tree
    (:func:`_leaf_sum`): the result is bit for bit the reference's, without
    the arrays of squares and differences. A maximum is exact in any order
    except for the sign of a zero, so a peak power of 0 (or a non-finite one)
    is recomputed with numpy.
    """
    n = len(tr)
    if tr.v.ndim != 1 or tr.gain.ndim != 1 or n < 2 or not use_compiled(n, "pc"):
        return None
    fns = _compiled_passes()
    if fns is None:
        return None
    first, flow_pass = fns[:2]
    series = variant.causality != "parallel"
    para = variant.causality != "series"
    has_thr = variant.beta > 0
    inf = math.inf
    margin = scratch.get("margin", n)
    controlled = scratch.get("controlled", n) if has_thr else margin  # E + d; the margin itself when Eth = 0
    res = np.empty(10)
    lens, merges, flens, fmerges = scratch.plans(n)
    _quiet(
        first, tr.gain, tr.energy_J, tr.threshold_J, tr.dissipated_po_J, tr.flags, tr.f2, tr.v, dt,
        series, para, has_thr, gapped,
        inf if variant.f_max is None else float(variant.f_max),
        inf if variant.v_max is None else float(variant.v_max),
        lens, merges, margin, controlled, res,
    )  # fmt: skip
    sum_absd = _quiet(flow_pass, controlled, flens, fmerges)
    peak_f, peak_v, c0, power, n_live, n_acting, _, sum_sq, sum_d, sat_s = (float(x) for x in res)
    flow_J = float(abs(np.float64(c0)) + sum_absd)
    rms_f = math.sqrt(sum_sq / n) if series else 0.0
    if n_live == 0.0:
        power = 0.0
    elif not (power != 0.0 and math.isfinite(power)):
        live = dt > 0.0 if gapped else None
        power = _peak_power(tr.dissipated_J, dt, live)
    return margin, flow_J, peak_f, rms_f, peak_v, power, int(n_acting), sat_s, sum_d


_PASSES: list[tuple[Callable[..., Any], ...]] = []


def _compiled_passes() -> tuple[Callable[..., Any], ...] | None:
    """The compiled :func:`_first_pass`, :func:`_flow_pass`, :func:`_figures_only` and :func:`_pairwise_plan`
    (None without numba)."""
    if _PASSES:
        return _PASSES[0]
    first = compiled(_first_pass)
    if first is _first_pass or _compiled_kernel() is None:  # the latter registers the PC's helpers for inlining
        return None
    from numba.extending import register_jitable

    from pocli._jit import njit_cached

    register_jitable(inline="always")(_leaf_sum)
    register_jitable(inline="always")(_push)
    register_jitable(inline="always")(_push_leaves)
    register_jitable(inline="always")(_port_outputs)
    register_jitable(inline="always")(_scan_step)
    register_jitable(inline="always")(_figures_loop)
    only = njit_cached(_figures_only, error_model="numpy")  # the PC kernel's division model (every one guarded)
    fns = (first, compiled(_flow_pass), only, compiled(_pairwise_plan))
    _PASSES.append(fns)
    return fns


_ALMOST = 1.0 - 1e-5  # below this fraction of the peak power times dt, d / dt cannot pass the peak
_BLOCK = 128  # numpy's PW_BLOCKSIZE: its pairwise sum adds runs of at most 128 numbers with 8 accumulators


def _pairwise_plan(n: int, lens: npt.NDArray[np.int64], merges: npt.NDArray[np.int64]) -> int:
    """The order of numpy's pairwise sum of ``n`` numbers, as leaves in order (numba-compilable).

    numpy halves a run of more than 128 numbers (the first half rounded down
    to a multiple of 8) until each leaf holds at most 128 (:func:`_leaf_sum`),
    then adds the halves' sums bottom up. Leaf ``j`` holds the next
    ``lens[j]`` numbers; after its sum is pushed onto a stack of partial sums,
    ``merges[j]`` times the top two are replaced by their sum (lower + upper).
    Returns the number of leaves (``lens`` and ``merges`` hold at least
    ``n // 64 + 1``: every leaf but a lone one holds 64 numbers or more).
    """
    st_lo = np.empty(64, np.int64)
    st_n = np.empty(64, np.int64)
    st_stage = np.empty(64, np.int64)
    sp = 1
    j = 0
    st_lo[0], st_n[0], st_stage[0] = 0, n, 0
    while sp > 0:
        lo = st_lo[sp - 1]
        m = st_n[sp - 1]
        stage = st_stage[sp - 1]
        if m <= _BLOCK:
            lens[j] = m
            merges[j] = 0
            j += 1
            sp -= 1
        else:
            half = m // 2
            half -= half % 8
            if stage == 0:
                st_stage[sp - 1] = 1
                st_lo[sp], st_n[sp], st_stage[sp] = lo, half, 0
                sp += 1
            elif stage == 1:
                st_stage[sp - 1] = 2
                st_lo[sp], st_n[sp], st_stage[sp] = lo + half, m - half, 0
                sp += 1
            else:
                merges[j - 1] += 1
                sp -= 1
    return j


def _leaf_sum(t: FloatArray, m: int) -> float:
    """numpy's pairwise sum of ``t[:m]``, ``m <= 128`` (its leaf: 8 accumulators, then the rest in order)."""
    if m < 8:
        res = 0.0
        for k in range(m):
            res += t[k]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7]
    k = 8
    top = m - m % 8
    while k < top:
        r0 += t[k]
        r1 += t[k + 1]
        r2 += t[k + 2]
        r3 += t[k + 3]
        r4 += t[k + 4]
        r5 += t[k + 5]
        r6 += t[k + 6]
        r7 += t[k + 7]
        k += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while k < m:
        res += t[k]
        k += 1
    return float(res)


def _push(vals: FloatArray, depth: int, x: float, merges: int) -> int:
    """Push a leaf's sum ``x`` onto the stack ``vals[:depth]`` of partial sums, then ``merges`` times replace the
    top two by their sum (:func:`_pairwise_plan`); returns the new depth (numba-compilable)."""
    vals[depth] = x
    depth += 1
    for _ in range(merges):
        vals[depth - 2] = vals[depth - 2] + vals[depth - 1]
        depth -= 1
    return depth


def _push_leaves(
    v_sq: FloatArray,
    v_s: FloatArray,
    v_d: FloatArray,
    depth: int,
    t_sq: FloatArray,
    t_s: FloatArray,
    t_d: FloatArray,
    m: int,
    merges: int,
    sq: bool,
    sat: bool,
) -> int:
    """:func:`_push` one leaf of ``m`` numbers onto each of the figures' three sums: ``fpc**2`` (0.0 unless ``sq``),
    the saturated samples' dt (0.0 unless one of them saturated: the sum of a leaf of zeros) and ``d``."""
    _push(v_sq, depth, _leaf_sum(t_sq, m) if sq else 0.0, merges)
    _push(v_s, depth, _leaf_sum(t_s, m) if sat else 0.0, merges)
    return _push(v_d, depth, _leaf_sum(t_d, m), merges)


def _port_outputs(
    gain: float, mode: int, v: float, f2: float, f_max: float, v_max: float, series: bool, para: bool
) -> tuple[float, float]:
    """One sample's series PC force and parallel PC speed as :class:`PCTrace` forms them: ``fpc = alpha v``
    clamped to ``f_max`` and ``min(|f2 / alpha|, v_max)`` (0.0 for an element the causality lacks)."""
    x = 0.0
    y = 0.0
    if series:
        a = _pick(mode == 1, gain, 0.0)
        x = a * v
        x = max(x, -f_max)
        x = min(x, f_max)
    if para:
        g = _pick(mode == 2, gain, 0.0)
        y = min(abs(g * f2), v_max)
    return x, y


def _first_pass(
    gain: FloatArray,
    energy: FloatArray,
    thr: FloatArray,
    diss: FloatArray,
    flags: npt.NDArray[np.int8],
    f2: FloatArray,
    v: FloatArray,
    dt: FloatArray,
    series: bool,
    para: bool,
    has_thr: bool,
    gapped: bool,
    f_max: float,
    v_max: float,
    lens: npt.NDArray[np.int64],
    merges: npt.NDArray[np.int64],
    margin: FloatArray,
    controlled: FloatArray,
    res: FloatArray,
) -> None:
    """The per-sample work of :func:`_figures_numpy` for one PO and one axis (numba-compilable).

    Writes ``controlled = E + d`` and ``margin = (E + d) - Eth`` (they may be
    one array when there is no threshold); ``res = [max |fpc|, max |vpc|,
    E(0) + d(0), max d/dt over live steps, live steps, acting, saturated,
    sum fpc**2, sum d, sum of dt where saturated]``, the sums in numpy's pairwise order: the samples are
    visited leaf by leaf of :func:`_pairwise_plan` (``lens``, ``merges``: the
    plan of n numbers).
    """
    peak_f = 0.0
    peak_v = 0.0
    power = -math.inf
    n_live = 0
    n_acting = 0
    n_sat = 0
    t_sq = np.empty(_BLOCK)
    t_d = np.empty(_BLOCK)
    t_s = np.empty(_BLOCK)
    v_sq = np.empty(64)
    v_d = np.empty(64)
    v_s = np.empty(64)
    vp = 0
    lo = 0
    for j in range(lens.shape[0]):
        m = lens[j]
        sat0 = n_sat
        for k in range(m):
            i = lo + k
            code = flags[i]
            mode = code & 3
            if mode != 0:
                n_acting += 1
            if code >= 4:
                n_sat += 1
            t_s[k] = dt[i] if code >= 4 else 0.0
            x, y = _port_outputs(gain[i], mode, v[i], f2[i], f_max, v_max, series, para)
            t_sq[k] = x * x
            peak_f = max(peak_f, abs(x))
            peak_v = max(peak_v, y)
            d = diss[i]
            t_d[k] = d
            c = energy[i] + d
            controlled[i] = c
            if has_thr:
                margin[i] = c - thr[i]
            h = dt[i]
            if not gapped or h > 0.0:
                p = d / h
                n_live += 1
                if p > power or math.isnan(p):
                    power = p
        vp = _push_leaves(v_sq, v_s, v_d, vp, t_sq, t_s, t_d, m, merges[j], series, n_sat > sat0)
        lo += m
    res[0] = peak_f
    res[1] = peak_v
    res[2] = energy[0] + diss[0]
    res[3] = power
    res[4] = n_live
    res[5] = n_acting
    res[6] = n_sat
    res[7] = v_sq[0]
    res[8] = v_d[0]
    res[9] = v_s[0]


def _flow_pass(c: FloatArray, lens: npt.NDArray[np.int64], merges: npt.NDArray[np.int64]) -> float:
    """numpy's ``np.abs(np.diff(c)).sum()`` without the array (numba-compilable; the plan of n - 1 numbers)."""
    t = np.empty(_BLOCK)
    vals = np.empty(64)
    vp = 0
    lo = 0
    for j in range(lens.shape[0]):
        m = lens[j]
        for k in range(m):
            t[k] = abs(c[lo + k + 1] - c[lo + k])
        vp = _push(vals, vp, _leaf_sum(t, m), merges[j])
        lo += m
    return float(vals[0])


def _figures_loop(
    f2: FloatArray,
    v: FloatArray,
    dt: FloatArray,
    plan: tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64]],
    margin: FloatArray,
    pw: FloatArray,
    res: FloatArray,
    pars: tuple[bool, float, float, float, tuple[float, float, float, float, float, float]],
    caus: int,
    has_lim: bool,
    has_thr: bool,
    gapped: bool,
) -> None:
    """The PC of :func:`pocli.controller._lean_loop` and every figure of :func:`_figures_fused` in one pass.

    The same float operations as the kernel and then the figures' passes, in
    the same order, on values that stay in registers: no per-sample array is
    written but two optional ones, each unless it is empty: ``margin`` the
    margin ``(E + d) - Eth`` (for the zig-zag of its active intervals) and
    ``pw[:live steps]`` the PC power ``d / dt`` of the live steps (for
    numpy's ``max`` of it, when that is a zero of either sign). ``plan`` is the pairwise plan of n numbers (the
    sums of fpc**2, d and the saturated samples' dt) and that of n - 1 (the flow, ``|diff(E + d)|``).
    ``res`` (see :func:`_figures_only`) gets the figures and the final state.
    """
    lens, merges, flens, fmerges = plan
    lims = pars[4]
    f_max = lims[4]
    v_max = lims[5]
    series = caus != 1
    para = caus != 0
    write_margin = margin.shape[0] > 0
    write_pw = pw.shape[0] > 0
    inf = math.inf
    t_sq = np.zeros(_BLOCK)
    t_d = np.empty(_BLOCK)
    t_f = np.empty(_BLOCK)
    t_s = np.empty(_BLOCK)
    v_sq = np.empty(64)
    v_d = np.empty(64)
    v_f = np.empty(64)
    v_s = np.empty(64)
    vp = 0
    fvp = 0
    fj = 0
    fk = 0
    f_len = flens[0] if flens.shape[0] else 0  # the length of the flow's current leaf
    c = 0.0
    q = 0.0
    time = 0.0
    hmin = inf
    peak_f = 0.0
    peak_v = 0.0
    power = -inf
    n_live = 0
    neg0 = 0
    n_acting = 0
    n_sat = 0
    e_min = inf
    i_min = 0
    run_max = -inf
    run_i = 0
    best = 0.0
    b_start = -1
    b_end = -1
    c0 = 0.0
    prev = 0.0
    mg = 0.0
    cp = 0.0
    dd = 0.0
    qn = 0.0
    flag = 0
    lo = 0
    for j in range(lens.shape[0]):
        m = lens[j]
        sat0 = n_sat
        for k in range(m):
            i = lo + k
            u = np.uint64(i)  # an unsigned index: numba's loads then skip the negative-index wraparound
            # the PC: _lean_loop's step, one axis (_reduce's d == 1 case)
            h = dt[u]
            time += h
            hmin = min(hmin, h)
            fi = f2[u]
            vi = v[u]
            p_in = fi * vi
            cp, qn, dd, gain, flag = _lean_step(c, q, p_in, vi * vi, fi * fi, abs(vi), abs(fi), h, pars, caus, has_lim)
            c = cp + dd
            q = qn
            # the figures: _first_pass on this sample
            mode = flag & 3
            n_acting += mode != 0
            n_sat += flag >= 4
            t_s[k] = _pick(flag >= 4, h, 0.0)
            x, y = _port_outputs(gain, mode, vi, fi, f_max, v_max, series, para)
            t_sq[k] = x * x
            peak_f = max(peak_f, abs(x))
            peak_v = max(peak_v, y)
            t_d[k] = dd
            # branch-free from here (selects): a mispredicted branch costs more than the arithmetic
            live = (not gapped) | (h > 0.0)
            # The division only where d / h may pass the peak: where d <= (1 - 1e-5) power h, rounded (a relative
            # error < 1e-15 unless that product is tiny), d / h rounds to at most power. (d >= 0; power is -inf
            # until the first live step.)
            bound = _ALMOST * power * h
            if write_pw or (live and (dd > bound or bound < 1e-290)):
                # the caller falls back to the trace if a figure is not finite: p is no NaN. A zero d is its own
                # power (d / h with h > 0 at a live step; a step that is not live does not count): no division
                # at the samples where the PC is idle, where the peak is still a zero (a PC that never acts).
                if dd != 0.0:
                    p = dd / h
                else:
                    p = dd
                if write_pw:
                    pw[n_live] = p  # overwritten by the next live step unless this one is live
                power = p if live and p > power else power
                # -0.0 powers: while the peak is -inf or a zero, every live step's power is computed here
                neg0 += live and p == 0.0 and math.copysign(1.0, p) < 0.0
            n_live += live
            # the controlled PO's margin (E + d) - Eth: pocli.observer._scan's step on it (finite: e_min = inf is e[0])
            mg = c - (-qn if has_thr else 0.0)
            if write_margin:
                margin[u] = mg
            e_min, i_min, run_max, run_i, best, b_start, b_end = _scan_step(
                mg, i, e_min, i_min, run_max, run_i, best, b_start, b_end
            )
            # the flow of E + d: |c(i) - c(i-1)| into the pairwise sum of n - 1 numbers
            if i == 0:
                c0 = c
            else:
                t_f[np.uint64(fk)] = abs(c - prev)
                fk += 1
                if fk == f_len:
                    fvp = _push(v_f, fvp, _leaf_sum(t_f, fk), fmerges[fj])
                    fj += 1
                    fk = 0
                    f_len = flens[fj] if fj < flens.shape[0] else 0
            prev = c
        vp = _push_leaves(v_sq, v_s, v_d, vp, t_sq, t_s, t_d, m, merges[j], True, n_sat > sat0)
        lo += m
    # PCTrace.carried_final_J of the last sample
    short = ((-qn if has_thr else 0.0) - cp) - dd
    held = flag >= 4 or (flag & 3) == 0
    res[0] = peak_f
    res[1] = peak_v
    res[2] = c0
    res[3] = power
    res[4] = n_live
    res[5] = n_acting
    res[6] = n_sat
    res[7] = v_sq[0] if series else 0.0
    res[8] = v_d[0]
    res[9] = v_f[0]
    res[10] = e_min
    res[11] = i_min
    res[12] = best
    res[13] = b_start
    res[14] = b_end
    res[15] = mg
    res[16] = short if held and short > 0.0 else 0.0
    res[17] = c
    res[18] = time
    res[19] = hmin
    res[20] = v_s[0]
    res[21] = neg0


def _figures_only(
    f2: FloatArray,
    v: FloatArray,
    dt: FloatArray,
    ipar: npt.NDArray[np.int64],
    fpar: FloatArray,
    plan: tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64]],
    gapped: bool,
    margin: FloatArray,
    pw: FloatArray,
    res: FloatArray,
) -> None:
    """A one-axis, one-PO PC without window or reset and its replay figures, no trace (numba-compilable).

    ``ipar``, ``fpar`` as :func:`pocli.controller._params`; each causality,
    with and without a limit, gets a loop of its own (as the PC kernel's lean
    loop). ``res = [max |fpc|, max |vpc|, E(0) + d(0), max d/dt over live
    steps, live steps, acting, saturated, sum fpc**2, sum d, sum |diff(E +
    d)|, min margin, its index, largest fall of the margin, its start and end
    index, final margin, carried energy after the last sample, final C, final
    time, smallest dt, sum of dt where saturated, live steps whose power is -0.0 (counted while the peak power
    is a zero)]``.
    """
    caus = ipar[0]
    beta = fpar[0]
    f_max = fpar[1]
    v_max = fpar[4]
    lims = (fpar[3] * fpar[3], fpar[6] * fpar[6], fpar[2], fpar[5], f_max, v_max)
    pars = (True, beta, 1.0 / beta if beta > 0.0 else 0.0, fpar[7] * fpar[7], lims)  # one axis: |v| is the norm
    has_lim = f_max < math.inf or v_max < math.inf
    has_thr = beta > 0.0
    if caus == 0 and has_lim:
        _figures_loop(f2, v, dt, plan, margin, pw, res, pars, 0, True, has_thr, gapped)
    elif caus == 0:
        _figures_loop(f2, v, dt, plan, margin, pw, res, pars, 0, False, has_thr, gapped)
    elif caus == 1 and has_lim:
        _figures_loop(f2, v, dt, plan, margin, pw, res, pars, 1, True, has_thr, gapped)
    elif caus == 1:
        _figures_loop(f2, v, dt, plan, margin, pw, res, pars, 1, False, has_thr, gapped)
    elif has_lim:
        _figures_loop(f2, v, dt, plan, margin, pw, res, pars, 2, True, has_thr, gapped)
    else:
        _figures_loop(f2, v, dt, plan, margin, pw, res, pars, 2, False, has_thr, gapped)


def _lean(variant: PCVariant, x: FloatArray | None, f2: FloatArray, n: int) -> bool:
    """Whether :func:`_figures_only` applies: the PC kernel's lean loop on one axis, long enough to compile."""
    return (
        x is None
        and f2.ndim == 1
        and variant.axes == "total"
        and variant.window_s is None
        and variant.reset == "none"
        and n >= 2
        and use_compiled(n, "pc")
    )


def _figures_without_trace(
    variant: PCVariant, f2: FloatArray, v: FloatArray, dt: FloatArray, gapped: bool, scratch: _Scratch,
    t_s: FloatArray, tol: Tolerances,
) -> tuple[_Fig, Figures, float] | None:  # fmt: skip
    """A variant's figures, its ``after`` figures and carried energy from :func:`_figures_only` (None: not here).

    None when numba is missing, or when the figures need the trace after all:
    a figure is not finite (an overflow). A peak power of zero is the sign
    of its zeros when all have one (the pass counts the ``-0.0`` powers);
    when both ``+0.0`` and ``-0.0`` occur, numpy's ``max`` picks one by its
    order, so it is numpy's ``max`` of the powers, written in a second pass. The margin is
    written into ``scratch`` for the zig-zag of its active intervals, which
    runs only when the margin falls by more than its tolerance: in the same
    pass when the previous variant's did, else in a second pass.
    """
    fns = _compiled_passes()
    if fns is None:
        return None
    n = f2.shape[0]
    ipar, fpar = _params(variant)
    res = np.empty(22)
    # The margin is written when the previous variant needed it (a PO that falls), else only on a second pass.
    margin = scratch.get("margin", n) if scratch.falls else np.empty(0)
    none = np.empty(0)
    _quiet(fns[2], f2, v, dt, ipar, fpar, scratch.plans(n), gapped, margin, none, res)
    if not gapped and not (math.isfinite(res[17]) and math.isfinite(res[18]) and res[19] > 0.0):
        _check_inputs(f2, v, dt)  # run()'s check after the kernel: raises unless the sums merely overflowed
    if not np.isfinite(res).all():
        return None  # an overflow: the trace's figures, as numpy gives them
    peak_f, peak_v, c0, power, n_live, n_acting, _, sum_sq, sum_d, sum_absd = (float(r) for r in res[:10])
    e_min, i_min, gen, g0, g1, e_last, carried = (float(r) for r in res[10:17])
    sat_s = float(res[20])
    flow_J = float(abs(np.float64(c0)) + sum_absd)
    tol_J = tol.tol_J(flow_J)
    if n_live == 0.0:
        power = 0.0
    elif power == 0.0 and res[21] in (0.0, n_live):
        power = -0.0 if res[21] else 0.0  # every live power is a zero of this sign: so is numpy's max
    elif power == 0.0:
        # numpy's max of +0.0 and -0.0 depends on its order: the powers again, as the array it takes the max of
        pw = scratch.get("power", n)
        _quiet(fns[2], f2, v, dt, ipar, fpar, scratch.plans(n), gapped, none, pw, np.empty(22))
        power = float(np.max(pw[: int(n_live)]))
    series = variant.causality != "parallel"
    rms_f = math.sqrt(sum_sq / n) if series else 0.0
    t_start = float(t_s[0])
    # the zig-zag finds a fall only where the margin falls by more than tol_J: not at all unless gen does
    scratch.falls = gen > tol_J
    if scratch.falls and margin.size == 0:
        margin = scratch.get("margin", n)
        _quiet(fns[2], f2, v, dt, ipar, fpar, scratch.plans(n), gapped, margin, none, np.empty(22))
    falls = active_intervals(margin, tol_J) if scratch.falls else []
    intervals = [Interval(float(t_s[a]) if a >= 0 else t_start, float(t_s[b]), float(g)) for a, b, g in falls]
    after = Figures(
        variant.name, "controlled", verdict(e_min, flow_J, tol), e_last, e_min, float(t_s[int(i_min)]), gen,
        float(t_s[int(g0)]) if g0 >= 0 else t_start, float(t_s[int(g1)]) if g1 >= 0 else t_start, flow_J, tol_J,
        intervals,
    )  # fmt: skip
    fig: _Fig = (np.empty(0), flow_J, peak_f, rms_f, peak_v, power, int(n_acting), sat_s, sum_d)
    return fig, after, carried


def _quiet(fn: Callable[..., Any], *args: Any) -> Any:
    """Call a compiled pass; its first call compiles or loads the cache, and numba's IR inlining of the helpers
    warns and changes nothing (NumbaIRAssumptionWarning, as for the PC kernel): keep that out of the output."""
    from numba.core.errors import NumbaIRAssumptionWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumbaIRAssumptionWarning)
        return fn(*args)


def _peak_power(dissipated_J: FloatArray, dt: FloatArray, live: npt.NDArray[np.bool_] | None) -> float:
    """Peak PC power ``max d(n) / dt_n``, over the steps that were integrated (``live``; None: all)."""
    if live is not None:
        dissipated_J, dt = dissipated_J[live], dt[live]
    return float(np.max(dissipated_J / dt)) if dt.size else 0.0


def load_variants(path: str | Path) -> list[PCVariant]:
    """Read ``[[variant]]`` tables from a TOML file."""
    p = Path(path)
    data = read_toml(p, "variants file", UsageError)
    tables = data.get("variant")
    if not isinstance(tables, list) or not tables or not all(isinstance(t, dict) for t in tables):
        raise UsageError(f'variants file {str(p)!r} has no [[variant]] tables, e.g. [[variant]] causality = "series"')
    unknown = sorted(set(data) - {"variant"})
    if unknown:
        raise UsageError(
            f"variants file {str(p)!r} has the unknown table or key {unknown[0]!r}; it holds [[variant]] tables only"
        )
    out = []
    for i, t in enumerate(tables):
        try:
            out.append(PCVariant.from_dict(t))
        except UsageError as err:
            raise UsageError(f"variants file {str(p)!r}, [[variant]] #{i + 1}: {err}") from err
    return out


@dataclass
class TwoPortPCResult:
    """What the PC at one port of a two-port would have done (its share of the two-port PC's work)."""

    port: str
    sign: float
    pc_force_peak_N: float
    pc_force_rms_N: float
    pc_velocity_peak: float
    pc_power_peak_W: float
    pc_energy_dissipated_J: float
    active_fraction: float
    output: FloatArray  # the PC force (series) or velocity (parallel) in the log's convention

    def to_dict(self) -> dict[str, Any]:
        return {
            "port": self.port,
            "pc_force_peak_N": self.pc_force_peak_N,
            "pc_force_rms_N": self.pc_force_rms_N,
            "pc_velocity_peak": self.pc_velocity_peak,
            "pc_power_peak_W": self.pc_power_peak_W,
            "pc_energy_dissipated_J": self.pc_energy_dissipated_J,
            "active_fraction": self.active_fraction,
        }


@dataclass
class TwoPortVariantResult:
    """One variant placed at both ports of a two-port: the per-port PCs and the two-port's controlled PO."""

    variant: PCVariant
    trace: TwoPortTrace
    pcs: list[TwoPortPCResult]
    pc_energy_dissipated_J: float
    after: Figures

    @property
    def name(self) -> str:
        return self.variant.name

    @property
    def verdict_after(self) -> str:
        return self.after.verdict

    @property
    def pc_force_peak_N(self) -> float:
        return max(pc.pc_force_peak_N for pc in self.pcs)

    @property
    def pc_power_peak_W(self) -> float:
        return max(pc.pc_power_peak_W for pc in self.pcs)

    def to_dict(self, series: bool = False, t_s: FloatArray | None = None) -> dict[str, Any]:
        d: dict[str, Any] = {
            "name": self.name,
            "variant": self.variant.to_dict(),
            "spec": self.variant.to_spec(),
            "pc_force_peak_N": self.pc_force_peak_N,
            "pc_power_peak_W": self.pc_power_peak_W,
            "pc_energy_dissipated_J": self.pc_energy_dissipated_J,
            "energy_min_after_J": self.after.energy_min_J,
            "generated_max_after_J": self.after.generated_max_J,
            "verdict_after": self.verdict_after,
            "after": self.after.to_dict(),
            "pcs": [pc.to_dict() for pc in self.pcs],
        }
        if series:
            tr = self.trace
            d["series"] = {
                "t_s": _list(t_s) if t_s is not None else [],
                "gain": _list(tr.gain),
                "po_J": _list(tr.energy_J),
                "controlled_energy_J": _list(tr.controlled_energy_J),
                "pc_output": [_list(pc.output) for pc in self.pcs],
            }
        return d


@dataclass
class TwoPortReplayResult:
    """Variants replayed at both open ports of a two-port sub-network (Fig. 4, Sec. II-C), open-loop."""

    audit: AuditResult
    blocks: list[str]
    ports: list[str]
    before: Figures
    variants: list[TwoPortVariantResult]

    @property
    def best(self) -> TwoPortVariantResult | None:
        """The best variant by :data:`BEST_RULE` (peak PC power: the larger of the two ports')."""
        return _best(self.variants)

    def to_dict(self, series: bool = False) -> dict[str, Any]:
        where = {"two_port": True, "ports": list(self.ports)}
        return _document(self.audit, self.blocks, where, self.before, self.variants, series)

    def to_json(self, series: bool = False, indent: int | None = 2) -> str:
        return _json(self.to_dict(series), indent)

    def summary(self) -> str:
        """A plain-text table for the terminal: the two-port's PO before and after, and each port's PC."""
        b = self.before
        lines = [
            f"two-port replay of {','.join(self.blocks)} at {self.ports[0]} and {self.ports[1]} (open-loop): "
            f"PO before {b.verdict}, min {b.energy_min_J:.6g} J",
        ]
        for v in self.variants:
            lines.append(
                f"  {v.name}: after {v.verdict_after}, min {v.after.energy_min_J:.6g} J, "
                f"dissipated {v.pc_energy_dissipated_J:.6g} J"
            )
            for pc in v.pcs:
                lines.append(
                    f"    PC at {pc.port}: {pc.pc_energy_dissipated_J:.6g} J, peak force {pc.pc_force_peak_N:.6g} N, "
                    f"peak velocity {pc.pc_velocity_peak:.6g}, acting {100 * pc.active_fraction:.1f}%"
                )
        best = self.best
        lines.append(f"best: {best.name if best else 'none keeps the two-port passive'}")
        return "\n".join(lines)


def replay_two_port(result: AuditResult, blocks: list[str], variants: list[PCVariant]) -> TwoPortReplayResult:
    """Replay each variant as a PC at each of the two open ports of ``blocks`` (open-loop; :func:`run_two_port`).

    The PO is the two-port's: eq. (4) over both open ports, the energy into
    the sub-network, which equals the sum of its blocks' observers (eqs. 10-12).
    """
    if not variants:
        raise UsageError("no PC variant to replay; give --variant SPEC or --variants FILE.toml")
    names = [v.name for v in variants]
    for n in names:
        if names.count(n) > 1:
            raise UsageError(f"two variants are named {n!r}; give each a distinct name")
    ports = open_ports(result, blocks)
    if len(ports) != 2:
        raise _port_count_error(blocks, ports, "a two-port PC needs exactly two open ports of the chosen sub-network")
    for v in variants:
        check_two_port_variant(v)
    obs = result.observation
    clock = obs.clock
    dt = clock.dt_s
    f2s: list[FloatArray] = []
    vs: list[FloatArray] = []
    for key, sign in ports:
        bp = result.bound.port(key)
        f = bp.force if bp.dim > 1 else bp.force[:, 0]
        f2s.append(f * sign if sign != 1.0 else f)
        vs.append(bp.velocity if bp.dim > 1 else bp.velocity[:, 0])
    # the two-port's PO before control: eq. (4) over both ports, on the same sums run_two_port makes
    power = sum(port_power(f, v) for f, v in zip(f2s, vs, strict=True))
    e_before = np.cumsum(power * dt)
    name = ",".join(blocks)
    before = figures(name, "subnetwork", e_before, None, clock.t_s, result.tolerances)
    live = dt > 0.0
    n = max(dt.shape[0], 1)
    out = []
    for variant in variants:
        tr = run_two_port(variant, (f2s[0], f2s[1]), (vs[0], vs[1]), dt)
        series = variant.causality == "series"
        pcs = []
        for i, (key, sign) in enumerate(ports):
            o = tr.pc_output(i)
            mag = o if o.ndim == 1 else np.linalg.norm(o, axis=1)
            d_i = tr.dissipated_J[:, i]
            peak = float(np.max(np.abs(mag))) if mag.size else 0.0
            pcs.append(
                TwoPortPCResult(
                    port=key,
                    sign=sign,
                    pc_force_peak_N=peak if series else 0.0,
                    pc_force_rms_N=float(np.sqrt(np.mean(mag**2))) if series and mag.size else 0.0,
                    pc_velocity_peak=0.0 if series else peak,
                    pc_power_peak_W=_peak_power(d_i, dt, live),
                    pc_energy_dissipated_J=float(np.sum(d_i)),
                    active_fraction=float(np.count_nonzero(d_i > 0.0)) / n,
                    output=o * sign if series and sign != 1.0 else o,
                )
            )
        after = figures(variant.name, "controlled", tr.controlled_energy_J, None, clock.t_s, result.tolerances)
        total = float(tr.controlled_energy_J[-1] - e_before[-1]) if e_before.size else 0.0
        out.append(TwoPortVariantResult(variant, tr, pcs, total, after))
    return TwoPortReplayResult(result, list(blocks), [k for k, _ in ports], before, out)


def replay_file(
    path: str | Path,
    blocks: list[str],
    variants: list[PCVariant],
    network: str | Path | None = None,
    ports: list[str] | None = None,
) -> ReplayResult | TwoPortReplayResult:
    """Audit ``path`` and replay ``variants`` at the open port(s) of ``blocks`` (what ``pocli replay`` does).

    One open port: :func:`replay`; two: :func:`replay_two_port` (a PC at each); any other number is an error.
    """
    result = audit_file(path, network, ports)
    if len(open_ports(result, blocks)) == 2:
        return replay_two_port(result, blocks, variants)
    return replay(result, blocks, variants)
