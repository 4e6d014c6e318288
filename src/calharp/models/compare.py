"""Comparing two distortion corrections modulo a homography of the corrected image.

Straightness cannot see a homography, so two fits (or a fit and the truth) may differ by one and
still both be right. `field_difference` removes the best homography (normalised DLT, then
Levenberg-Marquardt on the geometric error) before measuring the difference.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .base import DistortionModel

__all__ = ["FieldDifference", "apply_homography", "field_difference", "fit_homography"]


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FieldDifference:
    """Difference of two corrections after the best homography.

    Attributes
    ----------
    max_px, rms_px : float
        Max and RMS over the grid of ``|undistort_a(p) - H(undistort_b(p))|``.
    raw_max_px, raw_rms_px : float
        The same without the homography (H = identity).
    homography : ndarray of shape (3, 3)
        H, mapping b's corrected pixels to a's, normalised so that H[2, 2] = 1.
    n_points : int
        Grid points used.
    max_at_px : (float, float)
        The photo pixel (x, y) of the grid point where the difference is largest.
    """

    max_px: float
    rms_px: float
    raw_max_px: float
    raw_rms_px: float
    homography: np.ndarray
    n_points: int
    max_at_px: tuple[float, float] = (float("nan"), float("nan"))


def apply_homography(h: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply the 3x3 homography `h` to points (N, 2)."""
    w = h[2, 0] * p[:, 0] + h[2, 1] * p[:, 1] + h[2, 2]
    return np.column_stack([(h[0, 0] * p[:, 0] + h[0, 1] * p[:, 1] + h[0, 2]) / w,
                            (h[1, 0] * p[:, 0] + h[1, 1] * p[:, 1] + h[1, 2]) / w])


def fit_homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Homography H minimising ``sum |dst - H(src)|^2``: normalised DLT, then LM refinement.

    Parameters
    ----------
    src, dst : ndarray of shape (N, 2), N >= 4

    Returns
    -------
    ndarray of shape (3, 3), with H[2, 2] = 1
    """
    from scipy.optimize import least_squares  # 0.2 s to import: not on measure's path

    def norm_t(p):
        c = p.mean(axis=0)
        s = np.sqrt(2) / np.mean(np.hypot(*(p - c).T))
        return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])

    ts, td = norm_t(src), norm_t(dst)
    a = apply_homography(ts, src)
    b = apply_homography(td, dst)
    n = a.shape[0]
    m = np.zeros((2 * n, 9))
    m[0::2, 0:2], m[0::2, 2] = a, 1
    m[0::2, 6:8], m[0::2, 8] = -b[:, :1] * a, -b[:, 0]
    m[1::2, 3:5], m[1::2, 5] = a, 1
    m[1::2, 6:8], m[1::2, 8] = -b[:, 1:] * a, -b[:, 1]
    _, _, vt = np.linalg.svd(m, full_matrices=False)
    hn = vt[-1].reshape(3, 3)
    hn /= hn[2, 2]

    def res(x):
        hh = np.append(x, 1.0).reshape(3, 3)
        return (apply_homography(hh, a) - b).ravel()

    sol = least_squares(res, hn.ravel()[:8], method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    hn = np.append(sol.x, 1.0).reshape(3, 3)
    h = np.linalg.inv(td) @ hn @ ts
    return h / h[2, 2]


def field_difference(
    model_a: DistortionModel,
    model_b: DistortionModel,
    image_size: Sequence[int] | None = None,
    *,
    grid: int | tuple[int, int] = (71, 48),
) -> FieldDifference:
    """Compare two corrections modulo a homography of the corrected image.

    Parameters
    ----------
    model_a, model_b : DistortionModel
    image_size : (W, H), optional
        Frame to sample (default: model_a's image size).
    grid : int or (nx, ny)
        Grid points across and down the frame, edges and corners included.

    Returns
    -------
    FieldDifference
        Max and RMS of ``|undistort_a(p) - H(undistort_b(p))|`` after fitting the best H.
    """
    w, h = image_size if image_size is not None else model_a.image_size
    nx, ny = (grid, grid) if isinstance(grid, int) else grid
    gx, gy = np.meshgrid(np.linspace(-0.5, w - 0.5, nx), np.linspace(-0.5, h - 0.5, ny))
    p = np.column_stack([gx.ravel(), gy.ravel()])
    qa = model_a.undistort(p)
    qb = model_b.undistort(p)
    ok = np.all(np.isfinite(qa), axis=1) & np.all(np.isfinite(qb), axis=1)
    qa, qb = qa[ok], qb[ok]
    hmat = fit_homography(qb, qa)
    d = np.hypot(*(qa - apply_homography(hmat, qb)).T)
    d0 = np.hypot(*(qa - qb).T)
    at = p[ok][int(d.argmax())]
    return FieldDifference(
        max_px=float(d.max()), rms_px=float(np.sqrt(np.mean(d * d))),
        raw_max_px=float(d0.max()), raw_rms_px=float(np.sqrt(np.mean(d0 * d0))),
        homography=hmat, n_points=int(ok.sum()),
        max_at_px=(float(at[0]), float(at[1])),
    )

