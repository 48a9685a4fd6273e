"""Plain-text summary of an audit for the terminal."""

from __future__ import annotations

from pocli.audit import AuditResult
from pocli.observer import Figures

__all__ = ["audit_summary"]

_COLUMNS = ("name", "kind", "verdict", "E_final [J]", "E_min [J]", "at [s]", "generated_max [J]", "intervals")


def _row(f: Figures) -> tuple[str, ...]:
    return (
        f.name,
        f.kind,
        f.verdict.upper() if f.verdict == "active" else f.verdict,
        f"{f.energy_final_J:.6g}",
        f"{f.energy_min_J:.6g}",
        f"{f.energy_min_time_s:.4g}",
        f"{f.generated_max_J:.6g}",
        str(len(f.active_intervals)),
    )


def _table(rows: list[tuple[str, ...]]) -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    right = {3, 4, 5, 6, 7}
    out = []
    for r in rows:
        cells = [c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True))]
        out.append("  ".join(cells).rstrip())
    return out


def audit_summary(result: AuditResult, max_findings: int = 8) -> str:
    """The readable summary `pocli audit` prints: run, table of blocks, residual, top findings."""
    rec = result.recording
    lines = []
    unit = rec.metadata.get("time_unit", "")
    unit_src = rec.metadata.get("time_unit_source", "")
    time_note = f"; time in {unit} ({unit_src})" if unit else ""
    lines.append(
        f"pocli audit: {result.source} ({rec.metadata.get('format', '?')}, {result.duration_s:.6g} s, "
        f"{result.samples} samples at {result.sample_rate_hz:.6g} Hz on the clock of {result.bound.clock!r}{time_note})"
    )
    net = result.network
    lines.append(
        f"network: {net.source} ({len(net.blocks)} block{'s' if len(net.blocks) != 1 else ''}, "
        f"{len(net.connections)} connection{'s' if len(net.connections) != 1 else ''}); "
        f"overall verdict: {result.verdict.upper()}"
    )
    lines.append("")
    rows = [_COLUMNS] + [_row(f) for f in result.blocks + result.links]
    lines.extend(_table(rows))
    obs = result.observation
    lines.append("")
    lines.append(
        f"Tellegen residual (eqs. 10-12): {obs.residual_J:.3g} J, {obs.residual_rel:.3g} of the total flow "
        f"{obs.total_flow_J:.6g} J; open ports: {', '.join(obs.open_ports) or 'none'}"
    )
    shown = result.findings[:max_findings]
    if shown:
        lines.append("")
        extra = f" ({len(shown)} of {len(result.findings)}; all in --json)" if len(result.findings) > len(shown) else ""
        lines.append(f"Findings{extra}:")
        for f in shown:
            lines.append(f"  [{f.severity}] {f.code}: {f.message}")
    return "\n".join(lines)
