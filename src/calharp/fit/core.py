"""`fit_model`: checks, initial model, stages, robust rejection, diagnostics."""

from __future__ import annotations

import time
import warnings as _warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..decisions import Notice, body, describe
from ..errors import Name, ParameterError
from ..models import DistortionModel, OpenCVModel, PolyModel
from ._lsq import Packed, blas_limits
from .diagnostics import coverage_map, empty_cells, predicted_field_sigma
from .lines import (
    LineObs,
    as_lines,
    orientation_groups,
    orientation_spread_deg,
    orientations_deg,
    straightness_from_residuals,
)
from .options import HOMOGRAPHY_NOTE, FitOptions
from .robust import Rejection, reject_outliers
from .stages import Stage, initial_model, on_bound, residuals, run_stages

__all__ = ["FitResult", "fit_model"]


@dataclass(frozen=True)
class FitResult:
    """What `fit_model` found, and what it could not see.

    Attributes
    ----------
    model : DistortionModel
        The fitted model (its ``meta["fit"]`` holds these statistics for the model file; the
        provenance is added by whoever saves it, `calharp.models.save_model`).
    rms_before_px, rms_after_px : float
        Pooled RMS distance of the kept points to their lines, before and after correction.
    mean_line_rms_before_px, mean_line_rms_after_px : float
        Mean over kept lines of the line RMS.
    max_abs_after_px : float
        Largest absolute residual of a kept point after correction.
    line_rms_px : ndarray of shape (L,)
        Per input line, the RMS after correction of its kept points (NaN for dropped lines).
    image_rms_px : dict of int to float
        Pooled RMS after correction per photo index.
    dropped_lines : tuple of int
        Indices (into the input) of the lines dropped as outliers or for too few points.
    dropped_points : dict of int to int
        Per line index, how many of its points were dropped as outliers.
    coverage : ndarray of int, shape (6, 8)
        Kept points per frame cell (see `coverage_map`).
    degree_history : tuple of dict
        Per stage: ``{"stage", "degree", "n_params", "rms_px", "nfev"}``.
    warnings : tuple of Notice
        What the fit warns of (`calharp.decisions.Notice`: a code and its figures; ``str()``
        gives its words).
    notes : tuple of Notice
        What the data cannot tell (`calharp.decisions.Notice`; always the homography note,
        ``HOMOGRAPHY_NOTE``).
    residuals_px : tuple of ndarray
        Per input line, the signed residual of every point after correction (NaN if dropped).
    field_sigma_px : ndarray of shape (17, 25)
        Predicted 1-sigma uncertainty of the corrected position modulo a homography on a grid
        over the frame (corners included), from the point noise and the fit's Jacobian, as a
        band for the whole frame at once (`predicted_field_sigma`); empty when the fit ran
        without diagnostics.
    field_sigma_max_px : float
        Its maximum; above ``max_field_sigma_px`` the result warns "POORLY CONSTRAINED".
    noise_px : float
        Point noise estimated from the residuals (degrees of freedom: points - parameters - 2 per
        line).
    orientations_deg : tuple of float
        Mean orientation of each group of lines (`orientation_groups`).
    n_lines, n_points : int
        Lines and points kept.
    elapsed_s : float
        Wall time of the fit (for information).
    masks : dict of int to ndarray of bool
        Per kept line index, which of its points were kept.
    ladder : tuple of Stage
        For the polynomial, the model after LM at each degree fitted on the final points (empty
        when robust rejection refitted only the last degree).
    """

    model: DistortionModel
    rms_before_px: float
    rms_after_px: float
    mean_line_rms_before_px: float
    mean_line_rms_after_px: float
    max_abs_after_px: float
    line_rms_px: np.ndarray
    image_rms_px: dict[int, float]
    dropped_lines: tuple[int, ...]
    dropped_points: dict[int, int]
    coverage: np.ndarray
    degree_history: tuple[dict[str, Any], ...]
    warnings: tuple[Notice, ...]
    notes: tuple[Notice, ...]
    residuals_px: tuple[np.ndarray, ...] = field(repr=False)
    field_sigma_px: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 0)))
    field_sigma_max_px: float = 0.0
    noise_px: float = 0.0
    orientations_deg: tuple[float, ...] = ()
    n_lines: int = 0
    n_points: int = 0
    elapsed_s: float = 0.0
    masks: dict[int, np.ndarray] = field(repr=False, default_factory=dict)
    ladder: tuple[Stage, ...] = field(repr=False, default=())

    def kept_lines(self, lines: Sequence[LineObs]) -> list[tuple[int, LineObs]]:
        """(index, line with its kept points) of every line the fit kept."""
        return [(li, LineObs(lines[li].points[m], lines[li].image, lines[li].weight,
                             lines[li].label)) for li, m in sorted(self.masks.items())]


def _check_orientations(obs: list[LineObs], active: list[int], options: FitOptions,
                        warns: list[Notice]) -> list[float]:
    angles = orientations_deg([obs[i] for i in active])
    spread = orientation_spread_deg(angles)
    if spread < options.min_orientation_spread_deg:
        one = Notice("single_orientation", figures={
            "spread_deg": spread, "min_spread_deg": options.min_orientation_spread_deg})
        if not options.allow_single_orientation:
            raise ParameterError(body(one), " (pass ",
                                 Name("allow_single_orientation", "allow_single_orientation=True"),
                                 " to fit anyway)", value=False)
        _warn(warns, one)
    groups = orientation_groups(angles)
    if options.is_poly and len(groups) < 4 and spread >= options.min_orientation_spread_deg:
        _warn(warns, Notice("few_orientations", figures={"n_orientations": len(groups),
                                                         "orientations_deg": list(groups)}))
    return groups


def _warn(warns: list[Notice], notice: Notice) -> None:
    """A warning of the fit: kept in its result, and told now (Python's warnings)."""
    warns.append(notice)
    _warnings.warn(describe(notice), UserWarning, stacklevel=4)


def fit_model(lines: Iterable[Any], options: FitOptions | None = None, *,
              image_size: Sequence[int], **changes: Any) -> FitResult:
    """Fit a distortion model so that the given lines become straight.

    Parameters
    ----------
    lines : sequence of LineObs, or of (points, image_index), or of (N, 2) arrays
        Photo points of lines that are straight in the scene, in pixels.
    options : FitOptions, optional
        How to fit (default: ``FitOptions()``, a polynomial of degree 11).
    image_size : (W, H)
        Photo size in pixels.
    **changes
        Fields of `FitOptions` to change (``fit_model(lines, image_size=s, degree=5)``).

    Returns
    -------
    FitResult

    Raises
    ------
    ValueError
        On malformed lines, too few lines, or a single orientation (unless allowed).

    Notes
    -----
    The stages: the identity of the family (`initial_model`); Levenberg-Marquardt over degrees
    3, 5, ..., d for the polynomial, each started from the previous, or over the parameters of
    the other families (`run_stages`); the linear refinement of the IEEE TIP 2017 paper
    (`linear_refine`); outlier lines then points dropped and the fit repeated
    (`reject_outliers`); the statistics and what the data cannot tell (coverage, predicted
    uncertainty of the correction). The residual of a point is its distance to the TLS line of
    its corrected line (the nuisance orientation and offset are eliminated, with the exact
    Jacobian of that elimination).

    References
    ----------
    Z. Tang, R. Grompone von Gioi, P. Monasse, J.-M. Morel, "A Precision Analysis of Camera
    Distortion Models", IEEE TIP 26(6), 2017, doi:10.1109/TIP.2017.2686001.
    """
    t_start = time.perf_counter()
    opts = FitOptions.from_kwargs(options, **changes)
    obs = as_lines(lines)
    size = (int(image_size[0]), int(image_size[1]))
    warns: list[Notice] = []
    notes: list[Notice] = [HOMOGRAPHY_NOTE]

    masks = {i: np.ones(o.points.shape[0], dtype=bool) for i, o in enumerate(obs)}
    active = [i for i, o in enumerate(obs) if o.points.shape[0] >= opts.min_points]
    dropped = [i for i in range(len(obs)) if i not in active]
    if dropped:
        warns.append(Notice("short_lines_left_out", figures={"lines": dropped,
                                                              "min_points": opts.min_points}))
    if len(active) < 3:
        raise ValueError(f"at least 3 lines with >= {opts.min_points} points are needed, "
                         f"got {len(active)}")
    groups = _check_orientations(obs, active, opts, warns)

    current = initial_model(opts, size)
    if isinstance(current, OpenCVModel):
        notes.append(Notice("opencv_nominal_focal", figures={"focal_px": current.focal}))
    history: list[dict[str, Any]] = []
    rej = Rejection(active=active, masks=masks, dropped_lines=dropped, warnings=warns)
    free_final: list[str] | None = None

    with _warnings.catch_warnings(), blas_limits():
        _warnings.simplefilter("ignore", RuntimeWarning)
        current, free_final, ladder = run_stages(current, Packed(obs, active, masks), opts, True,
                                                 history)
        n_stages = len(history)
        current, pk = reject_outliers(
            current, obs, rej, opts, lambda m, p: run_stages(m, p, opts, False, history)[0])
        if len(history) > n_stages:  # refitted on fewer points: the ladder is not theirs
            ladder = []
        held = [] if isinstance(current, PolyModel) else on_bound(current, opts.centre_margin)
        if held:
            notes.append(Notice("centre_on_bound", figures={
                "centre_px": list(current.centre), "coordinates": held,
                "centre_margin": opts.centre_margin}))
        return _result(current, obs, pk, rej, groups, free_final, ladder, history, notes, opts,
                       size, t_start)


def _result(model: DistortionModel, obs: list[LineObs], pk: Packed, rej: Rejection,
            groups: list[float], free_final: list[str] | None, ladder: list[Stage],
            history: list[dict[str, Any]], notes: list[Notice], opts: FitOptions,
            size: tuple[int, int], t_start: float) -> FitResult:
    warns = rej.warnings
    r = residuals(model, pk)
    after = straightness_from_residuals(r, pk.lid, pk.n_lines)
    r_before = residuals(PolyModel(size, 1), pk)  # the identity map
    before = straightness_from_residuals(r_before, pk.lid, pk.n_lines)
    line_rms = np.full(len(obs), np.nan)
    line_rms[pk.line_idx] = after.line_rms_px
    res_px = [np.full(o.points.shape[0], np.nan) for o in obs]
    for k, li in enumerate(pk.line_idx):  # the lines' points are contiguous in pk
        a = int(pk.starts[k])
        res_px[li][rej.masks[li]] = r[a:a + int(pk.n_points[k])]
    images = np.array([obs[li].image for li in pk.line_idx])[pk.lid]
    image_rms = {int(im): float(np.sqrt(np.mean(r[images == im] ** 2)))
                 for im in np.unique(images)}

    counts = coverage_map(pk.points, size)
    empty = empty_cells(counts)
    if empty:
        warns.append(Notice("empty_cells", figures={"cells": empty, "n_cells": counts.size}))
    sigma_map, sigma_max, noise = np.zeros((0, 0)), float("nan"), float("nan")
    if opts.diagnostics:
        kept = [LineObs(obs[li].points[rej.masks[li]], obs[li].image, obs[li].weight)
                for li in pk.line_idx]
        sigma_map, noise = predicted_field_sigma(model, kept, size, free_names=free_final)
        sigma_max = float(sigma_map.max())
        if sigma_max > opts.max_field_sigma_px:
            iy, ix = np.unravel_index(int(sigma_map.argmax()), sigma_map.shape)
            warns.append(Notice("poorly_constrained", figures={
                "field_sigma_max_px": sigma_max, "col": int(ix), "row": int(iy),
                "n_cols": sigma_map.shape[1], "n_rows": sigma_map.shape[0], "noise_px": noise}))
        if isinstance(model, PolyModel):
            model.fit_inverse()
    if isinstance(model, OpenCVModel):
        big = [n for n in ("k4", "k5", "k6") if abs(model.coeffs[n]) > 1.0]
        if big:
            notes.append(Notice("opencv_rational_cancel", figures={"terms": big}))
    kept_masks = {int(li): rej.masks[int(li)] for li in pk.line_idx}
    model.meta["fit"] = {
        "rms_before_px": before.rms_px,
        "rms_after_px": after.rms_px,
        "mean_line_rms_after_px": after.mean_line_rms_px,
        "max_abs_after_px": after.max_abs_px,
        "n_lines": pk.n_lines,
        "n_points": int(pk.points.shape[0]),
        "n_images": len(image_rms),
        "image_rms_px": {str(k): v for k, v in image_rms.items()},
        "dropped_lines": sorted(rej.dropped_lines),
        "field_sigma_max_px": sigma_max,
        "noise_px": noise,
        "orientations_deg": groups,
        "n_dropped_points": int(sum(rej.dropped_points.values())),
        "degree_history": history,
        "warnings": [describe(w) for w in warns],
        "notes": [describe(n) for n in notes],
    }
    return FitResult(
        model=model,
        rms_before_px=before.rms_px,
        rms_after_px=after.rms_px,
        mean_line_rms_before_px=before.mean_line_rms_px,
        mean_line_rms_after_px=after.mean_line_rms_px,
        max_abs_after_px=after.max_abs_px,
        line_rms_px=line_rms,
        image_rms_px=image_rms,
        dropped_lines=tuple(sorted(rej.dropped_lines)),
        dropped_points=dict(rej.dropped_points),
        coverage=counts,
        degree_history=tuple(history),
        warnings=tuple(warns),
        notes=tuple(notes),
        residuals_px=tuple(res_px),
        field_sigma_px=sigma_map,
        field_sigma_max_px=sigma_max,
        noise_px=noise,
        orientations_deg=tuple(groups),
        n_lines=pk.n_lines,
        n_points=int(pk.points.shape[0]),
        elapsed_s=time.perf_counter() - t_start,
        masks=kept_masks,
        ladder=tuple(ladder),
    )
