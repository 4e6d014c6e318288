"""What synth's truth and measure report must agree on: edge polarity and angles.

Both defects were reproduced (issue 7); the fix belongs to the detector / synth conventions
(issue 6 owns the detector): these tests state the agreed behaviour and are expected to fail
until then (xfail, not strict, so they turn green by themselves when it lands).
"""

import numpy as np
import pytest

from calharp import measure_image
from calharp.synth import render_harp


def _matched(angle):
    harp = render_harp(480, 360, n_strings=4, angle_deg=angle, noise=0.5, seed=2)
    truth = harp.truth_dict()["edges"]
    res = measure_image(harp.image)
    out = []
    for ln in res.lines:
        c = ln.points.mean(axis=0)
        best = min(truth, key=lambda e: np.min(np.hypot(*(np.asarray(e["polyline_px"]) - c).T)))
        out.append((ln, best))
    return out


@pytest.mark.xfail(reason="synth's truth and measure use opposite polarity signs (issue 7; "
                   "the convention of LineResult.polarity must be applied by both)", strict=False)
@pytest.mark.parametrize("angle", [0.0, 88.0])
def test_polarity_agrees_with_synth_truth(angle):
    pairs = _matched(angle)
    assert pairs and all(ln.polarity == e["polarity"] for ln, e in pairs)


@pytest.mark.xfail(reason="a horizontal string's edges report angles 0 and 180 (~0.001 and "
                   "179.999): angles must be in [0, 180) and equal for the edges of one string",
                   strict=False)
def test_edges_of_one_string_report_one_angle():
    res = measure_image(render_harp(480, 360, n_strings=4, angle_deg=90.0, noise=0.5,
                                    seed=2).image)
    assert all(0.0 <= ln.angle_deg < 180.0 for ln in res.lines)
    by = {}
    for ln in res.lines:
        by.setdefault(ln.string, []).append(ln.angle_deg)
    assert all(max(a) - min(a) < 0.05 for a in by.values())
