"""Unit tests of the detector's steps on small hand-made inputs: grouping segments into edge
curves (joins, gaps, kinks, neighbours), tracing, pairing and numbering."""

import numpy as np
import pytest

from calharp.edges import band_points, devernay
from calharp.lines import LineParams, RawLine, build_lines, number_strings, pair_lines
from calharp.strings import fit_curve, group_segments
from calharp.support import Segments
from calharp.trace import TraceParams, kinks, trace_edge


def _segs(pairs):
    p = np.array(pairs, dtype=float)
    return Segments(p[:, 0], p[:, 1], np.ones(len(p)), np.ones(len(p)))


# --- grouping ---------------------------------------------------------------------------------

def test_collinear_pieces_across_a_gap_are_one_edge():
    seg = _segs([[[100, 10], [100, 300]], [[100.5, 340], [101, 500]], [[101, 800], [101.5, 990]]])
    curves = group_segments(seg, (1000, 300))
    assert len(curves) == 1
    assert curves[0].support_px == pytest.approx(290 + 160 + 190, abs=2)


def test_opposite_orientations_never_join():
    # the two edges of a string: LSD orients them oppositely
    seg = _segs([[[100, 10], [100, 500]], [[108, 500], [108, 10]]])
    assert len(group_segments(seg, (600, 300))) == 2


def test_parallel_neighbour_and_kink_do_not_join():
    # a parallel edge 12 px aside, and a piece that turns by 20 degrees
    turn = np.radians(20)
    seg = _segs([[[100, 10], [100, 400]], [[112, 420], [112, 800]],
                 [[100, 420], [100 + 380 * np.sin(turn), 420 + 380 * np.cos(turn)]]])
    assert len(group_segments(seg, (1000, 400))) == 3


def test_curved_edge_joins_and_fits():
    # a parabola of 6 px sagitta over 1000 px, cut in 10 pieces with gaps
    y = np.linspace(0, 1000, 21)
    x = 200 + 6 * (1 - ((y - 500) / 500) ** 2)
    seg = _segs([[[x[i], y[i] + 5], [x[i + 1], y[i + 1] - 5]] for i in range(0, 20, 2)])
    curves = group_segments(seg, (1001, 400))
    assert len(curves) == 1
    _s, d = curves[0].frame(np.column_stack([x, y]))
    assert np.max(np.abs(d)) < 0.5


def test_short_and_ring_like_chains_are_no_edge():
    t = np.linspace(0, np.pi, 30)
    ring = np.column_stack([300 + 100 * np.cos(t), 300 + 100 * np.sin(t)])
    seg = _segs([[ring[i], ring[i + 1]] for i in range(29)] + [[[10, 10], [10, 50]]])
    assert group_segments(seg, (600, 600)) == []


def test_fit_curve_axis_follows_the_points():
    pts = np.column_stack([np.full(50, 5.0), np.arange(50.0)])
    c = fit_curve(pts[::-1])
    assert np.allclose(c.axis, [0, -1]) and np.allclose(c.offset(np.array([0.0])), 0, atol=1e-9)


# --- tracing ----------------------------------------------------------------------------------

def test_trace_bridges_gaps_and_leaves_specks_out():
    s = np.arange(1000.0)
    d = 0.01 * s + 3.0
    d[400:410] += 4.0          # a dust speck pulls 10 points aside
    keep = np.ones(1000, bool)
    keep[600:700] = False      # a blocked stretch of 100 px
    runs = trace_edge(s[keep], d[keep], TraceParams())
    assert len(runs) == 1
    kept = s[keep][runs[0]]
    assert not np.any((kept >= 400) & (kept < 410))
    assert kept.min() == 0 and kept.max() == 999


def test_trace_stops_at_a_long_gap_and_drops_short_pieces():
    s = np.concatenate([np.arange(0.0, 500), np.arange(900.0, 1000)])
    runs = trace_edge(s, np.zeros_like(s), TraceParams(max_gap_px=250))
    assert len(runs) == 1 and len(runs[0]) == 500  # the 100 px piece is too short


def test_kinks_cut_a_bend_not_a_curve_nor_blocks():
    s = np.arange(1200.0)
    bend = np.where(s < 600, 0.0, 0.06 * (s - 600))   # 3.4 degrees
    assert len(kinks(s, bend)) == 1 and abs(kinks(s, bend)[0] - 600) < 40
    curve = 20 * ((s - 600) / 600) ** 2                 # a smooth 20 px sagitta
    assert len(kinks(s, curve)) == 0
    stairs = 0.5 * ((s // 8) % 2)                       # JPEG-like stair steps
    assert len(kinks(s, stairs)) == 0


def test_band_points_are_devernays_points():
    rng = np.random.default_rng(0)
    x = np.arange(200.0)
    img = np.tile(np.where((x > 80) & (x < 90), 60.0, 180.0), (150, 1))
    img = img + rng.normal(0, 1, img.shape)
    mask = np.zeros(img.shape, np.uint8)
    mask[:, 70:100] = 1
    full = devernay(img, low=3.0, high=3.0)
    band = band_points(img, mask, low=3.0)
    sel = (full.xy[:, 0] > 70) & (full.xy[:, 0] < 99)
    a = full.xy[sel][np.lexsort(full.xy[sel].T)]
    # devernay() leaves out the 2 px at the photo's border, band_points mirrors the photo there
    inner = (band.xy[:, 1] >= 2) & (band.xy[:, 1] <= 147)
    b = band.xy[inner][np.lexsort(band.xy[inner].T)]
    assert a.shape == b.shape and np.allclose(a, b, atol=1e-5)


def test_band_points_cut_in_runs_are_devernays_points_everywhere():
    # strings at 3, 40, 88 and 177 degrees, a crossing, bands touching every border and a
    # height that is no multiple of the 64-row blocks: rectangles by rows and by columns
    rng = np.random.default_rng(3)
    h, w = 203, 317
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    img = np.full((h, w), 170.0)
    mask = np.zeros((h, w), np.uint8)
    for ang, c in ((3.0, 60.0), (40.0, 150.0), (88.0, 100.0), (177.0, 250.0)):
        t = np.radians(ang)
        # distance to a line through (c, h/2) at angle ang (from the x axis, y down)
        d = -(xx - c) * np.sin(t) + (yy - h / 2) * np.cos(t)
        img -= 90.0 / (1 + np.exp(-(3.0 - np.abs(d)) / 0.7))
        mask[np.abs(d) <= 12] = 1
    img += rng.normal(0, 1, img.shape)
    for sigma in (1.0, 2.0):
        full = devernay(img, sigma=sigma, low=3.0, high=3.0)
        inside = mask[full.pixel[:, 1], full.pixel[:, 0]] > 0
        a = full.xy[inside]
        band = band_points(img, mask, sigma=sigma, low=3.0, block=16)

        def inner(p):
            # devernay() leaves out the 2 px at the photo's border, band_points mirrors it
            return p[(p[:, 0] >= 3) & (p[:, 0] <= w - 4) & (p[:, 1] >= 3) & (p[:, 1] <= h - 4)]

        a, b = inner(a), inner(band.xy)
        assert len(np.unique(np.round(band.xy, 6), axis=0)) == len(band.xy)  # no point twice
        a, b = a[np.lexsort(a.T)], b[np.lexsort(b.T)]
        assert a.shape == b.shape and np.allclose(a, b, atol=1e-5)
        assert band.n_pixels < img.size * 4


# --- pairing and numbering --------------------------------------------------------------------

def _edge(x0, sense, *, n=600, slope=0.0, dark=True):
    """A vertical edge at x0; sense +1: brighter to the right (x), -1: to the left."""
    y = np.arange(n, dtype=float)
    pts = np.column_stack([x0 + slope * y, y])
    g = np.tile([20.0 * sense, 0.0], (n, 1))
    direction = np.array([0.0, 1.0]) * (-sense)  # LSD's: gradient on the left on screen
    return RawLine(points=pts, grad=g, direction=direction, length_px=float(n - 1))


def test_dark_strings_pair_and_are_numbered_left_to_right():
    # three dark strings 6 px wide, 100 px apart, listed out of order
    lines = [_edge(306, +1), _edge(100, -1), _edge(206, +1), _edge(300, -1), _edge(106, +1),
             _edge(200, -1)]
    out, kind = build_lines(lines, (600, 400), LineParams())
    assert kind == "dark" and len(out) == 6
    by = {}
    for ln in out:
        by.setdefault(ln.string, []).append(ln)
    assert sorted(by) == [0, 1, 2]
    for k, x in zip(range(3), (103, 203, 303), strict=True):
        assert np.mean([ln.points[:, 0].mean() for ln in by[k]]) == pytest.approx(x)
        assert sorted(ln.polarity for ln in by[k]) == [-1, 1]


def test_bright_strings_are_read_without_an_option():
    # bright strings: gradients point towards each other across the 6 px
    lines = [_edge(100, +1), _edge(106, -1), _edge(200, +1), _edge(206, -1),
             _edge(300, +1), _edge(306, -1)]
    assert pair_lines(lines, LineParams(), 700.0) == "bright"
    assert len({ln.string for ln in lines}) == 3
    assert pair_lines(lines, LineParams(string_polarity="dark"), 700.0) == "dark"
    # read as dark, the 94 px gaps between them are the "strings"
    assert {ln.string for ln in lines if ln.points[0, 0] in (100, 306)} == {None}


def test_unpaired_edges_dropped_once_strings_are_found():
    lines = [_edge(100, -1), _edge(106, +1), _edge(200, -1), _edge(206, +1), _edge(350, +1)]
    out, _ = build_lines(lines, (600, 400), LineParams())
    assert len(out) == 4
    kept, _ = build_lines(lines, (600, 400), LineParams(pairs="keep"))
    assert len(kept) == 5 and sum(ln.string is None for ln in kept) == 1


def test_numbering_horizontal_strings_top_to_bottom():
    lines = []
    for y0, s in ((300, 0), (100, 1), (200, 2)):
        for off, sense in ((0, -1), (6, 1)):
            x = np.arange(500.0)
            ln = RawLine(points=np.column_stack([x, np.full(500, y0 + off)]),
                         grad=np.tile([0.0, 20.0 * sense], (500, 1)),
                         direction=np.array([sense, 0.0]), length_px=499.0, string=s)
            lines.append(ln)
    number_strings(lines)
    ys = {ln.string: ln.points[0, 1] for ln in lines if ln.points[0, 1] % 100 == 0}
    assert ys == {0: 100, 1: 200, 2: 300}


def test_params_are_checked():
    with pytest.raises(ValueError, match="string_polarity"):
        LineParams(string_polarity="grey")
    with pytest.raises(ValueError, match="pairs"):
        LineParams(pairs="some")
