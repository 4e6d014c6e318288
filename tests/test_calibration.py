"""calharp.calibration's results: what a calibration advises, and its saved report
(CalibrationReport) read back as it was written."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from calharp.calibration import (
    Calibration,
    CalibrationReport,
    PhotoReport,
    read_calibration_report,
)
from calharp.io import InputError

GOLDEN = Path(__file__).resolve().parent / "golden"


class _Cal(Calibration):
    """A calibration whose photos' orientations are given (no measurement needed)."""

    @property
    def counts(self):
        return {"orientations": [{"angle_deg": a, "strings": 3} for a in self.labels]}


def _calibration(sigma, coverage, angles, size=(300, 200)):
    fit = SimpleNamespace(field_sigma_px=np.asarray(sigma, float),
                          coverage=np.asarray(coverage))
    return _Cal(model=SimpleNamespace(image_size=size), fit=fit, cross_validation=None,
                photos=[], results=[], labels=list(angles))


def test_advice_names_the_missing_orientations_the_peak_and_the_empty_cells():
    sig = np.zeros((3, 5))
    sig[0, 4] = 2.0  # the top right corner of the grid: pixel (299.5, -0.5)
    cov = np.array([[0, 3, 4], [1, 0, 2]])
    adv = _calibration(sig, cov, [170.0, 50.0]).advice()
    # 170 deg is within 22.5 of 0 (modulo 180), 50 of 45
    assert adv.orientations_deg == (170.0, 50.0) and adv.missing_deg == (90, 135)
    assert adv.peak_px == (299.5, -0.5) and (adv.peak_column, adv.peak_row) == ("right", "top")
    assert (adv.n_empty_cells, adv.n_cells) == (2, 6)
    sig = np.zeros((3, 3))
    sig[1, 1] = 1.0
    adv = _calibration(sig, np.ones((2, 2)), [0.0, 45.0, 90.0, 135.0]).advice()
    assert adv.missing_deg == () and (adv.peak_column, adv.peak_row) == ("centre", "middle")
    assert adv.n_empty_cells == 0
    adv = _calibration(np.zeros((0, 0)), np.zeros((0, 0)), []).advice()
    assert adv.missing_deg == (0, 45, 90, 135) and adv.peak_px is None and adv.peak_row is None
    assert (adv.n_empty_cells, adv.n_cells) == (0, 0)


def _golden_report() -> dict:
    return json.loads((GOLDEN / "calibrate.json").read_text(encoding="utf-8"))[
        "files"]["calibration.json"]


def test_a_saved_report_reads_back_as_it_was_written():
    """calibrate --json's file (the golden run's) read by CalibrationReport.from_dict and
    written by to_dict: the same document, key for key, in the same order."""
    d = _golden_report()
    rep = CalibrationReport.from_dict(d)
    back = rep.to_dict()
    assert back == d and list(back) == list(d)
    assert CalibrationReport.from_dict(back) == rep
    assert rep.model == "model.json" and rep.n_images == 4 and rep.n_failed == 0
    assert rep.validation_split == d["validation_split"]
    assert rep.predicted_error_px == d["predicted_error_px"]
    # the photos' summaries as written are read whole (split notes, outliers included)
    assert [p.to_dict() for p in rep.photos] == d["photos"]
    assert rep.rest["candidates"] == d["candidates"]


def test_a_saved_report_is_checked_for_what_it_is_read_for(tmp_path):
    d = _golden_report()
    for bad, what in (({**d, "schema": "calharp.measure/1"}, "schema calharp.calibrate/1"),
                      ({**d, "model": 3}, "'model' should be the model file's path"),
                      ({**d, "photos": {"a": 1}}, "'photos' should be a list"),
                      ({**d, "photos": [{**d["photos"][0], "before": None}]},
                       "its photo 1 should hold the figures")):
        with pytest.raises(ValueError, match=what):
            CalibrationReport.from_dict(bad)
        (tmp_path / "c.json").write_text(json.dumps(bad), encoding="utf-8")
        with pytest.raises(InputError, match=f"c.json: .*{what}"):
            read_calibration_report(tmp_path / "c.json")
    with pytest.raises(InputError, match="no such calibration report"):
        read_calibration_report(tmp_path / "none.json")


def test_the_model_a_report_names_is_found_beside_it(tmp_path):
    rep = CalibrationReport(photos=[], model="m.json")
    assert rep.model_path(tmp_path) == "m.json"  # not there: as written
    (tmp_path / "m.json").write_text("{}", encoding="utf-8")
    assert rep.model_path(tmp_path) == str(tmp_path / "m.json")
    assert CalibrationReport(photos=[]).model_path(tmp_path) is None


def test_a_photo_of_another_version_is_read_leniently():
    d = _golden_report()["photos"][0]
    odd = {**d, "before": {"mean_line_rms_px": 0.5, "rms_px": "x"}}
    ph = PhotoReport.from_dict(odd)
    assert ph.before.mean_line_rms_px == 0.5 and ph.before.rms_px is None
    assert ph.in_sample.to_dict() == d["in_sample"]
