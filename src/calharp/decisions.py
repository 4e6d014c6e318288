"""The library's decisions and notices as data: what was decided (a code), about what (the
subject), on which figures; and their words.

`calharp.fit.choose_model` and `calharp.calibrate` say why they kept a model with a
:class:`Decision` and what the set could not tell with a :class:`Notice`; `calharp.fit.fit_model`
and `calharp.fit.cross_validate` give their warnings and notes as Notices too; tests and programs
read their ``code`` and ``figures``. The prose is written here once, one template per code
(:func:`describe`), for the command line, the report and the JSON's text fields, which keep
the words they always had.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, overload

__all__ = ["GIVEN", "Decision", "Notice", "describe"]


@dataclass(frozen=True)
class Notice:
    """Something the library noticed and tells: a code, its subject, its figures.

    Attributes
    ----------
    code : str
        What kind of notice (one of `describe`'s templates).
    subject : str
        What it is about (a candidate's name, several names joined by ", ", or "").
    figures : mapping of str to object
        The numbers and words it rests on, with their units in their names.
    """

    code: str
    subject: str = ""
    figures: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.code not in _WORDS:
            raise ValueError(f"unknown {type(self).__name__} code {self.code!r}")

    def __str__(self) -> str:
        return describe(self)


@dataclass(frozen=True)
class Decision(Notice):
    """A choice the library made (which model, which degree) and what it rests on."""


def _degrees(f: Mapping[str, Any]) -> str:
    return ", ".join(f"{d}: {v:.4f} px" for d, v in f["held_out_mean_line_rms_px"].items())


_NO_VALIDATION = "(no validation: the model was not chosen by prediction)"

_WORDS: dict[str, Callable[[str, Mapping[str, Any]], str]] = {
    # the model (Calibration.model_chosen_by, ModelChoice.reason)
    "given": lambda s, f: "given",
    "best_predictor": lambda s, f: (
        f"{s}: predicts held-out lines (by {f['split']}) to {f['mean_line_rms_px']:.4f} px "
        f"mean line RMS, the best of {f['n_scored']} candidates scored"),
    "best_within_uncertainty": lambda s, f: (
        f"{s}: predicts held-out lines (by {f['split']}) to {f['mean_line_rms_px']:.4f} px "
        f"mean line RMS, the best of {f['n_scored']} candidates scored whose 1-sigma "
        f"uncertainty modulo a homography is within {f['max_field_sigma_px']:g} px "
        f"({f['better']} predicts {f['better_mean_line_rms_px']:.4f} px, but its uncertainty "
        f"reaches {f['better_field_sigma_max_px']:.3g} px)"),
    "composite_predictor": lambda s, f: (
        f"{s}: predicts held-out lines (by {f['split']}) to {f['mean_line_rms_px']:.4f} px "
        f"mean line RMS, the best of {f['n_scored']} candidates scored, better than "
        f"{f['other']} ({f['other_mean_line_rms_px']:.4f} px) beyond the noise"),
    "no_validation": lambda s, f: f"{s}: no validation",
    "none_scored": lambda s, f: f"{s}: no candidate could be scored",
    "poly_by_uncertainty": lambda s, f: (
        f"poly: predicted uncertainty of the correction <= {f['field_sigma_max_px']:.3g} px over "
        f"the frame {_NO_VALIDATION}"),
    "radial_too_few_orientations": lambda s, f: (
        f"radial (k1..k3, p1, p2, free centre): the lines cannot constrain a polynomial "
        f"({f['n_orientations']} line orientations, {f['needed']} needed; no validation: the "
        "model was not chosen by prediction)"),
    "radial_poly_uncertain": lambda s, f: (
        f"radial (k1..k3, p1, p2, free centre): the lines cannot constrain a polynomial (its "
        f"predicted uncertainty reaches {f['poly_field_sigma_max_px']:.3g} px away from the "
        f"lines, with {f['n_orientations']} line orientations); the radial model's is "
        f"{f['field_sigma_max_px']:.3g} px {_NO_VALIDATION}"),
    # the degree (Calibration.degree_chosen_by)
    "bic": lambda s, f: "bic",
    "degree_held_out": lambda s, f: f"held-out {f['split']}: {_degrees(f)}",
    # what the set could not tell (ModelChoice.notes, CandidateScore.note)
    "not_scored_weaker_split": lambda s, f: (
        f"{s}: not scored, the set cannot tell how they predict held-out {f['split']}; "
        "photograph more orientations to let them compete, or ask for one"),
    "held_out_only_weakly": lambda s, f: (
        f"not scored: with {f['needed']} orientations needed in every training fold it can "
        f"only be held out by {f['split']}, a weaker split than by {f['strongest']}"),
    "too_few_orientations": lambda s, f: (
        f"not scored: the set has {f['n_orientations']} line orientation(s), the family needs "
        f"{f['needed']}"),
    "composite_scored": lambda s, f: (
        f"{f['physical']} then a polynomial residual of degree {f['degree']}, ridge weight "
        f"{f['weight']:g} (the best of {', '.join(f'{w:g}' for w in f['weights'])} on held-out "
        "orientations)" + ("" if f["first"] else
                           f"; not better than {f['other']} beyond the noise, so not chosen")),
    "composite_photo_folds": lambda s, f: (
        f"{f['folds']} photo folds asked: the composite model is held out by orientations "
        "only (its weight is chosen on them); its held-out figures are those"),
    "composite_not_scored": lambda s, f: (
        "not scored: the residual could not be fitted in every fold"),
    "unconstrained_set": lambda s, f: (
        f"no candidate is constrained by the {f['n_orientations']} line orientation(s) of this "
        "set"),
}


def _one_orientation(s: str, f: Mapping[str, Any]) -> str:
    return (f"all lines share one orientation (spread {f['spread_deg']:.1f} deg < "
            f"{f['min_spread_deg']:g} deg): the model is unconstrained along the lines; "
            "photograph the harp in several orientations")


_WORDS.update({
    # the fit's warnings (FitResult.warnings): the title first, in capitals where it is loud
    "single_orientation": _one_orientation,
    "few_orientations": lambda s, f: (
        f"only {f['n_orientations']} line orientations "
        f"({', '.join(f'{g:.0f}' for g in f['orientations_deg'])} deg): a polynomial model is "
        "not constrained by fewer than 4 (three families of lines can be kept straight by maps "
        "that are not homographies); expect errors of pixels away from the lines; add harp "
        "orientations"),
    "short_lines_left_out": lambda s, f: (
        f"{len(f['lines'])} lines have fewer than {f['min_points']} points and were left out: "
        f"{f['lines']}"),
    "empty_cells": lambda s, f: (
        f"{len(f['cells'])} of {f['n_cells']} frame cells hold no line point (col, row): "
        f"{f['cells']}; the model is extrapolated there"),
    "poorly_constrained": lambda s, f: (
        f"the predicted 1-sigma uncertainty of the correction modulo a homography reaches "
        f"{f['field_sigma_max_px']:.3g} px (grid cell col {f['col']}, row {f['row']} of "
        f"{f['n_cols']} x {f['n_rows']}; point noise {f['noise_px']:.3g} px): the lines do not "
        "pin the model down there; add orientations or cover the frame"),
    "outlier_lines_dropped": lambda s, f: (
        f"dropped {len(f['lines'])} outlier lines {f['lines']} (robust line RMS > "
        f"{f['line_rms_threshold_px']:.3g} px)"),
    "outlier_points_dropped": lambda s, f: (
        f"dropped {f['n_points']} outlier points (|residual| > {f['threshold_px']:.3g} px)"),
})



def _weaker_split(s: str, f: Mapping[str, Any]) -> str:
    tried = "; ".join(f"{t['split']}: the set has one" if t["fold"] is None
                      else f"{t['split']}: fold {t['fold']} would keep {t['orientations']}"
                      for t in f["tried"])
    return (f"held out by {f['split']}: the set cannot afford a stronger split (the model needs "
            f"{f['needed']} line orientations in every training fold; {tried})"
            + ("" if f["affordable"] else
               "; its held-out figures mostly measure an unconstrained model"))


_WORDS.update({
    # the fit's notes (FitResult.notes): what straightness cannot tell
    "modulo_homography": lambda s, f: (
        "straightness cannot see a homography of the corrected image: the fitted model is "
        "defined modulo a homography (poly: affine part fixed to the identity and 2 projective "
        "terms fixed by a[u^2] + b[uv] = 0, a[uv] + b[v^2] = 0); compare models with "
        "field_difference"),
    "opencv_nominal_focal": lambda s, f: (
        f"opencv: the focal length f = {f['focal_px']:.6g} px is a nominal normalisation, "
        "unobservable from straightness (only k1/f^2, k2/f^4, ... matter)"),
    "centre_on_bound": lambda s, f: (
        f"the distortion centre ({f['centre_px'][0]:.1f}, {f['centre_px'][1]:.1f}) is held on "
        f"the bound of the frame (centre_margin {f['centre_margin']:g}) in "
        f"{' and '.join(f['coordinates'])}: the lines pull it further out, where the family "
        "would stand for a non-radial warp rather than a lens's distortion about its centre "
        "(docs/calibration.md)"),
    "opencv_rational_cancel": lambda s, f: (
        f"opencv: {', '.join(f['terms'])} are large: numerator and denominator of the rational "
        "term nearly cancel, so the coefficients are poorly determined even though the map is "
        "(compare maps with field_difference)"),
    "composite_residual": lambda s, f: (
        f"composite: {f['physical']} then a polynomial residual of degree {f['degree']} (ridge "
        f"weight {f['weight']:g}, chosen by held-out orientations); the residual moves the "
        f"physical correction by up to {f['max_px']:.3g} px ({f['rms_px']:.3g} px RMS) modulo "
        "a homography"),
    # the cross-validation's notes (CrossValidation.notes, a CandidateScore's split)
    "held_out_kept_lines": lambda s, f: (
        f"held-out figures use the lines and points the {f['fit']} fit kept"),
    "weaker_split": _weaker_split,
    "weak_training_folds": lambda s, f: (
        f"WARNING: training folds with fewer than {f['needed']} line orientations (fold, "
        f"orientations) {list(f['folds'])}: their held-out figures mostly measure "
        "the unconstrained model"),
    "alternate_lines": lambda s, f: (
        "alternate lines held out within photos: neighbouring lines carry nearly the same "
        "information, so this underestimates the error on a new photo"),
    "composite_weight_optimistic": lambda s, f: (
        _WORDS["composite_scored"](s, f) + "; its weight was chosen on the same held-out "
        "orientations, so its held-out figure is slightly optimistic"),
})

#: the title a notice's words begin with (a warning the reader must not miss)
_TITLES = {"single_orientation": "SINGLE ORIENTATION", "few_orientations": "FEW ORIENTATIONS",
           "poorly_constrained": "POORLY CONSTRAINED"}


@overload
def describe(notice: Notice | str) -> str: ...


@overload
def describe(notice: None) -> None: ...


def describe(notice: Notice | str | None) -> str | None:
    """The words of a :class:`Notice` or :class:`Decision` (a string is its own words)."""
    if notice is None or isinstance(notice, str):
        return notice
    title = _TITLES.get(notice.code)
    return f"{title}: {body(notice)}" if title else body(notice)


def body(notice: Notice) -> str:
    """The words of a notice without its title."""
    return _WORDS[notice.code](notice.subject, notice.figures)


#: The decision of a caller who gave the model (or the degree) itself.
GIVEN = Decision("given")
