"""One to_dict/from_dict per result type: a photo's result read back from either of its forms."""

from __future__ import annotations

import json

import numpy as np

from calharp import measure
from calharp.results import ImageResult, LineResult
from calharp.synth import HarpScene, Look, Strings, render


def _photo() -> ImageResult:
    scene = HarpScene(480, 360, Strings(n_strings=4), look=Look(noise=0.5, seed=2))
    return measure(render(scene.with_corner_shift(-6)).image).images[0]


def _same_line(a: LineResult, b: LineResult) -> bool:
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in
               ("points", "raw_points", "residuals_px")) and \
        a.to_dict(raw=True) == b.to_dict(raw=True)


def test_the_full_form_gives_back_an_equal_result():
    r = _photo()
    back = ImageResult.from_dict(json.loads(json.dumps(r.to_dict(full=True))))
    assert back.to_dict(raw=True) == r.to_dict(raw=True)
    assert back.to_dict(full=True) == r.to_dict(full=True)
    assert all(_same_line(a, b) for a, b in zip(back.lines + back.centres,
                                                r.lines + r.centres, strict=True))
    # the diagnostics as rounded in the JSON
    assert back.quality.to_dict() == r.quality.to_dict()
    assert back.n_edge_points == r.n_edge_points > 0


def test_the_json_form_gives_back_the_figures_as_written():
    r = _photo()
    d = json.loads(json.dumps(r.to_dict(raw=True)))
    back = ImageResult.from_dict(d)
    # the figures and points as the JSON holds them (rounded), the residuals recomputed
    assert back.to_dict(raw=True)["lines"] == d["lines"]
    assert back.to_dict(raw=True)["centres"] == d["centres"]
    ln, orig = back.lines[0], r.lines[0]
    assert np.allclose(ln.residuals_px, orig.residuals_px, atol=1e-4)
    assert len(ln.raw_points) == orig.n_points
    # a centre line keeps its noise split
    assert [c.split is not None for c in back.centres] == [c.split is not None
                                                           for c in r.centres]
    # the outliers are flagged when the file does not say
    for x in d["lines"]:
        del x["outlier"]
    assert [ln.outlier for ln in ImageResult.from_dict(d).lines] == [ln.outlier
                                                                    for ln in r.lines]


def test_the_json_form_gives_back_the_photos_diagnostics_and_what_else_it_carries():
    """A ``measure --json`` photo of this version reads back with its quality and refused
    edges as objects (the same JSON written again); another tool's keys (of the photo, of its
    lines, of the file) and another version's quality block are kept as read, in order, and
    written back."""
    from calharp.quality import Quality
    from calharp.results import MeasureResult, RefusedLine

    r = _photo()
    r = ImageResult(**{**r.__dict__, "refused": [RefusedLine(
        "step: the two sides differ", 40, 120.5, 89.9, (3.0, 4.0), (3.5, 124.0))]})
    d = json.loads(json.dumps(r.to_dict()))
    back = ImageResult.from_dict(d)
    assert isinstance(back.quality, Quality) and back.quality.to_dict() == d["quality"]
    assert [x.kind for x in back.refused] == ["step"]
    assert (back.sigma_px, back.string_polarity) == (r.sigma_px, r.string_polarity)
    assert back.extra == {}

    def written(x: dict) -> str:  # (the summaries are recomputed from the rounded points)
        return json.dumps({k: v for k, v in x.items() if not k.endswith("summary")})

    assert written(back.to_dict()) == written(d)
    # another tool's and another version's: kept as read, written back in place
    d["exposure"] = {"value": 0.01, "threshold": 0.02, "ok": True}
    d["quality"] = {"snr": 12.0, "thresholds": {"snr": 20}, "warnings": ["low"]}
    d["refused"] = [{"reason": "step"}]
    d["lines"][0]["contrast_dn"] = 41.0
    back = ImageResult.from_dict(d)
    assert back.quality is None and back.refused == []
    assert list(back.extra) == ["quality", "refused", "exposure"]
    assert back.lines[0].extra == {"contrast_dn": 41.0} and back.lines[1].extra == {}
    assert written(back.to_dict()) == written(d)
    # a measurement: its file's own summary and top-level keys of another tool
    m = MeasureResult(images=[r], parameters={"t": 30.0})
    md = json.loads(json.dumps(m.to_dict()))
    md["tool"] = "other"
    mb = MeasureResult.from_dict(md)
    assert mb.extra == {"tool": "other"} and mb.to_dict()["tool"] == "other"
    assert mb.saved_summary is not None and mb.saved_summary.rms_px == m.summary.rms_px
    # (recomputed from the rounded points, the summary itself differs in the last digits)
    assert np.isclose(mb.summary.rms_px, m.summary.rms_px, rtol=1e-4)
    assert MeasureResult.from_dict({"images": []}).saved_summary is None


def test_a_calibration_photo_reads_back_from_its_saved_report():
    """PhotoReport.from_dict: a calibrate --json photo gives back its figures; a hand-edited
    one its numbers, None where it holds none."""
    from calharp.calibration import PhotoReport
    from calharp.results import summarize

    r = _photo()
    ph = PhotoReport(path="h000.png", n_lines=8, n_dropped=1, before=summarize(r.lines),
                     in_sample=summarize(r.centres, strings=r.centres),
                     held_out_rms_px=0.01, held_out_mean_line_rms_px=0.009)
    d = json.loads(json.dumps(ph.to_dict()))
    back = PhotoReport.from_dict(d)
    assert back.to_dict() == d | {"before": back.before.to_dict(),
                                  "in_sample": back.in_sample.to_dict()}
    assert back.before.mean_line_rms_px == ph.before.mean_line_rms_px
    assert back.held_out_mean_line_rms_px == 0.009 and back.held_out_shape_rms_px is None
    odd = PhotoReport.from_dict({"path": "a.png", "before": {"mean_line_rms_px": "x"},
                                 "in_sample": {"mean_line_rms_px": 0.1, "rms_px": True}})
    assert odd.before.mean_line_rms_px is None and odd.in_sample.mean_line_rms_px == 0.1
    assert odd.in_sample.rms_px is None and odd.held_out_mean_line_rms_px is None
