"""The field's 1-sigma modulo a homography, the choice held to it, and the ambiguity figure."""

import json
import warnings

import numpy as np
import pytest

from calharp.cli import main
from calharp.fit import (
    FitOptions,
    choose_model,
    default_candidates,
    field_difference,
    fit_model,
    predicted_field_sigma,
)
from calharp.fit.diagnostics import remove_homography, sigma_grid
from calharp.fit.lines import as_lines
from calharp.models import DivisionModel, OpenCVModel
from calharp.models.compare import apply_homography
from calharp.models.testing import synthetic_lines

SIZE = (1600, 1200)
PRISM = OpenCVModel(SIZE, {"k1": -0.05, "k2": 0.01, "k3": -0.002, "p1": 3e-4, "p2": -2e-4,
                           "s1": 2e-4, "s2": -1e-4, "s3": 1.5e-4, "s4": 5e-5},
                    centre=(806.7, 594.1))


def _physical():
    return [c for c in default_candidates() if not c.options.is_poly]


def _prism_lines(seed, angles=(0, 90), noise=0.02):
    return synthetic_lines(PRISM, angles, spacing=100.0, step=20.0, noise_px=noise,
                           rng=np.random.default_rng(seed))


def test_a_homography_is_removed_exactly():
    """A field that is a homography (to first order) has nothing left; others keep theirs."""
    q = sigma_grid(SIZE)
    h = np.array([[1.0 + 1e-6, 2e-6, 0.3e-3], [-1e-6, 1.0, 0.2e-3], [1e-9, -2e-9, 1.0]])
    dq = (apply_homography(h, q) - q)[:, :, None]
    assert np.abs(dq).max() > 1e-3
    assert np.abs(remove_homography(q, dq)).max() < 1e-6 * np.abs(dq).max()
    r = np.hypot(*(q - q.mean(axis=0)).T) / 1000.0
    radial = ((q - q.mean(axis=0)) * (r ** 2)[:, None])[:, :, None]  # barrel: not projective
    left = remove_homography(q, radial)
    assert 0.1 * np.abs(radial).max() < np.abs(left).max() <= np.abs(radial).max()


def test_tangential_prism_and_centre_terms_no_longer_inflate_the_uncertainty():
    """Two orientations of lines through an off-centre lens with prism terms: the raw
    propagation reaches far more than the field modulo a homography, which is what matters."""
    lines = as_lines(_prism_lines(0))
    fit = fit_model(lines, FitOptions(model="opencv", opencv_terms="prism"), image_size=SIZE)
    kept = [o for _, o in fit.kept_lines(lines)]
    free = ["cx", "cy", "k1", "k2", "k3", "p1", "p2", "s1", "s2", "s3", "s4"]
    raw, _ = predicted_field_sigma(fit.model, kept, SIZE, free_names=free,
                                   modulo_homography=False, simultaneous=False)
    mod, _ = predicted_field_sigma(fit.model, kept, SIZE, free_names=free, simultaneous=False)
    assert raw.max() > 5 * mod.max()
    band, _ = predicted_field_sigma(fit.model, kept, SIZE, free_names=free)
    assert fit.field_sigma_max_px == pytest.approx(band.max())
    # the band for the whole frame is wider than the pointwise 1-sigma, by a factor of 1-3
    assert 1.0 < band.max() / mod.max() < 3.0


@pytest.mark.slow
def test_reported_sigma_covers_the_true_field_error_of_the_chosen_prism_family(capsys):
    """20 seeds: the true field error modulo a homography is within the reported 1-sigma in
    at least 68% of them, and the 1-sigma is within 3x of it."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        choice = choose_model(_prism_lines(100), _physical(), image_size=SIZE)
    assert choice.name == "opencv prism"  # the family the choice keeps has prism terms
    ratios = []
    for seed in range(20):
        lines = _prism_lines(seed)
        fit = fit_model(lines, choice.options, image_size=SIZE)
        true = field_difference(fit.model, PRISM, SIZE).max_px
        ratios.append(fit.field_sigma_max_px / true)
    ratios = np.array(ratios)
    with capsys.disabled():
        print(f"\nreported 1-sigma / true field error (20 seeds): median {np.median(ratios):.2f}"
              f", min {ratios.min():.2f}, max {ratios.max():.2f}; covered "
              f"{np.mean(ratios >= 1):.0%}")
    assert np.mean(ratios >= 1.0) >= 0.68
    assert 1 / 3 <= np.median(ratios) <= 3.0


@pytest.mark.slow
def test_the_choice_keeps_the_best_candidate_within_the_limit():
    lines = _prism_lines(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        free = choose_model(lines, _physical(), image_size=SIZE)
        sig = {s.name: s.field_sigma_max_px for s in free.scores}
        limit = 0.5 * sig[free.name]
        held = choose_model(lines, _physical(), image_size=SIZE, max_field_sigma_px=limit)
        none = choose_model(lines, _physical(), image_size=SIZE, max_field_sigma_px=1e-9)
    assert free.passed and free.name == "opencv prism"
    assert held.passed and held.name != free.name
    assert held.fit.field_sigma_max_px <= limit
    r = held.reason
    assert (r.code, r.subject, r.figures["better"]) == ("best_within_uncertainty", held.name,
                                                        "opencv prism")
    assert r.figures["max_field_sigma_px"] == limit
    assert r.figures["better_field_sigma_max_px"] == pytest.approx(sig["opencv prism"])
    assert "uncertainty" in str(r) and "opencv prism" in str(r)
    # none passes: the best is kept, marked, and every candidate was fitted to all lines
    assert not none.passed and none.name == free.name
    assert all(np.isfinite(s.field_sigma_max_px) for s in none.scores if s.split)


def test_the_ambiguity_figure_against_the_true_field():
    """A division lens seen by 4 orientations: radial and division predict held-out lines
    alike; the difference of their fields modulo a homography is what separates them from the
    truth (triangle inequality), and it is reported beside the chosen model."""
    true = DivisionModel((1200, 900), [0.08], centre=(603.0, 447.0))
    lines = synthetic_lines(true, (0, 45, 90, 135), spacing=100.0, step=20.0, noise_px=0.05,
                            rng=np.random.default_rng(3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ch = choose_model(lines, _physical(), image_size=(1200, 900))
    alike = [s for s in ch.scores if s.difference is not None]
    assert alike and all(s.within_noise for s in alike)
    chosen = next(s for s in ch.scores if s.chosen)
    assert chosen.within_noise and chosen.difference is None
    e_chosen = field_difference(ch.fit.model, true).max_px
    for s in alike:
        e_other = field_difference(ch.alternatives[s.name].model, true).max_px
        d = s.difference["max_px"]
        assert abs(e_other - e_chosen) - 0.005 <= d <= e_other + e_chosen + 0.005
        assert d > 0.01  # the families differ by more than nothing
        x, y = s.difference["at_px"]
        assert -0.5 <= x <= 1199.5 and -0.5 <= y <= 899.5
        assert s.difference["rms_px"] < d


@pytest.mark.slow
@pytest.mark.parametrize("which", ["line grid", "bundled harp"])
def test_real_photos_calibrate_by_default(which, shared_photo, harp_photo, tmp_path, capsys):
    """Both were refused (326 px and 5.35 px of raw uncertainty): a model is written, with its
    uncertainty modulo a homography printed and in the JSON."""
    if which == "line grid":
        photo, extra = shared_photo("discorpy/line_pattern_01.jpg"), []
    else:
        photo, extra = harp_photo, ["--allow-single-orientation"]
    model, report = tmp_path / "m.json", tmp_path / "r.json"
    assert main(["calibrate", str(photo), "-o", str(model), "--json", str(report), "-q",
                 *extra]) == 0
    out = capsys.readouterr().out
    assert model.exists()
    line = next(ln for ln in out.splitlines() if ln.startswith("uncertainty:"))
    assert "modulo a homography" in line and "(limit 5 px)" in line
    rep = json.loads(report.read_text())
    sigma = rep["uncertainty"]["field_sigma_max_px"]
    assert rep["uncertainty"]["passed"] and 0 < sigma <= 5.0
    assert f"{sigma:.3g} px" in line
    saved = json.loads(model.read_text())
    assert saved["fit"]["field_sigma_max_px"] == pytest.approx(sigma)
    # the model written is one that the commands using it accept (the line grid's OpenCV fit
    # shrinks the raw frame 0.33 times, a homography: validate refused it, "changes the area")
    assert main(["validate", "--model", str(model), str(photo)]) == 0
    out, err = capsys.readouterr()
    assert "refused" not in out + err and "(1 of 1 photos validated" in out


@pytest.mark.slow
def test_schemas_md_names_every_key_calibrate_writes(harp_photo, tmp_path, capsys):
    """docs/schemas.md named `held_out_rms_px` where the file has `held_out: {rms_px, ...}`."""
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "schemas.md").read_text()
    block = doc.split("## `calharp.calibrate/1`", 1)[1].split("```", 2)[1]
    documented = set(re.findall(r'"(\w+)":', block))
    report = tmp_path / "r.json"
    assert main(["calibrate", str(harp_photo), "-o", str(tmp_path / "m.json"), "--json",
                 str(report), "-q", "--allow-single-orientation"]) == 0
    capsys.readouterr()
    rep = json.loads(report.read_text())

    def keys(d, skip=("before", "in_sample")):
        out = set()
        for k, v in d.items():
            out.add(k)
            if isinstance(v, dict) and k not in skip:
                out |= keys(v)
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                out |= keys(v[0])
        return out

    written = keys(rep)
    assert rep["ambiguity"] and rep["candidates"][0]  # every part of the block is exercised
    assert written - documented == set(), "written, not in docs/schemas.md"
    assert documented - written - {"schema"} == set(), "in docs/schemas.md, not written"


def test_calibrate_help_names_the_candidates_scored():
    from calharp.cli.calibrate import HELP

    names = [c.name for c in default_candidates()]
    text = " ".join(HELP.split())
    for n in names:
        assert n in text, n
    assert "rational" not in text  # the rational terms are not a candidate of --model auto


@pytest.mark.slow
def test_report_shows_the_ambiguity_and_the_uncertainty_modulo_a_homography(harp_photo,
                                                                           tmp_path, capsys):
    model, page = tmp_path / "m.json", tmp_path / "r.html"
    assert main(["calibrate", str(harp_photo), "-o", str(model), "-q",
                 "--allow-single-orientation"]) == 0
    amb = json.loads(model.read_text())["fit"]["ambiguity"]
    assert amb  # one orientation: other families predict the held-out strings alike
    assert main(["report", str(harp_photo), "--model", str(model), "-o", str(page)]) == 0
    capsys.readouterr()
    html = page.read_text()
    assert "<h3>Ambiguity</h3>" in html and "modulo a homography" in html
    for a in amb:
        assert a["name"] in html and f"{a['max_px']:.4f}"[:5] in html


@pytest.mark.slow
def test_refused_only_when_no_candidate_passes_naming_the_closest(harp_photo, tmp_path,
                                                                 capsys):
    model = tmp_path / "m.json"
    assert main(["calibrate", str(harp_photo), "-o", str(model), "-q",
                 "--allow-single-orientation", "--max-uncertainty", "0.01"]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "refused: no candidate's predicted uncertainty" in err and "closest" in err
    # one orientation of near-vertical strings: the others are what is missing
    assert "photograph the harp at 0/45/135 degrees" in err and "no model written" in err
    assert not model.exists()
