"""Time of ``calharp calibrate`` on 4 photos of 8 Mpx, as a ratio to ``measure`` on the same photos.

Usage::

    python benchmarks/bench_calibrate.py [--repeat 3]

Renders four 3504 x 2336 synthetic harps (20 strings, 0/45/90/135 degrees, a barrel lens moving
the corners by 40 px, SNR 100) as PNG files, then times in this one process (median of
``--repeat``):

- measuring the 4 photos (``calharp measure``, the baseline);
- ``calharp calibrate`` on them with cross-validation off (``--validate 0``): measurement, fit
  (poly, degree chosen by BIC up to 11), model file and report;
- the same with the default leave-one-out cross-validation (4 more fits).

It prints the times, the ratios to the baseline (target <= 1.3 for the calibration itself; the
reference program's fit takes 4.5 times one measurement), and the fit's figures.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2


def _median(fn, repeat: int) -> float:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3, help="runs per timing (default: 3)")
    a = ap.parse_args(argv)

    from calharp import measure_image
    from calharp.cli import main as cli
    from calharp.synth import RadialLens, render_harp

    w, h = 3504, 2336
    lens = RadialLens.for_corner_shift(w, h, -40)
    with tempfile.TemporaryDirectory() as d:
        paths = []
        for k, angle in enumerate((0, 45, 90, 135)):
            p = Path(d) / f"harp{angle:03d}.png"
            cv2.imwrite(str(p), render_harp(w, h, n_strings=20, angle_deg=angle, lens=lens,
                                            noise=1.0, seed=k).image)
            paths.append(str(p))
        model = str(Path(d) / "model.json")

        def run_measure():
            for p in paths:
                measure_image(p)

        def run_calibrate(*extra):
            with contextlib.redirect_stdout(io.StringIO()) as out, \
                    contextlib.redirect_stderr(io.StringIO()):
                assert cli(["calibrate", *paths, "-o", model, *extra]) == 0
            return out.getvalue()

        run_measure()  # warm-up
        t_meas = _median(run_measure, a.repeat)
        t_cal = _median(lambda: run_calibrate("--validate", "0"), a.repeat)
        t_loo = _median(run_calibrate, a.repeat)
        report = run_calibrate()
    print("4 synthetic harps of 3504x2336 (8 Mpx), 0/45/90/135 degrees, median of "
          f"{a.repeat}")
    print("| what | time (s) | ratio to measure |")
    print("|---|---|---|")
    print(f"| measure the 4 photos (baseline) | {t_meas:.2f} | 1.00 |")
    print(f"| calibrate --validate 0 (measure + fit) | {t_cal:.2f} | {t_cal / t_meas:.2f} |")
    print(f"| calibrate, default leave-one-out validation | {t_loo:.2f} | {t_loo / t_meas:.2f} |")
    print()
    print(report.strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
