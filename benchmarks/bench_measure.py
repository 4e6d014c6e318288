"""Speed and memory of ``calharp measure``, as ratios to OpenCV's LSD alone in the same run.

Usage::

    python benchmarks/bench_measure.py [--repeat 5] [--memory]

Renders an 8 Mpx synthetic harp (3504 x 2336, 40 px barrel, SNR 100), then times, median of
``--repeat`` runs each, in this one process:

- OpenCV's LSD alone (``cv2.createLineSegmentDetector()`` with its defaults) on the 8-bit image;
- ``calharp.measure_image`` on the same array (edges, LSD support, lines, smoothing, figures);
- the same from the PNG file on disk (decoding included), as ``calharp measure`` runs it.

It prints each time and the ratio to LSD (target <= 1.5). With ``--memory`` it also measures
the peak resident memory of one ``measure_image`` of a 24 Mpx harp PNG (6000 x 4000) in a fresh
subprocess (rendered by another one), and how much of it the measurement added to the process
after its imports (target <= 1.5 GB).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2


def _median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


_RENDER_CHILD = r"""
import sys, cv2
from calharp.synth import render_harp
harp = render_harp(6000, 4000, n_strings=24, corner_shift_px=-60, noise=1.0, seed=1)
cv2.imwrite(sys.argv[1], harp.image)
"""

_MEM_CHILD = r"""
import json, resource, sys
import calharp, cv2, numpy, scipy, matplotlib  # imports before the baseline
from calharp import measure_image
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
res = measure_image(sys.argv[1])
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"base_mb": base / 1024, "peak_mb": peak / 1024, "lines": len(res.lines)}))
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5, help="runs per timing (default: 5)")
    ap.add_argument("--memory", action="store_true", help="also measure peak memory on 24 Mpx")
    a = ap.parse_args(argv)

    from calharp import measure_image
    from calharp.synth import render_harp

    harp = render_harp(3504, 2336, n_strings=20, corner_shift_px=-40, contrast=100, noise=1.0,
                       seed=1)
    img = harp.image
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "harp8mpx.png"
        cv2.imwrite(str(path), img)
        lsd = cv2.createLineSegmentDetector()
        lsd.detect(img)  # warm-up
        measure_image(img)
        t_lsd = _median_time(lambda: lsd.detect(img), a.repeat)
        t_arr = _median_time(lambda: measure_image(img), a.repeat)
        t_file = _median_time(lambda: measure_image(path), a.repeat)
        res = measure_image(img)
    print(f"8 Mpx synthetic harp 3504x2336, {len(res.lines)} lines, median of {a.repeat}")
    print("| what | time (s) | ratio to OpenCV LSD |")
    print("|---|---|---|")
    print(f"| OpenCV LSD alone (defaults) | {t_lsd:.3f} | 1.00 |")
    print(f"| calharp measure_image (array) | {t_arr:.3f} | {t_arr / t_lsd:.2f} |")
    print(f"| calharp measure_image (PNG file, decoding included) | {t_file:.3f} | "
          f"{t_file / t_lsd:.2f} |")
    stages = res.timings_s
    print("stages (s): " + ", ".join(f"{k} {v:.3f}" for k, v in stages.items()))
    if a.memory:
        with tempfile.TemporaryDirectory() as d:
            big = str(Path(d) / "harp24mpx.png")
            subprocess.run([sys.executable, "-c", _RENDER_CHILD, big], check=True)
            out = subprocess.run([sys.executable, "-c", _MEM_CHILD, big], capture_output=True,
                                 text=True, check=True).stdout
        m = json.loads(out.strip().splitlines()[-1])
        print(f"24 Mpx PNG (6000x4000, {m['lines']} lines) measured in a fresh process: peak "
              f"RSS {m['peak_mb']:.0f} MB, {m['peak_mb'] - m['base_mb']:.0f} MB above the "
              "process after its imports (target 1500 MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
