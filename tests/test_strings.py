"""Unit tests of calharp.strings on small hand-made inputs: grouping segments into edge
curves (joins, gaps, kinks, neighbours) and fitting a curve to them."""

import numpy as np
import pytest

from calharp.strings import fit_curve, group_segments
from calharp.support import Segments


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

