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

import functools

import numpy as np

from ._record import record
from .support import Segments

__all__ = ["EdgeCurve", "GroupParams", "fit_curve", "group_segments"]


@record(frozen=True)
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


@record(frozen=True)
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

    @functools.cached_property
    def _dcoef(self) -> np.ndarray:
        return np.polyder(self.coef) if len(self.coef) > 1 else np.zeros(1)

    def offset(self, s: np.ndarray) -> np.ndarray:
        """The curve's offset f(s) from its axis (linear continuation outside ``s_range``)."""
        s = np.asarray(s, dtype=np.float64)
        lo, hi = self.s_range
        sc = np.minimum(np.maximum(s, lo), hi)  # np.clip, without its wrappers
        u = sc / self.scale
        f = _horner(self.coef, u)
        if len(self.coef) > 1:
            f += _horner(self._dcoef, u) / self.scale * (s - sc)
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

    @functools.cached_property
    def _extents(self) -> dict[tuple[int, int, float], tuple[float, float]]:
        return {}

    def extent_in(self, shape: tuple[int, int], step: float = 4.0) -> tuple[float, float]:
        """The s-interval over which the (continued) curve lies inside a photo of ``shape``
        (kept: the bands' mask and the tracing both ask for it)."""
        key = (int(shape[0]), int(shape[1]), float(step))
        got = self._extents.get(key)
        if got is None:
            got = self._extents[key] = self._extent_in(shape, step)
        return got

    def _extent_in(self, shape: tuple[int, int], step: float) -> tuple[float, float]:
        h, w = shape
        span = float(np.hypot(h, w))
        s = np.arange(-span, span + step, step)

        def inside(s: np.ndarray) -> np.ndarray:
            p = self.points(s)
            return (p[:, 0] >= 0) & (p[:, 0] <= w - 1) & (p[:, 1] >= 0) & (p[:, 1] <= h - 1)

        # every 8th sample first, then all the samples around the first and last inside
        k = 8
        coarse = np.flatnonzero(inside(s[::k]))
        if len(coarse) == 0:
            fine = np.flatnonzero(inside(s))
        else:
            a, b = coarse[0] * k, coarse[-1] * k
            head = np.arange(max(0, a - k), min(len(s), a + 1))
            tail = np.arange(max(0, b), min(len(s), b + k))
            ends = np.concatenate([head, tail])
            fine = ends[inside(s[ends])]
        if len(fine) == 0:
            return self.s_range
        lo, hi = self.s_range
        return float(min(lo, s[fine].min())), float(max(hi, s[fine].max()))


def _horner(coef: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``np.polyval(coef, u)`` for an array ``u``, without its checks (its first product
    ``coef[0] * u`` made directly: the same values, products commute)."""
    if len(coef) == 1:
        return np.full(u.shape, float(coef[0]))
    out = u * np.float64(coef[0])
    out += coef[1]
    for c in coef[2:]:
        out *= u
        out += c
    return out


def _n_distinct(v: np.ndarray) -> int:
    """Number of distinct values (``len(np.unique(v))`` without the import of numpy.ma that
    np.unique makes on its first call, 40 ms of a fresh process)."""
    if v.size == 0:
        return 0
    v = np.sort(v, axis=None)
    return 1 + int(np.count_nonzero(v[1:] != v[:-1]))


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
    deg = int(min(degree, max(0, _n_distinct(np.round(s)) - 1)))
    coef = np.polyfit(s / scale, off, deg, w=np.sqrt(w)) if deg > 0 else np.array([off.mean()])
    return EdgeCurve(origin=c, axis=axis, normal=normal, coef=coef, scale=scale,
                     s_range=(lo, hi), support_px=float(support_px))


def _find(root: np.ndarray, a: int) -> int:
    while root[a] != a:
        root[a] = root[root[a]]
        a = root[a]
    return a


def pairs_within(a: np.ndarray, b: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """Every pair (i, j) with ``|a[i] - b[j]| <= r``, sorted by i then j.

    Parameters
    ----------
    a : ndarray of shape (N, 2)
    b : ndarray of shape (M, 2)
    r : float
        Largest distance, > 0.

    Returns
    -------
    i, j : ndarray of int64

    Notes
    -----
    The points of ``b`` are binned into square cells of side ``r``; each point of ``a`` is
    compared only with those of its cell and of the 8 around it. (A k-d tree does the same
    but its import costs a tenth of a second, more than the whole search on a harp photo.)

    Examples
    --------
    >>> import numpy as np
    >>> a = np.array([[0.0, 0.0], [10.0, 0.0]])
    >>> b = np.array([[0.0, 1.0], [10.0, 3.0], [30.0, 0.0]])
    >>> [x.tolist() for x in pairs_within(a, b, 2.0)]
    [[0], [0]]
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 2)
    none = np.zeros(0, dtype=np.int64)
    if len(a) == 0 or len(b) == 0:
        return none, none
    lo = np.minimum(a.min(axis=0), b.min(axis=0))
    ca = np.floor((a - lo) / r).astype(np.int64)
    cb = np.floor((b - lo) / r).astype(np.int64)
    ny = int(max(ca[:, 1].max(), cb[:, 1].max())) + 3
    key_b = (cb[:, 0] + 1) * ny + cb[:, 1] + 1
    order = np.argsort(key_b, kind="stable")
    sorted_b = key_b[order]
    ii, jj = [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            key = (ca[:, 0] + 1 + dx) * ny + ca[:, 1] + 1 + dy
            first = np.searchsorted(sorted_b, key, side="left")
            count = np.searchsorted(sorted_b, key, side="right") - first
            n = int(count.sum())
            if n == 0:
                continue
            i = np.repeat(np.arange(len(a), dtype=np.int64), count)
            start = np.repeat(first - np.cumsum(count) + count, count)
            ii.append(i)
            jj.append(order[start + np.arange(n, dtype=np.int64)])
    if not ii:
        return none, none
    i, j = np.concatenate(ii), np.concatenate(jj)
    d = a[i] - b[j]
    near = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) <= r
    i, j = i[near], j[near]
    o = np.lexsort((j, i))
    return i[o], j[o]


def _links(p0: np.ndarray, p1: np.ndarray, d0: np.ndarray, d1: np.ndarray,
           max_gap: float, params: GroupParams, work_px: float) -> list[list[int]]:
    """Chains of pieces (start p0, end p1, directions d0 at the start, d1 at the end).

    A piece's end links to another's start when the tests of :func:`group_segments` pass;
    the cheapest links first, each end once, no cycles. Returns chains of piece indices in
    order.
    """
    k = len(p0)
    if k == 0:
        return []
    i, j = pairs_within(p1, p0, max_gap)
    sel = i != j
    i, j = i[sel], j[sel]
    n1 = np.column_stack([-d1[:, 1], d1[:, 0]])
    n0 = np.column_stack([-d0[:, 1], d0[:, 0]])
    v = p0[j] - p1[i]
    along = np.einsum("ij,ij->i", v, d1[i])
    lat_i = np.abs(np.einsum("ij,ij->i", v, n1[i]))
    lat_j = np.abs(np.einsum("ij,ij->i", v, n0[j]))
    length = np.hypot(*(p1 - p0).T)
    tol = work_px + params.join_offset_px + params.join_offset_slope * np.maximum(along, 0.0)
    overlap = 0.5 * np.minimum(length[i], length[j])
    ok = ((np.einsum("ij,ij->i", d1[i], d0[j]) >= np.cos(np.radians(params.max_join_angle_deg)))
          & (along >= -overlap) & (lat_i <= tol) & (lat_j <= tol)
          & (np.einsum("ij,ij->i", p1[j] - p1[i], d1[i]) > 0)
          & (np.einsum("ij,ij->i", p0[j] - p0[i], d1[i]) > 0))
    i, j = i[ok], j[ok]
    cost = np.maximum(along[ok], 0.0) + 10.0 * np.maximum(lat_i[ok], lat_j[ok])
    order = np.argsort(cost, kind="stable")
    nxt = np.full(k, -1)
    prv = np.full(k, -1)
    root = np.arange(k)
    for q in order:
        a, b = int(i[q]), int(j[q])
        if nxt[a] >= 0 or prv[b] >= 0:
            continue
        ra, rb = _find(root, a), _find(root, b)
        if ra == rb:
            continue
        nxt[a], prv[b] = b, a
        root[ra] = rb
    chains = []
    for a in range(k):
        if prv[a] >= 0:
            continue
        c = [a]
        while nxt[c[-1]] >= 0:
            c.append(int(nxt[c[-1]]))
        chains.append(c)
    return chains


def _chain(seg: Segments, keep: np.ndarray, params: GroupParams, diag: float,
           work_px: float) -> list[list[int]]:
    """Chains of segment indices, in order along their common direction.

    Two passes: segments across short gaps (a crossing, a speck, a JPEG block: up to
    ``8 work_px + 40`` px), then the resulting chains across long ones (a blocked stretch, up
    to ``max_gap_frac`` of the diagonal), each chain's end directions taken over its last
    150 px, so that the number of candidate pairs stays small on busy photos (line grids).
    """
    idx = np.flatnonzero(keep)
    if len(idx) == 0:
        return []
    p0, p1 = seg.p0[idx], seg.p1[idx]
    d = seg.direction[idx]
    short = _links(p0, p1, d, d, 8.0 * work_px + 40.0, params, work_px)
    # chain ends and their directions
    c0, c1, e0, e1 = [], [], [], []
    for c in short:
        a, b = c[0], c[-1]
        c0.append(p0[a])
        c1.append(p1[b])
        q0 = next((p1[m] for m in c if np.hypot(*(p1[m] - p0[a])) >= 150.0), p1[b])
        q1 = next((p0[m] for m in reversed(c) if np.hypot(*(p1[b] - p0[m])) >= 150.0),
                  p0[a])
        t0, t1 = q0 - p0[a], p1[b] - q1
        e0.append(t0 / max(np.hypot(*t0), 1e-12))
        e1.append(t1 / max(np.hypot(*t1), 1e-12))
    long = _links(np.array(c0), np.array(c1), np.array(e0), np.array(e1),
                  params.max_gap_frac * diag, params, work_px)
    return [[int(idx[m]) for q in chain for m in short[q]] for chain in long]


def _segment_samples(seg: Segments, seg_len: np.ndarray, members: list[int], step: float
                     ) -> tuple[np.ndarray, ...]:
    """Points every ``step`` px along the member segments, their weights and segments."""
    m = np.asarray(members)
    counts = np.maximum(2, np.ceil(seg_len[m] / step).astype(np.int64) + 1)
    owner = np.repeat(m, counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    t = (np.arange(counts.sum()) - np.repeat(first, counts)) / np.repeat(counts - 1, counts)
    pts = seg.p0[owner] + t[:, None] * (seg.p1[owner] - seg.p0[owner])
    return pts, np.repeat(seg_len[m] / counts, counts), owner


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
    seg_len = seg.length
    keep = seg_len >= params.min_segment_px
    out = []
    for members in _chain(seg, keep, params, diag, work_px):
        members = list(members)
        for _ in range(3):
            support = float(seg_len[members].sum())
            if support < params.min_curve_px:
                break
            pts, wts, owner = _segment_samples(seg, seg_len, members, max(4.0, work_px))
            curve = fit_curve(pts, weights=wts, support_px=support)
            _s, r = curve.frame(pts)
            tol = 1.5 * work_px + params.join_offset_px
            bad = set(owner[np.abs(r) > tol].tolist())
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
