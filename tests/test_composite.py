"""The physical model plus a regularised polynomial residual (calharp.models.CompositeModel,
calharp.fit.residual): the model, its file, its fit, its uncertainty, and its place in the
choice by held-out orientations."""

import json
import warnings

import numpy as np
import pytest

from calharp.fit import choose_model, default_candidates, field_difference
from calharp.fit.lines import as_lines, pack_all
from calharp.fit.residual import composite_field_sigma, fit_composite, fit_residual
from calharp.models import CompositeModel, OpenCVModel, PolyModel, load_model, save_model
from calharp.models.base import frame_grid
from calharp.models.testing import synthetic_lines

SIZE = (1600, 1200)
PHYSICAL = OpenCVModel(SIZE, {"k1": -0.05, "k2": 0.01, "p1": 3e-4, "s1": 2e-4},
                       centre=(806.7, 594.1))
ANGLES = (0, 45, 90, 135, 0, 90)


class _Lens:
    """A lens outside every physical family: OpenCV's, then a wobble of degree 3..5."""

    def __init__(self, amp: float, seed: int) -> None:
        rng = np.random.default_rng(seed)
        wob = PolyModel(SIZE, 5)
        th = np.zeros(wob.n_params)
        for k, n in enumerate(wob.param_names):
            if sum(int(v) for v in n.split("_")[1:]) >= 3:
                th[k] = amp * rng.normal()
        self.wobble = wob.with_params(th)
        self.image_size = SIZE

    def undistort(self, p):
        return self.wobble.undistort(PHYSICAL.undistort(p))

    def distort(self, q):
        return PHYSICAL.distort(self.wobble.distort(q))


def _composite(amp: float = 2e-4, seed: int = 0) -> CompositeModel:
    tmpl = CompositeModel.residual_template(PHYSICAL, 5)
    th = np.random.default_rng(seed).normal(0.0, amp, tmpl.n_params)
    return CompositeModel(PHYSICAL, tmpl.with_params(th), weight=0.01)


def test_composite_maps_derivatives_and_file(tmp_path):
    """undistort = residual o physical; distort inverts it; the chain rule's derivatives
    match finite differences; the model file gives back the same map (and is refused when
    its parts are not of the right kinds)."""
    m = _composite()
    p = frame_grid(SIZE, 40.0)
    q = m.undistort(p)
    assert np.allclose(q, m.residual.undistort(PHYSICAL.undistort(p)), atol=1e-12)
    assert np.abs(m.distort(q) - p).max() < 1e-6
    assert m.residual_field()["max_px"] > 0.05  # the residual is not nothing
    # derivatives: one physical and one residual parameter, and a free subset's order
    q0, dq = m.dundistort_dparams(p[:60])
    t = m.params
    for k in (3, m.n_physical + 7):
        h = 1e-6 * max(1.0, abs(t[k]))
        tp, tm = t.copy(), t.copy()
        tp[k] += h
        tm[k] -= h
        fd = (m.with_params(tp).undistort(p[:60]) - m.with_params(tm).undistort(p[:60])) / (2 * h)
        assert np.abs(fd - dq[:, :, k]).max() < 1e-5 * max(1.0, np.abs(fd).max())
    _, sub = m.dundistort_dparams(p[:60], np.array([m.n_physical + 7, 3]))
    assert np.array_equal(sub[:, :, 0], dq[:, :, m.n_physical + 7])
    assert np.array_equal(sub[:, :, 1], dq[:, :, 3])
    e = 1e-3
    num = (m.undistort(p[:20] + [e, 0]) - m.undistort(p[:20] - [e, 0])) / (2 * e)
    assert np.abs(num - m.jacobian(p[:20])[:, :, 0]).max() < 1e-6
    path = tmp_path / "composite.json"
    save_model(m, path, command="test")
    back = load_model(path)
    assert isinstance(back, CompositeModel) and back.weight == m.weight
    assert np.abs(back.undistort(p) - q).max() < 1e-9
    assert np.abs(back.distort(q) - p).max() < 1e-6
    d = json.loads(path.read_text())
    assert d["type"] == "composite" and d["parameters"]["physical"]["type"] == "opencv"
    d["parameters"]["residual"]["type"] = "radial"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="parameters.residual.type should be one of poly"):
        load_model(bad)


@pytest.mark.slow
def test_undistorted_image_of_a_composite_lens():
    """`undistort_image` resamples through the composite's distort: the edges of straight
    lines land where the model says (as for the physical families)."""
    from test_undistort import edge_position_error, photo_of_pattern

    from calharp.undistort import undistort_image

    small = (900, 600)
    phys = OpenCVModel(small, {"k1": -0.06, "p1": 4e-4}, centre=(455.0, 296.0))
    tmpl = CompositeModel.residual_template(phys, 5)
    th = np.random.default_rng(4).normal(0.0, 3e-4, tmpl.n_params)
    m = CompositeModel(phys, tmpl.with_params(th), weight=0.01)
    res = undistort_image(photo_of_pattern(m), m, fit="same")
    assert res.map_error_px < 1e-3
    err = edge_position_error(res)
    assert err.max() < 0.05 and np.sqrt(np.mean(err**2)) < 0.015


@pytest.mark.slow
def test_residual_fit_recovers_a_residual_the_lines_see():
    """Lines through a composite lens, the true physical part given: the residual fitted with
    a small weight brings the field near the truth (modulo a homography; RMS over the frame
    within 15% of the physical part's error), where the physical part alone is off by the
    wobble; a large weight gives the physical model back."""
    true = _composite(3e-4, seed=1)
    lines = as_lines(synthetic_lines(true, (0, 45, 90, 135), spacing=60.0, step=15.0,
                                     noise_px=0.005, rng=np.random.default_rng(2)))
    pk = pack_all(lines)
    off = field_difference(true, PHYSICAL, SIZE)
    small = field_difference(true, fit_residual(PHYSICAL, pk, 1e-4, SIZE, degree=5), SIZE)
    large = fit_residual(PHYSICAL, pk, 1e4, SIZE, degree=5)
    assert off.max_px > 0.2
    # the corners, beyond the last line, are extrapolated
    assert small.rms_px < 0.15 * off.rms_px and small.max_px < 0.3 * off.max_px
    assert field_difference(PHYSICAL, large, SIZE).max_px < 0.05 * off.max_px


@pytest.mark.slow
@pytest.mark.parametrize("weight", [0.01, 1.0])
def test_uncertainty_through_both_stages_matches_refits(weight):
    """The composite's 1-sigma (pointwise, modulo a homography) against 16 refits of the
    whole two-stage fit (physical model, then residual) on fresh noise: the empirical spread
    of the field is within a factor 1.5 of the prediction over the frame (median ratio), and
    within a factor 2 everywhere (measured: median 0.94 at weight 0.01, 0.82 at weight 1). At
    weight 1 the physical stage's own uncertainty is most of it."""
    from calharp.fit import FitOptions, fit_model
    from calharp.fit.diagnostics import sigma_grid
    from calharp.models.compare import apply_homography, fit_homography

    lens = _Lens(3e-4, seed=0)
    opts = FitOptions(model="opencv", opencv_terms="prism", robust=False, diagnostics=False)
    grid = sigma_grid(SIZE, (25, 17))
    fields = []
    first = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for seed in range(16):
            lines = as_lines(synthetic_lines(lens, ANGLES, spacing=80.0, step=30.0,
                                             noise_px=0.02, rng=np.random.default_rng(seed)))
            phys = fit_model(lines, opts, image_size=SIZE).model
            comp = fit_residual(phys, pack_all(lines), weight, SIZE)
            fields.append(comp.undistort(grid))
            if first is None:
                first = (comp, lines)
    ref = np.mean(fields, axis=0)
    dev = [f - ref for f in fields]
    dev = [apply_homography(fit_homography(ref + d, ref), ref + d) - ref for d in dev]
    empirical = np.sqrt(np.mean([np.sum(d * d, axis=1) for d in dev], axis=0))
    comp, lines = first
    free = ["cx", "cy", *opts.terms]
    both, _ = composite_field_sigma(comp, lines, SIZE, physical_free=free, simultaneous=False)
    ratio = empirical / both.ravel()
    assert 0.67 < float(np.median(ratio)) < 1.5
    assert 0.5 < ratio.min() and ratio.max() < 2.0
    if weight >= 1.0:
        # a stiff residual cannot absorb the physical fit's noise: the residual stage alone
        # (physical parameters held fixed) would say several times less (2.85 measured)
        alone, _ = composite_field_sigma(comp, lines, SIZE, physical_free=[],
                                         simultaneous=False)
        assert float(np.median(empirical / alone.ravel())) > 2.0


@pytest.mark.slow
def test_the_choice_takes_the_composite_only_beyond_the_noise():
    """An off-family lens (OpenCV + a 0.4 px wobble): the composite predicts held-out
    orientations better than every physical family beyond the noise, is chosen, and its field
    is closer to the truth than the physical model's. An in-family lens (OpenCV alone): the
    composite is scored but not chosen (not better beyond the noise)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        off = _Lens(3e-4, seed=0)
        lines = synthetic_lines(off, ANGLES, spacing=80.0, step=15.0, noise_px=0.01,
                                rng=np.random.default_rng(0))
        ch = choose_model(lines, default_candidates(), image_size=SIZE, residual=True,
                          max_field_sigma_px=5.0)
        by = {c.name: c for c in ch.scores}
        comp = by["opencv prism + poly 7"]
        assert comp.chosen and ch.fit.model.type_name == "composite"
        assert comp.note.code == "composite_scored" and comp.note.figures["first"]
        assert comp.split == "orientations"
        # its held-out figure is that of the weight chosen on the same folds: the notes say so
        optimistic = [n for n in ch.cross_validation.notes
                      if n.code == "composite_weight_optimistic"]
        assert [n.figures for n in optimistic] == [comp.note.figures]
        assert comp.held_out_mean_line_rms_px < 0.9 * by["opencv prism"].held_out_mean_line_rms_px
        assert ch.reason.code == "composite_predictor"
        assert ch.reason.figures["other"] == "opencv prism"
        err_comp = field_difference(off, ch.fit.model, SIZE).max_px
        err_phys = field_difference(off, ch.alternatives["opencv prism"].model, SIZE).max_px
        assert err_comp < 0.5 * err_phys
        assert np.isfinite(ch.fit.field_sigma_max_px) and ch.fit.field_sigma_max_px > 0

        lines = synthetic_lines(PHYSICAL, ANGLES, spacing=80.0, step=15.0, noise_px=0.01,
                                rng=np.random.default_rng(1))
        ch = choose_model(lines, default_candidates(), image_size=SIZE, residual=True,
                          max_field_sigma_px=5.0)
        by = {c.name: c for c in ch.scores}
        comp = by["opencv prism + poly 7"]
        assert not comp.chosen and ch.fit.model.type_name != "composite"
        assert np.isfinite(comp.held_out_mean_line_rms_px)
        assert comp.note.code == "composite_scored" and not comp.note.figures["first"]
        assert "not better than" in str(comp.note)


def test_fit_composite_keeps_the_physical_fits_lines(tmp_path):
    """The composite fitted to all lines keeps the physical fit's lines and points, fits
    them at least as well, and records its weight and what its residual adds."""
    from calharp.fit import FitOptions, fit_model

    lens = _Lens(3e-4, seed=3)
    lines = as_lines(synthetic_lines(lens, (0, 45, 90, 135), spacing=90.0, step=30.0,
                                     noise_px=0.01, rng=np.random.default_rng(3)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        phys = fit_model(lines, model="opencv", opencv_terms="prism", image_size=SIZE)
    res = fit_composite(lines, phys, 0.01, SIZE, physical_free=["cx", "cy",
                                                                 *FitOptions(opencv_terms="prism").terms])
    assert isinstance(res.model, CompositeModel)
    assert res.masks.keys() == phys.masks.keys() and res.dropped_lines == phys.dropped_lines
    assert res.rms_after_px < phys.rms_after_px
    assert res.model.meta["fit"]["residual_weight"] == 0.01
    assert res.model.meta["fit"]["residual_field"]["max_px"] > 0
    added = res.notes[-1]
    assert res.notes[:-1] == phys.notes and added.code == "composite_residual"
    field = res.model.meta["fit"]["residual_field"]
    assert added.figures == {"physical": "opencv", "degree": res.model.residual.degree,
                             "weight": 0.01, "max_px": field["max_px"], "rms_px": field["rms_px"]}
    assert res.model.meta["fit"]["notes"][-1] == str(added)
    assert res.field_sigma_px.shape == (17, 25) and res.field_sigma_max_px > 0
    save_model(res.model, tmp_path / "m.json", command="test")
    assert load_model(tmp_path / "m.json").meta["fit"]["residual_weight"] == 0.01


@pytest.mark.slow
def test_commands_read_a_composite_model(tmp_path, capsys):
    """export fits the target family to the whole composite correction and says, in its
    notes and on stderr, how much the polynomial residual moves the physical correction (what
    no other tool's camera holds but as far as its fit residual says); measure --model and
    undistort use the composite file."""
    import cv2

    from calharp.cli import main
    from calharp.models.formats import load_calibration
    from calharp.synth import HarpScene, Look, Strings, render

    small = (800, 600)
    phys = OpenCVModel(small, {"k1": -0.06, "p1": 4e-4}, centre=(405.0, 296.0))
    tmpl = CompositeModel.residual_template(phys, 5)
    th = np.random.default_rng(4).normal(0.0, 3e-4, tmpl.n_params)
    m = CompositeModel(phys, tmpl.with_params(th), weight=0.01)
    added = m.residual_field()
    model = tmp_path / "composite.json"
    save_model(m, model, command="test")
    out = tmp_path / "cam.yml"
    assert main(["export", "--model", str(model), "--to", "opencv", "-o", str(out)]) == 0
    cap = capsys.readouterr()
    assert f"the residual moves the opencv correction by up to {added['max_px']:.4f} px" in cap.err
    assert "calharp model: composite (opencv then a polynomial residual" in out.read_text()
    assert load_calibration(out).K is not None
    photo = tmp_path / "harp.png"
    cv2.imwrite(str(photo), render(HarpScene(800, 600, Strings(n_strings=6),
                                             look=Look(noise=1.0, seed=1))).image)
    assert main(["measure", str(photo), "--model", str(model), "-q", "--json",
                 str(tmp_path / "m.json")]) == 0
    rep = json.loads((tmp_path / "m.json").read_text())
    assert rep["images"][0]["error"] is None and rep["images"][0]["lines"]
    assert main(["undistort", str(photo), "--model", str(model), "-o", str(tmp_path / "u")]) == 0
    assert (tmp_path / "u" / "harp.png").exists()
