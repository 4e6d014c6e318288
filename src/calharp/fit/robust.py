"""Robust rejection: outlier lines first (worst first), then outlier points, refitting between."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..decisions import Notice
from ..models import DistortionModel
from ..outliers import line_outlier_limit, mad_sigma
from ._lsq import Packed
from .lines import LineObs
from .options import FitOptions
from .stages import residuals

__all__ = ["Rejection", "mad_sigma", "reject_outliers", "robust_line_rms"]


def _group_median(values: np.ndarray, pk: Packed, keep: np.ndarray | None = None) -> np.ndarray:
    """Median of `values` within each line (over the points where `keep` is true)."""
    lid = pk.lid if keep is None else pk.lid[keep]
    vals = values if keep is None else values[keep]
    counts = np.bincount(lid, minlength=pk.n_lines)
    starts = np.concatenate([[0], np.cumsum(counts[:-1])])
    srt = vals[np.lexsort((vals, lid))]
    lo = starts + np.maximum(counts - 1, 0) // 2
    hi = starts + counts // 2
    out = np.full(pk.n_lines, np.nan)
    ok = counts > 0
    out[ok] = 0.5 * (srt[lo[ok]] + srt[np.minimum(hi[ok], srt.size - 1)])
    return out


def robust_line_rms(q: np.ndarray, pk: Packed) -> np.ndarray:
    """Per line, 1.4826 x median |distance| to a TLS line refitted without its worst points.

    The TLS line is first fitted to all points, then to the points within 3 median absolute
    distances of it, so that a few spikes neither move the line nor raise the figure.
    """
    lid, nl = pk.lid, pk.n_lines
    keep = np.ones(q.shape[0], dtype=bool)
    for _ in range(3):
        w = keep.astype(np.float64)
        cnt = np.maximum(np.bincount(lid, w, nl), 1.0)
        mx = np.bincount(lid, w * q[:, 0], nl) / cnt
        my = np.bincount(lid, w * q[:, 1], nl) / cnt
        dx, dy = q[:, 0] - mx[lid], q[:, 1] - my[lid]
        sxx = np.bincount(lid, w * dx * dx, nl)
        syy = np.bincount(lid, w * dy * dy, nl)
        sxy = np.bincount(lid, w * dx * dy, nl)
        phi = 0.5 * np.arctan2(2 * sxy, sxx - syy)
        dist = np.abs(-np.sin(phi)[lid] * dx + np.cos(phi)[lid] * dy)
        med = _group_median(dist, pk, keep)
        new_keep = dist <= 3 * med[lid] + 1e-12
        if np.all(new_keep == keep) or (np.bincount(lid, new_keep, nl) < 3).any():
            break
        keep = new_keep
    return 1.4826 * _group_median(dist, pk)


@dataclass
class Rejection:
    """What the robust rounds kept and dropped (indices into the input lines)."""

    active: list[int]
    masks: dict[int, np.ndarray]
    dropped_lines: list[int]
    dropped_points: dict[int, int] = field(default_factory=dict)
    warnings: list[Notice] = field(default_factory=list)


def reject_outliers(model: DistortionModel, obs: Sequence[LineObs], rej: Rejection,
                    options: FitOptions,
                    refit: Callable[[DistortionModel, Packed], DistortionModel],
                    ) -> tuple[DistortionModel, Packed]:
    """Drop outlier lines, then outlier points, refitting after each round (updates `rej`).

    A line is judged on its robust RMS, so that a few spikes on a good line go to the point test
    instead of condemning the whole line; and worst first: a gross outlier bends the fit and
    inflates its neighbours, so only lines within a factor 2 of the worst go in one round and
    the next round re-judges.
    """
    pk = Packed(obs, rej.active, rej.masks)
    for _ in range(options.max_rounds if options.robust else 0):
        r = residuals(model, pk)
        lr = robust_line_rms(model.undistort(pk.points), pk)
        # the rule every command flags outlier lines by (calharp.outliers)
        thr_line = line_outlier_limit(lr, sigma=options.line_outlier_sigma,
                                      min_px=options.line_outlier_min_px)
        thr_round = max(thr_line, 0.5 * float(lr.max()))
        bad_lines = [int(pk.line_idx[k]) for k in np.flatnonzero(lr > thr_round)]
        if not (lr > thr_line).any():
            bad_lines = []
        changed = False
        if bad_lines:
            for li in bad_lines:
                rej.active.remove(li)
                rej.dropped_lines.append(li)
            rej.warnings.append(Notice("outlier_lines_dropped", figures={
                "lines": bad_lines, "line_rms_threshold_px": thr_line}))
            changed = True
        else:
            thr = max(options.outlier_sigma * mad_sigma(r), options.outlier_min_px)
            bad = np.abs(r) > thr
            if bad.any():
                changed = True
                n_bad = 0
                for k in np.unique(pk.lid[bad]):
                    li = int(pk.line_idx[k])
                    sel = np.flatnonzero(rej.masks[li])
                    local = bad[pk.lid == k]
                    rej.masks[li] = rej.masks[li].copy()
                    rej.masks[li][sel[local]] = False
                    rej.dropped_points[li] = rej.dropped_points.get(li, 0) + int(local.sum())
                    n_bad += int(local.sum())
                    if rej.masks[li].sum() < options.min_points:
                        rej.active.remove(li)
                        rej.dropped_lines.append(li)
                rej.warnings.append(Notice("outlier_points_dropped", figures={
                    "n_points": n_bad, "threshold_px": thr}))
        if not changed:
            break
        if len(rej.active) < 3:
            raise ValueError("fewer than 3 lines left after dropping outliers")
        pk = Packed(obs, rej.active, rej.masks)
        model = refit(model, pk)
    return model, pk
