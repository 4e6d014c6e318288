"""Thin, sharp strings (2-3 px, blur below what can be measured): found, paired, measured.

The photos are those of ``calharp synth --string-width W --blur B --contrast 160
--background 235 --noise 2 --corner-shift -15`` (and noise 5.33: SNR 30). Before the pairing's
width check had a floor from the sampling, their blur read 0 and every string whose width
varied by 0.01 px was unpaired: 2 of 12 strings at W 2 / B 0.3, 6 at W 2 / B 0.5.

Their straightness is measured within the tolerance of the distorted figures (1 % + 0.005 px
of the truth) since their edges come from the bar model fitted across them
(:mod:`calharp.profiles`): Devernay's points were pixel-locked on them (worst line 1.0-3.4
times that tolerance, 0.018 px off).
"""

import dataclasses

import numpy as np
import pytest

from calharp import measure_image
from calharp.lines import PIXEL_BLUR_PX
from calharp.quality import blur_text, measurable_blur
from calharp.straightness import tls_fit
from calharp.synth import HarpScene, Look, Strings, edge_truth_distance, render

CASES = [(w, b, n) for w in (2.0, 2.5, 3.0) for b in (0.3, 0.5) for n in (2.0, 160.0 / 30.0)]


def _thin(width, blur, noise, corner=-15.0, seed=1):
    look = Look(background=235.0, contrast=160.0, noise=noise, blur=blur, seed=seed)
    return render(HarpScene(1600, 1200, Strings(string_width_px=width),
                            look=look).with_corner_shift(corner))


def _truth_rms(points, edges):
    d = [np.mean(np.abs(edge_truth_distance(points, e)[0])) for e in edges]
    k = int(np.argmin(d))
    return k, d[k], tls_fit(edge_truth_distance(points, edges[k])[1]).rms_px


def _centre_truths(harp):
    """Each string's true centre line: its edge's curve moved to the string's middle."""
    out = []
    for st in harp.strings:
        e = next(e for e in harp.edges if e.string == st.index)
        a, b, _ = e.line
        out.append(dataclasses.replace(e, line=(a, b, st.c_px)))
    return out


def _tolerance(true_rms):
    # the tolerance of the distorted synthetic figures
    return 0.01 * true_rms + 0.005


@pytest.mark.slow
@pytest.mark.parametrize("width,blur,noise", CASES)
def test_every_thin_string_found_and_paired(width, blur, noise):
    harp = _thin(width, blur, noise)
    res = measure_image(harp.image)
    n_strings = len(harp.strings)
    assert len(res.centres) == n_strings
    assert len({ln.string for ln in res.lines}) == n_strings
    assert all(ln.string is not None for ln in res.lines)
    assert len(res.lines) == len(harp.edges) == 2 * n_strings
    seen = set()
    for ln in res.lines:
        k, dist, true = _truth_rms(ln.raw_points, harp.edges)
        # on the true edge (Devernay's maxima of a 2 px string lay 0.5 px outside it)
        assert dist < 0.1, f"line {ln.id} lies {dist:.2f} px from its edge"
        seen.add(k)
        # the lens bends them by 0.1-1.2 px; where a bow spans less than a pixel (the
        # central strings) Devernay's pixel-locked points read 0.090 px for 0.107
        assert abs(ln.rms_px - true) <= _tolerance(true), (ln.id, ln.rms_px, true)
    assert len(seen) == len(harp.edges)
    centres = _centre_truths(harp)
    found = set()
    for c in res.centres:
        k, dist, true = _truth_rms(c.raw_points, centres)
        assert dist < 0.1
        found.add(k)
        assert abs(c.rms_px - true) <= _tolerance(true), (c.string, c.rms_px, true)
    assert len(found) == n_strings
    q = res.quality
    # the SNR is measured: contrast 160 over the noise, less where a blurred 2 px string
    # never reaches its full contrast
    assert 0.7 * 160.0 / noise <= q.snr <= 1.15 * 160.0 / noise
    if q.edge_blur_px is not None and q.edge_blur_px < PIXEL_BLUR_PX:
        assert "below what can be measured" in blur_text(q.edge_blur_px)
        assert q.to_dict()["edge_blur_px"] is None
        assert q.to_dict()["edge_blur_below_measurable"] is True
    assert not any("not parallel" in w for w in q.warnings)


@pytest.mark.parametrize("width", [2.0, pytest.param(3.0, marks=pytest.mark.slow)])
def test_thin_straight_strings_noise_floor(width):
    # straight thin strings: the noise floor of the straightness, as with 4 px strings
    res = measure_image(_thin(width, 0.3, 2.0, corner=0.0).image)
    assert len(res.centres) == 12
    assert res.summary.mean_line_rms_px <= 0.0026
    assert res.centre_summary.mean_line_rms_px <= 0.0026


def test_blur_below_measurable_is_said_so():
    assert measurable_blur(0.0) is None and measurable_blur(0.2) is None
    assert measurable_blur(0.5) == 0.5
    assert blur_text(0.0).startswith("edge blur below what can be measured")
    assert blur_text(0.42) == "edge blur 0.42 px"
    assert blur_text(None).startswith("edge blur not measured")


def test_bent_thin_string_still_unpaired():
    # the floor does not let a string whose one edge leaves it pass: a 3 px string whose
    # right edge bulges 2 px over a sixth of it (width variation 0.57 px) is still refused
    from calharp.lines import LineParams, RawLine, build_lines

    y = np.arange(0.0, 1000.0, 1.0)
    bump = 2.0 * np.exp(-0.5 * ((y - 500.0) / 60.0) ** 2)
    rng = np.random.default_rng(0)
    lines = []
    for k, x0 in enumerate((200.0, 400.0, 600.0)):
        xa = x0 - 1.5 + rng.normal(0, 0.01, y.size)
        xb = x0 + 1.5 + rng.normal(0, 0.01, y.size) + (bump if k == 1 else 0.0)
        for xs, gx in ((xa, -1.0), (xb, 1.0)):
            pts = np.column_stack([xs, y])
            grad = np.tile([gx, 0.0], (y.size, 1))
            lines.append(RawLine(points=pts, grad=grad, direction=np.array([0.0, gx]),
                                 length_px=999.0, blur_px=0.0))
    dropped: list = []
    out, kind = build_lines(lines, (1000, 800), LineParams(), unparallel=dropped)
    assert kind == "dark"
    assert len(dropped) == 1 and abs(np.median(dropped[0][0][0].points[:, 0]) - 400) < 3
    assert len({ln.string for ln in out}) == 2
