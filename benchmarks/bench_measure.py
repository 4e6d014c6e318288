"""Speed and memory of ``calharp measure``, as ratios to OpenCV's LSD in the same run.

Usage::

    python benchmarks/bench_measure.py [--repeat 3] [--memory] [--scaling] [--hard]

Baseline: OpenCV's LSD (``cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)``, its defaults) on
the full-resolution 8-bit photo, decoding excluded; ``calharp.measure_image`` runs on the JPEG
file, decoding included, in this one process: the two run alternately ``--repeat`` times,
and the ratio is the median of the ratios of each pair (the host's speed drifts):

- a clean 10 Mpx harp (3888 x 2592, 16 strings 7 px wide, 40 px barrel, SNR 100, JPEG q95);
- a hard 10 Mpx harp (blur 2, noise 3, vignetting 0.4, 20% back-light gradient, 400 dust
  specks, JPEG q25 re-saved at q90).

Target: ratio <= 1.0 on both. ``--memory``: peak resident memory of one measurement of a
10 Mpx and a 24 Mpx JPEG, each in a fresh process (targets 500 MB and 1.2 GB).
``--scaling``: time against pixel count (2, 8, 24 Mpx) and against the number of strings.
``--hard``: the hard synthetic photos of the tests at all four angles (3, 38, 97, 141) and the
three cases, with edges found whole and the straightness error.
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


def _paired(base, fn, repeat: int) -> tuple[float, float, float]:
    """Median times of ``base`` and ``fn`` run alternately, and the median of the ratios of
    each pair: a machine whose speed drifts (a shared host) moves both runs of a pair alike."""
    tb, tf = [], []
    for _ in range(repeat):
        for f, out in ((base, tb), (fn, tf)):
            t0 = time.perf_counter()
            f()
            out.append(time.perf_counter() - t0)
    return (statistics.median(tb), statistics.median(tf),
            statistics.median(f / b for b, f in zip(tb, tf, strict=True)))


def _photo(width: int, height: int, n_strings: int, hard: bool, seed: int = 1):
    from calharp.synth import HarpScene, Look, Strings, degrade_photo, render

    width_px = 7.0 * width / 3888
    if hard:
        look = Look(contrast=100, noise=3.0, blur=2.0, vignetting=0.4, seed=seed)
        harp = render(HarpScene(width, height,
                                Strings(n_strings=n_strings, angle_deg=5, string_width_px=width_px),
                                look=look).with_corner_shift(-40))
        img = degrade_photo(harp.image, gradient=0.2, n_dust=int(400 * width * height / 1e7),
                            jpeg_quality=25, resave_quality=90, seed=seed)
        return img, 90
    harp = render(HarpScene(width, height,
                            Strings(n_strings=n_strings, angle_deg=5, string_width_px=width_px),
                            look=Look(contrast=100, noise=1.0, seed=seed)).with_corner_shift(-40))
    return harp.image, 95


def _write_jpeg(path: Path, img, quality: int) -> None:
    cv2.imwrite(str(path), img, [cv2.IMWRITE_JPEG_QUALITY, quality])


_MEM_CHILD = r"""
import json, sys
import calharp, cv2, numpy, scipy  # imports before the baseline
from calharp import measure_image

def hwm():  # peak resident memory of this process (VmHWM; ru_maxrss counts the fork's)
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024

base = hwm()
res = measure_image(sys.argv[1])
print(json.dumps({"base_mb": base, "peak_mb": hwm(), "lines": len(res.lines)}))
"""


def speed(repeat: int) -> None:
    from calharp import measure_image

    print("| photo (3888 x 2592 JPEG) | lines | OpenCV LSD (s) | calharp measure, decoding "
          "included (s) | ratio | calharp stages (s) |")
    print("|---|---|---|---|---|---|")
    for hard in (False, True):
        img, q = _photo(3888, 2592, 16, hard)
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "harp.jpg"
            _write_jpeg(path, img, q)
            gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)
            lsd.detect(gray)
            measure_image(path)
            t_lsd, t_cal, ratio = _paired(lambda lsd=lsd, gray=gray: lsd.detect(gray),
                                          lambda path=path: measure_image(path), repeat)
            res = measure_image(path)
        stages = ", ".join(f"{k} {v:.2f}" for k, v in res.timings_s.items() if k != "total")
        print(f"| {'hard' if hard else 'clean'} | {len(res.lines)} | {t_lsd:.3f} | {t_cal:.3f} "
              f"| {ratio:.2f} | {stages} |")


def memory() -> None:
    for w, h in ((3888, 2592), (6000, 4000)):
        img, q = _photo(w, h, 16, True)
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "harp.jpg"
            _write_jpeg(path, img, q)
            del img
            out = subprocess.run([sys.executable, "-c", _MEM_CHILD, str(path)],
                                 capture_output=True, text=True, check=True).stdout
        m = json.loads(out.strip().splitlines()[-1])
        print(f"{w}x{h} ({w * h / 1e6:.0f} Mpx) hard JPEG, {m['lines']} lines: peak RSS "
              f"{m['peak_mb']:.0f} MB ({m['peak_mb'] - m['base_mb']:.0f} MB above the "
              "process after its imports)")


def scaling(repeat: int) -> None:
    from calharp import measure_image

    print("| photo | strings | Mpx | OpenCV LSD (s) | calharp (s) | ratio |")
    print("|---|---|---|---|---|---|")
    rows = [(1732, 1155, 16), (3464, 2309, 16), (6000, 4000, 16), (3464, 2309, 8),
            (3464, 2309, 32)]
    for w, h, n in rows:
        img, q = _photo(w, h, n, True)
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "harp.jpg"
            _write_jpeg(path, img, q)
            gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)
            measure_image(path)
            t_lsd, t_cal, ratio = _paired(lambda lsd=lsd, gray=gray: lsd.detect(gray),
                                          lambda path=path: measure_image(path), repeat)
        print(f"| hard JPEG {w}x{h} | {n} | {w * h / 1e6:.1f} | {t_lsd:.3f} | {t_cal:.3f} | "
              f"{ratio:.2f} |")


def hard_cases() -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_hard import CASES, hard_photo, score

    from calharp import measure_image

    print("| case | angle | edges >= half the frame | found whole (one line, >= 90%) | "
          "long lines off-string | mean abs(measured - true) px |")
    print("|---|---|---|---|---|---|")
    for case in CASES:
        for angle in (3, 38, 97, 141):
            harp, image = hard_photo(case, angle, seed=angle)
            need, whole, off, err = score(harp, measure_image(image))
            print(f"| {case} | {angle} | {need} | {whole} | {off} | {err:.4f} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5, help="runs per timing (default: 5)")
    ap.add_argument("--memory", action="store_true", help="peak memory at 10 and 24 Mpx")
    ap.add_argument("--scaling", action="store_true", help="time vs pixels and strings")
    ap.add_argument("--hard", action="store_true", help="the hard synthetic photos, all angles")
    a = ap.parse_args(argv)
    speed(a.repeat)
    if a.memory:
        memory()
    if a.scaling:
        scaling(a.repeat)
    if a.hard:
        hard_cases()
    return 0


if __name__ == "__main__":
    sys.exit(main())
