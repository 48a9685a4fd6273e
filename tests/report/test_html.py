"""The HTML report: structure, self-containment, escaping, panels, size of a 1-hour run."""

from __future__ import annotations

import json
import time
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pocli.auditing import audit, audit_file
from pocli.errors import UsageError
from pocli.network import Network
from pocli.observer import Tolerances
from pocli.recording import Recording, Signal
from pocli.report.html import (
    ReplaySection,
    VariantSeries,
    audit_report_html,
    block_plot_spec,
    replay_section,
    replay_section_html,
    write_audit_html,
    write_replay_html,
)


class _Page(HTMLParser):
    """Collects tags, ids, links and text of a page."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.ids: set[str] = set()
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        d = dict(attrs)
        self.tags.append((tag, d))
        if d.get("id"):
            self.ids.add(str(d["id"]))

    def handle_startendtag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.handle_starttag(tag, attrs)

    def handle_data(self, data: str) -> None:
        self.text.append(data)


def _parse(page: str) -> _Page:
    p = _Page()
    p.feed(page)
    p.close()
    return p


def _wall_run(n: int = 4000, b: float = -20.0, rate: float = 1000.0, seed: int = 42) -> Any:
    """Fig. 6-7 of the paper: a wall k x + b v probed by a sinusoidal velocity, plus a friction compensator."""
    rng = np.random.default_rng(seed)
    t = (np.arange(n) * (1e9 / rate)).astype(np.int64)
    ts = t * 1e-9
    v = 0.3 * np.sin(2 * np.pi * 1.0 * ts)
    x = np.cumsum(v) / rate - 0.02
    f_ve = np.where(x > 0, 710.0 * x + b * v, 0.0)
    f_fc = -0.4 * np.sign(v) + 0.001 * rng.standard_normal(n)
    sig = {
        "x": Signal("x", t, x, "m"),
        "v": Signal("v", t, v, "m/s"),
        "f_ve": Signal("f_ve", t, f_ve, "N"),
        "f_fc": Signal("f_fc", t, f_fc, "N"),
    }
    net = Network.from_dict(
        {
            "block": [
                {
                    "name": "ve",
                    "kind": "virtual_environment",
                    "port": [{"force": "f_ve", "velocity": "v", "position": "x", "direction": "into"}],
                },
                {
                    "name": "fc",
                    "kind": "friction_compensation",
                    "port": [{"force": "f_fc", "velocity": "v", "direction": "into"}],
                },
            ]
        }
    )
    return audit(Recording("runs/wall.csv", sig, metadata={"format": "csv"}), net)


@pytest.fixture(scope="module")
def wall() -> Any:
    return _wall_run()


@pytest.fixture(scope="module")
def wall_page(wall: Any) -> str:
    return audit_report_html(wall)


def test_header_badges_and_sections(wall: Any, wall_page: str) -> None:
    page = _parse(wall_page)
    text = " ".join(page.text)
    assert "pocli audit: wall.csv" in text
    assert wall.verdict == "active"
    assert "ACTIVE" in text
    badges = [a for tag, a in page.tags if tag == "a" and "badge" in (a.get("class") or "")]
    assert {b.get("href") for b in badges} >= {"#block-ve", "#block-fc"}
    for f in wall.blocks:
        assert f"block-{f.name}" in page.ids
        assert f"plot-{f.name}" in page.ids
        assert f"{f.name} · {f.verdict}" in text
    assert {"network", "findings", "overview", "plot-overview"} <= page.ids
    assert "1000 Hz" in text and "4000 samples" in text


def test_network_diagram_links_and_highlights(wall: Any, wall_page: str) -> None:
    start = wall_page.index('<svg xmlns="http://www.w3.org/2000/svg" class="network"')
    svg = wall_page[start : wall_page.index("</svg>", start)]
    for f in wall.blocks:
        assert f'<a href="#block-{f.name}" class="net-block" data-verdict="{f.verdict}">' in svg
    # active blocks are drawn with the heavy red frame
    assert svg.count('stroke="#c62828" stroke-width="3.0"') == sum(f.verdict == "active" for f in wall.blocks)


def test_every_internal_link_has_a_target_and_nothing_is_fetched(wall_page: str) -> None:
    page = _parse(wall_page)
    for tag, attrs in page.tags:
        for key in ("href", "xlink:href", "src"):
            value = attrs.get(key)
            if value is None:
                continue
            assert value.startswith(("#", "data:")), (tag, key, value)
            if value.startswith("#"):
                assert value[1:] in page.ids, value
        assert tag not in ("link", "iframe", "object", "embed")
    scripts = [a for tag, a in page.tags if tag == "script"]
    assert len(scripts) == 1 and "src" not in scripts[0]
    assert "@import" not in wall_page and "url(http" not in wall_page and "@font-face" not in wall_page


def test_findings_link_to_their_time_window(wall: Any, wall_page: str) -> None:
    page = _parse(wall_page)
    windows = [a for tag, a in page.tags if tag == "a" and a.get("data-plot")]
    with_place = [f for f in wall.findings if f.start_s is not None]
    assert with_place
    assert len(windows) >= len(with_place)
    starts = {float(str(a["data-start"])) for a in windows}
    for f in with_place:
        assert f.start_s in starts
    for a in windows:
        assert a["data-plot"] in page.ids
        assert float(str(a["data-end"])) >= float(str(a["data-start"]))
    # the plot holds what the script needs to draw the window: its time range and axes boxes
    figs = [a for tag, a in page.tags if tag == "figure"]
    for fig in figs:
        boxes = json.loads(str(fig["data-axes"]))
        assert boxes and all(len(b) == 4 for b in boxes)
        assert float(str(fig["data-t1"])) > float(str(fig["data-t0"]))


def test_block_panels_shading_and_marked_interval(wall: Any) -> None:
    fig = wall.block("ve")
    spec = block_plot_spec(wall, fig, "plot-ve")
    assert [p.title for p in spec.panels] == ["(a) position", "(b) force", "(c) energy (PO, eq. 3)"]
    assert spec.spans == [(iv.start_s, iv.end_s) for iv in fig.active_intervals]
    assert fig.generated_max_J > 0
    assert spec.marked is not None
    assert spec.marked[:2] == (fig.generated_max_start_s, fig.generated_max_end_s)
    energy = spec.panels[2]
    assert_allclose(energy.series[0].y, wall.observation.block_energy["ve"])
    assert (0.0, "zero") in energy.hlines
    assert any(v == -fig.tol_J for v, _ in energy.hlines)
    # fc has no position logged: it is integrated from velocity, and the title says so
    spec_fc = block_plot_spec(wall, wall.block("fc"), "plot-fc")
    assert "∫ v dt" in spec_fc.panels[0].title


def _three_axis(pc: bool) -> Any:
    n = 3000
    t = np.arange(n, dtype=np.int64) * 1_000_000
    ts = t * 1e-9
    cols = {}
    for i, ax in enumerate("xyz"):
        cols[f"v{ax}"] = Signal(f"v{ax}", t, np.sin(2 * np.pi * (i + 1) * ts), "m/s")
        cols[f"f{ax}"] = Signal(f"f{ax}", t, (i - 1.0) * np.sin(2 * np.pi * (i + 1) * ts + 0.3), "N")
    blocks: list[dict[str, Any]] = [
        {
            "name": "arm",
            "kind": "device",
            "port": [{"force": ["fx", "fy", "fz"], "velocity": ["vx", "vy", "vz"], "direction": "into"}],
        }
    ]
    if pc:
        cols["f_pc"] = Signal("f_pc", t, 0.5 * np.sin(ts), "N")
        blocks.append(
            {
                "name": "pc",
                "kind": "passivity_controller",
                "port": [{"force": "f_pc", "velocity": "vx", "direction": "into"}],
            }
        )
    return audit(Recording("arm.csv", cols), Network.from_dict({"block": blocks}))


def test_multi_axis_port_shows_each_axis_and_the_total() -> None:
    res = _three_axis(pc=False)
    spec = block_plot_spec(res, res.block("arm"), "plot-arm")
    force = [s.label for s in spec.panels[1].series]
    assert force == ["arm.p1[fx]", "arm.p1[fy]", "arm.p1[fz]", "|arm.p1| (total)"]
    energy = spec.panels[2].series
    assert [s.label for s in energy] == ["E arm (total)", "E arm.p1[vx]", "E arm.p1[vy]", "E arm.p1[vz]"]
    # the axes' energies add up to the total (eq. 3 is linear in the power)
    assert_allclose(energy[1].y + energy[2].y + energy[3].y, energy[0].y, rtol=1e-12, atol=1e-12)
    bp = res.bound.port("arm.p1")
    assert_allclose(spec.panels[1].series[3].y, np.linalg.norm(bp.force, axis=1))
    assert len(spec.panels) == 3  # no passivity controller in this network: no PC panel


def test_pc_force_panel_when_the_network_has_a_pc() -> None:
    res = _three_axis(pc=True)
    spec = block_plot_spec(res, res.block("arm"), "plot-arm")
    assert [p.title for p in spec.panels][-1] == "(d) PC force"
    assert_allclose(spec.panels[3].series[0].y, res.bound.port("pc.p1").force[:, 0])


EVIL = '<script>alert("pwn")</script>\''
EVIL_DIR = 'd<img src=x onerror="alert(1)">\''  # a path part cannot hold '/'


def test_strings_from_the_log_are_escaped(tmp_path: Path) -> None:
    """A column name with a script tag and quotes goes through the CSV, the network and the page."""
    n = 2000
    ts = np.arange(n) * 1e-3
    v = np.sin(2 * np.pi * ts)
    evil_force = f"f{EVIL}"
    evil_dir = tmp_path / EVIL_DIR
    evil_dir.mkdir()
    import pandas as pd

    csv = evil_dir / "run.csv"
    pd.DataFrame({"t": ts, evil_force: -2.0 * v, "v": v, "fy": v, "vy": 0.5 * v}).to_csv(csv, index=False)
    force_toml = json.dumps(evil_force)  # a JSON string is a valid TOML basic string
    (evil_dir / "run.pocli.toml").write_text(
        '[recording]\ntime_column = "t"\ntime_unit = "s"\n'
        f'[[block]]\nname = "ve"\n[[block.port]]\nforce = {force_toml}\nvelocity = "v"\ndirection = "into"\n'
        f'[[block]]\nname = "arm"\n[[block.port]]\nforce = [{force_toml}, "fy"]\nvelocity = ["v", "vy"]\n'
        'direction = "out"\n',
        encoding="utf-8",
    )
    result = audit_file(csv)
    result.recording.metadata["operator"] = EVIL
    page_text = audit_report_html(result)
    page = _parse(page_text)
    assert [t for t, _ in page.tags].count("script") == 1
    assert not any(k.startswith("on") for _, a in page.tags for k in a)
    assert "<script>alert" not in page_text
    text = "".join(page.text)
    assert evil_force in text  # shown, as text, in the ports table
    assert EVIL in text  # metadata
    assert EVIL_DIR in text  # the run's path
    assert not any(tag == "img" for tag, _ in page.tags)
    assert "&lt;script&gt;alert(&quot;pwn&quot;)&lt;/script&gt;&#x27;" in page_text


def test_replay_section_one_row_and_overlay_per_variant(tmp_path: Path) -> None:
    from pocli.controller import PCVariant
    from pocli.replay import BEST_RULE, replay

    res = _wall_run(n=3000, b=-50.0)
    variants = [PCVariant.from_spec(s) for s in ("series", "series:f_max=0.5,name=weak", "parallel")]
    rep = replay(res, ["ve"], variants)
    section = replay_section(rep)
    assert [v.name for v in section.variants] == ["series", "weak", "parallel"]
    assert section.best == (rep.best.name if rep.best else None)
    assert section.rule == BEST_RULE
    for v, vr in zip(section.variants, rep.variants, strict=True):
        assert v.figures["pc_force_peak_N"] == vr.pc_force_peak_N
        assert_allclose(v.pc_force_N, vr.pc_force())
    out = write_replay_html(rep, tmp_path / "replay.html")
    page_text = out.read_text(encoding="utf-8")
    page = _parse(page_text)
    assert "replay" in page.ids and "plot-replay" in page.ids
    rows = [a for tag, a in page.tags if tag == "tr" and a.get("class") == "variant"]
    assert len(rows) == 3
    text = " ".join(page.text)
    assert rep.best is not None and rep.best.name != "weak"  # a 0.5 N limit cannot hold this wall
    assert f"Best variant: {rep.best.name}" in " ".join(text.split())
    assert "series:f_max=0.5" in text and "open loop" in text
    # the overlay: PO after control and PC force, one line per variant
    spec_text = page_text[page_text.index('id="plot-replay"') :]
    for name in ("series", "weak", "parallel"):
        assert f"E after {name}" in spec_text and f"PC force {name}" in spec_text


def test_replay_section_from_generic_series() -> None:
    t = np.linspace(0.0, 1.0, 500)
    v = VariantSeries("a<b>", {"pc_force_peak_N": 3.0, "verdict_after": "passive"}, t, t, np.column_stack([t, t]))
    html_text = replay_section_html(ReplaySection([v], best="a<b>", rule="the only one"))
    assert "a&lt;b&gt;" in html_text and "<b>" not in html_text.split("<svg")[0]
    assert "Rule: the only one." in html_text
    assert replay_section_html(ReplaySection([])).count("No PC variant") == 1


def test_write_report_and_unwritable_path(tmp_path: Path, wall: Any) -> None:
    out = write_audit_html(wall, tmp_path / "r.html")
    assert out.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
    with pytest.raises(UsageError, match=r"--html .*missing.* cannot be written"):
        write_audit_html(wall, tmp_path / "missing" / "r.html")


def test_one_hour_1khz_run_report_under_5_mb() -> None:
    """3.6 M samples with thousands of active intervals: the page stays under 5 MB and plots stay SVG."""
    n = 3_600_000
    t = np.arange(n, dtype=np.int64) * 1_000_000
    ts = t * 1e-9
    rng = np.random.default_rng(42)
    v = 0.1 * np.sin(2 * np.pi * 2.0 * ts) + 0.002 * rng.standard_normal(n)
    x = np.cumsum(v) * 1e-3
    f_ve = np.where(x > 0, 800.0 * x - 3.0 * v, 0.0)  # negative damping: active on every bounce
    spike = 1_234_567
    f_fc = -0.3 * np.sign(v)
    f_fc[spike] = 500.0  # one sample: must be visible in the force plot of fc
    sig = {
        "x": Signal("x", t, x, "m"),
        "v": Signal("v", t, v, "m/s"),
        "f_ve": Signal("f_ve", t, f_ve, "N"),
        "f_fc": Signal("f_fc", t, f_fc, "N"),
    }
    net = Network.from_dict(
        {
            "block": [
                {
                    "name": "ve",
                    "kind": "virtual_environment",
                    "port": [{"force": "f_ve", "velocity": "v", "position": "x", "direction": "into"}],
                },
                {
                    "name": "fc",
                    "kind": "friction_compensation",
                    "port": [{"force": "f_fc", "velocity": "v", "direction": "into"}],
                },
            ]
        }
    )
    # A tight tolerance: each bounce is its own active interval (thousands of shaded spans to merge).
    tol = Tolerances(tol_abs_J=1e-6, tol_rel=1e-7)
    res = audit(Recording("hour.csv", sig, metadata={"format": "csv"}), net, tol)
    assert len(res.block("ve").active_intervals) > 5000
    start = time.perf_counter()
    page_text = audit_report_html(res)
    elapsed = time.perf_counter() - start
    size = len(page_text.encode("utf-8"))
    assert size < 5_000_000, size
    assert 'data-format="png"' not in page_text
    assert elapsed < 30.0
    print(f"1-hour 1 kHz report: {size / 1e6:.2f} MB in {elapsed:.1f} s")
    from pocli.report.plots import decimate_spec

    dec = decimate_spec(block_plot_spec(res, res.block("fc"), "plot-fc"))
    assert dec.panels[1].series[0].y.max() == 500.0
