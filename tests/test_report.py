"""calharp report: a self-contained, well-formed page showing every photo and every string; the
same page from a saved JSON as from measuring again; the figures it computes."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import tempfile
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest
from pages import differences_beyond_last_digit

from calharp.cli import main
from calharp.report import analysis as an
from calharp.report import build_report, load_results
from calharp.results import ImageResult, LineResult
from calharp.straightness import tls_fit
from calharp.synth import HarpScene, Look, RadialLens, Strings, render

W, H = 560, 420
ANGLES = (0, 45, 90, 135)
VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source",
        "track", "wbr"}
# elements whose end tag HTML lets one omit; the page closes them all anyway
SVG_SELF = {"polyline", "line", "rect", "circle", "stop", "image", "path"}


class PageChecker(HTMLParser):
    """Checks nesting (every element closed, in order) and collects what the page refers to."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.refs: list[tuple[str, str, str]] = []
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        d = dict(attrs)
        self.tags.append((tag, d))
        for k, v in attrs:
            if k in ("src", "href", "xlink:href", "action", "poster", "data") and v is not None:
                self.refs.append((tag, k, v))
        if tag not in VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):
        self.handle_starttag(tag, attrs)
        if tag not in VOID:
            self.stack.pop()

    def handle_endtag(self, tag):
        if tag in VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes <{self.stack[-1] if self.stack else None}>")
            return
        self.stack.pop()

    def handle_data(self, data):
        self.text.append(data)


def check_page(text: str) -> PageChecker:
    """Well-formed, and no network: every src/href is an embedded data: URI or an in-page
    anchor, and no http(s) URL anywhere in a reference, a style or a url()."""
    assert text.startswith("<!DOCTYPE html>")
    p = PageChecker()
    p.feed(text)
    p.close()
    assert not p.errors, p.errors[:5]
    assert p.stack == [], p.stack
    for tag, attr, v in p.refs:
        assert v.startswith("data:") or v.startswith("#"), (tag, attr, v[:80])
    assert not re.search(r"url\(\s*['\"]?(?!#|data:)", text), "external url() in a style"
    assert not re.search(r"(src|href)\s*=\s*['\"]?\s*(https?:)?//", text)
    assert "<script" not in text and "<link" not in text and "@import" not in text
    return p


def strip_stamp(text: str) -> str:
    return re.sub(r"<time[^>]*>.*?</time>", "<time></time>", text)


@pytest.fixture(scope="module")
def harp_set(tmp_path_factory):
    """Four small photos of a harp through a barrel lens, at 0/45/90/135 degrees."""
    d = tmp_path_factory.mktemp("report_set")
    lens = RadialLens.for_corner_shift(W, H, -6.0)
    paths = []
    for a in ANGLES:
        harp = render(HarpScene(W, H, Strings(n_strings=6, angle_deg=a), lens=lens,
                                look=Look(noise=1.0, seed=a + 3)))
        p = d / f"h{a:03d}.png"
        cv2.imwrite(str(p), np.clip(np.round(harp.image), 0, 255).astype(np.uint8))
        paths.append(str(p))
    return d, paths


@pytest.fixture(scope="module")
def model_file(harp_set):
    d, paths = harp_set
    model, cal = d / "model.json", d / "cal.json"
    assert main(["calibrate", *paths, "-o", str(model), "--json", str(cal),
                 "--validate", "0"]) == 0
    return model, cal


def run_report(args) -> str:
    out = Path(args[args.index("-o") + 1])
    assert main(["report", *args]) == 0
    return out.read_text(encoding="utf-8")


@pytest.mark.slow
def test_page_self_contained_well_formed_every_photo_and_string(harp_set, tmp_path):
    d, paths = harp_set
    js = tmp_path / "m.json"
    assert main(["measure", *paths, "--json", str(js), "-q"]) == 0
    data = json.loads(js.read_text())
    text = run_report([*paths, "-o", str(tmp_path / "r.html")])
    p = check_page(text)
    photos = [(t, a) for t, a in p.tags if t == "svg" and "photo" in (a.get("class") or "")]
    assert len(photos) == len(paths)
    images = [a["href"] for t, a in p.tags if t == "image"]
    assert len(images) == len(paths) and all(h.startswith("data:image/jpeg;base64,")
                                             for h in images)
    # every photo has its section, every line its polyline group, label and profile panel
    for k, im in enumerate(data["images"]):
        assert Path(im["path"]).name in text
        sec = text.split(f'id="photo-{k + 1}"')[1].split('<section class="photo"')[0]
        strings = {ln["string"] for ln in im["lines"] if ln["string"] is not None}
        assert strings and strings <= {int(s) for s in re.findall(r'data-string="(\d+)"', sec)}
        for ln in im["lines"]:
            assert f'<g class="line" data-line="{ln["id"]}"' in sec
            label = f'{ln["id"]}\u00b7s{ln["string"]}' if ln["string"] is not None else str(
                ln["id"])
            assert f">{label}</text>" in sec
            assert f'<svg class="prof" viewBox="0 0 200 92" role="img" data-line="{ln["id"]}"' \
                in sec
    # the summary counts what the measurement found
    n_str = sum(len({ln["string"] for ln in im["lines"]}) for im in data["images"])
    assert f"<span>strings</span><b>{n_str}</b>" in text
    assert f"<span>lines</span><b>{data['summary']['n_lines']}</b>" in text
    assert "4 orientations" in text


@pytest.mark.slow
def test_same_page_from_json_as_measuring_again(harp_set, tmp_path):
    _, paths = harp_set
    js = tmp_path / "m.json"
    assert main(["measure", *paths, "--json", str(js), "-q"]) == 0
    a = run_report([*paths, "-o", str(tmp_path / "a.html")])
    b = run_report([str(js), "-o", str(tmp_path / "b.html")])
    assert "<time" in a and strip_stamp(a) == strip_stamp(b)
    assert a != strip_stamp(a)


@pytest.mark.slow
def test_same_page_with_a_model(harp_set, model_file, tmp_path):
    _, paths = harp_set
    model, cal = model_file
    js = tmp_path / "raw.json"
    assert main(["measure", *paths, "--json", str(js), "--raw-points", "-q"]) == 0
    a = run_report([*paths, "--model", str(model), "-o", str(tmp_path / "a.html")])
    b = run_report([str(js), "--model", str(model), "-o", str(tmp_path / "b.html")])
    # the page of the photos is computed from their full-precision points, the saved file's
    # from its rounded raw points: the same page, the corrected lines' figures (thousandths
    # of a pixel) at most one unit apart in their last digit
    assert differences_beyond_last_digit(a, b) == []
    check_page(a)
    fields = a.split('<svg class="field"')[1:]
    assert len(fields) == 2  # the correction field and its uncertainty
    assert all('<image href="data:image/png;base64,' in f.split("</svg>")[0] for f in fields)
    assert a.split('<svg class="field"')[1].count('class="arrow"') > 20
    assert "Correction field" in a and "Predicted uncertainty" in a
    # the corrected lines are straighter than the measured ones, as calibrate found
    after = float(re.search(r"<span>after correction</span><b>([0-9.]+) px", a).group(1))
    before = float(re.search(r"<span>mean line RMS</span><b>([0-9.]+) px", a).group(1))
    assert after < 0.2 * before
    # with the calibration's report: its fitted and cross-validation rows, its model used,
    # every photo marked as one it was fitted to
    c = run_report([*paths, "--calibration", str(cal), "-o", str(tmp_path / "c.html")])
    assert "calibration, its fitted lines: fitted" in c and "Correction field" in c
    assert "calibration&#x27;s own cross-validation (held out by" in c
    assert c.count('<span class="role fit"') >= len(paths) and '<span class="role held"' not in c
    assert "4 fitted, 0 held out" in c


def test_model_on_json_without_raw_points_is_refused(harp_set, model_file, tmp_path, capsys):
    _, paths = harp_set
    model, _ = model_file
    js = tmp_path / "m.json"
    assert main(["measure", paths[0], "--json", str(js), "-q"]) == 0
    capsys.readouterr()
    assert main(["report", str(js), "--model", str(model), "-o", str(tmp_path / "r.html")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--raw-points" in err
    assert not (tmp_path / "r.html").exists()
    bad = tmp_path / "x.json"
    bad.write_text('{"schema": "calharp.model/1"}')
    assert main(["report", str(bad), "-o", str(tmp_path / "r.html")]) == 1
    assert "not a calharp measure --json file" in capsys.readouterr().err
    assert main(["report", paths[0], "-o", paths[0]]) == 2  # an output that is an input


def test_bad_photo_does_not_stop_the_others(harp_set, tmp_path, capsys):
    _, paths = harp_set
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((200, 300), 128, np.uint8))
    out = tmp_path / "r.html"
    assert main(["report", paths[0], str(blank), "-o", str(out)]) == 1
    text = out.read_text()
    check_page(text)
    assert "blank.png" in text and "Not measured" in text
    assert text.count('<svg class="photo"') == 1


def test_photo_missing_next_to_json_is_drawn_on_grey(harp_set, tmp_path):
    _, paths = harp_set
    src = tmp_path / "copy.png"
    shutil.copy(paths[0], src)
    js = tmp_path / "m.json"
    assert main(["measure", str(src), "--json", str(js), "-q"]) == 0
    src.unlink()
    text = run_report([str(js), "-o", str(tmp_path / "r.html")])
    check_page(text)
    assert "<image " not in text and "could not be read" in text


# -- what the page computes ----------------------------------------------------------------------
def make_line(k, p0, p1, string=None, n=400, bow=0.0) -> LineResult:
    u = np.linspace(0, 1, n)
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = (p1 - p0) / np.hypot(*(p1 - p0))
    raw = p0 + np.outer(u, p1 - p0) + np.outer(bow * 4 * u * (1 - u), [-d[1], d[0]])
    pts = raw[::20]
    f = tls_fit(pts)
    return LineResult(id=k, string=string, polarity=1, n_points=n,
                      length_px=float(np.hypot(*(p1 - p0))), angle_deg=f.angle_deg,
                      rms_px=f.rms_px, rms_raw_px=f.rms_px, max_px=f.max_px,
                      peak_to_peak_px=f.peak_to_peak_px, points=pts, raw_points=raw,
                      residuals_px=f.residuals_px)


def test_coverage_names_the_uncovered_zones():
    from calharp.results import ImageResult

    # 1200 x 600, 12 x 8 cells of 100 x 75 px: vertical strings over the left two thirds,
    # horizontal ones over the top-left zone only
    left = [make_line(k, (20 + 40 * k, 0), (20 + 40 * k, 599), string=k) for k in range(20)]
    top = [make_line(20 + k, (0, 10 + 30 * k), (399, 10 + 30 * k), string=20 + k)
           for k in range(6)]
    im = ImageResult(path="a.png", width=1200, height=600, lines=left + top)
    groups = an.orientation_groups([ln.angle_deg for ln in im.lines])
    assert [round(g) % 180 for g, _ in groups] == [0, 90] and [n for _, n in groups] == [6, 20]
    cov = an.coverage([im], (1200, 600), groups)
    assert cov.uncovered == ["top-right corner", "right edge", "bottom-right corner"]
    assert cov.one_orientation == ["top edge", "left edge", "centre", "bottom-left corner",
                                   "bottom edge"]
    assert cov.strings[0, 0] == 2 + 3  # verticals at x = 20, 60; horizontals at y = 10, 40, 70
    assert cov.orientations[0, 0] == 2 and cov.orientations[-1, 0] == 1
    assert cov.strings[0, 8:].sum() == 0 and cov.covered_fraction == pytest.approx(8 / 12)


def test_orientation_groups_wrap_around_180():
    g = an.orientation_groups([179.0, 1.0, 0.5, 178.5, 45.0, 46.0, 90.0])
    assert [n for _, n in g] == [2, 1, 4]  # sorted by angle; the group across 0 is at 179.75
    assert abs(g[0][0] - 45.5) < 1e-6 and abs(g[1][0] - 90) < 1e-6
    assert abs(g[2][0] - 179.75) < 1e-6


def test_distance_from_centre_and_frame_crossing():
    ln = make_line(0, (100, 0), (100, 299))
    assert an.centre_distance(ln, (400, 300)) == pytest.approx(99.5, abs=1e-6)
    # the extent of the points along the line over the frame's height (the line is vertical)
    ext = np.ptp(ln.points[:, 1])
    assert an.chord_fraction(ln, (400, 300)) == pytest.approx(ext / 300, abs=1e-9)
    half = make_line(1, (100, 0), (100, 149))
    assert an.chord_fraction(half, (400, 300)) == pytest.approx(np.ptp(half.points[:, 1]) / 300)
    # a diagonal across a square frame, corner to corner
    diag = make_line(2, (-0.5, -0.5), (299.5, 299.5), n=301)
    assert an.chord_fraction(diag, (300, 300)) == pytest.approx(
        np.ptp(diag.points[:, 0]) / 300, abs=1e-9)


def test_quality_diagnostics_rendered_generically(harp_set, tmp_path):
    """Diagnostics the results carry beyond the schema (per photo and per line) are shown with
    their value, threshold, verdict and warning, and the verdict on top lists the failures."""
    _, paths = harp_set
    js = tmp_path / "m.json"
    assert main(["measure", paths[0], "--json", str(js), "-q"]) == 0
    data = load_results(js)
    im = data["images"][0]
    im["quality"] = {"snr": {"value": 41.5, "threshold": 100, "ok": False,
                             "warning": "SNR 41 < 100: edges lose precision; light the sheet "
                                        "more evenly"},
                     "clipped_fraction": {"value": 0.0, "threshold": 0.001, "ok": True}}
    im["warnings"] = ["JPEG blocking visible"]
    for k, ln in enumerate(im["lines"]):
        ln["quality"] = {"blur_sigma_px": {"value": 1.0 + k, "threshold": 2.5,
                                           "ok": 1.0 + k <= 2.5, "warning": "blurred string"}}
    text = build_report(data, base_dir=tmp_path)
    check_page(text)
    assert "quality.snr" in text and "41.5" in text and "light the sheet" in text
    assert "quality.clipped_fraction" in text
    assert "JPEG blocking visible" in text
    n_bad = sum(1.0 + k > 2.5 for k in range(len(im["lines"])))
    assert f"{n_bad} of {len(im['lines'])} lines: blurred string" in text
    top = text.split('id="photos"')[0]
    assert "quality.snr: SNR 41" in top and "carry no photo-quality figures" not in top
    # measure's own results carry the photo-quality figures; without them, the report says so
    plain = load_results(js)
    assert "carry no photo-quality figures" not in build_report(plain, base_dir=tmp_path)
    from calharp.report.analysis import IMAGE_KEYS

    for im in plain["images"]:
        for key in [k for k in im if k not in IMAGE_KEYS]:
            im.pop(key)
    assert "carry no photo-quality figures" in build_report(plain, base_dir=tmp_path)


@pytest.mark.slow
def test_real_harp_photo(harp_photo, tmp_path):
    text = run_report([str(harp_photo), "-o", str(tmp_path / "r.html")])
    check_page(text)
    # 11 strings cross the photo; the one inside the vignetting on the left has edges that are
    # not parallel (one bent by the fall-off) and is left out
    assert "<span>strings</span><b>10</b>" in text and "<span>lines</span><b>20</b>" in text
    assert len(set(re.findall(r'<g class="line" data-line="(\d+)"', text))) == 20
    assert len(text.encode()) < 600_000


@pytest.mark.slow
def test_real_line_grid(shared_photo, tmp_path):
    p = shared_photo("discorpy/line_pattern_01.jpg")
    js = tmp_path / "m.json"
    assert main(["measure", str(p), "--json", str(js), "-q"]) == 0
    data = json.loads(js.read_text())
    text = run_report([str(js), "-o", str(tmp_path / "r.html")])
    check_page(text)
    ids = set(re.findall(r'<g class="line" data-line="(\d+)"', text))
    assert ids == {str(ln["id"]) for ln in data["images"][0]["lines"]}
    assert "2 orientations" in text


def test_cli_reference_is_generated_from_the_parsers():
    """docs/cli.md is what ``python -m calharp.cli.docgen`` prints: regenerate it with
    ``python -m calharp.cli.docgen > docs/cli.md`` after changing a command."""
    import sys

    from calharp.cli import COMMANDS
    from calharp.cli.docgen import REFERENCE_PYTHON, generate

    text = generate()
    for name in COMMANDS:
        assert f"## calharp {name}\n" in text and f"usage: calharp {name}" in text
    assert "--calibration CAL.json" in text
    if sys.version_info[:2] != REFERENCE_PYTHON:
        pytest.skip(f"docs/cli.md is generated with Python {REFERENCE_PYTHON}")
    committed = (Path(__file__).resolve().parents[1] / "docs" / "cli.md").read_text()
    assert committed == text, "docs/cli.md is stale: python -m calharp.cli.docgen > docs/cli.md"


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("chromium") is None, reason="chromium not installed")
def test_chromium_renders_the_lines(harp_set, tmp_path):
    """Headless Chromium draws the page: the photo region holds the coloured lines."""
    _, paths = harp_set
    page = tmp_path / "r.html"
    run_report([paths[0], "-o", str(page)])
    shot = tmp_path / "s.png"
    with tempfile.TemporaryDirectory() as prof:
        subprocess.run(["chromium", "--headless", "--no-sandbox", "--disable-gpu",
                        "--disable-background-networking", "--disable-component-update",
                        "--disable-sync", "--no-first-run", f"--user-data-dir={prof}",
                        f"--screenshot={shot}", "--window-size=900,1400", page.as_uri()],
                       capture_output=True, timeout=120, check=False)
    img = cv2.imread(str(shot), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[:2] == (1400, 900)
    sat = img.max(axis=2).astype(int) - img.min(axis=2)
    assert (sat > 60).sum() > 2000  # the coloured lines and the cards' colours


@pytest.mark.slow
def test_api_with_a_calibration_object(harp_set, monkeypatch):
    """From Python: the Calibration's own uncertainty map and per-photo held-out figures, read
    from the object (not from its JSON form)."""
    import calharp
    from calharp.calibration import Calibration

    _, paths = harp_set
    res = calharp.measure(paths)
    cal = calharp.calibrate(res.images, validate=2)
    saved = json.loads(json.dumps(cal.to_dict()))
    report_obj = cal.saved(model="m.json", n_images=len(paths))  # a CalibrationReport

    def refused(self):
        raise AssertionError("the report called Calibration.to_dict")

    monkeypatch.setattr(Calibration, "to_dict", refused)
    text = build_report(res, model=cal.model, calibration=cal, model_label="fitted")
    # its saved report gives the same figures of the photos and the same cross-validation
    from_saved = build_report(res, model=cal.model, calibration=saved, model_label="fitted")
    from_obj = build_report(res, model=cal.model, calibration=report_obj, model_label="fitted")
    for pat in (r"In the calibration \(its fitted lines of this photo[^<]*",
                r"calibration&#x27;s own cross-validation</span><b>[^<]*"):
        assert re.findall(pat, text) == re.findall(pat, from_saved) != []
        assert re.findall(pat, from_obj) == re.findall(pat, from_saved)
    check_page(text)
    assert "The model: fitted" in text and "the calibration&#x27;s own" in text
    peak = float(re.search(r"1-sigma uncertainty of the corrected position modulo a homography "
                           r"[^<]*?, up to ([0-9.]+) px", text).group(1))
    assert peak == pytest.approx(float(np.max(cal.fit.field_sigma_px)), rel=1e-3, abs=1e-4)
    held = [ph.held_out_mean_line_rms_px for ph in cal.photos]
    assert all(h is not None for h in held)
    split = cal.cross_validation.split
    assert f"in its own cross-validation (held out by {split}) {held[0]:.4f} px" in text


def test_quality_block_with_thresholds_and_per_string_records(harp_set, tmp_path):
    """The shape of measure's photo-quality block (figures, a thresholds dict, warnings, one
    record per string): one row per figure under its plain name with its threshold and status,
    the strings' figures in a table of their own (median and range, how many cross), and the
    verdict one grouped item per kind."""
    _, paths = harp_set
    js = tmp_path / "m.json"
    assert main(["measure", paths[0], "--json", str(js), "-q"]) == 0
    data = load_results(js)
    im = data["images"][0]
    im["quality"] = {
        "snr": 62.0, "noise": 1.1, "edge_blur_px": 0.9, "blockiness": None,
        "clipped_frac": 0.0, "thresholds": {"snr": 100.0, "edge_blur_px": 1.5},
        "warnings": ["SNR 62 < 100: noisy for sub-pixel work"],
        "strings": [{"string": k, "snr": 50.0 + 10 * k, "edge_blur_px": 1.0, "warnings": []}
                    for k in range(3)]}
    text = build_report(data, base_dir=tmp_path)
    check_page(text)
    assert "quality.snr" not in text and "edge_blur_px" not in text  # plain names only
    row = re.search(r'signal-to-noise ratio</span></td><td data-label="value">([^<]*)</td>'
                    r'<td data-label="threshold">([^<]*)</td><td[^>]*>([^<]*)</td>', text)
    assert row.groups() == ("62", "\u2265 100", "warning")
    blur = re.search(r'edge blur \(sigma\)</span></td><td data-label="value">([^<]*)</td>'
                     r'<td data-label="threshold">([^<]*)</td><td[^>]*>([^<]*)</td>', text)
    assert blur.groups() == ("0.9 px", "\u2264 1.5 px", "ok")
    per = text.split("per string (3)</th>")[1].split("</table>")[0]
    snr = re.search(r'signal-to-noise ratio</span></td><td data-label="median \(range\)">'
                    r'([^<]*)</td><td data-label="threshold">([^<]*)</td><td[^>]*>([^<]*)</td>',
                    per)
    assert snr.groups() == ("60 (50\u201370)", "\u2265 100", "3 of 3 below")
    top = text.split('id="photos"')[0]
    assert "SNR 62 &lt; 100 (strings 50\u201370): more light on the sheet" in top
    assert "SNR 62 &lt; 100: noisy for sub-pixel work" in top  # folded beneath the item
    im["quality"]["snr"] = 120.0
    im["quality"]["warnings"] = []
    ok = build_report(data, base_dir=tmp_path)
    assert "SNR" not in ok.split('id="photos"')[0]
    assert re.search(r'signal-to-noise ratio</span></td><td data-label="value">120</td>'
                     r'<td data-label="threshold">\u2265 100</td><td[^>]*>ok</td>', ok)
    # a blur below a pixel's own and an SNR not measured say so (measure's null + reason)
    im["quality"].update(edge_blur_px=None, edge_blur_below_measurable=True, snr=None,
                         snr_reason="no string long enough for its contrast")
    text = build_report(data, base_dir=tmp_path)
    assert re.search(r'edge blur \(sigma\)</span></td><td data-label="value">below what can be '
                     r'measured</td>', text)
    assert re.search(r'signal-to-noise ratio</span></td><td data-label="value">not measured'
                     r'</td>', text) and "no string long enough for its contrast" in text


def _quality_image(n: int = 14) -> dict:
    """A photo's JSON with n strings, 13 of them clipped (0.9 to 20.6% of their pixels), one
    twisted, and every other kind of warning measure gives."""
    from calharp.quality import THRESHOLDS, _check

    clipped = np.linspace(0.009, 0.206, 13).tolist() + [0.0] * (n - 13)
    strings = []
    for k in range(n):
        rec = {"string": k, "snr": 60.0 + k, "edge_blur_px": 1.2 + 0.05 * k,
               "width_px": 6.0, "width_variation_px": 0.3 if k == 4 else 0.05,
               "clipped_frac": clipped[k]}
        rec["warnings"] = [w for key in ("snr", "edge_blur_px", "width_variation_px",
                                         "clipped_frac") if (w := _check(key, rec[key]))]
        strings.append(rec)
    figs = {"snr": 66.0, "noise": 1.5, "edge_blur_px": 1.6, "blockiness": 1.9,
            "clipped_frac": 0.012, "background_nonuniformity": 0.62}
    warnings = [w for key, v in figs.items() if key in THRESHOLDS and (w := _check(key, v))]
    warnings += [f"string {s['string']}: {w}" for s in strings for w in s["warnings"]
                 if w.split(" ")[0] not in {"SNR", "edges"}]
    lines = [make_line(k, (40 + 60 * (k // 2) + 8 * (k % 2), 0), (40 + 60 * (k // 2)
                                                                 + 8 * (k % 2), 599),
                       string=k // 2) for k in range(2 * n)]
    lines_d = [{"id": ln.id, "string": ln.string, "polarity": 1 - 2 * (ln.id % 2),
                "n_points": ln.n_points, "length_px": ln.length_px, "angle_deg": ln.angle_deg,
                "rms_px": ln.rms_px, "rms_raw_px": ln.rms_raw_px, "max_px": ln.max_px,
                "peak_to_peak_px": ln.peak_to_peak_px, "points": ln.points.tolist()}
               for ln in lines]
    return {"path": "harp8.jpg", "width": 1000, "height": 600, "error": None,
            "lines": lines_d, "quality": {**figs, "thresholds": {k: v[0] for k, v in
                                                                THRESHOLDS.items()},
                                          "warnings": warnings, "strings": strings}}


def test_verdict_groups_warnings_by_kind_with_counts_and_worst_case():
    """Every per-string warning of measure's quality block grouped into one finding per kind,
    with its count and range; the verdict shows at most 3 items, the last naming the rest."""
    from calharp.report import verdict as vd

    im = _quality_image()
    pd = vd.photo_diagnostics(ImageResult.from_dict(im))
    kinds = [f.kind for f in pd.findings]
    assert sorted(kinds) == sorted(["clipped_frac", "snr", "edge_blur_px", "blockiness",
                                    "width_variation_px", "background_nonuniformity"])
    clip = next(f for f in pd.findings if f.kind == "clipped_frac")
    assert clip.line() == ("13 strings clipped, 0.9\u201320.6% of their pixels; 1.2% of the "
                           "photo's pixels clipped (> 0.5%): lower the exposure")
    assert len(clip.details) == 1 + 13  # the photo's warning and each string's
    wv = next(f for f in pd.findings if f.kind == "width_variation_px")
    assert wv.text.startswith("1 string (4) whose width varies along it by 0.3 px")
    items = vd.photo_items(pd.findings)
    assert len(items) == vd.MAX_ITEMS
    assert [f.kind for f in items[:2]] == ["clipped_frac", "snr"]  # the worst kinds first
    assert items[2].text.startswith("4 more: edges blurred")
    # in the page: at most 3 items, the details folded beneath
    data = {"schema": "calharp.measure/1", "images": [im], "parameters": {}}
    text = build_report(data)
    check_page(text)
    verdict = text.split('id="verdict"')[1].split("</div>")[0]
    photo = verdict.split('<li class="vphoto" data-photo="harp8.jpg">')[1]
    assert photo.count('<li class="vi">') == 3
    assert "<details><summary>13 strings clipped, 0.9\u201320.6% of their pixels" in verdict
    assert "string 12: 20.6% of pixels clipped" in verdict  # one click away


def test_verdict_says_once_what_every_photo_shares():

    ims = []
    for k in (10, 2, 1):
        im = _quality_image()
        im["path"] = f"harp{k}.jpg"
        im["quality"]["snr"] = 60.0 + k
        im["quality"]["blockiness"] = 1.0 if k == 2 else 1.9
        im["quality"]["background_nonuniformity"] = 0.62 if k == 2 else 0.1
        ims.append(im)
    text = build_report({"schema": "calharp.measure/1", "images": ims, "parameters": {}})
    verdict = text.split('id="verdict"')[1].split("</div>")[0]
    assert "every photo (3): SNR below its threshold (worst: harp1.jpg, 61)" in verdict
    assert "every photo (3): clipped pixels (worst: harp" in verdict
    # the photos in natural order, each with at most 3 items, none of them the shared one
    per = re.findall(r'<li class="vphoto" data-photo="([^"]+)">(.*?)</ul></li>', verdict)
    assert [n for n, _ in per] == ["harp1.jpg", "harp2.jpg", "harp10.jpg"]
    for _, body in per:
        assert body.count('<li class="vi">') == 1 and "SNR 6" not in body
    assert "JPEG blocking 1.90" in per[0][1] and "sheet brightness varies" in per[1][1]
    sections = re.findall(r'<section class="photo" id="photo-\d+" data-photo="([^"]+)"', text)
    assert sections == ["harp1.jpg", "harp2.jpg", "harp10.jpg"]


def test_step_edges_and_left_out_edges():
    """measure's refused edges: one row counting them by kind, the steps' warning one item."""
    from calharp.report import verdict as vd

    im = _quality_image(3)
    im["quality"]["warnings"] = ["2 step edges refused as lines (the two sides differ: a "
                                 "frame, ...): (739, 594)-(739, 5); (278, 5)-(5, 278)"]
    im["refused"] = [{"reason": "step: the two sides differ"}] * 2 + [
        {"reason": "unpaired: no partner edge (clutter)"}]
    pd = vd.photo_diagnostics(ImageResult.from_dict(im))
    step = next(f for f in pd.findings if f.kind == "steps")
    assert step.text.startswith("2 step edges refused as lines") and "--keep-steps" in step.advice
    row = next(d for d in pd.rows if d.key == "refused")
    assert (row.name, row.value) == ("edges left out of the figures", "2 steps, 1 unpaired")
    assert not any("refused." in d.name or "reason" in d.name for d in pd.rows)


def test_outlier_lines_row_and_verdict_item():
    """A bent line among straight ones: one 'outlier lines' row (count, the rule's limit,
    warning) and one verdict item naming it with its RMS against the photo's median."""
    from calharp.report import verdict as vd
    from calharp.results import flag_outliers

    lines = flag_outliers([make_line(k, (40 + 50 * k, 0), (40 + 50 * k, 599), string=k,
                                     bow=2.0 if k == 3 else 0.01 * (1 + k % 3))
                           for k in range(8)])
    assert [ln.id for ln in lines if ln.outlier] == [3]
    row, finding = vd.outliers(lines)
    assert (row.name, row.value, row.ok) == ("outlier lines", "1 of 8", False)
    assert row.threshold.startswith("RMS \u2264 ")
    assert finding.text.startswith("1 outlier line (line 3 (string 3)): RMS up to ")
    assert "calibrate leaves such lines out" in finding.advice
    row, finding = vd.outliers([ln for ln in lines if ln.id != 3])
    assert finding is None and row.ok is True and row.value == "0 of 7"


def test_schema_keys_are_not_diagnostics(harp_set, tmp_path):
    """The line keys measure writes (``outlier`` among them) are figures of the schema, not
    diagnostics: a photo without outliers gets no generic row and no verdict item for them."""
    _, paths = harp_set
    js = tmp_path / "m.json"
    assert main(["measure", paths[0], "--json", str(js), "-q"]) == 0
    data = load_results(js)
    keys = {k for ln in data["images"][0]["lines"] for k in ln}
    assert keys <= an.LINE_KEYS, keys - an.LINE_KEYS
    text = build_report(data, base_dir=tmp_path)
    assert "lines: outlier" not in text and "outside the threshold" not in text


def test_a_calibration_report_without_its_figures_is_refused_in_one_line(tmp_path, capsys):
    """A hand-edited calibration report whose photo lacks its figures: one line, exit 1, no
    page, and no journal left beside it (the default journal is removed on a refusal)."""
    import cv2

    photo = tmp_path / "h.png"
    cv2.imwrite(str(photo), render(HarpScene(400, 300, Strings(n_strings=4),
                                             look=Look(seed=1))).image)
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({"schema": "calharp.calibrate/1", "photos": [
        {"path": "h.png", "before": [], "in_sample": {"mean_line_rms_px": "x"}}]}))
    page = tmp_path / "page.html"
    assert main(["report", str(photo), "--calibration", str(cal), "-o", str(page), "-q"]) == 1
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "internal error" not in err and "before" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cal.json", "h.png"]


def test_a_results_files_photos_are_inputs_of_its_page(tmp_path):
    """named_photos: each photo a results file names, as written and relative to its folder
    (the output guard refuses them all); photo_counts: photos and failures, of a file or of
    a measurement."""
    from calharp.report import named_photos, photo_counts
    from calharp.results import MeasureResult

    d = {"images": [{"path": "a.png"}, {"path": "/abs/b.png", "error": "unreadable"},
                    {"path": ""}, {"path": 3}]}
    assert named_photos(d, tmp_path) == ["a.png", str(tmp_path / "a.png"), "/abs/b.png"]
    assert photo_counts(d) == (4, 1)
    res = MeasureResult(images=[ImageResult(path="a.png", width=4, height=4, lines=[]),
                                ImageResult(path="b.png", width=None, height=None, lines=[],
                                            error="unreadable")], parameters={})
    assert photo_counts(res) == (2, 1)
