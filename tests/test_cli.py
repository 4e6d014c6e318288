import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from calharp.cli import main
from calharp.synth import HarpScene, Look, Strings, render


@pytest.fixture(scope="module")
def harp_png(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    p = d / "harp.png"
    scene = HarpScene(800, 600, Strings(n_strings=5), look=Look(noise=0.5, seed=3))
    cv2.imwrite(str(p), render(scene.with_corner_shift(-15)).image)
    return p


def test_measure_writes_json_csv_plots(harp_png, tmp_path, capsys):
    j, c, plots = tmp_path / "r.json", tmp_path / "r.csv", tmp_path / "plots"
    before = harp_png.read_bytes()
    rc = main(["measure", str(harp_png), "--json", str(j), "--csv", str(c), "--plot", str(plots)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "pooled RMS" in out and "d_max" in out
    d = json.loads(j.read_text())
    assert d["schema"] == "calharp.measure/1"
    im = d["images"][0]
    assert im["error"] is None and im["width"] == 800 and im["height"] == 600
    assert im["summary"]["n_lines"] == len(im["lines"]) == 10
    ln = im["lines"][0]
    for key in ("id", "string", "polarity", "n_points", "length_px", "angle_deg", "rms_px",
                "rms_raw_px", "max_px", "peak_to_peak_px", "points"):
        assert key in ln
    rows = c.read_text().splitlines()
    assert len(rows) == 11 and rows[0].startswith("path,line,string")
    assert (plots / "harp_lines.png").exists() and (plots / "harp_residuals.png").exists()
    assert harp_png.read_bytes() == before  # inputs never modified


def test_batch_with_bad_files(harp_png, tmp_path, capsys):
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"\xff\xd8garbage")
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((200, 300), 90, np.uint8))
    j = tmp_path / "r.json"
    rc = main(["measure", str(bad), str(harp_png), str(blank), str(tmp_path / "no.png"),
               "--json", str(j)])
    assert rc == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3
    assert all(line.startswith("calharp measure: ") for line in err)
    assert "Traceback" not in "\n".join(err)
    d = json.loads(j.read_text())
    errors = [im["error"] for im in d["images"]]
    assert errors[1] is None and len(d["images"][1]["lines"]) == 10
    assert "truncated JPEG" in errors[0] and "uniform" in errors[2] and "no such" in errors[3]
    assert d["summary"]["n_failed"] == 3


def test_usage_errors(capsys):
    assert main([]) == 2
    assert main(["measure"]) == 2
    assert main(["measure", "x.png", "-t", "0.5"]) == 2
    assert "subsample: should be >= 1 and <= 1000" in capsys.readouterr().err
    assert main(["frobnicate"]) == 2


def test_no_string_and_pixel_limit(harp_png, tmp_path, capsys):
    noise = tmp_path / "noise.png"
    rng = np.random.default_rng(1)
    cv2.imwrite(str(noise), np.clip(120 + rng.normal(0, 4, (300, 400)), 0, 255).astype(np.uint8))
    assert main(["measure", str(noise)]) == 1
    assert "no string edge found" in capsys.readouterr().err
    assert main(["measure", str(harp_png), "--max-pixels", "1000"]) == 1
    assert "--max-pixels" in capsys.readouterr().err


def test_synth_command(tmp_path):
    out, truth = tmp_path / "s.png", tmp_path / "s.json"
    rc = main(["synth", str(out), "--truth", str(truth), "--width", "400", "--height", "300",
               "--strings", "3", "--corner-shift", "-5"])
    assert rc == 0
    assert cv2.imread(str(out), cv2.IMREAD_UNCHANGED).shape == (300, 400)
    assert json.loads(truth.read_text())["schema"] == "calharp.synth/1"


def test_python_m_calharp_help():
    r = subprocess.run([sys.executable, "-m", "calharp", "measure", "--help"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "straightness" in r.stdout


def test_measure_a_folder(harp_png, tmp_path, capsys):
    d = tmp_path / "photos"
    d.mkdir()
    (d / "a.png").write_bytes(harp_png.read_bytes())
    (d / "notes.txt").write_text("not a photo")
    j = tmp_path / "r.json"
    assert main(["measure", str(d), "--json", str(j), "-q"]) == 0
    imgs = json.loads(j.read_text())["images"]
    assert [im["path"] for im in imgs] == [str(d / "a.png")]


def test_the_version_is_written_once(capsys):
    # pyproject.toml reads calharp.__version__ (dynamic); the install's metadata, --version
    # and the package agree
    import importlib.metadata
    import tomllib
    from pathlib import Path

    import calharp

    project = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml")
                            .read_text())["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"calharp {calharp.__version__}"
    assert importlib.metadata.version("calharp") == calharp.__version__
