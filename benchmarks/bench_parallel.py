"""Parallel batches: ``calharp measure --jobs 2`` against ``--jobs 1`` on 40 small photos.

Usage::

    python benchmarks/bench_parallel.py [--photos 40] [--size 800x600] [--jobs 2]

Renders ``--photos`` synthetic harps (800 x 600, 6 strings, barrel, SNR 100) into a temporary
folder, then runs ``calharp measure FOLDER --json ... -q`` in fresh subprocesses with
``--jobs 1`` and ``--jobs N`` (process start-up and imports included, as a user runs it), checks
that the two JSON files are identical, and prints both wall times and their ratio (target
<= 0.6 with 2 jobs on 2 cores). It also prints the machine's load average before and after
(on a shared machine the wall ratio only means something when the cores were free) and the CPU
time each run used (children of the command only: workers started by a fork server are not
counted, so the ``--jobs N`` figure is a lower bound).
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

ROOT = Path(__file__).resolve().parents[1]


def write_photos(folder: Path, n: int, w: int, h: int) -> None:
    sys.path.insert(0, str(ROOT / "src"))
    from calharp.synth import HarpScene, Look, Strings, render

    for i in range(n):
        img = render(HarpScene(w, h, Strings(n_strings=6, angle_deg=(i * 37) % 180),
                               look=Look(noise=1.0, seed=i)).with_corner_shift(-8)).image
        cv2.imwrite(str(folder / f"harp{i:03d}.png"), img)


def run(folder: Path, out: Path, jobs: int) -> tuple[float, float]:
    """Wall time and CPU time (user + system, of the command and its workers)."""
    import resource

    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "calharp", "measure", str(folder), "--json",
                        str(out), "-q", "--jobs", str(jobs)], env=env, capture_output=True,
                       text=True)
    dt = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise SystemExit(f"measure --jobs {jobs} failed: {r.stderr}")
    return dt, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photos", type=int, default=40)
    ap.add_argument("--size", default="800x600")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    w, h = (int(v) for v in a.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / "photos"
        d.mkdir()
        write_photos(d, a.photos, w, h)
        load0 = os.getloadavg()
        t1, c1 = run(d, Path(tmp) / "j1.json", 1)
        tn, cn = run(d, Path(tmp) / "jn.json", a.jobs)
        load1 = os.getloadavg()
        same = (Path(tmp) / "j1.json").read_bytes() == (Path(tmp) / "jn.json").read_bytes()
    print(f"{a.photos} photos {w}x{h}, {os.cpu_count()} CPUs; load average before "
          f"{load0[0]:.2f}, after {load1[0]:.2f}")
    print(f"--jobs 1: {t1:.2f} s   --jobs {a.jobs}: {tn:.2f} s   ratio {tn / t1:.3f} "
          f"(target <= 0.6)   identical JSON: {same}")
    # on a loaded machine the wall ratio says little; the CPU time says what the workers cost
    print(f"CPU time: --jobs 1 {c1:.2f} s, --jobs {a.jobs} {cn:.2f} s (ratio {cn / c1:.3f})")


if __name__ == "__main__":
    main()
