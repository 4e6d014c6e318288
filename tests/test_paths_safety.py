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

from calharp.cli import main
from calharp.io import ImageData
from calharp.models import save_model
from calharp.models.radial import RadialModel
from calharp.synth import render_harp

W, H = 480, 360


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
    cv2.imwrite(str(p), render_harp(W, H, n_strings=4, corner_shift_px=-6, noise=0.5,
                                    seed=2).image)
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
    from calharp.measure import measure

    elsewhere = tmp_path / "worker"
    elsewhere.mkdir()
    # a different photo of the same name where the worker runs
    cv2.imwrite(str(elsewhere / "harp.png"), render_harp(W, H, n_strings=4, noise=0.5,
                                                         seed=9, k1=-0.05).image)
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
