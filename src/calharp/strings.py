"""String hypotheses: LSD segments of a reduced photo grouped into whole, smooth edge curves.

Step 1 of the detector (``docs/method.md``): strings are found where they are cheap to find and
obvious, on the photo reduced 2-4 times (JPEG blocks of 8 px and dust specks of a few px average
out there, a string does not). OpenCV's LSD (:func:`calharp.support.detect_segments`) cuts each
string edge into segments wherever the edge is faint, blocked, curved or crossed; this module
chains the segments that continue each other into one *edge hypothesis* per edge, across gaps of
any length that a smooth curve bridges:

- the same orientation (LSD orients a segment so that the gradient is on its left as seen on
  screen, so the two edges of a string never chain),
- directions within ``max_join_angle_deg``,
- the next segment ahead of the previous one, and close to the line that each extends, within
  ``join_offset_px`` plus ``join_offset_slope`` of the gap (a slowly curving string; a kink or a
  parallel neighbour does not pass),

the cheapest joins first, each segment end at most once. Each chain then gets a smooth curve
(:class:`EdgeCurve`): a polynomial offset (degree <= 3) from its total-least-squares axis, which
is where the sub-pixel work of :mod:`calharp.trace` looks for the edge. Segments too far from
their chain's curve (a wrong join) are removed and the curve refitted; chains that bend more
than a string can (rings, circles) are dropped.

Coordinates: (0, 0) is the centre of the top-left pixel of the photo, x right, y down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .support import Segments

__all__ = ["EdgeCurve", "GroupParams", "fit_curve", "group_segments"]


@dataclass(frozen=True)
class GroupParams:
    """Parameters of the grouping of segments into edge hypotheses (photo pixels).

    Attributes
    ----------
    min_segment_px : float
        Shorter segments (dust, text, noise) are ignored.
    max_join_angle_deg : float
        Largest angle between two segments that are joined.
    join_offset_px : float
        Lateral tolerance of a join at zero gap, on top of the working scale.
    join_offset_slope : float
        Added lateral tolerance per px of gap (the curvature of a distorted string).
    max_gap_frac : float
        Largest gap bridged, as a fraction of the photo's diagonal.
    min_curve_px : float
        Chains shorter than this (sum of their segments) are no hypothesis.
    max_sagitta_ratio : float
        Chains bending more than this fraction of their length are no string edge.
    """

    min_segment_px: float = 16.0
    max_join_angle_deg: float = 10.0
    join_offset_px: float = 2.0
    join_offset_slope: float = 0.02
    max_gap_frac: float = 0.35
    min_curve_px: float = 100.0
    max_sagitta_ratio: float = 0.15


@dataclass(frozen=True)
class EdgeCurve:
    """A smooth edge curve ``p(s) = origin + s * axis + f(s) * normal``.

    Attributes
    ----------
    origin, axis, normal : ndarray of shape (2,)
        A point, the unit direction (oriented as LSD orients the edge's segments: the
        gradient is on the left of ``axis`` as seen on screen, i.e. along ``-normal`` ... for a
        dark-to-bright step across ``+normal``, see ``sign``) and ``normal = (-axis_y, axis_x)``.
    coef : ndarray
        Polynomial coefficients of the offset ``f(s / scale)``, numpy ``polyval`` order.
    scale : float
        Normalisation of ``s`` in the polynomial.
    s_range : (float, float)
        Span of the data along ``axis``; outside it the curve continues along its end tangent.
    support_px : float
        Length of the segments behind the curve.
    """

    origin: np.ndarray
    axis: np.ndarray
    normal: np.ndarray
    coef: np.ndarray
    scale: float
    s_range: tuple[float, float]
    support_px: float

    def offset(self, s: np.ndarray) -> np.ndarray:
        """The curve's offset f(s) from its axis (linear continuation outside ``s_range``)."""
        s = np.asarray(s, dtype=np.float64)
        lo, hi = self.s_range
        sc = np.clip(s, lo, hi)
        f = np.polyval(self.coef, sc / self.scale)
        if len(self.coef) > 1:
            dcoef = np.polyder(self.coef)
            slope = np.polyval(dcoef, sc / self.scale) / self.scale
            f = f + slope * (s - sc)
        return f

    def frame(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s, d) of points: abscissa along the axis and signed distance to the curve."""
        v = np.asarray(xy, dtype=np.float64) - self.origin
        s = v @ self.axis
        return s, v @ self.normal - self.offset(s)

    def points(self, s: np.ndarray) -> np.ndarray:
        """Photo points of the curve at abscissae ``s``."""
        s = np.asarray(s, dtype=np.float64)
        return self.origin + s[:, None] * self.axis + self.offset(s)[:, None] * self.normal

    def extent_in(self, shape: tuple[int, int], step: float = 4.0) -> tuple[float, float]:
        """The s-interval over which the (continued) curve lies inside a photo of ``shape``."""
        h, w = shape
        span = float(np.hypot(h, w))
        s = np.arange(-span, span + step, step)
        p = self.points(s)
        inside = (p[:, 0] >= 0) & (p[:, 0] <= w - 1) & (p[:, 1] >= 0) & (p[:, 1] <= h - 1)
        if not inside.any():
            return self.s_range
        lo, hi = self.s_range
        return float(min(lo, s[inside].min())), float(max(hi, s[inside].max()))


def fit_curve(points: np.ndarray, *, weights: np.ndarray | None = None, degree: int = 3,
              support_px: float = 0.0) -> EdgeCurve:
    """Fit a smooth curve (polynomial offset from the TLS axis) to ordered or unordered points.

    Parameters
    ----------
    points : ndarray of shape (N, 2)
        Points on the curve, N >= 2.
    weights : ndarray of shape (N,), optional
        Least-squares weights.
    degree : int, optional
        Largest polynomial degree; lowered for few points.
    support_px : float, optional
        Recorded in the result.

    Returns
    -------
    EdgeCurve
        Its ``axis`` is oriented from the first point towards the last.
    """
    pts = np.asarray(points, dtype=np.float64)
    w = np.ones(len(pts)) if weights is None else np.asarray(weights, dtype=np.float64)
    c = (pts * w[:, None]).sum(0) / w.sum()
    d = pts - c
    cov = (d * w[:, None]).T @ d / w.sum()
    _, vec = np.linalg.eigh(cov)
    axis = vec[:, 1]
    if (pts[-1] - pts[0]) @ axis < 0:
        axis = -axis
    normal = np.array([-axis[1], axis[0]])
    s = d @ axis
    off = d @ normal
    lo, hi = float(s.min()), float(s.max())
    scale = max(0.5 * (hi - lo), 1.0)
    deg = int(min(degree, max(0, len(np.unique(np.round(s))) - 1)))
    coef = np.polyfit(s / scale, off, deg, w=np.sqrt(w)) if deg > 0 else np.array([off.mean()])
    return EdgeCurve(origin=c, axis=axis, normal=normal, coef=coef, scale=scale,
                     s_range=(lo, hi), support_px=float(support_px))


def _find(root: np.ndarray, a: int) -> int:
    while root[a] != a:
        root[a] = root[root[a]]
        a = root[a]
    return a


def _chain(seg: Segments, keep: np.ndarray, params: GroupParams, diag: float,
           work_px: float) -> list[list[int]]:
    """Chains of segment indices, in order along their common direction."""
    idx = np.flatnonzero(keep)
    k = len(idx)
    if k == 0:
        return []
    p0, p1 = seg.p0[idx], seg.p1[idx]
    d = seg.direction[idx]
    n = np.column_stack([-d[:, 1], d[:, 0]])
    length = seg.length[idx]
    cos_tol = np.cos(np.radians(params.max_join_angle_deg))
    max_gap = params.max_gap_frac * diag
    ii_l, jj_l, cost_l = [], [], []
    for a in range(0, k, 256):  # blocks of rows keep the pair arrays small on busy photos
        r = slice(a, min(k, a + 256))
        v = p0[None, :, :] - p1[r, None, :]  # from the end of i to the start of j
        along = np.einsum("ijk,ik->ij", v, d[r])
        gap = np.hypot(v[..., 0], v[..., 1])
        lat_i = np.abs(np.einsum("ijk,ik->ij", v, n[r]))
        lat_j = np.abs(np.einsum("ijk,jk->ij", v, n))
        tol = work_px + params.join_offset_px + params.join_offset_slope * np.maximum(along, 0)
        # an overlap is allowed up to half the shorter segment (LSD's pieces of one edge
        # overlap)
        overlap = 0.5 * np.minimum(length[r, None], length[None, :])
        ok = ((d[r] @ d.T >= cos_tol) & (along >= -overlap) & (gap <= max_gap)
              & (lat_i <= tol) & (lat_j <= tol))
        # j must start beyond the start of i and end beyond its end
        ok &= np.einsum("ijk,ik->ij", p1[None, :, :] - p1[r, None, :], d[r]) > 0
        ok &= np.einsum("ijk,ik->ij", p0[None, :, :] - p0[r, None, :], d[r]) > 0
        bi, bj = np.nonzero(ok)
        ok_self = bi + a != bj
        bi, bj = bi[ok_self], bj[ok_self]
        ii_l.append(bi + a)
        jj_l.append(bj)
        cost_l.append(np.maximum(along[bi, bj], 0.0)
                      + 10.0 * np.maximum(lat_i[bi, bj], lat_j[bi, bj]))
    ii, jj, cost = np.concatenate(ii_l), np.concatenate(jj_l), np.concatenate(cost_l)
    order = np.argsort(cost, kind="stable")
    nxt = np.full(k, -1)
    prv = np.full(k, -1)
    root = np.arange(k)
    for q in order:
        i, j = int(ii[q]), int(jj[q])
        if nxt[i] >= 0 or prv[j] >= 0:
            continue
        ri, rj = _find(root, i), _find(root, j)
        if ri == rj:
            continue
        nxt[i], prv[j] = j, i
        root[ri] = rj
    chains = []
    for i in range(k):
        if prv[i] >= 0:
            continue
        c = [i]
        while nxt[c[-1]] >= 0:
            c.append(int(nxt[c[-1]]))
        chains.append([int(idx[x]) for x in c])
    return chains


def _segment_samples(seg: Segments, members: list[int], step: float) -> tuple[np.ndarray, ...]:
    pts, wts, owner = [], [], []
    for m in members:
        n = max(2, int(np.ceil(seg.length[m] / step)) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        pts.append(seg.p0[m] + t * (seg.p1[m] - seg.p0[m]))
        wts.append(np.full(n, seg.length[m] / n))
        owner.append(np.full(n, m))
    return np.concatenate(pts), np.concatenate(wts), np.concatenate(owner)


def group_segments(seg: Segments, shape: tuple[int, int], *, work_px: float = 1.0,
                   params: GroupParams | None = None) -> list[EdgeCurve]:
    """Group LSD segments into edge hypotheses, each a smooth curve.

    Parameters
    ----------
    seg : Segments
        LSD segments in photo pixels, oriented by LSD.
    shape : (height, width)
        Size of the photo.
    work_px : float, optional
        Size of a pixel of the reduced photo the segments come from, in photo pixels: their
        position is uncertain by about this much.
    params : GroupParams, optional

    Returns
    -------
    list of EdgeCurve
        Longest support first. Each curve's ``axis`` runs along its segments' direction.

    Examples
    --------
    Two collinear pieces of one edge, 300 px apart, become one curve:

    >>> import numpy as np
    >>> from calharp.support import Segments
    >>> p0 = np.array([[100.0, 10.0], [100.0, 600.0]])
    >>> p1 = np.array([[100.0, 300.0], [100.0, 900.0]])
    >>> seg = Segments(p0, p1, np.ones(2), np.ones(2))
    >>> curves = group_segments(seg, (1000, 200))
    >>> len(curves), round(curves[0].support_px)
    (1, 590)
    """
    params = params or GroupParams()
    diag = float(np.hypot(*shape))
    keep = seg.length >= params.min_segment_px
    out = []
    for members in _chain(seg, keep, params, diag, work_px):
        members = list(members)
        for _ in range(3):
            support = float(seg.length[members].sum())
            if support < params.min_curve_px:
                break
            pts, wts, owner = _segment_samples(seg, members, max(4.0, work_px))
            curve = fit_curve(pts, weights=wts, support_px=support)
            _s, r = curve.frame(pts)
            tol = 1.5 * work_px + params.join_offset_px
            bad = {int(m) for m in np.unique(owner[np.abs(r) > tol])}
            if not bad:
                span = curve.s_range[1] - curve.s_range[0]
                sag = float(np.ptp(curve.offset(np.linspace(*curve.s_range, 50))))
                if sag <= params.max_sagitta_ratio * max(span, 1.0):
                    out.append(curve)
                break
            # drop the worst segment (a wrong join) and refit
            worst = max(bad, key=lambda m: float(np.max(np.abs(r[owner == m]))))
            members.remove(worst)
            if not members:
                break
    out.sort(key=lambda c: -c.support_px)
    return out
