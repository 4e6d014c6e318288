"""Nothing lost, nothing silent (issue 20): outputs onto what a run reads, resume, workers,
parsers and limits. One test (at least) per numbered item of the issue; every case builds its
own small synthetic photos in tmp_path, every subprocess is bounded in time and killed."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from procs import alive, descendants

from calharp.cli import main
from calharp.io import ImageData
from calharp.models import save_model
from calharp.models.radial import RadialModel
from calharp.synth import HarpScene, Look, RadialLens, Strings, render

W, H = 480, 360


def _module(name: str):
    """A module by name."""
    import importlib

    return importlib.import_module(name)


def digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def snapshot(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` and its content's hash (what a refused run may not touch)."""
    return {str(p.relative_to(folder)): digest(p) for p in sorted(folder.rglob("*"))
            if p.is_file()}


@pytest.fixture(scope="module")
def harp(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("harp")
    p = d / "harp.png"
    cv2.imwrite(str(p), render(HarpScene(W, H, Strings(n_strings=4),
                                         look=Look(noise=0.5, seed=2)).with_corner_shift(-6)).image)
    return p


def _model(path: Path, k1: float = -0.01) -> Path:
    save_model(RadialModel((W, H), k=(k1,)), path, command="test")
    return path


def _one_line_error(err: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines, "no error printed"
    assert "Traceback" not in err and "internal error" not in err, err
    assert all(ln.startswith("calharp") for ln in lines), err


def run_cli(args: list[str], timeout: float = 60, **kw) -> subprocess.CompletedProcess:
    """The command line in a subprocess, bounded in time (killed on timeout)."""
    return subprocess.run([sys.executable, "-m", "calharp", *args], capture_output=True,
                          text=True, timeout=timeout, **kw)


@pytest.fixture
def fifo(tmp_path):
    """A FIFO in tmp_path; should a regression open it, a writer comes after 5 s with junk and
    unblocks the reader, so the test fails instead of hanging."""
    p = tmp_path / "fifo"
    os.mkfifo(p)
    stop = threading.Event()

    def unblock() -> None:
        t0 = time.monotonic()
        while not stop.is_set() and time.monotonic() - t0 < 60:
            if time.monotonic() - t0 > 5:
                try:
                    fd = os.open(p, os.O_WRONLY | os.O_NONBLOCK)
                except OSError:  # no reader yet
                    pass
                else:
                    try:
                        os.write(fd, b"junk " * 100)
                    finally:
                        os.close(fd)
                    return
            time.sleep(0.1)

    th = threading.Thread(target=unblock, daemon=True)
    th.start()
    yield p
    stop.set()
    th.join(2)


# ----------------------------------------------------------------------------------------------
# 1-3. an output onto what a run reads (the model, a calibration's model, a results' photos)
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("opt", ["--json", "--csv", "--journal"])
def test_1_measure_output_onto_its_model_is_refused(harp, tmp_path, capsys, opt):
    m = _model(tmp_path / "M.json")
    before = snapshot(tmp_path)
    assert main(["measure", str(harp), "--model", str(m), opt, str(m), "-q"]) == 2
    _one_line_error(capsys.readouterr().err)
    assert snapshot(tmp_path) == before


def test_1_validate_output_onto_its_model_is_refused(harp, tmp_path, capsys):
    m = _model(tmp_path / "M.json")
    before = snapshot(tmp_path)
    assert main(["validate", str(harp), "--model", str(m), "--json", str(m), "-q"]) == 2
    _one_line_error(capsys.readouterr().err)
    assert snapshot(tmp_path) == before


def test_2_report_onto_the_model_a_calibration_names(harp, tmp_path, capsys):
    m = _model(tmp_path / "model.json")
    cal = tmp_path / "calib.json"
    cal.write_text(json.dumps({"schema": "calharp.calibrate/1", "model": "model.json",
                               "photos": []}))
    before = snapshot(tmp_path)
    assert main(["report", str(harp), "--calibration", str(cal), "-o", str(m)]) == 2
    _one_line_error(capsys.readouterr().err)
    assert snapshot(tmp_path) == before


def test_2_3_report_onto_a_photo_a_results_file_names(harp, tmp_path, capsys):
    a = tmp_path / "a"
    a.mkdir()
    photo = a / "x.png"
    photo.write_bytes(harp.read_bytes())
    r = tmp_path / "r.json"
    assert main(["measure", str(photo), "--json", str(r), "-q"]) == 0
    d = json.loads(r.read_text())
    d["images"][0]["path"] = "a/x.png"  # relative to the results file's folder
    r.write_text(json.dumps(d))
    before = snapshot(tmp_path)
    assert main(["report", str(r), "-o", str(photo)]) == 2
    _one_line_error(capsys.readouterr().err)
    assert snapshot(tmp_path) == before


def test_3_undistort_never_writes_over_its_model(harp, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    m = _model(out / "harp.png")  # a model file named like the photo's output
    before = snapshot(tmp_path)
    assert main(["undistort", str(harp), "--model", str(m), "-o", str(out), "-q"]) == 2
    _one_line_error(capsys.readouterr().err)
    assert snapshot(tmp_path) == before


# ----------------------------------------------------------------------------------------------
# 4. --resume checks the model and the header
# ----------------------------------------------------------------------------------------------
def _journal(harp: Path, tmp_path: Path, *extra: str) -> Path:
    j = tmp_path / "j.jsonl"
    assert main(["measure", str(harp), "--journal", str(j), "-q", *extra]) == 0
    return j


def test_4_resume_without_the_model_or_with_another_is_refused(harp, tmp_path, capsys):
    m1, m2 = _model(tmp_path / "m1.json"), _model(tmp_path / "m2.json", k1=-0.02)
    j = _journal(harp, tmp_path, "--model", str(m1))
    capsys.readouterr()
    out = tmp_path / "o.json"
    for args in ([], ["--model", str(m2)]):
        before = snapshot(tmp_path)
        assert main(["measure", str(harp), "--journal", str(j), "--resume", "--json",
                     str(out), "-q", *args]) == 1
        err = capsys.readouterr().err
        _one_line_error(err)
        assert "model" in err
        assert snapshot(tmp_path) == before
    # the same model resumes
    assert main(["measure", str(harp), "--journal", str(j), "--resume", "--model", str(m1),
                 "--json", str(out), "-q"]) == 0
    assert json.loads(out.read_text())["parameters"]["model"] == str(m1)


def test_4_resume_without_a_model_refuses_a_journal_made_with_one_and_vice_versa(
        harp, tmp_path, capsys):
    m1 = _model(tmp_path / "m1.json")
    j = _journal(harp, tmp_path)
    assert main(["measure", str(harp), "--journal", str(j), "--resume", "--model", str(m1),
                 "-q"]) == 1
    assert "no model" in capsys.readouterr().err


@pytest.mark.parametrize("damage", ["no header", "unknown schema", "other record schema"])
def test_4_resume_refuses_a_journal_without_its_header(harp, tmp_path, capsys, damage):
    j = _journal(harp, tmp_path, "-t", "30")
    lines = j.read_text().splitlines()
    if damage == "no header":
        lines = lines[1:]
    elif damage == "unknown schema":
        head = json.loads(lines[0])
        head["schema"] = "calharp.journal/9"
        lines[0] = json.dumps(head)
    else:
        rec = json.loads(lines[1])
        rec["schema"] = "calharp.journal/9"
        lines[1] = json.dumps(rec)
    j.write_text("\n".join(lines) + "\n")
    capsys.readouterr()
    before = snapshot(tmp_path)
    assert main(["measure", str(harp), "--journal", str(j), "--resume", "-t", "10", "-q"]) == 1
    _one_line_error(capsys.readouterr().err)
    assert snapshot(tmp_path) == before


# ----------------------------------------------------------------------------------------------
# 5. --scheduler: absolute paths go to the workers
# ----------------------------------------------------------------------------------------------
class _Recorder:
    """An executor that runs tasks here, from another folder, and records what was sent."""

    def __init__(self, folder: Path):
        self.folder, self.sent = folder, []

    def submit(self, fn, *args, **kwargs):
        from concurrent.futures import Future

        self.sent.append(args[0])
        fut: Future = Future()
        cwd = os.getcwd()
        os.chdir(self.folder)  # a worker elsewhere resolves paths in its own folder
        try:
            fut.set_result(fn(*args, **kwargs))
        finally:
            os.chdir(cwd)
        return fut


def test_5_remote_workers_get_absolute_paths(harp, tmp_path, monkeypatch):
    from calharp.batch import measure

    elsewhere = tmp_path / "worker"
    elsewhere.mkdir()
    # a different photo of the same name where the worker runs
    cv2.imwrite(str(elsewhere / "harp.png"), render(HarpScene(
        W, H, Strings(n_strings=4), lens=RadialLens.for_image(W, H, k1=-0.05),
        look=Look(noise=0.5, seed=9))).image)
    monkeypatch.chdir(harp.parent)
    ex = _Recorder(elsewhere)
    got = measure(["harp.png"], executor=ex)
    here = measure(["harp.png"])
    assert all(os.path.isabs(p) for p in ex.sent)
    assert got.images[0].path == "harp.png"  # reported as given
    assert got.images[0].summary.rms_px == pytest.approx(here.images[0].summary.rms_px)


def test_5_scheduler_addresses_are_checked(capsys, tmp_path):
    for addr in ("foo", "inproc://x", "ucx://1.2.3.4:5", "tls://1.2.3.4:5", "tcp://h:99999"):
        assert main(["measure", str(tmp_path / "x.png"), "--scheduler", addr]) == 2
        err = capsys.readouterr().err
        _one_line_error(err)
        assert "tcp://HOST:PORT" in err


# ----------------------------------------------------------------------------------------------
# 6. degenerate calibrations: refused when written, exported or shown
# ----------------------------------------------------------------------------------------------
def _zero_poly(path: Path) -> Path:
    """A radial model that folds the frame over itself (a file that saves and loads)."""
    save_model(RadialModel((W, H), k=(-5.0,)), path, command="test")
    return path


@pytest.mark.slow
def test_6_calibrate_never_writes_a_degenerate_model(tmp_path, capsys):
    photos = []
    for a in (0, 45, 90, 135):  # one string per photo: a division model "fits" exactly
        p = tmp_path / f"one{a}.png"
        scene = HarpScene(W, H, Strings(n_strings=1, angle_deg=a), look=Look(noise=0.5, seed=a))
        cv2.imwrite(str(p), render(scene.with_corner_shift(-4)).image)
        photos.append(str(p))
    before = snapshot(tmp_path)
    out = tmp_path / "model.json"
    assert main(["calibrate", *photos, "-o", str(out), "--json", str(tmp_path / "c.json")]) == 1
    err = capsys.readouterr().err
    assert "degenerate" in err and "no model written" in err
    assert "Traceback" not in err and "internal error" not in err
    assert snapshot(tmp_path) == before


def test_6_report_and_export_refuse_a_degenerate_model(harp, tmp_path, capsys):
    m = _zero_poly(tmp_path / "zero.json")
    before = snapshot(tmp_path)
    assert main(["report", str(harp), "--model", str(m), "-o", str(tmp_path / "r.html")]) == 1
    err = capsys.readouterr().err
    _one_line_error(err)
    assert "refused" in err
    assert main(["export", "--model", str(m), "--to", "opencv", "-o",
                 str(tmp_path / "cv.yml")]) == 1
    err = capsys.readouterr().err
    _one_line_error(err)
    assert "refused" in err
    assert snapshot(tmp_path) == before


# ----------------------------------------------------------------------------------------------
# 7. an OpenCV file without image size
# ----------------------------------------------------------------------------------------------
def _opencv_yaml(path: Path, cx: float, cy: float, with_size: bool = False) -> Path:
    size = "image_width: 480\nimage_height: 360\n" if with_size else ""
    path.write_text("%YAML:1.0\n---\n" + size + "camera_matrix: !!opencv-matrix\n  rows: 3\n"
                    f"  cols: 3\n  dt: d\n  data: [500., 0., {cx}, 0., 500., {cy}, 0., 0., 1.]\n"
                    "distortion_coefficients: !!opencv-matrix\n  rows: 5\n  cols: 1\n  dt: d\n"
                    "  data: [-0.01, 0., 0., 0., 0.]\n")
    return path


def test_7_opencv_file_without_size_is_not_applied_to_any_photo(harp, tmp_path, capsys):
    far = _opencv_yaml(tmp_path / "far.yml", 2000.0, 1500.0)  # made for a 4000x3000 sensor
    assert main(["measure", str(harp), "--model", str(far), "-q"]) == 1
    err = capsys.readouterr().err
    assert "records no image size" in err and "another image size" in err
    near = _opencv_yaml(tmp_path / "near.yml", 239.5, 179.5)
    assert main(["measure", str(harp), "--model", str(near), "-q"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "records no image size" in err


# ----------------------------------------------------------------------------------------------
# 8. damaged WebP, multi-frame files, measure ''
# ----------------------------------------------------------------------------------------------
def _frames() -> list[np.ndarray]:
    return [render(HarpScene(W, H, Strings(n_strings=4),
                             look=Look(noise=0.5, seed=s))).image for s in (1, 2)]


def test_8_multi_frame_files_and_damaged_webp_are_refused(tmp_path, capsys):
    import tifffile
    from PIL import Image

    a, b = _frames()
    tif = tmp_path / "two.tif"
    tifffile.imwrite(tif, a)
    tifffile.imwrite(tif, b, append=True)
    apng = tmp_path / "anim.png"
    Image.fromarray(a).save(apng, save_all=True, append_images=[Image.fromarray(b)])
    webp = tmp_path / "anim.webp"
    Image.fromarray(a).save(webp, save_all=True, append_images=[Image.fromarray(b)],
                            lossless=True)
    one = tmp_path / "one.webp"
    cv2.imwrite(str(one), a)
    damaged = tmp_path / "damaged.webp"
    data = bytearray(one.read_bytes())
    data[4:8] = (len(data) * 3).to_bytes(4, "little")  # the RIFF size of a longer file
    damaged.write_bytes(bytes(data))
    for p, word in ((tif, "2 pages"), (apng, "APNG of 2 frames"), (webp, "animated WebP"),
                    (damaged, "damaged WebP")):
        assert main(["measure", str(p), "-q"]) == 1
        err = capsys.readouterr().err
        _one_line_error(err)
        assert word in err, err
    assert main(["measure", str(one), "-q"]) == 0  # a plain WebP is measured


def test_8_an_empty_path_is_not_the_current_folder(tmp_path, capsys, monkeypatch, harp):
    monkeypatch.chdir(harp.parent)  # a folder with a photo in it
    assert main(["measure", "", "-q"]) == 1
    err = capsys.readouterr().err
    _one_line_error(err)
    assert "empty path" in err


# ----------------------------------------------------------------------------------------------
# 9-11. workers and signals
# ----------------------------------------------------------------------------------------------
class _KillsItsWorker(ImageData):
    """A photo whose unpickling ends the worker process that receives it (as a kill would)."""

    def __reduce__(self):
        return (os._exit, (3,))


@pytest.mark.slow
def test_9_one_killed_worker_fails_only_its_photo(harp):
    from calharp.batch import measure
    from calharp.parallel import executor

    killer = _KillsItsWorker(np.zeros((8, 8), np.float32), 8, 8)
    with executor(2) as ex:
        res = measure([str(harp), killer, str(harp), str(harp)], executor=ex)
    errors = [r.error for r in res.images]
    assert errors[0] is None and errors[2] is None and errors[3] is None, errors
    assert "died" in errors[1]
    assert all(len(r.lines) == 8 for r in res.images if r.error is None)


@pytest.fixture(scope="module")
def many(tmp_path_factory, harp) -> list[str]:
    d = tmp_path_factory.mktemp("many")
    out = []
    for i in range(12):
        p = d / f"p{i:02d}.png"
        p.write_bytes(harp.read_bytes())
        out.append(str(p))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.slow
def test_10_workers_end_when_the_parent_is_killed(many, tmp_path):
    p = subprocess.Popen([sys.executable, "-m", "calharp", "measure", *many, "--jobs", "2",
                          "-q", "--json", str(tmp_path / "r.json")],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0, kids = time.monotonic(), set()
        while time.monotonic() - t0 < 30 and len(kids) < 3:  # fork server + 2 workers
            kids = descendants(p.pid)
            time.sleep(0.05)
        assert len(kids) >= 3, "the workers did not start"
        p.kill()
        p.wait(10)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 15 and any(alive(k) for k in kids):
            time.sleep(0.1)
        left = [k for k in kids if alive(k)]
    finally:
        p.kill()
    for k in left:  # never leave them behind, even when the test fails
        try:
            os.kill(k, signal.SIGKILL)
        except OSError:
            pass
    assert not left, f"{len(left)} processes outlived their parent"


@pytest.mark.slow
@pytest.mark.parametrize("jobs", ["1", "2"])
def test_11_sigterm_ends_the_run_in_one_line(many, tmp_path, jobs):
    for delay in ((0.4, 0.7, 0.85, 1.0, 2.0) if jobs == "1" else (0.4, 1.0, 2.0)):
        out = tmp_path / f"r{delay}.json"
        p = subprocess.Popen([sys.executable, "-m", "calharp", "measure", *many, "--jobs", jobs,
                              "-q", "--json", str(out)], stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
        time.sleep(delay)
        p.send_signal(signal.SIGTERM)
        try:
            err = p.communicate(timeout=30)[1]
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
            pytest.fail(f"SIGTERM after {delay} s ignored")
        if p.returncode == 0:  # the run may have finished first; then it is complete
            assert out.exists()
            continue
        assert p.returncode in (143, -signal.SIGTERM), (delay, p.returncode, err)
        assert "Traceback" not in err and "internal error" not in err, err
        assert len(err.strip().splitlines()) <= 1, err
        if out.exists():  # terminated after its results were written: they are whole
            assert json.loads(out.read_text())["schema"] == "calharp.measure/1"
        assert not [q for q in tmp_path.iterdir() if q.name.startswith(".calharp-tmp")]


# ----------------------------------------------------------------------------------------------
# 12. journals: never beside a device or FIFO, sized by what the outputs need, disk full named
# ----------------------------------------------------------------------------------------------
def test_12_no_journal_beside_a_fifo_output(harp, tmp_path):
    f = tmp_path / "out.fifo"
    os.mkfifo(f)
    got = []

    def drain() -> None:
        with open(f, "rb") as fh:  # returns once the results are being written
            got.append((tmp_path / "out.fifo.journal.jsonl").exists())
            got.append(fh.read())

    th = threading.Thread(target=drain, daemon=True)
    th.start()
    r = run_cli(["measure", str(harp), "--json", str(f), "-q"], timeout=60)
    th.join(10)
    assert r.returncode == 0, r.stderr
    assert got[0] is False, "a journal was written beside the FIFO"
    assert json.loads(got[1])["schema"] == "calharp.measure/1"
    assert not (tmp_path / "out.fifo.journal.jsonl").exists()


def test_12_journal_is_about_the_size_of_the_json(harp, tmp_path, monkeypatch):
    import calharp.cli.measure as cm

    sizes = {}
    real_unlink = Path.unlink

    def keep_size(self, missing_ok=False):
        if self.name.endswith(".journal.jsonl") and self.exists():
            sizes["journal"] = self.stat().st_size
        return real_unlink(self, missing_ok=missing_ok)

    monkeypatch.setattr(cm.Path, "unlink", keep_size)
    out = tmp_path / "r.json"
    assert main(["measure", str(harp), "--json", str(out), "-q"]) == 0
    assert 0 < sizes["journal"] < 3 * out.stat().st_size


def test_12_disk_full_names_the_file(harp, tmp_path, capsys, monkeypatch):
    import calharp.io

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(_module("calharp.journal").os, "fsync", full)
    j = tmp_path / "j.jsonl"
    assert main(["measure", str(harp), "--journal", str(j), "-q"]) == 1
    err = capsys.readouterr().err
    _one_line_error(err)
    assert "no space left" in err and str(j) in err
    monkeypatch.undo()

    real_open = open

    def full_open(path, mode="r", *a, **k):
        if "w" in mode and ".calharp-tmp" in str(path):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_open(path, mode, *a, **k)

    monkeypatch.setattr(calharp.io, "open", full_open, raising=False)
    dest = tmp_path / "out" / "x.png"
    with pytest.raises(calharp.io.OutputError, match="no space left"):
        calharp.io.write_image(dest, np.zeros((8, 8), np.uint8))
    assert not dest.exists()


# ----------------------------------------------------------------------------------------------
# 13. devices and FIFOs as model or calibration files
# ----------------------------------------------------------------------------------------------
def test_13_fifo_as_model_or_calibration_is_refused(harp, tmp_path, capsys, fifo):
    import calharp

    assert main(["measure", str(harp), "--model", str(fifo), "-q"]) == 1
    err = capsys.readouterr().err
    _one_line_error(err)
    assert "not a regular file" in err
    cal = tmp_path / "cal.json"
    for named in (str(fifo), "fifo"):
        cal.write_text(json.dumps({"schema": "calharp.calibrate/1", "model": named}))
        assert main(["report", str(harp), "--calibration", str(cal), "-o",
                     str(tmp_path / "r.html")]) == 1
        err = capsys.readouterr().err
        _one_line_error(err)
        assert "not a regular file" in err
    assert main(["report", str(harp), "--calibration", str(fifo), "-o",
                 str(tmp_path / "r.html")]) == 1
    assert "not a regular file" in capsys.readouterr().err
    with pytest.raises(calharp.io.InputError, match="not a regular file"):
        calharp.load_model(fifo)
    assert not (tmp_path / "r.html").exists()


# ----------------------------------------------------------------------------------------------
# 14. bounds per format before parsing
# ----------------------------------------------------------------------------------------------
def test_14_formats_are_bounded_before_parsing(tmp_path):
    from calharp.io import InputError
    from calharp.models.formats import load_calibration

    big = tmp_path / "big.yml"
    data = ", ".join(["1."] * 200_000)
    big.write_text(f"%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n  rows: 3\n  cols: 3\n"
                   f"  dt: d\n  data: [{data}]\n")
    with pytest.raises(InputError, match="far fewer"):
        load_calibration(big)
    # the per-view entries an OpenCV sample writes are not parsed: the camera is read
    views = tmp_path / "views.yml"
    _opencv_yaml(views, 239.5, 179.5, with_size=True)
    with open(views, "a") as fh:
        fh.write("image_points: !!opencv-matrix\n  rows: 1\n  cols: 100000\n  dt: \"2f\"\n"
                 f"  data: [{', '.join(['1.5'] * 200_000)}]\n")
    cam = load_calibration(views)
    assert cam.image_size == (480, 360) and cam.K[0, 2] == pytest.approx(239.5)
    mrcal = tmp_path / "m.cameramodel"
    mrcal.write_text("{'lensmodel': 'LENSMODEL_OPENCV4', 'intrinsics': [500, 500, 240, 180, "
                     "0, 0, 0, 0], 'imagersize': [480, 360], 'extra': ["
                     + ", ".join(["0"] * 150_000) + "]}")
    with pytest.raises(InputError, match="far fewer"):
        load_calibration(mrcal)
    disc = tmp_path / "coefs.txt"
    disc.write_text("xcenter = 240\nycenter = 180\n"
                    + "".join(f"factor{i} = 0.0\n" for i in range(200)))
    with pytest.raises(InputError, match="far fewer"):
        load_calibration(disc)


# ----------------------------------------------------------------------------------------------
# 15. every numeric option has a documented range, checked before any work
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("opt,value", [("--sigma", "200"), ("--sigma", "1e6"), ("-t", "1e9"),
                                       ("-m", "1000"), ("--low", "-1"), ("--lsd-scale", "50"),
                                       ("--max-pixels", "0"), ("--jobs", "100000"),
                                       ("--sigma", "nan"), ("--max-gap", "inf")])
def test_15_numeric_options_out_of_range_are_usage_errors(harp, tmp_path, capsys, opt, value):
    t0 = time.monotonic()
    assert main(["measure", str(harp), opt, value, "--json", str(tmp_path / "r.json")]) == 2
    err = capsys.readouterr().err
    _one_line_error(err)
    assert "should be" in err and time.monotonic() - t0 < 30
    assert list(tmp_path.iterdir()) == []


def test_15_ranges_are_documented_in_help(capsys):
    assert main(["measure", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for rng in ("1..1000", "up to 10", "1..20", "0..1000", "up to 1 ", "1..2e9", "0..1024"):
        assert rng in text, rng


# ----------------------------------------------------------------------------------------------
# 16. internal errors turned into one-line errors
# ----------------------------------------------------------------------------------------------
def test_16_output_onto_a_symlink_loop(harp, tmp_path, capsys):
    loop = tmp_path / "loop.json"
    os.symlink(loop, loop)
    assert main(["measure", str(harp), "--json", str(loop), "-q"]) == 2
    _one_line_error(capsys.readouterr().err)


@pytest.mark.parametrize("cal", [
    {"model": 3}, {"model": [1, 2]}, {"model": {"a": 1}}, {"photos": "x"},
    {"photos": [1, 2]}, "deep", {"model": None, "photos": [{"path": "harp.png", "n_lines": 8}]},
    {"photos": [{"path": "harp.png", "before": {"mean_line_rms_px": "a"}, "in_sample": {}}]},
])
def test_16_report_refuses_malformed_calibration_reports(harp, tmp_path, capsys, cal):
    p = tmp_path / "cal.json"
    p.write_text('{"schema": "calharp.calibrate/1", "photos": ' + "[" * 5000 + "]" * 5000 + "}"
                 if cal == "deep" else json.dumps({"schema": "calharp.calibrate/1", **cal}))
    assert main(["report", str(harp), "--calibration", str(p), "-o",
                 str(tmp_path / "r.html")]) == 1
    _one_line_error(capsys.readouterr().err)
    assert not (tmp_path / "r.html").exists()


def test_16_report_refuses_malformed_results(harp, tmp_path, capsys):
    r = tmp_path / "r.json"
    assert main(["measure", str(harp), "--json", str(r), "-q"]) == 0
    good = json.loads(r.read_text())
    bad = []
    d = json.loads(json.dumps(good))
    d["images"] = {"a": d["images"][0]}
    bad.append(d)
    d = json.loads(json.dumps(good))
    d["images"][0]["lines"] = [None]
    bad.append(d)
    d = json.loads(json.dumps(good))
    d["images"][0]["lines"] = None
    bad.append(d)
    bad.append("[" * 100_000)
    for x in bad:
        r.write_text(x if isinstance(x, str) else json.dumps(x))
        assert main(["report", str(r), "-o", str(tmp_path / "p.html")]) == 1
        _one_line_error(capsys.readouterr().err)
        assert not (tmp_path / "p.html").exists()


def test_16_chessboard_on_tiny_photos_and_huge_patterns(tmp_path, capsys):
    for w, h in ((1, 1), (3, 3), (5000, 1)):
        p = tmp_path / f"t{w}x{h}.png"
        cv2.imwrite(str(p), np.full((h, w), 128, np.uint8))
        assert main(["chessboard", str(p), str(p), str(p), "--pattern", "9x6", "-o",
                     str(tmp_path / "cv.yml")]) == 1
        err = capsys.readouterr().err
        assert "internal error" not in err and "Traceback" not in err
    assert main(["chessboard", str(p), "--pattern", "100000x100000", "-o",
                 str(tmp_path / "cv.yml")]) == 2
    _one_line_error(capsys.readouterr().err)
    assert not (tmp_path / "cv.yml").exists()


def test_16_out_of_memory_and_no_convergence_are_named(harp, tmp_path, capsys, monkeypatch):
    def bad_alloc(*a, **k):
        raise cv2.error("OpenCV(4.x) error: (-4:Insufficient memory) Failed to allocate "
                        "1234 bytes: std::bad_alloc")

    monkeypatch.setattr(_module("calharp.batch"), "measure_image", bad_alloc)
    assert main(["measure", str(harp), "-q"]) == 1
    err = capsys.readouterr().err
    _one_line_error(err)
    assert "out of memory" in err

    def no_convergence(*a, **k):
        raise np.linalg.LinAlgError("Eigenvalues did not converge")

    monkeypatch.undo()
    monkeypatch.setattr(_module("calharp.calibration"), "calibrate", no_convergence)
    assert main(["calibrate", str(harp), "-o", str(tmp_path / "m.json")]) == 1
    err = capsys.readouterr().err
    _one_line_error(err)
    assert "did not converge" in err and "harp photos" in err


# ----------------------------------------------------------------------------------------------
# 17. the Python API checks what it is given
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw", [{"t": 0}, {"sigma": -1}, {"variant": "x"}, {"lsd_scale": 0},
                                {"m": 0.5}, {"sigma": float("nan")}, {"max_pixels": 0},
                                {"t": "30"}])
def test_17_invalid_measure_params_are_refused_when_built(kw):
    from calharp.pipeline import MeasureParams

    with pytest.raises((ValueError, TypeError)):
        MeasureParams(**kw)


def test_17_measure_refuses_what_is_not_photos_params_or_executor(harp, tmp_path):
    from calharp.batch import measure
    from calharp.io import InputError

    for images in (str(harp).encode(), b"\x89PNG", np.zeros(1000), np.array([[object()]]),
                   12, None):
        with pytest.raises(TypeError):
            measure(images)
    with open(harp, "rb") as fh, pytest.raises(TypeError):
        measure(fh)
    with pytest.raises(InputError, match="empty path"):
        measure("")
    for params in ("x", {"t": 10}):
        with pytest.raises(TypeError, match="MeasureParams"):
            measure(str(harp), params)
    with pytest.raises(TypeError, match="Executor"):
        measure(str(harp), executor="x")
    with pytest.raises(TypeError, match="load_model"):
        measure(str(harp), model=str(tmp_path / "m.json"))


def test_17_calibrate_degree_and_uncertainty_are_checked(harp):
    import calharp

    for degree in (99, 25, 4, 0, "9", True):
        with pytest.raises(ValueError, match="degree"):
            calharp.calibrate([str(harp)], degree=degree)


def test_17_calibrate_says_when_its_model_is_unconstrained_as_the_cli(tmp_path):
    import calharp

    photos = [render(HarpScene(W, H, Strings(n_strings=4),
                               look=Look(noise=0.5, seed=1)).with_corner_shift(-4)).image]
    cal = calharp.calibrate(photos, model="poly", degree=11, validate=0,
                            allow_single_orientation=True, max_uncertainty_px=5.0)
    assert not cal.passed and cal.fit.field_sigma_max_px > 5.0
