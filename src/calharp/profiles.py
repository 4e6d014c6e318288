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

from collections.abc import Callable, Sequence
from dataclasses import field

import cv2
import numpy as np

from ._record import record
from ._stats import median, percentile, running_median, running_windows
from .lines import PIXEL_BLUR_PX

__all__ = ["SHARP_PX", "THIN_SIGMAS", "BarFit", "BarJob", "fit_bar", "fit_bars",
           "may_need_bar_fit", "needs_bar_fit"]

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


@record(frozen=True, eq=False)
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
    i = np.minimum(np.maximum(np.searchsorted(ts, t), 1), len(ts) - 1)
    near = np.minimum(np.abs(ts[i] - t), np.abs(ts[i - 1] - t)) <= 1.0
    return x, near


@record(frozen=True, eq=False)
class BarJob:
    """One string to fit (:func:`fit_bars`): the arguments of :func:`fit_bar` but the photo's.

    Attributes
    ----------
    edge_a, edge_b : ndarray of shape (K, 2)
        The string's two edges (Devernay's points), to start from.
    sigma0 : float
        Starting value of the profile's sigma, px.
    every : int
        Fit only one row in ``every``.
    start : BarFit or None
        A quick fit of the same string, to start from.
    """

    edge_a: np.ndarray
    edge_b: np.ndarray
    sigma0: float = 0.5
    every: int = 1
    start: BarFit | None = None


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
    return fit_bars(gray, [BarJob(edge_a, edge_b, sigma0=sigma0, every=every, start=start)],
                    dark=dark)[0]


def fit_bars(gray: np.ndarray, jobs: Sequence[BarJob], *, dark: bool = True
             ) -> list[BarFit | None]:
    """:func:`fit_bar` on several strings of a photo at once: the same fits (to round-off),
    each string's rows side by side in the same arrays, so that each step of the Gauss-Newton
    iterations costs one set of NumPy calls for all of them, not one per string; each string
    stops iterating when its own fit has converged, as it would alone.

    Parameters
    ----------
    gray : ndarray of shape (M, N)
        The photo, intensity units.
    jobs : sequence of BarJob
        The strings.
    dark : bool, optional
        Dark strings on a bright sheet (True) or bright ones on a dark sheet.

    Returns
    -------
    list of BarFit or None
        One per job, in their order (None as :func:`fit_bar` says).
    """
    img = np.ascontiguousarray(gray)
    preps = [_prepare(img, job, dark) for job in jobs]
    out: list[BarFit | None] = [None] * len(jobs)
    # strings with windows of one width share arrays
    groups: dict[int, list[_Prep]] = {}
    for p in preps:
        if p is not None:
            groups.setdefault(p.d.shape[1], []).append(p)
    for group in groups.values():
        _fit_rows(group)
    for i, p in enumerate(preps):
        if p is not None and not p.failed:
            out[i] = _finish(p)
    return out


@record(eq=False)
class _Prep:
    """One string's rows across it (:func:`fit_bars`), and its unknowns as they are fitted."""

    across_x: bool
    every: int
    t: np.ndarray
    lft0: np.ndarray
    r0: np.ndarray
    d: np.ndarray
    x: np.ndarray
    n_smooth: int
    reach: float
    noise: float
    coef: float
    started: bool
    lft: np.ndarray
    r: np.ndarray
    depth: np.ndarray
    failed: bool = False
    res: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sk: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _prepare(img: np.ndarray, job: BarJob, dark: bool) -> _Prep | None:
    """A string's profiles across it and the starting values of its fit (None: too few rows);
    ``img`` C-ordered."""
    flat = img.ravel()
    edge_a, edge_b, every, start = job.edge_a, job.edge_b, max(1, int(job.every)), job.start
    # the extents by columns (numpy's reductions over the rows of an (N, 2) array are ten
    # times slower)
    ext_a = [(float(edge_a[:, i].min()), float(edge_a[:, i].max())) for i in (0, 1)]
    ext_b = [(float(edge_b[:, i].min()), float(edge_b[:, i].max())) for i in (0, 1)]
    span = [max(ext_a[i][1], ext_b[i][1]) - min(ext_a[i][0], ext_b[i][0]) for i in (0, 1)]
    across_x = bool(span[1] >= span[0])
    ax = 1 if across_x else 0   # the coordinate along the string
    if not across_x:
        img = img.T
        edge_a, edge_b = edge_a[:, ::-1], edge_b[:, ::-1]
    lo = int(np.ceil(max(ext_a[ax][0], ext_b[ax][0])))
    hi = int(np.floor(min(ext_a[ax][1], ext_b[ax][1])))
    t = np.arange(lo, hi + 1, every, dtype=np.int64)
    if len(t) < _MIN_ROWS // every:
        return None
    xa, na = _along(edge_a, t.astype(np.float64))
    xb, nb = _along(edge_b, t.astype(np.float64))
    lft0, r0 = np.minimum(xa, xb), np.maximum(xa, xb)
    s = float(max(job.sigma0 if start is None else start.sigma_px, PIXEL_BLUR_PX))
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
    if ok.sum() < _MIN_ROWS // every:
        return None
    t, lft0, r0, cols = t[ok], lft0[ok], r0[ok], cols[ok]
    # the pixels by their flat indices in the photo (of which img is a view, transposed for a
    # string closer to horizontal): twice as fast as numpy's indexing by row and column
    st0, st1 = (v // img.itemsize for v in img.strides)
    prof = flat.take(t[:, None] * st0 + cols * st1).astype(np.float64)
    x = cols.astype(np.float64)
    # the sheet's first and last _PLATEAU_PX columns, the bar's between
    side_l, side_r = slice(None, _PLATEAU_PX), slice(-_PLATEAU_PX, None)
    core = slice(_PLATEAU_PX, -_PLATEAU_PX)
    n_smooth = max(1, _SMOOTH_ROWS // every)
    ml, mr = _row_mean(prof[:, side_l]), _row_mean(prof[:, side_r])
    bl = _running_median(ml, n_smooth)
    br = _running_median(mr, n_smooth)
    xl, xr = _row_mean(x[:, side_l]), _row_mean(x[:, side_r])
    sheet = bl[:, None] + ((br - bl) / (xr - xl))[:, None] * (x - xl[:, None])
    d = (sheet - prof) if dark else (prof - sheet)
    # Fortran-ordered, as numpy's indexing by a mask of columns gives them: the fit's
    # elementwise steps then run along the rows, and its sums over each row keep their order
    d, x = np.asfortranarray(d[:, core]), np.asfortranarray(x[:, core])
    # the sheet's own noise: the spread of its pixels beside the string, each side's row
    # mean removed (the columns gathered by masks: the layout, so the sum's order, of
    # numpy's fancy indexing)
    sides = np.concatenate([prof[:, k < -half] - ml[:, None], prof[:, k > half] - mr[:, None]],
                           axis=1)
    noise = float(np.sqrt(np.mean(sides**2) * _PLATEAU_PX / (_PLATEAU_PX - 1)))
    # the start: each row's centroid and mass (its width at the row's full depth), closer
    # to the edges than Devernay's points, which a thin string pushes apart (Gauss-Newton on
    # an erf converges from within about a blur of the edge)
    depth = np.maximum(d.max(axis=1), 1e-6)
    mass = np.maximum(d.sum(axis=1), 1e-6)
    centre = np.clip(np.einsum("ij,ij->i", d, x) / mass, lft0, r0)
    half_w = np.clip(0.5 * mass / depth, 0.25, 0.5 * (r0 - lft0) + 0.5)
    return _Prep(across_x=across_x, every=every, t=t, lft0=lft0, r0=r0, d=d, x=x,
                 n_smooth=n_smooth, reach=reach, noise=noise, coef=s, started=start is not None,
                 lft=centre - half_w, r=centre + half_w, depth=depth)


class _Rows:
    """The rows of several strings' fits one after the other, in the same arrays; strings
    leave as their iterations end (:meth:`leave`), their unknowns written back."""

    def __init__(self, preps: list[_Prep]) -> None:
        self.preps = preps
        self._stack()

    def _stack(self) -> None:
        ps = self.preps
        n = np.array([len(p.lft) for p in ps])
        self.starts = np.concatenate([[0], np.cumsum(n)[:-1]]).astype(np.intp)
        self.ends = self.starts + n
        self.sid = np.repeat(np.arange(len(ps)), n)
        one = len(ps) == 1
        self.d = ps[0].d if one else np.concatenate([p.d for p in ps])
        self.x = ps[0].x if one else np.concatenate([p.x for p in ps])
        self.lft = np.concatenate([p.lft for p in ps])
        self.r = np.concatenate([p.r for p in ps])
        self.depth = np.concatenate([p.depth for p in ps])
        self.coef = np.array([p.coef for p in ps])

    def blur(self) -> np.ndarray:
        """Each row's blur, its string's coefficient within bounds."""
        return np.clip(self.coef, PIXEL_BLUR_PX, 10.0)[self.sid]

    def most(self, v: np.ndarray) -> np.ndarray:
        """The largest of ``v`` (one value a row) over each string's rows (NaN if any is)."""
        return np.maximum.reduceat(v, self.starts)

    def total(self, v: np.ndarray) -> np.ndarray:
        """The sum of ``v`` (one value a row) over each string's rows."""
        return np.add.reduceat(v, self.starts)

    def each(self, v: np.ndarray) -> list[np.ndarray]:
        """``v`` (one value a row) cut into the strings' rows."""
        return [v[a:b] for a, b in zip(self.starts, self.ends, strict=True)]

    def leave(self, done: np.ndarray) -> bool:
        """Write back the unknowns of every string, drop those ``done``; whether any is left."""
        for i, p in enumerate(self.preps):
            a, b = self.starts[i], self.ends[i]
            p.lft, p.r, p.depth = self.lft[a:b], self.r[a:b], self.depth[a:b]
            p.coef = float(self.coef[i])
        if not done.any():
            return True
        self.preps = [p for p, dn in zip(self.preps, done, strict=True) if not dn]
        if self.preps:
            self._stack()
        return bool(self.preps)


def _fit_rows(preps: list[_Prep]) -> None:
    """The iterations of :func:`fit_bar` on strings whose windows have one width, together."""
    # the rows' own unknowns first, under the blur given, then all together
    started = [p for p in preps if p.started]
    if started:
        _settle(_Rows(started), _row_step)
    rows = _Rows(preps)
    for it in range(_JOINT_ITERATIONS):
        moved = _joint_step(rows)
        done = moved < _NEAR_PX
        # the profile is no bar (its blur grows past the window)
        failed = ~done & (rows.coef > np.array([p.reach for p in rows.preps]))
        for p, f in zip(rows.preps, failed, strict=True):
            p.failed = bool(f)
        if it == _JOINT_ITERATIONS - 1:
            done[:] = True
        if not rows.leave(done | failed):
            break
    preps = [p for p in preps if not p.failed]
    if not preps:
        return
    for p in preps:
        p.depth = _running_median(p.depth, p.n_smooth)
    _settle(_Rows(preps), _edges_step)
    # the final model, all strings together
    rows = _Rows(preps)
    sk = rows.blur()
    model = rows.depth[:, None] * _basis(rows.x, rows.lft, rows.r, sk, blur=False)[0]
    res = np.sqrt(np.mean((rows.d - model) ** 2, axis=1))
    for p, rp, sp in zip(preps, rows.each(res), rows.each(sk), strict=True):
        p.res, p.sk = rp, sp


def _settle(rows: _Rows, step: Callable[[_Rows, np.ndarray], np.ndarray]) -> None:
    """Steps of `step` under each string's blur until a string moves less than ``_NEAR_PX``
    (it then leaves the batch), ``_FINAL_ITERATIONS`` at most; the blur is read again for
    the strings left whenever one leaves."""
    sk = rows.blur()
    for it in range(_FINAL_ITERATIONS):
        moved = step(rows, sk)
        last = it == _FINAL_ITERATIONS - 1
        done = np.ones(len(moved), bool) if last else moved < _NEAR_PX
        if not rows.leave(done):
            break
        if done.any():
            sk = rows.blur()


def _finish(p: _Prep) -> BarFit | None:
    """A string's fit from its rows' (None: too few rows fit the model, or the string not)."""
    lft, r, res, depth = p.lft, p.r, p.res, p.depth
    good = (np.isfinite(lft) & np.isfinite(r) & (r - lft > 0.2)
            & (np.abs(lft - p.lft0) <= _MAX_MOVE_PX) & (np.abs(r - p.r0) <= _MAX_MOVE_PX)
            & (res <= 4.0 * median(res) + _FIT_FLOOR * median(depth)))
    if good.sum() < _MIN_ROWS // p.every:
        return None
    # the model must hold: the profile's residual within 1.5 times the sheet's own noise
    rms = float(np.sqrt(np.mean(res[good] ** 2)))
    if rms > _MAX_NOISE_RATIO * p.noise + _FIT_FLOOR * float(median(depth)):
        return None
    tt = p.t[good].astype(np.float64)
    left = np.column_stack([lft[good], tt])
    right = np.column_stack([r[good], tt])
    if not p.across_x:
        left, right = left[:, ::-1], right[:, ::-1]
    return BarFit(left=np.ascontiguousarray(left), right=np.ascontiguousarray(right),
                  sigma_px=float(median(p.sk[good])), width_px=float(median((r - lft)[good])),
                  rms=rms)


def _row_mean(a: np.ndarray) -> np.ndarray:
    """``a.mean(axis=1)`` of a few columns, summed one column after the other as numpy sums
    fewer than 8 (the same values to the bit, a third of the time: numpy's reductions
    along short rows are slow)."""
    out = a[:, 0] + a[:, 1]
    for j in range(2, a.shape[1]):
        out += a[:, j]
    out /= a.shape[1]
    return out


def _running_median(v: np.ndarray, n: int) -> np.ndarray:
    """Median of ``v`` over ``n`` neighbours (the end values repeated past the ends): a step
    of the sheet's light (a shadow's edge) stays a step."""
    h = n // 2
    if h == 0 or len(v) < 2:
        return v.copy()
    if np.isnan(v).any():
        return np.asarray(median(running_windows(v, 2 * h + 1), axis=1))
    # no NaN: the middle of each odd window, by one partition (median's own, less its search
    # for a NaN at the end: the same values to the bit)
    return running_median(v, 2 * h + 1)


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
    """``exp(-z^2 / 2) / sqrt(2 pi)``, in one buffer; the exponential by OpenCV's (vectorised,
    within an ulp of NumPy's, which is scalar on CPUs without AVX-512)."""
    g = -0.5 * z
    g *= z
    # OpenCV takes a C-ordered 2-D array: the transpose of a Fortran-ordered one
    flat = g if g.flags.c_contiguous else g.T
    cv2.exp(flat, dst=flat)
    g *= 1.0 / _SQRT_2PI
    return g


def _solve3(h: tuple[np.ndarray, ...], *rhs: list[np.ndarray]) -> list[list[np.ndarray]]:
    """Each row's symmetric 3 x 3 normal matrix ``h`` (its entries h00, h01, h02, h11, h12,
    h22, one array each) applied inverted to right-hand sides (lists of 3 arrays, the first
    the gradient), by its adjugate (a batched LAPACK call costs ten times more on such small
    matrices); a row whose matrix is not well conditioned (its bar out of reach of its
    samples) is held still: its inverse is the identity and its right-hand sides zero, in
    place. Each product's three terms are summed in the order numpy's (2.x) einsum takes
    ((0 + 2) + 1): the steps of ``einsum("kij,kj->ki", inverse, g)`` to the bit."""
    a, b, cc, d, e, f = h
    adj = [[d * f - e * e, cc * e - b * f, b * e - cc * d], [None, a * f - cc * cc, b * cc - a * e],
           [None, None, a * d - b * b]]
    adj[1][0], adj[2][0], adj[2][1] = adj[0][1], adj[0][2], adj[1][2]
    det = a * adj[0][0] + b * adj[0][1] + cc * adj[0][2]
    scale = (a + d + f) / 3.0
    g = rhs[0]
    with np.errstate(invalid="ignore", over="ignore"):
        ok = (np.isfinite(det) & np.isfinite(g[0]) & np.isfinite(g[1]) & np.isfinite(g[2])
              & (scale > 0) & (np.abs(det) > 1e-10 * np.abs(scale) ** 3))
    inv_det = np.where(ok, det, 1.0)
    inv = [[adj[i][j] / inv_det for j in range(3)] for i in range(3)]
    if not ok.all():
        bad = ~ok
        for i in range(3):
            for j in range(3):
                inv[i][j][bad] = 1.0 if i == j else 0.0
        for v in rhs:
            for x in v:
                x[bad] = 0.0
    return [[inv[i][0] * v[0] + inv[i][2] * v[2] + inv[i][1] * v[1] for i in range(3)]
            for v in rhs]


def _dot3(u: list[np.ndarray], v: list[np.ndarray]) -> np.ndarray:
    """Rows' dot products of 3-vectors held as 3 arrays, summed as numpy's einsum sums
    them (``einsum("ki,ki->k")`` to the bit)."""
    return u[0] * v[0] + u[2] * v[2] + u[1] * v[1]


def _joint_step(rows: _Rows) -> np.ndarray:
    """One Gauss-Newton step on every row's (l, r, depth) and its string's blur together,
    the rows' blocks eliminated (Schur complement) so each string's system is 1 x 1; the
    unknowns of ``rows`` updated; returns how far each string's step moved it."""
    d, x, lft, r, depth, sid = rows.d, rows.x, rows.lft, rows.r, rows.depth, rows.sid
    bar, dl, dr, ds = _basis(x, lft, r, rows.blur())
    assert ds is not None
    e = d - depth[:, None] * bar
    jr = (depth[:, None] * dl, depth[:, None] * dr, bar)   # the row's own unknowns
    jg = depth[:, None] * ds                               # the string's blur
    n = len(jr)
    hs = {(i, j): np.einsum("ij,ij->i", jr[i], jr[j]) for i in range(n) for j in range(i, n)}
    g = [np.einsum("ij,ij->i", jr[i], e) for i in range(n)]
    c = [np.einsum("ij,ij->i", jr[i], jg) for i in range(n)]
    # the rows the model does not fit (residual over 3 times the median: a shadow's edge
    # across the string, a frame in front of it) have no say in the string's blur
    res2 = np.einsum("ij,ij->i", e, e)
    cut = np.array([9.0 * median(v) + (_FIT_FLOOR * median(w)) ** 2 * e.shape[1]
                    for v, w in zip(rows.each(res2), rows.each(depth), strict=True)])
    fits = res2 <= cut[sid]
    for ci in c:
        ci[~fits] = 0.0
    hg, hc = _solve3((hs[0, 0], hs[0, 1], hs[0, 2], hs[1, 1], hs[1, 2], hs[2, 2]), g, c)
    w = fits.astype(np.float64)[:, None]
    gg = rows.total(np.einsum("ij,ij->i", w * jg, e))
    hh = rows.total(np.einsum("ij,ij->i", w * jg, jg))
    lhs = hh - rows.total(_dot3(c, hc))
    rhs = gg - rows.total(_dot3(c, hg))
    # one coefficient (a blur constant along the string): its 1 x 1 system a division
    with np.errstate(divide="ignore", invalid="ignore"):
        dc = rhs / (lhs + 1e-12)
    dc[~np.isfinite(dc)] = 0.0
    # a step of the blur at most 30 % of it, and never below a pixel's own
    coef = rows.coef
    lim = 0.3 * coef
    dc = np.maximum(np.clip(dc, -lim, lim), PIXEL_BLUR_PX - coef)
    dcs = dc[sid]
    step_l = np.clip(hg[0] - hc[0] * dcs, -0.5, 0.5)
    step_r = np.clip(hg[1] - hc[1] * dcs, -0.5, 0.5)
    step = np.maximum(np.abs(step_l), np.abs(step_r))
    step[~fits] = 0.0
    moved, dca = rows.most(step), np.abs(dc)
    rows.lft, rows.r = lft + step_l, r + step_r
    rows.depth = np.maximum(depth + (hg[2] - hc[2] * dcs), 1e-6)
    rows.coef = coef + dc
    return np.where(dca > moved, dca, moved)


def _row_step(rows: _Rows, s: np.ndarray) -> np.ndarray:
    """One Gauss-Newton step on every row's (l, r, depth), the blur ``s`` (a row's) held; the
    unknowns of ``rows`` updated; returns how far each string's step moved it."""
    d, x, lft, r, depth = rows.d, rows.x, rows.lft, rows.r, rows.depth
    bar, dl, dr, _ = _basis(x, lft, r, s, blur=False)
    e = d - depth[:, None] * bar
    jr = (depth[:, None] * dl, depth[:, None] * dr, bar)
    hs = {(i, j): np.einsum("ij,ij->i", jr[i], jr[j]) for i in range(3) for j in range(i, 3)}
    g = [np.einsum("ij,ij->i", jr[i], e) for i in range(3)]
    (step_l, step_r, step_d), = _solve3((hs[0, 0], hs[0, 1], hs[0, 2], hs[1, 1], hs[1, 2],
                                         hs[2, 2]), g)
    step_l, step_r = np.clip(step_l, -0.5, 0.5), np.clip(step_r, -0.5, 0.5)
    rows.lft, rows.r = lft + step_l, r + step_r
    rows.depth = np.maximum(depth + step_d, 1e-6)
    return rows.most(np.maximum(np.abs(step_l), np.abs(step_r)))


def _edges_step(rows: _Rows, s: np.ndarray) -> np.ndarray:
    """One Gauss-Newton step on every row's two edges, depth and blur held; the edges of
    ``rows`` updated; returns how far each string's step moved it."""
    d, x, lft, r, depth = rows.d, rows.x, rows.lft, rows.r, rows.depth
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
    rows.lft, rows.r = lft + step_l, r + step_r
    ml, mr = rows.most(np.abs(step_l)), rows.most(np.abs(step_r))
    return np.where(mr > ml, mr, ml)
