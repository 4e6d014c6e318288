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
from typing import Any

import numpy as np

from .io import InputError
from .measure import MeasureParams, measure_image, remeasure
from .results import ImageResult, Summary

__all__ = ["Calibration", "PhotoReport", "calibrate", "fit_lines"]


@dataclass(frozen=True)
class PhotoReport:
    """Straightness of one photo's fitted lines: before, after the fit, and held out.

    ``held_out_*`` are the figures of the photo corrected by a model fitted without it (None
    when no cross-validation was run); ``n_dropped`` lines were left out of the fit as outliers.
    """

    path: str | None
    n_lines: int
    n_dropped: int
    before: Summary
    in_sample: Summary
    held_out_rms_px: float | None = None
    held_out_mean_line_rms_px: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "n_lines": self.n_lines, "n_dropped": self.n_dropped,
                "before": self.before.to_dict(), "in_sample": self.in_sample.to_dict(),
                "held_out": {"rms_px": self.held_out_rms_px,
                             "mean_line_rms_px": self.held_out_mean_line_rms_px}}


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
    photos : list of PhotoReport
        One per photo that could be measured, in the order given.
    results : list of ImageResult or None
        The measurements, None for a photo that failed.
    errors : list of str
        One line per photo that failed.
    labels : list of str
        The fitted lines, as "path string 3" / "path line 7", in the fit's order.
    degree_chosen_by : str
        How the poly degree was chosen: "given", "bic" (4 or more line orientations), or the
        held-out mean line RMS of each degree tried (fewer orientations).
    model_chosen_by : str
        With ``model="auto"``, which family was kept and why.
    """

    model: Any
    fit: Any
    cross_validation: Any
    photos: list[PhotoReport]
    results: list[ImageResult | None]
    errors: list[str] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)
    degree_chosen_by: str = "given"
    model_chosen_by: str = "given"

    def to_dict(self) -> dict[str, Any]:
        f = self.fit
        notes = list(f.notes) + (list(self.cross_validation.notes) if self.cross_validation
                                 else [])
        return {
            "schema": "calharp.calibrate/1", "model_type": self.model.type_name,
            "degree": getattr(self.model, "degree", None),
            "degree_chosen_by": self.degree_chosen_by,
            "model_chosen_by": self.model_chosen_by,
            "photos": [p.to_dict() for p in self.photos], "errors": self.errors,
            "fit": {"n_lines": f.n_lines, "n_points": f.n_points,
                    "rms_before_px": f.rms_before_px, "rms_after_px": f.rms_after_px,
                    "mean_line_rms_after_px": f.mean_line_rms_after_px,
                    "dropped_lines": [self.labels[j] for j in f.dropped_lines],
                    "dropped_points": int(sum(f.dropped_points.values())),
                    "warnings": list(f.warnings), "notes": notes,
                    "coverage": np.asarray(f.coverage).tolist()},
        }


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


def calibrate(
    images: Sequence[str | os.PathLike | np.ndarray | ImageResult],
    *,
    model: str = "auto",
    degree: int | str = "auto",
    lines: str = "centres",
    fit_t: float = 10.0,
    validate: str | int = "loo",
    params: MeasureParams | None = None,
    command: str | None = None,
    **fit_kwargs: Any,
) -> Calibration:
    """Fit a distortion model to harp photos and validate it on held-out photos.

    Parameters
    ----------
    images : sequence of paths, arrays or ImageResult
        Harp photos of one camera and image size, ideally in several orientations (0, 45, 90,
        135 degrees). Already measured photos (ImageResult) are used as they are.
    model : {"auto", "poly", "radial", "division", "opencv"}
        "auto" (default): the polynomial when the lines constrain it (its predicted 1-sigma
        uncertainty stays below ``max_field_sigma_px``, 0.2 px, over the whole frame, which
        takes about 4 line orientations covering the frame), else the radial model with
        tangential terms and a free centre, whose structure the lines can pin down; the
        reason is in ``model_chosen_by``.
    degree : int or "auto"
        Degree of the poly model. "auto": with 4 or more line orientations, the degree of lowest
        BIC up to 11; with fewer (a line grid, two harp orientations), where the polynomial is
        poorly constrained away from the lines and BIC overfits, the degree whose fit best
        predicts held-out lines (half of the lines, alternately), when validation is on.
    lines : {"centres", "edges"}
        What is fitted (see :func:`fit_lines`).
    fit_t : float
        Smoothing of the fitted points.
    validate : "loo", int or 0
        Cross-validation: leave one photo out, K folds, or none. With a single photo its lines
        are split in two halves.
    params : MeasureParams, optional
        Measurement parameters.
    command : str, optional
        Recorded in the model's provenance.
    **fit_kwargs
        Passed to :func:`calharp.fit.fit_model` (``tangential``, ``opencv_terms``,
        ``allow_single_orientation``, ...).

    Returns
    -------
    Calibration

    Raises
    ------
    InputError
        No photo could be measured, the photos differ in size, the lines cannot constrain the
        model (one orientation), or the fit did not converge.
    """
    from .fit import cross_validate, fit_model

    p = params or MeasureParams()
    results: list[ImageResult | None] = []
    errors: list[str] = []
    for item in images:
        if isinstance(item, ImageResult):
            results.append(item)
            continue
        try:
            results.append(measure_image(item, p))
        except InputError as exc:
            errors.append(str(exc))
            results.append(None)
    ok = [r for r in results if r is not None]
    if not ok:
        first = f" ({errors[0]})" if errors else ""
        raise InputError(f"no photo could be measured; nothing to fit{first}")
    sizes = {(r.width, r.height) for r in ok}
    if len(sizes) > 1:
        raise InputError(f"the photos have different sizes {sorted(sizes)}; a model is for one "
                         "camera and one image size")
    size = sizes.pop()
    obs, labels, used = fit_lines(ok, lines=lines, fit_t=fit_t, t=p.t)
    if model not in ("auto", "poly", "radial", "division", "opencv"):
        raise ValueError(f"unknown model {model!r}; use auto, poly, radial, division or opencv")
    family = "poly" if model == "auto" else model
    kw: dict[str, Any] = dict(model=family, image_size=size, **fit_kwargs)
    if family == "poly":
        kw["degree"] = degree
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            fit = fit_model(obs, command=command, **kw)
        except ValueError as exc:
            raise InputError(str(exc)) from None
    model_chosen_by = "given"
    limit = float(fit_kwargs.get("max_field_sigma_px", 0.2))
    sigma = float(getattr(fit, "field_sigma_max_px", 0.0))
    if model == "auto":
        model_chosen_by = (f"poly: predicted uncertainty of the correction <= {sigma:.3g} px "
                           "over the frame")
        if not sigma <= limit:
            # the lines cannot pin a polynomial down away from them (fewer than 4 line
            # orientations, or uncovered parts of the frame): a radial model's structure can
            rkw = {**{k: v for k, v in kw.items() if k != "degree"}, "model": "radial",
                   "tangential": True}
            try:
                rfit = fit_model(obs, command=command, **rkw)
            except ValueError:
                rfit = None
            rsig = float(getattr(rfit, "field_sigma_max_px", np.inf)) if rfit else np.inf
            if rfit is not None and rsig < sigma:
                model_chosen_by = (
                    f"radial (k1..k3, p1, p2, free centre): the lines cannot constrain a "
                    f"polynomial (its predicted uncertainty reaches {sigma:.3g} px away from the "
                    f"lines, with {len(fit.orientations_deg)} line orientations); the radial "
                    f"model's is {rsig:.3g} px. Photograph the harp at 0/45/90/135 degrees for "
                    "a polynomial, or pass --model poly to force one")
                fit, kw, family = rfit, rkw, "radial"
                caught = []  # the polynomial's warnings are answered by the fall-back
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    chosen_by = "bic" if family == "poly" and degree == "auto" else "given"
    if (chosen_by == "bic" and len(fit.orientations_deg) < 4
            and validate not in (0, "0", None) and len(obs) >= 8):
        # with fewer than 4 line orientations the polynomial is poorly constrained away from
        # the lines and BIC, which only sees the fitted lines, climbs to degree 11; hold out
        # half of the lines instead and keep the degree that predicts them best
        scores = {}
        for d in (3, 5, 7, 9, 11):
            try:
                cvd = cross_validate(obs, split="lines", **{**kw, "degree": d})
            except ValueError:
                continue
            scores[d] = cvd.held_out_mean_line_rms_px
        finite = {d: v for d, v in scores.items() if np.isfinite(v)}
        if finite:
            best = min(finite, key=finite.get)
            kw["degree"] = best
            fit = fit_model(obs, command=command, **kw)
            chosen_by = "held-out lines: " + ", ".join(f"{d}: {v:.4f} px"
                                                       for d, v in finite.items())
    if not np.all(np.isfinite(np.asarray(fit.model.params, dtype=np.float64))):
        raise InputError(f"the {model} fit did not converge (non-finite parameters); try "
                         "another model, fewer terms or photos in more orientations")
    cv = None
    if validate not in (0, "0", None) and (len(ok) >= 2 or len(obs) >= 4):
        folds = None if validate == "loo" else int(validate)
        try:
            cv = cross_validate(obs, folds=folds, **kw)
        except ValueError:
            cv = None
    held = {row.image: row for row in cv.rows} if cv is not None else {}
    dropped = set(fit.dropped_lines)
    photos, start = [], 0
    for k, r in enumerate(ok):
        n = len(used[k])
        keep = [ln for j, ln in enumerate(used[k]) if start + j not in dropped]
        start += n
        kept = replace(r, lines=keep, centres=[])
        after = remeasure(kept, fit.model, p)
        h = held.get(k)
        photos.append(PhotoReport(
            path=r.path, n_lines=n, n_dropped=n - len(keep), before=kept.summary,
            in_sample=after.summary,
            held_out_rms_px=None if h is None else h.held_out_rms_px,
            held_out_mean_line_rms_px=None if h is None else h.held_out_mean_line_rms_px))
    return Calibration(model=fit.model, fit=fit, cross_validation=cv, photos=photos,
                       results=results, errors=errors, labels=labels, degree_chosen_by=chosen_by,
                       model_chosen_by=model_chosen_by)
