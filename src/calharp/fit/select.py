"""Choosing the model by prediction: each candidate is scored on lines it was not fitted to.

Candidates: the polynomial degrees, the OpenCV family (radial k1..k3, tangential p1, p2, thin
prism s1..s4), Brown's radial model with tangential terms, and the division model. Each is
scored by the held-out mean line RMS on the strongest split the set affords it
(`calharp.fit.crossval`): whole orientations, else photos, else lines. The choice ranks a
candidate scored on held-out orientations above one that could only be scored on a weaker split
(a polynomial needs 4 orientations in every training fold, so a set of exactly 4 cannot tell how
it predicts an orientation it has not seen, and a polynomial fitted without one orientation
does not predict it), then by the score; a candidate that could only be scored on a weaker
split is therefore not fitted at all. A candidate that the whole set cannot constrain (a
polynomial with fewer than 4 orientations) is reported but not chosen, unless no candidate is
constrained.
"""

from __future__ import annotations

import warnings as _warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..models.compare import field_difference
from ._lsq import blas_limits
from .core import FitResult, fit_model
from .crossval import (
    LEVELS,
    CrossValidation,
    FoldPlan,
    auto_plan,
    line_groups,
    positions_in_photos,
    rows_from_scores,
    score_folds,
)
from .lines import as_lines, group_index, orientation_groups, orientations_deg
from .options import FitOptions, needed_orientations

__all__ = ["Candidate", "CandidateScore", "ModelChoice", "choose_model", "default_candidates"]

DEGREES = (3, 5, 7, 9, 11)


@dataclass(frozen=True)
class Candidate:
    """A model family (and its terms) competing in `choose_model`."""

    name: str
    options: FitOptions


def default_candidates(base: FitOptions | None = None, *, model: str = "auto",
                       degree: int | str = "auto") -> list[Candidate]:
    """The candidates for ``calharp calibrate --model MODEL --degree DEGREE``.

    "auto": poly of degrees 3..11, ``opencv prism`` (k1..k3, p1, p2, s1..s4), ``radial``
    (k1..k3, p1, p2) and ``division`` (k1, k2). The rational k4..k6 are left to
    ``model="opencv", opencv_terms="full"``: at zero they are degenerate with k1..k3, so they
    need a second stage, which doubled the cost of the choice and never won on harp sets.
    A family: that family (poly: the degrees 3..11 when `degree` is "auto", else that degree).
    """
    b = base or FitOptions()
    out: list[Candidate] = []
    if model in ("auto", "poly"):
        degs = DEGREES if degree == "auto" else (int(degree),)
        out += [Candidate(f"poly {d}", replace(b, model="poly", degree=d)) for d in degs]
    if model == "auto":
        out += [Candidate("opencv prism", replace(b, model="opencv", opencv_terms="prism")),
                Candidate("radial", replace(b, model="radial", tangential=True)),
                Candidate("division", replace(b, model="division"))]
    elif model == "radial":
        out.append(Candidate("radial", replace(b, model="radial")))
    elif model == "division":
        out.append(Candidate("division", replace(b, model="division")))
    elif model == "opencv":
        terms = b.opencv_terms if isinstance(b.opencv_terms, str) else "custom"
        out.append(Candidate(f"opencv {terms}", replace(b, model="opencv")))
    elif model != "poly":
        raise ValueError(f"unknown model {model!r}; use auto, poly, radial, division or opencv")
    return out


@dataclass(frozen=True)
class CandidateScore:
    """A candidate's predicted error on a new photo.

    Attributes
    ----------
    name : str
    split : {"orientations", "photos", "lines"} or None
        How its lines were held out (None: not scored).
    n_folds : int
    held_out_mean_line_rms_px, held_out_rms_px : float
        Mean line RMS and pooled RMS of all held-out lines (NaN: not scored or a fold failed).
    fold_mean_line_rms_px : tuple of float
        Per fold, the mean line RMS of its held-out lines.
    constrained : bool
        The whole set holds the orientations the family needs (4 for poly, 2 for the others).
    chosen : bool
    note : str or None
        Why it was not scored, or why its split is weaker than by orientations.
    field_sigma_max_px : float
        Its fit to all lines: the largest 1-sigma of the field modulo a homography over the
        frame (`predicted_field_sigma`); NaN when it was not fitted to all lines.
    within_noise : bool
        Its predicted error is within the noise of the best candidate's (see `NOISE_SE`).
    difference : dict or None
        For a candidate within the noise of the chosen one (and fitted to all lines): the
        field difference to the chosen model modulo a homography, ``{"max_px", "rms_px",
        "at_px"}`` (``at_px``: the photo pixel (x, y) of the largest difference).
    """

    name: str
    split: str | None
    n_folds: int
    held_out_mean_line_rms_px: float
    held_out_rms_px: float
    fold_mean_line_rms_px: tuple[float, ...]
    constrained: bool
    chosen: bool = False
    note: str | None = None
    field_sigma_max_px: float = float("nan")
    within_noise: bool = False
    difference: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "split": self.split, "n_folds": self.n_folds,
                "held_out_mean_line_rms_px": self.held_out_mean_line_rms_px,
                "held_out_rms_px": self.held_out_rms_px,
                "fold_mean_line_rms_px": list(self.fold_mean_line_rms_px),
                "constrained": self.constrained, "chosen": self.chosen, "note": self.note,
                "field_sigma_max_px": _finite_or_none(self.field_sigma_max_px),
                "within_noise": self.within_noise, "field_difference": self.difference}


def _finite_or_none(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


AMBIGUITY_GRID = (36, 24)
"""Grid of the ambiguity's field differences (a quarter of `field_difference`'s default points:
the homography's fit dominated the cost; the max moves by a few percent)."""

NOISE_SE = 2.0
"""A candidate's predicted error is within the noise of the best's when the mean log ratio of
their held-out line RMS, line by line, is at most this many standard errors above zero."""


def within_noise(a: Any, b: Any) -> bool:
    """Whether the held-out line RMS of `a` is within the noise of that of `b` (`NOISE_SE`).

    Parameters
    ----------
    a, b : FoldScores
        Two candidates scored on the same folds.

    Notes
    -----
    The lines are paired (both models are measured on the same held-out lines) and compared
    by the log of the ratio of their RMS: a family that cannot follow the lens misses some
    lines by pixels and others not at all, and a difference in pixels would then have a
    standard error as large as its mean. The standard error treats lines as independent;
    lines of one fold share its fitted model, so it is if anything small, and fewer
    candidates count as alike than a clustered estimate would say.
    """
    both = a.held & b.held & (a.line_rms_px > 0) & (b.line_rms_px > 0)
    if both.sum() < 2:
        return False
    d = np.log(a.line_rms_px[both] / b.line_rms_px[both])
    mean = float(d.mean())
    se = float(d.std(ddof=1)) / np.sqrt(d.size)
    return mean <= NOISE_SE * se


@dataclass(frozen=True)
class ModelChoice:
    """What `choose_model` found.

    Attributes
    ----------
    name : str
        The chosen candidate.
    options : FitOptions
        Its options.
    fit : FitResult
        Its fit on all lines (with outlier rejection and diagnostics).
    scores : tuple of CandidateScore
        Every candidate, in the order given.
    cross_validation : CrossValidation or None
        The chosen candidate's held-out figures per photo (None without validation).
    reason : str
        Why it was chosen.
    notes : tuple of str
    n_fits : int
        Fits run in all: the reference fit, the folds (one polynomial ladder per fold scores
        every degree), the final fit when it is not the reference, the candidates tried when
        the best one's uncertainty exceeds the limit, and those fitted to measure the
        ambiguity.
    passed : bool
        The chosen fit's uncertainty is within `max_field_sigma_px` (True without a limit).
    alternatives : dict of str to FitResult
        The other candidates fitted to all lines (tried for the limit, or within the noise).
    """

    name: str
    options: FitOptions
    fit: FitResult
    scores: tuple[CandidateScore, ...]
    cross_validation: CrossValidation | None
    reason: str
    notes: tuple[str, ...]
    n_fits: int
    passed: bool = True
    alternatives: dict[str, FitResult] = field(default_factory=dict)


def _n_groups(lines) -> int:
    ang = orientations_deg(lines)
    gidx = group_index(ang, orientation_groups(ang))
    _, cnt = np.unique(gidx, return_counts=True)
    return int((cnt >= min(3, cnt.max())).sum())


def choose_model(
    lines: Iterable[Any],
    candidates: Sequence[Candidate],
    *,
    image_size: Sequence[int],
    validate: bool = True,
    reference: FitResult | None = None,
    max_field_sigma_px: float | None = None,
    ambiguity: bool = True,
) -> ModelChoice:
    """Fit every candidate without held-out lines; keep the one that predicts them best.

    Parameters
    ----------
    lines : sequence of LineObs or (points, image_index)
    candidates : sequence of Candidate
        See `default_candidates`.
    image_size : (W, H)
    validate : bool
        Score the candidates (with one candidate, its held-out figures). Without validation the
        first constrained candidate is kept.
    reference : FitResult, optional
        A robust fit already made, whose outlier decisions the folds reuse (with one
        candidate, its fit: it is not repeated).
    max_field_sigma_px : float, optional
        Keep the best candidate whose fit to all lines has a 1-sigma uncertainty of the field
        modulo a homography (`predicted_field_sigma`) within this, trying them in the order of
        their scores; when none has, the best is kept with ``passed=False``.
    ambiguity : bool
        Fit the candidates whose predicted error is within the noise of the best's to all
        lines, and give their field difference to the chosen model (`CandidateScore`).

    Returns
    -------
    ModelChoice

    Notes
    -----
    One robust fit (a polynomial of degree 7 when several candidates compete on 4 or more
    orientations, else the first physical candidate, or the one candidate) decides which lines
    and points are outliers; every fold fit reuses its decisions instead of repeating the
    rejection. The chosen candidate is then fitted to all lines with
    outlier rejection and diagnostics (unless it is the reference itself).
    """
    obs = as_lines(lines)
    if not candidates:
        raise ValueError("no candidate models given")
    polys = [c for c in candidates if c.options.is_poly and isinstance(c.options.degree, int)]
    ref_cand = candidates[0] if len(candidates) == 1 else None  # whose fit the reference is
    n_fits = 0
    if reference is None:
        physical = [c for c in candidates if not c.options.is_poly]
        if len(candidates) > 1 and (_n_groups(obs) >= 4 or not physical):
            # outliers are judged by a flexible model (so that a family's misfit is not taken
            # for outliers): the polynomial of degree 7, or the highest degree asked for below
            ref_deg = min(max((c.options.degree for c in polys), default=7), 7)
            ref_opts = replace(candidates[0].options, model="poly", degree=ref_deg,
                               diagnostics=False)
            with _warnings.catch_warnings():
                _warnings.simplefilter("ignore", UserWarning)  # told by the final fit
                reference = fit_model(obs, ref_opts, image_size=image_size)
            ref_cand = None
        else:
            # one candidate; or fewer than 4 orientations, where a polynomial is unconstrained
            # (and its LM wanders): the first physical model judges the outliers
            ref_cand = physical[0] if len(candidates) > 1 else candidates[0]
            reference = fit_model(obs, ref_cand.options, image_size=image_size)
        n_fits += 1
    kept = reference.kept_lines(obs)
    idx = [i for i, _ in kept]
    kl = [o for _, o in kept]
    pos = positions_in_photos(obs, idx)
    n_groups = _n_groups(kl)
    constrained = [n_groups >= needed_orientations(c.options) for c in candidates]
    score_all = not any(constrained)
    notes: list[str] = []

    plans: dict[int, tuple[FoldPlan, str | None]] = {}
    scores_of: dict[int, Any] = {}
    skipped: dict[int, str] = {}
    if validate and (len({o.image for o in kl}) >= 2 or len(kl) >= 4):
        by_level: dict[tuple, list[int]] = {}
        gidx = line_groups(kl)
        by_need: dict[int, tuple[FoldPlan, str | None]] = {}
        for k, c in enumerate(candidates):
            if constrained[k] or score_all:
                need = needed_orientations(c.options)
                if need not in by_need:
                    by_need[need] = auto_plan(kl, need, pos, gidx)
                plans[k] = by_need[need]
        strongest = min((LEVELS.index(p.level) for p, _ in plans.values()), default=0)
        for k in list(plans):
            level = LEVELS.index(plans[k][0].level)
            if level > strongest:
                # ranked below every candidate scored on the stronger split: it cannot be
                # chosen, so it is not fitted
                need = needed_orientations(candidates[k].options)
                skipped[k] = (f"not scored: with {need} orientations needed in every training "
                              f"fold it can only be held out by {plans[k][0].level}, a weaker "
                              f"split than by {LEVELS[strongest]}")
                del plans[k]
                continue
            key = (plans[k][0].level, tuple(plans[k][0].fold_of.tolist()))
            by_level.setdefault(key, []).append(k)
        for ks in by_level.values():
            plan = plans[ks[0]][0]
            res = score_folds(kl, plan, [candidates[k].options for k in ks], image_size)
            for k, s in zip(ks, res, strict=True):
                scores_of[k] = s
            n_poly = sum(1 for k in ks if candidates[k].options.is_poly)
            n_fits += plan.n_folds * ((1 if n_poly else 0) + len(ks) - n_poly)

    def rank(k: int) -> tuple[int, float]:
        s = scores_of[k]
        v = s.mean_line_rms_px
        return (LEVELS.index(plans[k][0].level), v if np.isfinite(v) else np.inf)

    eligible = [k for k in scores_of if (constrained[k] or score_all)
                and np.isfinite(scores_of[k].mean_line_rms_px)]
    ranked = sorted(eligible, key=rank)
    full_fits: dict[int, FitResult] = {}
    if ref_cand is not None:
        full_fits[candidates.index(ref_cand)] = reference

    said: dict[int, list[Any]] = {}

    def full_fit(k: int, light: bool = False) -> FitResult | None:
        nonlocal n_fits
        if k not in full_fits:
            n_fits += 1
            try:
                with _warnings.catch_warnings(record=True) as caught:
                    _warnings.simplefilter("always")
                    if light:
                        # only to compare with: the lines and points the reference kept, no
                        # rejection of its own, from its last fold's solution
                        opts = replace(candidates[k].options, robust=False)
                        start = getattr(scores_of.get(k), "last_model", None)
                        if start is not None and not opts.is_poly:
                            opts = replace(opts, model=start)
                        full_fits[k] = fit_model(kl, opts, image_size=image_size)
                    else:
                        full_fits[k] = fit_model(obs, candidates[k].options,
                                                 image_size=image_size)
                said[k] = list(caught)  # told only for the model kept
            except (ValueError, np.linalg.LinAlgError):
                return None
        return full_fits[k]

    def passes(f: FitResult | None) -> bool:
        if f is None:
            return False
        if max_field_sigma_px is None or not f.field_sigma_px.size:
            return True  # no limit, or fitted without diagnostics: nothing to hold it to
        return float(f.field_sigma_max_px) <= max_field_sigma_px

    passed = True
    if ranked:
        best = ranked[0]
        s = scores_of[best]
        reason = (f"{candidates[best].name}: predicts held-out lines (by {plans[best][0].level}) "
                  f"to {s.mean_line_rms_px:.4f} px mean line RMS, the best of "
                  f"{len(eligible)} candidates scored")
        if not passes(full_fit(best)):
            # the best predictor that its own lines cannot pin down is not kept: the next
            # one that they can
            first = best
            ok = next((k for k in ranked[1:] if passes(full_fit(k))), None)
            if ok is None:
                passed = False
                best = first
            else:
                best = ok
                s = scores_of[best]
                sig = full_fits[first].field_sigma_max_px if full_fits.get(first) else np.nan
                reason = (f"{candidates[best].name}: predicts held-out lines (by "
                          f"{plans[best][0].level}) to {s.mean_line_rms_px:.4f} px mean line RMS,"
                          f" the best of {len(eligible)} candidates scored whose 1-sigma "
                          f"uncertainty modulo a homography is within {max_field_sigma_px:g} px "
                          f"({candidates[first].name} predicts "
                          f"{scores_of[first].mean_line_rms_px:.4f} px, but its uncertainty "
                          f"reaches {sig:.3g} px)")
        if skipped:
            notes.append(f"{', '.join(candidates[k].name for k in skipped)}: not scored, the "
                         f"set cannot tell how they predict held-out {plans[best][0].level}; "
                         "photograph more orientations to let them compete, or ask for one")
    else:
        best = next((k for k in range(len(candidates)) if constrained[k]), 0)
        reason = (f"{candidates[best].name}: " + ("no validation" if not scores_of else
                                                  "no candidate could be scored"))
    if score_all:
        notes.append(f"no candidate is constrained by the {n_groups} line orientation(s) of "
                     "this set")
    chosen = candidates[best]
    fit = full_fit(best)
    if fit is None:
        fit = fit_model(obs, chosen.options, image_size=image_size)  # raises what it raises
        n_fits += 1
    full_fits[best] = fit
    for w in said.get(best, ()):
        _warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    passed = passed and passes(fit)

    # the ambiguity: the candidates the held-out lines cannot tell from the best
    near: set[int] = set()
    alike: set[int] = set()
    if ranked and ambiguity:
        ref_k = ranked[0]
        same = {k for k in ranked
                if plans[k][0].level == plans[ref_k][0].level
                and np.array_equal(plans[k][0].fold_of, plans[ref_k][0].fold_of)}
        alike = {ref_k} | {k for k in same if within_noise(scores_of[k], scores_of[ref_k])}
        near = alike - {best}
    differences: dict[int, dict[str, Any]] = {}
    for k in sorted(near):
        other = full_fit(k, light=True)
        if other is None:
            continue
        with blas_limits():  # small products: a second BLAS thread only waits
            fd = field_difference(fit.model, other.model, image_size, grid=AMBIGUITY_GRID)
        differences[k] = {"max_px": fd.max_px, "rms_px": fd.rms_px,
                          "at_px": [float(v) for v in fd.max_at_px]}

    out_scores = []
    for k, c in enumerate(candidates):
        s = scores_of.get(k)
        f = full_fits.get(k)
        sig = float(f.field_sigma_max_px) if f is not None and f.field_sigma_px.size else np.nan
        extra = {"field_sigma_max_px": sig, "within_noise": k in alike,
                 "difference": differences.get(k)}
        if s is None:
            note = skipped.get(k) or ((
                f"not scored: the set has {n_groups} line orientation(s), the family needs "
                f"{needed_orientations(c.options)}") if not constrained[k] else None)
            out_scores.append(CandidateScore(c.name, None, 0, float("nan"), float("nan"), (),
                                             constrained[k], k == best, note, **extra))
            continue
        plan, pnote = plans[k]
        out_scores.append(CandidateScore(
            c.name, plan.level, plan.n_folds, s.mean_line_rms_px, s.rms_px,
            s.fold_mean_line_rms_px, constrained[k], k == best, pnote, **extra))
    cv = None
    if best in scores_of:
        plan, pnote = plans[best]
        s = scores_of[best]
        cv_notes = ["held-out figures use the lines and points the reference fit kept"]
        if pnote:
            cv_notes.append(pnote)
        if plan.level == "lines":
            cv_notes.append("alternate lines held out within photos: neighbouring lines carry "
                            "nearly the same information, so this underestimates the error on a "
                            "new photo")
        cv = CrossValidation(rows=rows_from_scores(kl, idx, fit, s), held_out_rms_px=s.rms_px,
                             held_out_mean_line_rms_px=s.mean_line_rms_px, split=plan.level,
                             n_folds=plan.n_folds, in_sample=fit, notes=tuple(cv_notes),
                             n_fits=s.n_fits)
    alternatives = {candidates[k].name: f for k, f in full_fits.items() if k != best}
    return ModelChoice(name=chosen.name, options=chosen.options, fit=fit,
                       scores=tuple(out_scores), cross_validation=cv, reason=reason,
                       notes=tuple(notes), n_fits=n_fits, passed=passed,
                       alternatives=alternatives)
