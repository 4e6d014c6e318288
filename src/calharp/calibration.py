"""Calibration from harp photos: measure, fit one model to all lines, validate on held-out photos.

This is the Python API behind ``calharp calibrate``::

    cal = calharp.calibrate(["h000.jpg", "h045.jpg", "h090.jpg", "h135.jpg"])
    cal.model.undistort(xy)            # the fitted correction
    for row in cal.photos:             # per photo: before, in-sample after, held out
        print(row.path, row.before.mean_line_rms_px, row.in_sample.mean_line_rms_px,
              row.held_out_mean_line_rms_px)

What is fitted: by default the strings' centre lines (the mid-line of each string's two edges),
free of the bias by which the two edges of a thin string push each other apart; each line's raw
points are smoothed lightly (``fit_t = 10``) and kept at the density of the measurement (one point
per ``t`` = 30 spacings). A Gaussian as wide as t = 30 moves a curved string towards its centre
of curvature by curvature x sigma^2 / 2, which varies along the string and biases the fitted
field in the corners by several hundredths of a pixel; sigma 0.8 sqrt(10^2 - 1) = 8 spacings
does not (``docs/calibration.md`` has the measurements).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .decisions import GIVEN, Decision, Notice, describe
from .io import InputError, require_schema
from .numbers import is_number
from .pipeline import MeasureParams, remeasure_all
from .results import ImageResult, MeasureResult, Summary, pool_splits

if TYPE_CHECKING:  # the fit is imported when a calibration runs, not with this module
    from .fit import CandidateScore, CrossValidation, FitResult
    from .models import DistortionModel

__all__ = ["Calibration", "CalibrationReport", "PhotoAdvice", "PhotoReport",
           "read_calibration_report", "calibrate", "fit_lines"]


@dataclass(frozen=True)
class PhotoReport:
    """Straightness of one photo's fitted lines: before, after the fit, and held out.

    ``held_out_*`` are the figures of the photo corrected by a model fitted without it (None
    when no cross-validation was run); ``n_dropped`` lines were left out of the fit as outliers.
    ``held_out_shape_rms_px`` is the held-out pooled RMS with the photo's noise taken out
    (:func:`held_out_shape`): what the model fitted without the photo leaves of its strings'
    shape (None without validation, or without strings whose noise was separated).
    """

    path: str | None
    n_lines: int
    n_dropped: int
    before: Summary
    in_sample: Summary
    held_out_rms_px: float | None = None
    held_out_mean_line_rms_px: float | None = None
    held_out_shape_rms_px: float | None = None
    held_out_shape_rms_err_px: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "n_lines": self.n_lines, "n_dropped": self.n_dropped,
                "before": self.before.to_dict(), "in_sample": self.in_sample.to_dict(),
                "held_out": {"rms_px": self.held_out_rms_px,
                             "mean_line_rms_px": self.held_out_mean_line_rms_px,
                             "shape_rms_px": self.held_out_shape_rms_px,
                             "shape_rms_err_px": self.held_out_shape_rms_err_px}}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PhotoReport:
        """A photo of a saved ``calharp calibrate --json`` report (:meth:`to_dict`): a summary
        as this version writes it is read whole; another (hand-edited, another version) is
        read leniently: a figure that is not a number there is None."""

        def num(v: Any) -> float | None:
            return float(v) if is_number(v) else None

        def summary(v: Any) -> Summary:
            v = v if isinstance(v, dict) else {}
            try:  # as this version writes it: read whole
                exact = Summary.from_dict(v)
                if exact.to_dict() == v:
                    return exact
            except (TypeError, ValueError, KeyError):
                pass
            return Summary(n_lines=int(num(v.get("n_lines")) or 0),
                           n_points=int(num(v.get("n_points")) or 0),
                           rms_px=num(v.get("rms_px")), max_px=num(v.get("max_px")),
                           mean_line_rms_px=num(v.get("mean_line_rms_px")),
                           d_max_px=num(v.get("d_max_px")), noise_px=num(v.get("noise_px")),
                           noise_err_px=num(v.get("noise_err_px")),
                           shape_rms_px=num(v.get("shape_rms_px")),
                           shape_rms_err_px=num(v.get("shape_rms_err_px")))

        h = d.get("held_out")
        held: dict[str, Any] = h if isinstance(h, dict) else {}
        path = d.get("path")
        return cls(path=None if path is None else str(path),
                   n_lines=int(num(d.get("n_lines")) or 0),
                   n_dropped=int(num(d.get("n_dropped")) or 0),
                   before=summary(d.get("before")), in_sample=summary(d.get("in_sample")),
                   held_out_rms_px=num(held.get("rms_px")),
                   held_out_mean_line_rms_px=num(held.get("mean_line_rms_px")),
                   held_out_shape_rms_px=num(held.get("shape_rms_px")),
                   held_out_shape_rms_err_px=num(held.get("shape_rms_err_px")))


SCHEMA_CALIBRATE = "calharp.calibrate/1"

#: The keys of a saved calibration report, in the order :meth:`CalibrationReport.to_dict`
#: writes them (those of :meth:`Calibration.to_dict`, then the run's).
REPORT_KEYS = ("schema", "model_type", "degree", "degree_chosen_by", "model_chosen_by",
               "predicted_error_px", "validation_split", "candidates", "uncertainty",
               "ambiguity", "n_fits", "photos", "errors", "counts", "fit", "calharp_version",
               "model", "n_images", "n_failed")


@dataclass(frozen=True)
class CalibrationReport:
    """A calibration as its saved report holds it (schema ``calharp.calibrate/1``): the
    figures of the fit and of its photos, not the fit itself (a :class:`Calibration` is made
    by fitting; what it says is saved by :meth:`Calibration.saved` and read back by
    :meth:`from_dict`, and the HTML report reads either).

    Attributes
    ----------
    photos : list of PhotoReport
        Per photo: before, in-sample, held out.
    predicted_error_px : float or None
        The chosen candidate's predicted error on a new photo.
    validation_split : str or None
        What the cross-validation held out: "orientations", "photos", "lines" (None: none).
    model : str or None
        The model file written, as the report names it.
    errors : list of str
        One line per photo that could not be measured.
    n_images : int or None
        The photos given (None: not recorded).
    calharp_version : str or None
        The version that wrote the report.
    rest : dict
        Everything else the report holds (the model's type and choice, the candidates, the
        uncertainty, the ambiguity, the counts, the fit's figures...), as written.
    """

    photos: list[PhotoReport]
    predicted_error_px: float | None = None
    validation_split: str | None = None
    model: str | None = None
    errors: list[str] = field(default_factory=list)
    n_images: int | None = None
    calharp_version: str | None = None
    rest: dict[str, Any] = field(default_factory=dict)

    @property
    def n_failed(self) -> int:
        """The photos that could not be measured."""
        return len(self.errors)

    def model_path(self, beside: str | os.PathLike | None = None) -> str | None:
        """The model file the report names: in the folder `beside` (the report's own) when it
        is there, else as written (None: the report names none)."""
        if not self.model:
            return None
        if beside is not None:
            there = Path(beside) / self.model
            if there.exists():
                return str(there)
        return self.model

    def to_dict(self) -> dict[str, Any]:
        """The ``calharp.calibrate/1`` document (what ``calharp calibrate`` writes)."""
        typed: dict[str, Any] = {
            "schema": SCHEMA_CALIBRATE, "predicted_error_px": self.predicted_error_px,
            "validation_split": self.validation_split,
            "photos": [p.to_dict() for p in self.photos], "errors": list(self.errors),
            "calharp_version": self.calharp_version, "model": self.model,
            "n_images": self.n_images, "n_failed": self.n_failed}
        out: dict[str, Any] = {}
        for k in REPORT_KEYS:
            if k in typed:
                if typed[k] is not None or k in ("predicted_error_px", "validation_split"):
                    out[k] = typed[k]
            elif k in self.rest:
                out[k] = self.rest[k]
        out.update((k, v) for k, v in self.rest.items() if k not in out)
        return out

    @classmethod
    def from_dict(cls, d: Any) -> CalibrationReport:
        """Read a saved report (:meth:`to_dict`), checked to hold what it is read for.

        Raises
        ------
        ValueError
            Not a ``calharp.calibrate/1`` document, or its model, photos or their figures
            are not as ``calharp calibrate`` writes them.
        """
        require_schema(d, SCHEMA_CALIBRATE, "calharp calibrate --json report")
        model = d.get("model")
        if model is not None and (not isinstance(model, str) or not model.strip()):
            raise ValueError("its 'model' should be the model file's path (text), got "
                             f"{type(model).__name__}")
        photos = d.get("photos")
        if photos is not None and (not isinstance(photos, list) or not all(
                isinstance(ph, dict) and isinstance(ph.get("path", ""), str) for ph in photos)):
            raise ValueError("its 'photos' should be a list of objects with a text 'path'")
        for k, ph in enumerate(photos or []):
            if not all(_figures_or_none(ph.get(key), required=key != "held_out")
                       for key in ("before", "in_sample", "held_out")):
                raise ValueError(f"its photo {k + 1} should hold the figures 'before' and "
                                 "'in_sample' (with their mean_line_rms_px, as calharp "
                                 "calibrate --json writes them)")
        pred = d.get("predicted_error_px")
        split = d.get("validation_split")
        errors = d.get("errors")
        n_images = d.get("n_images")
        version = d.get("calharp_version")
        typed = {"schema", "predicted_error_px", "validation_split", "photos", "errors",
                 "calharp_version", "model", "n_images", "n_failed"}
        return cls(
            photos=[PhotoReport.from_dict(ph) for ph in photos or []],
            predicted_error_px=float(pred) if is_number(pred) else None,
            validation_split=split if isinstance(split, str) else None,
            model=model, errors=[str(e) for e in errors] if isinstance(errors, list) else [],
            n_images=n_images if isinstance(n_images, int) and not isinstance(
                n_images, bool) else None,
            calharp_version=version if isinstance(version, str) else None,
            rest={k: v for k, v in d.items() if k not in typed})


def _figures_or_none(v: object, *, required: bool) -> bool:
    """A saved report's figures of a photo as they are read: an object with
    ``mean_line_rms_px`` a number or null (or, when not required, null or absent)."""
    if v is None:
        return not required
    if not isinstance(v, dict) or (required and "mean_line_rms_px" not in v):
        return False
    x = v.get("mean_line_rms_px")
    return x is None or is_number(x)


def read_calibration_report(path: str | os.PathLike) -> CalibrationReport:
    """Read a ``calharp calibrate --json`` report (:meth:`CalibrationReport.from_dict`).

    Raises
    ------
    calharp.io.InputError
        No such file, not JSON, or not a calibration report as it is read; naming the file.
    """
    from .io import check_regular_file
    from .models.io import read_json

    try:
        check_regular_file(path, "calibration report")
        d = read_json(path)
    except FileNotFoundError:
        raise InputError(f"{path}: no such calibration report") from None
    except InputError:
        raise
    except ValueError as exc:
        raise InputError(f"{path}: not a usable JSON file ({exc})") from None
    try:
        return CalibrationReport.from_dict(d)
    except ValueError as exc:
        raise InputError(f"{path}: {exc}") from None


#: The orientations a harp set should hold (degrees of the strings, modulo 180), and how far a
#: photographed one may be from one of them to count as it.
ORIENTATIONS_DEG = (0, 45, 90, 135)
ORIENTATION_TOLERANCE_DEG = 22.5


@dataclass(frozen=True)
class PhotoAdvice:
    """What photos would constrain a calibration's model better (:meth:`Calibration.advice`).

    Attributes
    ----------
    orientations_deg : tuple of float
        The orientations the set's strings hold (each of 2 or more strings), modulo 180.
    missing_deg : tuple of int
        Those of :data:`ORIENTATIONS_DEG` no orientation of the set is within
        :data:`ORIENTATION_TOLERANCE_DEG` of.
    peak_px : (float, float) or None
        The photo pixel where the uncertainty of the field peaks (None: not computed).
    peak_column, peak_row : str or None
        Its third of the frame: "left", "centre" or "right"; "top", "middle" or "bottom".
    n_empty_cells, n_cells : int
        The cells of the coverage map that hold no line point, of all its cells.
    """

    orientations_deg: tuple[float, ...]
    missing_deg: tuple[int, ...]
    peak_px: tuple[float, float] | None
    peak_column: str | None
    peak_row: str | None
    n_empty_cells: int
    n_cells: int


@dataclass(frozen=True)
class Calibration:
    """What :func:`calibrate` found.

    Attributes
    ----------
    model : DistortionModel
        The fitted correction (photo -> corrected pixels with ``undistort``).
    fit : FitResult
        The fit's statistics, warnings, coverage and dropped lines.
    cross_validation : CrossValidation or None
        The chosen model's held-out figures per photo.
    photos : list of PhotoReport
        One per photo that could be measured, in the order given.
    results : list of ImageResult or None
        The measurements, None for a photo that failed.
    errors : list of str
        One line per photo that failed.
    labels : list of str
        The fitted lines, as "path string 3" / "path line 7", in the fit's order.
    degree_chosen_by : Decision
        How the poly degree was chosen (`calharp.decisions`): "given", "bic" (without
        validation), or "degree_held_out" with the held-out mean line RMS of each degree tried.
    model_chosen_by : Decision
        With ``model="auto"``, which family was kept and why; "given" otherwise.
    candidates : tuple of CandidateScore
        Every candidate's predicted error on a new photo (held-out mean line RMS) and how it
        was measured (empty without validation).
    n_fits : int
        Model fits run (reference, folds, final, and the candidates fitted to all lines for
        the uncertainty limit and the ambiguity).
    notes : tuple of Notice
        What the set could not tell the model choice (`calharp.decisions.Notice`).
    alternatives : dict of str to FitResult
        The other candidates fitted to all lines.
    max_uncertainty_px : float or None
        The limit the choice was held to.
    """

    model: DistortionModel
    fit: FitResult
    cross_validation: CrossValidation | None
    photos: list[PhotoReport]
    results: list[ImageResult | None]
    errors: list[str] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)
    degree_chosen_by: Decision = GIVEN
    model_chosen_by: Decision = GIVEN
    candidates: tuple[CandidateScore, ...] = ()
    n_fits: int = 0
    notes: tuple[Notice, ...] = ()
    alternatives: dict[str, FitResult] = field(default_factory=dict, repr=False)
    max_uncertainty_px: float | None = None

    @property
    def passed(self) -> bool:
        """The model's 1-sigma uncertainty modulo a homography is within the limit."""
        lim = self.max_uncertainty_px
        if lim is None or not np.asarray(self.fit.field_sigma_px).size:
            return True  # no limit, or fitted without diagnostics
        return float(self.fit.field_sigma_max_px) <= lim

    @property
    def ambiguity(self) -> list[CandidateScore]:
        """The candidates whose predicted error is within the noise of the best's, with their
        field difference to the chosen model modulo a homography (`CandidateScore.difference`)."""
        return [c for c in self.candidates if c.difference is not None]

    @property
    def counts(self) -> dict[str, Any]:
        """What the measured photos hold, counted as every command counts
        (:mod:`calharp.counts`): strings (paired edges), lines (edges), centre lines, the
        orientations of the strings (each held by more than one string), and what the fit
        used (``fitted``: "centres", "edges", or "centres and edges" where some photo had no
        paired string)."""
        from .results import counts_of

        ok = [r for r in self.results if r is not None]
        kinds = {lab.rsplit(" ", 2)[-2] for lab in self.labels}
        fitted = ("centres" if kinds == {"string"} else "edges" if kinds == {"line"}
                  else "centres and edges")
        return {**counts_of(ok), "fitted": fitted}

    @property
    def validation_split(self) -> str | None:
        """What the chosen model's cross-validation held out ("orientations", "photos",
        "lines"; None without validation)."""
        cv = self.cross_validation
        return None if cv is None else cv.split

    @property
    def predicted_error_px(self) -> float | None:
        """The chosen candidate's predicted error on a new photo (its held-out mean line
        RMS), None without validation."""
        chosen = next((c for c in self.candidates if c.chosen), None)
        return None if chosen is None else chosen.held_out_mean_line_rms_px

    @property
    def uncertainty_peak_px(self) -> list[float] | None:
        """The photo pixel (x, y) where the model's uncertainty peaks (:func:`sigma_peak_px`)."""
        return sigma_peak_px(self.fit, self.model.image_size)

    @property
    def n_fitted_to_all(self) -> int:
        """The candidates fitted to all lines (their uncertainty over the frame is not NaN)."""
        return sum(1 for c in self.candidates if not np.isnan(c.field_sigma_max_px))

    def advice(self) -> PhotoAdvice:
        """What photos would constrain the model better: the orientations the set lacks, the
        part of the frame where the uncertainty peaks, the cells no line crosses."""
        have = tuple(float(o["angle_deg"]) % 180.0 for o in self.counts["orientations"])
        missing = tuple(t for t in ORIENTATIONS_DEG
                        if all(min(abs(t - g), 180.0 - abs(t - g)) > ORIENTATION_TOLERANCE_DEG
                               for g in have))
        at = self.uncertainty_peak_px
        col = row = None
        if at is not None:
            w, h = self.model.image_size
            col = "left" if at[0] < w / 3 else "right" if at[0] > 2 * w / 3 else "centre"
            row = "top" if at[1] < h / 3 else "bottom" if at[1] > 2 * h / 3 else "middle"
        cells = np.asarray(self.fit.coverage)
        return PhotoAdvice(orientations_deg=have, missing_deg=missing,
                           peak_px=None if at is None else (at[0], at[1]),
                           peak_column=col, peak_row=row,
                           n_empty_cells=int((cells == 0).sum()) if cells.size else 0,
                           n_cells=int(cells.size))

    def closest(self) -> CandidateScore | None:
        """The candidate fitted to all lines whose uncertainty came lowest (None: none)."""
        fitted = [c for c in self.candidates if np.isfinite(c.field_sigma_max_px)]
        return min(fitted, key=lambda c: c.field_sigma_max_px) if fitted else None

    def saved(self, *, model: str | None = None, n_images: int | None = None,
              errors: Sequence[str] | None = None,
              calharp_version: str | None = None) -> CalibrationReport:
        """What a saved report of this calibration holds (:class:`CalibrationReport`): its
        figures (:meth:`to_dict`), and the run's: the model file written, the photos given,
        those that failed (`errors`, default :attr:`errors`), the version (default this one)."""
        from .io import json_form

        if calharp_version is None:
            from . import __version__ as calharp_version
        d = {**self.to_dict(), "calharp_version": calharp_version, "model": model,
             "n_images": n_images,
             "errors": list(self.errors if errors is None else errors)}
        return CalibrationReport.from_dict(json_form(d))  # what the file holds

    def to_dict(self) -> dict[str, Any]:
        f = self.fit
        cv = self.cross_validation
        notes = [describe(n) for n in (*f.notes, *self.notes, *(cv.notes if cv else ()))]
        return {
            "schema": "calharp.calibrate/1", "model_type": self.model.type_name,
            "degree": getattr(self.model, "degree", None),
            "degree_chosen_by": describe(self.degree_chosen_by),
            "model_chosen_by": describe(self.model_chosen_by),
            "predicted_error_px": self.predicted_error_px,
            "validation_split": self.validation_split,
            "candidates": [c.to_dict() for c in self.candidates],
            "uncertainty": {"field_sigma_max_px": _none_if_nan(f.field_sigma_max_px),
                            "at_px": sigma_peak_px(f, self.model.image_size),
                            "max_uncertainty_px": self.max_uncertainty_px,
                            "passed": self.passed},
            "ambiguity": [{"name": c.name,
                           "held_out_mean_line_rms_px": c.held_out_mean_line_rms_px,
                           "field_sigma_max_px": _none_if_nan(c.field_sigma_max_px),
                           **(c.difference or {})} for c in self.ambiguity],
            "n_fits": self.n_fits,
            "photos": [p.to_dict() for p in self.photos], "errors": self.errors,
            "counts": self.counts,
            "fit": {"n_lines": f.n_lines, "n_points": f.n_points,
                    "rms_before_px": f.rms_before_px, "rms_after_px": f.rms_after_px,
                    "mean_line_rms_after_px": f.mean_line_rms_after_px,
                    "dropped_lines": [self.labels[j] for j in f.dropped_lines],
                    "dropped_points": int(sum(f.dropped_points.values())),
                    "field_sigma_max_px": f.field_sigma_max_px,
                    "warnings": [describe(w) for w in f.warnings], "notes": notes,
                    "coverage": np.asarray(f.coverage).tolist()},
        }


def _none_if_nan(v: Any) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


def sigma_peak_px(fit: FitResult, image_size: Sequence[int]) -> list[float] | None:
    """The photo pixel (x, y) of the grid point where the fit's uncertainty peaks."""
    from .fit.diagnostics import sigma_grid

    sig = np.asarray(fit.field_sigma_px)
    if sig.size == 0 or not np.all(np.isfinite(sig)):
        return None
    g = sigma_grid(image_size, (sig.shape[1], sig.shape[0]))
    return [float(v) for v in g[int(sig.argmax())]]


def fit_lines(results: Sequence[ImageResult], *, lines: str = "centres", fit_t: float = 10.0,
              t: float = 30.0) -> tuple[list[Any], list[str], list[list[Any]]]:
    """The lines to fit a model to, from measured photos.

    Parameters
    ----------
    results : sequence of ImageResult
        Measurements made without a model.
    lines : {"centres", "edges"}
        Fit the strings' centre lines, or their edges (a photo without paired strings always
        gives its edges).
    fit_t, t : float
        Smoothing of the fitted points, and the density they are kept at (one per ``t`` raw
        spacings).

    Returns
    -------
    obs : list of LineObs
    labels : list of str
    used : list of list of LineResult
        Per photo, the measured lines each observation comes from.
    """
    from .fit import LineObs
    from .straightness import smooth_points

    if lines not in ("centres", "edges"):
        raise ValueError(f"lines should be 'centres' or 'edges', got {lines!r}")
    obs, labels, used = [], [], []
    keep_every = max(1, round(t / fit_t))
    for k, r in enumerate(results):
        use = r.centres if lines == "centres" and r.centres else r.lines
        what = "string" if use is r.centres and use else "line"
        used.append(use)
        for ln in use:
            idx = ln.string if what == "string" else ln.id
            pts = smooth_points(ln.raw_points, t=fit_t)[::keep_every]
            obs.append(LineObs(points=pts, image=k, label=f"{r.path} {what} {idx}"))
            labels.append(f"{r.path} {what} {idx}")
    return obs, labels, used


def held_out_shape(result: ImageResult, lines: list[Any], rms_px: float, *,
                   fit_t: float, t: float) -> tuple[float | None, float | None]:
    """A photo's held-out pooled RMS with the noise of its lines taken out.

    Parameters
    ----------
    result : ImageResult
        The photo corrected by the fit to all photos (:func:`calharp.pipeline.remeasure`): its
        centre lines carry the strings' noise splits.
    lines : list of LineResult
        The lines it gave the fit (centre lines, or edges).
    rms_px : float
        Their held-out pooled RMS (each line smoothed with ``fit_t``, one point in
        ``round(t / fit_t)`` kept, as :func:`fit_lines` gives them).

    Returns
    -------
    (shape_rms_px, shape_rms_err_px) or (None, None)
        ``sqrt(max(0, rms^2 - noise))``, the noise being each line's
        (:func:`calharp.straightness.noise_ms` from its string's raw noise), pooled like the
        RMS; its error from that of the held-out mean square's own noise and of the noise
        estimate (the shape's part left out: the strings are straight once corrected). None
        when fewer than half the lines have a string whose noise was separated.

    Notes
    -----
    A good correction moves a string's two edges alike, so the noise measured on the photo
    corrected by the fit to all photos serves for the models fitted without it (on synthetic
    harps the noise is the same to 3-15% before and after correction by the true lens). Not
    the noise measured before correction: under strong distortion the width's change along a
    string is not all of degree 4 and passes for noise (discorpy's line grid: 0.024 px before,
    0.014 px after its fit).
    """
    from .straightness import noise_ms

    split = {c.string: c.split for c in result.centres if c.split is not None}
    keep_every = max(1, round(t / fit_t))
    num = den = var_obs = var_pred = 0.0
    got = 0
    for ln in lines:
        sp = split.get(ln.string) if ln.string is not None else None
        if sp is None or not np.isfinite(sp.raw_noise_var_px2):
            continue
        var = sp.raw_noise_var_px2 * (0.5 if ln.polarity == 0 else 1.0)
        nm, k, v = noise_ms(ln.raw_points, var, t=fit_t, keep_every=keep_every)
        if not np.isfinite(nm):
            continue
        num += k * nm
        den += k
        var_obs += k * k * v  # the held-out mean square's own noise
        var_pred += (k * nm) ** 2 * 2.0 / sp.n_independent  # that of the noise estimate
        got += 1
    if not lines or got < 0.5 * len(lines) or den == 0:
        return None, None
    ms = rms_px**2 - num / den
    se = float(np.sqrt(var_obs + var_pred)) / den
    shape = float(np.sqrt(max(ms, 0.0)))
    return shape, float(np.sqrt(max(ms, 0.0) + se)) - shape


def preload() -> Any:
    """Import in a thread (returned, started) what a fit needs and a measurement does not:
    :mod:`calharp.fit`, and numpy.ma and numpy.random, which its first ``np.unique`` and its
    draws import (together ~0.08 s of a fresh process), to overlap them with the measurement
    of the photos. A fit started before it ends waits for the modules it needs (Python's
    import locks), and any error of the import is met again, and reported, by the fit."""
    from ._preload import in_background

    def load() -> None:
        import numpy.ma  # noqa: F401
        import numpy.random  # noqa: F401

        from . import fit  # noqa: F401

    return in_background(load, "calharp-fit-import")


def measured_photos(images: Any, params: MeasureParams, **batch: Any) -> list[ImageResult]:
    """The photos of ``images`` measured, in order: a MeasureResult's, ImageResults as they
    are, the others measured by :func:`calharp.batch.measure` with ``batch``'s options (a
    photo that failed has its ``error``)."""
    from .batch import measure

    if isinstance(images, MeasureResult):
        items: list[Any] = list(images.images)
    elif isinstance(images, (str, os.PathLike, np.ndarray)):
        items = [images]
    else:
        items = list(images)
    todo = [k for k, it in enumerate(items) if not isinstance(it, ImageResult)]
    if todo:
        preload()  # the fit's imports overlap the measurement
        res = measure([items[k] for k in todo], params, **batch)
        for k, r in zip(todo, res.images, strict=True):
            items[k] = r
    return items


def calibrate(
    images: Sequence[str | os.PathLike | np.ndarray | ImageResult],
    *,
    model: str = "auto",
    degree: int | str = "auto",
    lines: str = "centres",
    fit_t: float = 10.0,
    validate: str | int = "loo",
    params: MeasureParams | None = None,
    options: Any = None,
    max_uncertainty_px: float | None = None,
    batch: dict[str, Any] | None = None,
    **fit_kwargs: Any,
) -> Calibration:
    """Fit a distortion model to harp photos, chosen by how well it predicts held-out photos.

    Parameters
    ----------
    images : MeasureResult, or a sequence of paths, arrays or ImageResult
        Harp photos of one camera and image size, ideally in several orientations (0, 45, 90,
        135 degrees). Already measured photos (a MeasureResult, ImageResults) are used as
        they are; the others are measured through the one runner,
        :func:`calharp.batch.measure` (``batch``: its ``executor``, ``journal``, ``resume``,
        ``progress``), each bad photo an error while the others go on.
    model : {"auto", "poly", "radial", "division", "opencv"}
        "auto" (default): every candidate of :func:`calharp.fit.default_candidates` (poly of
        degree 3..11, the OpenCV family with thin prism, with and without the rational terms,
        radial with tangential terms, division) is fitted without held-out lines and the one
        that predicts them best is kept (:func:`calharp.fit.choose_model`): lines are held out
        by whole orientations (the photos grouped by string direction), else by photos, else by
        alternate lines, the strongest split the set affords. The reason is in
        ``model_chosen_by``; every candidate's figure in ``candidates``.
    degree : int or "auto"
        Degree of the poly model. "auto": the degree that best predicts held-out lines (by BIC
        without validation).
    lines : {"centres", "edges"}
        What is fitted (see :func:`fit_lines`).
    fit_t : float
        Smoothing of the fitted points.
    validate : "loo", int or 0
        "loo" (default): held out as above; K: the chosen model is also cross-validated on K
        folds of photos; 0: no validation (``model="auto"`` then keeps the polynomial of BIC
        degree where its predicted uncertainty stays below ``max_field_sigma_px``, else the
        radial model with tangential terms).
    params : MeasureParams, optional
        Measurement parameters.
    options : calharp.fit.FitOptions, optional
        Fit options shared by the candidates (``**fit_kwargs`` change its fields: ``tangential``,
        ``opencv_terms``, ``allow_single_orientation``, ...).
    max_uncertainty_px : float, optional
        Keep the best-predicting candidate whose 1-sigma uncertainty of the field modulo a
        homography (``fit.field_sigma_max_px``) stays within this over the frame; when none
        does, the best one is kept and ``passed`` is False (``calharp calibrate`` then refuses
        it, naming the candidate that came closest).

    Returns
    -------
    Calibration

    Raises
    ------
    InputError
        No photo could be measured, the photos differ in size, the lines cannot constrain the
        model (one orientation), or the fit did not converge.
    """
    from .fit import FitOptions, choose_model, cross_validate, default_candidates

    if degree != "auto" and (isinstance(degree, bool) or not isinstance(degree, int)
                             or degree % 2 == 0 or not 3 <= degree <= 11):
        raise ValueError(f"degree should be 'auto' or odd, 3 to 11, got {degree!r}")
    if params is not None and not isinstance(params, MeasureParams):
        raise TypeError(f"params should be a MeasureParams, got {type(params).__name__}")
    p = params or MeasureParams()
    measured = measured_photos(images, p, **(batch or {}))
    results = [r if r.error is None else None for r in measured]
    ok = [r for r in measured if r.error is None]
    errors = [r.error for r in measured if r.error is not None]
    if not ok:
        first = f" ({errors[0]})" if errors else ""
        raise InputError(f"no photo could be measured; nothing to fit{first}")
    sizes = {r.size for r in ok}
    if len(sizes) > 1:
        raise InputError(f"the photos have different sizes {sorted(sizes)}; a model is for one "
                         "camera and one image size")
    size = sizes.pop()
    obs, labels, used = fit_lines(ok, lines=lines, fit_t=fit_t, t=p.t)
    if model not in ("auto", "poly", "radial", "division", "opencv"):
        raise ValueError(f"unknown model {model!r}; use auto, poly, radial, division or opencv")
    base = FitOptions.from_kwargs(options, **fit_kwargs)
    do_cv = validate not in (0, "0", None, False) and (len(ok) >= 2 or len(obs) >= 4)
    model_chosen_by = degree_chosen_by = GIVEN
    scores: tuple[Any, ...] = ()
    notes: tuple[Notice, ...] = ()
    cv = None
    alternatives: dict[str, Any] = {}
    try:
        if do_cv:
            choice = choose_model(obs, default_candidates(base, model=model, degree=degree),
                                  image_size=size, max_field_sigma_px=max_uncertainty_px,
                                  residual=model == "auto")
            fit, cv, scores, notes, n_fits = (choice.fit, choice.cross_validation, choice.scores,
                                              choice.notes, choice.n_fits)
            alternatives = choice.alternatives
            if model == "auto":
                model_chosen_by = choice.reason
            if model in ("auto", "poly") and degree == "auto" and choice.options.is_poly:
                polys = [s for s in scores if s.name.startswith("poly") and s.split]
                degree_chosen_by = Decision("degree_held_out", figures={
                    "split": polys[0].split,
                    "held_out_mean_line_rms_px": {s.name.split()[1]: s.held_out_mean_line_rms_px
                                                  for s in polys}}) if polys else GIVEN
            if validate != "loo" and choice.fit.model.type_name == "composite":
                notes = (*notes, Notice("composite_photo_folds", figures={"folds": validate}))
            elif validate != "loo":
                cv = cross_validate(obs, choice.options, image_size=size, folds=int(validate),
                                    split="photos", full=fit)
                n_fits += cv.n_fits
        else:
            fit, model_chosen_by, n_fits = _fit_without_validation(obs, size, base, model,
                                                                   degree, ok)
            if model in ("auto", "poly") and degree == "auto" and fit.model.type_name == "poly":
                degree_chosen_by = Decision("bic")
    except InputError:
        raise  # its words name the parameter at fault for the caller to spell
    except ValueError as exc:
        raise InputError(str(exc)) from None
    if not np.all(np.isfinite(np.asarray(fit.model.params, dtype=np.float64))):
        raise InputError(f"the {model} fit did not converge (non-finite parameters); try "
                         "another model, fewer terms or photos in more orientations")
    meta = fit.model.meta.setdefault("fit", {})
    meta["ambiguity"] = [{"name": c.name, "held_out_mean_line_rms_px":
                          c.held_out_mean_line_rms_px, **c.difference}
                         for c in scores if c.difference is not None]
    held = {row.image: row for row in cv.rows} if cv is not None else {}
    dropped = set(fit.dropped_lines)
    photos, start = [], 0
    for k, r in enumerate(ok):
        n = len(used[k])
        keep = [ln for j, ln in enumerate(used[k]) if start + j not in dropped]
        start += n
        kept = replace(r, lines=keep, centres=[])
        # the photo and its kept lines under the fit, each line corrected and smoothed once
        try:
            after, corrected = remeasure_all([kept, r], fit.model, p)
        except InputError as exc:  # an implicit map that cannot be inverted at some points
            raise InputError(f"refused: the fitted {fit.model.type_name} model is not a "
                             f"correction of its own photos: {exc}; no model written") from None
        # the noise-separated figures from the strings' two edges, before and after the fit
        split_before = pool_splits([c.split for c in r.centres])
        split_after = pool_splits([c.split for c in corrected.centres])
        h = held.get(k)
        shape, shape_err = (None, None) if h is None else held_out_shape(
            corrected, keep, h.held_out_rms_px, fit_t=fit_t, t=p.t)
        photos.append(PhotoReport(
            path=r.path, n_lines=n, n_dropped=n - len(keep),
            before=replace(kept.summary, **split_before),
            in_sample=replace(after.summary, **split_after),
            held_out_rms_px=None if h is None else h.held_out_rms_px,
            held_out_mean_line_rms_px=None if h is None else h.held_out_mean_line_rms_px,
            held_out_shape_rms_px=shape, held_out_shape_rms_err_px=shape_err))
    return Calibration(model=fit.model, fit=fit, cross_validation=cv, photos=photos,
                       results=results, errors=errors, labels=labels,
                       degree_chosen_by=degree_chosen_by, model_chosen_by=model_chosen_by,
                       candidates=tuple(scores), n_fits=n_fits, notes=tuple(notes),
                       alternatives=alternatives, max_uncertainty_px=max_uncertainty_px)


def _fit_without_validation(obs: list[Any], size: tuple[int, int], base: Any, model: str,
                            degree: int | str, results: Sequence[ImageResult] = ()
                            ) -> tuple[Any, Decision, int]:
    """Without validation: the family asked for; for "auto", the polynomial of BIC degree where
    the lines hold 4 orientations and its predicted uncertainty stays below
    ``max_field_sigma_px``, else the radial model with tangential terms (whose structure the
    lines can pin down)."""
    import warnings

    from .counts import orientations, string_angles_of
    from .fit import fit_model

    family = "poly" if model == "auto" else model
    opts = replace(base, model=family, degree=degree if family == "poly" else base.degree)
    if model != "auto":
        return fit_model(obs, opts, image_size=size), GIVEN, 1
    # the strings' orientations, counted as every command counts them (calharp.counts)
    n_groups = len(orientations([a for r in results for a in string_angles_of(r)]))
    if n_groups < 4:
        # fewer than 4 orientations cannot constrain a polynomial: not even tried
        ropts = replace(base, model="radial", tangential=True)
        return fit_model(obs, ropts, image_size=size), Decision(
            "radial_too_few_orientations", "radial",
            {"n_orientations": n_groups, "needed": 4}), 1
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = fit_model(obs, opts, image_size=size)
    sigma = float(fit.field_sigma_max_px)
    reason = Decision("poly_by_uncertainty", "poly", {"field_sigma_max_px": sigma})
    n_fits = 1
    if not sigma <= base.max_field_sigma_px:
        ropts = replace(base, model="radial", tangential=True)
        try:
            rfit = fit_model(obs, ropts, image_size=size)
        except ValueError:
            rfit = None
        n_fits += 1
        if rfit is not None and rfit.field_sigma_max_px < sigma:
            reason = Decision("radial_poly_uncertain", "radial", {
                "poly_field_sigma_max_px": sigma, "n_orientations": len(fit.orientations_deg),
                "field_sigma_max_px": float(rfit.field_sigma_max_px)})
            return rfit, reason, n_fits
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return fit, reason, n_fits
