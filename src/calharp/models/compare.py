"""Comparing two distortion corrections modulo a homography of the corrected image.

Straightness cannot see a homography, so two fits (or a fit and the truth) may differ by one and
still both be right. `field_difference` removes the best homography (normalised DLT, then
Levenberg-Marquardt on the geometric error) before measuring the difference.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .base import DegenerateModelError, DistortionModel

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
    """Homography H minimising ``sum |dst - H(src)|^2``: normalised DLT, then LM refinement
    (`_refine_homography`, on the analytic Jacobian: no scipy import on calibrate's path).

    Parameters
    ----------
    src, dst : ndarray of shape (N, 2), N >= 4

    Returns
    -------
    ndarray of shape (3, 3), with H[2, 2] = 1
    """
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

    hn = np.append(_refine_homography(hn.ravel()[:8], a, b), 1.0).reshape(3, 3)
    h = np.linalg.inv(td) @ hn @ ts
    return h / h[2, 2]


def _homography_residuals(x: np.ndarray, a: np.ndarray, b: np.ndarray, want_jac: bool = True):
    """Residuals ``H(a) - b`` (2N,) of the homography ``x`` (8 entries, H[2, 2] = 1) and their
    Jacobian (2N, 8)."""
    w = x[6] * a[:, 0] + x[7] * a[:, 1] + 1.0
    u = (x[0] * a[:, 0] + x[1] * a[:, 1] + x[2]) / w
    v = (x[3] * a[:, 0] + x[4] * a[:, 1] + x[5]) / w
    r = np.column_stack([u - b[:, 0], v - b[:, 1]]).ravel()
    if not want_jac:
        return r, None
    jac = np.zeros((a.shape[0], 2, 8))
    ax, ay = a[:, 0] / w, a[:, 1] / w
    jac[:, 0, 0], jac[:, 0, 1], jac[:, 0, 2] = ax, ay, 1.0 / w
    jac[:, 1, 3], jac[:, 1, 4], jac[:, 1, 5] = ax, ay, 1.0 / w
    jac[:, 0, 6], jac[:, 0, 7] = -u * ax, -u * ay
    jac[:, 1, 6], jac[:, 1, 7] = -v * ax, -v * ay
    return r, jac.reshape(-1, 8)


def _refine_homography(x0: np.ndarray, a: np.ndarray, b: np.ndarray, *,
                       max_iter: int = 100) -> np.ndarray:
    """Levenberg-Marquardt on the geometric error ``sum |H(a) - b|^2`` from ``x0`` (normalised
    coordinates, so the 8 columns are comparable), until a step no longer lowers the cost by
    more than a part in 1e15."""
    x = np.asarray(x0, dtype=np.float64).copy()
    r, jac = _homography_residuals(x, a, b)
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(max_iter):
        jtj = jac.T @ jac
        grad = jac.T @ r
        diag = np.maximum(np.diag(jtj), 1e-300)
        while True:
            try:
                step = -np.linalg.solve(jtj + lam * np.diag(diag), grad)
            except np.linalg.LinAlgError:
                step = np.full(8, np.nan)
            new_r, _ = _homography_residuals(x + step, a, b, want_jac=False)
            new_cost = float(new_r @ new_r)
            if np.isfinite(new_cost) and new_cost <= cost:
                break
            lam *= 10.0
            if lam > 1e16:
                return x
        x = x + step
        gain = cost - new_cost
        r, jac = _homography_residuals(x, a, b)
        cost = float(r @ r)
        lam = max(lam / 10.0, 1e-15)
        if gain <= 1e-15 * max(cost, 1e-300) or not np.any(np.abs(step) > 1e-15 * (
                np.abs(x) + 1e-15)):
            break
    return x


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
        Max and RMS of ``|undistort_a(p) - H(undistort_b(p))|`` after fitting the best H,
        over the grid points both models correct.

    Raises
    ------
    DegenerateModelError
        Fewer than 4 grid points are corrected by both models (a homography needs 4).
    """
    w, h = image_size if image_size is not None else model_a.image_size
    nx, ny = (grid, grid) if isinstance(grid, int) else grid
    gx, gy = np.meshgrid(np.linspace(-0.5, w - 0.5, nx), np.linspace(-0.5, h - 0.5, ny))
    p = np.column_stack([gx.ravel(), gy.ravel()])
    qa = model_a.undistort(p)
    qb = model_b.undistort(p)
    ok = np.all(np.isfinite(qa), axis=1) & np.all(np.isfinite(qb), axis=1)
    if int(ok.sum()) < 4:
        raise DegenerateModelError(
            f"the two corrections are both defined at only {int(ok.sum())} of {ok.size} points "
            f"of the {w}x{h} frame; comparing them modulo a homography needs 4 (is one of "
            "them a correction of this frame?)")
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

