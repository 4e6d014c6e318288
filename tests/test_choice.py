"""Model choice by prediction, and exact fits of every family (synthetic ground truth)."""

import warnings
from dataclasses import replace

import numpy as np
import pytest

from calharp import calibrate, measure_image
from calharp.fit import (
    FitOptions,
    choose_model,
    default_candidates,
    field_difference,
    fit_model,
    plan_folds,
)
from calharp.fit.lines import LineObs
from calharp.models import DivisionModel, OpenCVModel, PolyModel, RadialModel
from calharp.models.testing import synthetic_lines
from calharp.pipeline import MeasureParams, remeasure
from calharp.synth import HarpScene, Look, RadialLens, Strings, render

W, H = 800, 600
ANGLES = (0, 45, 90, 135, 0, 90)  # 45 and 135 appear once


def _lens():
    return RadialLens.for_image(W, H, k1=-0.05, k2=0.01, p1=3e-4, p2=-2e-4, s1=2e-4,
                                cx=(W - 1) / 2 + 7.2, cy=(H - 1) / 2 - 5.4)  # 9 px off


@pytest.fixture(scope="module")
def six_photos():
    lens = _lens()
    scene = HarpScene(W, H, Strings(n_strings=8), lens=lens, look=Look(noise=1.0))
    return [measure_image(render(scene.with_strings(angle_deg=a).with_look(seed=k)).image)
            for k, a in enumerate(ANGLES)]


def _held_out(result, model):
    """Mean line RMS of the photo's string centre lines corrected by `model` (as calibrate)."""
    return remeasure(replace(result, lines=result.centres, centres=[]), model,
                     MeasureParams()).summary.mean_line_rms_px


def test_synth_lens_is_the_opencv_model():
    lens = _lens()
    m = OpenCVModel((W, H), {"k1": -0.05, "k2": 0.01, "p1": 3e-4, "p2": -2e-4, "s1": 2e-4},
                    centre=(lens.cx, lens.cy), focal=lens.r_norm)
    g = np.random.default_rng(0).uniform(0, [W, H], (500, 2))
    assert np.abs(lens.distort(g) - m.distort(g)).max() < 1e-9
    assert np.abs(lens.undistort(g) - m.undistort(g)).max() < 1e-6
    assert np.hypot(lens.cx - (W - 1) / 2, lens.cy - (H - 1) / 2) == pytest.approx(9.0)


@pytest.mark.slow
def test_leave_one_photo_out_every_fold(six_photos, capsys):
    """The fit never sees 45 (or 135) degrees in their folds: the choice still predicts them."""
    rows = []
    for k in range(len(six_photos)):
        train = [r for j, r in enumerate(six_photos) if j != k]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cal = calibrate(train)
        scores = {s.name: s.held_out_mean_line_rms_px for s in cal.candidates}
        chosen = next(s for s in cal.candidates if s.chosen)
        rows.append((k, chosen.name, chosen.split, _held_out(six_photos[k], cal.model),
                     _held_out(six_photos[k], cal.model) if False else scores))
    with capsys.disabled():
        names = list(rows[0][4])
        print("\nfold (held out)  " + " ".join(f"{n:>12}" for n in names)
              + "   chosen (held out by)  held-out photo [px]")
        for k, name, split, ho, scores in rows:
            print(f"{k} ({ANGLES[k]:>3} deg)     " + " ".join(
                f"{scores[n]:>12.4f}" for n in names) + f"   {name} ({split})  {ho:.4f}")
    for k, name, split, ho, _ in rows:
        assert ho <= 0.01, f"fold {k} ({ANGLES[k]} deg, {name}): {ho:.4f} px"
        assert not name.startswith("poly") or ANGLES.count(ANGLES[k]) > 1
        assert split == "orientations"
    # the training sets hold 3 or 4 orientations: the polynomial cannot be scored on held-out
    # orientations, so it is not fitted in the folds, and says why
    for row in rows:
        assert np.isnan(row[4]["poly 7"])


def test_orientation_folds_group_photos(six_photos):
    from calharp.calibration import fit_lines

    obs, _, _ = fit_lines(six_photos)
    plan = plan_folds(obs, "orientations", 2)
    images = np.array([o.image for o in obs])
    fold_of_photo = {int(i): int(plan.fold_of[images == i][0]) for i in np.unique(images)}
    assert plan.n_folds == 4 and plan.affordable
    assert fold_of_photo[0] == fold_of_photo[4] and fold_of_photo[2] == fold_of_photo[5]
    assert len({fold_of_photo[i] for i in (0, 1, 2, 3)}) == 4
    # a polynomial needs 4 orientations in every training fold: leaving 45 out leaves 3
    poly = plan_folds(obs, "orientations", 4)
    assert not poly.affordable and {f for f, _ in poly.weak} == {fold_of_photo[i]
                                                                   for i in (0, 1, 2, 3)}


def test_choice_counts_fits_and_reuses_the_full_fit():
    true = RadialModel((1200, 900), [0.02, 0.004], centre=(605.0, 445.0))
    lines = synthetic_lines(true, (0, 45, 90, 135), spacing=100.0, step=25.0, noise_px=0.003,
                            rng=np.random.default_rng(1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        one = choose_model(lines, default_candidates(model="poly", degree=5),
                           image_size=(1200, 900))
    # the full fit, then 2 folds of alternate lines (4 orientations leave 3 when one is out)
    assert one.n_fits == 3 and one.cross_validation.split == "lines"
    assert one.cross_validation.n_fits == 2
    auto = choose_model(lines, default_candidates(), image_size=(1200, 900))
    assert auto.name in ("radial", "opencv prism")
    chosen = auto.scores[[s.name for s in auto.scores].index(auto.name)]
    assert chosen.split == "orientations"
    # why, as data: the best predictor among those scored on held-out orientations
    scored = [s for s in auto.scores if s.split is not None]
    assert (auto.reason.code, auto.reason.subject) == ("best_predictor", auto.name)
    assert auto.reason.figures == {"split": "orientations", "n_scored": len(scored),
                                   "mean_line_rms_px": chosen.held_out_mean_line_rms_px}
    assert min(s.held_out_mean_line_rms_px for s in scored) == chosen.held_out_mean_line_rms_px
    # the polynomials need 4 orientations in every training fold: on 4 they could only be held
    # out by lines, a weaker split, so they are not scored, and the choice says so
    polys = [s for s in auto.scores if s.name.startswith("poly")]
    assert polys and all(s.split is None and s.note.code == "held_out_only_weakly"
                         and s.note.figures == {"needed": 4, "split": "lines",
                                                "strongest": "orientations"} for s in polys)
    assert [(n.code, n.subject, n.figures) for n in auto.notes] == [
        ("not_scored_weaker_split", ", ".join(s.name for s in polys), {"split": "orientations"})]


# ----------------------------------------------------------------------------------------------
# Exact fits: every family fitted to data it contains reaches the noise and its coefficients
NOISE = 0.0025  # px: the smoothed centre-line points of a harp at SNR 100
SIZE = (1600, 1200)


def _exact_lines(true, seed):
    return synthetic_lines(true, (0, 45, 90, 135), spacing=50.0, step=6.0, noise_px=NOISE,
                           rng=np.random.default_rng(seed))


def _poly_truth():
    m = PolyModel(SIZE, 5)
    rng = np.random.default_rng(11)
    theta = 2e-3 * rng.normal(size=m.n_params)
    names = m.param_names
    for k, n in enumerate(names):  # a lens-like field: strong degree 3, weaker above
        deg = sum(int(v) for v in n.split("_")[1:])
        theta[k] *= {2: 0.3, 3: 10.0, 4: 0.5, 5: 2.0}[deg]
    return m.with_params(theta)


FAMILIES = [
    ("poly", _poly_truth(), {"degree": 5}, None),
    ("radial", RadialModel(SIZE, [-0.04, 0.008, -0.002], centre=(806.0, 593.0),
                           tangential=(3e-4, -2e-4)), {"tangential": True}, None),
    ("division", DivisionModel(SIZE, [0.035, 0.004], centre=(795.0, 607.0)), {}, None),
    ("opencv", OpenCVModel(SIZE, {"k1": -0.05, "k2": 0.01, "k3": -0.002, "p1": 3e-4,
                                  "p2": -2e-4, "s1": 2e-4, "s2": -1e-4, "s3": 1.5e-4,
                                  "s4": 5e-5}, centre=(806.7, 594.1)),
     {"opencv_terms": "prism"}, ("k1", "k2", "k3", "p1", "p2", "s1", "s2", "s3", "s4")),
]


@pytest.mark.parametrize(("kind", "true", "kw", "names"), FAMILIES,
                         ids=[f[0] for f in FAMILIES])
def test_exact_family_fit(kind, true, kw, names):
    lines = _exact_lines(true, seed=len(kind))
    res = fit_model(lines, FitOptions(model=kind, **kw), image_size=SIZE)
    assert res.model.type_name == kind
    assert res.rms_before_px > 0.5
    # at the noise floor: NOISE * sqrt(1 - (P + 2 L) / N)
    assert res.rms_after_px <= 0.003 and res.rms_after_px > 0.95 * NOISE
    fd = field_difference(res.model, true, SIZE)
    assert fd.max_px < 0.01
    got = dict(zip(res.model.param_names, res.model.params, strict=True))
    want = dict(zip(true.param_names, true.params, strict=True))
    names = names or [n for n in want if n not in ("cx", "cy")]
    big = max(abs(want[n]) for n in names)
    for n in names:  # within 1e-3 of the largest coefficient of the family
        assert abs(got[n] - want[n]) <= 1e-3 * big, (n, got[n], want[n])
    if kind != "poly":
        assert np.hypot(*np.subtract(res.model.centre, true.centre)) < 0.5


@pytest.mark.slow
def test_exact_poly_is_chosen_by_prediction_on_five_orientations():
    true = _poly_truth()
    lines = synthetic_lines(true, (0, 36, 72, 108, 144), spacing=160.0, step=20.0,
                            noise_px=NOISE, rng=np.random.default_rng(5))
    cands = [c for c in default_candidates() if c.name in ("poly 3", "poly 5", "poly 7",
                                                           "radial", "division")]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ch = choose_model(lines, cands, image_size=SIZE)
    poly = {s.name: s for s in ch.scores if s.name.startswith("poly")}
    # with 5 orientations a polynomial can be scored on held-out orientations
    assert poly["poly 5"].split == "orientations"
    assert ch.name in ("poly 5", "poly 7")
    assert ch.fit.rms_after_px <= 0.003


def test_lineobs_in_choice_keeps_labels():
    lines = [LineObs(p, i, label=f"l{k}") for k, (p, i) in enumerate(
        synthetic_lines(DivisionModel(SIZE, [0.02]), (0, 60, 120), spacing=150.0, step=20.0,
                        noise_px=0.01, rng=np.random.default_rng(2)))]
    ch = choose_model(lines, default_candidates(model="division"), image_size=SIZE)
    assert ch.name == "division" and ch.cross_validation.split == "orientations"
    assert len(ch.cross_validation.rows) == 3


@pytest.mark.slow
def test_calibrate_command_reports_every_candidate(tmp_path, capsys):
    import json

    import cv2

    from calharp.cli import main

    lens = _lens()
    paths = []
    for k, a in enumerate((0, 60, 120)):
        p = tmp_path / f"h{a:03d}.png"
        cv2.imwrite(str(p), render(HarpScene(W, H, Strings(n_strings=8, angle_deg=a), lens=lens,
                                             look=Look(noise=1.0, seed=10 + k))).image)
        paths.append(str(p))
    model, report = tmp_path / "m.json", tmp_path / "r.json"
    assert main(["calibrate", *paths, "-o", str(model), "--json", str(report)]) == 0
    out = capsys.readouterr()
    assert "held out by" in out.out and "<- chosen" in out.out
    assert "coverage:" in out.err
    rep = json.loads(report.read_text())
    names = [c["name"] for c in rep["candidates"]]
    assert names[:5] == ["poly 3", "poly 5", "poly 7", "poly 9", "poly 11"]
    chosen = [c for c in rep["candidates"] if c["chosen"]]
    assert len(chosen) == 1 and chosen[0]["split"] == "orientations"
    assert rep["predicted_error_px"] == chosen[0]["held_out_mean_line_rms_px"] < 0.01
    assert rep["validation_split"] == "orientations" and rep["n_fits"] >= 4
    # 3 orientations: the polynomial is not constrained, and the table says why
    assert all(c["split"] is None and "needs 4" in c["note"] for c in rep["candidates"][:5])
    saved = json.loads(model.read_text())
    assert saved["provenance"]["command"].startswith("calharp calibrate")
