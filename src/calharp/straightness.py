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

from dataclasses import dataclass

import numpy as np

__all__ = ["LineFit", "smooth_points", "tls_fit", "gaussian_sigma"]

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


def _resample_uniform(points: np.ndarray, step: float) -> np.ndarray:
    x, y = np.ascontiguousarray(points[:, 0]), np.ascontiguousarray(points[:, 1])
    seg = np.hypot(np.diff(x), np.diff(y))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = int(np.floor(s[-1] / step + 1e-9)) + 1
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
    spacing = float(np.mean(np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))))
    if spacing <= 0:
        return pts[:1].copy()
    res = _resample_uniform(pts, spacing / m)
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


@dataclass(frozen=True)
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
    # (N, 2) array are several times slower)
    x, y = np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1])
    n = len(pts)
    cx, cy = float(np.add.reduce(x)) / n, float(np.add.reduce(y)) / n
    x = x - cx
    y = y - cy
    sxx, syy, sxy = float(x @ x), float(y @ y), float(x @ y)
    # the major axis of the 2x2 covariance, in closed form
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    direction = np.array([np.cos(theta), np.sin(theta)])
    if direction[1] < 0 or (direction[1] == 0 and direction[0] < 0):
        direction = -direction
    normal = np.array([-direction[1], direction[0]])
    r = x * normal[0] + y * normal[1]
    c = np.array([cx, cy])
    return LineFit(
        centroid=c,
        direction=direction,
        normal=normal,
        residuals_px=r,
        # from the residuals, not sqrt(w[0]): the small eigenvalue loses digits to cancellation
        rms_px=float(np.sqrt(np.mean(r * r))),
        max_px=float(np.max(np.abs(r))),
        peak_to_peak_px=float(np.max(r) - np.min(r)),
    )
