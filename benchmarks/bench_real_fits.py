"""Models fitted to the real line grids of ``../shared/data/discorpy`` (one photo each).

Usage::

    python benchmarks/bench_real_fits.py [--data ../shared/data]

For the discorpy line grid (2560 x 2160) and the GoPro Hero8 line grid (2000 x 1500, fisheye-like)
the lines of both directions are measured, the default choice (``--model auto``) and each model
(poly of the degree that best predicts held-out lines, division, radial, OpenCV Brown and with
thin prism) are fitted, and the straightness is reported before and after, in-sample and held
out, with the number of fits each took.
With one photo each the held-out figures come from splitting the lines (even / odd strings; the
note of `cross_validate` says that neighbouring lines carry nearly the same information, so this
underestimates the error on a new photo). The GoPro's distortion centre from the radial models is
compared with the one its SOURCE.md publishes (discorpy, for the 4000 x 3000 original: (2004.21,
1525.29), i.e. about (1001.86, 762.40) on this half-size copy with pixel centres at integers; an
inference, the copy was not checked to be an exact resize, and discorpy corrected perspective
first).
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path

import numpy as np

GOPRO_CENTRE = ((2004.2138466438653 + 0.5) / 2 - 0.5, (1525.2905119790387 + 0.5) / 2 - 0.5)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    shared = (Path(os.environ["CALHARP_SHARED"]) if os.environ.get("CALHARP_SHARED")
              else Path(__file__).resolve().parents[1].parent / "shared")
    ap.add_argument("--data", default=str(shared / "data"),
                    help="the shared data folder (default: $CALHARP_SHARED/data, else "
                         "../shared/data beside the checkout)")
    a = ap.parse_args(argv)
    from calharp import calibrate, measure_image
    from calharp.io import InputError

    photos = {"discorpy line_pattern_01.jpg": Path(a.data) / "discorpy" / "line_pattern_01.jpg",
              "GoPro8 line grid": Path(a.data) / "discorpy"
              / "GoPro8_line_pattern_2000x1500_fig1.jpg"}
    models = [("auto", {}), ("poly", {}), ("division", {}), ("radial", {}), ("opencv", {}),
              ("opencv", {"opencv_terms": "prism"})]
    print("| photo | model | lines fitted (dropped) | mean line RMS before | in-sample after | "
          "held out (split lines) | pooled RMS before / after | centre (x, y) |")
    print("|---|---|---|---|---|---|---|---|")
    cands = []
    for name, path in photos.items():
        if not path.exists():
            print(f"| {name} | missing: {path} | | | | | | |")
            continue
        res = measure_image(path)
        for model, kw in models:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    cal = calibrate([res], model=model, validate="loo", **kw)
            except InputError as exc:  # a model the fit cannot make a correction of
                terms = f" {kw['opencv_terms']}" if kw.get("opencv_terms") else ""
                print(f"| {name} | {model}{terms}: {exc} | | | | | | |")
                continue
            ph = cal.photos[0]
            m = cal.model
            label = model + (f" (degree {m.degree})" if hasattr(m, "degree") else "")
            if kw.get("opencv_terms"):
                label += f" {kw['opencv_terms']}"
            if model == "auto":
                chosen = next(c for c in cal.candidates if c.chosen)
                label = f"auto: {chosen.name}"
                cands.append((name, cal))
            label += f", {cal.n_fits} fits"
            c = "-" if model == "poly" else f"({m.centre[0]:.1f}, {m.centre[1]:.1f})"
            ho = ph.held_out_mean_line_rms_px
            print(f"| {name} | {label} | {ph.n_lines - ph.n_dropped} ({ph.n_dropped}) | "
                  f"{ph.before.mean_line_rms_px:.4f} | {ph.in_sample.mean_line_rms_px:.4f} | "
                  f"{'-' if ho is None else f'{ho:.4f}'} | {ph.before.rms_px:.3f} / "
                  f"{ph.in_sample.rms_px:.4f} | {c} |")
            if name.startswith("GoPro") and model in ("division", "radial"):
                dx, dy = np.subtract(m.centre, GOPRO_CENTRE)
                print(f"|  | centre - published ({GOPRO_CENTRE[0]:.1f}, {GOPRO_CENTRE[1]:.1f}) | "
                      f"| | | | | ({dx:+.1f}, {dy:+.1f}) |")
    for name, cal in cands:
        print(f"\n{name}: the candidates of --model auto (predicted error on a new photo: held-out "
              "mean line RMS, px)")
        print("| candidate | held out by | folds | predicted | note |")
        print("|---|---|---|---|---|")
        for c in cal.candidates:
            v = c.held_out_mean_line_rms_px
            print(f"| {c.name}{' (chosen)' if c.chosen else ''} | {c.split or '-'} | "
                  f"{c.n_folds} | {'-' if v != v else f'{v:.4f}'} | {c.note or ''} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
