"""Photo-quality diagnostics: each flags its fault and passes a clean photo."""

import numpy as np
import pytest

from calharp import measure_image
from calharp.quality import THRESHOLDS, blockiness
from calharp.synth import HarpScene, Look, Strings, degrade_photo, render

CLEAN = HarpScene(1600, 1200, Strings(n_strings=10, angle_deg=10),
                  look=Look(contrast=100, noise=0.5, seed=1))
WIDE = CLEAN.with_strings(string_width_px=8)


def _clean(scene=CLEAN):
    return render(scene).image


PHOTOS = {
    "clean": lambda: _clean(),
    "snr7": lambda: _clean(WIDE.with_look(contrast=40, noise=6, blur=3)),
    "blurred": lambda: _clean(WIDE.with_look(blur=2.5)),
    "blocky": lambda: degrade_photo(_clean(), jpeg_quality=25, resave_quality=90),
    "clipped": lambda: np.clip(_clean().astype(float) * 1.4, 0, 255).astype(np.uint8),
    "shadowed": lambda: degrade_photo(_clean(), gradient=0.6),
}
FLAG = {"snr7": ("snr", "SNR"), "blurred": ("edge_blur_px", "blurred"),
        "blocky": ("blockiness", "JPEG"), "clipped": ("clipped_frac", "clipped"),
        "shadowed": ("background_nonuniformity", "brightness")}


@pytest.fixture(scope="module")
def results():
    return {k: measure_image(f()) for k, f in PHOTOS.items()}


def test_clean_photo_passes(results):
    q = results["clean"].quality
    assert q.warnings == []
    assert q.snr > THRESHOLDS["snr"][0]
    assert q.edge_blur_px < THRESHOLDS["edge_blur_px"][0]
    assert q.blockiness < 1.1 and q.clipped_frac == 0
    assert len(q.strings) == 10 and all(s.warnings == [] for s in q.strings)
    d = results["clean"].to_dict()["quality"]
    assert d["warnings"] == [] and len(d["strings"]) == 10


@pytest.mark.parametrize("case", sorted(FLAG))
def test_each_fault_is_flagged(results, case):
    figure, word = FLAG[case]
    q = results[case].quality
    value = getattr(q, figure)
    t, kind = THRESHOLDS[figure]
    assert (value < t) if kind == "min" else (value > t)
    assert any(word in w for w in q.warnings), q.warnings
    # only what is wrong is flagged (the blurred photo is not noisy, etc.)
    others = [w for w in q.warnings if word not in w and not w.startswith("string")]
    assert others == [] or case in ("snr7",), others


def test_snr_of_a_clean_photo_is_about_right(results):
    # contrast about 94 (a 4 px string does not reach full depth), noise 0.5 + quantisation
    q = results["clean"].quality
    assert 100 < q.snr < 250
    assert 0.4 < q.noise < 0.9


def test_blockiness_reads_blocks():
    rng = np.random.default_rng(0)
    flat = rng.normal(100, 2, (64, 64))
    blocks = flat + np.kron(rng.normal(0, 3, (8, 8)), np.ones((8, 8)))
    assert blockiness(flat) < 1.1 < 1.5 < blockiness(blocks)
    assert blockiness(np.zeros((10, 10))) is None


def _bent(amp: float, n: int = 10, width: float = 6.0, w: int = 1600, h: int = 1200):
    """Vertical dark strings 6 px wide; the right edge of string 4 (x = 720) S-bent by
    ``amp`` px (1.5 periods of a sine along the string): its two edges are not parallel."""
    from scipy.special import ndtr

    x = np.arange(w, dtype=float)[None, :]
    y = np.arange(h, dtype=float)[:, None]
    s = np.hypot(1.0, np.sqrt(1 / 12))
    cover = np.zeros((h, w))
    for i, c in enumerate((np.arange(n) + 0.5) * w / n):
        right = c + width / 2 + (amp * np.sin(3 * np.pi * (y - h / 2) / h) if i == 4 else 0 * y)
        cover += ndtr((x - (c - width / 2)) / s) - ndtr((x - right) / s)
    img = 200 - 100 * cover + np.random.default_rng(0).normal(0, 1.0, (h, w))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("angle", [0.0, 90.0, 135.0])
@pytest.mark.slow
def test_clean_distorted_harp_has_no_width_warning(angle):
    # a 40 px barrel changes the strings' width along them (the lens's magnification):
    # that is no fault of the string (figures measured: <= 0.05 px)
    res = measure_image(render(HarpScene(1600, 1200, Strings(angle_deg=angle),
                                         look=Look(seed=1)).with_corner_shift(-40.0)).image)
    q = res.quality
    assert len(q.strings) >= 10
    assert all(s.width_variation_px < 0.1 for s in q.strings)
    assert not any("width" in w or "parallel" in w for w in q.warnings), q.warnings


@pytest.mark.slow
def test_strings_whose_edges_are_not_parallel_are_flagged():
    # S-bent by 1 px: still paired, flagged (about 0.67 px)
    q = measure_image(_bent(1.0)).quality
    bad = [s for s in q.strings if s.width_variation_px > THRESHOLDS["width_variation_px"][0]]
    assert [s.string for s in bad] == [4]
    assert any(w.startswith("string 4: width varies") for w in q.warnings), q.warnings
    # S-bent by 4 px: unpaired (more than 1.5 edge blurs), left out, and said so
    res = measure_image(_bent(4.0))
    assert len({ln.string for ln in res.lines}) == 9
    warn = [w for w in res.quality.warnings if "not parallel" in w]
    assert len(warn) == 1 and warn[0].startswith("string near x="), warn
    assert abs(int(warn[0].split("=")[1].split(":")[0]) - 720) <= 5
    assert "left unpaired" in warn[0]
    assert warn == [w for w in res.to_dict()["quality"]["warnings"] if "not parallel" in w]
