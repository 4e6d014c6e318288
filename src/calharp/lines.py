"""From chained edge points to lines: support, splitting, joining and pairing.

A line is built from the chains of sub-pixel edge points (see :mod:`calharp.edges`):

0. Edge points closer than ``border_px`` to the image border are dropped: the pre-filter's
   support reaches past the border there and biases them (5 px: 3 sigma of the default blur plus
   the detector's own 2 px).
1. **Pieces.** Chains are cut where their tangent turns by more than the LSD tolerance
   (22.5 degrees) between the 8 points before and the 8 points after a point: corners, the
   harp's frame, a string meeting the vignetting ring.
2. **Support.** A piece is validated when at least ``min_support`` (30%) of its points lie in the
   support region of an LSD segment (its rectangle, with a gradient that agrees with the
   segment, see :mod:`calharp.support`); its other points continue a validated edge without a
   turn and are kept, except unsupported ends longer than ``max_unsupported_end`` points. LSD
   thus validates the line support a contrario, and Devernay's chains carry it across the
   places where a faint or curved edge has no LSD segment. Pieces are oriented like LSD's
   segments.
3. **Joining.** Pieces that continue each other are joined into one line, so that a curved string
   edge that LSD cuts into many segments, or a grid line crossed by other lines, is measured end to
   end. A join of the end of piece A (point a, tangent u) to the start of piece B (point b, tangent
   v) needs: the same polarity; a gap |b - a| <= ``max_gap_px``; b ahead of a; tangents within
   ``max_join_angle_deg``; and b within ``max_join_offset_px`` (plus 2% of the gap) of the chord
   predicted by the mean tangent, which for smooth curves holds to second order. The cheapest
   joins are taken first, each end at most once.
4. **Kinks.** A joined line is cut where its direction steps by more than ``max_kink_deg``
   (2 degrees, or 6 robust standard deviations of the line's own jitter if larger) between the
   chords over ``kink_window`` (40) points before and after a point, the smooth trend of the
   turn (curvature) being removed first: a string edge that runs into the harp's frame, or a
   wrong join, is cut there.
5. **Rejection.** Lines shorter than ``min_length_px``, not monotonic along their own axis, bending
   more than ``max_sagitta_ratio`` of their length (rings, circles) or rough (RMS residual to a
   degree-5 polynomial above ``max_roughness_px``: dust, text, textures) are dropped.
6. **Pairing.** The two edges of a string are lines of opposite polarity whose gradients point away
   from each other (a dark string; ``string_polarity='bright'`` for bright ones), near-parallel and
   close: each line is paired with the nearest such line on its dark side, and pairs are grouped
   into strings. With ``pairs='auto'`` (default), once two or more strings are found the unpaired
   lines are dropped as clutter (frame, vignetting ring, shadows); ``pairs='require'`` always drops
   them, ``pairs='keep'`` never does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .straightness import tls_fit

__all__ = ["LineParams", "RawLine", "build_lines"]


@dataclass(frozen=True)
class LineParams:
    """Parameters of line building; every default is meant for harp photos of any size."""

    border_px: float = 5.0
    min_support: float = 0.3
    max_unsupported_end: int = 200
    min_piece_points: int = 8
    max_gap_px: float = 60.0
    max_join_angle_deg: float = 8.0
    kink_window: int = 40
    max_kink_deg: float = 2.0
    max_join_offset_px: float = 1.5
    min_length_px: float = 200.0
    max_sagitta_ratio: float = 0.15
    max_roughness_px: float = 0.6
    pairs: str = "auto"
    string_polarity: str = "dark"
    max_string_width_px: float | None = None


@dataclass
class RawLine:
    """One line: its edge points in order, and what is known of it before smoothing."""

    points: np.ndarray  # (N, 2) ordered edge points
    grad: np.ndarray  # (N, 2) gradient at each point
    direction: np.ndarray  # mean oriented direction (LSD convention)
    length_px: float
    string: int | None = None
    polarity: int = 0


def _find(root: np.ndarray, a: int) -> int:
    """Root of ``a`` in a union-find forest, halving the path on the way."""
    while root[a] != a:
        root[a] = root[root[a]]
        a = root[a]
    return a


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) of the runs of True in a 1-D bool array."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]


def _turns(pdir: np.ndarray, idx: np.ndarray, cid: np.ndarray, window: int) -> np.ndarray:
    """Mark positions where a chain's tangent turns by more than the LSD tolerance.

    The tangent (from the gradient) at each point is compared with the mean tangent of the
    ``window`` points before it and of the ``window`` points after it (fewer near the chain's
    ends, but at least 3), so that both sharp corners and turns spread over a few pixels cut the
    chain, while slowly curving edges do not.
    """
    n = len(idx)
    t = pdir[idx]
    cs = np.concatenate([np.zeros((1, 2)), np.cumsum(t, axis=0)])
    new = np.ones(n, dtype=bool)
    new[1:] = cid[1:] != cid[:-1]
    starts = np.nonzero(new)[0]
    ends = np.concatenate([starts[1:], [n]])
    which = np.cumsum(new) - 1
    i = np.arange(n)
    lo = np.maximum(i - window, starts[which])
    hi = np.minimum(i + window, ends[which])
    before = cs[i] - cs[lo]
    after = cs[hi] - cs[i]
    nb = np.hypot(*before.T)
    na = np.hypot(*after.T)
    cosang = np.einsum("ij,ij->i", before, after) / np.maximum(nb * na, 1e-12)
    ok = (i - lo >= 3) & (hi - i >= 3)
    turn = np.zeros(n, dtype=bool)
    turn[ok] = cosang[ok] < np.cos(np.radians(22.5))
    return turn


def _pieces(
    chains: list[np.ndarray],
    seg_of_point: np.ndarray,
    pdir: np.ndarray,
    params: LineParams,
) -> list[np.ndarray]:
    """Cut chains at turns into pieces, and keep the pieces that LSD validates.

    A piece is validated when at least ``min_support`` of its points (and no fewer than
    ``min_piece_points``) lie in the support region of an agreeing LSD segment; its other points
    are kept with it: they continue a validated edge without a turn. Points whose run of
    support is missing over more than ``max_unsupported_px`` at a piece's end are trimmed.
    """
    if not chains:
        return []
    lens = np.array([len(c) for c in chains])
    idx = np.concatenate(chains)
    cid = np.repeat(np.arange(len(chains)), lens)
    # points marked -2 (too near the image border) are removed, cutting their chain
    inside = seg_of_point[idx] != -2
    if not np.all(inside):
        run = np.cumsum(~inside)
        idx, cid = idx[inside], cid[inside] * (len(idx) + 1) + run[inside]
    sup = seg_of_point[idx] >= 0
    cut = np.zeros(len(idx), dtype=bool)
    cut[1:] = cid[1:] != cid[:-1]
    turn = _turns(pdir, idx, cid, 8)
    if np.any(turn):
        # the points around a turn belong to neither side: drop them, cutting the chain
        near_turn = np.convolve(turn, np.ones(2 * 5 + 1), mode="same") > 0
        run = np.cumsum(near_turn)
        keep = ~near_turn
        idx, cid, sup = idx[keep], cid[keep] * (len(run) + 1) + run[keep], sup[keep]
        cut = np.zeros(len(idx), dtype=bool)
        cut[1:] = cid[1:] != cid[:-1]
    bounds = np.concatenate([np.nonzero(cut)[0], [len(idx)]])
    if bounds[0] != 0:
        bounds = np.concatenate([[0], bounds])
    pieces = []
    csup = np.concatenate([[0], np.cumsum(sup)])
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        n = b - a
        if n < params.min_piece_points:
            continue
        ns = csup[b] - csup[a]
        if ns < max(params.min_piece_points, params.min_support * n):
            continue
        s = sup[a:b]
        first = int(np.argmax(s))
        last = n - int(np.argmax(s[::-1]))
        # keep unsupported ends only while they are short: they continue the validated edge
        a2 = a + max(0, first - params.max_unsupported_end)
        b2 = a + min(n, last + params.max_unsupported_end)
        if b2 - a2 >= params.min_piece_points:
            pieces.append(idx[a2:b2])
    return pieces


def _join(pieces: list[np.ndarray], xy: np.ndarray, pdir: np.ndarray, params: LineParams):
    """Join pieces that continue each other; return lists of piece indices in order."""
    k = len(pieces)
    if k == 0:
        return []
    a_end = xy[[p[-1] for p in pieces]]
    b_start = xy[[p[0] for p in pieces]]
    # tangents at the ends: the chord over the last (first) points, which for the short
    # pieces between two grid crossings is steadier than the gradient direction
    span = 25
    a_back = xy[[p[max(0, len(p) - span)] for p in pieces]]
    b_fwd = xy[[p[min(len(p) - 1, span)] for p in pieces]]
    u_end = a_end - a_back
    v_start = b_fwd - b_start
    u_end /= np.maximum(np.hypot(*u_end.T), 1e-12)[:, None]
    v_start /= np.maximum(np.hypot(*v_start.T), 1e-12)[:, None]
    lens = np.array([len(p) for p in pieces])
    cum = np.concatenate([np.zeros((1, 2)), np.cumsum(pdir[np.concatenate(pieces)], axis=0)])
    off = np.concatenate([[0], np.cumsum(lens)])
    mean_dir = cum[off[1:]] - cum[off[:-1]]
    mean_dir /= np.maximum(np.hypot(*mean_dir.T), 1e-12)[:, None]
    tree = cKDTree(b_start)
    cand = []
    cos_join = np.cos(np.radians(params.max_join_angle_deg))
    for i, near in enumerate(tree.query_ball_point(a_end, params.max_gap_px)):
        for j in near:
            if j == i or np.dot(mean_dir[i], mean_dir[j]) < 0.5:
                continue
            v = b_start[j] - a_end[i]
            gap = float(np.hypot(*v))
            if np.dot(u_end[i], v_start[j]) < cos_join:
                continue
            if np.dot(v, u_end[i]) < -1.0:
                continue
            t = u_end[i] + v_start[j]
            t /= np.hypot(*t)
            off = abs(t[0] * v[1] - t[1] * v[0])
            if off > params.max_join_offset_px + 0.02 * gap:
                continue
            cand.append((gap + 10.0 * off, i, j))
    cand.sort()
    nxt = np.full(k, -1)
    prv = np.full(k, -1)
    root = np.arange(k)

    def find(a: int) -> int:
        return _find(root, a)

    for _c, i, j in cand:
        if nxt[i] >= 0 or prv[j] >= 0:
            continue
        ri, rj = find(i), find(j)
        if ri == rj:
            continue
        nxt[i], prv[j] = j, i
        root[ri] = rj
    groups = []
    for i in range(k):
        if prv[i] >= 0:
            continue
        g = [i]
        while nxt[g[-1]] >= 0:
            g.append(int(nxt[g[-1]]))
        groups.append(g)
    return groups


def _kinks(pts: np.ndarray, window: int, max_kink_deg: float) -> np.ndarray:
    """Positions where a line's direction steps by more than ``max_kink_deg``.

    The direction of the chord over the ``window`` points after each point is compared with the
    chord over the ``window`` points before it; the smooth part of this turn (the curvature of
    a distorted string) is removed by a running median over 8 windows, so only steps remain:
    where a string edge runs into the harp's frame or into another edge at a shallow angle.
    Returns the indices at which to cut, at most one per ``window`` points.
    """
    n = len(pts)
    if n < 4 * window:
        return np.zeros(0, dtype=np.int64)
    i = np.arange(window, n - window)
    fwd = pts[i + window] - pts[i]
    bwd = pts[i] - pts[i - window]
    turn = np.arctan2(bwd[:, 0] * fwd[:, 1] - bwd[:, 1] * fwd[:, 0],
                      np.einsum("ij,ij->i", bwd, fwd))
    from scipy.ndimage import median_filter

    trend = median_filter(turn, size=min(len(turn), 8 * window + 1), mode="nearest")
    step = np.abs(turn - trend)
    # the jitter of real edges varies from camera to camera: the threshold is at least
    # 6 robust standard deviations of the turn itself
    noise = 1.4826 * float(np.median(step))
    bad = step > max(np.radians(max_kink_deg), 6.0 * noise)
    if not np.any(bad):
        return np.zeros(0, dtype=np.int64)
    cuts = []
    s_run, e_run = _runs(bad)
    for s0, e0 in zip(s_run, e_run, strict=True):
        cuts.append(int(i[s0 + int(np.argmax(step[s0:e0]))]))
    return np.array(cuts, dtype=np.int64)


def _accept(pts: np.ndarray, length: float, params: LineParams) -> bool:
    if length < params.min_length_px or len(pts) < 10:
        return False
    fit = tls_fit(pts)
    s = (pts - fit.centroid) @ fit.direction
    ds = np.diff(s)
    step = np.sign(np.median(ds))
    if np.mean(ds * step < -0.5) > 0.02:
        return False  # folds back on itself
    span = float(np.ptp(s))
    if fit.peak_to_peak_px > params.max_sagitta_ratio * span:
        return False
    # roughness: residual to a smooth curve of the line's own axis (on at most 400 points:
    # plenty for an RMS, and the least-squares fit stays cheap on long lines)
    k = max(1, len(pts) // 400)
    sn = (s[::k] - s.mean()) / max(span / 2, 1e-9)
    r = fit.residuals_px[::k]
    deg = min(5, len(sn) // 10)
    coef = np.polynomial.chebyshev.chebfit(sn, r, deg)
    rough = r - np.polynomial.chebyshev.chebval(sn, coef)
    return float(np.sqrt(np.mean(rough**2))) <= params.max_roughness_px


def _pair(lines: list[RawLine], params: LineParams, diag: float) -> None:
    """Group lines into strings (sets ``string``); leaves unpaired lines with ``string=None``."""
    n = len(lines)
    if n < 2:
        return
    wmax = params.max_string_width_px or max(20.0, 0.03 * diag)
    sign = 1.0 if params.string_polarity == "dark" else -1.0
    samples = []
    trees = []
    for ln in lines:
        step = max(1, len(ln.points) // 40)
        samples.append((ln.points[::step], ln.grad[::step]))
        trees.append(cKDTree(ln.points[:: max(1, len(ln.points) // 2000)]))
    mids = np.array([ln.points[len(ln.points) // 2] for ln in lines])
    mtree = cKDTree(mids)
    best = np.full(n, -1)
    half_longest = 0.5 * max(x.length_px for x in lines)
    for i, ln in enumerate(lines):
        reach = wmax + 0.5 * ln.length_px + half_longest
        sp, sg = samples[i]
        best_w = np.inf
        for j in mtree.query_ball_point(mids[i], reach):
            if j == i or np.dot(ln.direction, lines[j].direction) > -0.8:
                continue
            dist, nn = trees[j].query(sp, distance_upper_bound=wmax)
            ok = np.isfinite(dist)
            if np.mean(ok) < 0.5:
                continue
            q = trees[j].data[nn[ok]]
            vec = q - sp[ok]
            # dark string: the gradient of this edge points away from the other edge
            side = np.einsum("ij,ij->i", vec, sg[ok]) * sign
            if np.mean(side < 0) < 0.9:
                continue
            w = float(np.median(dist[ok]))
            if w < best_w:
                best_w, best[i] = w, j
    root = np.arange(n)

    def find(a: int) -> int:
        return _find(root, a)

    for i in range(n):
        if best[i] >= 0:
            root[find(i)] = find(int(best[i]))
    paired = best >= 0
    paired[best[paired]] = True
    roots = {}
    for i in range(n):
        if paired[i]:
            r = find(i)
            roots.setdefault(r, len(roots))
    # number strings in reading order: along the mean normal of the strings
    for i in range(n):
        lines[i].string = roots[find(i)] if paired[i] else None


def _number_strings(lines: list[RawLine]) -> None:
    ids = sorted({ln.string for ln in lines if ln.string is not None})
    if not ids:
        return
    cen = {s: np.mean([ln.points.mean(axis=0) for ln in lines if ln.string == s], axis=0)
           for s in ids}
    dirs = np.array([ln.direction if ln.direction[1] >= 0 else -ln.direction for ln in lines])
    d = dirs.mean(axis=0)
    normal = np.array([-d[1], d[0]]) / max(np.hypot(*d), 1e-12)
    # left to right for near-vertical strings, top to bottom for near-horizontal ones
    if normal[int(np.argmax(np.abs(normal)))] < 0:
        normal = -normal
    order = sorted(ids, key=lambda s: float(cen[s] @ normal))
    new = {s: k for k, s in enumerate(order)}
    for ln in lines:
        if ln.string is not None:
            ln.string = new[ln.string]


def build_lines(
    xy: np.ndarray,
    grad: np.ndarray,
    chains: list[np.ndarray],
    seg_of_point: np.ndarray,
    shape: tuple[int, int],
    params: LineParams | None = None,
) -> list[RawLine]:
    """Build lines from chained, LSD-supported edge points.

    Parameters
    ----------
    xy, grad : ndarray of shape (N, 2)
        Edge points and their gradients.
    chains : list of ndarray
        Ordered index arrays of chained edge points.
    seg_of_point : ndarray of shape (N,)
        Supporting LSD segment of each point, or -1 (see :func:`calharp.support.assign_points`).
    shape : (height, width)
        Size of the plane.
    params : LineParams, optional

    Returns
    -------
    list of RawLine
        Lines ordered by string, then position; ``string`` is None for unpaired lines.
    """
    params = params or LineParams()
    if params.pairs not in ("auto", "require", "keep"):
        raise ValueError(f"pairs should be 'auto', 'require' or 'keep', got {params.pairs!r}")
    if params.string_polarity not in ("dark", "bright"):
        raise ValueError(
            f"string_polarity should be 'dark' or 'bright', got {params.string_polarity!r}"
        )
    pdir = np.column_stack([-grad[:, 1], grad[:, 0]])
    pdir = pdir / np.maximum(np.hypot(*pdir.T), 1e-12)[:, None]
    h, w = shape
    b = params.border_px
    near = (xy[:, 0] < b) | (xy[:, 1] < b) | (xy[:, 0] > w - 1 - b) | (xy[:, 1] > h - 1 - b)
    if np.any(near):
        seg_of_point = seg_of_point.copy()
        seg_of_point[near] = -2
    pieces = _pieces(chains, seg_of_point, pdir, params)
    # orient every piece like LSD does, so that joins run head to tail
    for i, p in enumerate(pieces):
        d = xy[p[-1]] - xy[p[0]]
        if np.dot(d, pdir[p].mean(axis=0)) < 0:
            pieces[i] = p[::-1]
    groups = _join(pieces, xy, pdir, params)
    lines: list[RawLine] = []
    for g in groups:
        idx = np.concatenate([pieces[i] for i in g])
        # a gap between joined pieces does not count in the length
        inner = np.concatenate([np.ones(len(pieces[i]), dtype=bool) for i in g])
        inner[np.cumsum([len(pieces[i]) for i in g])[:-1] - 1] = False
        step = np.hypot(*np.diff(xy[idx], axis=0).T) * inner[:-1]
        if step.sum() < params.min_length_px:
            continue
        cuts = _kinks(xy[idx], params.kink_window, params.max_kink_deg)
        bounds = np.concatenate([[0], cuts, [len(idx)]])
        for a0, b0 in zip(bounds[:-1], bounds[1:], strict=True):
            sub = idx[a0:b0]
            within = float(step[a0:b0 - 1].sum()) if b0 - a0 > 1 else 0.0
            pts = xy[sub]
            if not _accept(pts, within, params):
                continue
            d = pdir[sub].mean(axis=0)
            d /= max(np.hypot(*d), 1e-12)
            lines.append(RawLine(points=pts, grad=grad[sub], direction=d, length_px=within))
    _pair(lines, params, float(np.hypot(h, w)))
    n_str = len({ln.string for ln in lines if ln.string is not None})
    if params.pairs == "require" or (params.pairs == "auto" and n_str >= 2):
        lines = [ln for ln in lines if ln.string is not None]
    _number_strings(lines)
    # polarity against one direction per string (that of its longest edge, angle in [0, 180)),
    # so that the two edges of a near-horizontal string, whose own angles may read 0.1 and
    # 179.9 degrees, still come out opposite
    ref: dict[int | None, np.ndarray] = {}
    for ln in sorted(lines, key=lambda x: -x.length_px):
        d = tls_fit(ln.points[:: max(1, len(ln.points) // 500)]).direction
        key = ln.string if ln.string is not None else id(ln)
        fit_dir = ref.setdefault(key, d)
        cross = fit_dir[0] * ln.grad[:, 1] - fit_dir[1] * ln.grad[:, 0]
        ln.polarity = 1 if cross.mean() > 0 else -1
    lines.sort(key=lambda ln: (ln.string if ln.string is not None else 10**9,
                               -ln.polarity, float(ln.points[:, 0].mean())))
    return lines
