"""The distortion centre of the physical models stays within the frame (`FitOptions.centre_margin`,
docs/calibration.md): a bounded Levenberg-Marquardt, and why the bound is there."""

import warnings

import numpy as np
import pytest

from calharp.fit import FitOptions, field_difference, fit_model
from calharp.fit._lsq import lm
from calharp.fit.lines import LineObs, straightness
from calharp.models import OpenCVModel, PolyModel, RadialModel
from calharp.models.testing import synthetic_lines

SIZE = (1280, 1080)
PHYSICAL = OpenCVModel(SIZE, {"k1": 0.007, "k2": -1e-4, "p1": 1e-3, "s1": 5e-4},
                       centre=(660.0, 560.0))


def test_bounded_lm_holds_a_parameter_on_its_bound_and_solves_the_others():
    """min |A theta - b|^2 with theta_0 <= 1 where the free minimum has theta_0 = 3: the
    bounded solution is theta_0 = 1 and the others the least squares solution given it."""
    rng = np.random.default_rng(0)
    a = rng.normal(size=(40, 3))
    a[:, 1] += 0.9 * a[:, 0]  # correlated: held at its bound, theta_0 moves theta_1's optimum
    truth = np.array([3.0, -1.0, 0.5])
    b = a @ truth

    def fun_jac(theta, want_jac):
        return a @ theta - b, (a if want_jac else None)

    free, _ = lm(fun_jac, np.zeros(3), None)
    assert np.allclose(free, truth, atol=1e-6)
    upper = np.array([1.0, np.inf, np.inf])
    got, nfev = lm(fun_jac, np.zeros(3), None, upper=upper)
    rest = np.linalg.lstsq(a[:, 1:], b - a[:, 0] * 1.0, rcond=None)[0]
    assert got[0] == 1.0
    assert np.allclose(got[1:], rest, atol=1e-6)
    # the step that reaches the bound solves the others given it, so two steps do (the first
    # there, the second finds nothing left: 5 evaluations); a clipped step would leave them a
    # step meant for theta_0 = 3 to undo (7)
    assert nfev <= 5
    # a start outside the box is brought into it; a bound that does not bind changes nothing
    got, _ = lm(fun_jac, np.array([5.0, 0.0, 0.0]), None, upper=upper)
    assert got[0] == 1.0
    loose, _ = lm(fun_jac, np.zeros(3), None, lower=np.full(3, -10.0), upper=np.full(3, 10.0))
    assert np.allclose(loose, truth, atol=1e-6)


def _grid_lines(lens, angles, rng, noise):
    return [LineObs(p, 0) for p, _ in synthetic_lines(lens, angles, spacing=50.0, step=30.0,
                                                      noise_px=noise, rng=rng)]


class _Wobbly:
    """The OpenCV lens then a small non-radial wobble (degree 3..5, 0.09 px at most)."""

    image_size = SIZE

    def __init__(self) -> None:
        rng = np.random.default_rng(0)
        wob = PolyModel(SIZE, 5)
        th = np.zeros(wob.n_params)
        for k, n in enumerate(wob.param_names):
            if sum(int(v) for v in n.split("_")[1:]) >= 3:
                th[k] = 1e-4 * rng.normal()
        self.wobble = wob.with_params(th)

    def undistort(self, p):
        return self.wobble.undistort(PHYSICAL.undistort(p))

    def distort(self, q):
        return PHYSICAL.distort(self.wobble.distort(q))


def test_a_line_grid_cannot_pull_the_centre_out_of_the_frame():
    """One photo of a line grid (two orientations, as the discorpy grid), through a lens with
    its centre in the frame and a small non-radial wobble: without the bound, the OpenCV prism
    fit straightens the grid's lines better by moving its centre far out of the frame, where
    radial terms about it become a warp of the frame that two orientations cannot see, and
    corrects lines of other orientations by tenths of a pixel; with it (the default) the
    centre stays in the frame and the model corrects a new orientation nearly as the truth."""
    lens = _Wobbly()
    rng = np.random.default_rng(0)
    grid = _grid_lines(lens, (0.0, 90.0), rng, 0.02)
    new = _grid_lines(lens, (45.0, 135.0), rng, 0.0)
    w, h = SIZE
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bounded = fit_model(grid, FitOptions(model="opencv", opencv_terms="prism"),
                            image_size=SIZE)
        free = fit_model(grid, FitOptions(model="opencv", opencv_terms="prism",
                                          centre_margin=None), image_size=SIZE)
    cx, cy = bounded.model.centre
    assert -0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5
    fx, fy = free.model.centre
    assert not (-0.5 - w <= fx <= 2 * w - 0.5 and -0.5 - h <= fy <= 2 * h - 0.5)  # far out
    assert free.rms_after_px < bounded.rms_after_px  # it fits the grid's lines better ...
    ok = straightness(new, bounded.model).mean_line_rms_px
    bad = straightness(new, free.model).mean_line_rms_px
    assert ok < 0.05
    assert not bad < 5 * ok  # ... and corrects another orientation far worse (or not at all)
    # the true field modulo a homography: the bound does not make the centre right (two
    # orientations let it slide to the frame's corner here, 0.76 px against the wobble's
    # 0.09 px), but it keeps the model a lens's (3.4 px without it)
    err = field_difference(bounded.model, lens, SIZE).max_px
    assert err < 1.0
    assert not field_difference(free.model, lens, SIZE).max_px < 3 * err
    # the fit says where the bound held its centre
    held = [n for n in bounded.notes if n.code == "centre_on_bound"]
    on = [n for n, v, top in (("cx", cx, w - 0.5), ("cy", cy, h - 0.5)) if v <= -0.5 or v >= top]
    assert on and len(held) == 1 and held[0].figures["coordinates"] == on
    assert "held on the bound of the frame" in str(held[0])


@pytest.mark.parametrize("family", ["opencv", "radial", "division"])
def test_the_bound_changes_nothing_where_the_centre_is_in_the_frame(family):
    """In-family lines (a centre 20 px off the middle): the same fit with and without it."""
    true = (PHYSICAL if family == "opencv" else
            RadialModel(SIZE, [0.02, -0.002], centre=(660.0, 560.0), tangential=(1e-4, -2e-4)))
    rng = np.random.default_rng(1)
    lines = [(p, k) for p, k in synthetic_lines(true, (0.0, 45.0, 90.0, 135.0), spacing=90.0,
                                                noise_px=0.02, rng=rng)]
    kw = {"opencv_terms": "prism"} if family == "opencv" else (
        {"tangential": True} if family == "radial" else {})
    fits = [fit_model(lines, FitOptions(model=family, centre_margin=m, **kw), image_size=SIZE)
            for m in (0.0, None)]
    assert np.array_equal(fits[0].model.params, fits[1].model.params)
    assert not any(n.code == "centre_on_bound" for n in fits[0].notes)


def test_centre_margin_is_checked():
    with pytest.raises(ValueError, match="centre_margin"):
        FitOptions(centre_margin=-0.1)
