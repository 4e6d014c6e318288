"""Tests of the figures (calharp.plot) on synthetic results built from numbers."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from calharp.plot import (
    lines_png_size,
    plot_field,
    plot_image,
    plot_lines,
    plot_residuals,
    residual_page_paths,
    writing_behind,
)
from calharp.results import ImageResult, LineResult
from calharp.straightness import tls_fit

# Margins of the lines figure (left, top) in output pixels, as documented by lines_png_size.
ML, MT = 8, 64


def make_line(k: int, p0, p1, *, string: int | None = 0, polarity: int = 1, n: int = 600,
              noise: float = 0.2, bow: float = 0.0, seed: int = 0) -> LineResult:
    """A line from p0 to p1 with Gaussian noise and an optional parabolic bow (px)."""
    rng = np.random.default_rng(seed + k)
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    u = np.linspace(0.0, 1.0, n)
    d = (p1 - p0) / np.hypot(*(p1 - p0))
    nrm = np.array([-d[1], d[0]])
    off = bow * 4 * u * (1 - u) + rng.normal(0.0, noise, n)
    raw = p0 + np.outer(u, p1 - p0) + np.outer(off, nrm)
    pts = np.array([raw[i:i + 30].mean(axis=0) for i in range(0, n - 29, 30)])
    fit, raw_fit = tls_fit(pts), tls_fit(raw)
    return LineResult(
        id=k, string=string, polarity=polarity, n_points=n,
        length_px=float(np.hypot(*(p1 - p0))), angle_deg=fit.angle_deg, rms_px=fit.rms_px,
        rms_raw_px=raw_fit.rms_px, max_px=fit.max_px, peak_to_peak_px=fit.peak_to_peak_px,
        points=pts, raw_points=raw, residuals_px=fit.residuals_px,
    )


def make_result(width: int, height: int, lines: list[LineResult]) -> ImageResult:
    return ImageResult(path=f"/some/where/synthetic_{width}x{height}.png", width=width,
                       height=height, lines=lines)


def read_png(path: Path) -> np.ndarray:
    assert path.is_file()
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None
    return img


def chroma(img: np.ndarray, x: float, y: float, r: int = 1) -> int:
    """Largest colour saturation (max - min channel) in a small window around (x, y)."""
    xi, yi = round(x), round(y)
    win = img[yi - r:yi + r + 1, xi - r:xi + r + 1].astype(int)
    return int((win.max(axis=2) - win.min(axis=2)).max())


def to_png(x: float, y: float, s: float) -> tuple[float, float]:
    """Photo coordinates (pixel centres at integers) to pixel coordinates of the lines PNG."""
    return ML + (x + 0.5) * s - 0.5, MT + (y + 0.5) * s - 0.5


@pytest.fixture(scope="module")
def big():
    """A 4000 x 2500 photo with two vertical lines (one string) and an unpaired slanted one."""
    w, h = 4000, 2500
    gray = np.full((h, w), 150.0, np.float32)
    gray += np.linspace(-40, 40, w, dtype=np.float32)[None, :]
    lines = [
        make_line(0, (1000, 100), (1000, 2400), string=0, polarity=1, bow=3.0),
        make_line(1, (1040, 100), (1040, 2400), string=0, polarity=-1, bow=3.0),
        make_line(2, (3000, 200), (3300, 2300), string=None, noise=0.5),
    ]
    return make_result(w, h, lines), gray


def test_plot_lines_downscaled(tmp_path, big):
    res, gray = big
    out = plot_lines(res, gray, tmp_path / "lines.png", max_size=800)
    img = read_png(out)
    s = 800 / 4000
    assert (img.shape[1], img.shape[0]) == lines_png_size(4000, 2500, max_size=800)
    assert img.shape[1] > 800 and img.shape[0] > 500  # photo area plus margins
    # The dimmed photo is gray: no colour away from the lines.
    for x, y in [(2000, 1250), (500, 600), (3600, 1800)]:
        assert chroma(img, *to_png(x, y, s)) < 8
    # The lines are coloured where they are, in the downscaled coordinates.
    for x, y in [(1000, 700), (1040, 1800), (3000 + 300 * 0.5, 1250)]:
        assert chroma(img, *to_png(x, y, s)) > 40, (x, y)
    # A vertical line at x = 1000 is not drawn 2 display pixels (10 photo px) off to the left.
    px, py = to_png(1000, 1000, s)
    assert chroma(img, px - 4, py, r=0) < 8


def test_plot_lines_labels_each_line_at_its_end_in_a_box_of_its_colour(tmp_path, big):
    from calharp.plot import label_anchor

    res, gray = big
    img = read_png(plot_lines(res, gray, tmp_path / "lines.png", max_size=800))
    s = 800 / 4000
    dark = img.max(axis=2) < 90
    for ln in res.lines:
        x, y = to_png(*label_anchor(ln.raw_points, ln.polarity, 4000, 2500, 1 / s), s)
        xi, yi = round(x), round(y)
        assert dark[yi - 5:yi + 6, xi - 10:xi + 11].sum() > 8, ln.id  # the text
        win = img[yi - 14:yi + 15, xi - 30:xi + 31].astype(int)
        assert (win.max(axis=2) - win.min(axis=2)).max() > 60, ln.id  # the coloured edge
        assert (win.min(axis=2) > 245).sum() > 40, ln.id  # the white box


def test_plot_lines_small_photo_enlarged_and_no_photo(tmp_path):
    lines = [make_line(0, (50, 20), (60, 280), string=None),
             make_line(1, (300, 20), (310, 280), string=None)]
    res = make_result(400, 300, lines)
    gray = np.random.default_rng(3).uniform(0, 255, (300, 400)).astype(np.uint8)
    img = read_png(plot_lines(res, gray, tmp_path / "a.png"))
    assert (img.shape[1], img.shape[0]) == lines_png_size(400, 300)
    s = 640 / 400  # shown with a long side of 640 px
    assert chroma(img, *to_png(55, 150, s), r=3) > 40  # dashed: look around
    assert chroma(img, *to_png(180, 150, s)) < 8
    img2 = read_png(plot_lines(res, None, tmp_path / "b.png"))
    assert img2.shape == img.shape


def test_pictures_written_behind_are_the_same_and_written_at_the_end(tmp_path, monkeypatch):
    # within writing_behind the PNGs are encoded and written by a thread: each file the same
    # bytes as written in place, every one there when the block ends, none left half-written,
    # and a failed write raised at the end
    import calharp.plot as plot

    lines = [make_line(0, (50, 20), (60, 280)), make_line(1, (300, 20), (310, 280))]
    res = make_result(400, 300, lines)
    gray = np.random.default_rng(4).uniform(0, 255, (300, 400)).astype(np.uint8)
    here = [plot_lines(res, gray, tmp_path / "a.png"),
            *plot_residuals(res, tmp_path / "a_res.png")]
    started = []
    encode = plot._save.__globals__["write_atomic"]

    def slow(dest, fn):  # the writes still running when the drawing is done
        started.append(dest)
        import time

        time.sleep(0.2)
        return encode(dest, fn)

    monkeypatch.setattr(plot, "write_atomic", slow)
    (tmp_path / "later").mkdir()
    with writing_behind():
        later = [plot_lines(res, gray, tmp_path / "later" / "a.png"),
                 *plot_residuals(res, tmp_path / "later" / "a_res.png")]
        assert not (tmp_path / "later" / "a_res.png").exists()
    assert len(started) == 2
    for a, b in zip(here, later, strict=True):
        assert a.read_bytes() == b.read_bytes()
    (tmp_path / "file").write_text("not a folder")
    from calharp.errors import OutputError

    with pytest.raises(OutputError, match="cannot write"), writing_behind():
        plot_lines(res, gray, tmp_path / "file" / "a.png")


def test_plot_lines_failed_image(tmp_path):
    res = ImageResult(path="x.png", width=320, height=240, lines=[], error="unreadable")
    img = read_png(plot_lines(res, None, tmp_path / "f.png"))
    assert (img.shape[1], img.shape[0]) == lines_png_size(320, 240)


def test_plot_lines_failed_image_says_why_above_the_photo(tmp_path, monkeypatch):
    # a long message in a small picture: two rows at most, ended by an ellipsis, all above the
    # photo (no caption of labels and dashes, no colour scale: there is no line)
    from calharp.plot import _MT

    why = ("/data/harps/IMG_0001.JPG: no string edge found (23 LSD segments, 0 edge curves); "
           "is this a harp photo? strings should cross most of the frame, lit from behind, "
           "with the whole frame in focus and nothing else in view")
    res = ImageResult(path="x.png", width=320, height=240, lines=[], error=why)
    texts = _texts(monkeypatch, lambda: plot_lines(res, None, tmp_path / "f.png"))
    assert f"measurement failed: {why}" in texts
    assert not any("dashed" in t or "line RMS" in t for t in texts)
    img = read_png(tmp_path / "f.png").astype(int)
    ink = (img.max(axis=2) - img.min(axis=2) > 0) | (img.max(axis=2) < 100)
    assert ink[:_MT].any(axis=1).sum() >= 3 * 10  # the title and two rows of the message
    assert not ink[_MT + 1:].any()  # nothing written over the photo or beside it


def test_plot_residuals_zero_lines(tmp_path):
    res = make_result(640, 480, [])
    paths = plot_residuals(res, tmp_path / "r.png")
    assert paths == [tmp_path / "r.png"]
    assert read_png(paths[0]).shape[0] > 100


@pytest.mark.slow
def test_plot_residuals_pages(tmp_path):
    lines = [make_line(k, (20 + 6 * k, 10), (25 + 6 * k, 470), string=k // 2, n=120, bow=k % 3)
             for k in range(100)]
    res = make_result(640, 480, lines)
    paths = plot_residuals(res, tmp_path / "img_residuals.png")
    assert paths == residual_page_paths(tmp_path / "img_residuals.png", 100)
    assert [p.name for p in paths] == ["img_residuals.png", "img_residuals_2.png",
                                       "img_residuals_3.png"]
    sizes = [read_png(p).shape for p in paths]
    assert sizes[0] == sizes[1] and sizes[2][0] < sizes[0][0]  # last page: 4 lines, fewer rows
    assert sorted(tmp_path.iterdir()) == sorted(paths)  # no temporary file left


def test_plot_residuals_draws_and_exaggerates(tmp_path, big):
    res, _ = big
    plain = read_png(plot_residuals(res, tmp_path / "p.png")[0])
    assert (plain.max(axis=2).astype(int) - plain.min(axis=2)).max() > 40  # coloured curves
    ex = read_png(plot_residuals(res, tmp_path / "e.png", exaggerate=50)[0])
    assert ex.shape[0] > plain.shape[0]  # the map is added above the panels
    with pytest.raises(ValueError):
        plot_residuals(res, tmp_path / "bad.png", exaggerate=-1)


def _panel_pixels(img: np.ndarray, n: int) -> list[tuple[int, int, int, int]]:
    """The panels of a residual page (no map) as (left, top, right, bottom) image rows and
    columns, from the page's size."""
    from calharp.plot import _grid, _panel_boxes

    fh, fw = img.shape[:2]
    ncols, _ = _grid(n)
    boxes = _panel_boxes(n, ncols, (70, 50, fw - 10, fh - 86))
    return [(round(x0), round(fh - y0 - h), round(x0 + w), round(fh - y0))
            for x0, y0, w, h in boxes]


@pytest.mark.parametrize("bows", [(4.0, 4.0, 1.0), (12.0, 0.3, 0.3)])
def test_residual_panels_show_each_line_where_its_panel_says(tmp_path, bows):
    """Each line's smoothed residuals are drawn in its own panel, spanning it along x and as
    high as their peak-to-peak on the panel's y scale: a common one (+-1.08 x the largest
    extent) or, when the lines differ by more than 5 x, the panel's own (data + 5%)."""
    from calharp.plot import line_profile

    lines = [make_line(k, (100 + 200 * k, 50), (100 + 200 * k, 1150), n=900, bow=b,
                       noise=0.1, string=None) for k, b in enumerate(bows)]
    res = make_result(800, 1200, lines)
    img = read_png(plot_residuals(res, tmp_path / "r.png")[0])
    profs = [line_profile(ln) for ln in lines]
    ext = [p["extent"] for p in profs]
    common = max(ext) <= 5 * float(np.median(ext))
    assert common == (bows[1] > 1)
    sat = img.max(axis=2).astype(int) - img.min(axis=2)
    for (x0, y0, x1, y1), p in zip(_panel_pixels(img, len(lines)), profs, strict=True):
        inside = sat[y0 + 3:y1 - 2, x0 + 3:x1 - 2] > 60  # the coloured smoothed trace
        rows, cols = np.nonzero(inside)
        assert cols.min() < 0.05 * (x1 - x0) and cols.max() > 0.9 * (x1 - x0)
        if common:
            half = 1.08 * max(ext)
        else:
            lo = min(p["raw_r"].min(), p["sm_r"].min(), 0.0)
            hi = max(p["raw_r"].max(), p["sm_r"].max(), 0.0)
            half = 0.5 * 1.1 * (hi - lo)
        want = np.ptp(p["sm_r"]) / (2 * half) * (y1 - y0)
        # the markers (2.4 pt) and the line (1.1 pt) widen the trace by about 3 px
        assert want - 1 <= np.ptp(rows) <= want + 6, (np.ptp(rows), want)
        assert not (sat[y0 - 30:y0 - 3, x0:x1] > 60).any()  # nothing coloured above the frame
        dark = img.min(axis=2) < 100
        assert dark[y0 - 16:y0 - 2, x0:x1].sum() > 30  # the panel's title above it
        assert dark[y1 + 3:y1 + 16, x0 - 8:x1].sum() > 10  # the x tick labels below it


def test_plot_image_and_no_raw_points(tmp_path):
    ln = make_line(0, (100, 10), (110, 470))
    bare = LineResult(**{**ln.__dict__, "id": 1, "raw_points": np.zeros((0, 2)), "string": None})
    res = make_result(640, 480, [ln, bare])
    gray = np.full((480, 640), 100, np.uint8)
    paths = plot_image(res, gray, tmp_path / "out", "harp")
    assert [p.name for p in paths] == ["harp_lines.png", "harp_residuals.png"]
    for p in paths:
        read_png(p)


def test_plot_field(tmp_path):
    from calharp.models import DivisionModel

    model = DivisionModel((640, 480), k=(-0.1,))
    img = read_png(plot_field(model, (640, 480), tmp_path / "field.png"))
    assert img.shape[0] > 300 and img.shape[1] > 600
    # A plain callable also works; zero displacement must not fail.
    read_png(plot_field(lambda p: p, (640, 480), tmp_path / "id.png"))


def _texts(monkeypatch, draw) -> list[str]:
    """Every text of the figures `draw()` saves (titles, labels, colour-bar labels)."""
    import calharp.plot as cp

    seen: list[str] = []
    save = cp._save

    def capture(fig, path):
        from matplotlib.text import Text

        seen.extend(t.get_text() for t in fig.findobj(Text))
        # and those drawn by Pillow (calharp.plot._Texts: titles, panel titles, labels)
        seen.extend(s for a in fig.findobj() for s in getattr(a, "calharp_texts", []))
        return save(fig, path)

    monkeypatch.setattr(cp, "_save", capture)
    draw()
    return seen


def test_titles_say_the_lines_were_corrected_by_the_model(tmp_path, monkeypatch):
    res = make_result(400, 300, [make_line(0, (50, 10), (60, 290)),
                                 make_line(1, (200, 10), (210, 290), polarity=-1)])
    plain = _texts(monkeypatch, lambda: plot_residuals(res, tmp_path / "a.png"))
    assert any(t.endswith(": residuals to each line's TLS line") for t in plain)
    assert not any("corrected" in t for t in plain)
    by = _texts(monkeypatch, lambda: (plot_residuals(res, tmp_path / "b.png",
                                                     corrected_by="lens.json"),
                                      plot_lines(res, None, tmp_path / "c.png",
                                                 corrected_by="lens.json")))
    assert any("residuals of the lines corrected by lens.json" in t for t in by)
    assert any("lines corrected by lens.json" in t and t.startswith("synthetic_400x300.png")
               for t in by)


def test_compare_pictures_named_and_labelled_after_the_models(tmp_path, monkeypatch):
    from calharp.comparison import field_plot_names

    assert field_plot_names(["pjlab.yml", "harp.json", "old model.json"], [(0, 1), (0, 2)]) == [
        "field_pjlab_vs_harp.png", "field_pjlab_vs_old_model.png"]
    assert field_plot_names(["a/m.json", "b/m.json"], [(0, 1), (0, 1)]) == [
        "field_m_vs_m.png", "field_m_vs_m_2.png"]
    assert field_plot_names(["a.yml", "b.json", "c.json"]) == [
        "field_a_vs_b.png", "field_a_vs_c.png", "field_b_vs_c.png"]
    texts = _texts(monkeypatch, lambda: plot_field(
        lambda p: p + 0.01 * p, (320, 240), tmp_path / "f.png", title="a vs b",
        what="difference of the two corrections", bar_label="difference between the two "
        "models (px)"))
    assert "difference between the two models (px)" in texts
    assert any(t.startswith("a vs b: difference of the two corrections") for t in texts)
    assert "displacement (px)" not in texts


def test_dimmed8_table_gives_the_levels_of_dimmed():
    """The 8-bit background of the lines picture: through the table of 256 levels (a uint8
    plane of the shown size) the same levels as :func:`dimmed` rounded, and by dimmed itself
    otherwise (a float plane, a plane to resize)."""
    from calharp.plot import dimmed, dimmed8

    rng = np.random.default_rng(7)
    g = np.clip(rng.normal(120, 40, (300, 400)), 0, 255).astype(np.uint8)
    want = np.clip(np.round(dimmed(g, 400, 300) * 255.0), 0, 255).astype(np.uint8)
    got = dimmed8(g, 400, 300)
    assert got.dtype == np.uint8 and np.array_equal(got, want)
    assert np.ptp(got) > 80  # stretched: 0.5..0.92 of 255
    f = g.astype(np.float32)
    f[0, :5] = np.nan
    assert np.array_equal(dimmed8(f, 200, 150), np.clip(np.round(dimmed(f, 200, 150) * 255.0),
                                                        0, 255).astype(np.uint8))


def test_preload_imports_matplotlib_in_a_thread():
    import sys

    from calharp.plot import preload

    t = preload()
    t.join(timeout=60)
    assert not t.is_alive() and "matplotlib.figure" in sys.modules


def test_preload_without_3d_leaves_matplotlibs_3d_axes_out_quietly(tmp_path):
    # a fresh interpreter (matplotlib not yet imported), every warning an error: the command
    # line's preload imports no mpl_toolkits.mplot3d and warns of nothing, the pictures are
    # drawn, and the 3-D toolkit can still be imported afterwards
    import subprocess
    import sys

    code = "\n".join([
        "import sys, warnings",
        "warnings.simplefilter('error')",
        "from calharp.plot import plot_lines, preload",
        "from calharp.results import ImageResult",
        "preload(without_3d=True).join(60)",
        "assert 'matplotlib.figure' in sys.modules",
        "assert 'mpl_toolkits.mplot3d' not in sys.modules",
        "import matplotlib.projections as p",
        "assert '3d' not in p.get_projection_names() and 'polar' in p.get_projection_names()",
        "r = ImageResult(path='x.png', width=320, height=240, lines=[], error='unreadable')",
        f"plot_lines(r, None, {str(tmp_path / 'f.png')!r})",
        "import mpl_toolkits.mplot3d",
        "print('ok')",
    ])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
    assert read_png(tmp_path / "f.png").shape[0] > 100


def test_plot_photo_draws_the_corrected_lines_where_they_are_seen(tmp_path):
    """plot_photo (measure --plot): with a model, the lines picture is that of the lines
    mapped back through the model's distort (lines_as_seen), the residuals those of the
    corrected lines; a model for another frame is refused naming it."""
    from calharp.io import InputError
    from calharp.models import RadialModel
    from calharp.plot import lines_as_seen, photo_plot_paths, plot_photo

    lines = [make_line(0, (50, 20), (60, 280), string=0, polarity=1),
             make_line(1, (80, 20), (90, 280), string=0, polarity=-1)]
    res = make_result(400, 300, lines)
    gray = np.random.default_rng(3).uniform(0, 255, (300, 400)).astype(np.uint8)
    model = RadialModel((400, 300), [0.05, 0.0], centre=(200.0, 150.0))
    seen = lines_as_seen(res, model)
    for ln, s in zip(res.lines, seen.lines, strict=True):
        assert np.array_equal(s.raw_points, model.distort(ln.raw_points))
        assert s.rms_px == ln.rms_px  # the figures are the corrected lines'
    assert np.abs(seen.lines[0].raw_points - lines[0].raw_points).max() > 0.5
    out = plot_photo(res, tmp_path / "a", backdrop=gray, model=model, model_name="m/lens.json")
    assert out == photo_plot_paths(res.path, tmp_path / "a") == (
        tmp_path / "a" / "synthetic_400x300_lines.png",
        tmp_path / "a" / "synthetic_400x300_residuals.png")
    plot_lines(seen, gray, tmp_path / "l.png", corrected_by="lens.json")
    plot_residuals(res, tmp_path / "r.png", corrected_by="lens.json")
    assert out[0].read_bytes() == (tmp_path / "l.png").read_bytes()
    assert out[1].read_bytes() == (tmp_path / "r.png").read_bytes()
    plain = plot_photo(res, tmp_path / "b", backdrop=gray)
    assert plain[0].read_bytes() != out[0].read_bytes()  # the lines drawn where measured
    with pytest.raises(InputError, match="the model m/lens.json"):
        plot_photo(res, tmp_path / "c", backdrop=gray,
                   model=RadialModel((640, 300), [0.05, 0.0]), model_name="m/lens.json")


def test_a_drawer_process_draws_the_same_pictures_and_says_what_failed(tmp_path):
    """calharp.cli.drawing.Drawer (measure --plot's pictures drawn by a child process): the
    same PNG files, to the byte, as plot_photo in this process, a model sent along; a photo
    that cannot be drawn is its error in the command line's words, the others still drawn;
    a child that is gone answers None (the caller then draws)."""
    from calharp.cli.drawing import Drawer
    from calharp.models import RadialModel
    from calharp.plot import backdrop, photo_plot_paths, plot_photo

    lines = [make_line(0, (50, 20), (60, 280), string=0, polarity=1),
             make_line(1, (80, 20), (90, 280), string=0, polarity=-1)]
    res = make_result(400, 300, lines)
    gray = np.random.default_rng(3).uniform(0, 255, (300, 400)).astype(np.uint8)
    bd = backdrop(gray, 400, 300)
    model = RadialModel((400, 300), [0.05, 0.0], centre=(200.0, 150.0))
    here, there = tmp_path / "here", tmp_path / "there"
    plot_photo(res, here, backdrop=bd, model=model, model_name="m.json")
    absent = ImageResult(path=str(tmp_path / "gone.png"), width=400, height=300, lines=lines)
    kw = {"out_dir": there, "model": model, "model_name": "m.json"}
    with Drawer() as d:
        errors, said = d.draw([(absent, None, kw), (res, bd, kw)])
    assert errors[1] is None and said == []
    assert errors[0] is not None and "gone.png" in errors[0] and "\n" not in errors[0]
    for a, b in zip(photo_plot_paths(res.path, here), photo_plot_paths(res.path, there),
                    strict=True):
        assert a.read_bytes() == b.read_bytes()
    assert not any(p.exists() for p in photo_plot_paths(absent.path, there))
    with Drawer() as d:
        assert d.proc is not None
        d.proc.kill()
        d.proc.wait()
        assert d.draw([(res, bd, kw)]) is None


def test_a_drawer_left_unused_is_ended():
    from calharp.cli.drawing import Drawer

    with Drawer() as d:
        proc = d.proc
        assert proc is not None and proc.poll() is None
    assert proc.returncode is not None and d.proc is None
