"""Step edges (a frame across a corner, a shadow band, the sheet's border) are no string's edges.

Their two far sides differ: refused as lines whatever ``pairs`` says, named once in the photo's
warnings, and kept in the result (and its JSON) as refused with the reason.
"""

import json

import cv2
import numpy as np
import pytest

from calharp import MeasureParams, measure_image
from calharp.lines import LineParams
from calharp.straightness import tls_fit
from calharp.synth import HarpScene, Look, Props, Strings, edge_truth_distance, render

_MEASURABLE = LineParams().min_length_px + 2 * LineParams().border_px + 20


@pytest.fixture(scope="module")
def stepped():
    # the frame's edge crosses the top-left corner, a horizontal shadow band 150 px wide
    # darkens the sheet and the strings by 45%, the sheet ends 120 px from the right border
    return render(HarpScene(1600, 1200, look=Look(noise=1.0, seed=2),
                            props=Props(corner_frame_px=250.0, shadow=(250.0, 150.0, 0.45, 90.0),
                                        sheet_border_px=120.0)).with_corner_shift(-15))


def _steps(res):
    return [r for r in res.refused if r.kind == "step"]


def _named(steps):
    """Which of the three features each refused step lies on."""
    out = []
    for r in steps:
        (x0, y0), (x1, y1) = r.start, r.end
        if abs(y0 - y1) < 10 and 700 < y0 < 1000:
            out.append("shadow")
        elif abs(x0 - x1) < 10 and x0 > 1400:
            out.append("border")
        elif x0 + y0 < 500 and x1 + y1 < 500 and abs(abs(r.angle_deg - 90) - 45) < 5:
            out.append("frame")
        else:
            out.append("?")
    return out


@pytest.mark.slow
@pytest.mark.parametrize("pairs", ["auto", "keep"])
def test_steps_refused_and_named(stepped, pairs):
    res = measure_image(stepped.image, MeasureParams(lines=LineParams(pairs=pairs)))
    steps = _steps(res)
    # the shadow's two edges, the sheet's border and the frame's edge: each refused
    assert sorted(_named(steps)) == ["border", "frame", "shadow", "shadow"]
    for r in steps:
        assert r.length_px > 300 and r.reason.startswith("step: the two sides differ")
    named = [w for w in res.quality.warnings if "step edge" in w]
    assert len(named) == 1 and named[0].startswith("4 step edges refused as lines")
    # no line on any of them: every line lies on a string's edge, and the strings are
    # measured as without the steps
    found = set()
    for ln in res.lines:
        d = [np.mean(np.abs(edge_truth_distance(ln.points, e)[0])) for e in stepped.edges]
        k = int(np.argmin(d))
        assert d[k] < 0.5, f"line {ln.id} lies on no string edge"
        found.add(k)
        true = tls_fit(edge_truth_distance(ln.points, stepped.edges[k])[1]).rms_px
        assert abs(ln.rms_px - true) <= 0.005 + 0.01 * true
    long = {k for k, e in enumerate(stepped.edges) if e.length_px > _MEASURABLE}
    assert long <= found
    assert len(res.centres) == len(stepped.strings) - 1  # the last string is past the sheet
    # kept in the JSON as refused, with the reason
    d = json.loads(json.dumps(res.to_dict()))
    assert sum(r["reason"].startswith("step") for r in d["refused"]) == 4


def test_steps_refused_with_one_string():
    # one string: 'auto' keeps the unpaired lines then, yet not the steps
    harp = render(HarpScene(1200, 900, Strings(n_strings=1), look=Look(noise=1.0, seed=4),
                            props=Props(corner_frame_px=200.0, sheet_border_px=100.0)))
    res = measure_image(harp.image)
    assert sorted(_named_small(_steps(res))) == ["border", "frame"]
    assert len(res.centres) == 1 and len(res.lines) == 2


def _named_small(steps):
    out = []
    for r in steps:
        (x0, y0), (x1, y1) = r.start, r.end
        out.append("border" if abs(x0 - x1) < 10 and x0 > 1000 else
                   "frame" if x0 + y0 < 400 and x1 + y1 < 400 else "?")
    return out


def test_keep_steps_measures_them(stepped):
    res = measure_image(stepped.image,
                        MeasureParams(lines=LineParams(pairs="keep", refuse_steps=False)))
    assert _steps(res) == []
    assert not any("step edge" in w for w in res.quality.warnings)
    # the four steps are then lines, paired with nothing
    assert sum(ln.string is None for ln in res.lines) >= 4


def test_string_edges_are_not_steps():
    # dark and bright strings, thin and wide: never refused as steps
    base = HarpScene(1200, 900, Strings(n_strings=6),
                     look=Look(noise=1.0, seed=5)).with_corner_shift(-10)
    for scene in (base.with_strings(string_width_px=2.0).with_look(blur=0.3),
                  base.with_strings(string_width_px=30.0),
                  base.with_look(background=40.0, contrast=-120.0)):
        res = measure_image(render(scene).image)
        assert _steps(res) == [], scene
        assert len(res.centres) == 6, scene


def test_synth_cli_draws_the_steps(tmp_path, capsys):
    from calharp.cli import main
    from calharp.io import read_image

    out = tmp_path / "s.png"
    assert main(["synth", str(out), "--width", "400", "--height", "300", "--strings", "3",
                 "--noise", "0", "--corner-frame", "60", "--shadow", "0,40,0.5",
                 "--sheet-border", "30"]) == 0
    img = read_image(str(out)).gray
    assert img[2, 2] < 120 and img[150, 390] < 150  # the frame's corner, past the sheet
    assert 80 < img[150, 200] < 120 or 80 < img[150, 150] < 120  # in the shadow (200 x 0.5)
    assert img[60, 200] > 190 or img[60, 150] > 190  # the sheet
    assert main(["synth", str(out), "--shadow", "1,2"]) == 2
    assert "OFFSET,WIDTH,DEPTH" in capsys.readouterr().err


def test_report_counts_strings_not_lines(stepped, tmp_path):
    # the steps kept as unpaired lines: lines are 22 + 4, strings stay 11
    from calharp.cli import main

    p = tmp_path / "steps.png"
    cv2.imwrite(str(p), stepped.image)
    html = tmp_path / "r.html"
    assert main(["report", str(p), "-o", str(html), "--keep-steps", "--pairs", "keep"]) == 0
    page = html.read_text()
    assert "26 lines of 11 strings" in page
    assert "11 strings, 26 lines" in page


def test_unpairable_photo_says_what_to_try(tmp_path, capsys):
    # one string and a frame's corner: the warning names the options that could help
    from calharp.cli import main

    harp = render(HarpScene(800, 600, Strings(n_strings=1), look=Look(noise=1.0, seed=1),
                            props=Props(corner_frame_px=150.0)))
    p = tmp_path / "one.png"
    cv2.imwrite(str(p), harp.image)
    assert main(["measure", str(p)]) == 0
    err = capsys.readouterr().err
    assert "only 1 string(s) with both edges" in err
    assert "try --strings bright" in err and "--max-string-width PX" in err
    assert "--keep-steps" in err


@pytest.mark.slow
def test_steps_on_a_thin_sharp_harp():
    # the same frame, shadow and sheet border on 2 px strings at blur 0.3, whose edges come from
    # the bar fit (calharp.profiles): the steps refused, no line on them, the strings measured
    # across the shadow's edges (the fit's sheet level and depth are running medians)
    harp = render(HarpScene(1600, 1200, Strings(string_width_px=2.0),
                            look=Look(background=235.0, contrast=160.0, noise=2.0, blur=0.3,
                                      seed=2),
                            props=Props(corner_frame_px=250.0, shadow=(250.0, 150.0, 0.45, 90.0),
                                        sheet_border_px=120.0)).with_corner_shift(-15))
    res = measure_image(harp.image)
    assert sorted(_named(_steps(res))) == ["border", "frame", "shadow", "shadow"]
    assert len(res.centres) == len(harp.strings) - 1
    errors = []
    for ln in res.lines:
        d = [np.mean(np.abs(edge_truth_distance(ln.raw_points, e)[0])) for e in harp.edges]
        k = int(np.argmin(d))
        assert d[k] < 0.1, f"line {ln.id} lies on no string edge"
        true = tls_fit(edge_truth_distance(ln.raw_points, harp.edges[k])[1]).rms_px
        errors.append(abs(ln.rms_px - true) / (0.005 + 0.01 * true))
    assert len(errors) == 2 * len(res.centres)
    # within the distorted figures' tolerance but for the string that leaves the frame's
    # corner (1.2 times it; Devernay's points read 1.4 there, 2.7 on the central strings)
    assert np.median(errors) < 0.5 and max(errors) < 1.5
