"""A hostile user's probe of the paths around the photos (issue 20): outputs onto what a run
reads, resume, workers, signals, parsers, limits, the Python API.

Each case runs the command line (or a Python snippet) in a subprocess, in a fresh temporary
folder, bounded in time, and is sorted into one of: ok (a valid run that succeeded), clear
error (refused: non-zero exit, one or two plain lines), internal error (a traceback or
"internal error"), hang (past the time limit), data loss (a file the run reads was changed),
silent wrong (exit 0 where a refusal was due, or a wrong result), other. Run it on a source
tree to compare versions::

    python benchmarks/probe_paths.py [--src SRC_DIR]

It writes only inside its own temporary folder.
"""

from __future__ import annotations

import argparse
import collections
import hashlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from procs import alive, descendants  # noqa: E402  (the tests' helpers of the process tree)

TIMEOUT = 60.0
W, H = 480, 360


def harp(path: Path, seed: int = 2, *, n_strings: int = 4, angle_deg: float = 0.0,
         corner_shift_px: float = -6) -> Path:
    from calharp.synth import HarpScene, Look, Strings, render

    scene = HarpScene(W, H, Strings(n_strings=n_strings, angle_deg=angle_deg),
                      look=Look(noise=0.5, seed=seed)).with_corner_shift(corner_shift_px)
    cv2.imwrite(str(path), render(scene).image)
    return path


def radial(path: Path, k1: float = -0.01) -> Path:
    from calharp.models import save_model
    from calharp.models.radial import RadialModel

    save_model(RadialModel((W, H), k=(k1,)), path, command="probe")
    return path


def opencv_yaml(path: Path, cx: float, cy: float, k1: float = -0.01, size: bool = True) -> Path:
    s = "image_width: 480\nimage_height: 360\n" if size else ""
    path.write_text(f"%YAML:1.0\n---\n{s}camera_matrix: !!opencv-matrix\n  rows: 3\n  cols: 3\n"
                    f"  dt: d\n  data: [500., 0., {cx}, 0., 500., {cy}, 0., 0., 1.]\n"
                    "distortion_coefficients: !!opencv-matrix\n  rows: 5\n  cols: 1\n  dt: d\n"
                    f"  data: [{k1}, 0., 0., 0., 0.]\n")
    return path


class Case:
    def __init__(self, name: str, expect: str, build: Callable[[Path], dict], item: int):
        self.name, self.expect, self.build, self.item = name, expect, build, item


CASES: list[Case] = []


def case(name: str, expect: str, item: int):
    def deco(fn):
        CASES.append(Case(name, expect, fn, item))
        return fn
    return deco


def cli(*args: str, protect=(), check=None, timeout=TIMEOUT, during=None) -> dict:
    return {"argv": ["-m", "calharp", *map(str, args)], "protect": [Path(p) for p in protect],
            "check": check, "timeout": timeout, "during": during}


def py(code: str, protect=()) -> dict:
    return {"argv": ["-c", code], "protect": [Path(p) for p in protect], "check": None,
            "timeout": TIMEOUT, "during": None, "api": True}


# ---------------------------------------------------------------- 1-3 data loss
for opt in ("--json", "--csv", "--journal"):
    def _b(d, opt=opt):
        p, m = harp(d / "p.png"), radial(d / "M.json")
        return cli("measure", p, "--model", m, opt, m, "-q", protect=[m, p])
    case(f"measure --model M {opt} M", "refuse", 1)(_b)


@case("validate --model M --json M", "refuse", 1)
def _(d):
    p, m = harp(d / "p.png"), radial(d / "M.json")
    return cli("validate", p, "--model", m, "--json", m, "-q", protect=[m, p])


@case("validate --model M --csv M", "refuse", 1)
def _(d):
    p, m = harp(d / "p.png"), radial(d / "M.json")
    return cli("validate", p, "--model", m, "--csv", m, "-q", protect=[m, p])


@case("report --calibration cal(model.json) -o model.json", "refuse", 2)
def _(d):
    p, m = harp(d / "p.png"), radial(d / "model.json")
    cal = d / "calib.json"
    cal.write_text(json.dumps({"schema": "calharp.calibrate/1", "model": "model.json"}))
    return cli("report", p, "--calibration", cal, "-o", m, protect=[m, p, cal])


@case("report r.json -o a/x.png (named in r.json)", "refuse", 2)
def _(d):
    (d / "a").mkdir()
    p = harp(d / "a" / "x.png")
    r = d / "r.json"
    subprocess.run([sys.executable, "-m", "calharp", "measure", str(p), "--json", str(r),
                    "-q"], check=True, timeout=TIMEOUT, env=ENV)
    j = json.loads(r.read_text())
    j["images"][0]["path"] = "a/x.png"
    r.write_text(json.dumps(j))
    return cli("report", r, "-o", p, protect=[p, r])


@case("undistort -o DIR where DIR/p.png is the model", "refuse", 3)
def _(d):
    p = harp(d / "p.png")
    (d / "out").mkdir()
    m = radial(d / "out" / "p.png")
    return cli("undistort", p, "--model", m, "-o", d / "out", "-q", protect=[m, p])


@case("measure p --json p", "refuse", 3)
def _(d):
    p = harp(d / "p.png")
    return cli("measure", p, "--json", p, protect=[p])


# ---------------------------------------------------------------- 4 resume
def _journal(d: Path, *extra) -> tuple[Path, Path]:
    p, j = harp(d / "p.png"), d / "j.jsonl"
    subprocess.run([sys.executable, "-m", "calharp", "measure", str(p), "--journal", str(j),
                    "-q", *map(str, extra)], check=True, timeout=TIMEOUT, env=ENV,
                   capture_output=True)
    return p, j


@case("resume without the journal's model", "refuse", 4)
def _(d):
    m = radial(d / "m.json")
    p, j = _journal(d, "--model", m)
    return cli("measure", p, "--journal", j, "--resume", "--json", d / "o.json", "-q")


@case("resume with another model", "refuse", 4)
def _(d):
    m, m2 = radial(d / "m.json"), radial(d / "m2.json", -0.02)
    p, j = _journal(d, "--model", m)
    return cli("measure", p, "--journal", j, "--resume", "--model", m2, "-q")


@case("resume with a model, journal without", "refuse", 4)
def _(d):
    m = radial(d / "m.json")
    p, j = _journal(d)
    return cli("measure", p, "--journal", j, "--resume", "--model", m, "-q")


@case("resume -t 10 a journal without header (t=30)", "refuse", 4)
def _(d):
    p, j = _journal(d)
    j.write_text("\n".join(j.read_text().splitlines()[1:]) + "\n")
    return cli("measure", p, "--journal", j, "--resume", "-t", "10", "-q")


@case("resume -t 10 a journal of unknown schema", "refuse", 4)
def _(d):
    p, j = _journal(d)
    lines = j.read_text().splitlines()
    h = json.loads(lines[0])
    h["schema"] = "calharp.journal/9"
    lines[0] = json.dumps(h)
    j.write_text("\n".join(lines) + "\n")
    return cli("measure", p, "--journal", j, "--resume", "-t", "10", "-q")


@case("resume with the same model", "ok", 4)
def _(d):
    m = radial(d / "m.json")
    p, j = _journal(d, "--model", m)
    return cli("measure", p, "--journal", j, "--resume", "--model", m, "-q")


# ---------------------------------------------------------------- 5 scheduler
for addr in ("foo", "inproc://x", "ucx://127.0.0.1:1", "tls://127.0.0.1:1"):
    def _b(d, addr=addr):
        return cli("measure", harp(d / "p.png"), "--scheduler", addr, timeout=40)
    case(f"--scheduler {addr}", "refuse", 5)(_b)


# ---------------------------------------------------------------- 6 degenerate models
@case("calibrate 4 one-string photos", "refuse", 6)
def _(d):
    ps = [harp(d / f"o{a}.png", seed=a, n_strings=1, angle_deg=a, corner_shift_px=-4)
          for a in (0, 45, 90, 135)]
    return cli("calibrate", *ps, "-o", d / "m.json")


@case("report --model folding model", "refuse", 6)
def _(d):
    return cli("report", harp(d / "p.png"), "--model", radial(d / "m.json", -5.0), "-o",
               d / "r.html")


@case("export folding model", "refuse", 6)
def _(d):
    return cli("export", "--model", radial(d / "m.json", -5.0), "--to", "opencv", "-o",
               d / "cv.yml")


@case("report --model OpenCV k1=1e300", "refuse", 6)
def _(d):
    return cli("report", harp(d / "p.png"), "--model", opencv_yaml(d / "cv.yml", 239.5, 179.5,
                                                                    1e300), "-o", d / "r.html")


@case("export OpenCV k1=1e300", "refuse", 6)
def _(d):
    return cli("export", "--model", opencv_yaml(d / "cv.yml", 239.5, 179.5, 1e300), "--to",
               "colmap", "-o", d / "c.txt")


@case("undistort OpenCV k1=1e300", "refuse", 6)
def _(d):
    return cli("undistort", harp(d / "p.png"), "--model",
               opencv_yaml(d / "cv.yml", 239.5, 179.5, 1e300), "-o", d / "out", "-q")


# ---------------------------------------------------------------- 7 OpenCV without size
@case("measure --model OpenCV without size, 4000x3000 principal point", "refuse", 7)
def _(d):
    return cli("measure", harp(d / "p.png"), "--model",
               opencv_yaml(d / "cv.yml", 2000, 1500, size=False), "-q")


@case("measure --model OpenCV without size, centred", "ok", 7)
def _(d):
    return cli("measure", harp(d / "p.png"), "--model",
               opencv_yaml(d / "cv.yml", 239.5, 179.5, size=False), "-q")


# ---------------------------------------------------------------- 8 images
def _frames():
    from calharp.synth import HarpScene, Look, Strings, render

    return [render(HarpScene(W, H, Strings(n_strings=4),
                             look=Look(noise=0.5, seed=s))).image for s in (1, 2)]


@case("multi-page TIFF", "refuse", 8)
def _(d):
    import tifffile

    a, b = _frames()
    tifffile.imwrite(d / "t.tif", a)
    tifffile.imwrite(d / "t.tif", b, append=True)
    return cli("measure", d / "t.tif", "-q")


@case("APNG", "refuse", 8)
def _(d):
    from PIL import Image

    a, b = _frames()
    Image.fromarray(a).save(d / "a.png", save_all=True, append_images=[Image.fromarray(b)])
    return cli("measure", d / "a.png", "-q")


@case("animated WebP", "refuse", 8)
def _(d):
    from PIL import Image

    a, b = _frames()
    Image.fromarray(a).save(d / "a.webp", save_all=True, append_images=[Image.fromarray(b)],
                            lossless=True)
    return cli("measure", d / "a.webp", "-q")


@case("WebP with 200 bytes changed in its data", "refuse", 8)
def _(d):
    img = cv2.imread(str(Path(__file__).parents[1] / "src/calharp/data/harp_test.png"),
                     cv2.IMREAD_GRAYSCALE)
    ok, buf = cv2.imencode(".webp", img, [cv2.IMWRITE_WEBP_QUALITY, 90])
    data = bytearray(buf.tobytes())
    rng = np.random.default_rng(0)
    data[19889:19889 + 200] = rng.integers(0, 256, 200).astype(np.uint8).tobytes()
    (d / "c.webp").write_bytes(bytes(data))
    return cli("measure", d / "c.webp", "-q")


@case("WebP with a damaged RIFF size", "refuse", 8)
def _(d):
    a, _ = _frames()
    cv2.imwrite(str(d / "c.webp"), a)
    data = bytearray((d / "c.webp").read_bytes())
    data[4:8] = (len(data) * 3).to_bytes(4, "little")
    (d / "c.webp").write_bytes(bytes(data))
    return cli("measure", d / "c.webp", "-q")


@case("measure ''", "refuse", 8)
def _(d):
    harp(d / "p.png")
    return cli("measure", "", "-q")


# ---------------------------------------------------------------- 9-11 processes
def _many(d: Path, n: int = 10) -> list[Path]:
    p = harp(d / "p00.png")
    out = [p]
    for i in range(1, n):
        q = d / f"p{i:02d}.png"
        q.write_bytes(p.read_bytes())
        out.append(q)
    return out


@case("--jobs 2, one worker killed", "ok-but-1", 9)
def _(d):
    ps = _many(d, 16)
    out = d / "r.json"

    def during(proc):
        t0 = time.monotonic()
        while time.monotonic() - t0 < 30:
            kids = [k for k in descendants(proc.pid)
                    if "forkserver" not in Path(f"/proc/{k}/cmdline").read_bytes().decode(
                        "utf-8", "replace") and k != proc.pid]
            workers = [k for k in kids if descendants(k) == set()]
            if len(workers) >= 2:
                time.sleep(0.5)
                os.kill(sorted(workers)[0], signal.SIGKILL)
                return
            time.sleep(0.05)

    def check(rc, err):
        if not out.exists():
            return "silent wrong"
        imgs = json.loads(out.read_text())["images"]
        return "ok" if sum(im.get("error") is None for im in imgs) >= len(ps) - 1 else \
            "silent wrong"

    return cli("measure", *ps, "--jobs", "2", "-q", "--json", out, during=during, check=check)


@case("kill -9 of the parent under --jobs 2", "processes", 10)
def _(d):
    ps = _many(d, 12)
    state = {}

    def during(proc):
        t0, kids = time.monotonic(), set()
        while time.monotonic() - t0 < 30 and len(kids) < 3:
            kids = descendants(proc.pid)
            time.sleep(0.05)
        proc.kill()
        proc.wait(10)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 15 and any(alive(k) for k in kids):
            time.sleep(0.1)
        state["left"] = [k for k in kids if alive(k)]
        for k in state["left"]:
            try:
                os.kill(k, signal.SIGKILL)
            except OSError:
                pass

    def check(rc, err):
        return "silent wrong" if state.get("left") else "ok"

    return cli("measure", *ps, "--jobs", "2", "-q", during=during, check=check)


for jobs in ("1", "2"):
    for delay in (0.3, 0.8, 1.5):
        def _b(d, jobs=jobs, delay=delay):
            ps = _many(d, 10)

            def during(proc):
                time.sleep(delay)
                proc.send_signal(signal.SIGTERM)

            def check(rc, err):
                if rc == 0:
                    return "silent wrong"
                if rc in (143, -15) and len(err.strip().splitlines()) <= 1:
                    return "clear error"
                return "other"
            return cli("measure", *ps, "--jobs", jobs, "-q", "--json", d / "r.json",
                       during=during, check=check)
        case(f"SIGTERM after {delay} s, --jobs {jobs}", "signal", 11)(_b)


# ---------------------------------------------------------------- 12 journals
@case("--json FIFO: no journal beside it", "ok", 12)
def _(d):
    f = d / "out.fifo"
    os.mkfifo(f)

    seen = []

    def during(proc):
        with open(f, "rb") as fh:  # returns once the results are being written
            seen.append((d / "out.fifo.journal.jsonl").exists())
            fh.read()

    def check(rc, err):
        return "silent wrong" if any(seen) or (d / "out.fifo.journal.jsonl").exists() else (
            "ok" if rc == 0 else "other")
    return cli("measure", harp(d / "p.png"), "--json", f, "-q", during=during, check=check)


@case("journal size within 3x the JSON", "ok", 12)
def _(d):
    out, j = d / "r.json", d / "j.jsonl"

    def check(rc, err):
        if rc != 0:
            return "other"
        return "ok" if j.stat().st_size < 3 * out.stat().st_size else "silent wrong"
    return cli("measure", harp(d / "p.png"), "--json", out, "--journal", j, "-q", check=check)


# ---------------------------------------------------------------- 13 devices and FIFOs
def _fifo(d: Path) -> Path:
    f = d / "fifo"
    os.mkfifo(f)
    return f


@case("--model FIFO", "refuse", 13)
def _(d):
    return cli("measure", harp(d / "p.png"), "--model", _fifo(d), "-q", timeout=20)


@case("report --calibration FIFO", "refuse", 13)
def _(d):
    return cli("report", harp(d / "p.png"), "--calibration", _fifo(d), "-o", d / "r.html",
               timeout=20)


@case("calibration naming a FIFO as its model", "refuse", 13)
def _(d):
    f = _fifo(d)
    cal = d / "cal.json"
    cal.write_text(json.dumps({"schema": "calharp.calibrate/1", "model": str(f)}))
    return cli("report", harp(d / "p.png"), "--calibration", cal, "-o", d / "r.html",
               timeout=20)


@case("validate --model FIFO", "refuse", 13)
def _(d):
    return cli("validate", harp(d / "p.png"), "--model", _fifo(d), "-q", timeout=20)


# ---------------------------------------------------------------- 14 parsers
@case("mrcal 5 MB literal", "refuse", 14)
def _(d):
    m = d / "m.cameramodel"
    m.write_text("{'lensmodel': 'LENSMODEL_OPENCV4', 'intrinsics': [500, 500, 240, 180, 0, 0, "
                 "0, 0], 'imagersize': [480, 360], 'x': [" + ", ".join(["0"] * 1_600_000) + "]}")
    return cli("measure", harp(d / "p.png"), "--model", m, "-q")


@case("OpenCV YAML 10 MB matrix", "refuse", 14)
def _(d):
    m = d / "cv.yml"
    m.write_text("%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n  rows: 3\n  cols: 3\n  dt: d"
                 "\n  data: [" + ", ".join(["1.5"] * 2_000_000) + "]\n")
    return cli("measure", harp(d / "p.png"), "--model", m, "-q")


@case("discorpy 200000 factors", "refuse", 14)
def _(d):
    m = d / "coefs.txt"
    m.write_text("xcenter = 240\nycenter = 180\n"
                 + "".join(f"factor{i} = 0.0\n" for i in range(200_000)))
    return cli("measure", harp(d / "p.png"), "--model", m, "-q")


# ---------------------------------------------------------------- 15 options
for opt, val in (("--sigma", "200"), ("--sigma", "1e6"), ("-t", "0"), ("-t", "1e9"),
                 ("-m", "1000"), ("--lsd-scale", "50"), ("--max-pixels", "0"),
                 ("--jobs", "100000"), ("--low", "-1"), ("--sigma", "nan"),
                 ("--max-gap", "inf"), ("--min-length", "1e30")):
    def _b(d, opt=opt, val=val):
        return cli("measure", harp(d / "p.png"), opt, val, "-q")
    case(f"measure {opt} {val}", "refuse", 15)(_b)


# ---------------------------------------------------------------- 16 internal errors
@case("--json onto a symlink loop", "refuse", 16)
def _(d):
    os.symlink(d / "loop.json", d / "loop.json")
    return cli("measure", harp(d / "p.png"), "--json", d / "loop.json", "-q")


for label, body in (("model a number", '"model": 3'), ("model a list", '"model": [1]'),
                    ("model a dict", '"model": {"a": 1}'), ("photos not a list", '"photos": 1'),
                    ("deep nesting", '"photos": ' + "[" * 50000 + "]" * 50000)):
    def _b(d, body=body):
        cal = d / "cal.json"
        cal.write_text('{"schema": "calharp.calibrate/1", ' + body + "}")
        return cli("report", harp(d / "p.png"), "--calibration", cal, "-o", d / "r.html")
    case(f"report --calibration {label}", "refuse", 16)(_b)


for label in ("images a dict", "lines null"):
    def _b(d, label=label):
        p, r = harp(d / "p.png"), d / "r.json"
        subprocess.run([sys.executable, "-m", "calharp", "measure", str(p), "--json", str(r),
                        "-q"], check=True, timeout=TIMEOUT, env=ENV)
        j = json.loads(r.read_text())
        if label == "images a dict":
            j["images"] = {"a": j["images"][0]}
        else:
            j["images"][0]["lines"] = [None]
        r.write_text(json.dumps(j))
        return cli("report", r, "-o", d / "r.html")
    case(f"report results {label}", "refuse", 16)(_b)


for w, h in ((1, 1), (3, 3), (5000, 1)):
    def _b(d, w=w, h=h):
        p = d / "t.png"
        cv2.imwrite(str(p), np.full((h, w), 128, np.uint8))
        return cli("chessboard", p, p, p, "--pattern", "9x6", "-o", d / "cv.yml")
    case(f"chessboard on a {w}x{h} image", "refuse", 16)(_b)


@case("chessboard --pattern 100000x100000", "refuse", 16)
def _(d):
    return cli("chessboard", harp(d / "p.png"), "--pattern", "100000x100000", "-o", d / "c.yml")


@case("calibrate on a photo that is no harp", "refuse", 16)
def _(d):
    p = d / "n.png"
    rng = np.random.default_rng(1)
    cv2.imwrite(str(p), np.clip(120 + rng.normal(0, 4, (H, W)), 0, 255).astype(np.uint8))
    return cli("calibrate", p, "-o", d / "m.json")


# ---------------------------------------------------------------- 17 Python API
API = """
import sys, numpy as np, calharp
from calharp.io import InputError
try:
    {stmt}
except (ValueError, TypeError, InputError) as exc:
    print(type(exc).__name__, exc); sys.exit(2 if str(exc) else 3)
except Exception as exc:
    print("internal error:", type(exc).__name__, exc, file=sys.stderr); sys.exit(1)
print("accepted"); sys.exit(0)
"""
for label, stmt in (
        ("MeasureParams(t=0)", "calharp.MeasureParams(t=0)"),
        ("MeasureParams(sigma=-1)", "calharp.MeasureParams(sigma=-1)"),
        ("MeasureParams(variant='x')", "calharp.MeasureParams(variant='x')"),
        ("MeasureParams(lsd_scale=0)", "calharp.MeasureParams(lsd_scale=0)"),
        ("measure(params='x')", "calharp.measure(np.zeros((50, 50)), 'x')"),
        ("measure(params=dict)", "calharp.measure(np.zeros((50, 50)), {'t': 10})"),
        ("measure(executor='x')", "calharp.measure(np.zeros((50, 50)), executor='x')"),
        ("measure(b'path')", "calharp.measure(b'/nonexistent.png')"),
        ("measure(1-D array)", "calharp.measure(np.zeros(100000))"),
        ("measure(object array)", "calharp.measure(np.array([[object()]]))"),
        ("measure(model='m.json')", "calharp.measure(np.zeros((50, 50)), model='m.json')"),
        ("calibrate(degree=99)", "calharp.calibrate([np.zeros((50, 50))], degree=99)"),
        ("load_model(FIFO)", "calharp.load_model(sys.argv[1])")):
    def _b(d, stmt=stmt):
        code = API.format(stmt=stmt)
        r = py(code)
        r["argv"] += [str(_fifo(d))]
        r["timeout"] = 20
        return r
    case(f"API {label}", "refuse", 17)(_b)


# ---------------------------------------------------------------- valid runs
@case("measure a harp photo", "ok", 0)
def _(d):
    return cli("measure", harp(d / "p.png"), "--json", d / "r.json", "-q")


@case("measure --jobs 2 four photos", "ok", 0)
def _(d):
    return cli("measure", *_many(d, 4), "--jobs", "2", "-q", "--json", d / "r.json")


@case("report of photos with a model", "ok", 0)
def _(d):
    return cli("report", harp(d / "p.png"), "--model", radial(d / "m.json"), "-o", d / "r.html")


@case("validate a model", "ok", 0)
def _(d):
    return cli("validate", harp(d / "p.png"), "--model", radial(d / "m.json"), "-q")


# ----------------------------------------------------------------------------------------------
ENV = dict(os.environ)


def digest(p: Path) -> str | None:
    try:
        return hashlib.sha256(p.read_bytes()).hexdigest()
    except OSError:
        return None


def run_case(c: Case, root: Path) -> tuple[str, str]:
    d = Path(tempfile.mkdtemp(dir=root))
    spec = c.build(d)
    protect = {p: digest(p) for p in spec["protect"]}
    proc = subprocess.Popen([sys.executable, *spec["argv"]], cwd=d, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    th = None
    if spec["during"] is not None:
        th = threading.Thread(target=spec["during"], args=(proc,), daemon=True)
        th.start()
    try:
        out, err = proc.communicate(timeout=spec["timeout"])
        hang = False
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        hang = True
    if th is not None:
        th.join(30)
    rc = proc.returncode
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # nothing of the run is left behind
    except OSError:
        pass
    if hang:
        return "hang", err[-200:]
    if any(digest(p) != h for p, h in protect.items()):
        return "data loss", err[-200:]
    if "Traceback" in err or "internal error" in err:
        return "internal error", err.strip().splitlines()[-1][:200]
    if spec["check"] is not None:
        return spec["check"](rc, err), err.strip()[:200]
    if c.expect == "refuse":
        if rc == 0:
            return "silent wrong", (out + err).strip()[:200]
        lines = [ln for ln in err.splitlines() if ln.strip() and "warning" not in ln]
        api = spec.get("api")
        # one plain line (one per bad photo of a batch, and the verdict)
        if api and rc == 2 or not api and lines \
                and all(ln.startswith("calharp") for ln in lines):
            return "clear error", (lines[-1] if lines else out.strip())[:200]
        return "other", err.strip()[:200]
    return ("ok" if rc == 0 else "other"), err.strip()[:200]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", help="the source tree to probe (default: the installed calharp)")
    ap.add_argument("-k", help="only the cases whose name holds this")
    ap.add_argument("-v", action="store_true", help="print every case")
    a = ap.parse_args()
    if a.src:
        ENV["PYTHONPATH"] = str(Path(a.src).resolve())
    counts: collections.Counter = collections.Counter()
    with tempfile.TemporaryDirectory(prefix="calharp-probe-") as root:
        for c in CASES:
            if a.k and a.k not in c.name:
                continue
            t0 = time.monotonic()
            kind, detail = run_case(c, Path(root))
            counts[kind] += 1
            if a.v or kind not in ("ok", "clear error"):
                print(f"[{c.item:2d}] {kind:14s} {time.monotonic() - t0:5.1f}s  {c.name}: "
                      f"{detail}", flush=True)
    print(f"runs {sum(counts.values())}: " + ", ".join(
        f"{k} {counts[k]}" for k in ("ok", "clear error", "internal error", "hang",
                                     "data loss", "silent wrong", "other")))


if __name__ == "__main__":
    main()
