"""The one runner of photos (calharp.batch.measure) under every command that measures photos.

measure, calibrate, validate, compare and report all measure through ``measure()``: the same
outputs with ``--jobs 2`` (worker processes) as in this process, a journal written as each
photo is done, and an interrupted run continued by ``--resume`` to the outputs of an
uninterrupted one, without measuring again the photos the journal holds. The per-photo hook
(``keep=``) gets each decoded photo once; output clashes are usage errors before any work.
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import numpy as np
import pytest
from pages import differences_beyond_last_digit

from calharp.cli import main
from calharp.synth import HarpScene, Look, Strings, render

W, H = 480, 360
ANGLES = (0, 45, 90, 135)


def _write(path: Path, img: np.ndarray) -> Path:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)
    return path


@pytest.fixture(scope="module")
def harps(tmp_path_factory) -> tuple[list[Path], Path]:
    """Four small harps in four orientations through one barrel lens, and a model of it."""
    d = tmp_path_factory.mktemp("harps")
    scene = HarpScene(W, H, Strings(n_strings=8), look=Look(noise=0.5)).with_corner_shift(-8.0)
    paths = [_write(d / f"h{a:03d}.png",
                    render(scene.with_strings(angle_deg=a).with_look(seed=k + 1)).image)
             for k, a in enumerate(ANGLES)]
    model = d / "model.json"
    assert main(["calibrate", *map(str, paths), "-o", str(model), "--validate", "0",
                 "-q"]) == 0
    return paths, model


def _commands(paths: list[Path], model: Path, out: Path) -> dict[str, tuple[list[str], Path]]:
    """Each command that measures photos: its command line (writing ``out``) and the output
    compared between runs."""
    ps = [str(p) for p in paths]
    return {
        "measure": (["measure", *ps, "--json", str(out / "m.json")], out / "m.json"),
        "calibrate": (["calibrate", *ps, "-o", str(out / "cal_model.json"), "--json",
                       str(out / "cal.json"), "--validate", "0"], out / "cal.json"),
        "validate": (["validate", "--model", str(model), *ps, "--json", str(out / "v.json")],
                     out / "v.json"),
        "compare": (["compare", "--model", str(model), *ps, "--json", str(out / "c.json")],
                    out / "c.json"),
        "report": (["report", *ps, "--model", str(model), "-o", str(out / "r.html")],
                   out / "r.html"),
    }


COMMANDS = ["measure", "calibrate", "validate", "compare", "report"]
# every command in the full suite, measure alone in the fast loop (-m "not slow")
MEASURE_FAST = [c if c == "measure" else pytest.param(c, marks=pytest.mark.slow) for c in COMMANDS]


def _content(path: Path, root: Path) -> str:
    """An output as compared: its text with its folder ``root`` and the page's date taken out."""
    import re

    text = path.read_text(encoding="utf-8").replace(str(root), "<root>")
    return re.sub(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d", "<date>", text)


def _run(argv: list[str], *extra: str) -> int:
    return main([*argv, "-q", *extra])


@pytest.mark.slow
@pytest.mark.parametrize("command", COMMANDS)
def test_jobs_2_gives_the_outputs_of_one_process(harps, tmp_path, command):
    paths, model = harps
    one = _commands(paths, model, tmp_path / "one")[command]
    two = _commands(paths, model, tmp_path / "two")[command]
    assert _run(one[0], "--jobs", "1") == 0
    assert _run(two[0], "--jobs", "2") == 0
    assert _content(one[1], tmp_path / "one") == _content(two[1], tmp_path / "two")


@pytest.mark.parametrize("command", MEASURE_FAST)
def test_journal_and_resume_continue_an_interrupted_run(harps, tmp_path, monkeypatch, capsys,
                                                        command):
    """The run is interrupted while measuring its third photo: the journal holds the first
    two; --resume measures only the last two and writes what an uninterrupted run writes."""
    paths, model = harps
    whole = _commands(paths, model, tmp_path / "whole")[command]
    assert _run(whole[0], "--jobs", "1") == 0
    argv, out = _commands(paths, model, tmp_path / "cut")[command]
    journal = tmp_path / "cut" / "j.jsonl"
    batch = importlib.import_module("calharp.batch")
    real = batch.measure_one
    calls: list[str] = []

    def dies_on_third(item, *a, **k):
        calls.append(Path(item).name)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(item, *a, **k)

    monkeypatch.setattr(batch, "measure_one", dies_on_third)
    assert _run(argv, "--jobs", "1", "--journal", str(journal)) == 130
    assert not out.exists()
    recs = [json.loads(x) for x in journal.read_text().splitlines()]
    assert recs[0]["schema"] == "calharp.journal/1" and "parameters" in recs[0]
    assert [Path(r["result"]["path"]).name for r in recs[1:]] == ["h000.png", "h045.png"]
    calls.clear()
    monkeypatch.setattr(batch, "measure_one", lambda item, *a, **k: (
        calls.append(Path(item).name), real(item, *a, **k))[1])
    capsys.readouterr()
    assert _run(argv, "--jobs", "1", "--journal", str(journal), "--resume") == 0
    assert calls == ["h090.png", "h135.png"]  # the journal's photos are not measured again
    assert _content(out, tmp_path / "cut") == _content(whole[1], tmp_path / "whole")


@pytest.mark.parametrize("command", MEASURE_FAST)
def test_the_default_journal_is_beside_the_output_and_removed(harps, tmp_path, command):
    paths, model = harps
    argv, out = _commands(paths, model, tmp_path)[command]
    assert _run(argv, "--jobs", "1") == 0
    assert out.exists() and not list(tmp_path.glob("*.journal.jsonl"))


@pytest.mark.parametrize("command", ["measure", "validate", "compare"])
def test_resume_without_a_journal_is_a_usage_error(harps, tmp_path, capsys, command):
    paths, model = harps
    argv, _out = _commands(paths, model, tmp_path)[command]
    argv = argv[: argv.index("--json")]  # no output file: no journal beside it
    assert _run(argv, "--resume") == 2
    assert "--resume needs a journal" in capsys.readouterr().err


def test_report_of_a_results_file_refuses_resume(harps, tmp_path, capsys):
    paths, _model = harps
    res = tmp_path / "m.json"
    assert main(["measure", str(paths[0]), "--json", str(res), "-q"]) == 0
    assert main(["report", str(res), "-o", str(tmp_path / "r.html"), "--resume"]) == 2
    assert "not measured again" in capsys.readouterr().err


def test_the_hook_gets_each_decoded_photo_once(harps, monkeypatch):
    """``keep`` is called with the decoded photo where it was measured; the photo is read
    once (the report's picture made from it), and its value comes back in ``kept``."""
    import calharp.batch as batch
    import calharp.io as cio

    paths, _model = harps
    reads: list[str] = []
    real = cio.as_image_data

    def counting(item, *a, **k):
        if isinstance(item, (str, Path)):
            reads.append(Path(item).name)
        return real(item, *a, **k)

    monkeypatch.setattr(batch, "as_image_data", counting)
    res = batch.measure([*map(str, paths[:2]), str(paths[0].parent / "missing.png")],
                        keep=_shape_of)
    assert reads == ["h000.png", "h045.png", "missing.png"]
    assert res.kept == [(H, W), (H, W), None]
    assert res.images[2].error is not None
    assert batch.measure(str(paths[0])).kept is None


def _shape_of(img, result):
    assert result.width == img.width and result.height == img.height
    return img.gray.shape


def test_compare_and_harp_doubts_are_library_functions(harps):
    """compare() gives the JSON calharp compare writes; harp_doubts is structured."""
    from calharp import load_model, measure
    from calharp.comparison import compare
    from calharp.quality import harp_doubts

    paths, model = harps
    m = load_model(model)
    res = measure([str(paths[0])])
    cmp = compare(res, [m, m], model_names=["a.json", "b/a.json"])
    assert cmp.labels == ["a.json", "b/a.json"]
    # the same model twice: identical figures, no field difference
    assert cmp.pooled(0) == cmp.pooled(1)
    assert cmp.fields[0].difference.max_px < 1e-9
    d = cmp.to_dict()
    assert d["schema"] == "calharp.compare/1" and list(d["pooled"]) == cmp.labels
    assert cmp.pooled(0).mean_line_rms_px < 0.2 * res.summary.mean_line_rms_px
    assert harp_doubts(res.images[0]) == []
    # one string: only one pair of edges
    r = measure(render(HarpScene(W, H, Strings(n_strings=1), look=Look(seed=3))).image).images[0]
    # the default reach of the pairing: max(20 px, 3% of the frame's diagonal)
    reach = max(20.0, 0.03 * float(np.hypot(W, H)))
    assert [(d.code, d.figures) for d in harp_doubts(r)] == [
        ("few_strings", {"n_paired": 1, "n_lines": 2, "string_reach_px": reach})]
    # strings crossing a third of the frame: lines under half its smaller side
    short = np.full((H, W), 200, np.uint8)
    short[:160] = render(HarpScene(W, 160, Strings(n_strings=3), look=Look(seed=3))).image
    (d,) = harp_doubts(measure(short).images[0])
    assert d.code == "short_lines" and d.figures["side_px"] == H
    assert 120 < d.figures["longest_px"] < 160


def test_undistort_output_clashes_are_usage_errors_before_any_work(harps, tmp_path, capsys):
    paths, model = harps
    d1, d2 = tmp_path / "d1" / "x.png", tmp_path / "d2" / "x.png"
    for p in (d1, d2):
        p.parent.mkdir()
        p.write_bytes(paths[0].read_bytes())
    out = tmp_path / "out"
    assert main(["undistort", "--model", str(model), str(d1), str(d2), "-o", str(out)]) == 2
    assert "also the output of" in capsys.readouterr().err and not out.exists()
    before = d1.read_bytes()
    assert main(["undistort", "--model", str(model), str(d1), "-o", str(d1.parent)]) == 2
    assert "overwrite an input" in capsys.readouterr().err and d1.read_bytes() == before
    assert sorted(p.name for p in d1.parent.iterdir()) == ["x.png"]


@pytest.mark.parametrize("command", COMMANDS)
def test_an_output_that_is_a_photo_is_refused_before_any_work(harps, tmp_path, capsys,
                                                              monkeypatch, command):
    paths, model = harps
    photo = tmp_path / "p.png"
    photo.write_bytes(paths[0].read_bytes())
    batch = importlib.import_module("calharp.batch")
    monkeypatch.setattr(batch, "measure_one", _never)
    argv, _out = _commands([photo, *paths[1:]], model, tmp_path)[command]
    flag = "-o" if command in ("report",) else "--json"
    argv[argv.index(flag) + 1] = str(photo)
    before = photo.read_bytes()
    assert _run(argv) == 2
    assert "one of the inputs" in capsys.readouterr().err and photo.read_bytes() == before


def _never(*a, **k):
    raise AssertionError("a photo was measured before the outputs were checked")


def _clashes(paths: list[Path], model: Path, t: Path) -> list[tuple[str, list[str]]]:
    """For every command, command lines whose outputs clash: an output that is an input, two
    outputs on one path."""
    p0, p1 = str(paths[0]), str(paths[1])
    m, x = str(model), str(t / "x.json")
    ps = [str(p) for p in paths]
    return [
        ("measure: --json is a photo", ["measure", p0, p1, "--json", p1]),
        ("measure: --json and --csv one file", ["measure", p0, "--json", x, "--csv", x]),
        ("measure: --journal is the --json", ["measure", p0, "--json", x, "--journal", x]),
        ("measure: --json is the model", ["measure", p0, "--model", m, "--json", m]),
        ("calibrate: -o is a photo", ["calibrate", *ps, "-o", p1]),
        ("calibrate: -o and --json one file", ["calibrate", *ps, "-o", x, "--json", x]),
        ("validate: --json is the model", ["validate", "--model", m, p0, "--json", m]),
        ("validate: --json and --csv one file",
         ["validate", "--model", m, p0, "--json", x, "--csv", x]),
        ("compare: --json is the model", ["compare", "--model", m, p0, "--json", m]),
        ("compare: --json is the journal",
         ["compare", "--model", m, p0, "--json", x, "--journal", x]),
        ("report: -o is a photo", ["report", p0, "-o", p0]),
        ("report: -o is the model", ["report", p0, "--model", m, "-o", m]),
        ("report: -o is the journal", ["report", p0, "-o", x, "--journal", x]),
        ("undistort: -o is the photos' folder", ["undistort", "--model", m, p0, "-o",
                                                 str(paths[0].parent)]),
        ("export: -o is the model", ["export", "--model", m, "--to", "opencv", "-o",
                                     str(model.with_suffix(".json"))]),
        ("chessboard: -o is a photo", ["chessboard", p0, p1, p1, "--pattern", "9x6", "-o",
                                       str(t / "c.yml"), "--json", p0]),
        ("chessboard: -o and --json one file", ["chessboard", p0, p1, "--pattern", "9x6",
                                                "-o", str(t / "c.json"), "--json",
                                                str(t / "c.json")]),
        ("synth: --truth is the image", ["synth", str(t / "s.png"), "--truth",
                                         str(t / "s.png")]),
    ]


def test_every_output_clash_of_every_command_is_a_usage_error_before_any_work(
        harps, tmp_path, monkeypatch, capsys):
    """README: exit 2 for "an output that is one of the inputs, a folder, or shared by two
    outputs: checked before any work". No photo is measured, no file written or changed."""
    paths, model = harps
    batch = importlib.import_module("calharp.batch")
    monkeypatch.setattr(batch, "measure_one", _never)
    before = {p: p.read_bytes() for p in [*paths, model]}
    for what, argv in _clashes(paths, model, tmp_path):
        assert main([*argv, "-q"] if argv[0] not in ("export", "chessboard", "synth")
                    else argv) == 2, what
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err, (what, err)
        assert not list(tmp_path.iterdir()), what
        assert {p: p.read_bytes() for p in before} == before, what


def test_report_is_a_library_function_through_the_runner(harps, tmp_path):
    """report() measures through the one runner (the pictures kept from the decoded photos),
    and gives the page of a MeasureResult or of its saved dictionary alike."""
    import datetime as dt

    from calharp import load_model, measure
    from calharp.report import keep_photo, report, report_data

    paths, model = harps
    m = load_model(model)
    when = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)
    ps = [str(p) for p in paths[:2]]
    page = report(ps, model=m, generated=when)
    res = measure(ps, keep=keep_photo)
    assert all(k is not None for k in res.kept)
    assert report(res, model=m, generated=when) == page
    # the saved results file's dictionary (its photos read from disk): the same page, up to
    # the last digit of the figures of the lines corrected from its rounded raw points
    saved = report(report_data(res), model=m, generated=when)
    assert differences_beyond_last_digit(saved, page) == []
    # and exactly the page of the results it reads back
    from calharp.results import MeasureResult

    assert report(MeasureResult.from_dict(report_data(res)), model=m, generated=when) == saved
    assert page.count('<section class="photo"') == 2


# -- measure --plot: each photo decoded once ----------------------------------------------------
def _digest(data) -> str:
    import hashlib

    return hashlib.sha1(np.ascontiguousarray(data)).hexdigest()


def _pixels(path: Path) -> np.ndarray:
    import cv2

    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


def _decode_counter(monkeypatch) -> list[str]:
    """Every decoding of a photo's bytes in this process (cv2.imdecode: calharp.io's reader and
    plot.shown_plane's reduced JPEG), as the digest of the bytes decoded."""
    import cv2

    seen: list[str] = []
    real = cv2.imdecode

    def counting(buf, flags, *a):
        seen.append(_digest(buf))
        return real(buf, flags, *a)

    monkeypatch.setattr(cv2, "imdecode", counting)
    return seen


def test_measure_plot_decodes_each_photo_once(harps, tmp_path, monkeypatch):
    """``measure --plot`` draws each photo's picture from what the runner's ``keep`` hook
    kept where the photo was decoded (plot.keep_backdrop): one decoding per photo, and the
    pictures those of the photo read again for them (the way before), pixel for pixel."""
    from calharp.batch import measure
    from calharp.io import read_image
    from calharp.plot import plot_lines

    paths, _ = harps
    ps = [str(p) for p in paths[:2]]
    digest = {_digest(np.frombuffer(p.read_bytes(), np.uint8)): p.name for p in paths}
    seen = _decode_counter(monkeypatch)
    out = tmp_path / "plots"
    assert _run(["measure", *ps, "--plot", str(out)]) == 0
    assert sorted(digest.get(d, d) for d in seen) == ["h000.png", "h045.png"]
    for r in measure(ps).images:  # the same results, each photo read again for its picture
        stem = Path(str(r.path)).stem
        again = plot_lines(r, read_image(str(r.path)).gray, tmp_path / f"{stem}_again.png")
        assert np.array_equal(_pixels(out / f"{stem}_lines.png"), _pixels(again)), stem


@pytest.mark.slow
def test_measure_plot_resume_decodes_a_journal_photo_only_to_draw_it(harps, tmp_path,
                                                                      monkeypatch):
    """With ``--resume`` a photo the journal holds is not measured; it is decoded once, to be
    drawn (its raw points recorded by the journal), and the others once where they are
    measured: the pictures of an uninterrupted run."""
    paths, _ = harps
    ps = [str(p) for p in paths[:3]]
    digest = {_digest(np.frombuffer(p.read_bytes(), np.uint8)): p.name for p in paths}
    seen = _decode_counter(monkeypatch)
    whole, resumed, journal = tmp_path / "whole", tmp_path / "resumed", tmp_path / "j.jsonl"
    assert _run(["measure", *ps, "--plot", str(whole)]) == 0
    assert _run(["measure", *ps[:2], "--journal", str(journal), "--raw-points",
                 "--json", str(tmp_path / "r1.json")]) == 0
    seen.clear()
    assert _run(["measure", *ps, "--journal", str(journal), "--resume",
                 "--json", str(tmp_path / "r2.json"), "--plot", str(resumed)]) == 0
    assert sorted(digest.get(d, d) for d in seen) == ["h000.png", "h045.png", "h090.png"]
    for p in paths[:3]:
        for kind in ("lines", "residuals"):
            assert np.array_equal(_pixels(resumed / f"{p.stem}_{kind}.png"),
                                  _pixels(whole / f"{p.stem}_{kind}.png")), (p.name, kind)


_SITECUSTOMIZE = '''
import hashlib, os
import cv2
import numpy as np

_real = cv2.imdecode


def _counting(buf, flags, *a):
    with open(os.environ["CALHARP_TEST_DECODES"], "a") as f:
        f.write(f"{os.getpid()} {hashlib.sha1(np.ascontiguousarray(buf)).hexdigest()}\\n")
    return _real(buf, flags, *a)


cv2.imdecode = _counting
'''


@pytest.mark.slow
def test_measure_plot_jobs_2_decodes_each_photo_once_in_its_worker(harps, tmp_path):
    """With ``--jobs 2`` each photo is decoded once, in the worker process that measures it,
    never in the batch's own process; the pictures are those of ``--jobs 1``. (The decoder is
    counted in every process of the run by a sitecustomize module on its PYTHONPATH.)"""
    import os
    import subprocess
    import sys

    paths, _ = harps
    ps = [str(p) for p in paths]
    digest = {_digest(np.frombuffer(p.read_bytes(), np.uint8)): p.name for p in paths}
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(_SITECUSTOMIZE)
    log = tmp_path / "decodes.txt"
    env = {**os.environ, "CALHARP_TEST_DECODES": str(log),
           "PYTHONPATH": os.pathsep.join([str(hook), *filter(None, [os.environ.get(
               "PYTHONPATH")])])}
    two, one = tmp_path / "two", tmp_path / "one"
    proc = subprocess.Popen([sys.executable, "-m", "calharp", "measure", *ps, "--plot",
                             str(two), "--jobs", "2", "-q"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    rows = [line.split() for line in log.read_text().splitlines()]
    assert sorted(digest.get(d, d) for _, d in rows) == sorted(p.name for p in paths)
    # every decoding in a worker process, none in the batch's own
    assert str(proc.pid) not in {pid for pid, _ in rows}
    assert _run(["measure", *ps, "--plot", str(one)]) == 0
    for p in paths:
        for kind in ("lines", "residuals"):
            assert np.array_equal(_pixels(two / f"{p.stem}_{kind}.png"),
                                  _pixels(one / f"{p.stem}_{kind}.png")), (p.name, kind)


def test_report_of_a_measurement_does_not_go_through_its_json(harps, monkeypatch):
    """report() renders the results themselves: a MeasureResult's page is built without its
    JSON form (no rounding of its points), from the same objects as a saved file's."""
    from calharp import measure
    from calharp.report import report
    from calharp.results import ImageResult, LineResult, MeasureResult

    paths, _ = harps
    res = measure([str(p) for p in paths[:1]])
    for kind in (MeasureResult, ImageResult, LineResult):
        monkeypatch.setattr(kind, "to_dict", _refused_to_dict)
    page = report(res)
    assert page.count('<section class="photo"') == 1


def _refused_to_dict(self, *a, **k):
    raise AssertionError(f"{type(self).__name__}.to_dict called by the report")
