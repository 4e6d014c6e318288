"""What the data cannot tell: frame coverage and the predicted uncertainty of the correction."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..models import DistortionModel
from ._lsq import residual_jac
from .lines import LineObs, pack_all

__all__ = ["coverage_map", "empty_cells", "predicted_field_sigma"]


def coverage_map(points: np.ndarray, image_size: Sequence[int],
                 cells: tuple[int, int] = (8, 6)) -> np.ndarray:
    """How many line points fall in each cell of a grid over the frame.

    Parameters
    ----------
    points : ndarray of shape (N, 2)
    image_size : (W, H)
    cells : (nx, ny)
        Grid size (8 x 6 by default).

    Returns
    -------
    ndarray of int, shape (ny, nx)
        Row 0 is the top of the frame.
    """
    w, h = image_size
    nx, ny = cells
    ix = np.clip(np.floor((points[:, 0] + 0.5) / w * nx).astype(int), 0, nx - 1)
    iy = np.clip(np.floor((points[:, 1] + 0.5) / h * ny).astype(int), 0, ny - 1)
    counts = np.zeros((ny, nx), dtype=int)
    np.add.at(counts, (iy, ix), 1)
    return counts


def empty_cells(counts: np.ndarray) -> list[tuple[int, int]]:
    """(col, row) of the cells of a coverage map without any point."""
    return [(int(c), int(r)) for r, c in zip(*np.nonzero(counts == 0), strict=True)]


def predicted_field_sigma(
    model: DistortionModel, lines: Sequence[LineObs], image_size: Sequence[int],
    *, grid: tuple[int, int] = (25, 17), sigma_px: float | None = None,
    free_names: Sequence[str] | None = None,
) -> tuple[np.ndarray, float]:
    """First-order 1-sigma uncertainty of the corrected position over the frame, px.

    Propagates the point noise (estimated from the residuals unless `sigma_px` is given) through
    the fit's Jacobian: ``cov = sigma^2 (J^T J)^-1``, then ``|d q|`` at each grid point. A
    configuration the lines do not constrain (for the polynomial: fewer than 4 orientations) shows
    as a huge value. `free_names` restricts the parameters to those fitted (default: all).

    Returns
    -------
    sigma_map : ndarray of shape (ny, nx)
        Root of the trace of the 2x2 covariance of the corrected point at each grid point.
    noise_px : float
        The point noise used.
    """
    pk = pack_all(list(lines))
    free = None
    if free_names is not None:
        free = np.array([model.param_names.index(n) for n in free_names])
    q, dq3 = model.dundistort_dparams(pk.points, free)
    r, jac = residual_jac(q, (dq3[:, 0, :].copy(), dq3[:, 1, :].copy()), pk)
    dof = max(r.size - jac.shape[1] - 2 * pk.n_lines, 1)
    noise = float(np.sqrt(r @ r / dof)) if sigma_px is None else float(sigma_px)
    norms = np.linalg.norm(jac, axis=0)
    norms[norms == 0] = 1.0
    jn = jac / norms
    w, v = np.linalg.eigh(jn.T @ jn)
    w = np.maximum(w, w.max() * 1e-15)  # a null direction shows as a huge, finite variance
    cov_half = (v / np.sqrt(w)) / norms[:, None]  # cov = noise^2 * cov_half @ cov_half.T
    w_, h_ = image_size
    gx, gy = np.meshgrid(np.linspace(-0.5, w_ - 0.5, grid[0]), np.linspace(-0.5, h_ - 0.5, grid[1]))
    g = np.column_stack([gx.ravel(), gy.ravel()])
    _, dg = model.dundistort_dparams(g, free)
    ax = dg[:, 0, :] @ cov_half
    ay = dg[:, 1, :] @ cov_half
    var = np.sum(ax * ax, axis=1) + np.sum(ay * ay, axis=1)
    return noise * np.sqrt(var).reshape(grid[1], grid[0]), noise
