"""Outlier lines named everywhere a figure is reported, by the rule calibrate drops lines by.

The case: a synthetic harp (8 strings, a 5 px barrel) whose string 3 is bent by a 4 px bump,
beside the same photo without that string (its band set to the sheet's level, the same noise
everywhere): the bent string's lines are flagged in measure, measure --model, validate, compare
and report (text, JSON, page), and the pooled figures without them are those of the photo
without the string.
"""

import json
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from calharp import measure_image
from calharp.cli import main
from calharp.counts import orientations
from calharp.fit import FitOptions
from calharp.outliers import (
    LINE_OUTLIER_MIN_PX,
    LINE_OUTLIER_SIGMA,
    line_outlier_limit,
    outlier_mask,
)
from calharp.synth import HarpScene, Look, Strings, render

BENT = 3


def _planted(seed=3, amp=4.0):
    harp = render(HarpScene(1200, 900, Strings(n_strings=8),
                            look=Look(noise=0.0, seed=seed)).with_corner_shift(-5.0))
    img0 = harp.image.astype(np.float64)
    h, w = img0.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    band = np.abs(xx - harp.strings[BENT].point[0]) < 0.5 * harp.params["spacing_px"] - 6
    bump = amp * np.exp(-0.5 * ((yy - 0.5 * h) / 90.0) ** 2)
    bent = img0.copy()
    bent[band] = map_coordinates(img0, [yy[band], xx[band] - bump[band]], order=1)
    erased = img0.copy()
    erased[band] = float(np.median(img0[band]))
    noise = np.random.default_rng(seed).normal(0.0, 1.0, img0.shape)

    def q(a):
        return np.clip(np.rint(a + noise), 0, 255).astype(np.uint8)

    return harp, q(bent), q(erased)


@pytest.fixture(scope="module")
def planted():
    return _planted()


def _same(a, b):
    for key in ("n_lines", "n_points", "rms_px", "max_px", "mean_line_rms_px", "d_max_px"):
        assert getattr(a, key) == pytest.approx(getattr(b, key), rel=1e-9, abs=1e-12), key


@pytest.mark.parametrize("with_model", [False, True])
def test_bent_string_flagged_and_the_rest_is_the_photo_without_it(planted, with_model):
    harp, bent, erased = planted
    model = harp.lens if with_model else None
    rb = measure_image(bent, model=model)
    re_ = measure_image(erased, model=model)
    assert {ln.string for ln in rb.lines if ln.outlier} == {BENT}
    assert sum(ln.outlier for ln in rb.lines) == 2
    assert [ln.string for ln in rb.centres if ln.outlier] == [BENT]
    assert not any(ln.outlier for ln in re_.lines + re_.centres)
    s = rb.summary
    assert s.n_outliers == 2 and s.rms_px > 1.5 * s.clean.rms_px
    # the pooled figures without the flagged lines are those of the photo without the string
    _same(s.clean, re_.summary)
    _same(rb.centre_summary.clean, re_.centre_summary)
    d = json.loads(json.dumps(rb.to_dict()))
    assert [ln["outlier"] for ln in d["lines"]] == [ln.outlier for ln in rb.lines]
    assert d["summary"]["n_outliers"] == 2
    assert d["summary"]["without_outliers"]["rms_px"] == pytest.approx(re_.summary.rms_px)
    assert d["summary"]["rms_px"] == pytest.approx(s.rms_px)  # the headline: all lines


@pytest.mark.slow
def test_flagged_in_every_command(planted, tmp_path, capsys):
    harp, bent, _erased = planted
    h90 = render(HarpScene(1200, 900, Strings(n_strings=8, angle_deg=90), lens=harp.lens,
                           look=Look(noise=1.0, seed=9)))
    pb, p90 = tmp_path / "bent.png", tmp_path / "h90.png"
    cv2.imwrite(str(pb), bent)
    cv2.imwrite(str(p90), h90.image)
    model, cal = tmp_path / "m.json", tmp_path / "cal.json"
    capsys.readouterr()

    # calibrate drops the same string (its rule is the one the flags follow)
    assert main(["calibrate", str(pb), str(p90), "--model", "radial", "-o", str(model),
                 "--json", str(cal), "--validate", "0"]) == 0
    err = capsys.readouterr().err
    assert f"dropped: {pb} string {BENT}" in err
    cd = json.loads(cal.read_text())
    assert cd["fit"]["dropped_lines"] == [f"{pb} string {BENT}"]
    assert cd["counts"]["strings"] == 16 and cd["counts"]["n_orientations"] == 2

    # measure, as measured and corrected
    for extra in ([], ["--model", str(model)]):
        j = tmp_path / "r.json"
        assert main(["measure", str(pb), "--json", str(j), *extra]) == 0
        out = capsys.readouterr().out
        assert out.count(f"(string {BENT}): RMS") == 3  # two edges and the centre line
        assert "image without the 2 outlier lines: pooled RMS" in out
        assert "all without the 2 outlier lines" in out
        rd = json.loads(j.read_text())["images"][0]
        assert {ln["string"] for ln in rd["lines"] if ln["outlier"]} == {BENT}

    # validate
    v = tmp_path / "v.json"
    assert main(["validate", "--model", str(model), str(pb), str(p90), "--json", str(v)]) == 0
    out = capsys.readouterr().out
    assert out.count("after: outlier line") == 2 and "after, without the 2 outlier" in out
    assert "all after:" in out
    vd = json.loads(v.read_text())
    row = next(r for r in vd["photos"] if r["path"].endswith("bent.png"))
    assert {o["string"] for o in row["outliers_after"]} == {BENT}
    assert row["after"]["n_outliers"] == 2
    assert vd["after"]["without_outliers"]["rms_px"] < 0.5 * vd["after"]["rms_px"]

    # compare
    c = tmp_path / "c.json"
    assert main(["compare", "--model", str(model), str(pb), "--json", str(c)]) == 0
    out = capsys.readouterr().out
    assert "m.json: without the 2 outlier lines" in out
    row = json.loads(c.read_text())["photos"][0]
    assert len(row["outliers"]["m.json"]) == 2
    assert row["models"]["m.json"]["n_outliers"] == 2

    # report: the page names them and gives the figures without them
    html, raw = tmp_path / "r.html", tmp_path / "raw.json"
    assert main(["measure", str(pb), "--json", str(raw), "--raw-points", "-q"]) == 0
    assert main(["report", str(raw), "-o", str(html), "--model", str(model)]) == 0
    page = html.read_text()
    assert "Outlier lines" in page and f"(string {BENT})" in page
    assert "as measured, without the 2 outlier lines" in page
    assert "corrected, without the 2 outlier lines" in page

    # the counts agree: measure's text and JSON, calibrate's JSON, the report's page
    assert main(["measure", str(pb), str(p90), "--json", str(j)]) == 0
    out = capsys.readouterr().out
    md = json.loads(j.read_text())
    mc = md["summary"]["counts"]
    assert (mc["strings"], mc["lines"], mc["centres"], mc["n_orientations"]) == (16, 32, 16, 2)
    assert {k: v for k, v in cd["counts"].items() if k != "fitted"} == mc
    assert cd["counts"]["fitted"] == "centres"
    assert "(1200x900, 16 lines of 8 strings)" in out and "32 lines of 16 strings" in out
    assert [im["counts"]["strings"] for im in md["images"]] == [8, 8]
    assert "16 lines of 8 strings" in page


def test_calibrate_rule_is_the_flag_rule():
    o = FitOptions()
    assert (o.line_outlier_sigma, o.line_outlier_min_px) == (LINE_OUTLIER_SIGMA,
                                                            LINE_OUTLIER_MIN_PX)
    r = np.array([0.03, 0.031, 0.029, 0.035, 0.03, 0.032, 0.5])
    assert outlier_mask(r).tolist() == [False] * 6 + [True]
    med = float(np.median(r))
    mad = 1.4826 * float(np.median(np.abs(r - med)))
    assert line_outlier_limit(r) == pytest.approx(max(med + 6 * mad, 2 * med, 0.1))
    # lines equally good: none flagged (the floors); fewer than 3 lines: none
    assert not outlier_mask(np.array([0.01, 0.011, 0.02, 0.012])).any()
    assert not outlier_mask(np.array([0.01, 5.0])).any()


@pytest.mark.slow
def test_distorted_photo_without_model_flags_nothing():
    # the outer strings of a strong barrel bend most, smoothly: not outliers
    for n in (3, 12):
        harp = render(HarpScene(1600, 1200, Strings(n_strings=n, angle_deg=10),
                                look=Look(noise=1.0, seed=1)).with_corner_shift(-100))
        res = measure_image(harp.image)
        assert not any(ln.outlier for ln in res.lines + res.centres)


def test_an_orientation_needs_more_than_one_string():
    groups = orientations([0.1, 179.8, 45.0])
    assert len(groups) == 1 and groups[0][1] == 2
    assert min(groups[0][0], 180 - groups[0][0]) < 0.2
    assert orientations([10.0]) == []
    assert [n for _, n in orientations([0, 1, 2, 90, 91, 135, 136])] == [3, 2, 2]


def test_the_rule_says_which_term_set_the_limit():
    from calharp.cli.options import outlier_notes
    from calharp.outliers import line_outlier_limit, line_outlier_rule

    floor = np.array([0.01, 0.01, 0.01, 0.011, 0.5])
    twice = np.array([0.2, 0.2, 0.2, 0.2, 0.9])  # no spread: twice the median, 0.4 px
    spread = np.array([0.2, 0.3, 0.25, 0.35, 0.22, 0.28, 5.0])
    for rms, term in ((floor, "floor"), (twice, "twice_median"), (spread, "mad")):
        r = line_outlier_rule(rms)
        assert r.term == term and r.limit_px == line_outlier_limit(rms)
    assert line_outlier_rule(twice).limit_px == pytest.approx(0.4)
    r = line_outlier_rule(spread)
    assert r.limit_px == pytest.approx(r.median_px + 6 * r.mad_sigma_px)
    lines = [SimpleNamespace(id=k, string=None, rms_px=float(v), outlier=v > r.limit_px)
             for k, v in enumerate(spread)]
    (note,) = outlier_notes(lines)
    assert note.startswith("outlier line 6: RMS 5.0000 px > ") and "robust sigmas" in note
