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

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from pocli._toml import read_toml
from pocli.auditing import SCHEMA_VERSION, AuditResult, audit_file, network_origin
from pocli.controller import PCTrace, PCVariant, run
from pocli.errors import UsageError
from pocli.observer import Figures, energy, figures, flow, port_power

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["BEST_RULE", "ReplayResult", "VariantResult", "load_variants", "replay", "replay_file", "select_port"]

FloatArray = npt.NDArray[np.float64]

BEST_RULE = (
    "the variants whose controlled port stays passive (above its threshold) qualify; among them the one with "
    "the lowest peak PC power wins (comparable across series and parallel PCs), then the least energy "
    "dissipated (the PC should only take what it must)"
)
_VERDICT_RANK = {"passive": 0, "marginal": 1, "active": 2}


@dataclass
class VariantResult:
    """What one PC variant would have done on the recorded trajectory."""

    variant: PCVariant
    trace: PCTrace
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

    @property
    def best(self) -> VariantResult | None:
        """The best variant by :data:`BEST_RULE`, or None when none keeps the port passive."""
        ok = [v for v in self.variants if v.verdict_after != "active"]
        if not ok:
            return None
        return min(ok, key=lambda v: (_VERDICT_RANK[v.verdict_after], v.pc_power_peak_W, v.pc_energy_dissipated_J))

    def to_dict(self, series: bool = False) -> dict[str, Any]:
        clock = self.audit.observation.clock
        t_s = clock.t_s
        best = self.best
        return {
            "schema_version": SCHEMA_VERSION,
            "kind": "replay",
            "source": self.audit.source,
            "network_source": self.audit.network.source,
            "network_origin": network_origin(self.audit.network),
            "open_loop": True,
            "note": "open-loop replay: the recorded motion does not respond to the PC force",
            "blocks": list(self.blocks),
            "port": self.port,
            "duration_s": self.audit.duration_s,
            "samples": self.audit.samples,
            "max_gap_s": clock.max_gap_s if np.isfinite(clock.max_gap_s) else None,
            "gaps_split": int(clock.gaps.size),
            "before": self.before.to_dict(),
            "best": best.name if best else None,
            "best_rule": BEST_RULE,
            "variants": [v.to_dict(series, t_s if series else None) for v in self.variants],
        }

    def to_json(self, series: bool = False, indent: int | None = 2) -> str:
        import json

        return json.dumps(self.to_dict(series), indent=indent, allow_nan=False)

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


def select_port(result: AuditResult, blocks: list[str]) -> tuple[str, float]:
    """The one open port of the sub-network ``blocks`` and its sign (+1 ``into``, -1 ``out``)."""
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
    open_ports = [p for b in net.blocks if b.name in chosen for p in b.ports if p.key not in inside]
    if len(open_ports) != 1:
        listed = ", ".join(p.key for p in open_ports) or "none"
        raise UsageError(
            f"--block {','.join(blocks)}: a PC needs exactly one open port of the chosen sub-network, found "
            f"{len(open_ports)} ({listed}); add the blocks connected to the others (--block a,b) "
            "so that one port remains"
        )
    return open_ports[0].key, open_ports[0].sign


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
    f2 = (bp.force * sign) if bp.dim > 1 else bp.force[:, 0] * sign
    v = bp.velocity if bp.dim > 1 else bp.velocity[:, 0]
    e_sub = obs.port_energy[key]
    if bp.port.observer != "velocity":
        # The replayed PC runs on the eq. 3 PO (a position-based PC is not implemented): its "before" is that PO too.
        e_sub = energy(port_power(bp.force[:, 0] if bp.dim == 1 else bp.force, v, sign), clock, overwrite=True)
    before = figures(",".join(blocks), "subnetwork", e_sub, None, clock.t_s, result.tolerances)
    # Over a time gap the clock's dt is 0 (docs/method.md): the kernel takes it as "no step" (no energy, no PC
    # action), but run's own dt > 0 check would refuse it, so the finiteness half of that check is made here.
    gapped = clock.gaps.size > 0
    if gapped and not (np.isfinite(f2).all() and np.isfinite(v).all()):
        raise UsageError("f2 and v must be finite; clean the recording (NaN or inf found)")
    live = dt > 0.0 if gapped else None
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
        tr = run(variant, f2, v, dt, check=not gapped, x=x)
        fpc = tr.fpc if tr.fpc.ndim == 1 else np.linalg.norm(tr.fpc, axis=1)
        vpc = tr.vpc if tr.vpc.ndim == 1 else np.linalg.norm(tr.vpc, axis=1)
        controlled = tr.controlled_energy_J
        threshold = tr.threshold_J
        if controlled.ndim > 1:  # per-axis POs: the port's total against the summed thresholds
            controlled = controlled.sum(axis=1)
            threshold = threshold.sum(axis=1)
        margin = controlled - threshold
        after = figures(variant.name, "controlled", margin, flow(controlled), clock.t_s, result.tolerances)
        out.append(
            VariantResult(
                variant=variant,
                trace=tr,
                sign=sign,
                pc_force_peak_N=float(np.max(np.abs(fpc))) if fpc.size else 0.0,
                pc_force_rms_N=float(np.sqrt(np.mean(fpc**2))) if fpc.size else 0.0,
                pc_velocity_peak=float(np.max(np.abs(vpc))) if vpc.size else 0.0,
                pc_power_peak_W=_peak_power(tr.dissipated_J, dt, live),
                pc_energy_dissipated_J=float(np.sum(tr.dissipated_J)),
                active_fraction=float(np.count_nonzero(tr.mode)) / max(len(tr), 1),
                saturation_time_s=float(np.dot(tr.saturated.astype(np.float64), dt)),
                undissipated_J=tr.carried_final_J,
                after=after,
            )
        )
    return ReplayResult(result, list(blocks), key, before, out)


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


def replay_file(
    path: str | Path,
    blocks: list[str],
    variants: list[PCVariant],
    network: str | Path | None = None,
    ports: list[str] | None = None,
) -> ReplayResult:
    """Audit ``path`` and replay ``variants`` at the open port of ``blocks`` (what ``pocli replay`` does)."""
    result = audit_file(path, network, ports)
    return replay(result, blocks, variants)
