"""Sub-pixel edges inside each string's band, traced along the whole string.

Steps 2 and 3 of the detector (``docs/method.md``):

2. **Bands.** Each edge hypothesis of :mod:`calharp.strings` is continued to the photo's border
   and drawn as a band ``band_px`` wide on either side (:func:`band_mask`); Devernay's sub-pixel
   edge points are computed only there (:func:`calharp.edges.band_points`), a few per cent of
   the pixels of a harp photo.
3. **Tracing.** Along each hypothesis, the points whose gradient crosses the band in the
   hypothesis' sense (its edge), and separately those of the opposite sense (the other edge of
   a thin string, which LSD may not have seen apart), are followed by a robust polynomial
   trend of their offset from the curve (:func:`trace_edge`): dust specks, JPEG
   stair-steps and noise points off the trend are left out, weak or blocked stretches are
   bridged, and the edge stops where its points stop: the photo's border, the harp's frame,
   an occluder (a gap longer than ``max_gap_px`` cuts the edge). Points go to the first edge
   that takes them, longest hypotheses first, so an edge seen by two hypotheses is traced once.

Coordinates: (0, 0) is the centre of the top-left pixel, x right, y down.
"""

from __future__ import annotations

import cv2
import numpy as np

from ._record import record
from ._stats import median, percentile, running_median
from .edges import BandPoints, edge_blur_px
from .lines import bin_medians
from .straightness import tls_fit
from .strings import EdgeCurve, _horner

__all__ = ["TraceParams", "TracedEdge", "band_mask", "edge_mask", "kinks", "sample_tiles",
           "strong_blur", "trace_edge", "trace_all"]


@record(frozen=True)
class TraceParams:
    """Parameters of edge tracing (photo pixels).

    Attributes
    ----------
    band_px : float or None
        Half-width of the band searched around a hypothesis; None: ``3 * work_px + 6``.
    bin_px : float
        Length of the bins along the curve in which the offsets' median is taken.
    trend_degree : int
        Degree of the polynomial fitted to the bins' medians: the edge's offset from its
        hypothesis.
    tol_px : float
        Smallest distance to the trend at which a point is left out.
    max_gap_px : float
        Longest stretch without points bridged inside one edge.
    min_length_px : float
        Shortest edge kept (sum of the point spacings).
    border_px : float
        Points closer to the photo's border are left out (the blur reaches past it).
    max_kink_deg : float
        A direction step of more than this (or 6 robust standard deviations of the line's own
        jitter) cuts the edge (:func:`kinks`).
    min_strength_frac : float
        Points weaker than this fraction of the strong points of their band (the 90th
        percentile of their gradient norm) are left out.
    min_edge_strength_frac : float
        Edges whose median gradient norm is below this fraction of the band's strongest points
        (95th percentile, either sense) are left out.
    """

    band_px: float | None = None
    bin_px: float = 16.0
    trend_degree: int = 3
    tol_px: float = 1.0
    max_gap_px: float = 250.0
    min_length_px: float = 200.0
    border_px: float = 5.0
    min_strength_frac: float = 0.2
    min_edge_strength_frac: float = 0.4
    max_kink_deg: float = 2.0


@record()
class TracedEdge:
    """One traced edge: its points in order along the string.

    Attributes
    ----------
    index : ndarray of int64
        Indices of its points in the :class:`~calharp.edges.BandPoints`.
    points, grad : ndarray of shape (N, 2)
        Their positions and gradients.
    curve : EdgeCurve
        The hypothesis it was traced along.
    sense : int
        +1 if its gradient points along the curve's ``normal``, -1 against.
    length_px : float
        Sum of the spacings of its points, gaps excluded.
    gaps_px : float
        Sum of the gaps bridged (stretches of more than ``bin_px`` without a point).
    """

    index: np.ndarray
    points: np.ndarray
    grad: np.ndarray
    curve: EdgeCurve
    sense: int
    length_px: float
    gaps_px: float


def band_half_width(work_px: float, params: TraceParams) -> float:
    """Half-width of the searched band: the hypothesis' uncertainty plus a thin string."""
    return params.band_px if params.band_px is not None else 3.0 * work_px + 6.0


def band_mask(curves: list[EdgeCurve], shape: tuple[int, int], half_width: float
              ) -> np.ndarray:
    """A uint8 mask (1 inside) of the bands around the curves continued to the border."""
    mask = np.zeros(shape, dtype=np.uint8)
    # each band filled as one polygon between the curve's two parallels (a thick polyline
    # costs several times more); a string's curvature radius is far larger than the band
    reach = half_width + 1.0
    for c in curves:
        lo, hi = c.extent_in(shape)
        s = np.arange(lo - half_width, hi + half_width + 8.0, 8.0)
        p = c.points(s)
        tangent = _gradient_rows(p)
        tangent /= np.maximum(np.hypot(tangent[:, 0], tangent[:, 1]), 1e-12)[:, None]
        off = reach * np.column_stack([-tangent[:, 1], tangent[:, 0]])
        poly = np.concatenate([p + off, (p - off)[::-1]])
        cv2.fillPoly(mask, [np.rint(poly * 16).astype(np.int32).reshape(-1, 1, 2)], 1,
                     lineType=cv2.LINE_8, shift=4)
    return mask


def _gradient_rows(p: np.ndarray) -> np.ndarray:
    """``np.gradient(p, axis=0)`` (unit spacing, first-order ends) of 2 or more rows, without
    its generality: the same values."""
    out = np.empty_like(p)
    out[1:-1] = (p[2:] - p[:-2]) / 2.0
    out[0] = p[1] - p[0]
    out[-1] = p[-1] - p[-2]
    return out


def sample_tiles(mask: np.ndarray, *, tile: int = 64, every: int = 8) -> np.ndarray:
    """The mask kept in one tile of ``tile`` px out of ``every``, spread over the frame.

    A tile (ty, tx) is kept when ``(7 ty + 3 tx) % every == 0``: every string, whatever its
    angle, crosses kept tiles all along its length.
    """
    h, w = mask.shape
    ty = np.arange(-(-h // tile))[:, None]
    tx = np.arange(-(-w // tile))[None, :]
    keep = ((7 * ty + 3 * tx) % every == 0).astype(np.uint8)
    keep = np.repeat(np.repeat(keep, tile, axis=0), tile, axis=1)[:h, :w]
    return cv2.bitwise_and(np.ascontiguousarray(mask, dtype=np.uint8), keep)


def strong_blur(profile_sigma: np.ndarray, strength: np.ndarray, sigma: float
                ) -> float | None:
    """Edge blur (pre-filter removed) from the profile sigma of the strongest points.

    The points above half of the 95th percentile of the strength are edge points (noise maxima
    are weak); None with fewer than 50 of them.
    """
    if len(strength) == 0:
        return None
    strong = strength >= 0.5 * percentile(strength, 95)
    return edge_blur_px(profile_sigma[strong], sigma, min_points=50)


def edge_mask(edges: list[TracedEdge], shape: tuple[int, int], half_width: float
              ) -> np.ndarray:
    """A uint8 mask (1 inside) of thin bands along traced edges (for a second, finer pass)."""
    mask = np.zeros(shape, dtype=np.uint8)
    thick = max(1, int(np.ceil(2 * half_width + 1)))
    for e in edges:
        p = e.points[:: max(1, len(e.points) // 400)]
        pts = np.rint(p * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(mask, [pts], False, 1, thickness=thick, lineType=cv2.LINE_8, shift=4)
    return mask


def trace_edge(s: np.ndarray, d: np.ndarray, params: TraceParams
               ) -> list[np.ndarray]:
    """Follow one edge through candidate points given in a curve's frame.

    Parameters
    ----------
    s, d : ndarray of shape (N,)
        Abscissa along the curve and signed offset from it of the candidate points (all of one
        gradient sense).
    params : TraceParams

    Returns
    -------
    list of ndarray of int64
        For each stretch of the edge (cut at gaps longer than ``max_gap_px``), the indices of
        its points ordered by ``s``; stretches shorter than ``min_length_px`` are left out.

    Notes
    -----
    The offsets' median in bins of ``bin_px`` along the curve, fitted by a polynomial of
    degree ``trend_degree`` (weighted by the bins' counts), is the edge's trend; points farther
    from it than ``max(tol_px, 3 x`` the robust spread of the distances) are dropped, and the
    trend is computed again from the kept points (up to four times). A bin counts when it
    holds at least a quarter of a bin's worth of points, so isolated noise points do not make
    a trend.

    Examples
    --------
    A straight edge at offset 2 with a dust speck pulling 20 points 4 px aside:

    >>> import numpy as np
    >>> s = np.arange(600.0)
    >>> d = np.full(600, 2.0)
    >>> d[300:320] += 4.0
    >>> run, = trace_edge(s, d, TraceParams())
    >>> len(run), bool(np.all((run < 300) | (run >= 320)))
    (580, True)
    """
    n = len(s)
    if n < 2:
        return []
    order = np.argsort(s, kind="stable")
    s, d = s[order], d[order]
    b = params.bin_px
    keep = np.ones(n, dtype=bool)
    for _ in range(5):
        ss, dd = s[keep], d[keep]
        if len(ss) < 4:
            return []
        bins = np.floor((ss - ss[0]) / b).astype(np.int64)
        nb = int(bins[-1]) + 1
        cnt = np.bincount(bins, minlength=nb)
        occupied = np.flatnonzero(cnt >= max(2, 0.25 * b))
        if len(occupied) == 0:
            return []
        med = bin_medians(bins, dd, nb, lower=True)[occupied]
        cen = ss[0] + (occupied + 0.5) * b
        # a string edge is a smooth curve close to its hypothesis: its offset from it is a
        # low-degree polynomial, which a kink (the edge running into the harp's frame or the
        # dark ring of vignetting) does not follow
        deg = int(min(params.trend_degree, max(0, len(med) // 4)))
        half_span = max(0.5 * (cen[-1] - cen[0]), 1.0)
        mid = 0.5 * (cen[-1] + cen[0])
        coef = _wpolyfit((cen - mid) / half_span, med, deg, cnt[occupied].astype(np.float64))
        trend = _horner(coef, (np.clip(s, cen[0], cen[-1]) - mid) / half_span)
        r = d - trend
        inside = (s >= cen[0] - b) & (s <= cen[-1] + b)
        ki = keep & inside
        spread = 1.4826 * _percentile(np.abs(r[ki]), 50) if ki.any() else 0.0
        new = inside & (np.abs(r) <= max(params.tol_px, 3.0 * spread))
        if np.array_equal(new, keep):
            break
        keep = new
    idx = np.flatnonzero(keep)
    if len(idx) < 2:
        return []
    cut = np.flatnonzero(np.diff(s[idx]) > params.max_gap_px) + 1
    out = []
    for run in np.split(idx, cut):
        # an edge ends where its points stop being dense: trim isolated points at both ends
        sr = s[run]
        dense = (np.searchsorted(sr, sr + 0.5 * b, side="right")
                 - np.searchsorted(sr, sr - 0.5 * b)) >= 0.3 * b
        if not dense.any():
            continue
        first = int(np.argmax(dense))
        last = len(run) - int(np.argmax(dense[::-1]))
        run = run[first:last]
        if len(run) < 2:
            continue
        cuts = np.searchsorted(s[run], kinks(s[run], d[run], bin_px=b,
                                             max_kink_deg=params.max_kink_deg))
        for piece in np.split(run, cuts):
            if len(piece) > 1 and float(np.hypot(np.diff(s[piece]), np.diff(d[piece])).sum()
                                        ) >= params.min_length_px:
                out.append(order[piece])
    return out


def kinks(s: np.ndarray, d: np.ndarray, *, bin_px: float = 16.0, window_bins: int = 5,
          max_kink_deg: float = 2.0) -> np.ndarray:
    """Abscissae where an edge's direction steps by more than ``max_kink_deg``.

    Parameters
    ----------
    s, d : ndarray of shape (N,)
        Abscissa (increasing) and offset of the edge's points in a curve's frame.
    bin_px : float, optional
        The offsets' median is taken in bins of this length.
    window_bins : int, optional
        The slopes compared on either side of a bin are taken over this many bins.
    max_kink_deg : float, optional
        Smallest step cut.

    Returns
    -------
    ndarray
        The abscissae at which to cut, at most one per run of over-threshold steps.

    Notes
    -----
    The slope of the bins' medians over ``window_bins`` bins after each bin is compared with
    the slope over as many bins before it; the smooth part of this turn (the curvature left by
    the hypothesis) is removed by a running median over 8 windows, so only steps remain: where
    a string edge runs into the harp's frame or into another edge at a shallow angle. The
    medians of 16 px bins do not see JPEG's stair-steps of 8 px, and the threshold is at least
    6 robust standard deviations of the turn itself, so that noisy edges are not cut.

    Examples
    --------
    >>> import numpy as np
    >>> s = np.arange(800.0)
    >>> d = np.where(s < 400, 0.0, 0.1 * (s - 400))
    >>> [round(float(c)) for c in kinks(s, d)]
    [408]
    """
    w = int(window_bins)
    bins = np.floor((s - s[0]) / bin_px).astype(np.int64)
    nb = int(bins[-1]) + 1 if len(bins) else 0
    if nb < 4 * w:
        return np.zeros(0)
    cnt = np.bincount(bins, minlength=nb)
    occ = np.flatnonzero(cnt >= 2)
    if len(occ) < 4 * w:
        return np.zeros(0)
    med = bin_medians(bins, d, nb, lower=True)[occ]
    cen = s[0] + (occ + 0.5) * bin_px
    i = np.arange(w, len(occ) - w)
    before = np.arctan2(med[i] - med[i - w], cen[i] - cen[i - w])
    after = np.arctan2(med[i + w] - med[i], cen[i + w] - cen[i])
    turn = after - before
    trend = running_median(turn, min(len(turn), 8 * w + 1))
    step = np.abs(turn - trend)
    noise = 1.4826 * float(median(step))
    bad = step > max(np.radians(max_kink_deg), 6.0 * noise)
    if not np.any(bad):
        return np.zeros(0)
    m = np.concatenate([[False], bad, [False]]).astype(np.int8)
    dm = np.diff(m)
    starts, ends = np.flatnonzero(dm == 1), np.flatnonzero(dm == -1)
    return np.array([cen[i[a + int(np.argmax(step[a:b]))]] for a, b in zip(starts, ends,
                                                                              strict=True)])


def _strongest_per_scanline(idx: np.ndarray, xy: np.ndarray, grad: np.ndarray,
                            strength: np.ndarray) -> np.ndarray:
    """Of the points ``idx``, the strongest on each scan line (pixel row or column) of the band.

    Devernay's non-maximum suppression compares along x where ``|gx| >= |gy|`` and along y
    elsewhere; such a row (column) crosses an edge within 45 degrees of the vertical
    (horizontal) once in the band. On a broad, noisy edge several maxima share a scan line:
    the edge is the strongest one.
    """
    g = grad.take(idx, axis=0)
    horiz = np.abs(g[:, 0]) >= np.abs(g[:, 1])
    line = np.rint(np.where(horiz, xy[:, 1].take(idx), xy[:, 0].take(idx))).astype(np.int64)
    key = line * 2 + horiz
    st = strength[idx]
    # one sort by scan line then strength, strongest first: the key scaled by a power of two
    # above twice the strengths, so that the combined float is exact (as a lexsort would be)
    scale = 2.0 ** np.ceil(np.log2(2.0 * max(float(st.max(initial=0.0)), 1.0)))
    order = np.argsort(key * scale - st, kind="stable")
    ks = key[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = ks[1:] != ks[:-1]
    return np.sort(idx[order[first]])


def _wpolyfit(x: np.ndarray, y: np.ndarray, deg: int, w2: np.ndarray) -> np.ndarray:
    """Polynomial (``np.polyval`` order) of degree ``deg`` fitted to (x, y) with weights ``w2``
    on the squared residuals, x in [-1, 1]: normal equations, a (deg+1)-square solve."""
    v = np.vander(x, deg + 1)
    vw = v * w2[:, None]
    try:
        return np.linalg.solve(vw.T @ v, vw.T @ y)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(v * np.sqrt(w2)[:, None], y * np.sqrt(w2), rcond=None)[0]


def _percentile(values: np.ndarray, q: float) -> float:
    """``np.percentile(values, q)`` (linear interpolation), by partial sorting."""
    n = len(values)
    if n == 0:
        return 0.0
    pos = q / 100.0 * (n - 1)
    k = int(np.floor(pos))
    if k + 1 >= n:
        return float(np.max(values))
    part = np.partition(values, [k, k + 1])
    return float(part[k] + (pos - k) * (part[k + 1] - part[k]))


def trace_all(pts: BandPoints, curves: list[EdgeCurve], shape: tuple[int, int],
              work_px: float, params: TraceParams | None = None) -> list[TracedEdge]:
    """Trace the edges of all hypotheses through the band points.

    Parameters
    ----------
    pts : BandPoints
        Sub-pixel points of the bands.
    curves : list of EdgeCurve
        Edge hypotheses, longest first.
    shape : (height, width)
        Size of the photo.
    work_px : float
        Photo pixels per pixel of the hypotheses' working scale.
    params : TraceParams, optional

    Returns
    -------
    list of TracedEdge
        In the order found (longest hypotheses first, their own edge before the opposite one).
    """
    params = params or TraceParams()
    h, w = shape
    xy, grad, strength = pts.xy, pts.grad, pts.strength
    bd = params.border_px
    free = ((xy[:, 0] >= bd) & (xy[:, 1] >= bd) & (xy[:, 0] <= w - 1 - bd)
            & (xy[:, 1] <= h - 1 - bd))
    half = band_half_width(work_px, params)
    gnorm = np.maximum(np.hypot(grad[:, 0], grad[:, 1]), 1e-12)
    cells = _Cells(xy, shape)
    out: list[TracedEdge] = []
    meds: list[float] = []       # each traced edge's median offset from its own hypothesis
    chords: list[tuple[float, ...]] = []
    dirs: list[np.ndarray] = []  # each traced edge's direction, -sense * its curve's axis
    cos45 = float(np.cos(np.radians(45.0)))
    for curve in curves:
        lo, hi = curve.extent_in(shape)
        cand = cells.near(curve, lo - half, hi + half, half)
        if len(cand) == 0:
            continue
        # (2-D arrays gathered with take: numpy's fancy indexing of rows is several times
        # slower)
        s, d = curve.frame(xy.take(cand, axis=0))
        near = (np.abs(d) <= half) & (s >= lo - half) & (s <= hi + half)
        cand, s, d = cand[near], s[near], d[near]
        if len(cand) == 0:
            continue
        xc, gc = xy.take(cand, axis=0), grad.take(cand, axis=0)
        cos = (gc @ curve.normal) / gnorm[cand]
        st = strength[cand]
        # the band's strong edges, either sense: a weak structure beside them (inside a broad
        # string, a shadow) is no edge of its own
        band_strong = _percentile(st, 95)
        # LSD orients a segment with the gradient on its left as seen on screen (y down):
        # along -normal. The hypothesis' own edge first, then the opposite one
        for sense in (-1, 1):
            same = np.flatnonzero(cos * sense >= cos45)
            if len(same) < 2:
                continue
            # relative threshold: a fraction of the strength of this band's edge (uneven
            # light, JPEG's smoothed noise), taken before any point of it was claimed
            strong = _percentile(st[same], 90)
            sel = same[free[cand[same]] & (st[same] >= params.min_strength_frac * strong)]
            if len(sel) < 2:
                continue
            ci = _strongest_per_scanline(sel, xc, gc, st)
            ss, dd = s[ci], d[ci]
            s_same, d_same = s[same], d[same]
            for run in trace_edge(ss, dd, params):
                idx = cand[ci[run]]
                if median(strength[idx]) < params.min_edge_strength_frac * band_strong:
                    continue
                free[idx] = False
                # the edge also owns the weaker maxima beside it (noise, double maxima of a
                # broad edge): no other hypothesis may trace them as a second edge
                sr, dr = ss[run], dd[run]
                within = (s_same >= sr[0]) & (s_same <= sr[-1])
                beside = np.abs(d_same - np.interp(s_same, sr, dr)) <= 2.0 * params.tol_px + 1
                free[cand[same[within & beside]]] = False
                new = _edge(idx, xy, grad, curve, sense, params)
                host = _same_edge(out, meds, chords, dirs, new)
                if host is None:
                    out.append(new)
                    meds.append(float(median(dr)))
                    chords.append(_chord(new.points))
                    dirs.append(-new.sense * new.curve.axis)
                else:
                    # another stretch of an edge already traced (from another hypothesis)
                    old = out[host]
                    both = np.concatenate([old.index, idx])
                    sb, db = old.curve.frame(xy.take(both, axis=0))
                    order = np.argsort(sb, kind="stable")
                    out[host] = _edge(both[order], xy, grad, old.curve, old.sense, params)
                    meds[host] = float(median(db))
                    chords[host] = _chord(out[host].points)
    return out


def _edge(idx: np.ndarray, xy: np.ndarray, grad: np.ndarray, curve: EdgeCurve, sense: int,
          params: TraceParams) -> TracedEdge:
    p = xy.take(idx, axis=0)
    steps = np.hypot(*np.diff(p, axis=0).T)
    gaps = steps > params.bin_px
    return TracedEdge(index=idx, points=p, grad=grad.take(idx, axis=0), curve=curve, sense=sense,
                      length_px=float(steps[~gaps].sum()), gaps_px=float(steps[gaps].sum()))


def _same_edge(edges: list[TracedEdge], meds: list[float], chords: list[tuple[float, ...]],
               dirs: list[np.ndarray], new: TracedEdge, tol_px: float = 1.5) -> int | None:
    """Index of an already traced edge that ``new`` continues (same edge, another stretch).

    ``meds`` holds each edge's median offset from its own hypothesis, ``chords`` its
    :func:`_chord`, ``dirs`` its direction (``-sense * curve.axis``).
    """
    if not edges:
        return None
    dn = -new.sense * new.curve.axis
    # (np.linspace(0, n - 1, 5).astype(int): k (n - 1) / 4 is exact, truncated)
    probe = new.points[[k * (len(new.points) - 1) // 4 for k in range(5)]]
    # a first look at all the edges at once, on their chords: the new edge's probe points must
    # come within 20 px of an edge's hypothesis (offset by its median), which lies within the
    # edge's sagitta of its chord over its extent and departs from it by less than 0.6 px per
    # px beyond (a string's curve never turns more)
    ch = np.array(chords)
    dirs_ = np.array(dirs)
    rel = probe[None, :, :] - ch[:, None, 0:2]
    along = rel[..., 0] * ch[:, None, 2] + rel[..., 1] * ch[:, None, 3]
    across = np.abs(rel[..., 1] * ch[:, None, 2] - rel[..., 0] * ch[:, None, 3])
    beyond = np.maximum(0.0, np.maximum(along - ch[:, None, 5], ch[:, None, 4] - along))
    reach = 25.0 + 2.0 * ch[:, None, 6] + np.abs(np.asarray(meds))[:, None] + 0.6 * beyond
    maybe = (dirs_ @ dn >= 0.95) & np.any(across <= reach, axis=1)
    for k in np.flatnonzero(maybe).tolist():
        e = edges[k]
        # is the new edge anywhere near this one's hypothesis?
        if np.min(np.abs(e.curve.frame(probe)[1] - meds[k])) > 20.0:
            continue
        se, de = e.curve.frame(e.points[:: max(1, len(e.points) // 200)])
        sn, dnn = e.curve.frame(new.points[:: max(1, len(new.points) // 200)])
        if len(se) < 2 or np.ptp(se) <= 0:
            continue
        # the edge's own trend (its hypothesis may be another edge's, off by a px or two)
        mid, half = 0.5 * (se.max() + se.min()), max(0.5 * np.ptp(se), 1.0)
        trend = np.polyfit((se - mid) / half, de, min(3, len(se) // 20))
        sc = (np.clip(sn, se.min(), se.max()) - mid) / half
        # all along (90%): a piece cut off at a kink, which meets the edge at a shallow
        # angle, is not merged back
        if percentile(np.abs(dnn - np.polyval(trend, sc)), 90) <= tol_px:
            return k
    return None


def _chord(points: np.ndarray) -> tuple[float, ...]:
    """(cx, cy, dx, dy, s_min, s_max, sagitta) of an edge's TLS chord, from 100 of its points."""
    q = points[:: max(1, len(points) // 100)]
    f = tls_fit(q)
    s = (q - f.centroid) @ f.direction
    return (float(f.centroid[0]), float(f.centroid[1]), float(f.direction[0]),
            float(f.direction[1]), float(s.min()), float(s.max()), f.max_px)


class _Cells:
    """Points bucketed in square cells, to find those near a curve without scanning all."""

    def __init__(self, xy: np.ndarray, shape: tuple[int, int], cell: int = 32) -> None:
        self.cell = cell
        self.nx = -(-shape[1] // cell) + 2
        self.ny = -(-shape[0] // cell) + 2
        cx = np.clip((xy[:, 0] // cell).astype(np.int64) + 1, 0, self.nx - 1)
        cy = np.clip((xy[:, 1] // cell).astype(np.int64) + 1, 0, self.ny - 1)
        key = cy * self.nx + cx
        self.order = np.argsort(key, kind="stable")
        self.starts = np.searchsorted(key[self.order], np.arange(self.nx * self.ny + 1))

    def near(self, curve: EdgeCurve, lo: float, hi: float, half: float) -> np.ndarray:
        """Indices of the points in the cells within ``half`` of the curve over [lo, hi]."""
        c = self.cell
        s = np.arange(lo, hi + c / 2, c / 2)
        # the curve drawn on the grid of cells (cell (0, 0) covers photo px [-c, 0)), thick
        # enough to hold every cell that a point within ``half`` of it may lie in
        p = curve.points(s) / c + 1.0
        grid = np.zeros((self.ny, self.nx), dtype=np.uint8)
        thick = int(np.ceil(2.0 * half / c)) + 3
        cv2.polylines(grid, [np.rint((p - 0.5) * 16).astype(np.int32).reshape(-1, 1, 2)],
                      False, 1, thickness=thick, lineType=cv2.LINE_8, shift=4)
        keys = np.flatnonzero(grid)
        a, b = self.starts[keys], self.starts[keys + 1]
        if len(a) == 0:
            return np.zeros(0, dtype=np.int64)
        lens = b - a
        tot = int(lens.sum())
        if tot == 0:
            return np.zeros(0, dtype=np.int64)
        rep = np.repeat(a - np.concatenate([[0], np.cumsum(lens)[:-1]]), lens)
        return np.sort(self.order[np.arange(tot) + rep])
