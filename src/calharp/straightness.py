"""Smoothing of edge points along a line, and the straightness figures.

Follows sections 4.3 and 4.4 of the 2011 calibration-harp note (Tang, Grompone von Gioi, Monasse,
Morel): the edge points of one line are re-sampled uniformly along the line (step = mean spacing
/ m, linear interpolation), the x(s) and y(s) signals are convolved with a Gaussian of standard
deviation 0.8 sqrt(t^2 - 1) (in units of the original spacing), and every (m t)-th sample is
kept. The straightness of the resulting points is the RMS distance to their total-least-squares
line.

The kernel is truncated at 4 sigma (the reference code's 0.8 sigma truncation is not copied).
Near the ends of a line it is also truncated to the line and renormalised: the end samples
average the points on one side only, which keeps a straight line straight and averages their
noise as well (a point reflection about the end point would keep the end point's own, unsmoothed,
noise).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ._record import record
from ._stats import median

__all__ = ["LineFit", "NoiseSplit", "common_profiles", "cubic_interp", "flag_noisy_strings",
           "gaussian_sigma", "noise_ms", "separate_noise", "smooth_points",
           "smoothing_covariance", "tls_fit"]

KERNEL_TRUNCATE = 4.0


def gaussian_sigma(t: float) -> float:
    """Return the anti-aliasing Gaussian sigma 0.8 sqrt(t^2 - 1) for a sub-sampling factor t.

    Parameters
    ----------
    t : float
        Sub-sampling factor, ``t >= 1``.

    Returns
    -------
    float
        Sigma in units of the original point spacing (0 for ``t == 1``).

    Examples
    --------
    >>> round(gaussian_sigma(30), 3)
    23.987
    """
    if t < 1:
        raise ValueError(f"the sub-sampling factor t should be >= 1, got {t}")
    return 0.8 * float(np.sqrt(t * t - 1.0))


def _arc(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A polyline's x and y, its segments' lengths, and the arc length at each point."""
    x, y = np.ascontiguousarray(points[:, 0]), np.ascontiguousarray(points[:, 1])
    seg = np.hypot(np.diff(x), np.diff(y))
    return x, y, seg, np.concatenate([[0.0], np.cumsum(seg)])


def _n_samples(length: float, step: float) -> int:
    """Samples `step` apart that a polyline of this length holds."""
    return math.floor(length / step + 1e-9) + 1


def _resample_uniform(points: np.ndarray, step: float,
                      arc: tuple[np.ndarray, ...] | None = None) -> np.ndarray:
    x, y, seg, s = _arc(points) if arc is None else arc
    n = _n_samples(s[-1], step)
    # centre the samples on the polyline so both ends are treated alike
    start = 0.5 * (s[-1] - (n - 1) * step)
    si = start + step * np.arange(n)
    keep = np.concatenate([[True], seg > 0])
    return np.column_stack([np.interp(si, s[keep], x[keep]), np.interp(si, s[keep], y[keep])])


def smooth_points(points: np.ndarray, *, t: float = 30.0, m: int = 1) -> np.ndarray:
    """Re-sample, smooth and sub-sample the edge points of one line.

    Parameters
    ----------
    points : ndarray of shape (N, 2)
        Edge points ordered along the line, in pixels.
    t : float, optional
        Sub-sampling factor; the Gaussian has sigma ``0.8 sqrt(t^2 - 1)`` original spacings.
        ``t = 1`` keeps the re-sampled points unsmoothed.
    m : int, optional
        Over-sampling factor of the uniform re-sampling (step = mean spacing / m).

    Returns
    -------
    ndarray of shape (K, 2)
        The smoothed points, about ``N / t`` of them (at least one).

    Notes
    -----
    The Gaussian is applied to x(s) and y(s) separately, with the kernel truncated at
    4 sigma, and near the ends truncated to the line and renormalised.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points should have shape (N, 2), got {pts.shape}")
    if m < 1 or int(m) != m:
        raise ValueError(f"the re-sampling factor m should be a positive integer, got {m}")
    if len(pts) < 2:
        return pts.copy()
    arc = _arc(pts)  # the mean spacing (np.mean's sum and division) and the re-sampling
    spacing = float(np.add.reduce(arc[2])) / len(arc[2])
    if spacing <= 0:
        return pts[:1].copy()
    res = _resample_uniform(pts, spacing / m, arc)
    sigma = gaussian_sigma(t) * m
    step = max(1, int(round(m * t)))
    n = len(res)
    if sigma > 0:
        radius = int(np.ceil(KERNEL_TRUNCATE * sigma))
        k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
        k /= k.sum()
        zeros = np.zeros(radius)
        px = np.concatenate([zeros, res[:, 0], zeros])
        py = np.concatenate([zeros, res[:, 1], zeros])
        inside = np.concatenate([zeros, np.ones(n), zeros])
        start = ((n - 1) % step) // 2
        idx = np.arange(start, n, step)
        # direct evaluation at the kept samples only: cheaper than a full convolution (and
        # on 1-D vectors: gathering rows of an (N, 2) array is several times slower)
        win = idx[:, None] + np.arange(2 * radius + 1)[None, :]
        wsum = inside[win] @ k
        out = (px[win] @ k) / wsum, (py[win] @ k) / wsum
        return np.column_stack(out)
    start = ((n - 1) % step) // 2
    return res[start::step].copy()


def smoothing_covariance(points: np.ndarray, *, t: float = 30.0, m: int = 1,
                         keep_every: int = 1) -> np.ndarray:
    """Covariance of the points :func:`smooth_points` returns, for unit white noise across
    the line on each re-sampled point.

    Parameters
    ----------
    points : ndarray of shape (N, 2)
        The raw edge points, as given to :func:`smooth_points` with the same ``t`` and ``m``.
    keep_every : int, optional
        Of the smoothed points, one in ``keep_every`` (the first, then every
        ``keep_every``-th): their covariance only, the same values as the full matrix's
        ``[::keep_every, ::keep_every]``.

    Returns
    -------
    ndarray of shape (K, K)
        ``W W^T``, with ``W`` the weights of the smoothed samples on the re-sampled points:
        the smoothing's correlation along the line, and the larger noise of the end samples
        (their kernel truncated to the line) included.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 2:
        return np.eye(len(pts))[::keep_every, ::keep_every]
    arc = _arc(pts)
    spacing = float(np.add.reduce(arc[2])) / len(arc[2])
    if spacing <= 0:
        return np.eye(1)
    n = _n_samples(arc[3][-1], spacing / m)
    sigma = gaussian_sigma(t) * m
    step = max(1, int(round(m * t)))
    start = ((n - 1) % step) // 2
    idx = np.arange(start, n, step)[::keep_every]
    step *= keep_every  # between the samples kept
    if sigma <= 0:
        return np.eye(len(idx))
    # W is a band: each row holds 2 r + 1 weights around its sample (r the kernel's
    # truncation), so W W^T is computed from the band's rows (a 10 Mpx photo's lines hold
    # 5000 re-sampled points against a kernel of 193: the dense product cost 0.3 s a photo)
    r = int(np.ceil(KERNEL_TRUNCATE * sigma))
    off = np.arange(-r, r + 1)
    kernel = np.exp(-0.5 * (off / sigma) ** 2)
    w = np.broadcast_to(kernel, (len(idx), len(off))).copy()
    # only the rows whose band leaves the line (its ends) lose weights
    ends = np.flatnonzero((idx < r) | (idx > n - 1 - r))
    if ends.size:
        cols = idx[ends, None] + off[None, :]
        w[ends] = np.where((cols >= 0) & (cols < n), kernel[None, :], 0.0)
    w /= w.sum(axis=1, keepdims=True)
    k = len(idx)
    cov = np.zeros((k, k))
    flat = cov.reshape(-1)
    for lag in range(min(k, (2 * r) // step + 1)):
        shift = lag * step  # row a + lag's band starts shift columns after row a's
        v = np.einsum("ij,ij->i", w[:k - lag, shift:], w[lag:, :w.shape[1] - shift])
        # the lag-th diagonals above and below, as strided views of the matrix
        flat[lag:lag + (k - lag) * (k + 1):k + 1] = v
        flat[lag * k:lag * k + (k - lag) * (k + 1):k + 1] = v
    return cov


@record(frozen=True)
class LineFit:
    """Total-least-squares line through points, and the straightness figures.

    Attributes
    ----------
    centroid : ndarray of shape (2,)
        Centroid of the points (the TLS line passes through it).
    direction : ndarray of shape (2,)
        Unit direction of the line, with angle in [0, 180) degrees from the x axis (y down).
    normal : ndarray of shape (2,)
        Unit normal, ``(-direction[1], direction[0])``.
    residuals_px : ndarray of shape (N,)
        Signed distance of each point to the line along ``normal``.
    rms_px : float
        RMS distance to the line: the straightness S of the seed (sqrt of the smallest eigenvalue
        of the points' covariance).
    max_px : float
        Largest absolute distance.
    peak_to_peak_px : float
        Largest minus smallest signed distance.
    """

    centroid: np.ndarray
    direction: np.ndarray
    normal: np.ndarray
    residuals_px: np.ndarray
    rms_px: float
    max_px: float
    peak_to_peak_px: float

    def coordinates(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(abscissa along ``direction``, signed offset along ``normal``) of points, from the
        centroid (on the two coordinate vectors: faster than a product with (N, 2) rows)."""
        pts = np.asarray(points, dtype=np.float64)
        x, y = pts[:, 0] - self.centroid[0], pts[:, 1] - self.centroid[1]
        return (x * self.direction[0] + y * self.direction[1],
                x * self.normal[0] + y * self.normal[1])

    @property
    def angle_deg(self) -> float:
        """Angle of ``direction`` from the x axis, in [0, 180) degrees."""
        return float(np.degrees(np.arctan2(self.direction[1], self.direction[0])) % 180.0)


def tls_fit(points: np.ndarray) -> LineFit:
    """Fit the total-least-squares line to points and measure their straightness.

    Parameters
    ----------
    points : ndarray of shape (N, 2)
        At least two distinct points.

    Returns
    -------
    LineFit

    Examples
    --------
    >>> fit = tls_fit(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]]))
    >>> round(fit.rms_px, 4), round(fit.peak_to_peak_px, 4)
    (0.4714, 1.0)
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
        raise ValueError(f"points should have shape (N, 2) with N >= 2, got {pts.shape}")
    # on the two coordinates as contiguous vectors (numpy's reductions over the rows of an
    # (N, 2) array are several times slower), the 2 x 2 problem's scalars in Python floats
    # (math's atan2, cos, sin and sqrt are the C library's, as numpy's on a scalar: the same
    # values; numpy's scalar calls cost ten times more)
    x, y = np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1])
    n = len(pts)
    cx, cy = float(np.add.reduce(x)) / n, float(np.add.reduce(y)) / n
    x = x - cx
    y = y - cy
    sxx, syy, sxy = float(x @ x), float(y @ y), float(x @ y)
    # the major axis of the 2x2 covariance, in closed form
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    dx, dy = math.cos(theta), math.sin(theta)
    if dy < 0 or (dy == 0 and dx < 0):
        dx, dy = -dx, -dy
    r = x * -dy + y * dx
    # from the residuals, not sqrt(w[0]): the small eigenvalue loses digits to cancellation
    # (np.mean's sum divided by the count)
    rms = math.sqrt(float(np.add.reduce(r * r)) / n)
    hi, lo = float(np.maximum.reduce(r)), float(np.minimum.reduce(r))
    return LineFit(
        centroid=np.array([cx, cy]),
        direction=np.array([dx, dy]),
        normal=np.array([-dy, dx]),
        residuals_px=r,
        rms_px=rms,
        max_px=max(abs(hi), abs(lo)),
        peak_to_peak_px=hi - lo,
    )


#: highest degree of the trend removed from the half difference of a string's two edges: 1
#: takes out the string's mean width and its linear change (perspective, the harp's tilt), 2
#: the lens's change of magnification along the string (the square of the distance to the
#: centre), 3 and 4 what the vignetting's shading and a correction's higher terms add (on the
#: bundled photo the noise read 0.052 px with 2, 0.033 with 4, the same before and after
#: correction with 4 only; on synthetic harps 2, 3 and 4 agree to 5%)
NOISE_DETREND_DEG = 4
#: fewest common samples (after smoothing) for the noise of a string to be separated
MIN_SEPARATION_SAMPLES = 8
#: least fraction of the noise's variance the half difference's trend may leave: on a short
#: string the trend takes most of the smoothed noise with it, and the correction for it then
#: rests on the model of the noise's correlation (at t = 30, about 17 samples, 500 px)
MIN_NOISE_KEPT = 0.5


@record(frozen=True)
class NoiseSplit:
    """The straightness of one string split into the photo's noise and the lines' shape.

    Attributes
    ----------
    noise_px : float
        Noise of one edge after the smoothing (RMS over the two edges of the per-sample
        standard deviation of the smoothed points across the line), from the half difference
        of the two edges' residual profiles.
    noise_err_px : float
        Its standard error.
    shape_rms_px : float
        The straightness of the string with the noise taken out: the RMS distance of the
        noise-free centre line to its TLS line, ``sqrt(max(0, shape_ms_px2))``.
    shape_rms_err_px : float
        Its standard error, ``sqrt(max(0, ms) + se(ms)) - shape_rms_px`` (which reads
        ``sqrt(se)`` where the shape cannot be told from 0).
    shape_ms_px2 : float
        The unclipped estimate of the shape's mean square (negative when the noise exceeds
        the shape): the figure to pool, unbiased.
    shape_ms_err_px2 : float
        Its standard error.
    centre_ms_px2 : float
        Mean square of the measured centre profile about its line (noise included).
    n_samples : int
        Common samples of the two edges.
    n_independent : float
        Independent samples the noise estimate is worth (its degrees of freedom,
        ``tr(QR)^2 / tr((QR)^2)``, the smoothing's correlation accounted for).
    edge_correlation : float
        Correlation of the two edges' residual profiles about their own lines (shape
        included): near 1 where the shape dominates, near 0 where the noise does.
    raw_noise_var_px2 : float
        The noise variance of one edge's raw (re-sampled) points across the line, from which
        the noise of any other smoothing follows (:func:`noise_ms`).
    detrend_deg : int
        Degree of the trend removed from the half difference.
    left_out : bool
        Left out of the pooled figures: its noise is more than :data:`NOISE_OUTLIER` times
        the median of its photo's strings (:func:`flag_noisy_strings`).
    """

    noise_px: float
    noise_err_px: float
    shape_rms_px: float
    shape_rms_err_px: float
    shape_ms_px2: float
    shape_ms_err_px2: float
    centre_ms_px2: float
    n_samples: int
    n_independent: float
    edge_correlation: float
    raw_noise_var_px2: float = float("nan")
    left_out: bool = False
    detrend_deg: int = NOISE_DETREND_DEG

    def to_dict(self) -> dict[str, float | int]:
        return {"noise_px": self.noise_px, "noise_err_px": self.noise_err_px,
                "shape_rms_px": self.shape_rms_px, "shape_rms_err_px": self.shape_rms_err_px,
                "shape_ms_px2": self.shape_ms_px2, "shape_ms_err_px2": self.shape_ms_err_px2,
                "n_samples": self.n_samples, "n_independent": round(self.n_independent, 2),
                "edge_correlation": round(self.edge_correlation, 4),
                "detrend_deg": self.detrend_deg, "left_out": self.left_out}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NoiseSplit:
        return cls(noise_px=float(d["noise_px"]), noise_err_px=float(d["noise_err_px"]),
                   shape_rms_px=float(d["shape_rms_px"]),
                   shape_rms_err_px=float(d["shape_rms_err_px"]),
                   shape_ms_px2=float(d["shape_ms_px2"]),
                   shape_ms_err_px2=float(d["shape_ms_err_px2"]),
                   centre_ms_px2=float(d.get("centre_ms_px2", np.nan)),
                   n_samples=int(d["n_samples"]), n_independent=float(d["n_independent"]),
                   edge_correlation=float(d["edge_correlation"]),
                   raw_noise_var_px2=float(d.get("raw_noise_var_px2", np.nan)),
                   left_out=bool(d.get("left_out", False)),
                   detrend_deg=int(d.get("detrend_deg", NOISE_DETREND_DEG)))


def noise_ms(raw_points: np.ndarray, raw_var_px2: float, *, t: float = 30.0, m: int = 1,
             keep_every: int = 1) -> tuple[float, int, float]:
    """The part of a line's mean square about its TLS line that its noise makes.

    Parameters
    ----------
    raw_points : ndarray of shape (N, 2)
        The line's raw points.
    raw_var_px2 : float
        Their noise variance across the line (:attr:`NoiseSplit.raw_noise_var_px2` for an
        edge, half of it for a string's centre line).
    t, m : float, int
        The smoothing (:func:`smooth_points`).
    keep_every : int
        Of the smoothed points, one in ``keep_every`` is kept (as ``calibrate`` fits them).

    Returns
    -------
    ms : float
        ``raw_var_px2 tr(Q R) / K`` for the ``K`` points kept, ``R`` their covariance
        (:func:`smoothing_covariance`) and ``Q`` the projector that removes a line: what a
        figure computed as the RMS about the line holds of noise, in px^2 (NaN for fewer
        than 3 points).
    k : int
        ``K``, the points kept.
    var : float
        The variance of a mean square of such noise about the line (Gaussian noise:
        ``2 raw_var_px2^2 tr((Q R)^2) / K^2``), px^4.
    """
    r = smoothing_covariance(raw_points, t=t, m=m, keep_every=keep_every)
    k = len(r)
    if k < 3:
        return float("nan"), k, float("nan")
    t1, t11 = _projected_traces(r, _poly_basis(np.linspace(-1.0, 1.0, k), 1))
    v = float(raw_var_px2)
    return v * t1 / k, k, 2.0 * v * v * t11 / k**2


#: a string whose noise is this many times the median of its photo's is left out of the pooled
#: figures: the two edges of a string see the same noise as the others (the same photo, SNR,
#: blur, within the vignetting's 1.5x), so a half difference far above it holds more than
#: noise: a width that varies (a twisted or fuzzy string, an edge in a shadow)
NOISE_OUTLIER = 3.0


def flag_noisy_strings(splits: list[NoiseSplit | None]) -> list[NoiseSplit | None]:
    """The splits of one photo's strings with ``left_out`` set where the noise is more than
    :data:`NOISE_OUTLIER` times the median (with three strings or more)."""
    from dataclasses import replace

    got = [sp.noise_px for sp in splits if sp is not None]
    if len(got) < 3:
        return list(splits)
    limit = NOISE_OUTLIER * float(median(got))
    return [sp if sp is None or sp.noise_px <= limit else replace(sp, left_out=True)
            for sp in splits]


def _poly_basis(u: np.ndarray, deg: int) -> np.ndarray:
    """An orthonormal basis (N, deg + 1) of the polynomials of degree ``deg`` at ``u``, the
    Q of the QR of their Legendre Vandermonde matrix (``I - V V^T`` projects the
    polynomials out); for a lower degree ``d`` its first ``d + 1`` columns serve (they are
    the Q of the first ``d + 1`` columns).

    NumPy's ``legvander(u, deg)`` step for step, without the import of numpy.polynomial
    (30 ms of a fresh process)."""
    x = np.array(u, ndmin=1) + 0.0
    v = np.empty((deg + 1,) + x.shape, dtype=x.dtype)
    v[0] = x * 0 + 1
    if deg > 0:
        v[1] = x
        for i in range(2, deg + 1):
            v[i] = (v[i - 1] * x * (2 * i - 1) - v[i - 2] * (i - 1)) / i
    q, _ = np.linalg.qr(np.moveaxis(v, 0, -1))
    return q


def _projected_traces(r: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    """``tr(Q R)`` and ``tr((Q R)^2)`` for a symmetric ``R`` and ``Q = I - V V^T`` (``V``
    orthonormal columns), without forming ``Q``: with ``W = R V`` and ``A = V^T W``, they
    are ``tr R - tr A`` and ``|R|^2 - 2 |W|^2 + |A|^2`` (Frobenius norms)."""
    w = r @ v
    a = v.T @ w
    return (float(np.trace(r)) - float(np.trace(a)),
            float(np.sum(r * r)) - 2.0 * float(np.sum(w * w)) + float(np.sum(a * a)))


def _project(v: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``(I - V V^T) x`` (``V`` orthonormal columns)."""
    return x - v @ (v.T @ x)


def cubic_interp(x: np.ndarray, y: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """The natural cubic spline through ``(x, y)`` (``x`` increasing) at ``xi`` in its range.

    In numpy (a dense solve for the second derivatives: a string has at most a few hundred
    smoothed samples), so that measuring needs no scipy.

    Examples
    --------
    >>> x = np.arange(6.0)
    >>> float(cubic_interp(x, 2 * x + 1, np.array([2.5]))[0])
    6.0
    """
    x, y, xi = (np.asarray(v, dtype=np.float64) for v in (x, y, xi))
    n = len(x)
    h = np.diff(x)
    m = np.zeros(n)
    if n > 2:
        a = np.zeros((n - 2, n - 2))
        i = np.arange(n - 2)
        a[i, i] = 2.0 * (h[:-1] + h[1:])
        a[i[1:], i[:-1]] = h[1:-1]
        a[i[:-1], i[1:]] = h[1:-1]
        rhs = 6.0 * (np.diff(y[1:]) / h[1:] - np.diff(y[:-1]) / h[:-1])
        m[1:-1] = np.linalg.solve(a, rhs)
    k = np.clip(np.searchsorted(x, xi, side="right") - 1, 0, n - 2)
    hk = h[k]
    u, v = x[k + 1] - xi, xi - x[k]
    return ((m[k] * u**3 + m[k + 1] * v**3) / (6.0 * hk)
            + (y[k] / hk - m[k] * hk / 6.0) * u + (y[k + 1] / hk - m[k + 1] * hk / 6.0) * v)


def common_profiles(a: np.ndarray, b: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The residual profiles of two edges of one string on a common parametrisation.

    Parameters
    ----------
    a, b : ndarray of shape (K, 2)
        The smoothed points of the two edges, ordered along the string.

    Returns
    -------
    (s, ra, rb, index) or None
        The abscissae along the TLS line of both edges' points together (one line, so that
        both profiles are offsets across the same direction), at ``a``'s samples inside the
        stretch both edges cover, give or take half of ``b``'s spacing (``a[index]``, in
        order along the line), and the two edges' signed offsets there (``b``'s by cubic
        interpolation between its own samples, its end pieces carried on by up to half a
        spacing); None when they share fewer than :data:`MIN_SEPARATION_SAMPLES` samples.
    """
    if len(a) < MIN_SEPARATION_SAMPLES or len(b) < MIN_SEPARATION_SAMPLES:
        return None
    f = tls_fit(np.concatenate([a, b]))
    sa, ra = f.coordinates(a)
    sb, rb = f.coordinates(b)
    oa, ob = np.argsort(sa), np.argsort(sb)
    sa, ra, sb, rb = sa[oa], ra[oa], sb[ob], rb[ob]
    keep = np.concatenate([[True], np.diff(sb) > 1e-9])
    sb, rb = sb[keep], rb[keep]
    if len(sb) < 4:
        return None
    # b's samples are where a's are give or take half a spacing: a's end samples are kept when
    # b's end only a little short of them (its end piece carried on), since the ends weigh
    # most in a bent line's figure
    reach = 0.5 * float(median(np.diff(sb)))
    inside = (sa >= sb[0] - reach) & (sa <= sb[-1] + reach)
    if inside.sum() < MIN_SEPARATION_SAMPLES:
        return None
    s = sa[inside]
    return s, ra[inside], cubic_interp(sb, rb, s), oa[inside]


def separate_noise(a: np.ndarray, b: np.ndarray, *, cov: np.ndarray | None = None,
                   corr_px: float | None = None, detrend_deg: int = NOISE_DETREND_DEG
                   ) -> NoiseSplit | None:
    """Split the straightness of a string into the noise of its edges and its shape.

    Parameters
    ----------
    a, b : ndarray of shape (K, 2)
        The smoothed points of the string's two edges (:func:`smooth_points`, the same
        parameters for both), ordered along the string.
    cov : ndarray of shape (K, K), optional
        Covariance of ``a``'s smoothed samples for unit raw noise
        (:func:`smoothing_covariance`); ``b``'s is taken the same at the common samples.
    corr_px : float, optional
        Without ``cov``: the smoothed noise is taken stationary, with the correlation
        ``exp(-lag^2 / (4 corr_px^2))`` of white noise smoothed by a Gaussian of sigma
        ``corr_px`` (px) and unit variance.
    detrend_deg : int, optional
        Highest degree of the trend removed from the half difference
        (:data:`NOISE_DETREND_DEG`); a lower one (down to 2) on a string too short for it to
        leave :data:`MIN_NOISE_KEPT` of the noise.

    Returns
    -------
    NoiseSplit or None
        None when the two edges share too few samples: fewer than
        :data:`MIN_SEPARATION_SAMPLES`, or so few that the half difference's trend would take
        more than ``1 - MIN_NOISE_KEPT`` of the noise with it.

    Notes
    -----
    On the common samples ``s_k``, ``c = (ra + rb) / 2`` (the centre profile) and
    ``d = (ra - rb) / 2`` (the half difference). With independent edge noise of covariance
    ``s2 R`` on each edge, the noise of ``c`` and of ``d`` both have covariance
    ``(s2 / 2) R``; the shape is in ``c`` only, the width in ``d`` only. With ``Q1`` and
    ``Q2`` the projectors removing polynomials of degree 1 (the TLS line) and
    ``detrend_deg`` (the width's trend), ``E |Q2 d|^2 = (s2 / 2) tr(Q2 R)`` and
    ``E |Q1 c|^2 = |Q1 shape|^2 + (s2 / 2) tr(Q1 R)``: both traces are known, so both the
    noise and the shape's mean square come out unbiased (``docs/method.md``, section 6b).
    """
    prof = common_profiles(a, b)
    if prof is None:
        return None
    s, ra, rb, inside = prof
    n = len(s)
    span = max(float(s[-1] - s[0]), 1e-9)
    u = 2.0 * (s - s[0]) / span - 1.0
    if cov is not None:
        rho = np.asarray(cov, dtype=np.float64)[np.ix_(inside, inside)]
    else:
        if corr_px is None:
            raise ValueError("separate_noise needs cov or corr_px")
        lag = s[:, None] - s[None, :]
        rho = np.exp(-0.25 * (lag / max(float(corr_px), 1e-6)) ** 2)
    # the projectors Q = I - V V^T through their bases V only (N x N products avoided)
    basis = _poly_basis(u, max(detrend_deg, 1))
    v1 = basis[:, :2]
    tr_rho = float(np.trace(rho))
    for deg in range(detrend_deg, min(detrend_deg, 2) - 1, -1):
        if n <= deg + 2:
            continue
        v2 = basis[:, :deg + 1]
        t2, t22 = _projected_traces(rho, v2)
        if t2 >= MIN_NOISE_KEPT * tr_rho:
            break
    else:
        return None
    c = _project(v1, 0.5 * (ra + rb))
    d = _project(v2, 0.5 * (ra - rb))
    t1, t11 = _projected_traces(rho, v1)
    cms, dms = float(c @ c) / n, float(d @ d) / n
    var_n = dms * n / t2  # the noise of c and d, per unit of R (s2 / 2)
    shape_ms = cms - var_n * t1 / n
    # Gaussian noise: var |Q d|^2 = 2 var_n^2 tr((QR)^2); the shape adds 4 var_n c'QRQc
    sig = max(shape_ms, 0.0) / max(cms, 1e-300)
    var_c = (2.0 * var_n**2 * t11 + 4.0 * var_n * sig * float(c @ rho @ c)) / n**2
    var_d = 2.0 * var_n**2 * t22 / n**2
    shape_var = var_c + (t1 / t2) ** 2 * var_d
    shape_se = float(np.sqrt(max(shape_var, 0.0)))
    shape_rms = float(np.sqrt(max(shape_ms, 0.0)))
    nu = t2**2 / max(t22, 1e-300)
    noise = float(np.sqrt(2.0 * var_n * tr_rho / n))
    qa, qb = _project(v1, ra), _project(v1, rb)
    den = float(np.sqrt((qa @ qa) * (qb @ qb)))
    return NoiseSplit(
        noise_px=noise, noise_err_px=noise / np.sqrt(2.0 * nu),
        shape_rms_px=shape_rms,
        shape_rms_err_px=float(np.sqrt(max(shape_ms, 0.0) + shape_se)) - shape_rms,
        shape_ms_px2=float(shape_ms), shape_ms_err_px2=shape_se, centre_ms_px2=cms,
        n_samples=n, n_independent=float(nu),
        edge_correlation=float(qa @ qb) / den if den > 0 else 0.0,
        raw_noise_var_px2=2.0 * var_n, detrend_deg=deg)
