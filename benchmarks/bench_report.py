"""Size and time of ``calharp report``, as a ratio to ``calharp measure`` on the same photos.

Usage::

    python benchmarks/bench_report.py [--repeat 3] [--photos 10] [--size 1600x1200]

Sets of photos:

- ``synthetic``: ``--photos`` synthetic harps (12 strings, 0/45/90/135 degrees in turn, a barrel
  lens moving the corners by 20 px, SNR 100), PNG files of ``--size``;
- ``synthetic + model``: the same with the model ``calharp calibrate`` fitted to them (the fit is
  not timed): the report corrects the lines, draws the field and its uncertainty; the baseline is
  then ``calharp measure --model``;
- ``real``: the bundled harp photo and, when the shared data is there ($CALHARP_SHARED/data,
  else ../shared/data beside the checkout), the discorpy line grids.

Each command runs in a fresh process (``python -m calharp ...``: start-up, imports and reading
the photos included, as a user sees it), the two commands alternating; the best of ``--repeat``
runs is kept. It prints the times, the ratio report / measure (target <= 1.3) and the page's
size per photo (target: a 10-photo report of a few MB).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _shared() -> Path | None:
    c = (Path(os.environ["CALHARP_SHARED"]) / "data" if os.environ.get("CALHARP_SHARED")
         else ROOT.parent / "shared" / "data")
    return c if c.is_dir() else None


def _run(args: list[str]) -> float:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "calharp", *args], env=env,
                       capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if r.returncode not in (0, 1):
        raise SystemExit(f"calharp {' '.join(args[:1])} failed: {r.stderr.strip()}")
    return dt


def _bench(name: str, paths: list[str], out: Path, repeat: int, model: str | None) -> None:
    extra = ["--model", model] if model else []
    tm, tr = [], []
    for _ in range(repeat):
        tm.append(_run(["measure", *paths, *extra, "-q"]))
        tr.append(_run(["report", *paths, *extra, "-o", str(out)]))
    size = out.stat().st_size
    m, r = min(tm), min(tr)
    print(f"{name:<22} {len(paths):>6} {m:>10.2f} {r:>10.2f} {r / m:>7.2f} "
          f"{size / len(paths) / 1e3:>12.0f} {size / 1e6:>9.2f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3, help="runs per timing (default: 3)")
    ap.add_argument("--photos", type=int, default=10, help="synthetic photos (default: 10)")
    ap.add_argument("--size", default="1600x1200", help="synthetic photo size (default: "
                    "1600x1200)")
    ap.add_argument("--sets", default="synthetic,model,real",
                    help="which sets to run (default: synthetic,model,real)")
    a = ap.parse_args(argv)
    sets = set(a.sets.split(","))
    w, h = (int(v) for v in a.size.lower().split("x"))

    sys.path.insert(0, str(ROOT / "src"))
    from calharp.synth import HarpScene, Look, RadialLens, Strings, render

    lens = RadialLens.for_corner_shift(w, h, -20)
    print(f"{'set':<22} {'photos':>6} {'measure s':>10} {'report s':>10} {'ratio':>7} "
          f"{'kB per photo':>12} {'page MB':>9}")
    with tempfile.TemporaryDirectory() as d:
        paths = []
        for k in range(a.photos):
            angle = (0, 45, 90, 135)[k % 4] + 3 * (k // 4)
            p = Path(d) / f"harp{k:02d}_{angle:03d}.png"
            img = render(HarpScene(w, h, Strings(n_strings=12, angle_deg=angle), lens=lens,
                                   look=Look(noise=1.0, seed=k))).image
            cv2.imwrite(str(p), np.clip(np.round(img), 0, 255).astype(np.uint8))
            paths.append(str(p))
        out = Path(d) / "report.html"
        if "synthetic" in sets:
            _bench("synthetic", paths, out, a.repeat, None)
        if "model" in sets:
            model = Path(d) / "model.json"
            _run(["calibrate", *paths, "-o", str(model), "--validate", "0"])
            _bench("synthetic + model", paths, out, a.repeat, str(model))
        real = [str(ROOT / "src" / "calharp" / "data" / "harp_test.png")]
        sh = _shared()
        if sh is not None:
            real += [str(sh / "discorpy" / n) for n in ("line_pattern_01.jpg",
                                                        "GoPro8_line_pattern_2000x1500_fig1.jpg")
                     if (sh / "discorpy" / n).is_file()]
        if "real" in sets:
            _bench("real", real, out, a.repeat, None)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
