"""From traced edges to measured lines: rejection, pairing into strings, numbering, polarity.

The edges come whole from :mod:`calharp.trace` (step 3 of the detector). Here:

1. **Rejection.** Edges shorter than ``min_length_px``, bending more than ``max_sagitta_ratio``
   of their length (rings, circles) or rough (RMS residual of the means of runs of 10 points
   to a degree-5 polynomial above ``max_roughness_px``: texture, text) are dropped.
2. **Pairing.** The two edges of a string run side by side with opposite gradients: for a dark
   string the gradients point away from each other, for a bright one towards each other. Each
   edge takes as partner the nearest such edge, within ``max_string_width_px`` (default 3% of
   the diagonal, at least 20 px), near-parallel over at least half of its samples. With
   ``string_polarity='auto'`` (default) both readings are tried: the one that makes clearly
   more pairs (twice as many) wins, else the one with the narrower pairs: strings are narrower
   than the gaps between them, dark on a bright sheet or bright on a dark one alike. With
   ``pairs='auto'`` (default), once two or more strings are found the unpaired edges are
   dropped as clutter (frame, vignetting ring, shadows); ``'require'`` always drops them,
   ``'keep'`` never does.
3. **Numbering** across the frame (left to right for near-vertical strings, top to bottom for
   near-horizontal ones: along the strings' common normal :func:`string_normal`) and
   **polarity**: which side of its string an edge lies on, +1 on the side that normal points
   to (the right edge of a string closer to vertical, the lower edge of one closer to
   horizontal), -1 on the other, for dark and bright strings alike (``docs/schema-measure.md``).
"""

from __future__ import annotations

import numpy as np

from ._record import record
from ._stats import median
from .straightness import tls_fit

__all__ = ["PIXEL_BLUR_PX", "LineParams", "RawLine", "accept_line", "build_lines",
           "min_length_for",
           "number_strings", "pair_lines", "string_normal", "width_profile", "width_variation"]

POLARITIES = ("auto", "dark", "bright")
#: The blur (Gaussian sigma, px) that sampling alone gives an ideal step: the standard deviation
#: of a pixel's own area, 1 / sqrt(12). No edge of a photo is sharper; a smaller measured blur
#: is the measurement's bias (a thin string's other edge within the pre-filter's reach narrows
#: the profile: 2-3 px strings read 0.0-0.2 px), so thresholds that scale with the blur use at
#: least this.
PIXEL_BLUR_PX = float(1.0 / np.sqrt(12.0))
PAIRS = ("auto", "require", "keep")


@record(frozen=True)
class LineParams:
    """Parameters of edge tracing and line building; meant for harp photos of any size.

    Attributes
    ----------
    border_px : float
        Edge points closer to the photo's border are dropped (the blur reaches past it).
    max_gap_px : float
        Longest stretch without edge points bridged inside one line.
    min_length_px : float
        Shortest line kept, px of edge; at most ``min_length_frac`` of the photo's smaller
        side (:func:`min_length_for`).
    min_length_frac : float
        On small photos the shortest line kept is this fraction of the smaller side: a
        string in the corner of a 384 x 240 photo (the bundled harp reduced 5 times) is 113
        px long, where it was 566 px of 1920 x 1200.
    max_sagitta_ratio : float
        Lines bending more than this fraction of their length are dropped.
    max_roughness_px : float
        Lines whose RMS residual (means of runs of 10 points) to a degree-5 polynomial
        exceeds this are dropped.
    pairs : {'auto', 'require', 'keep'}
        What becomes of edges paired with no other.
    string_polarity : {'auto', 'dark', 'bright'}
        Strings darker or brighter than the sheet; 'auto' reads it from the photo.
    max_string_width_px : float or None
        Widest string; None: 3% of the diagonal, at least 20 px.
    max_width_variation : float
        A string whose width (the distance between its two edges, in bins of 64 px, less its
        linear trend) varies by more than this many edge blurs (RMS) is left out
        (:func:`width_variation`): the two sides of a straight string stay a fixed distance
        apart, so one of the two edges follows something else over much of its length (the
        string's shadow, the vignetting's fall-off), or the string itself is not straight.
        The blur counted is at least :data:`PIXEL_BLUR_PX`, what sampling alone gives.
    refuse_steps : bool
        Unpaired edges whose two far sides differ (:func:`step_reason`: a frame, a shadow,
        the sheet's border) are refused as lines, whatever ``pairs`` says (default True).
    """

    border_px: float = 5.0
    max_gap_px: float = 250.0
    min_length_px: float = 200.0
    min_length_frac: float = 1.0 / 3.0
    max_sagitta_ratio: float = 0.15
    max_roughness_px: float = 1.0
    pairs: str = "auto"
    string_polarity: str = "auto"
    max_string_width_px: float | None = None
    max_width_variation: float = 1.5
    refuse_steps: bool = True

    def __post_init__(self) -> None:
        if self.pairs not in PAIRS:
            raise ValueError(f"pairs should be one of {PAIRS}, got {self.pairs!r}")
        if self.string_polarity not in POLARITIES:
            raise ValueError(
                f"string_polarity should be one of {POLARITIES}, got {self.string_polarity!r}")
        if not self.min_length_px > 0:
            raise ValueError(f"min_length_px should be > 0, got {self.min_length_px}")
        if not self.max_gap_px >= 0:
            raise ValueError(f"max_gap_px should be >= 0, got {self.max_gap_px}")


@record()
class RawLine:
    """One line: its edge points in order, and what is known of it before smoothing.

    Attributes
    ----------
    points, grad : ndarray of shape (N, 2)
        Ordered edge points and the gradient at each.
    direction : ndarray of shape (2,)
        Mean oriented direction, LSD's convention (the gradient on the left as seen on screen).
    length_px : float
        Sum of the point spacings, gaps excluded.
    string : int or None
        String index once paired.
    polarity : int
        +1 / -1 once numbered: the side of its string the edge lies on (:func:`build_lines`).
    gaps_px : float
        Sum of the gaps bridged.
    blur_px : float or None
        Edge blur (Gaussian sigma, px) measured on its points.
    width : tuple of two ndarrays or None
        The string's binned :func:`width_profile`, once paired and checked.
    """

    points: np.ndarray
    grad: np.ndarray
    direction: np.ndarray
    length_px: float
    string: int | None = None
    polarity: int = 0
    gaps_px: float = 0.0
    blur_px: float | None = None
    width: tuple[np.ndarray, np.ndarray] | None = None


def min_length_for(params: LineParams, shape: tuple[int, int]) -> float:
    """The shortest line kept on a photo of this shape (height, width), px:
    ``min(min_length_px, min_length_frac * smaller side)``."""
    return float(min(params.min_length_px, params.min_length_frac * min(shape)))


def accept_line(pts: np.ndarray, length: float, params: LineParams) -> bool:
    """Whether ordered edge points make a string edge: long, monotonic, gently bent, smooth."""
    if length < params.min_length_px or len(pts) < 10:
        return False
    fit = tls_fit(pts)
    s = fit.coordinates(pts)[0]
    ds = np.diff(s)
    step = np.sign(median(ds))
    if np.count_nonzero(ds * step < -0.5) / len(ds) > 0.02:  # (np.mean of the bools)
        return False  # folds back on itself
    span = float(np.ptp(s))
    if fit.peak_to_peak_px > params.max_sagitta_ratio * span:
        return False
    # roughness: residual to a smooth curve of the line's own axis, on the means of runs of
    # 10 points (the detection noise of a low-SNR photo averages out there; dust, text and
    # texture do not), at most 400 of them
    k = max(10, len(pts) // 400)
    m = len(pts) // k
    if m < 12:
        return True
    sn = ((s[: m * k].reshape(m, k).mean(1)) - s.mean()) / max(span / 2, 1e-9)
    r = fit.residuals_px[: m * k].reshape(m, k).mean(1)
    deg = min(5, len(sn) // 10)
    rough = r - _chebyshev_fit(sn, r, deg)
    return float(np.sqrt(np.mean(rough**2))) <= params.max_roughness_px


def _chebyshev_fit(x: np.ndarray, y: np.ndarray, deg: int) -> np.ndarray:
    """The least-squares Chebyshev series of degree `deg` through (x, y), at x.

    NumPy's ``chebval(x, chebfit(x, y, deg))`` step for step (the same values to the last
    bit), without the import of numpy.polynomial (30 ms of a fresh process).
    """
    x = np.asarray(x) + 0.0
    y = np.asarray(y) + 0.0
    v = np.empty((deg + 1,) + x.shape, dtype=x.dtype)
    v[0] = x * 0 + 1
    if deg > 0:
        x2 = 2 * x
        v[1] = x
        for i in range(2, deg + 1):
            v[i] = v[i - 1] * x2 - v[i - 2]
    lhs = np.moveaxis(v, 0, -1).T
    scl = np.sqrt(np.square(lhs).sum(1))
    scl[scl == 0] = 1
    c = np.linalg.lstsq(lhs.T / scl, y.T, len(x) * np.finfo(x.dtype).eps)[0]
    c = (c.T / scl).T
    if len(c) == 1:
        c0, c1 = c[0], 0
    elif len(c) == 2:
        c0, c1 = c[0], c[1]
    else:
        x2 = 2 * x
        c0, c1 = c[-2], c[-1]
        for i in range(3, len(c) + 1):
            c0, c1 = c[-i] - c1, c0 + c1 * x2
    return c0 + c1 * x


def _by_axis(p: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """``p`` sorted along the axis of its longer extent, for :func:`_nearest`: that axis, the
    order and the sorted coordinates."""
    ax = int(np.ptp(p[:, 1]) > np.ptp(p[:, 0])) if len(p) else 0
    order = np.argsort(p[:, ax], kind="stable")
    return ax, order, p[order, ax]


def _nearest(q: np.ndarray, p: np.ndarray, bound: float,
             by_axis: tuple[int, np.ndarray, np.ndarray] | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
    """For each point of ``q``, the distance to its nearest point of ``p`` and that point's
    index; distance inf (and index ``len(p)``) where none is closer than ``bound``.

    By brute force over the points of ``p`` within ``bound`` of each point of ``q`` along the
    axis of ``p``'s longer extent (:func:`_by_axis`, given when ``p`` is searched again): a
    few dozen samples against at most 2000 points along a line (a k-d tree's import costs
    more than every search of a photo). The same distances and indices as over all of ``p``
    (of equally near points, the first).
    """
    n = len(p)
    if n == 0:
        return np.full(len(q), np.inf), np.full(len(q), 0)
    ax, order, keys = by_axis if by_axis is not None else _by_axis(p)
    # a point nearer than the bound is nearer than it along the axis (a margin for the
    # rounding of the window's ends: its points are then tested whole)
    reach = bound * (1.0 + 1e-9) + 1e-9
    lo = np.searchsorted(keys, q[:, ax] - reach, side="left")
    hi = np.searchsorted(keys, q[:, ax] + reach, side="right")
    w = int(np.max(hi - lo, initial=0))
    if w == 0:
        return np.full(len(q), np.inf), np.full(len(q), n)
    at = lo[:, None] + np.arange(w)
    inside = at < hi[:, None]
    idx = order[np.minimum(at, n - 1)]
    dx = q[:, 0:1] - p[idx, 0]
    dy = q[:, 1:2] - p[idx, 1]
    d2 = dx * dx + dy * dy
    d2[~inside] = np.inf
    least = np.min(d2, axis=1)
    nn = np.min(np.where(inside & (d2 == least[:, None]), idx, n), axis=1)
    dist = np.sqrt(least)
    far = ~(dist < bound)
    return np.where(far, np.inf, dist), np.where(far, n, nn)


def _partners(lines: list[RawLine], wmax: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """For each line, its nearest partner (index, -1 if none) and the median distance to it,
    read as a dark string and as a bright one."""
    n = len(lines)
    best = {"dark": np.full(n, -1), "bright": np.full(n, -1)}
    width = {"dark": np.full(n, np.inf), "bright": np.full(n, np.inf)}
    samples = []
    for ln in lines:
        step = max(1, len(ln.points) // 40)
        samples.append((ln.points[::step], ln.grad[::step]))
    # the lines that may come within reach of each other: all the samples' distances to a
    # line's chord at once. A point within wmax of one of the line's samples is within wmax
    # plus the line's sagitta of its chord, and one of its own line's samples is within that
    # plus the sample spacing: a conservative first look before the trees
    counts = np.array([len(s[0]) for s in samples])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    every = np.concatenate([s[0] for s in samples])
    spacing = np.array([float(np.max(np.hypot(*np.diff(s[0], axis=0).T), initial=0.0))
                        for s in samples])
    dirs = np.array([ln.direction for ln in lines], dtype=np.float64)
    subs: dict[int, np.ndarray] = {}
    sorted_subs: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}
    for i, ln in enumerate(lines):
        sp, sg = samples[i]
        chord = tls_fit(sp) if len(sp) >= 2 else None
        if chord is None:
            continue
        off = np.abs((every - chord.centroid) @ chord.normal)
        closest = np.minimum.reduceat(off, starts)
        near = (dirs @ ln.direction <= -0.8) & (closest <= wmax + chord.max_px + spacing)
        near[i] = False
        for j in np.flatnonzero(near).tolist():
            if j not in subs:
                pj = lines[j].points
                subs[j] = np.ascontiguousarray(pj[:: max(1, len(pj) // 2000)], dtype=np.float64)
                sorted_subs[j] = _by_axis(subs[j])
            dist, nn = _nearest(sp, subs[j], wmax, sorted_subs[j])
            ok = np.isfinite(dist)
            if np.count_nonzero(ok) / len(ok) < 0.5:  # (np.mean of the bools)
                continue
            vec = subs[j][nn[ok]] - sp[ok]
            # dark string: the gradient of this edge points away from the other edge
            side = np.einsum("ij,ij->i", vec, sg[ok])
            w = float(median(dist[ok]))
            for kind, good in (("dark", side < 0), ("bright", side > 0)):
                if np.count_nonzero(good) / len(good) >= 0.9 and w < width[kind][i]:
                    width[kind][i], best[kind][i] = w, j
    return {k: (best[k], width[k]) for k in best}


def pair_lines(lines: list[RawLine], params: LineParams, diag: float) -> str:
    """Group lines into strings (sets ``string``; None for unpaired lines).

    Parameters
    ----------
    lines : list of RawLine
    params : LineParams
    diag : float
        The photo's diagonal, px.

    Returns
    -------
    str
        The polarity used, 'dark' or 'bright' ('dark' when nothing pairs).
    """
    n = len(lines)
    for ln in lines:
        ln.string = None
    if n < 2:
        return "dark" if params.string_polarity == "auto" else params.string_polarity
    wmax = params.max_string_width_px or max(20.0, 0.03 * diag)  # string_reach_px
    cand = _partners(lines, wmax)
    if params.string_polarity == "auto":
        def score(kind: str) -> tuple[int, float]:
            b, w = cand[kind]
            mutual = [i for i in range(n) if b[i] >= 0 and b[b[i]] == i]
            return len(mutual) // 2, float(median(w[mutual])) if mutual else np.inf
        nd, wd = score("dark")
        nb, wb = score("bright")
        # the reading that pairs clearly more wins; between similar ones, the narrower
        if nd >= 2 * nb or nb >= 2 * nd:
            kind = "dark" if nd >= nb else "bright"
        else:
            kind = "dark" if wd <= wb else "bright"
    else:
        kind = params.string_polarity
    best = cand[kind][0]
    root = np.arange(n)

    def find(a: int) -> int:
        while root[a] != a:
            root[a] = root[root[a]]
            a = root[a]
        return a

    paired = np.zeros(n, dtype=bool)
    for i in range(n):
        j = int(best[i])
        if j >= 0 and best[j] == i:
            root[find(i)] = find(j)
            paired[i] = paired[j] = True
    roots: dict[int, int] = {}
    for i in range(n):
        if paired[i]:
            lines[i].string = roots.setdefault(find(i), len(roots))
    return kind


def width_profile(a: np.ndarray, b: np.ndarray, bin_px: float = 64.0
                  ) -> tuple[np.ndarray, np.ndarray] | None:
    """A string's width in bins along it, from its two edges' points.

    Parameters
    ----------
    a, b : ndarray of shape (N, 2)
        The points of the two edges.
    bin_px : float
        Length of the bins along the string in which each edge's offset is a median (so that
        detection noise does not pass for a width that varies).

    Returns
    -------
    (starts, width) or None
        The abscissae of the bins' starts along the first edge's TLS line and the distance
        between the edges' medians there, for the bins where both edges have points; None
        when the edges overlap by no more than a bin.
    """
    fa = tls_fit(a[:: max(1, len(a) // 500)])
    sa, pa = fa.coordinates(a)
    sb, pb = fa.coordinates(b)
    lo, hi = max(sa.min(), sb.min()), min(sa.max(), sb.max())
    if hi - lo <= bin_px:
        return None
    starts = np.arange(lo, hi, bin_px)

    def binned(s: np.ndarray, v: np.ndarray) -> np.ndarray:
        return bin_medians(np.floor((s - lo) / bin_px).astype(np.int64), v, len(starts))

    wid = np.abs(binned(sb, pb) - binned(sa, pa))
    good = np.isfinite(wid)
    return starts[good], wid[good]


def width_variation(a: np.ndarray, b: np.ndarray, bin_px: float = 64.0, *,
                    detrend_deg: int = 1,
                    profile: tuple[np.ndarray, np.ndarray] | None = None
                    ) -> tuple[float | None, float | None]:
    """The width of a string and its variation along it, from its two edges' points.

    Parameters
    ----------
    a, b : ndarray of shape (N, 2)
        The points of the two edges.
    bin_px : float
        Length of the bins (:func:`width_profile`).
    detrend_deg : int
        Degree of the trend removed (1: perspective, the harp's tilt; 2 also the lens's
        change of magnification along the string, :data:`calharp.quality.WIDTH_DETREND_DEG`).
    profile : tuple, optional
        The edges' :func:`width_profile`, when already computed.

    Returns
    -------
    width : float or None
        Median distance between the edges (None when they overlap by less than a bin).
    variation : float or None
        RMS of the binned width less its trend (``detrend_deg``); None with fewer than 6
        bins.
    """
    prof = profile if profile is not None else width_profile(a, b, bin_px)
    if prof is None or len(prof[1]) == 0:
        return None, None
    starts, wid = prof
    width = float(median(wid))
    if len(wid) < 6:
        return width, None
    u = (starts - starts.mean()) / max(float(np.ptp(starts)), 1.0)
    res = wid - np.polyval(np.polyfit(u, wid, detrend_deg), u)
    return width, float(np.sqrt(np.mean(res**2)))


def bin_medians(k: np.ndarray, v: np.ndarray, n_bins: int, *, lower: bool = False
                ) -> np.ndarray:
    """Median of the values ``v`` in each bin ``k`` in [0, n_bins) (NaN for an empty bin).

    With `lower`, the lower of the two middle values of an even count instead of their mean.

    Values whose bin is out of range are left out. One sort for all bins (of the bin plus the
    value scaled into [0, 0.5)), so the medians come back to about 1e-13 of the values' span.

    Examples
    --------
    >>> bin_medians(np.array([0, 0, 0, 2, 2, 5]), np.array([3.0, 1.0, 2.0, 4.0, 6.0, 9.0]), 3)
    array([ 2., nan,  5.])
    """
    k = np.asarray(k, dtype=np.int64)
    v = np.asarray(v, dtype=np.float64)
    ok = (k >= 0) & (k < n_bins)
    k, v = k[ok], v[ok]
    out = np.full(n_bins, np.nan)
    if len(v) == 0:
        return out
    lo = float(v.min())
    span = float(v.max()) - lo  # np.ptp
    cnt = np.bincount(k, minlength=n_bins)
    used = np.flatnonzero(cnt)
    if span == 0.0:
        out[used] = lo
        return out
    key = np.sort(k + 0.5 * (v - lo) / span)
    val = (key - np.floor(key)) * (2.0 * span) + lo
    first = np.concatenate([[0], np.cumsum(cnt)[:-1]])[used]
    c = cnt[used]
    low = val[first + (c - 1) // 2]
    out[used] = low if lower else 0.5 * (low + val[first + c // 2])
    return out


def _unparallel(lines: list[RawLine], params: LineParams
                ) -> list[tuple[list[RawLine], float, float]]:
    """Unpair the strings whose two edges are not parallel (``max_width_variation``).

    Returns each string so unpaired: its two edges, their width variation and the limit
    it crossed (px).
    """
    dropped = []
    by_string: dict[int, list[RawLine]] = {}
    for ln in lines:
        if ln.string is not None:
            by_string.setdefault(ln.string, []).append(ln)
    for members in by_string.values():
        blur = [ln.blur_px for ln in members if ln.blur_px is not None]
        if len(members) != 2 or not blur:
            continue
        prof = width_profile(members[0].points, members[1].points)
        for ln in members:
            ln.width = prof
        _w, var = width_variation(members[0].points, members[1].points, profile=prof)
        limit = params.max_width_variation * max(float(np.mean(blur)), PIXEL_BLUR_PX)
        if var is not None and var > limit:
            for ln in members:
                ln.string = None
            dropped.append((members, var, limit))
    return dropped


def string_normal(direction: np.ndarray) -> np.ndarray:
    """The normal of a line of the given direction (either sense) along which strings are
    numbered and edge polarity is counted.

    It points to the right (+x) for a line closer to vertical, down (+y) for one closer to
    horizontal (y down); on an exact diagonal, down. It thus changes sense only where a line
    crosses the diagonal from top left to bottom right (angle 45 degrees, y down), never for
    near-vertical or near-horizontal strings.

    Parameters
    ----------
    direction : ndarray of shape (2,)
        Direction of the line (any length, either sense).

    Returns
    -------
    ndarray of shape (2,)
        Unit normal.

    Examples
    --------
    >>> string_normal(np.array([0.0, -1.0])).tolist(), string_normal(np.array([-1.0, 0.0])).tolist()
    ([1.0, 0.0], [0.0, 1.0])
    """
    d = np.asarray(direction, dtype=np.float64)
    n = np.array([-d[1], d[0]]) / max(float(np.hypot(d[0], d[1])), 1e-300)
    k = 0 if abs(n[0]) > abs(n[1]) else 1
    return n if n[k] > 0 else -n


def _common_normal(lines: list[RawLine]) -> np.ndarray:
    """:func:`string_normal` of the lines' mean axis, modulo 180 degrees (doubled angles)."""
    ang = np.array([np.arctan2(ln.direction[1], ln.direction[0]) for ln in lines])
    mean = 0.5 * np.arctan2(np.sin(2 * ang).sum(), np.cos(2 * ang).sum())
    return string_normal(np.array([np.cos(mean), np.sin(mean)]))


def number_strings(lines: list[RawLine]) -> np.ndarray | None:
    """Renumber the strings across the frame: along the strings' common normal.

    Left to right for near-vertical strings, top to bottom for near-horizontal ones
    (:func:`string_normal` of the lines' mean axis).

    Returns
    -------
    ndarray of shape (2,) or None
        That normal; None without lines.
    """
    if not lines:
        return None
    normal = _common_normal(lines)
    ids = sorted({ln.string for ln in lines if ln.string is not None})
    if not ids:
        return normal
    cen = {s: np.mean([ln.points.mean(axis=0) for ln in lines if ln.string == s], axis=0)
           for s in ids}
    order = sorted(ids, key=lambda s: float(cen[s] @ normal))
    new = {s: k for k, s in enumerate(order)}
    for ln in lines:
        if ln.string is not None:
            ln.string = new[ln.string]
    return normal


def string_reach_px(params: LineParams, shape: tuple[int, int]) -> float:
    """The widest string the pairing takes (``max_string_width_px`` or its default), px."""
    return float(params.max_string_width_px or max(20.0, 0.03 * float(np.hypot(*shape))))


def bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of ``image`` at (x, y), the border pixels extended outwards.

    What ``scipy.ndimage.map_coordinates(image, [y, x], order=1, mode="nearest")`` gives (in
    the image's dtype), without scipy.ndimage's import (0.3 s) for a few thousand samples.

    Parameters
    ----------
    image : ndarray of shape (M, N)
    x, y : ndarray of shape (K,)
        Column and row coordinates, (0, 0) the centre of the top-left pixel.

    Returns
    -------
    ndarray of shape (K,)

    Examples
    --------
    >>> import numpy as np
    >>> img = np.array([[0.0, 10.0], [20.0, 30.0]])
    >>> bilinear(img, np.array([0.5, -3.0, 1.0]), np.array([0.5, 0.0, 9.0])).tolist()
    [15.0, 0.0, 30.0]
    """
    h, w = image.shape
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, w - 1.0)
    y = np.clip(np.asarray(y, dtype=np.float64), 0.0, h - 1.0)
    x0 = np.floor(x).astype(np.intp)
    y0 = np.floor(y).astype(np.intp)
    fx, fy = x - x0, y - y0
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    img = np.asarray(image)
    top = img[y0, x0] * (1.0 - fx) + img[y0, x1] * fx
    bottom = img[y1, x0] * (1.0 - fx) + img[y1, x1] * fx
    v = top * (1.0 - fy) + bottom * fy
    return v.astype(img.dtype) if img.dtype.kind == "f" else v


def step_reason(gray: np.ndarray, line: RawLine, kind: str, reach_px: float) -> str | None:
    """Why an edge is a step and no string's edge, or None when it may be a string's.

    Across a string's edge, past the string, comes the sheet again: the two far sides of the
    edge are equal. Across a step (a frame, a shadow, the sheet's border, the vignetting's
    fall-off) the far side stays at the other level. The median profile across the edge
    (samples at every 1 px along its gradient, at about 60 places along it) is read on the
    string's side (the darker one for dark strings, the brighter one for bright strings) out
    to ``reach_px``: the edge is a step when it never comes back past half way from there to
    the sheet's level (the median of the other side's first 2-8 px).

    Parameters
    ----------
    gray : ndarray of shape (M, N)
        The photo, in the coordinates of the line's points.
    line : RawLine
    kind : {'dark', 'bright'}
        How the photo's strings read.
    reach_px : float
        How far the string's side is read: the widest string plus the edges' blur.

    Returns
    -------
    str or None
        ``"step: ..."`` with the two levels, or None.
    """
    pts = line.points[:: max(1, len(line.points) // 60)]
    g = line.grad[:: max(1, len(line.grad) // 60)]
    nrm = g / np.maximum(np.hypot(g[:, 0], g[:, 1]), 1e-12)[:, None]
    into = -nrm if kind == "dark" else nrm  # towards the string (the gradient: the bright side)
    d = np.arange(1.0, reach_px + 1.0)

    def profile(direction: np.ndarray, dist: np.ndarray) -> np.ndarray:
        xy = pts[:, None, :] + dist[None, :, None] * direction[:, None, :]
        v = bilinear(gray, xy[..., 0].ravel(), xy[..., 1].ravel()).reshape(xy.shape[:2])
        return median(v, axis=0)

    sheet = float(median(profile(-into, np.arange(2.0, 9.0))))
    far = profile(into, d)
    inner = float(far[:4].min()) if kind == "dark" else float(far[:4].max())
    contrast = abs(sheet - inner)
    if contrast < 1e-6:
        return None
    back = np.abs(far - sheet) <= 0.5 * contrast
    if back.any():
        return None
    rest = float(median(far[len(far) // 2:]))
    return (f"step: the two sides differ (sheet {sheet:.0f}, the other side {rest:.0f} grey "
            f"levels {reach_px:.0f} px away): no string's edge")


def build_lines(lines: list[RawLine], shape: tuple[int, int],
                params: LineParams | None = None, *,
                unparallel: list[tuple[list[RawLine], float, float]] | None = None,
                gray: np.ndarray | None = None,
                refused: list[tuple[RawLine, str]] | None = None,
                ) -> tuple[list[RawLine], str]:
    """Reject, pair, number and orient traced edges.

    Parameters
    ----------
    lines : list of RawLine
        Traced edges (points ordered along the edge).
    shape : (height, width)
        Size of the photo.
    params : LineParams, optional
    unparallel : list, optional
        When given, each string left unpaired because its two edges are not parallel
        (``max_width_variation``) is appended to it: ``(edges, variation_px, limit_px)``.
    gray : ndarray of shape (M, N), optional
        The photo: with it, unpaired edges whose two far sides differ (:func:`step_reason`)
        are refused whatever ``pairs`` says.
    refused : list, optional
        When given, each edge left out after pairing is appended: ``(line, reason)``, the
        reason ``"step: ..."``, ``"unparallel: ..."`` (its string's edges are not parallel) or
        ``"unpaired: ..."`` (no partner, dropped as clutter).

    Returns
    -------
    lines : list of RawLine
        Ordered by string, then polarity (+1 first); ``string`` is None for unpaired lines.
    polarity : str
        'dark' or 'bright': how the strings were read.

    Notes
    -----
    Polarity is the side of its string an edge lies on: +1 on the side the strings' common
    normal :func:`string_normal` points to (right of a string closer to vertical, below one
    closer to horizontal), -1 on the other. It is read from the gradient: across the +1 edge
    of a dark string the intensity rises along that normal, across that of a bright string it
    falls. Each string's normal is that of its longest edge, in the sense of the common one
    (its own sense for a string more than 60 degrees off the common axis); an unpaired line is
    given the polarity it would have as an edge of a string of the photo's kind.
    """
    params = params or LineParams()
    h, w = shape
    lines = [ln for ln in lines if accept_line(ln.points, ln.length_px, params)]
    kind = pair_lines(lines, params, float(np.hypot(h, w)))
    dropped = _unparallel(lines, params)
    if unparallel is not None:
        unparallel.extend(dropped)
    out: list[tuple[RawLine, str]] = []
    if gray is not None and params.refuse_steps:
        reach = string_reach_px(params, shape) + 3.0 * max(
            [ln.blur_px for ln in lines if ln.blur_px is not None] or [1.0]) + 3.0
        steps = set()
        for i, ln in enumerate(lines):
            if ln.string is None and (why := step_reason(gray, ln, kind, reach)) is not None:
                out.append((ln, why))
                steps.add(i)
        lines = [ln for i, ln in enumerate(lines) if i not in steps]
    unpar = {id(ln) for members, _v, _t in dropped for ln in members}
    n_str = len({ln.string for ln in lines if ln.string is not None})
    if params.pairs == "require" or (params.pairs == "auto" and n_str >= 2):
        for ln in lines:
            if ln.string is None:
                out.append((ln, "unparallel: its string's two edges are not parallel"
                            if id(ln) in unpar else "unpaired: no partner edge (clutter)"))
        lines = [ln for ln in lines if ln.string is not None]
    if refused is not None:
        refused.extend(out)
    common = number_strings(lines)
    # one normal per string (that of its longest edge), so that the two edges of a string,
    # whichever their own angles, come out opposite
    ref: dict[int, np.ndarray] = {}
    rising = 1 if kind == "dark" else -1
    for ln in sorted(lines, key=lambda x: -x.length_px):
        key = ln.string if ln.string is not None else -1 - id(ln)
        if key not in ref:
            n = string_normal(tls_fit(ln.points[:: max(1, len(ln.points) // 500)]).direction)
            if common is not None and abs(float(n @ common)) >= 0.5 and n @ common < 0:
                n = -n
            ref[key] = n
        along = ln.grad @ ref[key]
        ln.polarity = rising if along.mean() > 0 else -rising
    lines.sort(key=lambda ln: (ln.string if ln.string is not None else 10**9,
                               -ln.polarity, float(ln.points[:, 0].mean())))
    return lines, kind
