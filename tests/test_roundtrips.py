"""Every result type that writes a dictionary reads it back: ``from_dict(to_dict(x))``.

The audit: each class of calharp with a ``to_dict`` has a ``from_dict``, or is listed in
:data:`SAVED_AS` (its saved form is another type, which reads back) or :data:`NOT_READ`
(why not). The round trips: on the files the golden runs wrote (what calharp writes, read
back key for key, in order) and on generated values (hypothesis)."""

from __future__ import annotations

import ast
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calharp.calibration import CalibrationReport, PhotoReport
from calharp.chessboard import ChessboardCalibration
from calharp.comparison import ComparisonReport
from calharp.io import json_form
from calharp.lines import PAIRS, LineParams
from calharp.models.io import model_from_dict
from calharp.pipeline import MeasureParams
from calharp.results import ImageResult, MeasureResult, Summary
from calharp.straightness import NoiseSplit
from calharp.synth import RadialLens
from calharp.validation import OutlierLine, ValidatedPhoto, ValidationReport

_SPEC = importlib.util.spec_from_file_location(
    "calharp_golden_regen_rt", Path(__file__).resolve().parent / "golden" / "regen.py")
assert _SPEC is not None and _SPEC.loader is not None
regen = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(regen)

SRC = Path(__file__).resolve().parents[1] / "src" / "calharp"
GOLDEN = Path(__file__).resolve().parent / "golden"

#: A type whose dictionary is that of its saved form, a type of its own that reads back
#: (the rich result holds what no file keeps: the fit, the lines, the fitted models).
SAVED_AS = {"Calibration": "CalibrationReport", "Validation": "ValidationReport",
            "Comparison": "ComparisonReport", "ComparedPhoto": "ComparedPhotoReport"}
#: A type with a to_dict and no from_dict method, and why.
NOT_READ = {
    # the reader of every family is calharp.models.io.model_from_dict: the base class may not
    # import models.io (no cycle), tested below
    "DistortionModel": "models.io.model_from_dict",
    # its note is saved as its words (decisions.describe), which do not give the Notice back;
    # a saved calibration keeps its candidates as written (CalibrationReport.rest)
    "CandidateScore": "note saved as words",
    # the truth of a synthetic photo for other tools: its polyline decimated to spacing_px
    "EdgeTruth": "decimated polyline",
}


def _classes_with_to_dict() -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for p in SRC.rglob("*.py"):
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef):
                names = {n.name for n in node.body if isinstance(n, ast.FunctionDef)}
                if "to_dict" in names:
                    out[node.name] = names
    return out


def test_every_type_that_writes_a_dictionary_reads_it_back():
    classes = _classes_with_to_dict()
    assert {"Summary", "ImageResult", "CalibrationReport", "ChessboardCalibration"} <= set(
        classes)  # the scan sees them
    missing = sorted(c for c, names in classes.items() if "from_dict" not in names
                     and c not in SAVED_AS and c not in NOT_READ)
    assert missing == []
    for rich, saved in SAVED_AS.items():
        assert rich in classes and "from_dict" in classes[saved]
    assert set(NOT_READ) <= set(classes)  # no stale entry


def _golden_file(run: str, name: str) -> dict:
    return json.loads((GOLDEN / f"{run}.json").read_text(encoding="utf-8"))["files"][name]


def _same(back: dict, d: dict, *, volatile: tuple[str, ...] = ()) -> None:
    back = {k: v for k, v in back.items() if k not in volatile}
    assert back == d and list(back) == list(d)


def test_the_files_calharp_writes_read_back_as_written():
    """The golden runs' files (the calharp version left out of them, as the goldens do)."""
    d = _golden_file("calibrate", "calibration.json")
    _same(CalibrationReport.from_dict(d).to_dict(), d)
    d = _golden_file("validate", "validate.json")
    rep = ValidationReport.from_dict(d)
    _same(rep.to_dict(), d, volatile=("calharp_version",))
    assert ValidationReport.from_dict(rep.to_dict()) == rep
    d = _golden_file("compare", "compare.json")
    rep = ComparisonReport.from_dict(d)
    _same(rep.to_dict(), d)
    assert ComparisonReport.from_dict(rep.to_dict()) == rep
    d = _golden_file("calibrate", "model.json")
    _same(model_from_dict(d).to_dict(), d)
    # a measurement's file: its summary as stated; each photo's summaries are recomputed from
    # its lines' residuals as the file rounds them (within the goldens' tolerance), then fixed
    for run, raw in (("measure_bundled", False), ("measure_synth", True)):
        d = _golden_file(run, f"{run}.json")
        back = MeasureResult.from_dict(d).to_dict(raw=raw)
        back = json_form({k: v for k, v in back.items() if k != "calharp_version"})
        assert back["summary"] == d["summary"] and list(back) == list(d)
        # the smoothed points are written to 1e-5 px: figures recomputed from them move by less
        far = [s for s in regen.differences(back, d)
               if not _close(s, abs_px=1e-5)]
        assert far == []
        assert json_form(MeasureResult.from_dict(back).to_dict(raw=raw))["images"] == back[
            "images"]


def _close(difference: str, abs_px: float) -> bool:
    """A difference regen reports ("/where: got, golden want") of a figure in px within
    `abs_px`."""
    where, _, rest = difference.partition(": ")
    got, _, want = rest.partition(", golden ")
    try:
        return where.endswith("_px") and abs(float(got) - float(want)) <= abs_px
    except ValueError:
        return False


def test_a_validation_and_a_comparison_write_their_saved_form(tmp_path):
    """Validation.to_dict and Comparison.to_dict are their saved forms' (what the files
    hold), read back by the saved types."""
    from calharp.batch import measure
    from calharp.comparison import compare
    from calharp.models import RadialModel
    from calharp.synth import HarpScene, Look, Strings, render
    from calharp.validation import validate

    scene = HarpScene(320, 240, Strings(n_strings=5), look=Look(seed=2)).with_corner_shift(-4)
    res = measure([render(scene).image])
    m = RadialModel((320, 240), [0.01, 0.0], centre=(160.0, 120.0))
    im = res.images[0]
    full = json_form(im.to_dict(full=True))  # the journal's form: read back whole
    assert json_form(ImageResult.from_dict(full).to_dict(full=True)) == full
    val = validate(res, m, model_name="m.json")
    d = json_form(val.to_dict())
    assert ValidationReport.from_dict(d).to_dict() == d
    assert d["photos"][0]["after"] == json_form(val.rows[0].after.summary.to_dict())
    m2 = RadialModel((320, 240), [0.012, 0.0], centre=(160.0, 120.0))
    cmp = compare(res, [m, m2], model_names=["a.json", "b.json"])
    d = json_form(cmp.to_dict())
    assert ComparisonReport.from_dict(d).to_dict() == d
    assert list(d["pooled"]) == ["a.json", "b.json"] and len(d["field_differences"]) == 1


# -- generated values ---------------------------------------------------------------------------
_px = st.floats(0, 50, allow_nan=False, allow_infinity=False)
_opt = st.none() | _px


@st.composite
def summaries(draw, with_outliers: bool = True) -> Summary:
    base = Summary(draw(st.integers(0, 500)), draw(st.integers(0, 10**5)), draw(_opt),
                   draw(_opt), draw(_opt), draw(_opt), draw(_opt), draw(_opt), draw(_opt),
                   draw(_opt), draw(st.integers(0, 50)), draw(st.none() | st.text(max_size=30)))
    if with_outliers and draw(st.booleans()):
        clean = draw(summaries(with_outliers=False))
        return Summary(**{**base.figures(), "n_outliers": draw(st.integers(1, 9)),
                          "without_outliers": clean})
    return base


@given(summaries())
def test_a_summary_reads_back(s):
    d = json_form(s.to_dict())
    assert Summary.from_dict(d) == s and Summary.from_dict(d).to_dict() == d


@given(st.builds(PhotoReport, st.none() | st.text(max_size=20), st.integers(0, 99),
                 st.integers(0, 9), summaries(), summaries(), _opt, _opt, _opt, _opt))
def test_a_calibrations_photo_reads_back(ph):
    assert PhotoReport.from_dict(json_form(ph.to_dict())) == ph


@given(st.lists(st.builds(ValidatedPhoto, st.text(max_size=10), summaries(), summaries(),
                          st.lists(st.builds(OutlierLine, st.integers(0, 99),
                                             st.none() | st.integers(0, 20), _px),
                                   max_size=3)), max_size=3),
       summaries(), st.integers(0, 9), st.lists(st.text(max_size=20), max_size=3))
def test_a_saved_validation_reads_back(photos, after, n, errors):
    rep = ValidationReport(model="m.json", photos=photos, after=after, n_images=n,
                           errors=errors, calharp_version="0.1.0")
    assert ValidationReport.from_dict(json_form(rep.to_dict())) == rep


@settings(max_examples=50)
@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=8, max_size=8),
       st.floats(1, 1e4))
def test_a_synthetic_lens_reads_back(v, r_norm):
    lens = RadialLens(*v[:7], *(v[7:] + [0.0, 0.0, 0.0]), r_norm=r_norm)
    assert RadialLens.from_dict(json_form(lens.to_dict())) == lens


@settings(max_examples=50)
@given(st.floats(0, 0.5), st.floats(0, 0.5), st.floats(0, 1), st.floats(0, 1),
       st.integers(10, 2000), st.floats(1, 100), st.floats(-1, 1), st.booleans())
def test_a_noise_split_written_reads_back_as_written(noise, err, shape, shape_err, n, ind,
                                                      corr, left_out):
    """Its dictionary is rounded (n_independent, edge_correlation) and leaves the centre's
    mean square out: what it writes is a fixed point of reading and writing."""
    sp = NoiseSplit(noise, err, shape, shape_err, shape**2, 2 * shape * shape_err, 0.1, n, ind,
                    corr, left_out=left_out)
    d = json_form(sp.to_dict())
    assert json_form(NoiseSplit.from_dict(d).to_dict()) == d


@settings(max_examples=30)
@given(st.integers(2, 12), st.integers(2, 12), st.lists(_px, min_size=1, max_size=4),
       st.lists(st.floats(-1, 1), min_size=4, max_size=12))
def test_a_chessboard_calibration_reads_back(cols, rows, errs, dist):
    k = np.array([[900.0, 0, 320.5], [0, 905.0, 240.25], [0, 0, 1]])
    cal = ChessboardCalibration(k, np.asarray(dist), (640, 480), 0.25,
                                [(f"b{i}.png", cols * rows, e) for i, e in enumerate(errs)],
                                ["none.png"], pattern=(cols, rows))
    d = json_form(cal.to_dict())
    back = ChessboardCalibration.from_dict(d)
    assert np.array_equal(back.camera_matrix, k) and np.array_equal(back.distortion, dist)
    assert (back.image_size, back.photos, back.not_found, back.pattern,
            back.reprojection_rms_px) == ((640, 480), cal.photos, ["none.png"], (cols, rows),
                                          0.25)
    assert json_form(back.to_dict()) == d


def test_the_measurement_parameters_a_file_states_read_back():
    """A measure file's ``parameters``: MeasureParams.to_dict, plus the model's path that the
    command line adds (not a parameter of the measurement)."""
    for run in ("measure_bundled", "measure_synth", "measure_model"):
        d = {k: v for k, v in _golden_file(run, f"{run}.json")["parameters"].items()
             if k != "model"}
        p = MeasureParams.from_dict(d)
        assert p.to_dict() == d and list(p.to_dict()) == list(d)
    assert MeasureParams.from_dict(d) == MeasureParams()  # the goldens ran the defaults


@given(st.floats(1.5, 100.0), st.integers(1, 8), st.none() | st.floats(0.3, 3.0),
       st.sampled_from(["ipol", "seed"]), st.none() | st.floats(0.1, 50.0),
       st.floats(1.0, 1e4), st.sampled_from(PAIRS))
@settings(max_examples=40, deadline=None)
def test_measurement_parameters_read_back(t, m, sigma, variant, low, min_length, pairs):
    lines = LineParams(min_length_px=min_length, pairs=pairs)
    p = MeasureParams(t=t, m=m, sigma=sigma, variant=variant, low=low, lines=lines)
    back = MeasureParams.from_dict(json.loads(json.dumps(p.to_dict())))
    assert back == p


def test_a_parameter_of_another_version_is_named():
    d = MeasureParams().to_dict()
    with pytest.raises(ValueError, match="not a measurement parameter: gamma, lines.reach_px"):
        MeasureParams.from_dict({**d, "gamma": 2.2, "lines": {**d["lines"], "reach_px": 9}})
    with pytest.raises(ValueError, match="t should be"):
        MeasureParams.from_dict({**d, "t": -1.0})
