"""End-to-end measurement on synthetic harps of known truth."""

import numpy as np
import pytest

from calharp import MeasureParams, measure, measure_image
from calharp.io import InputError
from calharp.lines import LineParams
from calharp.straightness import tls_fit
from calharp.synth import (
    HarpScene,
    Look,
    Props,
    RadialLens,
    Strings,
    edge_truth_distance,
    render,
)

_MEASURABLE = LineParams().min_length_px + 2 * LineParams().border_px + 20


def _match(line, edges):
    """The truth edge a measured line lies on, and the mean distance to it."""
    d = [np.mean(np.abs(edge_truth_distance(line.points, e)[0])) for e in edges]
    k = int(np.argmin(d))
    return k, d[k]


@pytest.fixture(scope="module")
def straight_harps():
    return {
        a: render(HarpScene(1600, 1200, Strings(n_strings=10, angle_deg=a),
                            look=Look(contrast=100, noise=1.0, seed=7)))
        for a in (0, 10, 30, 45, 80)
    }


@pytest.mark.slow
@pytest.mark.parametrize("angle", [0, 10, 30, 45, 80])
def test_straight_strings_snr100(straight_harps, angle):
    harp = straight_harps[angle]
    res = measure_image(harp.image)
    # every string edge long enough to be measured is found, and nothing else
    long = [e for e in harp.edges if e.length_px > _MEASURABLE]
    assert len(long) <= len(res.lines) <= len(harp.edges)
    for ln in res.lines:
        assert _match(ln, harp.edges)[1] < 0.5
    rms = res.summary.mean_line_rms_px
    # the reference Devernay + t=30 smoothing reaches 0.0023 px on such photos
    assert rms <= 0.003
    raw = measure_image(harp.image, MeasureParams(t=1)).summary.mean_line_rms_px
    assert raw > 3 * rms  # smoothing does reduce the detection noise


@pytest.mark.slow
def test_more_smoothing_less_noise(straight_harps):
    harp = straight_harps[30]
    figs = [measure_image(harp.image, MeasureParams(t=t)).summary.mean_line_rms_px
            for t in (1, 10, 30, 60)]
    assert figs == sorted(figs, reverse=True)


@pytest.fixture(scope="module")
def barrel():
    return {
        a: render(HarpScene(1600, 1200, Strings(n_strings=10, angle_deg=a),
                            look=Look(contrast=100, noise=1.0, seed=11)).with_corner_shift(-40))
        for a in (0, 30)
    }


@pytest.mark.parametrize("angle", [0, 30])
def test_barrel_each_edge_is_one_line(barrel, angle):
    harp = barrel[angle]
    res = measure_image(harp.image)
    matched: dict[int, list] = {}
    for ln in res.lines:
        k, dist = _match(ln, harp.edges)
        assert dist < 0.5, f"line {ln.id} lies on no string edge"
        matched.setdefault(k, []).append(ln)
    for k, e in enumerate(harp.edges):
        if e.length_px < _MEASURABLE:
            continue  # too short to be measured by design
        assert k in matched, f"edge {k} ({e.length_px:.0f} px) not found"
        assert len(matched[k]) == 1, f"edge {k} split into {len(matched[k])} lines"
        ln = matched[k][0]
        assert ln.length_px >= 0.9 * e.length_px
        # straightness of the line vs the truth at the same places
        _d, foot = edge_truth_distance(ln.points, e)
        true = tls_fit(foot).rms_px
        assert abs(ln.rms_px - true) <= 0.005 + 0.01 * true
        assert true > 0.3  # the lens does bend the strings
        # rms_px is exactly the straightness of the reported points
        assert ln.rms_px == pytest.approx(tls_fit(ln.points).rms_px, rel=1e-12)


@pytest.mark.parametrize("angle", [0, 90])
def test_string_pairs_have_opposite_polarity(angle):
    # 90 degrees: horizontal strings, whose two edges' own angles may read 0.1 and 179.9
    harp = render(HarpScene(1600, 1200, Strings(n_strings=10, angle_deg=angle),
                            look=Look(noise=1.0, seed=11)).with_corner_shift(-40))
    res = measure_image(harp.image)
    assert len(res.centres) == 10
    by_string: dict[int, list[int]] = {}
    for ln in res.lines:
        assert ln.string is not None
        by_string.setdefault(ln.string, []).append(ln.polarity)
    assert len(by_string) == 10
    for pols in by_string.values():
        assert sorted(pols) == [-1, 1]
    # strings are numbered across the frame
    axis = 0 if angle == 0 else 1
    xs = [np.mean([ln.points[:, axis].mean() for ln in res.lines if ln.string == s])
          for s in sorted(by_string)]
    assert xs == sorted(xs)


@pytest.mark.slow
def test_frame_ring_and_vignetting_rejected():
    harp = render(HarpScene(1600, 1200, Strings(n_strings=10, angle_deg=5),
                            look=Look(noise=1.0, vignetting=0.5, ring_radius_frac=0.95, seed=3),
                            props=Props(frame=True)).with_corner_shift(-40))
    res = measure_image(harp.image)
    assert len(res.lines) >= 16
    for ln in res.lines:
        _k, dist = _match(ln, harp.edges)
        assert dist < 0.4, f"line {ln.id} follows clutter (mean distance {dist:.2f} px)"


def test_true_lens_correction_straightens():
    harp = render(HarpScene(1600, 1200, Strings(n_strings=8, angle_deg=20),
                            look=Look(noise=1.0, seed=5)).with_corner_shift(-40))
    before = measure_image(harp.image).summary
    after = measure_image(harp.image, model=harp.lens).summary
    assert before.mean_line_rms_px > 0.5
    # the Devernay edge of the photo is exact only up to its sub-pixel bias: corrected with
    # the true lens the lines are straight to the noise level
    assert after.mean_line_rms_px < 0.006


def test_16_bit_and_colour_keep_the_figures():
    scene = HarpScene(800, 600, Strings(n_strings=5, angle_deg=12),
                      look=Look(noise=0.5, seed=2)).with_corner_shift(-15)
    g8 = measure_image(render(scene).image)
    g16 = measure_image(render(scene.with_look(bit_depth=16)).image)
    col = measure_image(render(scene.with_look(colour=True)).image)
    for other in (g16, col):
        assert len(other.lines) == len(g8.lines)
        a = np.array([ln.rms_px for ln in g8.lines])
        b = np.array([ln.rms_px for ln in other.lines])
        assert np.allclose(a, b, atol=0.01, rtol=0.01)


def test_measure_api_batch_records_errors(tmp_path):
    harp = render(HarpScene(640, 480, Strings(n_strings=4), look=Look(noise=0.5, seed=1)))
    bad = tmp_path / "missing.png"
    res = measure([harp.image, bad])
    assert res.images[0].error is None and len(res.images[0].lines) == 8
    assert "no such file" in res.images[1].error
    assert res.n_failed == 1
    with pytest.raises(InputError, match="no such file"):
        measure([bad], on_error="raise")
    d = res.to_dict()
    assert d["schema"] == "calharp.measure/1"
    assert d["images"][1]["error"] and d["images"][1]["lines"] == []


def test_overrides_and_uniform_image():
    harp = render(HarpScene(640, 480, Strings(n_strings=4), look=Look(noise=0.5, seed=1)))
    r = measure(harp.image, t=10, min_length_px=300)
    assert r.parameters["t"] == 10 and r.parameters["lines"]["min_length_px"] == 300
    with pytest.raises(InputError, match="uniform"):
        measure_image(np.full((100, 100), 128, np.uint8))


def test_noise_only_has_no_string():
    rng = np.random.default_rng(0)
    img = np.clip(128 + rng.normal(0, 5, (600, 800)), 0, 255).astype(np.uint8)
    with pytest.raises(InputError, match="no string edge"):
        measure_image(img)


def test_model_callable_is_applied():
    harp = render(HarpScene(800, 600, Strings(n_strings=4), look=Look(noise=0.5, seed=4)))
    shift = measure_image(harp.image, model=lambda p: p + 10.0)
    plain = measure_image(harp.image)
    assert np.allclose(shift.lines[0].points, plain.lines[0].points + 10.0)


def test_lens_fixture_sanity():
    lens = RadialLens.for_corner_shift(1600, 1200, -40)
    corner = np.array([[0.0, 0.0]])
    moved = lens.distort(corner)
    assert np.hypot(*(moved - corner)[0]) == pytest.approx(40, abs=0.5)


def test_centre_lines_cancel_the_thin_string_bias():
    # 4 px strings under a 40 px barrel: each edge is pushed out by an amount that follows the
    # string's image width; the centre line is free of it
    harp = render(HarpScene(1600, 1200, Strings(n_strings=10, angle_deg=0, string_width_px=4.0),
                            look=Look(noise=1.0, seed=1)).with_corner_shift(-40))
    res = measure_image(harp.image, model=harp.lens)
    assert len(res.centres) == 10
    assert all(c.polarity == 0 for c in res.centres)
    edges = res.summary.mean_line_rms_px
    centres = res.centre_summary.mean_line_rms_px
    assert centres < 0.005
    assert edges > 1.5 * centres
