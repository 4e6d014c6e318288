"""Held-out error of the default choice on every real set of ``../shared/data``, without and with
the composite candidate (a physical model + a regularised polynomial residual).

Usage::

    python benchmarks/bench_real_sets.py [--data ../shared/data]

The sets (one camera and image size each; see the data's README): the discorpy line grid and
the GoPro Hero8 line grid (one photo each: held out by alternate lines), the bundled harp photo
(one orientation), the 8 chessboards of the same wide-angle camera as the harp photo (lines of
the squares' edges in several orientations), those 8 with the harp photo, and OpenCV's left and
right chessboards (640 x 480). Each set is measured once; then ``calibrate`` (the default
choice, ``--max-uncertainty 5``) runs on the measurements twice in this process: with
``choose_model(residual=False)`` (the candidates as before the composite) and with the
composite (``residual=True``, the default of ``calibrate``). The composite is scored only
where the set is held out by orientations, and chosen only where it predicts them better than
every other candidate beyond the noise. Printed: per set and run, the chosen candidate, its
split and its held-out mean line RMS (the predicted error on a new photo), and the
composite's own held-out figure when scored.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path


def _sets(data: Path) -> dict[str, list[Path]]:
    pj = data / "harp_pjlab_sensorscalibration"
    cv = data / "opencv_samples_data"
    boards = sorted((pj / "chessboards").glob("*.png"))
    return {
        "discorpy line grid": [data / "discorpy" / "line_pattern_01.jpg"],
        "GoPro8 line grid": [data / "discorpy" / "GoPro8_line_pattern_2000x1500_fig1.jpg"],
        "pjlab harp (1 orientation)": [pj / "harp_test.png"],
        "pjlab 8 chessboards": boards,
        "pjlab 8 chessboards + harp": [*boards, pj / "harp_test.png"],
        "opencv left01-14": sorted(cv.glob("left[0-9]*.jpg")),
        "opencv right01-14": sorted(cv.glob("right[0-9]*.jpg")),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared"
                                          / "data"), help="the shared data folder")
    a = ap.parse_args(argv)
    import calharp.fit as fit_pkg
    from calharp import calibrate, measure
    from calharp.io import InputError

    choose = fit_pkg.choose_model
    print("| set | photos | composite | chosen | split | held-out mean line RMS (px) | "
          "composite's held-out (px) | CPU (s) |")
    print("|---|---|---|---|---|---|---|---|")
    measured = {}
    for name, paths in _sets(Path(a.data)).items():
        paths = [p for p in paths if p.exists()]
        if not paths:
            print(f"| {name} | missing | | | | | | |")
            continue
        res = measure([str(p) for p in paths])
        measured[name] = [r for r in res.images if r.error is None]
    for name, ok in measured.items():
        for with_residual in (False, True):
            def patched(*args, residual=False, _w=with_residual, **kw):
                return choose(*args, residual=_w and residual, **kw)

            fit_pkg.choose_model = patched
            c0 = time.process_time()
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    cal = calibrate(ok, max_uncertainty_px=5.0, allow_single_orientation=True)
            except InputError as exc:
                print(f"| {name} | {len(ok)} | {'with' if with_residual else 'without'} | "
                      f"refused: {exc} | | | | |")
                continue
            finally:
                fit_pkg.choose_model = choose
            cpu = time.process_time() - c0
            chosen = next(c for c in cal.candidates if c.chosen)
            comp = next((c for c in cal.candidates if " + poly " in c.name), None)
            ho = chosen.held_out_mean_line_rms_px
            cho = "-" if comp is None else f"{comp.held_out_mean_line_rms_px:.4f} ({comp.name})"
            print(f"| {name} | {len(ok)} | {'with' if with_residual else 'without'} | "
                  f"{chosen.name} | {chosen.split or '-'} | {ho:.4f} | {cho} | {cpu:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
