"""A string's two edges from its intensity profile: the blurred-bar model fitted across it.

Devernay's points (:mod:`calharp.edges`) sit at the maximum of the pre-filtered gradient
norm. Two cases bias them by an amount that depends on where the edge falls in its pixel (a
"pixel-locking" error that smoothing along a line cannot remove where a string's sub-pixel
phase drifts slowly, as it does on a near-vertical string bowed by less than a pixel):

- **sharp edges**: a profile whose Gaussian sigma is below about 0.6 px is under-sampled
  (the aliased part of its sampled spectrum, ``exp(-2 pi^2 s^2)``, exceeds 1e-3), and
  the pre-filter cannot make up what the samples do not hold (+-0.02-0.03 px on a string
  at blur 0.3, whatever its width);
- **thin strings**: when the other edge's gradient lobe reaches this one's maximum (the
  width below about 2.65 sigma of the pre-filtered profile, where that lobe is 3 % of the
  peak), it pushes the maximum outward by an amount that also depends on the phase.

For these strings the edges are measured instead by fitting, in each row (column, for a
string closer to horizontal) across the string, the image model of a bar: the sheet's
level less ``A (Phi((x - l) / s) - Phi((x - r) / s))``, a box from ``l`` to ``r`` blurred
by a Gaussian of sigma ``s`` (optics and pixel together, so at least a pixel's own
1 / sqrt(12)) and sampled at the pixel centres. This is the least-squares fit (the
maximum-likelihood one under Gaussian noise) of the erf model of a blurred edge (Ye, Fu &
Poudel, Image and Vision Computing 23, 2005; Hagara & Kulla, Radioengineering 20, 2011),
to both edges of the string at once and with no pre-filter: exact at every phase where the
model holds. ``s`` is the string's; ``A`` is each row's, smoothed along the string; ``l``
and ``r`` are each row's own, so the two edges keep their own noise and a string whose one
edge bends shows it there. The sheet's level is read on each side beyond the blurred string
and smoothed along it (a running median, which keeps a shadow's edge a step). Rows the model
does not fit (a shadow's edge, a frame in front of the string) have no say in the string's
blur and are left out; a profile it does not fit (its blur growing past the window, edges
moving more than a pixel from Devernay's, a residual above 1.5 times the sheet's own noise)
leaves Devernay's points in place.

Coordinates: (0, 0) is the centre of the top-left pixel, x to the right, y down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._stats import median, percentile
from .lines import PIXEL_BLUR_PX

__all__ = ["SHARP_PX", "THIN_SIGMAS", "BarFit", "fit_bar", "may_need_bar_fit",
           "needs_bar_fit"]

#: Gaussian sigma (px) of a string's profile below which its samples are aliased by more
#: than 1e-3 (``exp(-2 pi^2 s^2)``) and Devernay's points are pixel-locked.
SHARP_PX = float(np.sqrt(np.log(1e3) / (2.0 * np.pi**2)))
#: Width, in sigmas of the pre-filtered profile, below which a string's other edge reaches
#: 3 % of this one's gradient at its maximum (``exp(-w^2 / 2 S^2) = 0.03``).
THIN_SIGMAS = float(np.sqrt(-2.0 * np.log(0.03)))

_SQRT_2PI = float(np.sqrt(2.0 * np.pi))
_SQRT_HALF = float(np.sqrt(0.5))
#: pixels of sheet read on each side beyond the blurred string
_PLATEAU_PX = 3
#: rows over which the sheet's level and the bar's depth are smoothed along the string (a
#: running median)
_SMOOTH_ROWS = 15
#: joint iterations (rows' edges and depths with the string's blur), final ones (edges only)
_JOINT_ITERATIONS = 15
_FINAL_ITERATIONS = 8
#: iterations stop once a step moves no edge (nor the blur) by more than this (px): Gauss-
#: Newton's convergence being quadratic, what is left is about its square
_NEAR_PX = 1e-3
#: a row's edge may move this far from Devernay's point (px), else the row is dropped
_MAX_MOVE_PX = 1.0
_MIN_ROWS = 50
#: a string fits the model when its RMS residual is within this many times the sheet's noise
#: (1.0 on synthetic bars, 2.7-7.6 on the GoPro line grid's JPEG lines, which are no bars)
_MAX_NOISE_RATIO = 1.5
#: a row fits the model when its RMS residual is within 3-4 times the string's median, or
#: within this fraction of the bar's depth (a photo without noise)
_FIT_FLOOR = 0.01


@dataclass(frozen=True, eq=False)
class BarFit:
    """The bar model fitted across one string.

    Attributes
    ----------
    left, right : ndarray of shape (N, 2)
        The string's two edges, one point per row (column) across it, in the order of the
        rows; ``left`` is the edge of smaller x (y, for a string closer to horizontal).
    sigma_px : float
        The profile's Gaussian sigma (optics and pixel), the median along the string.
    width_px : float
        The median distance between the edges along the rows (columns).
    rms : float
        RMS residual of the fit, intensity units.
    """

    left: np.ndarray
    right: np.ndarray
    sigma_px: float
    width_px: float
    rms: float


def may_need_bar_fit(width_px: float, blur_px: float | None, prefilter_px: float) -> bool:
    """Whether a string might :func:`needs_bar_fit`, from what Devernay's points measure of
    it (before any fit): their median distance ``width_px`` and the blur of their profile.

    On a thin string both are biased, the width up (the maxima pushed apart, by up to a
    pixel) and the blur down (the profile narrowed), so a string is left to Devernay's
    points here only when it is clearly broad and blurred: a blur above
    ``SHARP_PX + 0.5`` and a width above ``THIN_SIGMAS`` sigmas of its pre-filtered profile
    plus 1 px.
    """
    if blur_px is None or blur_px <= SHARP_PX + 0.5:
        return True
    return bool(width_px <= THIN_SIGMAS * np.hypot(blur_px, prefilter_px) + 1.0)


def needs_bar_fit(fit: BarFit, prefilter_px: float) -> bool:
    """Whether Devernay's points of this string are biased by its phase (module docstring):
    a profile sharper than :data:`SHARP_PX`, or a string narrower than :data:`THIN_SIGMAS`
    sigmas of its profile pre-filtered by ``prefilter_px``."""
    s = fit.sigma_px
    return bool(s < SHARP_PX or fit.width_px < THIN_SIGMAS * np.hypot(s, prefilter_px))


def _along(points: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An edge's cross coordinate at the rows ``t`` (interpolated), and whether a point of
    the edge lies within 1 px of each row (no row inside a gap of the edge)."""
    o = np.argsort(points[:, 1], kind="stable")
    ts, xs = points[o, 1], points[o, 0]
    x = np.interp(t, ts, xs)
    i = np.clip(np.searchsorted(ts, t), 1, len(ts) - 1)
    near = np.minimum(np.abs(ts[i] - t), np.abs(ts[i - 1] - t)) <= 1.0
    return x, near


def fit_bar(gray: np.ndarray, edge_a: np.ndarray, edge_b: np.ndarray, *, dark: bool = True,
            sigma0: float = 0.5, every: int = 1, start: BarFit | None = None
            ) -> BarFit | None:
    """Fit the blurred-bar model across a string, row by row (module docstring).

    Parameters
    ----------
    gray : ndarray of shape (M, N)
        The photo, intensity units.
    edge_a, edge_b : ndarray of shape (K, 2)
        The string's two edges (Devernay's points), to start from.
    dark : bool, optional
        A dark string on a bright sheet (True) or a bright one on a dark sheet.
    sigma0 : float, optional
        Starting value of the profile's sigma, px.
    every : int, optional
        Fit only one row in ``every`` (a quick look at the string's blur and width).
    start : BarFit, optional
        A quick fit of the same string: its blur (in place of ``sigma0``) starts this one,
        and the rows' own unknowns are fitted under it first.

    Returns
    -------
    BarFit or None
        None where the string has fewer than 50 rows that can be fitted.
    """
    pts = np.concatenate([edge_a, edge_b])
    span = pts.max(axis=0) - pts.min(axis=0)
    across_x = bool(span[1] >= span[0])
    img = np.asarray(gray)
    if not across_x:
        img = img.T
        edge_a, edge_b = edge_a[:, ::-1], edge_b[:, ::-1]
    lo = int(np.ceil(max(edge_a[:, 1].min(), edge_b[:, 1].min())))
    hi = int(np.floor(min(edge_a[:, 1].max(), edge_b[:, 1].max())))
    t = np.arange(lo, hi + 1, max(1, int(every)), dtype=np.int64)
    if len(t) < _MIN_ROWS // max(1, int(every)):
        return None
    xa, na = _along(edge_a, t.astype(np.float64))
    xb, nb = _along(edge_b, t.astype(np.float64))
    lft0, r0 = np.minimum(xa, xb), np.maximum(xa, xb)
    s = float(max(sigma0 if start is None else start.sigma_px, PIXEL_BLUR_PX))
    # the window: 3 blurs beyond the edges (the sheet's level is read beyond it), and at
    # least half a pixel more
    reach = 0.5 + 3.0 * max(s, 0.5)
    c0 = np.rint(0.5 * (lft0 + r0)).astype(np.int64)
    # one window for all rows, from the string's usual width (a row where it is much wider
    # is left out: its edges' points are not those of the bar)
    half = int(np.ceil(float(percentile(0.5 * (r0 - lft0), 90)) + reach))
    k = np.arange(-half - _PLATEAU_PX, half + _PLATEAU_PX + 1)
    cols = c0[:, None] + k[None, :]
    ok = (na & nb & (cols[:, 0] >= 0) & (cols[:, -1] < img.shape[1])
          & (0.5 * (r0 - lft0) + 1.0 <= half))
    if ok.sum() < _MIN_ROWS // max(1, int(every)):
        return None
    t, lft0, r0, cols = t[ok], lft0[ok], r0[ok], cols[ok]
    prof = img[t[:, None], cols].astype(np.float64)
    x = cols.astype(np.float64)
    side_l, side_r, core = k < -half, k > half, np.abs(k) <= half
    n_smooth = max(1, _SMOOTH_ROWS // max(1, int(every)))
    bl = _running_median(prof[:, side_l].mean(axis=1), n_smooth)
    br = _running_median(prof[:, side_r].mean(axis=1), n_smooth)
    xl, xr = x[:, side_l].mean(axis=1), x[:, side_r].mean(axis=1)
    sheet = bl[:, None] + ((br - bl) / (xr - xl))[:, None] * (x - xl[:, None])
    d = (sheet - prof) if dark else (prof - sheet)
    d, x = d[:, core], x[:, core]
    poly = np.ones((1, len(t)))
    # the start: each row's centroid and mass (its width at the row's full depth), closer
    # to the edges than Devernay's points, which a thin string pushes apart (Gauss-Newton on
    # an erf converges from within about a blur of the edge)
    depth = np.maximum(d.max(axis=1), 1e-6)
    mass = np.maximum(d.sum(axis=1), 1e-6)
    centre = np.clip(np.einsum("ij,ij->i", d, x) / mass, lft0, r0)
    half_w = np.clip(0.5 * mass / depth, 0.25, 0.5 * (r0 - lft0) + 0.5)
    lft, r = centre - half_w, centre + half_w
    coef = np.array([s])
    if start is not None:
        # the rows' own unknowns first, under the blur given, then all together
        sk = np.clip(coef @ poly, PIXEL_BLUR_PX, 10.0)
        for _ in range(_FINAL_ITERATIONS):
            lft, r, depth, moved = _row_step(d, x, lft, r, depth, sk)
            if moved < _NEAR_PX:
                break
    for _ in range(_JOINT_ITERATIONS):
        sk = np.clip(coef @ poly, PIXEL_BLUR_PX, 10.0)
        lft, r, depth, coef, moved = _joint_step(d, x, lft, r, depth, sk, poly, coef)
        if moved < _NEAR_PX:
            break
        if coef[0] > reach:
            return None  # the profile is no bar (its blur grows past the window)
    depth = _running_median(depth, n_smooth)
    sk = np.clip(coef @ poly, PIXEL_BLUR_PX, 10.0)
    for _ in range(_FINAL_ITERATIONS):
        lft, r, moved = _edges_step(d, x, lft, r, depth, sk)
        if moved < _NEAR_PX:
            break
    model = depth[:, None] * _basis(x, lft, r, sk, blur=False)[0]
    res = np.sqrt(np.mean((d - model) ** 2, axis=1))
    good = (np.isfinite(lft) & np.isfinite(r) & (r - lft > 0.2)
            & (np.abs(lft - lft0) <= _MAX_MOVE_PX) & (np.abs(r - r0) <= _MAX_MOVE_PX)
            & (res <= 4.0 * median(res) + _FIT_FLOOR * median(depth)))
    if good.sum() < _MIN_ROWS // max(1, int(every)):
        return None
    # the model must hold: the profile's residual within 1.5 times the sheet's own noise (the
    # spread of its pixels beside the string, each side's row mean removed)
    sides = np.concatenate([prof[:, side_l] - prof[:, side_l].mean(axis=1, keepdims=True),
                            prof[:, side_r] - prof[:, side_r].mean(axis=1, keepdims=True)],
                           axis=1)
    noise = float(np.sqrt(np.mean(sides**2) * _PLATEAU_PX / (_PLATEAU_PX - 1)))
    rms = float(np.sqrt(np.mean(res[good] ** 2)))
    if rms > _MAX_NOISE_RATIO * noise + _FIT_FLOOR * float(median(depth)):
        return None
    tt = t[good].astype(np.float64)
    left = np.column_stack([lft[good], tt])
    right = np.column_stack([r[good], tt])
    if not across_x:
        left, right = left[:, ::-1], right[:, ::-1]
    return BarFit(left=np.ascontiguousarray(left), right=np.ascontiguousarray(right),
                  sigma_px=float(median(sk[good])), width_px=float(median((r - lft)[good])),
                  rms=rms)


def _running_median(v: np.ndarray, n: int) -> np.ndarray:
    """Median of ``v`` over ``n`` neighbours (the end values repeated past the ends): a step
    of the sheet's light (a shadow's edge) stays a step."""
    h = n // 2
    if h == 0 or len(v) < 2:
        return v.copy()
    win = np.lib.stride_tricks.sliding_window_view(np.pad(v, h, mode="edge"), 2 * h + 1)
    if np.isnan(v).any():
        return np.asarray(median(win, axis=1))
    # no NaN: the middle of each odd window, by one partition (median's own, less its search
    # for a NaN at the end: the same values to the bit)
    return np.partition(win, h, axis=1)[:, h]


def _ndtr(z: np.ndarray, density: np.ndarray) -> np.ndarray:
    """The standard normal distribution at z, from its density there (``exp(-z^2/2) /
    sqrt(2 pi)``, already at hand): Abramowitz & Stegun's 7.1.26 for erfc, within 7e-8 (the
    bar's profile within 1e-5 of a grey level), three times faster than scipy's ``ndtr``
    (which a measurement does not import). Evaluated in place in two buffers (the same
    operations in the same order as the written formula, so the same values to the bit)."""
    t = np.abs(z)
    t *= 0.3275911 * _SQRT_HALF
    t += 1.0
    np.divide(1.0, t, out=t)
    tail = t * 1.061405429
    for c in (-1.453152027, 1.421413741, -0.284496736, 0.254829592):
        tail += c
        tail *= t
    tail *= 0.5 * _SQRT_2PI
    tail *= density
    np.subtract(1.0, tail, out=t)
    return np.where(z >= 0.0, t, tail)


def _basis(x: np.ndarray, lft: np.ndarray, r: np.ndarray, s: np.ndarray, *, blur: bool = True
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """The bar's profile and its derivatives in l, r and (with ``blur``) s."""
    zl = (x - lft[:, None]) / s[:, None]
    zr = (x - r[:, None]) / s[:, None]
    gl, gr = _density(zl), _density(zr)
    bar = _ndtr(zl, gl)
    bar -= _ndtr(zr, gr)
    inv_s = (1.0 / s)[:, None]
    ds = None
    if blur:
        ds = zr * gr
        ds -= zl * gl
        ds *= inv_s
    gl = np.negative(gl, out=gl)
    gl *= inv_s
    gr *= inv_s
    return bar, gl, gr, ds


def _density(z: np.ndarray) -> np.ndarray:
    """``exp(-z^2 / 2) / sqrt(2 pi)``, in one buffer (the same values to the bit)."""
    g = -0.5 * z
    g *= z
    np.exp(g, out=g)
    g *= 1.0 / _SQRT_2PI
    return g


def _inverse(h: np.ndarray, g: np.ndarray, c: np.ndarray | None = None) -> np.ndarray:
    """The inverses of the rows' symmetric 3 x 3 normal matrices ``h`` (K, 3, 3), by their
    adjugates (a batched LAPACK call costs ten times more on such small matrices); a row whose
    matrix is not well conditioned (its bar out of reach of its samples) is held still: its
    inverse is the identity, and its gradient ``g`` (and coupling ``c``) zero, in place."""
    a, b, cc = h[:, 0, 0], h[:, 0, 1], h[:, 0, 2]
    d, e, f = h[:, 1, 1], h[:, 1, 2], h[:, 2, 2]
    adj = np.empty_like(h)
    adj[:, 0, 0] = d * f - e * e
    adj[:, 0, 1] = adj[:, 1, 0] = cc * e - b * f
    adj[:, 0, 2] = adj[:, 2, 0] = b * e - cc * d
    adj[:, 1, 1] = a * f - cc * cc
    adj[:, 1, 2] = adj[:, 2, 1] = b * cc - a * e
    adj[:, 2, 2] = a * d - b * b
    det = a * adj[:, 0, 0] + b * adj[:, 0, 1] + cc * adj[:, 0, 2]
    scale = (a + d + f) / 3.0
    with np.errstate(invalid="ignore", over="ignore"):
        ok = (np.isfinite(det) & np.isfinite(g).all(axis=1) & (scale > 0)
              & (np.abs(det) > 1e-10 * np.abs(scale) ** 3))
    inv = adj / np.where(ok, det, 1.0)[:, None, None]
    if not ok.all():
        inv[~ok] = np.eye(3)
        g[~ok] = 0.0
        if c is not None:
            c[~ok] = 0.0
    return inv


def _joint_step(d: np.ndarray, x: np.ndarray, lft: np.ndarray, r: np.ndarray, depth: np.ndarray,
                s: np.ndarray, poly: np.ndarray, coef: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """One Gauss-Newton step on every row's (l, r, depth) and the string's blur together,
    the rows' blocks eliminated (Schur complement) so the system is 3 x 3."""
    bar, dl, dr, ds = _basis(x, lft, r, s)
    assert ds is not None
    e = d - depth[:, None] * bar
    jr = (depth[:, None] * dl, depth[:, None] * dr, bar)   # the row's own unknowns
    jg = [depth[:, None] * ds * pk[:, None] for pk in poly]  # the string's blur
    n, m = len(jr), len(jg)
    h = np.empty((len(lft), n, n))
    g = np.empty((len(lft), n))
    c = np.empty((len(lft), n, m))
    for i in range(n):
        g[:, i] = np.einsum("ij,ij->i", jr[i], e)
        for j in range(i, n):
            h[:, i, j] = h[:, j, i] = np.einsum("ij,ij->i", jr[i], jr[j])
        for j in range(m):
            c[:, i, j] = np.einsum("ij,ij->i", jr[i], jg[j])
    # the rows the model does not fit (residual over 3 times the median: a shadow's edge
    # across the string, a frame in front of it) have no say in the string's blur
    res2 = np.einsum("ij,ij->i", e, e)
    fits = res2 <= 9.0 * median(res2) + (_FIT_FLOOR * median(depth)) ** 2 * e.shape[1]
    c[~fits] = 0.0
    hi = _inverse(h, g, c)
    hg = np.einsum("kij,kj->ki", hi, g)
    hc = np.einsum("kij,kjl->kil", hi, c)
    w = fits.astype(np.float64)[:, None]
    gg = np.array([np.sum(w * jg[i] * e) for i in range(m)])
    hh = np.array([[np.sum(w * jg[i] * jg[j]) for j in range(m)] for i in range(m)])
    lhs = hh - np.einsum("kim,kil->ml", c, hc)
    rhs = gg - np.einsum("kim,ki->m", c, hg)
    if m == 1:
        # one coefficient (a blur constant along the string): LAPACK's solve of a 1 x 1
        # system is this division, at a tenth of its call's cost
        with np.errstate(divide="ignore", invalid="ignore"):
            dc = rhs / (lhs[0] + 1e-12)
    else:
        try:
            dc = np.linalg.solve(lhs + 1e-12 * np.eye(m), rhs)
        except np.linalg.LinAlgError:
            dc = np.zeros(m)
    if not np.isfinite(dc).all():
        dc = np.zeros(m)
    # a step of the blur at most 30 % of it, and never below a pixel's own
    lim = 0.3 * float(coef[0])
    dc = np.maximum(np.clip(dc, -lim, lim), PIXEL_BLUR_PX - coef)
    dp = hg - np.einsum("kil,l->ki", hc, dc)
    dp[:, :2] = np.clip(dp[:, :2], -0.5, 0.5)
    moved = max(float(np.max(np.abs(dp[fits, :2]), initial=0.0)), float(np.max(np.abs(dc))))
    return (lft + dp[:, 0], r + dp[:, 1], np.maximum(depth + dp[:, 2], 1e-6), coef + dc, moved)


def _row_step(d: np.ndarray, x: np.ndarray, lft: np.ndarray, r: np.ndarray, depth: np.ndarray,
              s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """One Gauss-Newton step on every row's (l, r, depth), the blur held."""
    bar, dl, dr, _ = _basis(x, lft, r, s, blur=False)
    e = d - depth[:, None] * bar
    jr = (depth[:, None] * dl, depth[:, None] * dr, bar)
    h = np.empty((len(lft), 3, 3))
    g = np.empty((len(lft), 3))
    for i in range(3):
        g[:, i] = np.einsum("ij,ij->i", jr[i], e)
        for j in range(i, 3):
            h[:, i, j] = h[:, j, i] = np.einsum("ij,ij->i", jr[i], jr[j])
    dp = np.einsum("kij,kj->ki", _inverse(h, g), g)
    dp[:, :2] = np.clip(dp[:, :2], -0.5, 0.5)
    moved = float(np.max(np.abs(dp[:, :2])))
    return lft + dp[:, 0], r + dp[:, 1], np.maximum(depth + dp[:, 2], 1e-6), moved


def _edges_step(d: np.ndarray, x: np.ndarray, lft: np.ndarray, r: np.ndarray, depth: np.ndarray,
                s: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """One Gauss-Newton step on every row's two edges, depth and blur held."""
    bar, dl, dr, _ = _basis(x, lft, r, s, blur=False)
    e = d - depth[:, None] * bar
    a, b = depth[:, None] * dl, depth[:, None] * dr
    haa, hab, hbb = (np.einsum("ij,ij->i", a, a), np.einsum("ij,ij->i", a, b),
                     np.einsum("ij,ij->i", b, b))
    ga, gb = np.einsum("ij,ij->i", a, e), np.einsum("ij,ij->i", b, e)
    det = haa * hbb - hab * hab
    det = np.where(np.abs(det) > 1e-18, det, np.inf)
    step_l = np.clip((hbb * ga - hab * gb) / det, -0.5, 0.5)
    step_r = np.clip((haa * gb - hab * ga) / det, -0.5, 0.5)
    moved = max(float(np.max(np.abs(step_l))), float(np.max(np.abs(step_r))))
    return lft + step_l, r + step_r, moved
