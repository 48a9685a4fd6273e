"""Plots: min/max envelope decimation (no peak lost), spans, SVG/PNG rendering."""

from __future__ import annotations

import base64
import re

import numpy as np
import pytest

from pocli.report.plots import Panel, PlotSpec, Series, decimate_spec, envelope, merge_spans, render


def _spiky(n: int, at: int, height: float, seed: int = 42) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=np.float64) * 1e-3
    y = rng.standard_normal(n)
    y[at] = height
    return t, y


@pytest.mark.parametrize("at", [0, 1, 123_457, 999_998, 999_999])
def test_single_sample_spike_survives_decimation_of_1m_samples(at: int) -> None:
    t, y = _spiky(1_000_000, at, 50.0)
    td, yd = envelope(t, y, bins=1200)
    assert td.size <= 2 * 1200 + 2
    assert yd.max() == 50.0
    assert td[np.argmax(yd)] == t[at]
    # A negative spike as well, in another place.
    y[(at + 500_000) % y.size] = -60.0
    _, yd = envelope(t, y, bins=1200)
    assert yd.min() == -60.0 and yd.max() == 50.0


def test_envelope_keeps_every_bin_extreme_and_time_order() -> None:
    t, y = _spiky(100_003, 7, 3.0)
    td, yd = envelope(t, y, bins=100)
    assert np.all(np.diff(td) > 0)
    assert td[0] == t[0] and td[-1] == t[-1]
    # Each run of samples contributes its min and max: check a run independently.
    edges = np.linspace(0, y.size, 101).astype(int)
    for k in (0, 37, 99):
        seg = y[edges[k] : edges[k + 1]]
        assert seg.max() in yd and seg.min() in yd


def test_envelope_short_signal_unchanged_and_nan_dropped() -> None:
    t = np.arange(10.0)
    y = np.arange(10.0) ** 2
    y[3] = np.nan
    td, yd = envelope(t, y, bins=100)
    assert td.tolist() == [0, 1, 2, 4, 5, 6, 7, 8, 9]
    assert yd.tolist() == [0, 1, 4, 16, 25, 36, 49, 64, 81]


def test_envelope_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="bins >= 1"):
        envelope(np.arange(3.0), np.arange(3.0), bins=0)
    with pytest.raises(ValueError, match="1-D arrays of one length"):
        envelope(np.arange(3.0), np.arange(4.0))


def test_merge_spans_bounded_and_covering() -> None:
    rng = np.random.default_rng(42)
    starts = np.sort(rng.uniform(0, 3600, 5000))
    spans = [(float(a), float(a + rng.uniform(0, 0.2))) for a in starts]
    merged = merge_spans(spans, 0.01, limit=300)
    assert 0 < len(merged) <= 300
    assert all(b > a for a, b in merged)
    for a, b in spans:  # every original span lies inside one merged span
        assert any(ma <= a and b <= mb for ma, mb in merged)
    assert merge_spans([], 1.0) == []
    assert merge_spans([(1.0, 1.0)], 0.5) == [(1.0, 1.5)]  # a zero-length span is widened to stay visible


def _spec(n: int, spike_at: int, key: str = "plot-x") -> PlotSpec:
    t, y = _spiky(n, spike_at, 80.0)
    e = np.cumsum(y) * 1e-3
    return PlotSpec(
        key,
        [
            Panel("(b) force", "N", [Series("f", t, y)]),
            Panel("(c) energy", "J", [Series("E", t, e, "main")], hlines=[(0.0, "zero"), (-0.01, "threshold")]),
        ],
        (float(t[0]), float(t[-1])),
        spans=[(10.0, 20.0), (30.0, 30.5)],
        marked=(10.0, 20.0, "largest generated: 1 J"),
    )


def test_spike_reaches_the_rendered_plot() -> None:
    spec = _spec(1_000_000, 654_321)
    dec = decimate_spec(spec, bins=1000)
    force = dec.panels[0].series[0]
    assert force.y.size <= 2002 and force.y.max() == 80.0
    rp = render(spec, bins=1000)
    assert rp.fmt == "svg"
    lo, hi = rp.ylims[0]
    assert hi >= 80.0 > lo  # the spike is inside the force axes
    assert rp.size_bytes < 400_000
    assert len(rp.axes_boxes) == 2
    for left, top, right, bottom in rp.axes_boxes:
        assert 0 <= left < right <= 1 and 0 <= top < bottom <= 1
    assert rp.xlim == (0.0, 999.999)


def test_render_is_deterministic_and_ids_are_scoped() -> None:
    a = render(_spec(5000, 10, "plot-a"))
    b = render(_spec(5000, 10, "plot-a"))
    c = render(_spec(5000, 10, "plot-c"))
    assert a.markup == b.markup
    assert a.markup.startswith("<svg")
    ids_a = set(re.findall(r'id="([^"]+)"', a.markup))
    ids_c = set(re.findall(r'id="([^"]+)"', c.markup))
    assert ids_a and all(i.startswith("plot-a-") for i in ids_a)
    assert not ids_a & ids_c
    # every internal reference points to an id of the same plot
    refs = set(re.findall(r"url\(#([^)]+)\)", a.markup)) | set(re.findall(r'href="#([^"]+)"', a.markup))
    assert refs <= ids_a


def test_png_fallback_over_the_svg_limit() -> None:
    rp = render(_spec(20_000, 5), max_svg_bytes=10_000)
    assert rp.fmt == "png"
    assert rp.svg_bytes > 10_000
    assert base64.b64decode(rp.markup)[:8] == b"\x89PNG\r\n\x1a\n"


def test_text_from_logs_is_escaped_in_svg() -> None:
    t = np.linspace(0, 1, 50)
    spec = PlotSpec("plot-e", [Panel("p", "N", [Series('<script>alert("x")</script>', t, t)])], (0.0, 1.0))
    rp = render(spec)
    assert "<script>" not in rp.markup
    assert "&lt;script&gt;" in rp.markup
