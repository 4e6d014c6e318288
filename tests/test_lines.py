"""Pairing checks of calharp.lines and the adaptive LSD reduction of calharp.support."""

import numpy as np
import pytest

from calharp.lines import LineParams, RawLine, build_lines, width_variation
from calharp.support import detect_segments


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


def _grid(spacing: int, both: bool, shape=(1100, 1500)) -> np.ndarray:
    import cv2

    img = np.full(shape, 125.0)
    for x in range(20, shape[1] - 20, spacing):
        img[:, x: x + 3] = 20.0
    if both:
        for y in range(20, shape[0] - 20, spacing):
            img[y: y + 3, :] = 20.0
    return cv2.GaussianBlur(img, (0, 0), 1.5)


def test_reduction_halved_for_a_dense_grid_of_thin_lines():
    # 1.65 Mpx: reduced 4 times by default; there, 3 px lines crossing every 55 px leave
    # pieces of a dozen reduced pixels that LSD hardly sees; at 2 it sees them all
    _segs, factor = detect_segments(_grid(55, both=True))
    assert factor == 2
    # the same lines in one direction (nothing crossing them: strings) are seen at 4
    segs, factor = detect_segments(_grid(55, both=False))
    assert factor == 4
    assert np.sum(segs.length > 500) >= 2 * 26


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
