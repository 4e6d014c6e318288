"""``calharp --help`` start-up time, against a bare Python start in the same run.

Usage::

    python benchmarks/bench_help.py [--repeat 10]

Runs ``python -m calharp --help``, ``python -m calharp measure --help`` and ``python -c pass``
``--repeat`` times each in fresh subprocesses and prints the medians: the target is
``calharp --help`` < 0.3 s (it imports neither numpy nor OpenCV), and its ratio to a bare start.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def median_time(cmd: list[str], repeat: int) -> float:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, env=env, capture_output=True, check=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=10)
    a = ap.parse_args()
    bare = median_time([sys.executable, "-c", "pass"], a.repeat)
    top = median_time([sys.executable, "-m", "calharp", "--help"], a.repeat)
    sub = median_time([sys.executable, "-m", "calharp", "measure", "--help"], a.repeat)
    mods = subprocess.run([sys.executable, "-c", "import sys, calharp.cli as c; "
                           "c.build_parser(None); print('numpy' in sys.modules, "
                           "'cv2' in sys.modules)"],
                          env={**os.environ, "PYTHONPATH": str(ROOT / "src")},
                          capture_output=True, text=True).stdout.split()
    print(f"python -c pass: {bare:.3f} s")
    print(f"calharp --help: {top:.3f} s (ratio {top / bare:.2f}; target < 0.3 s)")
    print(f"calharp measure --help: {sub:.3f} s (ratio {sub / bare:.2f})")
    print(f"numpy imported by the parser: {mods[0]}, cv2: {mods[1]}")


if __name__ == "__main__":
    main()
