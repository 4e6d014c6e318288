"""The command line as a hostile tester uses it: inputs never overwritten, outputs checked before
any work, one bad file never ends a batch, no silent nonsense, one line per problem.

Every test writes in tmp_path only; /dev/null and /dev/zero are only read.
"""

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile

from calharp.cli import main
from calharp.synth import HarpScene, Look, RadialLens, Strings, render

W, H = 480, 360
ROOT = Path(__file__).resolve().parents[1]


def _harp(path, seed=2, angle=0.0, n=4, lens=None):
    scene = HarpScene(W, H, Strings(n_strings=n, angle_deg=angle), lens=lens,
                      look=Look(noise=0.5, seed=seed))
    img = render(scene if lens else scene.with_corner_shift(-6)).image
    cv2.imwrite(str(path), img)
    return path


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    d = tmp_path_factory.mktemp("safety")
    return [_harp(d / f"h{i}.png", seed=i + 1) for i in range(3)]


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    from calharp.models import RadialModel, save_model

    p = tmp_path_factory.mktemp("model") / "m.json"
    save_model(RadialModel((W, H), [-0.01]), p)
    return p


def _copy(src, dest):
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_bytes(Path(src).read_bytes())
    return dest


def _one_line(err):
    lines = [x for x in err.strip().splitlines() if x]
    assert lines and all("Traceback" not in x and "internal error" not in x for x in lines), err
    return lines


# --- data loss ---------------------------------------------------------------------------------


def test_undistort_never_writes_over_an_input_of_the_run(photos, model_file, tmp_path, capsys):
    """`undistort b/a.png a.png -o b` refused b/a.png, then wrote a.png's result over it."""
    b_a = _copy(photos[0], tmp_path / "b" / "a.png")
    a = _copy(photos[1], tmp_path / "a.png")
    before = b_a.read_bytes()
    os.chdir(tmp_path)
    rc = main(["undistort", "--model", str(model_file), "b/a.png", "a.png", "-o", "b"])
    assert rc == 2  # a usage error, before any work
    assert b_a.read_bytes() == before and a.read_bytes() == photos[1].read_bytes()
    assert len(_one_line(capsys.readouterr().err)) == 1


@pytest.mark.parametrize("make_args", [
    lambda p, o: ["measure", str(p[0]), "--json", str(p[0])],
    lambda p, o: ["measure", str(p[0]), str(p[1]), "--csv", str(p[1])],
    lambda p, o: ["calibrate", str(p[0]), str(p[1]), "-o", str(p[1])],
    lambda p, o: ["validate", "--model", str(o), str(p[0]), "--json", str(p[0])],
])
def test_outputs_that_are_inputs_are_refused_before_work(photos, model_file, tmp_path, capsys,
                                                         make_args):
    copies = [_copy(p, tmp_path / p.name) for p in photos]
    before = [c.read_bytes() for c in copies]
    assert main(make_args(copies, model_file)) == 2
    assert "one of the inputs" in capsys.readouterr().err
    assert [c.read_bytes() for c in copies] == before


def test_plots_never_overwrite_photos(photos, tmp_path, capsys):
    """`measure x.png x_lines.png --plot .` overwrote x_lines.png."""
    x = _copy(photos[0], tmp_path / "x.png")
    xl = _copy(photos[1], tmp_path / "x_lines.png")
    before = xl.read_bytes()
    assert main(["measure", str(x), str(xl), "--plot", str(tmp_path)]) == 2
    assert "one of the inputs" in capsys.readouterr().err and xl.read_bytes() == before


def test_outputs_of_one_name_are_refused(photos, model_file, tmp_path, capsys):
    d1 = _copy(photos[0], tmp_path / "d1" / "x.png")
    d2 = _copy(photos[1], tmp_path / "d2" / "x.png")
    out = tmp_path / "out"
    # refused before any work, as a usage error: nothing written, not even the first photo
    assert main(["undistort", "--model", str(model_file), str(d1), str(d2), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "also the output of" in err
    assert not out.exists()
    assert main(["measure", str(d1), str(d2), "--plot", str(tmp_path / "plots")]) == 2
    assert "two outputs" in capsys.readouterr().err


def test_json_through_a_link_and_to_stdout(photos, tmp_path, capsys):
    real = tmp_path / "results" / "r.json"
    real.parent.mkdir()
    real.write_text("{}")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    assert main(["measure", str(photos[0]), "--json", str(link), "-q"]) == 0
    assert link.is_symlink() and json.loads(real.read_text())["schema"] == "calharp.measure/1"
    capsys.readouterr()
    assert main(["measure", str(photos[0]), "--csv", "-"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("path,line,string") and "pooled RMS" not in out  # no table mixed in


def test_calibrate_creates_the_output_folder_before_the_work(photos, tmp_path, capsys):
    """`calibrate -o newdir/m.json` fitted for minutes then failed on the missing folder."""
    out = tmp_path / "new" / "dir" / "m.json"
    # one orientation: the fit is refused, but only after the folder was made up front
    assert main(["calibrate", str(photos[0]), "-o", str(out), "--validate", "0"]) == 1
    assert out.parent.is_dir() and not out.exists()
    _one_line(capsys.readouterr().err.splitlines()[-1])


def test_interrupted_batch_keeps_what_is_done_and_resumes(tmp_path, monkeypatch, capsys):
    import importlib

    cm = importlib.import_module("calharp.batch")  # the runner, whose measure_one runs each photo
    paths = [_harp(tmp_path / f"p{i}.png", seed=i + 5) for i in range(4)]
    real = cm.measure_one
    calls = []

    def dies_on_third(item, *a, **k):
        calls.append(item)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(item, *a, **k)

    monkeypatch.setattr(cm, "measure_one", dies_on_third)
    j = tmp_path / "r.json"
    assert main(["measure", *map(str, paths), "--json", str(j), "-q"]) == 130
    journal = tmp_path / "r.json.journal.jsonl"
    assert not j.exists() and journal.exists()
    recs = [json.loads(x) for x in journal.read_text().splitlines()]
    assert [Path(r["result"]["path"]).name for r in recs[1:]] == ["p0.png", "p1.png"]
    calls.clear()
    monkeypatch.setattr(cm, "measure_one", lambda item, *a, **k: (calls.append(item),
                                                                  real(item, *a, **k))[1])
    assert main(["measure", *map(str, paths), "--json", str(j), "-q", "--resume"]) == 0
    assert [Path(c).name for c in calls] == ["p2.png", "p3.png"]  # the done ones skipped
    resumed = json.loads(j.read_text())
    assert not journal.exists()  # the default journal goes once the JSON is written
    assert main(["measure", *map(str, paths), "--json", str(tmp_path / "full.json"), "-q"]) == 0
    full = json.loads((tmp_path / "full.json").read_text())
    assert resumed["images"] == full["images"] and resumed["summary"] == full["summary"]


def test_resume_refuses_a_journal_of_other_parameters(photos, tmp_path, capsys):
    j = tmp_path / "keep.jsonl"
    assert main(["measure", str(photos[0]), "--journal", str(j), "-q"]) == 0
    assert j.exists()  # an explicit journal is kept
    assert main(["measure", str(photos[0]), "--journal", str(j), "--resume", "-t", "10",
                 "-q"]) == 1
    assert "other measurement parameters" in capsys.readouterr().err
    assert main(["measure", str(photos[0]), "--resume"]) == 2


# --- a bad file never ends the batch -----------------------------------------------------------


def _bad_files(d):
    d.mkdir(exist_ok=True)
    out = []
    for ext in (".pgm", ".ppm", ".bmp", ".webp"):
        (d / f"empty{ext}").write_bytes(b"")
        out.append(d / f"empty{ext}")
    nan = np.full((H, W), 120.0, np.float32)
    nan[10:50, 10:50] = np.nan
    tifffile.imwrite(d / "nan.tif", nan)
    out.append(d / "nan.tif")
    (d / "huge.hdr").write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 50000 +X 50000\n")
    out.append(d / "huge.hdr")
    return out


def test_measure_a_folder_with_bad_files(photos, tmp_path, capsys):
    d = tmp_path / "mixed"
    bad = _bad_files(d)
    _copy(photos[0], d / "good.png")
    j = tmp_path / "r.json"
    rc = main(["measure", str(d), "/dev/null", "/dev/zero", str(d / "huge.hdr"), "--json",
               str(j), "-q"])
    assert rc == 1
    err = _one_line(capsys.readouterr().err)
    res = json.loads(j.read_text())
    by = {Path(im["path"]).name: im for im in res["images"]}
    assert by["good.png"]["error"] is None and by["good.png"]["summary"]["n_lines"] == 8
    assert "not a regular file" in by["null"]["error"] and "not a regular file" in by["zero"][
        "error"]
    assert "NaN" in by["nan.tif"]["error"] and "above the limit" in by["huge.hdr"]["error"]
    assert res["summary"]["n_failed"] == len(res["images"]) - 1 == len(bad) - 1 + 3
    assert len(err) == res["summary"]["n_failed"]  # one line per bad file, once


def test_api_records_a_nan_array(photos):
    from calharp import measure

    nan = np.full((H, W), 100.0)
    nan[:20, :20] = np.nan
    res = measure([str(photos[0]), nan], on_error="record")
    assert res.images[0].error is None and "NaN" in res.images[1].error


def test_undistort_and_calibrate_survive_bad_files(photos, model_file, tmp_path, capsys):
    d = tmp_path / "mixed"
    _bad_files(d)
    _copy(photos[0], d / "good.png")
    empty = tmp_path / "emptyfolder"
    empty.mkdir()
    out = tmp_path / "out"
    rc = main(["undistort", "--model", str(model_file), str(d), str(empty), "-o", str(out),
               "-q"])
    assert rc == 1 and (out / "good.png").exists()
    err = _one_line(capsys.readouterr().err)
    assert any("folder" in x for x in err)
    rc = main(["calibrate", str(d), "-o", str(tmp_path / "m.json"), "--validate", "0"])
    err = capsys.readouterr().err
    assert "internal error" not in err and "Traceback" not in err
    assert err.count("empty.bmp") == 1  # each bad file reported once


def test_undistort_frames_are_bounded(photos, tmp_path):
    from calharp.io import InputError
    from calharp.models import RadialModel
    from calharp.undistort import undistort_file

    with pytest.raises(InputError, match="more than 4 times the photo"):
        undistort_file(photos[0], tmp_path / "o.png", RadialModel((W, H), [2.0]), fit="all")

    class Shear:  # a valid correction whose corrected frame holds no frame-aligned box
        image_size = (W, H)

        def undistort(self, xy):
            xy = np.asarray(xy, float)
            return np.column_stack([xy[:, 0] + 2 * xy[:, 1], xy[:, 1]])

        def distort(self, xy):
            xy = np.asarray(xy, float)
            return np.column_stack([xy[:, 0] - 2 * xy[:, 1], xy[:, 1]])

    with pytest.raises(InputError, match="no valid region"):
        undistort_file(photos[0], tmp_path / "o.png", Shear(), fit="valid")
    assert not (tmp_path / "o.png").exists()


def test_disk_full_is_one_line(photos, tmp_path, monkeypatch, capsys):
    import calharp.io

    def full(src, dst):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(calharp.io.os, "replace", full)
    assert main(["measure", str(photos[0]), "--json", str(tmp_path / "r.json"), "-q"]) == 1
    err = _one_line(capsys.readouterr().err)
    assert len(err) == 1 and "no space left" in err[0]
    # no temporary file; the measured photos are kept in the journal for --resume
    assert [p.name for p in tmp_path.iterdir()] == ["r.json.journal.jsonl"]


@pytest.mark.slow
def test_closed_stdout_ends_quietly(photos):
    """`calharp measure ... | head` gave an internal BrokenPipeError."""
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    p = subprocess.Popen([sys.executable, "-m", "calharp", "measure", *map(str, photos)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    p.stdout.close()  # the reader is gone before the table is printed
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 141
    assert "Traceback" not in err and "BrokenPipe" not in err and "internal" not in err


def test_synth_size_is_bounded(tmp_path, capsys):
    assert main(["synth", str(tmp_path / "s.png"), "--width", "200000"]) == 2
    assert "--width: should be" in capsys.readouterr().err
    assert main(["synth", str(tmp_path / "s.png"), "--width", "20000", "--height",
                 "20000"]) == 2
    assert "Mpx to render" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


# --- silent wrong results --------------------------------------------------------------------


def test_calibrate_refuses_its_own_absurd_uncertainty(tmp_path, capsys):
    """4 photos of 1 string made a model whose own predicted uncertainty was 399 px, exit 0."""
    lens = RadialLens.for_corner_shift(W, H, -8)
    paths = []
    for a in (0, 45, 90, 135):
        img = render(HarpScene(W, H, Strings(n_strings=1, angle_deg=a, string_width_px=5),
                               lens=lens, look=Look(noise=0.5, seed=a + 1))).image
        cv2.imwrite(str(tmp_path / f"one{a}.png"), img)
        paths.append(str(tmp_path / f"one{a}.png"))
    out = tmp_path / "m.json"
    assert main(["calibrate", *paths, "-o", str(out), "--validate", "0"]) == 1
    err = capsys.readouterr().err
    # (one string per photo makes no orientation: the radial model is tried, and refused)
    assert "refused" in err and "uncertainty" in err and not out.exists()
    assert "no orientation of 2 or more strings" in err
    assert "is this a harp photo" in err  # one string per photo is not a harp


def test_a_non_harp_photo_is_warned(tmp_path, capsys):
    """A portrait's two stray lines scored "2 lines, RMS 0.27 px" with no warning."""
    rng = np.random.default_rng(0)
    img = np.clip(150 + 20 * rng.standard_normal((600, 800)), 0, 255).astype(np.uint8)
    img = cv2.GaussianBlur(img, (0, 0), 6)
    cv2.rectangle(img, (200, 150), (206, 420), 40, -1)  # two short dark bars, not strings
    cv2.rectangle(img, (500, 180), (505, 430), 40, -1)
    p = tmp_path / "portrait.png"
    cv2.imwrite(str(p), img)
    assert main(["measure", str(p), "--min-length", "100", "-q"]) == 0
    err = capsys.readouterr().err
    assert "harp strings cross most of the frame" in err


def test_undistort_keeps_a_nan_patch_local(tmp_path):
    from calharp.models import RadialModel
    from calharp.undistort import undistort_image

    img = np.tile(np.linspace(0, 1, W), (H, 1))
    img[100:110, 100:110] = np.nan
    res = undistort_image(img, RadialModel((W, H), [-0.02]))
    nan = np.isnan(res.image)
    assert 50 <= nan.sum() <= 2000  # about the patch, not the whole image
    ys, xs = np.nonzero(nan)
    assert 80 <= ys.min() and ys.max() <= 130 and 80 <= xs.min() and xs.max() <= 130


def test_undistort_refuses_large_map_errors():
    from calharp.undistort import undistort_image

    class Wobbly:  # varies far too fast for the 16 px grid of the map
        image_size = (W, H)

        def undistort(self, xy):
            return np.asarray(xy, float)

        def distort(self, xy):
            xy = np.asarray(xy, float)
            return xy + 30 * np.sin(xy / 3.0)

    with pytest.raises(ValueError, match="interpolated map is off"):
        undistort_image(np.zeros((H, W)), Wobbly())


# --- consistency ------------------------------------------------------------------------------


def test_text_and_json_count_the_same_photos(photos, tmp_path, capsys):
    j = tmp_path / "r.json"
    assert main(["measure", str(photos[0]), str(tmp_path / "missing.png"), "--json",
                 str(j)]) == 1
    out = capsys.readouterr().out
    d = json.loads(j.read_text())["summary"]
    assert f"1 of {d['n_images']} photos measured ({d['n_failed']} failed)" in out


def test_validate_options_and_schema(photos, model_file, tmp_path, capsys):
    j, c, plots = tmp_path / "v.json", tmp_path / "v.csv", tmp_path / "plots"
    assert main(["validate", "--model", str(model_file), str(photos[0]), "--json", str(j),
                 "--csv", str(c), "--plot", str(plots), "-q", "--scale-model"]) == 0
    assert capsys.readouterr().out == ""  # -q
    d = json.loads(j.read_text())
    assert d["schema"] == "calharp.validate/1" and d["calharp_version"] and d["lines"] == "edges"
    assert c.read_text().splitlines()[0].startswith("path,n_lines,rms_before_px")
    assert (plots / f"{photos[0].stem}_residuals.png").exists()


@pytest.mark.parametrize("cmd", ["validate", "undistort"])
def test_options_that_errors_suggest_exist(cmd):
    from calharp.cli import build_parser

    a = build_parser(cmd).parse_args([cmd, "--model", "m.json", "x.png", "--scale-model",
                                      "--camera-id", "2"] + (["-o", "o"] if cmd == "undistort"
                                                             else []))
    assert a.scale_model and a.camera_id == 2


def test_degree_is_limited_to_11(photos, tmp_path, capsys):
    assert main(["calibrate", str(photos[0]), "-o", str(tmp_path / "m.json"),
                 "--degree", "15"]) == 2
    assert "3 to 11" in capsys.readouterr().err


def test_synth_truth_carries_its_schema_and_version(tmp_path):
    t = tmp_path / "t.json"
    assert main(["synth", str(tmp_path / "s.png"), "--truth", str(t), "--width", "200",
                 "--height", "150", "--strings", "2"]) == 0
    d = json.loads(t.read_text())
    assert d["schema"] == "calharp.synth/1" and d["calharp_version"]


def test_calibrate_prints_each_warning_once_as_a_plain_line(tmp_path, capsys):
    lens = RadialLens.for_corner_shift(W, H, -10)
    paths = [str(_harp(tmp_path / f"o{a}.png", seed=a + 1, angle=a, n=6, lens=lens))
             for a in (0, 90)]
    main(["calibrate", *paths, "-o", str(tmp_path / "m.json"), "--model", "poly",
          "--degree", "5"])
    captured = capsys.readouterr()
    err = captured.err
    assert "UserWarning" not in err and "warnings.warn" not in err
    warned = [x for x in err.splitlines() if "warning:" in x]
    assert len(warned) == len(set(warned)) and warned
    assert "held-out: corrected by a model fitted without" in captured.out  # what was held out


def test_progress_lines_when_not_a_terminal(monkeypatch, capsys):
    from types import SimpleNamespace

    from calharp.cli.options import Progress

    monkeypatch.setattr(Progress, "DELAY_S", 0.0)
    bar = Progress(2, "measure")
    bar(SimpleNamespace(path="a.png", error=None))
    bar(SimpleNamespace(path="b.png", error="bad"))
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("calharp measure: 1/2 done a.png") and "2/2 failed b.png" in err[1]
    quiet = Progress(2, "measure", quiet=True)
    quiet(SimpleNamespace(path="a.png", error=None))
    assert capsys.readouterr().err == ""
