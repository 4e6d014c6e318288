"""Accuracy of the whole measurement on synthetic harps of known truth.

Usage::

    python benchmarks/bench_straightness.py

Prints two markdown tables (the ones in ``docs/method.md``):

1. perfectly straight strings, SNR 100 (contrast 100, noise 1, blur 1 px), 1600 x 1200, at
   several angles: mean line ``rms_px`` for t = 1, 10, 30, 60 (the true value is 0);
2. a barrel lens moving the corners by 40 px: per angle, the number of edges found as one line,
   the smallest coverage of an edge by its line, and the largest difference between a line's
   ``rms_px`` and the true straightness of the same curve sampled at the same places, for the
   edges and for the strings' centre lines.
"""

from __future__ import annotations

import sys

import numpy as np

from calharp import MeasureParams, measure_image
from calharp.lines import LineParams
from calharp.straightness import tls_fit
from calharp.synth import HarpScene, Look, Strings, edge_truth_distance, render


def main() -> int:
    angles = (0, 10, 30, 45, 80)
    ts = (1, 10, 30, 60)
    print("straight strings, SNR 100, 1600x1200, mean line rms_px")
    print("| angle | " + " | ".join(f"t = {t}" for t in ts) + " |")
    print("|---" * (len(ts) + 1) + "|")
    for a in angles:
        harp = render(HarpScene(1600, 1200, Strings(n_strings=10, angle_deg=a),
                                look=Look(contrast=100, noise=1.0, seed=7)))
        row = [measure_image(harp.image, MeasureParams(t=t)).summary.mean_line_rms_px for t in ts]
        print(f"| {a} deg | " + " | ".join(f"{v:.4f}" for v in row) + " |")

    lp = LineParams()
    measurable = lp.min_length_px + 2 * lp.border_px + 20
    print("\nbarrel lens, corners moved by 40 px, SNR 100, 1600x1200")
    print("| angle | edges measurable | found as one line | min coverage | "
          "max abs(rms_px - true) px, edges | same, string centre lines | "
          "true straightness range px |")
    print("|---|---|---|---|---|---|---|")
    for a in (0, 30, 60):
        harp = render(HarpScene(1600, 1200, Strings(n_strings=10, angle_deg=a),
                                look=Look(contrast=100, noise=1.0, seed=11)).with_corner_shift(-40))
        res = measure_image(harp.image)
        found: dict[int, list] = {}
        for ln in res.lines:
            d = [np.mean(np.abs(edge_truth_distance(ln.points, e)[0])) for e in harp.edges]
            found.setdefault(int(np.argmin(d)), []).append(ln)
        meas = [k for k, e in enumerate(harp.edges) if e.length_px >= measurable]
        one = [k for k in meas if len(found.get(k, [])) == 1]
        cover, err, true = [], [], []
        for k in one:
            ln, e = found[k][0], harp.edges[k]
            cover.append(ln.length_px / e.length_px)
            t = tls_fit(edge_truth_distance(ln.points, e)[1]).rms_px
            err.append(abs(ln.rms_px - t))
            true.append(t)
        cerr = []
        for c in res.centres:
            # the true centre curve at the same places: the ideal foot points, distorted
            q = harp.lens.undistort(c.points)
            st = min(harp.strings, key=lambda x: abs(float(np.mean(q @ np.array(x.normal)))
                                                     - x.c_px))
            n = np.array(st.normal)
            foot = q - ((q @ n) - st.c_px)[:, None] * n
            cerr.append(abs(c.rms_px - tls_fit(harp.lens.distort(foot)).rms_px))
        print(f"| {a} deg | {len(meas)} | {len(one)} | {min(cover):.3f} | {max(err):.4f} | "
              f"{max(cerr):.4f} | {min(true):.2f} - {max(true):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
