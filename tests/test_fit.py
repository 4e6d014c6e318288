"""Plumb-line fitting against synthetic ground truth."""

import numpy as np
import pytest

from calharp.fit import (
    LineObs,
    coverage_map,
    cross_validate,
    field_difference,
    fit_homography,
    fit_model,
    orientation_groups,
    straightness,
)
from calharp.models import DivisionModel, OpenCVModel, PolyModel, RadialModel
from calharp.models.testing import synthetic_lines

SIZE = (3504, 2336)
NOISE = 0.02
# Moves the corners by ~40 px (x) and ~26 px (y).
RADIAL = RadialModel(SIZE, [0.02, 0.004, -0.002], centre=(1780.0, 1150.0))
DIVISION = DivisionModel(SIZE, [0.019, 0.002], centre=(1740.0, 1175.0))
OPENCV = OpenCVModel(SIZE, {"k1": -0.02, "k2": -0.003, "k3": 0.002, "p1": 2e-4, "p2": -1e-4},
                     centre=(1760.0, 1160.0))


def _lines(true, angles=(0, 45, 90, 135), noise=NOISE, step=30.0, spacing=90.0, seed=0):
    return synthetic_lines(true, angles, spacing=spacing, step=step, noise_px=noise,
                           rng=np.random.default_rng(seed))


@pytest.fixture(scope="module")
def radial_data():
    train = _lines(RADIAL)
    held = _lines(RADIAL, angles=(20, 65, 110, 155), noise=0.0, spacing=150.0)
    return train, held


@pytest.fixture(scope="module")
def poly_fit(radial_data):
    return fit_model(radial_data[0], model="poly", degree=11, image_size=SIZE)


def test_synthetic_distortion_is_strong():
    corners = np.array([[0, 0], [SIZE[0] - 1, SIZE[1] - 1]], float)
    assert np.abs(RADIAL.undistort(corners) - corners).max() > 35


def test_poly_fit_reaches_noise(poly_fit, radial_data):
    res = poly_fit
    n_pts = sum(len(p) for p, _ in radial_data[0])
    assert res.n_points == n_pts > 10000 and res.n_lines == len(radial_data[0])
    assert res.rms_before_px > 1.0
    # Expected residual: NOISE * sqrt(1 - (P + 2 L) / N) ~ 0.0196 px.
    assert 0.018 < res.rms_after_px < 0.0205
    assert 0.018 < res.mean_line_rms_after_px < 0.0205
    assert [h["degree"] for h in res.degree_history] == [3, 5, 7, 9, 11, 11]
    assert res.degree_history[-1]["stage"] == "linear"
    assert res.dropped_lines == () and sum(res.dropped_points.values()) == 0
    assert set(res.image_rms_px) == {0, 1, 2, 3}
    assert [n.code for n in res.notes] == ["modulo_homography"]
    assert res.model.n_params == 148 and res.model.gauge_violation() < 1e-12
    assert res.model.meta["fit"]["rms_after_px"] == res.rms_after_px


def test_poly_fit_held_out_orientation(poly_fit, radial_data):
    held = straightness(radial_data[1], poly_fit.model)  # noise-free lines at 20/65/110/155 deg
    raw = straightness(radial_data[1])
    assert raw.mean_line_rms_px > 1.0
    assert held.mean_line_rms_px <= 0.01


def test_poly_fit_field_difference(poly_fit):
    # Over the whole frame, corners included. The max sits at the extreme corners, where a
    # degree-11 polynomial amplifies the noise most: 0.03 to 0.08 px over noise draws at this
    # density (12k points, 0.02 px), 0.01 px 100 px inside the frame.
    fd = field_difference(poly_fit.model, RADIAL, SIZE)
    assert fd.max_px <= 0.05
    assert fd.rms_px <= 0.01
    inset = field_difference(poly_fit.model, _Inset(poly_fit.model), SIZE)
    assert inset.max_px < 1e-9  # the helper below is exact
    h = fd.homography
    gx, gy = np.meshgrid(np.linspace(100, SIZE[0] - 101, 60), np.linspace(100, SIZE[1] - 101, 40))
    p = np.column_stack([gx.ravel(), gy.ravel()])
    qa = poly_fit.model.undistort(p)
    qb = RADIAL.undistort(p)
    w = h[2, 0] * qb[:, 0] + h[2, 1] * qb[:, 1] + h[2, 2]
    hb = np.column_stack([(h[0, 0] * qb[:, 0] + h[0, 1] * qb[:, 1] + h[0, 2]) / w,
                          (h[1, 0] * qb[:, 0] + h[1, 1] * qb[:, 1] + h[1, 2]) / w])
    assert np.hypot(*(qa - hb).T).max() < 0.02


class _Inset(RadialModel):
    """A model that undistorts exactly like another one (checks field_difference's zero)."""

    def __init__(self, other):
        super().__init__(other.image_size, [0.0])
        self._other = other

    def undistort(self, xy):
        return self._other.undistort(xy)


def test_poly_fit_round_trip(poly_fit):
    from calharp.models.base import frame_grid

    g = frame_grid(SIZE, 16.0)
    m = poly_fit.model
    assert np.abs(m.distort(m.undistort(g)) - g).max() < 1e-4


@pytest.mark.parametrize(
    ("kind", "true", "kw"),
    [
        ("radial", RADIAL, {}),
        ("radial", RadialModel(SIZE, [0.02, 0.004], centre=(1780.0, 1150.0),
                               tangential=(3e-4, -2e-4)), {"n_radial": 2, "tangential": True}),
        ("division", DIVISION, {}),
        ("opencv", OPENCV, {}),
        ("poly", DIVISION, {"degree": 11}),
    ],
)
def test_parametric_fits(kind, true, kw):
    train = _lines(true, step=60.0, seed=3)
    res = fit_model(train, model=kind, image_size=SIZE, **kw)
    assert res.model.type_name == kind
    assert 0.017 < res.rms_after_px < 0.021
    fd = field_difference(res.model, true, SIZE)
    assert fd.max_px < (0.05 if kind == "poly" else 0.02)
    held = straightness(_lines(true, angles=(20, 110), noise=0.0, spacing=200.0), res.model)
    assert held.mean_line_rms_px < 0.01
    if kind != "poly":
        assert np.allclose(res.model.centre, true.centre, atol=3.0)
        truth = dict(zip(true.param_names, true.params, strict=True))
        for name, value in zip(res.model.param_names, res.model.params, strict=True):
            if name.startswith("k") and name in truth and truth[name] != 0:
                assert abs(value - truth[name]) < 0.1 * abs(truth[name]) + 2e-3


def test_opencv_rational_fit_does_not_shrink():
    train = _lines(OPENCV, step=60.0, seed=4)
    res = fit_model(train, model="opencv", opencv_terms="rational", image_size=SIZE)
    assert 0.017 < res.rms_after_px < 0.021  # below the noise would mean a shrunk image
    assert field_difference(res.model, OPENCV, SIZE).max_px < 0.05
    focal = [n.figures for n in res.notes if n.code == "opencv_nominal_focal"]
    assert focal == [{"focal_px": res.model.focal}]


def test_single_orientation_refused():
    lines = _lines(RADIAL, angles=(0,), step=60.0)
    with pytest.raises(ValueError, match="one orientation.*allow_single_orientation"):
        fit_model(lines, degree=5, image_size=SIZE)
    with pytest.warns(UserWarning, match="SINGLE ORIENTATION"):
        res = fit_model(lines, degree=5, image_size=SIZE, allow_single_orientation=True)
    one = next(w for w in res.warnings if w.code == "single_orientation")
    assert one.figures["spread_deg"] < one.figures["min_spread_deg"] == 20.0
    assert str(one).startswith("SINGLE ORIENTATION: all lines share one orientation")
    # Near-parallel lines (spread < 20 deg) count as one orientation too.
    lines2 = lines + _lines(RADIAL, angles=(10,), step=60.0)
    with pytest.raises(ValueError, match="one orientation"):
        fit_model(lines2, degree=5, image_size=SIZE)


def test_outlier_line_and_points_dropped():
    rng = np.random.default_rng(5)
    lines = [LineObs(p, img) for p, img in _lines(RADIAL, step=60.0, seed=5)]
    # An outlier line: a gentle arc (sagitta 3 px) that no lens makes straight with the rest.
    t = np.linspace(-1, 1, 60)
    arc = np.column_stack([1700 + 800 * t, 1000 + 3.0 * (1 - t**2)])
    bad_index = len(lines)
    lines.append(LineObs(arc + rng.normal(0, NOISE, arc.shape), image=1, label="arc"))
    # Outlier points: 5 spikes of 2 px on line 7.
    p7 = lines[7].points.copy()
    p7[[3, 9, 15, 21, 27]] += np.array([0.0, 2.0])
    lines[7] = LineObs(p7, lines[7].image)
    res = fit_model(lines, degree=9, image_size=SIZE)
    assert bad_index in res.dropped_lines
    assert len(res.dropped_lines) == 1
    assert res.dropped_points.get(7) == 5
    assert np.isnan(res.line_rms_px[bad_index])
    assert np.isnan(res.residuals_px[7][[3, 9, 15, 21, 27]]).all()
    by = {w.code: w.figures for w in res.warnings}
    assert by["outlier_lines_dropped"]["lines"] == [bad_index]
    assert by["outlier_points_dropped"]["n_points"] == 5
    assert any("outlier points" in str(w) for w in res.warnings)
    assert 0.017 < res.rms_after_px < 0.021
    assert field_difference(res.model, RADIAL, SIZE).max_px < 0.1


def test_coverage_warning():
    halves = [(p[p[:, 0] < SIZE[0] / 2], i) for p, i in _lines(RADIAL, step=60.0)]
    lines = [(p, i) for p, i in halves if len(p) >= 10]
    res = fit_model(lines, degree=5, image_size=SIZE)
    assert len(res.orientations_deg) == 4
    assert res.coverage.shape == (6, 8)
    assert (res.coverage[:, 4:] == 0).all() and (res.coverage[:, :3] > 0).all()
    empty = next(w for w in res.warnings if w.code == "empty_cells")
    assert empty.figures["n_cells"] == 48
    # every cell of the right half (columns 4..7 of 8, 6 rows) is empty
    assert sum(col >= 4 for col, _ in empty.figures["cells"]) == 6 * 4
    assert "hold no line point" in str(empty)
    counts = coverage_map(np.array([[0.0, 0.0], [3503.0, 2335.0]]), SIZE)
    assert counts.shape == (6, 8)
    assert counts[0, 0] == 1 and counts[5, 7] == 1 and counts.sum() == 2


def test_cross_validate_photos():
    lines = _lines(RADIAL, angles=(0, 45, 90, 135, 20), step=90.0, seed=6)
    cv = cross_validate(lines, degree=7, image_size=SIZE)
    # every photo is its own orientation: leaving one out keeps 4, enough for a polynomial
    assert cv.split == "orientations" and cv.n_folds == 5
    assert [r.image for r in cv.rows] == [0, 1, 2, 3, 4]
    for row in cv.rows:
        assert 0.015 < row.in_sample_rms_px < 0.022
        assert row.held_out_rms_px < 0.05
    one = cross_validate(lines, held_out=[4], degree=7, image_size=SIZE)
    assert [r.image for r in one.rows] == [4]
    assert one.rows[0].held_out_mean_line_rms_px < 0.03


def test_cross_validate_four_orientations_splits_lines():
    # Leaving one of 4 orientations out leaves 3, which do not constrain a polynomial.
    lines = _lines(RADIAL, step=120.0, seed=6)
    forced = cross_validate(lines, degree=5, image_size=SIZE, split="photos", max_nfev=20)
    # every training fold keeps 3 of the 4 orientations: too few, and the notes say so
    assert [(n.code, n.figures) for n in forced.notes] == [
        ("held_out_kept_lines", {"fit": "full"}),
        ("weak_training_folds", {"needed": 4, "folds": [(0, 3), (1, 3), (2, 3), (3, 3)]})]
    assert str(forced.notes[1]).startswith("WARNING")
    assert forced.held_out_rms_px > 1.0  # pixels: the degeneracy is real
    cv = cross_validate(lines, degree=5, image_size=SIZE)
    assert cv.split == "lines" and cv.n_folds == 2
    # by lines, as orientations and photos (one orientation each) would keep 3 in fold 0
    assert [(n.code, n.figures) for n in cv.notes] == [
        ("held_out_kept_lines", {"fit": "full"}),
        ("weaker_split", {"split": "lines", "needed": 4, "affordable": True, "tried": [
            {"split": "orientations", "fold": 0, "orientations": 3},
            {"split": "photos", "fold": 0, "orientations": 3}]}),
        ("alternate_lines", {})]
    assert len(cv.rows) == 4 and cv.held_out_rms_px < 0.03


def test_few_orientations_flagged():
    lines = _lines(RADIAL, angles=(0, 90), step=60.0)
    with pytest.warns(UserWarning, match="FEW ORIENTATIONS"):
        res = fit_model(lines, degree=5, image_size=SIZE)
    assert res.field_sigma_max_px > 1.0
    poor = next(w for w in res.warnings if w.code == "poorly_constrained")
    assert poor.figures["field_sigma_max_px"] == res.field_sigma_max_px > 1.0
    assert str(poor).startswith("POORLY CONSTRAINED")
    few = next(w for w in res.warnings if w.code == "few_orientations")
    assert few.figures["n_orientations"] == 2
    assert len(res.orientations_deg) == 2
    assert field_difference(res.model, RADIAL, SIZE).max_px > 1.0  # and truly wrong
    good = fit_model(_lines(RADIAL, step=60.0), degree=5, image_size=SIZE)
    assert good.field_sigma_max_px < 0.1 and not good.warnings
    groups = orientation_groups(np.array([179.0, 1.0, 44.0, 46.0, 90.0]))
    assert np.allclose(groups, [0.0, 45.0, 90.0], atol=1e-9)


def test_cross_validate_single_photo_splits_lines():
    lines = [(p, 0) for p, _ in _lines(RADIAL, step=60.0, seed=7)]
    cv = cross_validate(lines, degree=5, image_size=SIZE)
    assert cv.split == "lines" and cv.n_folds == 2 and len(cv.rows) == 1
    assert "alternate_lines" in [n.code for n in cv.notes]
    assert cv.held_out_rms_px < 0.03


def test_field_difference_ignores_homography():
    h = np.array([[1.01, 0.002, 3.0], [-0.001, 0.995, -2.0], [2e-6, -1e-6, 1.0]])

    class Warped(RadialModel):
        def undistort(self, xy):
            q = RADIAL.undistort(xy)
            w = h[2, 0] * q[:, 0] + h[2, 1] * q[:, 1] + 1
            return np.column_stack([(h[0, 0] * q[:, 0] + h[0, 1] * q[:, 1] + h[0, 2]) / w,
                                    (h[1, 0] * q[:, 0] + h[1, 1] * q[:, 1] + h[1, 2]) / w])

    warped = Warped(SIZE, [0.0])
    fd = field_difference(warped, RADIAL, SIZE)
    assert fd.raw_max_px > 5 and fd.max_px < 1e-6
    np.testing.assert_allclose(fd.homography, h, rtol=1e-6, atol=1e-9)
    src = np.random.default_rng(0).uniform(0, 3000, (50, 2))
    assert np.allclose(fit_homography(src, src), np.eye(3), atol=1e-9)


def test_straightness_and_input_checks():
    pts = np.column_stack([np.arange(50.0), 2 * np.arange(50.0)])
    st = straightness([pts, (pts[:, ::-1].copy(), 1)])
    assert st.rms_px < 1e-12 and st.n_points == 100
    with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
        fit_model([np.zeros((5, 3))], image_size=SIZE)
    with pytest.raises(ValueError, match="at least 3 lines"):
        fit_model([pts, pts + 1], image_size=SIZE)
    with pytest.raises(ValueError, match="unknown model"):
        fit_model(_lines(RADIAL, step=120.0), model="fisheye", image_size=SIZE)


def test_fit_from_initial_model_and_tuple_input():
    lines = _lines(DIVISION, step=90.0, seed=8)
    res = fit_model(lines, model=PolyModel(SIZE, 5), degree=7, image_size=SIZE)
    assert [h["degree"] for h in res.degree_history][:2] == [5, 7]
    assert res.rms_after_px < 0.021


def test_exact_jacobian_of_tls_residuals():
    from calharp.fit._lsq import Packed, residual_jac

    lines = [LineObs(p, i) for p, i in _lines(RADIAL, step=200.0)]
    pk = Packed(lines, range(len(lines)), {i: np.ones(len(o.points), bool)
                                           for i, o in enumerate(lines)})
    model = PolyModel(SIZE, 5)
    rng = np.random.default_rng(3)
    theta = 1e-3 * rng.normal(size=model.n_params)
    _, dq3 = model.dundistort_dparams(pk.points)
    dq = (dq3[:, 0, :].copy(), dq3[:, 1, :].copy())

    def res(th):
        q = pk.points + np.column_stack([dq[0] @ th, dq[1] @ th])
        return residual_jac(q, dq, pk)

    _, jac = res(theta)
    fd = np.empty_like(jac)
    for k in range(theta.size):
        e = np.zeros_like(theta)
        e[k] = 1e-7
        fd[:, k] = (res(theta + e)[0] - res(theta - e)[0]) / 2e-7
    assert np.abs(jac - fd).max() < 1e-5 * np.abs(fd).max()


def test_line_weight_equals_duplicated_line():
    base = [LineObs(p, i) for p, i in _lines(DIVISION, step=120.0, seed=9)]
    weighted = base[:-1] + [LineObs(base[-1].points, base[-1].image, weight=2.0)]
    doubled = base + [base[-1]]
    a = fit_model(weighted, degree=5, image_size=SIZE, robust=False)
    b = fit_model(doubled, degree=5, image_size=SIZE, robust=False)
    np.testing.assert_allclose(a.model.params, b.model.params, rtol=1e-6, atol=1e-10)


def test_fitted_model_file_round_trip(poly_fit, tmp_path):
    from calharp.models import load_model, save_model
    from calharp.models.base import frame_grid

    path = tmp_path / "fit.json"
    save_model(poly_fit.model, path, command="calharp fit test")
    back = load_model(path)
    assert back.meta["fit"]["rms_after_px"] == poly_fit.rms_after_px
    assert back.meta["provenance"]["calharp_version"]
    g = frame_grid(SIZE, 100.0)
    np.testing.assert_array_equal(back.undistort(g), poly_fit.model.undistort(g))
    assert np.abs(back.distort(back.undistort(g)) - g).max() < 1e-4


@pytest.mark.slow
def test_auto_degree_picks_by_bic():
    lines = _lines(RADIAL, step=60.0, seed=10)
    auto = fit_model(lines, degree="auto", image_size=SIZE)
    full = fit_model(lines, degree=11, image_size=SIZE)
    # The true lens is radial up to r^6 (degree 7 in u, v): higher degrees only add variance.
    assert auto.model.degree == 7
    assert [h["stage"] for h in auto.degree_history][-2:] == ["auto", "linear"]
    fd_auto = field_difference(auto.model, RADIAL, SIZE).max_px
    fd_full = field_difference(full.model, RADIAL, SIZE).max_px
    assert fd_auto < fd_full and fd_auto < 0.05
    assert auto.field_sigma_max_px < full.field_sigma_max_px
    with pytest.raises(ValueError, match="'auto'"):
        fit_model(lines, degree="best", image_size=SIZE)


def test_one_clustering_of_orientations_for_strings_and_lines():
    """calharp.counts and the fit cluster directions with the same function: on any set of
    directions, the fit's groups are the strings' orientations with single members kept."""
    from calharp.counts import orientations

    rng = np.random.default_rng(3)
    for _ in range(200):
        centres = rng.uniform(0, 180, rng.integers(1, 5))
        a = np.concatenate([c + rng.normal(0, 2.0, rng.integers(1, 6)) for c in centres])
        fit_groups = orientation_groups(a)
        strings = orientations(list(a), min_strings=1)
        assert len(fit_groups) == len(strings)
        assert np.allclose(sorted(g % 180 for g in fit_groups),
                           [m for m, _ in strings], atol=1e-4)
        assert sum(n for _, n in strings) == a.size


def test_orientations_of_a_fit_count_lines():
    from calharp.fit.lines import MIN_LINES_PER_ORIENTATION, as_lines, line_groups, n_orientations

    lines = as_lines(_lines(RADIAL, step=60.0))  # 4 directions, many lines each
    assert n_orientations(lines) == 4
    g = line_groups(lines)
    # a direction held by fewer lines than MIN_LINES_PER_ORIENTATION does not count...
    few = [ln for ln, k in zip(lines, g, strict=True) if k != g[0]]
    few += [ln for ln, k in zip(lines, g, strict=True) if k == g[0]][
        :MIN_LINES_PER_ORIENTATION - 1]
    assert n_orientations(few) == 3
    # ...unless no direction has more
    tiny = [next(ln for ln, k in zip(lines, g, strict=True) if k == v) for v in np.unique(g)]
    assert n_orientations(tiny) == 4


class _Near(RadialModel):
    """A correction defined only within `radius` px of the frame's centre (an inverse that
    fails elsewhere returns NaN, as the implicit models do)."""

    def __init__(self, other, radius):
        super().__init__(other.image_size, [0.0])
        self._other, self._radius = other, radius

    def undistort(self, xy):
        q = np.array(self._other.undistort(xy), dtype=np.float64)
        p = np.asarray(xy, dtype=np.float64)
        far = np.hypot(p[:, 0] - SIZE[0] / 2, p[:, 1] - SIZE[1] / 2) > self._radius
        q[far] = np.nan
        return q


def test_field_difference_over_the_points_both_correct():
    from calharp.errors import DegenerateModelError

    # a wide disc: compared where both are defined, exactly zero there
    fd = field_difference(RADIAL, _Near(RADIAL, 800.0), SIZE, grid=(36, 24))
    assert 4 <= fd.n_points < 36 * 24
    assert fd.max_px < 1e-9
    # a disc holding no grid point: a clear error, not an IndexError from an empty sample
    with pytest.raises(DegenerateModelError, match=r"only 0 of 864 points .* needs 4"):
        field_difference(RADIAL, _Near(RADIAL, 10.0), SIZE, grid=(36, 24))
