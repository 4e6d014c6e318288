"""``calharp measure`` as a user runs it: a fresh process each time, against a fresh process that
only decodes the photo and runs OpenCV's LSD on it.

Usage::

    python benchmarks/bench_process.py [--repeat 7] [--photos real10,thin2,real2,syn8,icon]
                                       [--no-plot] [--no-memory] [--points FILE]

Each photo is measured by ``python -m calharp measure PHOTO`` (start-up, imports, reading, the
table on stdout: everything a user waits for) and, alternately, by the baseline process
``python -c "import cv2; g = cv2.imread(PHOTO, cv2.IMREAD_GRAYSCALE);
cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD).detect(g)"``. The two run ``--repeat`` times
in turn after one warm-up each, and the ratio is the median of the ratios of each pair (the
machine is shared: its load moves both runs of a pair alike). The CPU time of each child (user
+ system, all its threads, from ``wait4``) is compared the same way: on a saturated machine it
says more than the wall time (a second thread gains nothing there). On a free machine it
flatters the small photos: the baseline's numpy starts OpenBLAS's threads, whose worker
spin-waits (~0.1 s of CPU on the other core, no wall time), while ``calharp measure`` runs one
BLAS thread; read the wall ratio there (docs/benchmarks.md). The photos:

- ``real10``: the bundled real harp photo (``src/calharp/data/harp_test.png``, the PJLab photo of
  ../shared/data, 1920 x 1200) upscaled bicubically to 4000 x 2500 and saved as a JPEG (q95):
  10 Mpx, strong barrel distortion, vignetting;
- ``thin2``: a synthetic 1761 x 1174 PGM, 14 strings 2.5 px wide, blur 0.5, 20 px barrel
  (as ``calharp synth --string-width 2.5 --blur 0.5 --corner-shift -20``);
- ``real2``: the bundled real photo as it is (1920 x 1200 PNG, 2.3 Mpx);
- ``syn8``: a synthetic 3504 x 2336 PNG, 20 strings 4 px wide, 30 px barrel;
- ``icon``: a synthetic 320 x 240 PNG (4 strings); its baseline is ``python -c "import cv2"``.

Targets: real10 <= 1.0 (goal 0.5), thin2 <= 1.5, syn8 <= 1.0. Then (unless ``--no-plot``)
``measure --plot DIR`` against ``measure`` on real10, alternated the same way (target <= 2.0);
the import of the measurement path after numpy and cv2 in a fresh process (target <= 0.15 s);
and (unless ``--no-memory``) the peak resident memory of ``calharp measure`` on real10 (target
<= 300 MB). The load average is printed before and after each row.

The children compile calharp's sources once into a bytecode cache of their own (in the
temporary folder), as an installed package has them; ``--no-bytecode-cache`` keeps the caller's
environment (with ``PYTHONDONTWRITEBYTECODE`` every process compiles calharp again, about 0.1 s).

``--src DIR`` runs the calharp of another source tree (``git archive`` of an older commit).
``--points FILE``: the lines and points every photo's ``calharp measure --json --raw-points``
gives are compared with those in FILE (written when FILE does not exist): run it once with the
code before a change and once after, to check that a change of speed changed no result.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BUNDLED = ROOT / "src" / "calharp" / "data" / "harp_test.png"

LSD_CHILD = ("import sys, cv2; g = cv2.imread(sys.argv[1], cv2.IMREAD_GRAYSCALE); "
             "cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD).detect(g)")
IMPORT_CHILD = r"""
import time
import numpy, cv2
t0, c0 = time.perf_counter(), time.process_time()
from calharp.cli import build_parser
build_parser("measure")
import calharp.cli.measure, calharp.cli.options, calharp.batch, calharp.parallel
print(time.perf_counter() - t0, time.process_time() - c0)
"""
TARGETS = {"real10": 1.0, "thin2": 1.5, "syn8": 1.0}


def make_photos(folder: Path, names: list[str]) -> dict[str, Path]:
    """The benchmark photos, written into ``folder``."""
    sys.path.insert(0, str(ROOT / "src"))
    from calharp.synth import HarpScene, Look, Strings, render

    out: dict[str, Path] = {}
    if "real10" in names:
        img = cv2.imread(str(BUNDLED), cv2.IMREAD_COLOR)
        big = cv2.resize(img, (4000, 2500), interpolation=cv2.INTER_CUBIC)
        out["real10"] = folder / "real10.jpg"
        cv2.imwrite(str(out["real10"]), big, [cv2.IMWRITE_JPEG_QUALITY, 95])
    if "thin2" in names:
        h = render(HarpScene(1761, 1174, Strings(n_strings=14, string_width_px=2.5),
                             look=Look(noise=1.0, blur=0.5, seed=3)).with_corner_shift(-20))
        out["thin2"] = folder / "thin2.pgm"
        cv2.imwrite(str(out["thin2"]), np.clip(np.round(h.image), 0, 255).astype(np.uint8))
    if "real2" in names:
        out["real2"] = BUNDLED
    if "syn8" in names:
        h = render(HarpScene(3504, 2336, Strings(n_strings=20),
                             look=Look(noise=1.0, seed=4)).with_corner_shift(-30))
        out["syn8"] = folder / "syn8.png"
        cv2.imwrite(str(out["syn8"]), np.clip(np.round(h.image), 0, 255).astype(np.uint8))
    if "icon" in names:
        h = render(HarpScene(320, 240, Strings(n_strings=4, string_width_px=3.0),
                             look=Look(noise=1.0, seed=5)))
        out["icon"] = folder / "icon.png"
        cv2.imwrite(str(out["icon"]), np.clip(np.round(h.image), 0, 255).astype(np.uint8))
    return out


def child_env(cache: Path | None, src: Path) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(src)}
    if cache is not None:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(cache)
    return env


def timed(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """Wall time and CPU time (user + system, all its threads) of one child process."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         text=True)
    err = p.stderr.read() if p.stderr else ""
    _, status, usage = os.wait4(p.pid, 0)
    dt = time.perf_counter() - t0
    p.returncode = code = os.waitstatus_to_exitcode(status)
    if code not in (0, 1):
        raise SystemExit(f"{' '.join(cmd[:4])}... failed ({code}): {err.strip()}")
    return dt, usage.ru_utime + usage.ru_stime


def paired(base: list[str], cmd: list[str], env: dict[str, str], repeat: int
           ) -> tuple[float, float, float, float, float, float]:
    """Median wall times of ``base`` and ``cmd`` run alternately (one warm-up each), the
    median of the pairs' wall-time ratios, their smallest and largest, and the median of the
    pairs' CPU-time ratios."""
    timed(base, env)
    timed(cmd, env)
    tb, tc, cb, cc = [], [], [], []
    for _ in range(repeat):
        w, c = timed(base, env)
        tb.append(w)
        cb.append(c)
        w, c = timed(cmd, env)
        tc.append(w)
        cc.append(c)
    ratios = [c / b for b, c in zip(tb, tc, strict=True)]
    cpu = statistics.median(c / b for b, c in zip(cb, cc, strict=True))
    return (statistics.median(tb), statistics.median(tc), statistics.median(ratios),
            min(ratios), max(ratios), cpu)


def load() -> str:
    return "/".join(f"{v:.1f}" for v in os.getloadavg())


MEM_CHILD = r"""
import atexit, runpy, sys
def hwm():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            sys.__stderr__.write(f"VmHWM {line.split()[1]}\n")
atexit.register(hwm)
sys.argv = ["calharp", *sys.argv[1:]]
runpy.run_module("calharp", run_name="__main__", alter_sys=True)
"""


def peak_mb(args: list[str], env: dict[str, str]) -> float:
    """Peak resident memory of ``calharp ARGS`` in a child process: its own VmHWM, read at
    its exit (``wait4``'s ru_maxrss would count this process's memory too: a child started
    by vfork records its parent's high-water mark when it calls exec)."""
    r = subprocess.run([sys.executable, "-c", MEM_CHILD, *args], env=env, capture_output=True,
                       text=True)
    kb = [int(x.split()[1]) for x in r.stderr.splitlines() if x.startswith("VmHWM ")]
    if not kb:
        raise SystemExit(f"no memory figure from calharp {' '.join(args[:2])}: {r.stderr}")
    return kb[-1] / 1024.0


def lines_of(cmd: list[str], photo: Path, env: dict[str, str], folder: Path) -> dict:
    out = folder / f"{photo.stem}_points.json"
    subprocess.run([*cmd, str(photo), "--json", str(out), "--raw-points", "-q"], env=env,
                   check=False, capture_output=True)
    im = json.loads(out.read_text())["images"][0]
    return {"lines": [(ln.get("string"), ln["polarity"], ln["rms_px"], ln["raw_points"])
                      for ln in im.get("lines", [])],
            "error": im.get("error")}


def compare_points(new: dict, ref: dict) -> str:
    if set(new) != set(ref):
        return f"different photos ({sorted(ref)} in the file)"
    bad = []
    for k in ref:
        a, b = ref[k], new[k]
        if a["error"] != b["error"] or len(a["lines"]) != len(b["lines"]):
            bad.append(f"{k}: {len(a['lines'])} lines -> {len(b['lines'])}")
            continue
        worst = 0.0
        for la, lb in zip(a["lines"], b["lines"], strict=True):
            pa, pb = np.asarray(la[3], float), np.asarray(lb[3], float)
            if list(la[:2]) != list(lb[:2]) or pa.shape != pb.shape:
                worst = np.inf
                break
            worst = max(worst, float(np.max(np.abs(pa - pb), initial=0.0)),
                        abs(la[2] - lb[2]))
        if worst > 0:
            bad.append(f"{k}: largest change {worst:.3g} px")
    return "the same lines and points on every photo" if not bad else "; ".join(bad)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=7, help="alternated pairs (default: 7)")
    ap.add_argument("--photos", default="real10,thin2,real2,syn8,icon",
                    help="which photos (default: all)")
    ap.add_argument("--no-plot", action="store_true", help="skip --plot against measuring")
    ap.add_argument("--no-memory", action="store_true", help="skip the peak memory")
    ap.add_argument("--no-bytecode-cache", action="store_true",
                    help="children as the caller's environment says (see above)")
    ap.add_argument("--src", type=Path, default=ROOT / "src",
                    help="the calharp sources the children run (default: this checkout's; "
                         "an export of an older commit, to compare)")
    ap.add_argument("--points", metavar="FILE",
                    help="compare every photo's lines and points with FILE (write it if absent)")
    a = ap.parse_args(argv)
    names = [n for n in a.photos.split(",") if n]
    calharp = [sys.executable, "-m", "calharp", "measure"]
    print(f"load average at the start {load()}; {os.cpu_count()} CPUs; {a.repeat} pairs")
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        env = child_env(None if a.no_bytecode_cache else folder / "pycache", a.src)
        photos = make_photos(folder, names)
        print("\n| photo | size | baseline process (s) | calharp measure (s) | ratio, median "
              "of pairs (min-max) | CPU-time ratio | target | load before/after |")
        print("|---|---|---|---|---|---|---|---|")
        for name, photo in photos.items():
            before = load()
            base = ([sys.executable, "-c", "import cv2"] if name == "icon"
                    else [sys.executable, "-c", LSD_CHILD, str(photo)])
            tb, tc, r, lo, hi, cpu = paired(base, [*calharp, str(photo)], env, a.repeat)
            h, w = cv2.imread(str(photo), cv2.IMREAD_GRAYSCALE).shape
            what = "import cv2" if name == "icon" else "decode + LSD"
            target = TARGETS.get(name)
            print(f"| {name} | {w}x{h} | {tb:.3f} ({what}) | {tc:.3f} | {r:.2f} "
                  f"({lo:.2f}-{hi:.2f}) | {cpu:.2f} | {'<= ' + str(target) if target else '-'} | "
                  f"{before} / {load()} |")
        if not a.no_plot and "real10" in photos:
            before = load()
            plots = folder / "plots"
            tb, tc, r, lo, hi, cpu = paired([*calharp, str(photos["real10"])],
                                       [*calharp, str(photos["real10"]), "--plot", str(plots)],
                                       env, a.repeat)
            print(f"\n`measure --plot` against `measure` on real10: {tc:.3f} s against "
                  f"{tb:.3f} s, ratio {r:.2f} ({lo:.2f}-{hi:.2f}; target <= 2.0), CPU-time "
                  f"ratio {cpu:.2f}; load "
                  f"{before} / {load()}")
        imports, cpus = [], []
        for _ in range(a.repeat):
            out = subprocess.run([sys.executable, "-c", IMPORT_CHILD], env=env,
                                 capture_output=True, text=True, check=True).stdout
            wall, cpu = out.strip().splitlines()[-1].split()
            imports.append(float(wall))
            cpus.append(float(cpu))
        print(f"\nimport of the measurement path after numpy and cv2: median "
              f"{statistics.median(imports):.3f} s (min {min(imports):.3f}; CPU "
              f"{statistics.median(cpus):.3f} s; target <= 0.15)")
        if not a.no_memory and "real10" in photos:
            mb = peak_mb(["measure", str(photos["real10"])], env)
            print(f"peak resident memory of `calharp measure` on real10: {mb:.0f} MB "
                  "(target <= 300)")
        if a.points:
            got = {k: lines_of(calharp, p, env, folder) for k, p in photos.items()}
            ref_path = Path(a.points)
            if ref_path.exists():
                print(f"\npoints against {ref_path}: "
                      f"{compare_points(got, json.loads(ref_path.read_text()))}")
            else:
                ref_path.write_text(json.dumps(got))
                print(f"\npoints written to {ref_path}")
    print(f"\nload average at the end {load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
