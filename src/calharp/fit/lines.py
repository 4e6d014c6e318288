"""The observed lines, their straightness, and their orientations."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..counts import GAP_DEG, circular_mean_deg, orientation_clusters
from ..models import DistortionModel
from ._lsq import Packed, tls

__all__ = ["MIN_LINES_PER_ORIENTATION", "LineObs", "Straightness", "as_lines", "line_groups",
           "n_orientations", "orientation_groups", "straightness", "strong_groups"]


@dataclass(frozen=True)
class LineObs:
    """One observed line: photo points that should be collinear once corrected.

    Attributes
    ----------
    points : ndarray of shape (N, 2)
        Photo points in pixels (float64).
    image : int
        Index of the photo the line comes from.
    weight : float
        Weight of the line's residuals in the fit (1 by default).
    label : str, optional
        Free text carried into the reports (e.g. "photo 2, string 17, left edge").
    """

    points: np.ndarray
    image: int = 0
    weight: float = 1.0
    label: str | None = None


def as_lines(lines: Iterable[Any]) -> list[LineObs]:
    """Check and convert lines given as LineObs, (points, image) or (N, 2) arrays."""
    out = []
    for i, item in enumerate(lines):
        if isinstance(item, LineObs):
            obs = item
        elif isinstance(item, tuple) and len(item) == 2 and np.ndim(item[1]) == 0:
            obs = LineObs(item[0], int(item[1]))
        else:
            obs = LineObs(item)
        pts = np.asarray(obs.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"line {i}: points should have shape (N, 2), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError(f"line {i}: points should be finite")
        if not obs.weight > 0:
            raise ValueError(f"line {i}: weight should be > 0, got {obs.weight}")
        out.append(LineObs(pts, int(obs.image), float(obs.weight), obs.label))
    if not out:
        raise ValueError("no lines given")
    return out


def pack_all(lines: Sequence[LineObs]) -> Packed:
    """All points of all `lines`."""
    return Packed(lines, range(len(lines)), None)


@dataclass(frozen=True)
class Straightness:
    """Straightness of a set of lines, in pixels.

    Attributes
    ----------
    rms_px : float
        RMS distance of all points to their lines' TLS lines (pooled over points).
    mean_line_rms_px : float
        Mean over lines of each line's RMS.
    max_abs_px : float
        Largest absolute distance.
    ptp_rms_px : float
        RMS over lines of each line's peak-to-peak residual (the JOSA "d_max").
    line_rms_px : ndarray of shape (L,)
    n_points : int
    """

    rms_px: float
    mean_line_rms_px: float
    max_abs_px: float
    ptp_rms_px: float
    line_rms_px: np.ndarray
    n_points: int


def straightness_from_residuals(r: np.ndarray, lid: np.ndarray, n_lines: int) -> Straightness:
    """Straightness figures of signed residuals `r` of points on lines `lid` (0..n_lines-1)."""
    cnt = np.bincount(lid, minlength=n_lines)
    line_rms = np.sqrt(np.bincount(lid, r * r, n_lines) / np.maximum(cnt, 1))
    hi = np.full(n_lines, -np.inf)
    lo = np.full(n_lines, np.inf)
    np.maximum.at(hi, lid, r)
    np.minimum.at(lo, lid, r)
    return Straightness(
        rms_px=float(np.sqrt(np.mean(r * r))),
        mean_line_rms_px=float(line_rms.mean()),
        max_abs_px=float(np.abs(r).max()),
        ptp_rms_px=float(np.sqrt(np.mean((hi - lo) ** 2))),
        line_rms_px=line_rms,
        n_points=int(r.size),
    )


def straightness(lines: Iterable[Any], model: DistortionModel | None = None) -> Straightness:
    """Straightness of lines, raw or corrected by `model`.

    Parameters
    ----------
    lines : sequence of LineObs, (points, image) or (N, 2) arrays
    model : DistortionModel, optional
        Correct the points with ``model.undistort`` first.

    Returns
    -------
    Straightness
    """
    obs = as_lines(lines)
    for i, o in enumerate(obs):
        if o.points.shape[0] < 3:
            raise ValueError(f"line {i}: at least 3 points are needed, got {o.points.shape[0]}")
    pk = pack_all(obs)
    q = pk.points if model is None else model.undistort(pk.points)
    _, _, r, _, _ = tls(q, pk)
    return straightness_from_residuals(r, pk.lid, pk.n_lines)


def orientations_deg(lines: Sequence[LineObs]) -> np.ndarray:
    """Orientation (deg, modulo 180) of each line's TLS fit to its raw points."""
    pk = pack_all(lines)
    _, t, _, _, _ = tls(pk.points, pk)
    return np.degrees(np.arctan2(t[:, 1], t[:, 0])) % 180.0


def orientation_spread_deg(angles: np.ndarray) -> float:
    """Width of the smallest arc (modulo 180 deg) holding all orientations."""
    a = np.sort(np.asarray(angles) % 180.0)
    if a.size < 2:
        return 0.0
    gaps = np.diff(np.concatenate([a, [a[0] + 180.0]]))
    return float(180.0 - gaps.max())


def orientation_groups(angles_deg: np.ndarray, gap_deg: float = GAP_DEG) -> list[float]:
    """Cluster line orientations (modulo 180 deg); return the mean orientation of each group.

    Two orientations belong to one group when a chain of orientations less than `gap_deg` apart
    joins them (the lines of one harp photo vary by a few degrees under distortion): the
    clustering of strings (:func:`calharp.counts.orientation_clusters`), every group kept.
    """
    a = np.asarray(angles_deg, dtype=float) % 180.0
    return sorted(circular_mean_deg(a[idx]) for idx in orientation_clusters(a, gap_deg))


#: Lines of one direction that make it an orientation of a fit. The fit counts lines, not
#: strings: a string gives one centre line or two edges, so 3 lines are the edges of 2 strings
#: or 3 centre lines (calharp.counts asks 2 strings of an orientation of the photos). When no
#: group of a set reaches it (a few lines), its largest groups count.
MIN_LINES_PER_ORIENTATION = 3


def line_groups(lines: Sequence[LineObs]) -> np.ndarray:
    """Index of each line's orientation group (`orientation_groups` of the raw lines)."""
    angles = orientations_deg(lines)
    return group_index(angles, orientation_groups(angles))


def strong_groups(group_of: np.ndarray) -> np.ndarray:
    """The groups (of `line_groups`) that count as orientations: those with at least
    ``MIN_LINES_PER_ORIENTATION`` lines, or as many as the largest when none has."""
    vals, cnt = np.unique(np.asarray(group_of), return_counts=True)
    if cnt.size == 0:
        return vals
    return vals[cnt >= min(MIN_LINES_PER_ORIENTATION, cnt.max())]


def n_orientations(lines_or_groups: Sequence[LineObs] | np.ndarray) -> int:
    """The orientations of a set of lines, counted as the fit counts them (`strong_groups`);
    given lines, or the group of each line (`line_groups`)."""
    g = lines_or_groups if isinstance(lines_or_groups, np.ndarray) else line_groups(
        as_lines(lines_or_groups))
    return int(strong_groups(g).size)


def group_index(angles_deg: np.ndarray, groups: Sequence[float]) -> np.ndarray:
    """Index of the nearest group (modulo 180 deg) of each orientation."""
    if not len(groups):
        return np.zeros(len(angles_deg), dtype=int)
    d = np.abs((np.asarray(angles_deg)[:, None] - np.asarray(groups)[None, :] + 90.0) % 180.0
               - 90.0)
    return np.argmin(d, axis=1)
