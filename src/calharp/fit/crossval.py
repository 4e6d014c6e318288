"""Cross-validation: fit without some lines, measure them with the model fitted without them.

Lines are held out by the strongest split the set affords (`LEVELS`):

1. **orientations**: the photos are grouped by string direction and one group is left out at a
   time: the held-out figure says how the model predicts an orientation it has not seen, which
   is what a new photo asks of it;
2. **photos**: one photo (or one of K groups of photos) at a time;
3. **lines**: alternate lines of every photo. Neighbouring lines carry nearly the same
   information, so this underestimates the error on a new photo.

A split is affordable when every training fold keeps the line orientations the model needs (4
for a polynomial: three families of lines can be kept straight by maps that are not
homographies; 2 for the physical models). The folds reuse the full fit: its outlier decisions
(the held-out and training lines are the points it kept) and, for the polynomial, one ladder
3, 5, ..., d per fold scores every degree at once.
"""

from __future__ import annotations

import warnings as _warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..decisions import Notice
from ..models import PolyModel
from ._lsq import blas_limits
from .core import FitResult, fit_model
from .lines import (
    LineObs,
    as_lines,
    line_groups,
    n_orientations,
    pack_all,
    straightness_from_residuals,
    strong_groups,
)
from .options import FitOptions, needed_orientations
from .stages import linear_refine, residuals

__all__ = ["LEVELS", "CrossValidation", "CrossValidationRow", "FoldPlan", "cross_validate",
           "plan_folds"]

LEVELS = ("orientations", "photos", "lines")


@dataclass(frozen=True)
class FoldPlan:
    """Which fold holds out each line.

    Attributes
    ----------
    level : {"orientations", "photos", "lines"}
    fold_of : ndarray of int, shape (L,)
        Per line, the fold that holds it out (-1: never held out).
    weak : tuple of (int, int)
        (fold, orientations left for training) of the folds that keep fewer orientations than
        the model needs.
    n_folds : int
    """

    level: str
    fold_of: np.ndarray
    weak: tuple[tuple[int, int], ...]
    n_folds: int

    @property
    def affordable(self) -> bool:
        return not self.weak and self.n_folds >= 2


def _orientation_keys(lines: Sequence[LineObs], gidx: np.ndarray) -> dict[int, frozenset]:
    images = np.array([o.image for o in lines])
    keys = {}
    for im in np.unique(images):
        keys[int(im)] = frozenset(int(v) for v in strong_groups(gidx[images == im]))
    return keys


def plan_folds(lines: Sequence[LineObs], level: str, need: int, *, folds: int | None = None,
               held_out: Sequence[int] | None = None,
               positions: Sequence[int] | np.ndarray | None = None,
               groups_of: np.ndarray | None = None) -> FoldPlan:
    """Hold out lines by orientation group, photo or alternate line (see the module notes).

    Parameters
    ----------
    lines : sequence of LineObs
    level : {"orientations", "photos", "lines"}
    need : int
        Orientations every training fold should keep.
    folds : int, optional
        With "photos": group the photos into this many folds (default one per photo).
    held_out : sequence of int, optional
        With "photos": hold out these photos only (one fold).
    positions : sequence of int, optional
        With "lines": each line's rank among the lines of its photo as measured (default: its
        rank in `lines`), so that the alternation does not depend on the lines a fit dropped.
    groups_of : ndarray of int, optional
        Each line's orientation group (`line_groups`), when already known.

    Returns
    -------
    FoldPlan
    """
    if level not in LEVELS:
        raise ValueError(f"split should be one of {', '.join(LEVELS)}, got {level!r}")
    images = np.array([o.image for o in lines])
    uniq = [int(u) for u in np.unique(images)]
    gidx = line_groups(lines) if groups_of is None else np.asarray(groups_of)
    if level == "orientations":
        keys = _orientation_keys(lines, gidx)
        distinct = sorted(set(keys.values()), key=lambda k: sorted(k))
        fold_of = np.array([distinct.index(keys[int(i)]) for i in images])
    elif level == "photos":
        if held_out is not None:
            ho = {int(h) for h in held_out}
            missing = ho - set(uniq)
            if missing:
                raise ValueError(f"held_out photos {sorted(missing)} have no lines")
            fold_of = np.where(np.isin(images, sorted(ho)), 0, -1)
        else:
            nf = len(uniq) if folds is None else max(1, min(int(folds), len(uniq)))
            assign = {u: k % nf for k, u in enumerate(uniq)}
            fold_of = np.array([assign[int(i)] for i in images])
    elif positions is not None:
        fold_of = np.asarray(positions, dtype=int) % 2
    else:
        fold_of = np.empty(len(lines), dtype=int)
        for u in uniq:
            idx = np.flatnonzero(images == u)
            fold_of[idx] = np.arange(idx.size) % 2
    ids = sorted(set(fold_of[fold_of >= 0].tolist()))
    weak = tuple((f, n) for f in ids if (n := n_orientations(gidx[fold_of != f])) < need)
    n_folds = len(ids) if held_out is None else max(len(ids), 2)
    return FoldPlan(level, fold_of, weak, n_folds)


def positions_in_photos(lines: Sequence[LineObs], idx: Sequence[int]) -> np.ndarray:
    """Rank of each line ``lines[idx[k]]`` among the lines of its photo in `lines`."""
    images = np.array([o.image for o in lines])
    rank = np.empty(len(lines), dtype=int)
    for u in np.unique(images):
        sel = np.flatnonzero(images == u)
        rank[sel] = np.arange(sel.size)
    return rank[np.asarray(idx, dtype=int)]


def auto_plan(lines: Sequence[LineObs], need: int,
              positions: Sequence[int] | np.ndarray | None = None,
              groups_of: np.ndarray | None = None) -> tuple[FoldPlan, Notice | None]:
    """The strongest affordable split, and a note when it is not by orientations."""
    tried: list[dict[str, Any]] = []
    gidx = line_groups(lines) if groups_of is None else groups_of
    for level in LEVELS:
        plan = plan_folds(lines, level, need, positions=positions, groups_of=gidx)
        if plan.affordable:
            break
        f, n = (None, None) if plan.n_folds < 2 else plan.weak[0]
        tried.append({"split": level, "fold": f, "orientations": n})
    if plan.level == "orientations":
        return plan, None
    return plan, Notice("weaker_split", figures={"split": plan.level, "needed": need,
                                                 "tried": tried, "affordable": plan.affordable})


@dataclass(frozen=True)
class FoldScores:
    """Held-out straightness of every line under the model fitted without its fold."""

    line_rms_px: np.ndarray
    line_n: np.ndarray
    fold_mean_line_rms_px: tuple[float, ...]
    n_fits: int
    last_model: Any = None
    """A physical candidate's model of the last fold (a warm start for a fit to all lines)."""
    fold_models: tuple[tuple[int, Any], ...] = ()
    """A physical candidate's (fold, model fitted without it), for `score_composite`."""

    @property
    def held(self) -> np.ndarray:
        return self.line_n > 0

    @property
    def mean_line_rms_px(self) -> float:
        sel = self.held
        return float(self.line_rms_px[sel].mean()) if sel.any() else float("nan")

    @property
    def rms_px(self) -> float:
        sel = self.held
        if not sel.any():
            return float("nan")
        return float(np.sqrt(np.sum(self.line_rms_px[sel] ** 2 * self.line_n[sel])
                             / self.line_n[sel].sum()))


FOLD_MAX_NFEV = 60
"""Cap on the evaluations of each LM stage of a physical model in a fold: a family that cannot
follow the lens (an implicit OpenCV map folding over the frame) would otherwise spend hundreds
of evaluations failing, while a family that can converges in 5 to 30. The polynomial is not
capped (a strong lens takes it more)."""


def fold_options(options: FitOptions) -> FitOptions:
    """Options of a fold fit: no outlier rejection (the full fit's decisions are reused), no
    diagnostics, the fold may hold fewer orientations than the full set, and the physical
    models' LM is capped at `FOLD_MAX_NFEV` evaluations per stage."""
    cap = options.max_nfev or (None if options.is_poly else FOLD_MAX_NFEV)
    return replace(options, robust=False, diagnostics=False, allow_single_orientation=True,
                   max_nfev=cap)


def _fold_ids(plan: FoldPlan) -> list[int]:
    return sorted(set(plan.fold_of[plan.fold_of >= 0].tolist()))


def _fold_test(lines: Sequence[LineObs], plan: FoldPlan, f: int) -> list[int]:
    """The lines of fold `f` that can be measured (3 points or more)."""
    return [i for i in np.flatnonzero(plan.fold_of == f).tolist()
            if lines[i].points.shape[0] >= 3]


class _Tally:
    """One candidate's held-out straightness, fold by fold, as `FoldScores` collects it."""

    def __init__(self, n: int) -> None:
        self.rms = np.full(n, np.nan)
        self.cnt = np.zeros(n, dtype=int)
        self.per_fold: list[float] = []

    def record(self, model: Any, pk_test: Any, test: list[int],
               lines: Sequence[LineObs]) -> None:
        """The fold's lines `test` (packed as `pk_test`) under `model`; a fold without a model,
        or where its correction is not finite, counts as failed (NaN)."""
        r = None if model is None else residuals(model, pk_test)
        if r is None or not np.all(np.isfinite(r)):
            self.per_fold.append(float("nan"))
            return
        st = straightness_from_residuals(r, pk_test.lid, pk_test.n_lines)
        self.rms[test] = st.line_rms_px
        self.cnt[test] = [lines[i].points.shape[0] for i in test]
        self.per_fold.append(st.mean_line_rms_px)

    def scores(self, n_fits: int, last_model: Any = None,
               fold_models: tuple[tuple[int, Any], ...] = ()) -> FoldScores:
        """A candidate that failed in any fold holds no line (it is not scored)."""
        if any(not np.isfinite(v) for v in self.per_fold):
            self.cnt[:] = 0
        return FoldScores(self.rms, self.cnt, tuple(self.per_fold), n_fits, last_model,
                          fold_models)


def score_folds(lines: Sequence[LineObs], plan: FoldPlan, candidates: Sequence[FitOptions],
                image_size: Sequence[int]) -> list[FoldScores]:
    """Fit every candidate without each fold of `plan`, measure the fold's lines.

    Polynomial candidates of odd degrees share one ladder per fold: the model after LM at each
    degree, then its linear refinement, is exactly what a fit to that degree gives.
    """
    tally = [_Tally(len(lines)) for _ in candidates]
    n_fits = [0] * len(candidates)
    poly = [k for k, c in enumerate(candidates)
            if c.is_poly and isinstance(c.degree, int) and c.degree % 2 == 1 and c.refine]
    top = max((candidates[k].degree for k in poly), default=0)
    warm: dict[int, Any] = {}
    kept_models: list[list[tuple[int, Any]]] = [[] for _ in candidates]
    with _warnings.catch_warnings(), blas_limits():
        _warnings.simplefilter("ignore")  # fold fits may hold few orientations: scored, not told
        for f in _fold_ids(plan):
            train = [o for o, fo in zip(lines, plan.fold_of, strict=True) if fo != f]
            test = _fold_test(lines, plan, f)
            if not test:
                continue
            pk_test = pack_all([lines[i] for i in test])
            models: dict[int, Any] = {}
            same_type: dict[Any, Any] = {}
            if poly:
                base = fold_options(replace(candidates[poly[0]], degree=top))
                try:
                    res = fit_model(train, base, image_size=image_size)
                    pk_train = pack_all(train)
                    by_degree = {s.degree: s for s in res.ladder}
                    for k in poly:
                        d = candidates[k].degree
                        assert isinstance(d, int)  # poly holds the candidates of one degree
                        models[k] = (res.model if d == top else
                                     linear_refine(by_degree[d].model, by_degree[d].dq,
                                                   pk_train)[0])
                except (ValueError, np.linalg.LinAlgError, KeyError):
                    pass
                for k in poly:
                    n_fits[k] += 1
            for k, c in enumerate(candidates):
                if k in poly:
                    continue
                n_fits[k] += 1
                opts = fold_options(c)
                start = warm.get(k, same_type.get(c.model))
                if not c.is_poly and start is not None:
                    # a physical model is well posed with 2 orientations: start from the
                    # previous fold's solution (or this fold's solution with fewer terms),
                    # which converges in a few iterations
                    opts = replace(opts, model=start)
                try:
                    models[k] = fit_model(train, opts, image_size=image_size).model
                except (ValueError, np.linalg.LinAlgError):
                    continue
                if np.all(np.isfinite(models[k].params)):
                    warm[k] = same_type[c.model] = models[k]
                kept_models[k].append((f, models[k]))
            for k, t in enumerate(tally):
                t.record(models.get(k), pk_test, test, lines)
    return [t.scores(n_fits[k], warm.get(k), tuple(kept_models[k]))
            for k, t in enumerate(tally)]


def score_composite(lines: Sequence[LineObs], plan: FoldPlan, physical: FoldScores,
                    weights: Sequence[float], image_size: Sequence[int]) -> list[FoldScores]:
    """Score the composite (`calharp.fit.residual`) of a physical candidate at each weight on
    the folds of `plan`: in each fold, the residual is fitted on top of the physical model
    that fold fitted without its lines (`FoldScores.fold_models`), and the fold's lines are
    measured under both."""
    from .residual import fit_residuals

    tally = [_Tally(len(lines)) for _ in weights]
    models = dict(physical.fold_models)
    with _warnings.catch_warnings(), blas_limits():
        _warnings.simplefilter("ignore")
        for f in _fold_ids(plan):
            test = _fold_test(lines, plan, f)
            if not test:
                continue
            m = models.get(f)
            pk_train = pack_all([o for o, fo in zip(lines, plan.fold_of, strict=True) if fo != f])
            pk_test = pack_all([lines[i] for i in test])
            comps: list[Any] = [None] * len(weights)
            try:
                if m is not None:
                    comps = list(fit_residuals(m, pk_train, weights, image_size))
            except (ValueError, np.linalg.LinAlgError):
                pass
            for t, comp in zip(tally, comps, strict=True):
                t.record(comp, pk_test, test, lines)
    return [t.scores(0) for t in tally]


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CrossValidationRow:
    """Straightness of one photo's lines, fitted with them (in-sample) and without (held out)."""

    image: int
    n_lines: int
    in_sample_rms_px: float
    in_sample_mean_line_rms_px: float
    held_out_rms_px: float
    held_out_mean_line_rms_px: float


@dataclass(frozen=True)
class CrossValidation:
    """Result of `cross_validate` (or of the chosen candidate of `choose_model`).

    Attributes
    ----------
    rows : tuple of CrossValidationRow
        One per photo with held-out lines.
    held_out_rms_px, held_out_mean_line_rms_px : float
        Pooled over all held-out lines.
    split : {"orientations", "photos", "lines"}
        How lines were held out (see `LEVELS`).
    n_folds : int
    in_sample : FitResult
        The fit on all lines.
    notes : tuple of Notice
        What the held-out figures rest on (`calharp.decisions.Notice`).
    n_fits : int
        Fits run for the folds (the full fit is reused, not repeated).
    """

    rows: tuple[CrossValidationRow, ...]
    held_out_rms_px: float
    held_out_mean_line_rms_px: float
    split: str
    n_folds: int
    in_sample: FitResult
    notes: tuple[Notice, ...]
    n_fits: int = 0


def rows_from_scores(lines: Sequence[LineObs], idx: Sequence[int], full: FitResult,
                     scores: FoldScores) -> tuple[CrossValidationRow, ...]:
    """Per photo: in-sample figures of `full`, held-out ones of `scores` (kept line `k` is input
    line ``idx[k]``)."""
    images = np.array([o.image for o in lines])
    ix = np.asarray(idx)
    rows = []
    for u in np.unique(images):
        sel = np.flatnonzero((images == u) & scores.held)
        if sel.size == 0:
            continue
        ins = np.concatenate([full.residuals_px[ix[i]] for i in sel])
        ins = ins[np.isfinite(ins)]
        n = scores.line_n[sel]
        rows.append(CrossValidationRow(
            image=int(u), n_lines=int(sel.size),
            in_sample_rms_px=float(np.sqrt(np.mean(ins**2))) if ins.size else float("nan"),
            in_sample_mean_line_rms_px=float(np.nanmean(full.line_rms_px[ix[sel]])),
            held_out_rms_px=float(np.sqrt(np.sum(scores.line_rms_px[sel] ** 2 * n) / n.sum())),
            held_out_mean_line_rms_px=float(scores.line_rms_px[sel].mean())))
    return tuple(rows)


def cross_validate(
    lines: Iterable[Any],
    options: FitOptions | None = None,
    *,
    image_size: Sequence[int],
    held_out: Sequence[int] | None = None,
    folds: int | None = None,
    split: str = "auto",
    full: FitResult | None = None,
    **changes: Any,
) -> CrossValidation:
    """Fit without some lines, measure their straightness with the model fitted without them.

    Parameters
    ----------
    lines : sequence of LineObs or (points, image_index)
    options : FitOptions, optional
        How to fit (``**changes`` change its fields, as in `fit_model`).
    image_size : (W, H)
    held_out : sequence of int, optional
        Photo indices to hold out (one fold; implies ``split="photos"``).
    folds : int, optional
        With ``split="photos"``: group the photos into this many folds (default one per photo).
    split : {"auto", "orientations", "photos", "lines"}
        "auto": the strongest split whose training folds keep the orientations the model needs
        (see `LEVELS`), with a note when it is not by orientations.
    full : FitResult, optional
        The fit on all lines, when already done (it is not repeated).

    Returns
    -------
    CrossValidation
        In-sample (fit on all lines) and held-out straightness side by side for each photo.
    """
    obs = as_lines(lines)
    opts = FitOptions.from_kwargs(options, **changes)
    if split not in ("auto", *LEVELS):
        raise ValueError(f"split should be 'auto', 'orientations', 'photos' or 'lines', got "
                         f"{split!r}")
    if full is None:
        full = fit_model(obs, opts, image_size=image_size)
    kept = full.kept_lines(obs)
    idx = [i for i, _ in kept]
    kl = [o for _, o in kept]
    need = needed_orientations(opts)
    notes = [Notice("held_out_kept_lines", figures={"fit": "full"})]
    pos = positions_in_photos(obs, idx)
    if held_out is not None or (split == "photos" and folds is not None):
        plan = plan_folds(kl, "photos", need, folds=folds, held_out=held_out)
    elif split == "auto":
        plan, note = auto_plan(kl, need, pos)
        if note:
            notes.append(note)
    else:
        plan = plan_folds(kl, split, need, folds=folds, positions=pos)
    if plan.weak and split != "auto":
        notes.append(Notice("weak_training_folds", figures={"needed": need,
                                                            "folds": list(plan.weak)}))
    if plan.level == "lines":
        notes.append(Notice("alternate_lines"))
    fit_opts = opts
    if opts.is_poly and not isinstance(opts.degree, int):
        assert isinstance(full.model, PolyModel)  # a poly fit
        fit_opts = replace(opts, degree=full.model.degree)
    scores = score_folds(kl, plan, [fit_opts], image_size)[0]
    return CrossValidation(
        rows=rows_from_scores(kl, idx, full, scores),
        held_out_rms_px=scores.rms_px,
        held_out_mean_line_rms_px=scores.mean_line_rms_px,
        split=plan.level, n_folds=plan.n_folds if held_out is None else 1, in_sample=full,
        notes=tuple(notes), n_fits=scores.n_fits)
