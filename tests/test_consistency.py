"""What synth's truth and measure report must agree on: edge polarity and angles.

Both defects were reproduced (issue 7) and fixed with the detector (issue 6): polarity is the
side of its string an edge lies on (+1 towards ``calharp.lines.string_normal``: right of a
near-vertical string, below a near-horizontal one), in synth's truth as in measure, for dark
and bright strings; the angles of one string's edges are wrapped together into [0, 180).
"""

import numpy as np
import pytest

from calharp import measure_image
from calharp.lines import string_normal
from calharp.synth import HarpScene, Look, Strings, render


def _matched(angle):
    harp = render(HarpScene(480, 360, Strings(n_strings=4, angle_deg=angle),
                            look=Look(noise=0.5, seed=2)))
    return _matched_harp(harp, measure_image(harp.image))


def _matched_harp(harp, res):
    truth = harp.truth_dict()["edges"]
    out = []
    for ln in res.lines:
        c = ln.points.mean(axis=0)
        best = min(truth, key=lambda e: np.min(np.hypot(*(np.asarray(e["polyline_px"]) - c).T)))
        out.append((ln, best))
    return out


@pytest.mark.parametrize("angle", [0.0, 88.0])
def test_polarity_agrees_with_synth_truth(angle):
    pairs = _matched(angle)
    assert pairs and all(ln.polarity == e["polarity"] for ln, e in pairs)


def test_edges_of_one_string_report_one_angle():
    res = measure_image(render(HarpScene(480, 360, Strings(n_strings=4, angle_deg=90.0),
                                         look=Look(noise=0.5, seed=2))).image)
    assert all(0.0 <= ln.angle_deg < 180.0 for ln in res.lines)
    by = {}
    for ln in res.lines:
        by.setdefault(ln.string, []).append(ln.angle_deg)
    assert all(max(a) - min(a) < 0.05 for a in by.values())


# synth's normal angles; 135 puts the strings on the diagonal (y down, top left to bottom
# right) where the convention changes sense, so 134 and 136 are checked against the truth
ANGLES = [0.0, 30.0, 89.99, 90.0, 134.0, 135.0, 136.0, 179.9]


@pytest.mark.slow
@pytest.mark.parametrize("bright", [False, True], ids=["dark", "bright"])
@pytest.mark.parametrize("angle", ANGLES)
def test_polarity_is_the_side_of_the_string_at_any_angle(angle, bright):
    scene = HarpScene(640, 480, Strings(n_strings=5, angle_deg=angle),
                      look=Look(noise=0.5, seed=2)).with_corner_shift(-8.0)
    harp = render(scene.with_look(background=60.0, contrast=-100.0) if bright else scene)
    res = measure_image(harp.image)
    assert res.string_polarity == ("bright" if bright else "dark")
    by: dict[int, dict[int, np.ndarray]] = {}
    for ln in res.lines:
        by.setdefault(ln.string, {})[ln.polarity] = ln.points.mean(axis=0)
    assert len(by) >= 2 and all(set(e) == {-1, 1} for e in by.values())
    mid = {k: 0.5 * (e[1] + e[-1]) for k, e in by.items()}
    for k, e in by.items():
        # string k's +1 edge faces string k + 1 (the numbering's sense), at every angle
        if k + 1 in mid:
            assert (e[1] - e[-1]) @ (mid[k + 1] - mid[k]) > 0
    a, b = np.cos(np.radians(angle)), np.sin(np.radians(angle))
    normal = string_normal(np.array([-b, a]))
    # right of a string closer to vertical, below one closer to horizontal
    if abs(a) > abs(b) + 0.02:
        assert normal[0] > 0
    elif abs(b) > abs(a) + 0.02:
        assert normal[1] > 0
    if angle != 135.0:
        assert all((e[1] - e[-1]) @ normal > 0 for e in by.values())
        for ln, e in _matched_harp(harp, res):
            assert ln.polarity == e["polarity"], (ln.string, ln.polarity)
    # one angle per string, in [0, 180), the centre line's too
    for k in by:
        angles = [ln.angle_deg for ln in res.lines + res.centres if ln.string == k]
        assert all(0.0 <= x < 180.0 for x in angles)
        assert max(angles) - min(angles) < 0.05
