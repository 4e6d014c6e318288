"""Unit tests of calharp.trace on hand-made edges: bridging gaps, leaving specks out, cutting at
kinks."""

import numpy as np

from calharp.trace import TraceParams, kinks, trace_edge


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

