"""The bar model fitted across a string (calharp.profiles): its edges whatever their phase."""

import numpy as np
import pytest
from scipy.special import ndtr

from calharp import measure_image
from calharp.edges import devernay
from calharp.profiles import SHARP_PX, THIN_SIGMAS, BarFit, BarJob, fit_bar, fit_bars, needs_bar_fit
from calharp.straightness import tls_fit
from calharp.synth import HarpScene, Look, Strings, edge_truth_distance, render


def _bar_image(left, right, s, *, shape=(400, 200), sheet=235.0, depth=160.0, noise=0.0,
               seed=0, transpose=False):
    """A dark bar from left(y) to right(y) blurred by s, sampled at the pixel centres."""
    h, w = shape
    x = np.arange(w, dtype=np.float64)[None, :]
    y = np.arange(h, dtype=np.float64)
    img = sheet - depth * (ndtr((x - left(y)[:, None]) / s) - ndtr((x - right(y)[:, None]) / s))
    if noise:
        img = img + np.random.default_rng(seed).normal(0.0, noise, img.shape)
    return img.T.copy() if transpose else img


def _start(f, y, push=0.3):
    """Starting edge points a little off the truth (as Devernay's on a thin string)."""
    return np.column_stack([f(y) + push, y])


@pytest.mark.parametrize("width,s", [(2.0, 0.42), (2.5, 0.58), (3.0, 0.42), (6.0, 0.35)])
@pytest.mark.parametrize("transpose", [False, True])
def test_edges_exact_at_every_phase(width, s, transpose):
    # a slightly tilted bar: its edges cross 4 pixels over 400 rows, every sub-pixel phase
    y = np.arange(400.0)
    left = lambda t: 80.3 + 0.01 * t  # noqa: E731
    right = lambda t: left(t) + width  # noqa: E731
    img = _bar_image(left, right, s, transpose=transpose)
    a, b = _start(left, y, -0.3), _start(right, y, 0.3)
    if transpose:
        a, b = a[:, ::-1], b[:, ::-1]
    fit = fit_bar(img, a, b)
    assert fit is not None and len(fit.left) >= 390
    ax = 1 if transpose else 0
    rows = fit.left[:, 1 - ax]
    assert np.max(np.abs(fit.left[:, ax] - left(rows))) < 1e-4
    assert np.max(np.abs(fit.right[:, ax] - right(rows))) < 1e-4
    assert abs(fit.sigma_px - s) < 1e-4 and abs(fit.width_px - width) < 1e-4


def test_devernay_is_pixel_locked_on_the_same_bar():
    # what the fit replaces: on the bar of 2 px at s = 0.42 Devernay's points lie 0.5 px
    # outside the edge and move with the phase by 0.07 px peak to peak
    left = lambda t: 80.3 + 0.01 * t  # noqa: E731
    img = _bar_image(left, lambda t: left(t) + 2.0, 0.42)
    pts = devernay(img, low=5.0, high=10.0)
    xy = pts.xy[(pts.grad[:, 0] < 0) & (pts.xy[:, 1] > 5) & (pts.xy[:, 1] < 395)]
    err = xy[:, 0] - left(xy[:, 1])
    assert np.median(err) < -0.3 and np.ptp(err - np.median(err)) > 0.04


def test_one_bent_edge_stays_its_own():
    # the right edge bulges by 0.4 px over a stretch, the left one is straight: the fit
    # gives each edge its own shape (a centre line and a width would not tell them apart)
    y = np.arange(400.0)
    left = lambda t: 90.2 + 0.0 * t  # noqa: E731
    right = lambda t: 92.7 + 0.4 * np.exp(-0.5 * ((t - 200.0) / 40.0) ** 2)  # noqa: E731
    img = _bar_image(left, right, 0.42, noise=1.0)
    fit = fit_bar(img, _start(left, y, -0.2), _start(right, y, 0.2))
    rows = fit.left[:, 1]
    dl = fit.left[:, 0] - left(rows)
    dr = fit.right[:, 0] - right(rows)
    # each within its noise (about 0.03 px a row at this SNR) of its own truth
    assert abs(np.mean(dl)) < 0.01 and abs(np.mean(dr)) < 0.01
    assert np.std(dl) < 0.05 and np.std(dr) < 0.05
    mid = np.abs(rows - 200.0) < 20
    assert abs(np.mean(fit.right[mid, 0]) - np.mean(fit.right[~mid & (np.abs(rows - 200) > 150),
                                                             0]) - 0.4) < 0.03


def test_which_strings_are_fitted():
    # sharp profiles (aliased) and strings narrower than THIN_SIGMAS pre-filtered sigmas
    def fit(s, w):
        return BarFit(np.zeros((1, 2)), np.zeros((1, 2)), s, w, 0.0)

    assert 0.58 < SHARP_PX < 0.6 and 2.6 < THIN_SIGMAS < 2.7
    assert needs_bar_fit(fit(0.42, 20.0), 1.0)          # sharp, whatever the width
    assert needs_bar_fit(fit(1.04, 3.0), 1.0)           # thin: 3 px at blur 1
    # the default synthetic harp (4 px at blur 1) and broad blurred strings keep Devernay's
    assert not needs_bar_fit(fit(np.hypot(1.0, 0.29), 4.0), 1.0)
    assert not needs_bar_fit(fit(2.0, 12.0), 1.0)


def test_strings_fitted_together_as_each_alone():
    # fit_bars puts the strings' rows side by side in the same arrays: each string's fit
    # must be the one it gets alone (to round-off), whatever its neighbours: bars of two
    # window widths, one across y (a string closer to horizontal), one bent, one too short,
    # one bright sheet region that is no bar, quick looks (every 8th row) and full fits
    # started from them, converging after different numbers of steps
    rng = np.random.default_rng(7)
    h, w = 420, 420
    x = np.arange(w, dtype=np.float64)[None, :]
    y = np.arange(h, dtype=np.float64)
    img = np.full((h, w), 235.0)
    bars = [(lambda t: 40.3 + 0.01 * t, 2.0, 0.42), (lambda t: 120.7 - 0.004 * t, 2.6, 0.55),
            (lambda t: 200.1 + 0.3 * np.exp(-0.5 * ((t - 210.0) / 40.0) ** 2), 3.0, 0.7),
            (lambda t: 300.5 + 0.002 * t, 6.0, 0.35)]
    for left, width, s in bars:
        img -= 160.0 * (ndtr((x - left(y)[:, None]) / s)
                        - ndtr((x - left(y)[:, None] - width) / s))
    # a horizontal bar across the right part of the photo (x from 340 on)
    xs = np.arange(340.0, 420.0)
    yy = y[:, None]
    band = 160.0 * (ndtr((yy - 150.4) / 0.5) - ndtr((yy - 152.9) / 0.5))
    img[:, 340:] -= band
    img += rng.normal(0.0, 1.0, img.shape)
    jobs = [BarJob(_start(left, y, -0.2), _start(lambda t, f=left, wd=width: f(t) + wd, y, 0.2),
                   sigma0=0.5, every=8) for left, width, _ in bars]
    jobs.append(BarJob(np.column_stack([xs, np.full_like(xs, 150.2)]),
                       np.column_stack([xs, np.full_like(xs, 153.1)]), every=1))
    yshort = np.arange(30.0)
    jobs.append(BarJob(_start(lambda t: 40.3 + 0 * t, yshort), _start(lambda t: 42.3 + 0 * t,
                                                                     yshort)))
    # no bar there: the sheet alone between two made-up edges
    jobs.append(BarJob(_start(lambda t: 160.0 + 0 * t, y), _start(lambda t: 163.0 + 0 * t, y)))
    quick = fit_bars(img, jobs)
    assert quick[5] is None and all(q is not None for q in quick[:5])
    full_jobs = [BarJob(j.edge_a, j.edge_b, start=q)
                 for j, q in zip(jobs[:4], quick[:4], strict=True)]
    for batch in (jobs, full_jobs):
        together = fit_bars(img, batch)
        for job, got in zip(batch, together, strict=True):
            alone = fit_bar(img, job.edge_a, job.edge_b, sigma0=job.sigma0, every=job.every,
                            start=job.start)
            assert (got is None) == (alone is None)
            if alone is None:
                continue
            assert got.left.shape == alone.left.shape
            for a, b in ((got.left, alone.left), (got.right, alone.right),
                         (got.sigma_px, alone.sigma_px), (got.width_px, alone.width_px),
                         (got.rms, alone.rms)):
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    # the bars' own edges found (the full fits)
    for (left, width, _), fit in zip(bars, fit_bars(img, full_jobs), strict=True):
        rows = fit.left[:, 1]
        assert abs(np.median(fit.left[:, 0] - left(rows))) < 0.02
        assert abs(fit.width_px - width) < 0.05


def test_too_few_rows_is_none():
    y = np.arange(30.0)
    img = _bar_image(lambda t: 50.0 + 0 * t, lambda t: 52.0 + 0 * t, 0.42, shape=(30, 100))
    assert fit_bar(img, _start(lambda t: 50.0 + 0 * t, y), _start(lambda t: 52.0 + 0 * t, y)) \
        is None


@pytest.mark.slow
def test_sharp_wide_strings_measured_within_tolerance():
    # the pixel-locking was of sharp edges, not of thin strings alone: 6 px strings at blur
    # 0.3 read 3.0 times the tolerance with Devernay's points (noise-free), within it now
    look = Look(background=235.0, contrast=160.0, noise=2.0, blur=0.3, seed=1)
    harp = render(HarpScene(1600, 1200, Strings(string_width_px=6.0),
                            look=look).with_corner_shift(-15.0))
    res = measure_image(harp.image)
    assert len(res.centres) == 12 and len(res.lines) == 24
    for ln in res.lines:
        d = [np.mean(np.abs(edge_truth_distance(ln.raw_points, e)[0])) for e in harp.edges]
        e = harp.edges[int(np.argmin(d))]
        true = tls_fit(edge_truth_distance(ln.raw_points, e)[1]).rms_px
        assert min(d) < 0.1
        assert abs(ln.rms_px - true) <= 0.01 * true + 0.005
