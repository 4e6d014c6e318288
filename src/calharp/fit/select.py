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

from ..decisions import Decision, Notice, describe
from ..errors import DegenerateModelError
from ..models.compare import field_difference
from ._lsq import blas_limits
from .core import FitResult, fit_model
from .crossval import (
    LEVELS,
    CrossValidation,
    FoldPlan,
    auto_plan,
    positions_in_photos,
    rows_from_scores,
    score_composite,
    score_folds,
)
from .lines import LineObs, as_lines, line_groups, n_orientations
from .options import FitOptions, needed_orientations
from .residual import RESIDUAL_DEGREE, RESIDUAL_WEIGHTS, fit_composite, physical_free_names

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
    note : Notice or None
        Why it was not scored, or why its split is weaker than by orientations (a
        `calharp.decisions.Notice`).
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
    note: Notice | None = None
    field_sigma_max_px: float = float("nan")
    within_noise: bool = False
    difference: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "split": self.split, "n_folds": self.n_folds,
                "held_out_mean_line_rms_px": self.held_out_mean_line_rms_px,
                "held_out_rms_px": self.held_out_rms_px,
                "fold_mean_line_rms_px": list(self.fold_mean_line_rms_px),
                "constrained": self.constrained, "chosen": self.chosen,
                "note": describe(self.note),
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


def better_beyond_noise(a: Any, b: Any) -> bool:
    """Whether the held-out line RMS of `a` is below that of `b` beyond the noise: the mean log
    ratio of their paired held-out line RMS is more than `NOISE_SE` standard errors below zero
    (the test of `within_noise`, the other way round).

    Parameters
    ----------
    a, b : FoldScores
        Two candidates scored on the same folds.
    """
    both = a.held & b.held & (a.line_rms_px > 0) & (b.line_rms_px > 0)
    if both.sum() < 2:
        return False
    d = np.log(a.line_rms_px[both] / b.line_rms_px[both])
    se = float(d.std(ddof=1)) / np.sqrt(d.size)
    return float(d.mean()) < -NOISE_SE * se


@dataclass(frozen=True)
class _Composite:
    """The composite candidate (`_score_residual`): its index among the candidates, its
    physical candidate's, the best other candidate's, its weight, whether it goes first, its
    note and the fits its scoring took."""

    k: int
    physical: int
    other: int
    weight: float
    first: bool
    notice: Notice
    n_fits: int


def _score_residual(kl: list[LineObs], candidates: Sequence[Candidate],
                    constrained: Sequence[bool], ranked: list[int], sc: _Scoring,
                    image_size: Sequence[int]
                    ) -> tuple[list[Candidate], list[bool], _Composite | None]:
    """Score the composite of the best physical candidate held out by orientations at every
    weight of `RESIDUAL_WEIGHTS` (`score_composite`, on that candidate's fold models), keeping
    the best weight; it goes first when it predicts the held-out orientations better than the
    best other candidate beyond the noise. Returns the candidates and `constrained` with it
    appended (unchanged when no physical candidate was held out by orientations) and what it
    is."""
    cands, cons = list(candidates), list(constrained)
    phys = [k for k in ranked if not candidates[k].options.is_poly
            and sc.level(k) == "orientations" and sc.scores[k].fold_models]
    if not phys:
        return cands, cons, None
    kp, top = phys[0], ranked[0]
    plan = sc.plans[kp][0]
    scored = score_composite(kl, plan, sc.scores[kp], RESIDUAL_WEIGHTS, image_size)
    finite = [j for j, s in enumerate(scored) if np.isfinite(s.mean_line_rms_px)]
    k = len(cands)
    cands.append(Candidate(f"{candidates[kp].name} + poly {RESIDUAL_DEGREE}",
                           candidates[kp].options))
    cons.append(True)
    if not finite:
        sc.skipped[k] = Notice("composite_not_scored", cands[k].name)
        return cands, cons, None
    j = min(finite, key=lambda i: scored[i].mean_line_rms_px)
    sc.plans[k] = sc.plans[kp]
    sc.scores[k] = scored[j]
    first = (sc.level(top) == "orientations"
             and np.array_equal(plan.fold_of, sc.plans[top][0].fold_of)
             and better_beyond_noise(scored[j], sc.scores[top]))
    notice = Notice("composite_scored", cands[k].name, {
        "physical": candidates[kp].name, "degree": RESIDUAL_DEGREE,
        "weight": RESIDUAL_WEIGHTS[j], "weights": list(RESIDUAL_WEIGHTS), "first": first,
        "other": candidates[top].name})
    # one residual fit per fold serves every weight (what does not depend on it is shared)
    return cands, cons, _Composite(k, kp, top, RESIDUAL_WEIGHTS[j], first, notice,
                                   plan.n_folds)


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
    reason : Decision
        Why it was chosen (`calharp.decisions`: its code, the candidate, the figures).
    notes : tuple of Notice
        What the set could not tell (candidates not scored, none constrained).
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
    reason: Decision
    notes: tuple[Notice, ...]
    n_fits: int
    passed: bool = True
    alternatives: dict[str, FitResult] = field(default_factory=dict)


def choose_model(
    lines: Iterable[Any],
    candidates: Sequence[Candidate],
    *,
    image_size: Sequence[int],
    validate: bool = True,
    reference: FitResult | None = None,
    max_field_sigma_px: float | None = None,
    ambiguity: bool = True,
    residual: bool = False,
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
    residual : bool
        Score one more candidate where the set is held out by orientations: the best physical
        candidate plus a regularised polynomial residual (`calharp.fit.residual`), its weight
        chosen among `RESIDUAL_WEIGHTS` by the held-out orientations (`_score_residual`). It
        is ranked first only when it predicts them better than the best other candidate
        beyond the noise (`better_beyond_noise`), else reported and not chosen.

    Returns
    -------
    ModelChoice

    Notes
    -----
    The steps, each a function of this module:

    1. `_reference_fit`: one robust fit (a polynomial of degree 7 when several candidates
       compete on 4 or more orientations, else the first physical candidate, or the one
       candidate) decides which lines and points are outliers; every fold fit reuses its
       decisions instead of repeating the rejection.
    2. `_score`: each candidate the kept lines constrain is scored on the strongest split
       they afford it (`auto_plan`, `score_folds`); one scored only on a weaker split than
       the others' is not fitted at all.
    3. `_pick`: the candidates ranked by split, then by held-out mean line RMS; the best whose
       fit to all lines passes `max_field_sigma_px` is kept, fitted to all lines with outlier
       rejection and diagnostics (unless it is the reference itself).
    4. `_differences`: the candidates within the noise of the best, and their field
       difference to the chosen model.
    5. `_score_table` and `_chosen_cross_validation`: what is returned.
    """
    obs = as_lines(lines)
    if not candidates:
        raise ValueError("no candidate models given")
    reference, ref_cand, n_ref = _reference_fit(obs, candidates, image_size, reference)
    kept = reference.kept_lines(obs)
    idx = [i for i, _ in kept]
    kl = [o for _, o in kept]
    n_groups = n_orientations(kl)
    constrained = [n_groups >= needed_orientations(c.options) for c in candidates]
    score_all = not any(constrained)
    sc = _score(kl, positions_in_photos(obs, idx), candidates,
                [c or score_all for c in constrained], image_size, validate)
    fits = _FullFits(obs, kl, candidates, image_size, sc.scores)
    fits.n_fits = n_ref + sc.n_fits
    if ref_cand is not None:
        fits.done[candidates.index(ref_cand)] = reference

    eligible = [k for k in sc.scores if (constrained[k] or score_all)
                and np.isfinite(sc.scores[k].mean_line_rms_px)]
    ranked = sorted(eligible, key=sc.rank)
    comp: _Composite | None = None
    if residual and ranked:
        candidates, constrained, comp = _score_residual(kl, candidates, constrained, ranked,
                                                        sc, image_size)
        fits.candidates, fits.composite = candidates, comp
        if comp is not None:
            fits.n_fits += comp.n_fits
            if comp.first:
                ranked.insert(0, comp.k)
                eligible.append(comp.k)
    best, reason, passed, notes = _pick(ranked, len(eligible), sc, fits, candidates,
                                        constrained, max_field_sigma_px)
    if comp is not None and best == comp.k:
        if fits.get(best) is None:  # the residual could not be fitted to all lines
            best, passed = comp.physical, _passes(fits.get(comp.physical), max_field_sigma_px)
        elif reason.code == "best_predictor":
            reason = Decision("composite_predictor", candidates[best].name, {
                **reason.figures, "other": candidates[comp.other].name,
                "other_mean_line_rms_px": sc.scores[comp.other].mean_line_rms_px})
    if score_all:
        notes.append(Notice("unconstrained_set", figures={"n_orientations": n_groups}))
    fit = fits.chosen(best)
    passed = passed and _passes(fit, max_field_sigma_px)

    alike: set[int] = set()
    differences: dict[int, dict[str, Any]] = {}
    if ranked and ambiguity:
        alike, differences = _differences(ranked, best, fit, sc, fits, image_size)
    chosen = candidates[best]
    cv = _chosen_cross_validation(best, sc, kl, idx, fit,
                                  comp if comp is not None and best == comp.k else None)
    return ModelChoice(
        name=chosen.name, options=chosen.options, fit=fit,
        scores=_score_table(candidates, best, sc, fits.done, constrained, n_groups, alike,
                            differences, comp),
        cross_validation=cv, reason=reason, notes=tuple(notes), n_fits=fits.n_fits,
        passed=passed,
        alternatives={candidates[k].name: f for k, f in fits.done.items() if k != best})


def _reference_fit(obs: list[LineObs], candidates: Sequence[Candidate],
                   image_size: Sequence[int], reference: FitResult | None
                   ) -> tuple[FitResult, Candidate | None, int]:
    """The robust fit that judges the outliers: (the fit, the candidate it is the fit of or
    None, the fits it took)."""
    if reference is not None:  # given: with one candidate, that candidate's fit
        return reference, candidates[0] if len(candidates) == 1 else None, 0
    physical = [c for c in candidates if not c.options.is_poly]
    if len(candidates) > 1 and (n_orientations(obs) >= 4 or not physical):
        # outliers are judged by a flexible model (so that a family's misfit is not taken
        # for outliers): the polynomial of degree 7, or the highest degree asked for below
        polys = [c for c in candidates if c.options.is_poly and isinstance(c.options.degree, int)]
        ref_deg = min(max((c.options.degree for c in polys), default=7), 7)
        ref_opts = replace(candidates[0].options, model="poly", degree=ref_deg,
                           diagnostics=False)
        with _warnings.catch_warnings():
            _warnings.simplefilter("ignore", UserWarning)  # told by the final fit
            return fit_model(obs, ref_opts, image_size=image_size), None, 1
    # one candidate; or fewer than 4 orientations, where a polynomial is unconstrained (and
    # its LM wanders): the first physical model judges the outliers
    ref_cand = physical[0] if len(candidates) > 1 else candidates[0]
    return fit_model(obs, ref_cand.options, image_size=image_size), ref_cand, 1


@dataclass
class _Scoring:
    """The candidates scored on held-out lines (`_score`).

    plans : candidate index -> (its fold plan, the plan's note)
    scores : candidate index -> its FoldScores
    skipped : candidate index -> why it was not scored although it could have been (a Notice)
    """

    plans: dict[int, tuple[FoldPlan, Notice | None]] = field(default_factory=dict)
    scores: dict[int, Any] = field(default_factory=dict)
    skipped: dict[int, Notice] = field(default_factory=dict)
    n_fits: int = 0

    def level(self, k: int) -> str:
        return self.plans[k][0].level

    def rank(self, k: int) -> tuple[int, float]:
        """Stronger splits first, then the held-out mean line RMS."""
        v = self.scores[k].mean_line_rms_px
        return (LEVELS.index(self.level(k)), v if np.isfinite(v) else np.inf)


def _score(kl: list[LineObs], pos: np.ndarray, candidates: Sequence[Candidate],
           to_score: Sequence[bool], image_size: Sequence[int], validate: bool) -> _Scoring:
    """Score the candidates marked in `to_score` on the kept lines `kl`, each on the strongest
    split it affords; the candidates that share a split share its folds' fits."""
    sc = _Scoring()
    if not validate or (len({o.image for o in kl}) < 2 and len(kl) < 4):
        return sc
    gidx = line_groups(kl)
    by_need: dict[int, tuple[FoldPlan, Notice | None]] = {}
    for k, c in enumerate(candidates):
        if to_score[k]:
            need = needed_orientations(c.options)
            if need not in by_need:
                by_need[need] = auto_plan(kl, need, pos, gidx)
            sc.plans[k] = by_need[need]
    strongest = min((LEVELS.index(p.level) for p, _ in sc.plans.values()), default=0)
    by_level: dict[tuple, list[int]] = {}
    for k in list(sc.plans):
        if LEVELS.index(sc.level(k)) > strongest:
            # ranked below every candidate scored on the stronger split: it cannot be
            # chosen, so it is not fitted
            need = needed_orientations(candidates[k].options)
            sc.skipped[k] = Notice("held_out_only_weakly", candidates[k].name, {
                "needed": need, "split": sc.level(k), "strongest": LEVELS[strongest]})
            del sc.plans[k]
            continue
        key = (sc.level(k), tuple(sc.plans[k][0].fold_of.tolist()))
        by_level.setdefault(key, []).append(k)
    for ks in by_level.values():
        plan = sc.plans[ks[0]][0]
        res = score_folds(kl, plan, [candidates[k].options for k in ks], image_size)
        for k, s in zip(ks, res, strict=True):
            sc.scores[k] = s
        n_poly = sum(1 for k in ks if candidates[k].options.is_poly)
        # one polynomial ladder per fold scores every degree
        sc.n_fits += plan.n_folds * ((1 if n_poly else 0) + len(ks) - n_poly)
    return sc


class _FullFits:
    """The candidates' fits to all lines, made once each when first asked for, with the
    warnings each fit gave (told only for the model kept)."""

    def __init__(self, obs: list[LineObs], kl: list[LineObs], candidates: Sequence[Candidate],
                 image_size: Sequence[int], scores: dict[int, Any]) -> None:
        self.obs, self.kl, self.candidates = obs, kl, candidates
        self.image_size, self.scores = image_size, scores
        self.done: dict[int, FitResult] = {}
        self.said: dict[int, list[Any]] = {}
        self.n_fits = 0
        self.composite: _Composite | None = None

    def get(self, k: int, light: bool = False) -> FitResult | None:
        """Candidate `k` fitted to all lines (None when its fit fails). `light`: only to
        compare with, on the lines and points the reference kept, no rejection of its own,
        from its last fold's solution."""
        comp = self.composite
        if k not in self.done and comp is not None and k == comp.k:
            # the composite: its physical candidate's fit to all lines, then the residual
            base = self.get(comp.physical)
            if base is None:
                return None
            self.n_fits += 1
            try:
                self.done[k] = fit_composite(
                    self.obs, base, comp.weight, self.image_size,
                    physical_free=physical_free_names(
                        base.model, self.candidates[comp.physical].options))
            except (ValueError, np.linalg.LinAlgError):
                return None
            self.said[k] = self.said.get(comp.physical, [])
        if k not in self.done:
            self.n_fits += 1
            try:
                with _warnings.catch_warnings(record=True) as caught:
                    _warnings.simplefilter("always")
                    if light:
                        opts = replace(self.candidates[k].options, robust=False)
                        start = getattr(self.scores.get(k), "last_model", None)
                        if start is not None and not opts.is_poly:
                            opts = replace(opts, model=start)
                        self.done[k] = fit_model(self.kl, opts, image_size=self.image_size)
                    else:
                        self.done[k] = fit_model(self.obs, self.candidates[k].options,
                                                 image_size=self.image_size)
                self.said[k] = list(caught)
            except (ValueError, np.linalg.LinAlgError):
                return None
        return self.done[k]

    def chosen(self, k: int) -> FitResult:
        """The kept candidate's fit to all lines, its warnings told now; a fit that failed
        is made again, to raise what it raises."""
        fit = self.get(k)
        if fit is None:
            fit = fit_model(self.obs, self.candidates[k].options, image_size=self.image_size)
            self.n_fits += 1
        self.done[k] = fit
        for w in self.said.get(k, ()):
            _warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return fit


def _passes(f: FitResult | None, max_field_sigma_px: float | None) -> bool:
    if f is None:
        return False
    if max_field_sigma_px is None or not f.field_sigma_px.size:
        return True  # no limit, or fitted without diagnostics: nothing to hold it to
    return float(f.field_sigma_max_px) <= max_field_sigma_px


def _pick(ranked: list[int], n_eligible: int, sc: _Scoring, fits: _FullFits,
          candidates: Sequence[Candidate], constrained: Sequence[bool],
          max_field_sigma_px: float | None) -> tuple[int, Decision, bool, list[Notice]]:
    """The candidate kept: (its index, why, whether it passed the limit, notes)."""
    notes: list[Notice] = []
    if not ranked:
        best = next((k for k in range(len(candidates)) if constrained[k]), 0)
        code = "no_validation" if not sc.scores else "none_scored"
        return best, Decision(code, candidates[best].name), True, notes
    best = ranked[0]
    s = sc.scores[best]
    passed = True
    reason = Decision("best_predictor", candidates[best].name, {
        "split": sc.level(best), "mean_line_rms_px": s.mean_line_rms_px, "n_scored": n_eligible})
    if not _passes(fits.get(best), max_field_sigma_px):
        # the best predictor that its own lines cannot pin down is not kept: the next one
        # that they can
        first = best
        ok = next((k for k in ranked[1:] if _passes(fits.get(k), max_field_sigma_px)), None)
        if ok is None:
            passed = False
        else:
            best = ok
            s = sc.scores[best]
            sig = fits.done[first].field_sigma_max_px if fits.done.get(first) else np.nan
            reason = Decision("best_within_uncertainty", candidates[best].name, {
                "split": sc.level(best), "mean_line_rms_px": s.mean_line_rms_px,
                "n_scored": n_eligible, "max_field_sigma_px": max_field_sigma_px,
                "better": candidates[first].name,
                "better_mean_line_rms_px": sc.scores[first].mean_line_rms_px,
                "better_field_sigma_max_px": float(sig)})
    if sc.skipped:
        notes.append(Notice("not_scored_weaker_split",
                            ", ".join(candidates[k].name for k in sc.skipped),
                            {"split": sc.level(best)}))
    return best, reason, passed, notes


def _differences(ranked: list[int], best: int, fit: FitResult, sc: _Scoring, fits: _FullFits,
                 image_size: Sequence[int]) -> tuple[set[int], dict[int, dict[str, Any]]]:
    """The ambiguity: the candidates the held-out lines cannot tell from the best scored
    (scored on the same folds, within its noise), and the field difference of each but the
    chosen one to the chosen model."""
    ref_k = ranked[0]
    ref_plan = sc.plans[ref_k][0]
    same = {k for k in ranked if sc.level(k) == ref_plan.level
            and np.array_equal(sc.plans[k][0].fold_of, ref_plan.fold_of)}
    alike = {ref_k} | {k for k in same if within_noise(sc.scores[k], sc.scores[ref_k])}
    differences: dict[int, dict[str, Any]] = {}
    for k in sorted(alike - {best}):
        other = fits.get(k, light=True)
        if other is None:
            continue
        try:
            with blas_limits():  # small products: a second BLAS thread only waits
                fd = field_difference(fit.model, other.model, image_size, grid=AMBIGUITY_GRID)
        except DegenerateModelError:  # the other cannot correct the frame: no figure for it
            continue
        differences[k] = {"max_px": fd.max_px, "rms_px": fd.rms_px,
                          "at_px": [float(v) for v in fd.max_at_px]}
    return alike, differences


def _score_table(candidates: Sequence[Candidate], best: int, sc: _Scoring,
                 full_fits: dict[int, FitResult], constrained: Sequence[bool], n_groups: int,
                 alike: set[int], differences: dict[int, dict[str, Any]],
                 comp: _Composite | None = None) -> tuple[CandidateScore, ...]:
    """Every candidate's `CandidateScore`, in the order given."""
    out = []
    for k, c in enumerate(candidates):
        s = sc.scores.get(k)
        f = full_fits.get(k)
        sig = float(f.field_sigma_max_px) if f is not None and f.field_sigma_px.size else np.nan
        if s is None:
            note = sc.skipped.get(k) or (Notice("too_few_orientations", c.name, {
                "n_orientations": n_groups, "needed": needed_orientations(c.options)})
                if not constrained[k] else None)
            out.append(CandidateScore(c.name, None, 0, float("nan"), float("nan"), (),
                                      constrained[k], k == best, note, field_sigma_max_px=sig,
                                      within_noise=k in alike, difference=differences.get(k)))
            continue
        plan, pnote = sc.plans[k]
        cnote = comp.notice if comp is not None and k == comp.k else pnote
        out.append(CandidateScore(
            c.name, plan.level, plan.n_folds, s.mean_line_rms_px, s.rms_px,
            s.fold_mean_line_rms_px, constrained[k], k == best, cnote, field_sigma_max_px=sig,
            within_noise=k in alike, difference=differences.get(k)))
    return tuple(out)


def _chosen_cross_validation(best: int, sc: _Scoring, kl: list[LineObs], idx: list[int],
                             fit: FitResult, comp: _Composite | None = None
                             ) -> CrossValidation | None:
    """The chosen candidate's held-out figures per photo (None when it was not scored)."""
    if best not in sc.scores:
        return None
    plan, pnote = sc.plans[best]
    s = sc.scores[best]
    cv_notes = [Notice("held_out_kept_lines", figures={"fit": "reference"})]
    if pnote:
        cv_notes.append(pnote)
    if comp is not None:
        cv_notes.append(Notice("composite_weight_optimistic", comp.notice.subject,
                               comp.notice.figures))
    if plan.level == "lines":
        cv_notes.append(Notice("alternate_lines"))
    return CrossValidation(rows=rows_from_scores(kl, idx, fit, s), held_out_rms_px=s.rms_px,
                           held_out_mean_line_rms_px=s.mean_line_rms_px, split=plan.level,
                           n_folds=plan.n_folds, in_sample=fit, notes=tuple(cv_notes),
                           n_fits=s.n_fits)
