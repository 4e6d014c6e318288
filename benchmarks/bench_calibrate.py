"""Time of ``calharp calibrate`` as a ratio to ``measure`` on the same photos (one run).

Usage::

    python benchmarks/bench_calibrate.py [--repeat 3] [--data ../shared/data]

Renders four 3504 x 2336 synthetic harps (20 strings, 0/45/90/135 degrees, a barrel lens moving
the corners by 40 px, SNR 100) as PNG files, then times in this one process:

- measuring the 4 photos (``calharp measure``, the baseline);
- ``calharp calibrate`` on them with cross-validation off (``--validate 0``): measurement, fit
  (poly, degree chosen by BIC up to 11), model file and report;
- the same with the default validation, which chooses the model by prediction (every
  candidate fitted without each orientation, or each alternate half of the lines).

Then the same three on the discorpy line grid (``discorpy/line_pattern_01.jpg`` of the shared
data, one photo with lines of two directions; skipped when absent).

Every figure is the best (smallest) of ``--repeat`` runs, wall and CPU separately: on a machine
shared with other jobs the smallest is the one least disturbed by them.

``--process``: as a user runs them instead, each command a fresh process (start-up, imports,
reading, the report on stdout): ``python -m calharp measure PHOTOS`` and ``python -m calharp
calibrate PHOTOS -o model.json`` run alternately, ``--repeat`` pairs after one warm-up each; the
ratio is the median of the pairs' ratios (the machine's load moves both runs of a pair alike),
for the wall time and for the CPU time of each child (user + system, all its threads and the
worker processes it waited for, from ``wait4``). ``--against DIR`` (with ``--process``) also
runs the calharp of another source tree (``git archive`` of an older commit) in the same
alternation, measure and calibrate of each tree in turn, so that an A/B comparison sees the
same load. The load average is printed before and after each set.

It prints the wall and CPU times (the CPU time of this process is the steadier figure on a
loaded machine), the ratios to the baseline (targets: <= 1.3 on the harps and <= 1.5 on the
line grid; the reference program's fit takes 4.5 times one measurement), and the reports.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2


def _best(fn, repeat: int) -> tuple[float, float]:
    """Smallest wall time and smallest CPU time of this process (all its threads) over `repeat`.

    On a shared, loaded machine the CPU time is the steadier figure: the wall time also counts
    the time the process waited for a core.
    """
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


def _run_cli(args: list[str]) -> str:
    from calharp.cli import main as cli

    with contextlib.redirect_stdout(io.StringIO()) as out, \
            contextlib.redirect_stderr(io.StringIO()):
        rc = cli(args)
    assert rc == 0, rc
    return out.getvalue()


def _table(title: str, paths: list[str], model: str, repeat: int) -> tuple[list[str], str]:
    from calharp import measure_image

    def run_measure():
        for p in paths:
            measure_image(p)

    run_measure()  # warm-up
    m_wall, m_cpu = _best(run_measure, repeat)
    c_wall, c_cpu = _best(lambda: _run_cli(["calibrate", *paths, "-o", model, "--validate",
                                              "0"]), repeat)
    d_wall, d_cpu = _best(lambda: _run_cli(["calibrate", *paths, "-o", model]), repeat)
    report = _run_cli(["calibrate", *paths, "-o", model])
    rows = [f"{title}, best of {repeat}",
            "| what | wall (s) | ratio to measure | CPU (s) | CPU ratio to measure |",
            "|---|---|---|---|---|",
            f"| measure (baseline) | {m_wall:.2f} | 1.00 | {m_cpu:.2f} | 1.00 |",
            f"| calibrate --validate 0 (measure + fit) | {c_wall:.2f} | {c_wall / m_wall:.2f} | "
            f"{c_cpu:.2f} | {c_cpu / m_cpu:.2f} |",
            f"| calibrate, default (model chosen by prediction) | {d_wall:.2f} | "
            f"{d_wall / m_wall:.2f} | {d_cpu:.2f} | {d_cpu / m_cpu:.2f} |"]
    return rows, report


def _process_table(title: str, paths: list[str], model: str, repeat: int,
                   trees: dict[str, Path], cache: Path) -> list[str]:
    """Fresh ``calharp measure`` against fresh ``calharp calibrate`` processes, alternated,
    for every source tree of `trees` in turn (see the module notes)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_process import child_env, load, timed

    envs = {name: child_env(cache / f"tree{k}", src) for k, (name, src) in enumerate(trees.items())}
    cmds = {"measure": [sys.executable, "-m", "calharp", "measure", *paths],
            "calibrate": [sys.executable, "-m", "calharp", "calibrate", *paths, "-o", model]}
    before = load()
    for env in envs.values():  # warm-up (and the bytecode caches)
        for cmd in cmds.values():
            timed(cmd, env)
    times: dict[tuple[str, str], list[tuple[float, float]]] = {
        (t, c): [] for t in trees for c in cmds}
    for _ in range(repeat):
        for t, env in envs.items():
            for c, cmd in cmds.items():
                times[t, c].append(timed(cmd, env))
    rows = [f"{title}: fresh processes, {repeat} alternated pairs, load {before} / {load()}",
            "| tree | measure wall (s) | calibrate wall (s) | wall ratio, median of pairs "
            "(min-max) | measure CPU (s) | calibrate CPU (s) | CPU ratio, median of pairs |",
            "|---|---|---|---|---|---|---|"]
    for t in trees:
        m, c = times[t, "measure"], times[t, "calibrate"]
        wr = [b[0] / a[0] for a, b in zip(m, c, strict=True)]
        cr = [b[1] / a[1] for a, b in zip(m, c, strict=True)]
        rows.append(f"| {t} | {statistics.median(x[0] for x in m):.2f} | "
                    f"{statistics.median(x[0] for x in c):.2f} | {statistics.median(wr):.2f} "
                    f"({min(wr):.2f}-{max(wr):.2f}) | {statistics.median(x[1] for x in m):.2f} | "
                    f"{statistics.median(x[1] for x in c):.2f} | {statistics.median(cr):.2f} |")
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3, help="runs per timing (default: 3)")
    shared = (Path(os.environ["CALHARP_SHARED"]) if os.environ.get("CALHARP_SHARED")
              else Path(__file__).resolve().parents[1].parent / "shared")
    ap.add_argument("--data", default=str(shared / "data"),
                    help="the shared data folder (default: $CALHARP_SHARED/data, else "
                         "../shared/data beside the checkout)")
    ap.add_argument("--process", action="store_true",
                    help="fresh processes of measure and calibrate, alternated (see above)")
    ap.add_argument("--sets", default="harps,grid",
                    help="with --process: which sets, of harps and grid (default: both)")
    ap.add_argument("--against", type=Path, metavar="DIR",
                    help="with --process: also the calharp sources in DIR, alternated with "
                         "this checkout's")
    a = ap.parse_args(argv)
    if a.against is not None and not a.process:
        ap.error("--against needs --process")

    from calharp.synth import HarpScene, Look, RadialLens, Strings, render

    w, h = 3504, 2336
    lens = RadialLens.for_corner_shift(w, h, -40)
    with tempfile.TemporaryDirectory() as d:
        paths = []
        for k, angle in enumerate((0, 45, 90, 135)):
            p = Path(d) / f"harp{angle:03d}.png"
            cv2.imwrite(str(p), render(HarpScene(w, h, Strings(n_strings=20, angle_deg=angle),
                                                 lens=lens, look=Look(noise=1.0, seed=k))).image)
            paths.append(str(p))
        model = str(Path(d) / "model.json")
        grid = Path(a.data) / "discorpy" / "line_pattern_01.jpg"
        if a.process:
            trees = {"this checkout": Path(__file__).resolve().parents[1] / "src"}
            if a.against is not None:
                trees[str(a.against)] = a.against
            which = set(a.sets.split(","))
            sets = [("4 synthetic harps of 3504x2336 (8 Mpx)", paths)] if "harps" in which else []
            if grid.exists() and "grid" in which:
                sets.append((f"discorpy line grid {grid.name}", [str(grid)]))
            for title, ps in sets:
                print("\n".join(_process_table(title, ps, model, a.repeat, trees,
                                               Path(d) / "pycache")))
                print()
            return 0
        rows, report = _table("4 synthetic harps of 3504x2336 (8 Mpx), 0/45/90/135 degrees",
                              paths, model, a.repeat)
        print("\n".join(rows))
        print()
        print(report.strip())
        if grid.exists():
            rows, report = _table(f"discorpy line grid {grid.name} (one photo)", [str(grid)],
                                  model, a.repeat)
            print()
            print("\n".join(rows))
            print()
            print(report.strip())
        else:
            print(f"\n{grid}: absent, line-grid timing skipped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
