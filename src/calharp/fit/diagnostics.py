"""What the data cannot tell: frame coverage and the predicted uncertainty of the correction."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..models import DistortionModel
from ._lsq import residual_jac
from .lines import LineObs, pack_all

__all__ = ["coverage_map", "empty_cells", "homography_basis", "predicted_field_sigma",
           "remove_homography"]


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


def sigma_grid(image_size: Sequence[int], grid: tuple[int, int] = (25, 17)) -> np.ndarray:
    """The grid of `predicted_field_sigma`, photo pixels (G, 2), row by row from the top left
    (edges and corners included)."""
    w, h = image_size
    gx, gy = np.meshgrid(np.linspace(-0.5, w - 0.5, grid[0]), np.linspace(-0.5, h - 0.5, grid[1]))
    return np.column_stack([gx.ravel(), gy.ravel()])


def homography_basis(q: np.ndarray) -> np.ndarray:
    """First-order changes of the points `q` under a homography near the identity.

    Parameters
    ----------
    q : ndarray of shape (G, 2)
        Corrected points, pixels.

    Returns
    -------
    ndarray of shape (2G, 8)
        Rows 2i, 2i+1: the x and y change of ``q[i]`` per unit of each of the 8 parameters
        (``H = I + dH``, dH[2, 2] = 0), in coordinates normalised by the points' centroid and
        spread so that the columns are comparable.
    """
    c = q.mean(axis=0)
    s = float(np.sqrt(np.mean(np.sum((q - c) ** 2, axis=1)))) or 1.0
    x, y = ((q - c) / s).T
    one, zero = np.ones_like(x), np.zeros_like(x)
    bx = np.column_stack([x, y, one, zero, zero, zero, -x * x, -x * y])
    by = np.column_stack([zero, zero, zero, x, y, one, -x * y, -y * y])
    out = np.empty((2 * q.shape[0], 8))
    out[0::2], out[1::2] = bx * s, by * s
    return out


def remove_homography(q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """Changes `dq` of the points `q` less their least-squares homography part.

    Parameters
    ----------
    q : ndarray of shape (G, 2)
    dq : ndarray of shape (G, 2, K)
        K fields of changes of the points (e.g. one per parameter direction).

    Returns
    -------
    ndarray of shape (G, 2, K)
        Each field minus the first-order homography that best matches it over the G points
        (the linearisation of `calharp.models.field_difference`, which fits the homography
        on a grid of the frame the same way).
    """
    a = homography_basis(q)
    flat = dq.reshape(2 * q.shape[0], -1)
    qa, _ = np.linalg.qr(a)
    flat = flat - qa @ (qa.T @ flat)
    return flat.reshape(dq.shape)


def predicted_field_sigma(
    model: DistortionModel, lines: Sequence[LineObs], image_size: Sequence[int],
    *, grid: tuple[int, int] = (25, 17), sigma_px: float | None = None,
    free_names: Sequence[str] | None = None, modulo_homography: bool = True,
    simultaneous: bool = True,
) -> tuple[np.ndarray, float]:
    """First-order 1-sigma uncertainty of the corrected position over the frame, px.

    Propagates the point noise (estimated from the residuals unless `sigma_px` is given) through
    the fit's Jacobian: ``cov = sigma^2 (J^T J)^-1``, then ``|d q|`` at each grid point. By
    default the field is taken modulo a homography of the corrected image, in the gauge of
    `calharp.models.field_difference`: for every direction of the parameters, the homography
    that best matches its change of the corrected grid is removed before the change is counted.
    Straightness cannot see a homography, so parameters that trade against one (the centre,
    tangential and thin-prism terms) do not count as uncertain for what they trade; a
    configuration the lines do not constrain (for the polynomial: fewer than 4 orientations)
    still shows as a huge value. `free_names` restricts the parameters to those fitted
    (default: all).

    With `simultaneous` (default) the map is a band for the whole frame at once: the pointwise
    1-sigma scaled by the factor c for which the true field error stays within c times it at
    every grid point with probability 68.3% (c from `SIMULTANEOUS_DRAWS` draws of the fitted
    parameters' Gaussian, typically 1.3 to 2). Its maximum is then a 1-sigma of the largest
    error over the frame, the figure `field_difference` gives against the truth; the pointwise
    1-sigma alone is exceeded somewhere in the frame far more often than one time in three.

    Parameters
    ----------
    model : DistortionModel
    lines : sequence of LineObs
        The fitted lines (kept points only).
    image_size : (W, H)
    grid : (nx, ny)
        Grid points across and down the frame, edges and corners included.
    sigma_px : float, optional
        Point noise (default: from the residuals, degrees of freedom points - parameters -
        2 per line).
    free_names : sequence of str, optional
    modulo_homography : bool
        Remove each direction's homography part (default); False gives the raw propagation.
    simultaneous : bool
        Scale the map to a band for the whole frame (default), else pointwise 1-sigma.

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
    if not (np.all(np.isfinite(jac)) and np.all(np.isfinite(r))):
        # a fit that left the model's domain (non-finite corrected points or derivatives):
        # nothing is pinned down
        return np.full((grid[1], grid[0]), np.inf), noise
    norms = np.linalg.norm(jac, axis=0)
    norms[norms == 0] = 1.0
    jn = jac / norms
    w, v = np.linalg.eigh(jn.T @ jn)
    w = np.maximum(w, w.max() * 1e-15)  # a null direction shows as a huge, finite variance
    cov_half = (v / np.sqrt(w)) / norms[:, None]  # cov = noise^2 * cov_half @ cov_half.T
    g = sigma_grid(image_size, grid)
    qg, dg = model.dundistort_dparams(g, free)
    a = (dg.reshape(-1, dg.shape[2]) @ cov_half).reshape(dg.shape[0], 2, -1)
    if modulo_homography and np.all(np.isfinite(qg)):
        a = remove_homography(qg, a)
    sigma = np.sqrt(np.sum(a * a, axis=(1, 2)))
    if simultaneous:
        sigma = sigma * simultaneous_factor(a, sigma)
    return noise * sigma.reshape(grid[1], grid[0]), noise


SIMULTANEOUS_DRAWS = 400
"""Draws of the parameters used to find the factor of a simultaneous band (its 68.3% quantile
is then known to about 3%)."""


def simultaneous_factor(a: np.ndarray, sigma: np.ndarray, level: float = 0.6827,
                        draws: int = SIMULTANEOUS_DRAWS) -> float:
    """Factor c with P(max_g |a_g z| / sigma_g <= c) = `level`, z standard normal.

    Parameters
    ----------
    a : ndarray of shape (G, 2, K)
        The field's change per unit of K independent standard-normal directions.
    sigma : ndarray of shape (G,)
        Pointwise 1-sigma, ``sqrt(sum a_g^2)``.

    Returns
    -------
    float
        At least 1 (one point of the frame alone would give about 1 in 2-D).
    """
    ok = sigma > 0
    if not ok.any():
        return 1.0
    z = np.random.default_rng(0).standard_normal((a.shape[2], draws))
    ak = a[ok]
    e = (ak.reshape(-1, ak.shape[2]) @ z).reshape(ak.shape[0], 2, draws)
    ratio = np.sqrt(np.sum(e * e, axis=1)) / sigma[ok, None]
    return float(max(1.0, np.quantile(ratio.max(axis=0), level)))
