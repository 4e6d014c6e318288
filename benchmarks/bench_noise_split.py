"""The noise separated from the shape (issue 19), on synthetic harps of known truth.

Usage::

    python benchmarks/bench_noise_split.py [--quick] [--only TEXT]

Prints the markdown table of ``docs/method.md`` (section 6b): for each kind of photo (1200 x 900,
10 strings, three photos at 10, 45 and 97 degrees unless said), the classic figure's error (mean
over the edges of |rms_px - true|), the noise-separated shape's error (|pooled shape_rms_px -
true|, mean over the photos), the true shape, the noise figure over the true noise of the
smoothed edges (their distance to the true curves) and the true correlation of the two edges'
noise. The JPEG rows with strings at 0 degrees put the strings along the 8 x 8 blocks' columns,
their two edges a whole number of blocks apart (8, 16 px: the same place in their blocks) or
not (12 px); the thin rows show the pixels a string's two edges share.
"""

from __future__ import annotations

import sys

import numpy as np
from scipy.spatial import cKDTree

from calharp import measure_image
from calharp.straightness import cubic_interp, separate_noise, smoothing_covariance, tls_fit
from calharp.synth import HarpScene, Look, Strings, degrade_photo, edge_truth_distance, render


def _match(harp):
    pts = np.concatenate([e.points[::8] for e in harp.edges])
    label = np.concatenate([np.full(len(e.points[::8]), k) for k, e in enumerate(harp.edges)])
    tree = cKDTree(pts)

    def match(ln):
        _d, i = tree.query(ln.points)
        return harp.edges[int(np.bincount(label[i]).argmax())]

    return match


def _common(a, b, va, vb):
    f = tls_fit(np.concatenate([a, b]))
    sa, sb = f.coordinates(a)[0], f.coordinates(b)[0]
    oa, ob = np.argsort(sa), np.argsort(sb)
    sa, va, sb, vb = sa[oa], va[oa], sb[ob], vb[ob]
    inside = (sa >= sb[0]) & (sa <= sb[-1])
    x, y = va[inside], cubic_interp(sb, vb, sa[inside])
    return x - x.mean(), y - y.mean()


def _noise_var(d, line):
    r = smoothing_covariance(line.raw_points)
    return float(np.var(d)) * np.trace(r) / (np.trace(r) - r.sum() / len(d))


def score(harp, res):
    """(classic error, shape error, true shape, noise ratio, true noise, edge correlation)."""
    match = _match(harp)
    by: dict = {}
    for ln in res.lines:
        if ln.string is not None:
            by.setdefault(ln.string, {})[ln.polarity] = ln
    classic, w, true_ms, true_n2, cov = [], [], [], [], np.zeros(3)
    for c in res.centres:
        pair = by.get(c.string, {})
        if c.split is None or c.split.left_out or set(pair) != {-1, 1}:
            continue
        a, b = pair[1], pair[-1]
        da, fa = edge_truth_distance(a.points, match(a))
        db, fb = edge_truth_distance(b.points, match(b))
        classic += [abs(a.rms_px - tls_fit(fa).rms_px), abs(b.rms_px - tls_fit(fb).rms_px)]
        w.append(c.split.n_samples)
        true_ms.append(separate_noise(fa, fb, corr_px=24.0).centre_ms_px2)
        true_n2.append(0.5 * (_noise_var(da, a) + _noise_var(db, b)))
        na, nb = _common(a.points, b.points, da, db)
        cov += [na @ nb, na @ na, nb @ nb]
    w = np.array(w) / np.sum(w)
    true_shape = float(np.sqrt(np.sum(w * true_ms)))
    true_noise = float(np.sqrt(np.sum(w * true_n2)))
    s = res.summary
    return (float(np.mean(classic)), abs(s.shape_rms_px - true_shape), true_shape,
            s.noise_px / true_noise, true_noise, cov[0] / np.sqrt(cov[1] * cov[2]))


#: every case's scene: 10 straight strings 6 px wide, contrast 100, noise 1 (SNR 100)
BASE = HarpScene(1200, 900, Strings(n_strings=10, string_width_px=6.0),
                 look=Look(contrast=100.0, noise=1.0))
BENT = BASE.with_corner_shift(-0.4)
CASES = [  # name, scene, JPEG quality, angles
    ("straight, SNR 100", BASE, None, (10, 45, 97)),
    ("straight, SNR 30", BASE.with_look(noise=10 / 3), None, (10, 45, 97)),
    ("straight, SNR 10", BASE.with_look(noise=10.0), None, (10, 45, 97)),
    ("straight, JPEG q30", BASE, 30, (10, 45, 97)),
    ("bent 0.4 px, SNR 100", BENT, None, (10, 45, 97)),
    ("bent 0.4 px, SNR 10", BENT.with_look(noise=10.0), None, (10, 45, 97)),
    ("bent 0.4 px, JPEG q30", BENT, 30, (10, 45, 97)),
    ("barrel 40 px, SNR 10", BASE.with_corner_shift(-40.0).with_look(noise=10.0), None,
     (10, 45, 97)),
    ("JPEG q30, 0 deg, 8 px strings", BASE.with_strings(string_width_px=8.0, spacing_px=96.0),
     30, (0,)),
    ("JPEG q30, 0 deg, 12 px strings", BASE.with_strings(string_width_px=12.0, spacing_px=96.0),
     30, (0,)),
    ("JPEG q30, 10 deg, 8 px strings", BASE.with_strings(string_width_px=8.0), 30, (10,)),
    ("JPEG q30, 10 deg, 16 px strings", BASE.with_strings(string_width_px=16.0), 30, (10,)),
    ("JPEG q30, 10 deg, 12 px strings", BASE.with_strings(string_width_px=12.0), 30, (10,)),
    ("JPEG q30, 3 deg, 8 px strings", BASE.with_strings(string_width_px=8.0), 30, (3,)),
    ("JPEG q30, 100 deg, 8 px strings", BASE.with_strings(string_width_px=8.0), 30, (100,)),
    ("thin 3 px, SNR 30", BASE.with_strings(string_width_px=3.0).with_look(noise=10 / 3), None,
     (10, 45, 97)),
]


def main(argv: list[str]) -> int:
    quick = "--quick" in argv
    only = argv[argv.index("--only") + 1] if "--only" in argv else ""
    print("| photos | classic off px | shape off px | true shape px | noise est / true | "
          "true noise px | edge noise correlation |")
    print("|---|---|---|---|---|---|---|")
    for name, scene, q, angles in CASES[:4] if quick else CASES:
        if only not in name:
            continue
        rows = []
        for seed, angle in enumerate(angles, start=1):
            harp = render(scene.with_strings(angle_deg=angle).with_look(seed=seed))
            img = harp.image if q is None else degrade_photo(harp.image, jpeg_quality=q)
            rows.append(score(harp, measure_image(img)))
        r = np.array(rows)
        print(f"| {name} | {r[:, 0].mean():.4f} | {r[:, 1].mean():.4f} | {r[:, 2].mean():.4f} "
              f"| {r[:, 3].mean():.2f} | {r[:, 4].mean():.4f} | {r[:, 5].mean():+.2f} |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
