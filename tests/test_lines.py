"""Unit tests of calharp.lines: pairing edges into strings, numbering them, their widths."""

import numpy as np
import pytest

from calharp.lines import (
    LineParams,
    RawLine,
    build_lines,
    number_strings,
    pair_lines,
    width_variation,
)


def _edge(x: np.ndarray, y: np.ndarray, gx: float, blur: float = 1.0) -> RawLine:
    pts = np.column_stack([x, y])
    grad = np.tile([gx, 0.0], (len(y), 1))
    # LSD's convention: the gradient on the left of the direction as seen on screen (y down)
    direction = np.array([0.0, -1.0]) if gx > 0 else np.array([0.0, 1.0])
    return RawLine(points=pts, grad=grad, direction=direction, length_px=float(np.ptp(y)),
                   blur_px=blur)


def _string(x0: float, width: float, bulge: float, n: int = 900) -> list[RawLine]:
    y = np.arange(n, dtype=np.float64)
    left = x0 + 0.01 * y
    # perspective: the width grows linearly; a bulge bends the right edge only
    right = left + width + 0.002 * y + bulge * np.sin(np.pi * y / n) ** 2
    # a dark string: the left edge goes dark (gradient -x), the right one bright again (+x)
    return [_edge(left, y, -10.0), _edge(right, y, 10.0)]


def test_width_variation_linear_trend_removed_and_bulge_measured():
    a, b = _string(100.0, 10.0, 0.0)
    width, var = width_variation(a.points, b.points)
    assert width == pytest.approx(10.9, abs=0.2)
    assert var < 0.05
    a, b = _string(100.0, 10.0, 6.0)
    _w, var = width_variation(a.points, b.points)
    # sin^2 bulge of 6 px less its best line: RMS of 6 (sin^2 - 1/2) = 6 / sqrt(8)
    assert var == pytest.approx(6 / np.sqrt(8), rel=0.15)


def test_strings_with_unparallel_edges_are_left_out():
    lines = _string(100.0, 10.0, 0.0) + _string(300.0, 10.0, 0.0) + _string(500.0, 10.0, 6.0)
    out, kind = build_lines(lines, (1000, 700))
    assert kind == "dark"
    xs = sorted(round(float(ln.points[:, 0].mean()) / 100) for ln in out)
    assert xs == [1, 1, 3, 3]  # the bent string is gone, the straight ones are paired
    # a tolerance of 3 blurs keeps it
    out, _ = build_lines(lines, (1000, 700), LineParams(max_width_variation=3.0))
    assert len(out) == 6


def test_bin_medians_equal_numpys_median_per_bin():
    from calharp.lines import bin_medians

    rng = np.random.default_rng(5)
    for n, nb in ((1, 1), (7, 3), (500, 40), (2000, 7)):
        k = rng.integers(-2, nb + 2, n)                    # some bins out of range
        v = np.round(rng.normal(3.0, 2.0, n), 1)           # ties
        got = bin_medians(k, v, nb)
        for i in range(nb):
            sel = v[k == i]
            assert (np.isnan(got[i]) if len(sel) == 0
                    else abs(got[i] - np.median(sel)) <= 1e-12 * max(1.0, np.ptp(v)))
    flat = bin_medians(np.zeros(4, int), np.full(4, 2.5), 2)     # no spread at all
    assert flat[0] == 2.5 and np.isnan(flat[1])


# --- pairing and numbering --------------------------------------------------------------------

def _vedge(x0, sense, *, n=600, slope=0.0, dark=True):
    """A vertical edge at x0; sense +1: brighter to the right (x), -1: to the left."""
    y = np.arange(n, dtype=float)
    pts = np.column_stack([x0 + slope * y, y])
    g = np.tile([20.0 * sense, 0.0], (n, 1))
    direction = np.array([0.0, 1.0]) * (-sense)  # LSD's: gradient on the left on screen
    return RawLine(points=pts, grad=g, direction=direction, length_px=float(n - 1))


def test_dark_strings_pair_and_are_numbered_left_to_right():
    # three dark strings 6 px wide, 100 px apart, listed out of order
    lines = [_vedge(306, +1), _vedge(100, -1), _vedge(206, +1), _vedge(300, -1), _vedge(106, +1),
             _vedge(200, -1)]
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
    lines = [_vedge(100, +1), _vedge(106, -1), _vedge(200, +1), _vedge(206, -1),
             _vedge(300, +1), _vedge(306, -1)]
    assert pair_lines(lines, LineParams(), 700.0) == "bright"
    assert len({ln.string for ln in lines}) == 3
    assert pair_lines(lines, LineParams(string_polarity="dark"), 700.0) == "dark"
    # read as dark, the 94 px gaps between them are the "strings"
    assert {ln.string for ln in lines if ln.points[0, 0] in (100, 306)} == {None}


def test_unpaired_edges_dropped_once_strings_are_found():
    lines = [_vedge(100, -1), _vedge(106, +1), _vedge(200, -1), _vedge(206, +1), _vedge(350, +1)]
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
