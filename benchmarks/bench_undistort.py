"""How much resampling a photo adds to the straightness, compared with correcting the points.

Usage::

    python benchmarks/bench_undistort.py

A synthetic harp (1600 x 1200, 10 strings at 20 degrees, a barrel lens moving the corners by
40 px, SNR 100) is corrected with the *true* lens in two ways and measured again:

- points: the edge points detected on the photo are corrected (``measure --model``);
- images: the photo is resampled with ``calharp undistort`` (order-5 and order-3 B-splines,
  OpenCV's Lanczos-4) and the corrected image is measured as it is.

The lines are matched by position and the mean line RMS is compared on the same lines (the
corrected frame loses a little at its borders), for the edges and for the strings' centre lines.
The same is done without noise, where the measurement's own floor is lowest, so that what the
resampling adds stands out. (Correcting the *edge* points of a thin string keeps the bias by
which its two edges push each other apart, which follows the string's width in the photo; in a
resampled image the width is uniform again. The centre lines are free of it either way.)
"""

from __future__ import annotations

import sys

import numpy as np

from calharp import measure_image
from calharp.synth import HarpScene, Look, RadialLens, Strings, render
from calharp.undistort import undistort_image


class _Lens:
    """The synthetic lens as a model: undistort = photo -> ideal."""

    def __init__(self, lens: RadialLens, size: tuple[int, int]) -> None:
        self.lens, self.image_size = lens, size

    def undistort(self, xy):
        return self.lens.undistort(np.asarray(xy, dtype=np.float64))

    def distort(self, xy):
        return self.lens.distort(np.asarray(xy, dtype=np.float64))


def _match(ref, other):
    """Pairs of (ref line, other line) lying on the same string edge or centre line."""
    out = []
    for ln in ref:
        c = ln.points.mean(axis=0)
        best = min(other, key=lambda o: np.hypot(*(o.points.mean(axis=0) - c))
                   + 1e3 * (o.polarity != ln.polarity))
        if np.hypot(*(best.points.mean(axis=0) - c)) < 20:
            out.append((ln, best))
    return out


def main() -> int:
    w, h = 1600, 1200
    lens = RadialLens.for_corner_shift(w, h, -40)
    model = _Lens(lens, (w, h))
    print("| noise | correction | lines | edges: mean line RMS, same lines (px) | string centre "
          "lines: same (px) |")
    print("|---|---|---|---|---|")
    for noise in (1.0, 0.0):
        harp = render(HarpScene(w, h, Strings(n_strings=10, angle_deg=20), lens=lens,
                                look=Look(noise=noise, seed=3)))
        pts = measure_image(harp.image, model=model)
        variants = {
            "images, B-spline order 5": dict(method="spline", order=5),
            "images, B-spline order 3": dict(method="spline", order=3),
            "images, OpenCV Lanczos-4": dict(method="lanczos4"),
        }
        rows = []
        for name, kw in variants.items():
            und = undistort_image(harp.image, model, fit="same", **kw)
            img = measure_image(und.image)
            e = _match(pts.lines, img.lines)
            c = _match(pts.centres, img.centres)
            rows.append((name, len(e), np.mean([p.rms_px for p, _ in e]),
                         np.mean([q.rms_px for _, q in e]), np.mean([p.rms_px for p, _ in c]),
                         np.mean([q.rms_px for _, q in c])))
        _n, _a, _b, ca = rows[0][1], rows[0][2], rows[0][3], rows[0][4]
        print(f"| {noise:g} | points (measure --model) | {rows[0][1]} | {rows[0][2]:.4f} | "
              f"{ca:.4f} |")
        for name, n, _a, b, _ca, cb in rows:
            print(f"| {noise:g} | {name} | {n} | {b:.4f} | {cb:.4f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
