"""Tests of calharp.edges against analytic synthetic edges of known sub-pixel position."""

import numpy as np
import pytest
from scipy.special import ndtr

from calharp.edges import EdgePoints, band_points, chains, devernay, noise_gradient_sigma

CONTRAST = 100.0
DARK = 80.0


def render(shape, distance, *, blur=1.0, supersample=8):
    """Image of ``DARK + CONTRAST * Phi(distance(x, y) / blur)``, integrated over each pixel.

    `distance` maps arrays x, y (pixel-centre convention) to a signed distance, positive on the
    bright side.  Pixel integration by supersampling.
    """
    k = (np.arange(supersample) + 0.5) / supersample - 0.5
    y = (np.arange(shape[0])[:, None] + k).ravel()
    x = (np.arange(shape[1])[:, None] + k).ravel()
    d = np.broadcast_to(distance(x[None, :], y[:, None]), (y.size, x.size))
    fine = DARK + CONTRAST * ndtr(d / blur)
    return fine.reshape(shape[0], supersample, shape[1], supersample).mean(axis=(1, 3))


def line_distance(angle_deg, x0, y0):
    """Signed distance to the line through (x0, y0) at angle_deg from the vertical."""
    a = np.deg2rad(angle_deg)
    return lambda x, y: np.cos(a) * (x - x0) - np.sin(a) * (y - y0)


def inner(edges, shape, margin=6):
    c, r = edges.pixel[:, 0], edges.pixel[:, 1]
    return (c >= margin) & (c < shape[1] - margin) & (r >= margin) & (r < shape[0] - margin)


def errors(variant, angle, snr, *, trials, seed=0, size=64):
    """Signed errors of the detected points over trials with random offsets and noise."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(trials):
        c = (size - 1) / 2 + rng.uniform(-0.5, 0.5, 2)
        dist = line_distance(angle, *c)
        img = render((size, size), dist)
        if np.isfinite(snr):
            img = img + rng.normal(0.0, CONTRAST / snr, img.shape)
        edges = devernay(img, variant=variant)
        sel = inner(edges, img.shape)
        out.append(dist(edges.xy[sel, 0], edges.xy[sel, 1]))
    return np.concatenate(out)


@pytest.mark.parametrize("angle", [0.0, 10.0, 22.5, 45.0, 60.0, 80.0])
def test_default_bias_and_spread_at_snr_100(angle):
    e = errors("ipol", angle, 100.0, trials=6)
    assert e.size > 6 * 40  # one point per row or column of the inner part, nothing else
    assert np.abs(e).max() < 0.15
    assert abs(e.mean()) < 0.01
    assert e.std() < 0.03


@pytest.mark.parametrize(("angle", "max_std"), [(0.0, 0.03), (30.0, 0.06), (45.0, 0.07)])
def test_seed_variant_bias_and_spread_at_snr_100(angle, max_std):
    e = errors("seed", angle, 100.0, trials=6)
    assert abs(e.mean()) < 0.01
    assert e.std() < max_std


def test_seed_variant_oscillates_on_diagonal_edges_and_ipol_does_not():
    ipol = errors("ipol", 45.0, np.inf, trials=6)
    seed = errors("seed", 45.0, np.inf, trials=6)
    assert ipol.std() < 0.012
    assert seed.std() > 2 * ipol.std()


def test_vertical_step_at_10_3_is_recovered():
    img = render((30, 24), lambda x, y: x - 10.3)
    for variant in ("ipol", "seed"):
        edges = devernay(img, variant=variant)
        assert len(edges) == 30 - 4  # one per row, 2 border rows each side excluded
        np.testing.assert_allclose(edges.xy[:, 0], 10.3, atol=0.025)
        np.testing.assert_array_equal(edges.pixel[:, 0], 10)
        np.testing.assert_array_equal(edges.pixel[:, 1], np.arange(2, 28))
        np.testing.assert_allclose(edges.xy[:, 1], np.arange(2, 28), atol=1e-9)
        assert np.all(edges.grad[:, 0] > 0) and np.allclose(edges.grad[:, 1], 0, atol=1e-3)


def test_both_polarities_give_the_same_position():
    bright_right = render((30, 24), lambda x, y: x - 10.3)
    bright_left = render((30, 24), lambda x, y: 10.3 - x)
    a, b = devernay(bright_right), devernay(bright_left)
    np.testing.assert_allclose(a.xy, b.xy, atol=1e-6)
    np.testing.assert_allclose(a.grad, -b.grad, atol=1e-4)
    assert np.all(b.grad[:, 0] < 0)


def test_gradient_units_are_half_central_differences():
    x = np.arange(40.0)
    ramp = np.tile(3.0 * x + 0.01 * (x - 20) ** 3, (20, 1))  # gradient 3 + 0.03 (x - 20)^2
    edges = devernay(ramp, sigma=0.0, low=0.1, high=0.1)
    assert len(edges) == 0  # a monotone profile with a minimum slope at x = 20: no maximum
    step = np.tile(np.where(x < 20, 0.0, 10.0), (20, 1))
    edges = devernay(step, sigma=0.0, low=1.0, high=1.0)
    # Norms 0, 5, 5, 0 around the step: the plateau of two equal values gives one point.
    np.testing.assert_allclose(edges.strength, 5.0)
    np.testing.assert_allclose(edges.grad[:, 0], 5.0)
    np.testing.assert_array_equal(edges.pixel[:, 0], 19)
    np.testing.assert_allclose(edges.xy[:, 0], 19.5)


def test_straight_edge_is_one_chain_oriented_with_dark_on_the_right():
    shape = (80, 60)
    dist = line_distance(20.0, 30.2, 40.0)
    rng = np.random.default_rng(1)
    img = render(shape, dist) + rng.normal(0.0, 1.0, shape)
    edges = devernay(img)
    assert np.abs(dist(edges.xy[:, 0], edges.xy[:, 1])).max() < 0.2  # nothing but the edge
    found = chains(edges)
    assert len(found) == 1
    chain = found[0]
    assert chain.size == len(edges) > 70
    np.testing.assert_array_equal(edges.next[chain[:-1]], chain[1:])
    np.testing.assert_array_equal(edges.prev[chain[1:]], chain[:-1])
    assert edges.prev[chain[0]] == -1 and edges.next[chain[-1]] == -1
    step = np.diff(edges.xy[chain], axis=0)
    assert np.all(np.hypot(*step.T) < 1.6)
    # Travel along the gradient rotated by +90 degrees: the dark side is on the right.
    g = edges.grad[chain[:-1]]
    assert np.all(step[:, 0] * -g[:, 1] + step[:, 1] * g[:, 0] > 0)


def test_circle_edge_is_one_closed_chain():
    radius, cx, cy = 20.0, 31.3, 29.6
    shape = (64, 64)
    img = render(shape, lambda x, y: np.hypot(x - cx, y - cy) - radius)  # bright outside
    edges = devernay(img)
    r = np.hypot(edges.xy[:, 0] - cx, edges.xy[:, 1] - cy)
    # The gradient maximum of a blurred curved edge moves towards the centre of curvature by
    # about s^2 / (2 R), s^2 = 1 + 1 + 1/12 (scene blur, detector blur, pixel): 0.052 px here.
    assert -0.06 < (r - radius).mean() < -0.03
    assert np.abs(r - radius).max() < 0.075
    found = chains(edges)
    assert len(found) == 1
    chain = found[0]
    assert chain.size == len(edges)
    assert edges.next[chain[-1]] == chain[0]  # closed
    assert chain[0] == chain.min()
    # One point per column where the edge is closer to horizontal, per row elsewhere: 4 sqrt(2) R.
    assert chain.size > 0.97 * 4 * np.sqrt(2) * radius


def test_thin_dark_bar_gives_two_chains_of_opposite_polarity_centred_on_the_bar():
    width, x0 = 4.0, 20.4
    shape = (50, 40)
    img = DARK + CONTRAST - render(shape, lambda x, y: width / 2 - np.abs(x - x0)) + DARK
    edges = devernay(img)
    found = chains(edges)
    assert len(found) == 2
    left, right = sorted(found, key=lambda c: edges.xy[c, 0].mean())
    assert np.all(edges.grad[left, 0] < 0) and np.all(edges.grad[right, 0] > 0)
    centre = 0.5 * (edges.xy[left, 0] + edges.xy[right, 0])
    np.testing.assert_allclose(centre, x0, atol=0.025)  # as a single edge at this phase
    # The two gradient peaks of a narrow bar push each other apart (a property of the detector).
    gap = edges.xy[right, 0] - edges.xy[left, 0]
    assert np.all((gap > width) & (gap < width + 0.5))


def test_noise_only_image_gives_almost_nothing():
    rng = np.random.default_rng(2)
    img = 120.0 + rng.normal(0.0, 3.0, (400, 400))
    assert len(devernay(img)) < 10
    assert noise_gradient_sigma(img) == pytest.approx(3.0 * 0.1581, rel=0.05)


def test_noise_estimate_ignores_edges_and_clipped_areas():
    rng = np.random.default_rng(3)
    shape = (200, 200)
    img = render(shape, lambda x, y: np.sin(x / 3.0) * 6)  # dense edges: a sixth of the image
    noisy = img + rng.normal(0.0, 2.0, shape)
    assert noise_gradient_sigma(noisy) == pytest.approx(2.0 * 0.1581, rel=0.1)
    clipped = noisy.copy()
    clipped[:, :140] = 255.0  # 70 % of the image exactly flat
    assert noise_gradient_sigma(clipped) == pytest.approx(2.0 * 0.1581, rel=0.1)


def test_mask_is_respected_and_does_not_move_points():
    shape = (60, 60)
    img = render(shape, line_distance(10.0, 30.0, 30.0))
    mask = np.zeros(shape, dtype=bool)
    mask[:30] = True
    full, part = devernay(img), devernay(img, mask=mask)
    assert 0 < len(part) < len(full)
    assert np.all(mask[part.pixel[:, 1], part.pixel[:, 0]])
    in_mask = mask[full.pixel[:, 1], full.pixel[:, 0]]
    np.testing.assert_array_equal(part.pixel, full.pixel[in_mask])
    np.testing.assert_allclose(part.xy, full.xy[in_mask])
    assert len(chains(part)) == 1


def test_sixteen_bit_like_float_input_keeps_its_precision():
    shape = (40, 40)
    dist = line_distance(30.0, 19.7, 20.0)
    rng = np.random.default_rng(4)
    counts = np.round((render(shape, dist) + rng.normal(0.0, 0.05, shape)) * 65535 / 255)
    img = counts.astype(np.uint16).astype(np.float64) * (255 / 65535)
    e64 = devernay(img)
    e32 = devernay(img.astype(np.float32))
    np.testing.assert_allclose(e64.xy, e32.xy, atol=1e-6)
    sel = inner(e64, shape)
    err = dist(e64.xy[sel, 0], e64.xy[sel, 1])
    assert sel.sum() > 25
    assert abs(err.mean()) < 0.01 and err.std() < 0.015


def test_hysteresis_keeps_weak_parts_of_strong_chains_only():
    shape = (60, 40)
    img = render(shape, lambda x, y: x - 20.2)
    # Contrast fades from 100 (top) to 10 (bottom) along the edge; a second, weak edge elsewhere.
    fade = np.linspace(1.0, 0.1, shape[0])[:, None]
    img = DARK + (img - DARK) * fade + 0.08 * render(shape, lambda x, y: x - 32.0) - 0.08 * DARK
    peak = devernay(img, low=0.1, high=0.1).strength
    low, high = 0.5 * peak.max() * 0.1, 0.5 * peak.max()
    edges = devernay(img, low=low, high=high)
    assert np.all(edges.strength > low)
    assert np.all(np.abs(edges.xy[:, 0] - 20.2) < 0.1)  # the weak edge at x = 32 is dropped
    assert len(edges) == shape[0] - 4  # the faded part of the strong edge is kept
    assert len(chains(edges)) == 1


def test_links_are_mutual_and_chains_partition_the_points():
    rng = np.random.default_rng(5)
    img = render((64, 64), lambda x, y: np.hypot(x - 20, y - 40) - 12)
    img = np.minimum(img, render((64, 64), line_distance(35.0, 45.0, 20.0)))
    img += rng.normal(0.0, 2.0, img.shape)
    edges = devernay(img)
    for a, b in ((edges.next, edges.prev), (edges.prev, edges.next)):
        linked = np.flatnonzero(a >= 0)
        np.testing.assert_array_equal(b[a[linked]], linked)
    found = chains(edges, min_points=1)
    np.testing.assert_array_equal(np.sort(np.concatenate(found)), np.arange(len(edges)))
    for chain in found:
        np.testing.assert_array_equal(edges.next[chain[:-1]], chain[1:])
        assert edges.prev[chain[0]] == -1 or edges.next[chain[-1]] == chain[0]
    assert all(len(c) >= 5 for c in chains(edges, min_points=5))


def test_chain_travelling_upwards_is_ordered_from_its_head():
    # Bright on the left: the gradient points to -x, the tangent (-gy, gx) to -y, so the chain
    # starts at the bottom (its largest index) and ends at the top (its smallest).
    edges = devernay(render((30, 24), lambda x, y: 10.3 - x))
    (chain,) = chains(edges)
    np.testing.assert_array_equal(chain, np.arange(len(edges))[::-1])
    assert edges.prev[chain[0]] == -1 and edges.next[chain[-1]] == -1


def test_empty_result_has_the_documented_shapes_and_types():
    edges = devernay(np.full((20, 30), 7.0))
    assert isinstance(edges, EdgePoints) and len(edges) == 0
    assert edges.xy.shape == (0, 2) and edges.xy.dtype == np.float64
    assert edges.pixel.shape == (0, 2) and edges.pixel.dtype == np.int32
    assert edges.grad.shape == (0, 2) and edges.strength.shape == (0,)
    assert edges.next.dtype == np.int64 and edges.prev.dtype == np.int64
    assert chains(edges) == []


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"image": np.zeros((10, 10, 3))}, "2-D"),
        ({"image": np.zeros(10)}, "2-D"),
        ({"image": np.zeros((5, 40))}, "at least 6 pixels"),
        ({"image": np.zeros((10, 10), dtype=complex)}, "real numbers"),
        ({"image": np.full((10, 10), np.nan)}, "finite"),
        ({"image": np.zeros((10, 10)), "sigma": -1.0}, "sigma"),
        ({"image": np.zeros((10, 10)), "low": 5.0, "high": 1.0}, "lower than"),
        ({"image": np.zeros((10, 10)), "variant": "canny"}, "variant"),
        ({"image": np.zeros((10, 10)), "mask": np.ones((9, 10), bool)}, "mask"),
    ],
)
def test_bad_input_raises_value_error(kwargs, match):
    image = kwargs.pop("image")
    with pytest.raises(ValueError, match=match):
        devernay(image, **kwargs)


def test_gaussian_vertex_removes_pixel_locking():
    """The log-parabola vertex is exact for a blurred step; the parabola's bias is +-0.02 px."""
    from scipy.special import erf

    def step(x0: float) -> np.ndarray:
        xs = (np.arange(40 * 16) + 0.5) / 16 - 0.5
        prof = 100 + 50 * (1 + erf((xs - x0) / np.sqrt(2)))
        return np.tile(prof.reshape(40, 16).mean(1), (40, 1)).astype(np.float32)

    worst = {}
    for vertex in ("gaussian", "parabola"):
        errs = []
        for x0 in np.linspace(20, 21, 11):
            e = devernay(step(x0), vertex=vertex)
            xs = e.xy[(e.xy[:, 1] > 5) & (e.xy[:, 1] < 35), 0]
            errs.append(abs(xs.mean() - x0))
        worst[vertex] = max(errs)
    assert worst["gaussian"] < 0.002
    assert worst["parabola"] > 0.01
    with pytest.raises(ValueError, match="vertex"):
        devernay(step(20.0), vertex="cubic")


# --- points in the strings' bands (band_points) ----------------------------------------------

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



def test_edge_blur_removes_the_prefilter_in_quadrature():
    from calharp.edges import edge_blur_px

    st = np.full(30, 1.25)  # a 1.0 px edge seen through a 0.75 px pre-filter
    st[:5] = np.nan  # points without a profile do not count
    assert edge_blur_px(st, 0.75) == pytest.approx(1.0)
    assert edge_blur_px(st, 0.75, min_points=26) is None  # 25 finite points
    assert edge_blur_px(np.full(30, 0.5), 0.75) == 0.0  # no wider than the pre-filter
