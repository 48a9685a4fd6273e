"""The network diagram of the HTML report, as hand-written SVG (no matplotlib).

Blocks are boxes coloured by verdict (active ones drawn with a heavy red frame),
connections are lines between them (an implicit *link* block, a connection whose
two ends were logged from different signals, is a diamond on its line), open
ports are stubs. Every block and link is an ``<a href="#...">`` to its section
of the report. Every name is escaped.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from html import escape
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pocli.auditing import AuditResult

__all__ = ["VERDICT_COLORS", "Edge", "Node", "diagram_svg", "network_svg"]

# (fill, stroke) per verdict; the text of the badge says the verdict too, colour is not the only cue.
VERDICT_COLORS = {
    "passive": ("#e3f4e1", "#2e7d32"),
    "marginal": ("#fff4d6", "#b7791f"),
    "active": ("#fde2e1", "#c62828"),
}

_BOX_W = 168
_BOX_H = 56
_GAP_X = 84
_GAP_Y = 70
_MARGIN = 24
_PER_ROW = 5


@dataclass(frozen=True)
class Node:
    """A block of the diagram; ``href`` is the anchor of its section."""

    name: str
    kind: str
    verdict: str
    generated_J: float
    href: str


@dataclass(frozen=True)
class Edge:
    """A connection between two nodes; ``link`` is the implicit link block on it, if any."""

    a: str
    b: str
    label: str
    link: Node | None = None


def _order(nodes: list[Node], edges: list[Edge], start: str | None) -> list[Node]:
    """Nodes in the order a walk along the connections meets them (so neighbours sit side by side)."""
    by_name = {n.name: n for n in nodes}
    adj: dict[str, list[str]] = {n.name: [] for n in nodes}
    for e in edges:
        if e.a in adj and e.b in adj:
            adj[e.a].append(e.b)
            adj[e.b].append(e.a)
    seen: list[str] = []
    roots = ([start] if start in by_name else []) + [n.name for n in nodes]
    for root in roots:
        if root in seen:
            continue
        queue = deque([root])
        seen.append(root)
        while queue:
            cur = queue.popleft()
            for nxt in adj[cur]:
                if nxt not in seen:
                    seen.append(nxt)
                    queue.append(nxt)
    return [by_name[n] for n in seen]


def _fmt_J(x: float) -> str:
    return f"{x:.3g} J"


def _box(node: Node, x: float, y: float) -> str:
    fill, stroke = VERDICT_COLORS.get(node.verdict, ("#eeeeee", "#555555"))
    width = 3.0 if node.verdict == "active" else 1.4
    name = escape(node.name)
    kind = escape(node.kind)
    detail = escape(f"{node.verdict} · generated {_fmt_J(node.generated_J)}")
    return (
        f'<a href="#{escape(node.href)}" class="net-block" data-verdict="{escape(node.verdict)}">'
        f"<title>{name} ({kind}): {detail}</title>"
        f'<rect x="{x:.1f}" y="{y:.1f}" width="{_BOX_W}" height="{_BOX_H}" rx="8" fill="{fill}" '
        f'stroke="{stroke}" stroke-width="{width}"/>'
        f'<text x="{x + _BOX_W / 2:.1f}" y="{y + 19:.1f}" text-anchor="middle" font-weight="bold" '
        f'font-size="13">{name}</text>'
        f'<text x="{x + _BOX_W / 2:.1f}" y="{y + 34:.1f}" text-anchor="middle" font-size="10" '
        f'fill="#444">{kind}</text>'
        f'<text x="{x + _BOX_W / 2:.1f}" y="{y + 48:.1f}" text-anchor="middle" font-size="10" '
        f'fill="{stroke}">{detail}</text></a>'
    )


def diagram_svg(
    nodes: list[Node], edges: list[Edge], open_ports: list[tuple[str, str]], start: str | None = None
) -> str:
    """The SVG markup of a network: ``nodes`` as boxes, ``edges`` as lines, ``open_ports`` as stubs.

    ``open_ports`` are ``(node name, port label)``. Boxes are laid out in rows
    of five in the order of a breadth-first walk from ``start``.
    """
    ordered = _order(nodes, edges, start)
    pos: dict[str, tuple[float, float]] = {}
    for i, n in enumerate(ordered):
        row, col = divmod(i, _PER_ROW)
        pos[n.name] = (_MARGIN + 40 + col * (_BOX_W + _GAP_X), _MARGIN + 18 + row * (_BOX_H + _GAP_Y))
    cols = min(len(ordered), _PER_ROW) or 1
    rows = (len(ordered) + _PER_ROW - 1) // _PER_ROW or 1
    width = 2 * _MARGIN + 80 + cols * _BOX_W + (cols - 1) * _GAP_X
    height = 2 * _MARGIN + 36 + rows * _BOX_H + (rows - 1) * _GAP_Y
    parts: list[str] = []
    for k, e in enumerate(edges):
        if e.a not in pos or e.b not in pos:
            continue
        (xa, ya), (xb, yb) = pos[e.a], pos[e.b]
        same_row = ya == yb
        adjacent = same_row and abs(xa - xb) <= _BOX_W + _GAP_X + 1
        if adjacent:
            left, right = (xa, xb) if xa < xb else (xb, xa)
            x1, x2, y = left + _BOX_W, right, ya + _BOX_H / 2
            d = f"M{x1:.1f},{y:.1f} L{x2:.1f},{y:.1f}"
            mx, my = (x1 + x2) / 2, y
        else:
            # An arc above the row (or between rows), bent a little more for each further edge.
            x1, y1 = xa + _BOX_W / 2, ya
            x2, y2 = xb + _BOX_W / 2, yb
            lift = 26 + 8 * (k % 3)
            cy = min(y1, y2) - lift
            d = f"M{x1:.1f},{y1:.1f} C{x1:.1f},{cy:.1f} {x2:.1f},{cy:.1f} {x2:.1f},{y2:.1f}"
            mx, my = (x1 + x2) / 2, cy + lift * 0.25
        stroke = "#555"
        if e.link is not None:
            stroke = VERDICT_COLORS.get(e.link.verdict, ("", "#555"))[1]
        parts.append(
            f'<path d="{d}" fill="none" stroke="{stroke}" stroke-width="1.6" class="net-conn">'
            f"<title>{escape(e.label)}</title></path>"
        )
        if e.link is not None:
            fill, lstroke = VERDICT_COLORS.get(e.link.verdict, ("#eee", "#555"))
            size = 9
            parts.append(
                f'<a href="#{escape(e.link.href)}" class="net-link" data-verdict="{escape(e.link.verdict)}">'
                f"<title>link {escape(e.link.name)}: {escape(e.link.verdict)}, generated "
                f"{escape(_fmt_J(e.link.generated_J))}</title>"
                f'<path d="M{mx:.1f},{my - size:.1f} L{mx + size:.1f},{my:.1f} L{mx:.1f},{my + size:.1f} '
                f'L{mx - size:.1f},{my:.1f} Z" fill="{fill}" stroke="{lstroke}" stroke-width="1.5"/></a>'
            )
    stubs: dict[str, list[str]] = {}
    for name, label in open_ports:
        if name in pos:
            stubs.setdefault(name, []).append(label)
    for name, labels in stubs.items():
        x, y = pos[name]
        for j, label in enumerate(labels):
            # several open ports of one block: stubs spread down its left side
            sy = y + _BOX_H * (j + 1) / (len(labels) + 1)
            parts.append(
                f'<path d="M{x - 34:.1f},{sy:.1f} L{x:.1f},{sy:.1f}" stroke="#555" '
                f'stroke-width="1.6" marker-start="url(#net-open)" class="net-open"><title>open port '
                f"{escape(label)}</title></path>"
                f'<text x="{x - 3:.1f}" y="{sy - 3:.1f}" text-anchor="end" font-size="9" '
                f'fill="#555">{escape(label.split(".", 1)[-1])}</text>'
            )
    for n in ordered:
        parts.append(_box(n, *pos[n.name]))
    defs = (
        '<defs><marker id="net-open" viewBox="0 0 10 10" refX="5" refY="5" markerWidth="6" markerHeight="6">'
        '<circle cx="5" cy="5" r="4" fill="#fff" stroke="#555"/></marker></defs>'
    )
    return (
        f'<svg xmlns="http://www.w3.org/2000/svg" class="network" viewBox="0 0 {width} {height}" '
        f'width="{width}" height="{height}" role="img" aria-label="network diagram" '
        f'font-family="system-ui, sans-serif">{defs}{"".join(parts)}</svg>'
    )


def network_svg(result: AuditResult, anchors: dict[str, str]) -> str:
    """The diagram of an audit's network; ``anchors`` maps block and link names to section ids."""
    obs = result.observation
    nodes = [Node(f.name, f.kind, f.verdict, f.generated_max_J, anchors.get(f.name, "")) for f in obs.blocks]
    links = {f.name: f for f in obs.links}
    edges = []
    for c in result.network.connections:
        lf = links.get(c.name)
        link = Node(lf.name, "link", lf.verdict, lf.generated_max_J, anchors.get(lf.name, "")) if lf else None
        edges.append(Edge(c.a.split(".", 1)[0], c.b.split(".", 1)[0], c.name, link))
    opens = [(key.split(".", 1)[0], key) for key in obs.open_ports]
    start = opens[0][0] if opens else None
    return diagram_svg(nodes, edges, opens, start)
