"""Hard synthetic photos (issue 6): JPEG blocking, dust, uneven back-light, vignetting, low SNR,
thin strings. Every edge seen over at least half the frame must come out as one line covering
>= 90% of it, nothing long may lie off the strings, and the straightness error is printed.

The full set of angles (3, 38, 97, 141) for each case is in ``benchmarks/bench_measure.py
--hard``; the tests keep a few to stay fast.
"""

import numpy as np
import pytest

from calharp import measure_image
from calharp.straightness import tls_fit
from calharp.synth import HarpScene, Look, Strings, degrade_photo, edge_truth_distance, render

# the recipe of the issue: 2400 x 1600, 14 strings 8 px wide, blur 2, noise 3, contrast 100,
# vignetting 0.4, a 30 px barrel, back-light falling 20% across the frame, 250 dust specks of
# radius 1-3.5 px and 35% depth, JPEG at quality 20-35 then re-saved at quality 90
HARD = HarpScene(2400, 1600, Strings(n_strings=14, string_width_px=8.0),
                 look=Look(contrast=100.0, noise=3.0, blur=2.0, vignetting=0.4)
                 ).with_corner_shift(-30.0)
CASES = {
    "hard": HARD,
    "snr7": HARD.with_look(contrast=40.0, noise=6.0, blur=3.0),
    "thin": HARD.with_strings(string_width_px=3.0).with_look(blur=1.2),
}


def hard_photo(case: str, angle: float, seed: int):
    harp = render(CASES[case].with_strings(angle_deg=angle).with_look(seed=seed))
    image = degrade_photo(harp.image, gradient=0.2, gradient_deg=angle + 60.0, n_dust=250,
                          jpeg_quality=20 + (seed * 7) % 16, resave_quality=90, seed=seed)
    return harp, image


def score(harp, result, *, off_px: float = 3.0):
    """(edges to find, found whole, long lines off every string, mean |rms - true| px)."""
    matched: dict[int, list] = {}
    off = 0
    for ln in result.lines:
        d = [np.mean(np.abs(edge_truth_distance(ln.points, e)[0])) for e in harp.edges]
        k = int(np.argmin(d))
        if d[k] > off_px:
            off += ln.length_px >= 200
            continue
        matched.setdefault(k, []).append(ln)
    h, w = harp.image.shape[:2]
    need = [k for k, e in enumerate(harp.edges) if e.length_px >= 0.5 * min(h, w)]
    whole, errs = 0, []
    for k in need:
        lines = matched.get(k, [])
        if len(lines) == 1 and lines[0].length_px >= 0.9 * harp.edges[k].length_px:
            whole += 1
            _d, foot = edge_truth_distance(lines[0].points, harp.edges[k])
            errs.append(abs(lines[0].rms_px - tls_fit(foot).rms_px))
    return len(need), whole, off, float(np.mean(errs)) if errs else None


@pytest.mark.slow
@pytest.mark.parametrize("case,angle", [("hard", 38), ("hard", 97), ("snr7", 3),
                                        ("thin", 141)])
def test_hard_photos_strings_whole(case, angle):
    harp, image = hard_photo(case, angle, seed=angle)
    res = measure_image(image)
    need, whole, off, err = score(harp, res)
    print(f"{case} {angle} deg: {whole}/{need} edges whole, {off} long lines off-string, "
          f"mean |measured - true straightness| {err:.4f} px")
    assert need >= 16
    assert whole == need
    assert off == 0
    # the photos' faults cost precision, but not much (SNR 7: the detection noise itself)
    assert err < (0.15 if case == "snr7" else 0.03)
    # and the photo says what is wrong with it (JPEG also smooths the noise away: the SNR
    # it leaves is not the point here)
    q = res.quality
    assert q.blockiness > 1.3
    assert any("JPEG" in w for w in q.warnings)
    if case == "snr7":
        assert q.snr < 100 and any(w.startswith("SNR") for w in q.warnings)
