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
