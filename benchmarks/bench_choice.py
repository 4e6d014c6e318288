"""Model choice by prediction: leave one photo out of a set where two orientations appear once.

Usage::

    python benchmarks/bench_choice.py [--width 1600 --height 1200 --strings 12]

Renders 6 synthetic harps (SNR 100) at 0, 45, 90, 135, 0 and 90 degrees through a lens with
radial, decentring and thin-prism terms (OpenCV convention, f = half the diagonal: k1 = -0.05,
k2 = 0.01, p1 = 3e-4, p2 = -2e-4, s1 = 2e-4, centre 9 px off the image centre). Each photo is
held out in turn: ``calharp.calibrate`` (default ``--model auto``) is run on the other five, and
the held-out photo is measured with the model it chose; every candidate is also fitted to the
five photos and measured on the sixth. The table gives, per fold, the held-out mean line RMS
(string centre lines, px) of each candidate and of the choice; 45 and 135 degrees are the folds
whose orientation the fit never saw.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from dataclasses import replace

import numpy as np

ANGLES = (0, 45, 90, 135, 0, 90)


def lens_for(width: int, height: int):
    """The true lens of the benchmark (and of tests/test_choice.py)."""
    from calharp.synth import RadialLens

    return RadialLens.for_image(width, height, k1=-0.05, k2=0.01, p1=3e-4, p2=-2e-4, s1=2e-4,
                                cx=(width - 1) / 2 + 7.2, cy=(height - 1) / 2 - 5.4)


def render_set(width: int, height: int, n_strings: int):
    """Measure the 6 photos; return the ImageResults."""
    from calharp import measure_image
    from calharp.synth import HarpScene, Look, Strings, render

    lens = lens_for(width, height)
    return [measure_image(render(HarpScene(width, height, Strings(n_strings=n_strings, angle_deg=a),
                                           lens=lens, look=Look(noise=1.0, seed=k))).image)
            for k, a in enumerate(ANGLES)]


def held_out_rms(result, model, params=None) -> float:
    """Mean line RMS of a photo's string centre lines corrected by `model`."""
    from calharp.pipeline import MeasureParams, remeasure

    lines = result.centres or result.lines
    return remeasure(replace(result, lines=lines, centres=[]), model,
                     params or MeasureParams()).summary.mean_line_rms_px


def folds(results, *, every_candidate: bool = True):
    """Per fold: (held-out index, chosen name, chosen held-out, {candidate: held-out})."""
    from calharp import calibrate
    from calharp.calibration import fit_lines
    from calharp.fit import default_candidates, fit_model

    size = (results[0].width, results[0].height)
    out = []
    for k in range(len(results)):
        train = [r for j, r in enumerate(results) if j != k]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cal = calibrate(train)
            per: dict[str, float] = {}
            if every_candidate:
                obs, _, _ = fit_lines(train)
                for c in default_candidates():
                    try:
                        m = fit_model(obs, c.options, image_size=size).model
                        per[c.name] = held_out_rms(results[k], m)
                    except ValueError:
                        per[c.name] = float("nan")
        chosen = next(c.name for c in cal.candidates if c.chosen)
        out.append((k, chosen, held_out_rms(results[k], cal.model), per, cal))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--width", type=int, default=1600)
    ap.add_argument("--height", type=int, default=1200)
    ap.add_argument("--strings", type=int, default=12)
    a = ap.parse_args(argv)
    results = render_set(a.width, a.height, a.strings)
    rows = folds(results)
    names = list(rows[0][3])
    print(f"6 harps {a.width}x{a.height}, {a.strings} strings, SNR 100, at "
          f"{', '.join(map(str, ANGLES))} deg; held-out mean line RMS of the left-out photo "
          "(centre lines, px)")
    print("| fold (held out) | " + " | ".join(names) + " | chosen | chosen's held out |")
    print("|---" * (len(names) + 3) + "|")
    for k, chosen, ho, per, _cal in rows:
        tag = f"{k} ({ANGLES[k]} deg{', unique' if ANGLES.count(ANGLES[k]) == 1 else ''})"
        print(f"| {tag} | " + " | ".join(f"{per[n]:.4f}" for n in names)
              + f" | {chosen} | {ho:.4f} |")
    worst = max(r[2] for r in rows)
    print(f"\nworst fold of the choice: {worst:.4f} px (target <= 0.01)")
    print("\ninner scores of fold 1 (45 deg held out; the choice's own cross-validation):")
    for s in rows[1][4].candidates:
        print(f"  {s.name:<13} {s.split or '-':<13} {s.held_out_mean_line_rms_px:.4f}"
              + ("  <- chosen" if s.chosen else ""))
    return 0 if np.isfinite(worst) else 1


if __name__ == "__main__":
    sys.exit(main())
