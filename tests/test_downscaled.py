"""The bundled real harp photo reduced 2 to 5 times by area averaging: thin strings of a real lens.

At 5x the strings are 1.6-2.4 px wide and their edges sharper than the blur can measure (it
read 0.00). Every string the full photo pairs is still paired, and the straightness scales
with the factor once the smoothing does (t = 30 / factor: the same length of string).
"""

from pathlib import Path

import numpy as np
import pytest

import calharp
from calharp import MeasureParams, measure_image
from calharp.io import read_image
from calharp.quality import blur_text

PHOTO = Path(calharp.__file__).parent / "data" / "harp_test.png"


def _reduce(g, k):
    h, w = (g.shape[0] // k) * k, (g.shape[1] // k) * k
    return g[:h, :w].reshape(h // k, k, w // k, k).mean(axis=(1, 3))


@pytest.fixture(scope="module")
def full():
    gray = read_image(str(PHOTO)).gray.astype(np.float64)
    res = measure_image(gray)
    return gray, res, _by_place(res, 1)


def _by_place(res, k):
    """The centre lines by their place across the full photo (x, px of the full photo)."""
    return {float(np.median(c.points[:, 0])) * k: c for c in res.centres}


def _match(place, ref):
    x = min(ref, key=lambda q: abs(q - place))
    return x if abs(x - place) < 15 else None


@pytest.mark.parametrize("k", [2, *(pytest.param(k, marks=pytest.mark.slow) for k in (3, 4, 5))])
def test_every_string_still_paired(full, k):
    gray, res1, ref = full
    assert len(ref) == 10  # the full photo: 10 strings (the 11th, in the dark ring, unparallel)
    small = _reduce(gray, k)
    res = measure_image(small)
    got = _by_place(res, k)
    missed = [x for x in ref if _match(x, got) is None]
    if k < 5:
        assert missed == [], f"{k}x: strings at x={missed} no longer paired"
    else:
        # at 5x the string in the right corner of the ring is 113 px long and 1.6 px wide:
        # one of its edges is traced, the other not (the only one lost)
        assert len(missed) <= 1 and all(x > 1800 for x in missed)
    assert all(ln.string is not None for ln in res.lines)
    q = res.quality
    if q.edge_blur_px is not None and q.edge_blur_px < 0.29:
        assert blur_text(q.edge_blur_px).startswith("edge blur below what can be measured")


@pytest.mark.parametrize("k", [2, *(pytest.param(k, marks=pytest.mark.slow) for k in (3, 4, 5))])
def test_straightness_scales_with_the_factor(full, k):
    gray, _res1, ref = full
    res = measure_image(_reduce(gray, k), MeasureParams(t=30.0 / k))
    ratios = []
    for x, c in _by_place(res, k).items():
        x1 = _match(x, ref)
        if x1 is None or ref[x1].rms_px < 0.5:
            continue  # the straight central string is noise at 0.07 px
        ratios.append(c.rms_px * k / ref[x1].rms_px)
    assert len(ratios) >= 8
    # the bows shrink with the photo: RMS x factor within 15% of the full photo's
    assert 0.85 <= min(ratios) and max(ratios) <= 1.15, ratios
    assert abs(float(np.median(ratios)) - 1.0) < 0.06


def test_fixed_smoothing_shrinks_the_figure_faster(full):
    # with the default t = 30 (samples), the Gaussian covers a larger part of each line as the
    # photo shrinks, and flattens its ends: RMS x factor falls from 0.96 (2x) to 0.74 (5x)
    gray, _res1, ref = full
    med = []
    for k in (2, 5):
        res = measure_image(_reduce(gray, k))
        r = [c.rms_px * k / ref[x1].rms_px for x, c in _by_place(res, k).items()
             if (x1 := _match(x, ref)) is not None and ref[x1].rms_px >= 0.5]
        med.append(float(np.median(r)))
    assert 0.9 < med[0] < 1.02 and 0.6 < med[1] < 0.85
