"""Plumb-line estimation of a distortion model from lines that should be straight.

Each observed line is a set of photo points (N, 2). The model's ``undistort`` is fitted so that,
for every line, the corrected points lie on a straight line; the line's orientation and offset are
nuisance parameters eliminated inside the residual (total least squares on the corrected points,
variable projection). The residual of a point is its signed distance, in pixels, to its line's TLS
line.

For the polynomial model (the method of Tang, Grompone von Gioi, Monasse and Morel):

1. Levenberg-Marquardt over degrees 3, 5, ..., d, each started from the previous; the Jacobian is
   analytic (the corrected point is linear in the coefficients).
2. A linear refinement: fix each line's normal, solve linear least squares for the coefficients and
   one offset per line, re-estimate the normals by TLS; repeat until the RMS changes by less than
   0.001 px.
3. Outlier lines (robust line RMS far above the others, MAD-based) and then outlier points are
   dropped, and the fit is repeated; what was dropped is reported.

The other models (radial, division, opencv) have few parameters and are fitted by the same
Levenberg-Marquardt (on the normal equations, with analytic parameter derivatives).

What the data cannot tell:

- Straightness is blind to homographies of the corrected image: the polynomial is defined modulo
  a homography (see `calharp.models.PolyModel` for the gauge), and two fits must be compared with
  `field_difference`, never coefficient by coefficient.
- With one orientation the model is unconstrained across the strings (refused unless allowed);
  a polynomial needs at least 4 orientations: three families of parallel lines can be kept
  straight by maps that are not homographies (measured here: fits on 0/90, 0/45/90 or 45/90/135
  deg lines are off by pixels to hundreds of pixels away from the lines, while their own lines
  reach the noise). The fit warns, and reports the predicted 1-sigma uncertainty of the
  correction over the frame (`predicted_field_sigma`), which shows any such gap.

References
----------
Z. Tang, R. Grompone von Gioi, P. Monasse, J.-M. Morel, "A Precision Analysis of Camera Distortion
Models", IEEE TIP 26(6), 2017, doi:10.1109/TIP.2017.2686001.
"""

from __future__ import annotations

import time
import warnings as _warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .models import DistortionModel, DivisionModel, OpenCVModel, PolyModel, RadialModel
from .models._lsq import Packed, blas_limits, lm, residual_jac, solve_normal, tls
from .models.compare import FieldDifference, field_difference, fit_homography

__all__ = [
    "CrossValidation",
    "CrossValidationRow",
    "FieldDifference",
    "FitResult",
    "LineObs",
    "Straightness",
    "coverage_map",
    "cross_validate",
    "field_difference",
    "fit_homography",
    "fit_model",
    "orientation_groups",
    "predicted_field_sigma",
    "straightness",
]

HOMOGRAPHY_NOTE = (
    "straightness cannot see a homography of the corrected image: the fitted model is defined "
    "modulo a homography (poly: affine part fixed to the identity and 2 projective terms fixed by "
    "a[u^2] + b[uv] = 0, a[uv] + b[v^2] = 0); compare models with field_difference"
)


# ----------------------------------------------------------------------------------------------
# Input
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LineObs:
    """One observed line: photo points that should be collinear once corrected.

    Attributes
    ----------
    points : ndarray of shape (N, 2)
        Photo points in pixels (float64).
    image : int
        Index of the photo the line comes from.
    weight : float
        Weight of the line's residuals in the fit (1 by default).
    label : str, optional
        Free text carried into the reports (e.g. "photo 2, string 17, left edge").
    """

    points: np.ndarray
    image: int = 0
    weight: float = 1.0
    label: str | None = None


def _as_lines(lines: Iterable[Any]) -> list[LineObs]:
    out = []
    for i, item in enumerate(lines):
        if isinstance(item, LineObs):
            obs = item
        elif isinstance(item, tuple) and len(item) == 2 and np.ndim(item[1]) == 0:
            obs = LineObs(item[0], int(item[1]))
        else:
            obs = LineObs(item)
        pts = np.asarray(obs.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"line {i}: points should have shape (N, 2), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError(f"line {i}: points should be finite")
        if not obs.weight > 0:
            raise ValueError(f"line {i}: weight should be > 0, got {obs.weight}")
        out.append(LineObs(pts, int(obs.image), float(obs.weight), obs.label))
    if not out:
        raise ValueError("no lines given")
    return out


# ----------------------------------------------------------------------------------------------
# Straightness figures
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Straightness:
    """Straightness of a set of lines, in pixels.

    Attributes
    ----------
    rms_px : float
        RMS distance of all points to their lines' TLS lines (pooled over points).
    mean_line_rms_px : float
        Mean over lines of each line's RMS.
    max_abs_px : float
        Largest absolute distance.
    ptp_rms_px : float
        RMS over lines of each line's peak-to-peak residual (the JOSA "d_max").
    line_rms_px : ndarray of shape (L,)
    n_points : int
    """

    rms_px: float
    mean_line_rms_px: float
    max_abs_px: float
    ptp_rms_px: float
    line_rms_px: np.ndarray
    n_points: int


def _straightness_from_residuals(r: np.ndarray, lid: np.ndarray, n_lines: int) -> Straightness:
    cnt = np.bincount(lid, minlength=n_lines)
    line_rms = np.sqrt(np.bincount(lid, r * r, n_lines) / np.maximum(cnt, 1))
    hi = np.full(n_lines, -np.inf)
    lo = np.full(n_lines, np.inf)
    np.maximum.at(hi, lid, r)
    np.minimum.at(lo, lid, r)
    return Straightness(
        rms_px=float(np.sqrt(np.mean(r * r))),
        mean_line_rms_px=float(line_rms.mean()),
        max_abs_px=float(np.abs(r).max()),
        ptp_rms_px=float(np.sqrt(np.mean((hi - lo) ** 2))),
        line_rms_px=line_rms,
        n_points=int(r.size),
    )


def straightness(lines: Iterable[Any], model: DistortionModel | None = None) -> Straightness:
    """Straightness of lines, raw or corrected by `model`.

    Parameters
    ----------
    lines : sequence of LineObs, (points, image) or (N, 2) arrays
    model : DistortionModel, optional
        Correct the points with ``model.undistort`` first.

    Returns
    -------
    Straightness
    """
    obs = _as_lines(lines)
    for i, o in enumerate(obs):
        if o.points.shape[0] < 3:
            raise ValueError(f"line {i}: at least 3 points are needed, got {o.points.shape[0]}")
    pk = Packed(obs, range(len(obs)), {i: np.ones(len(o.points), bool) for i, o in enumerate(obs)})
    q = pk.points if model is None else model.undistort(pk.points)
    _, _, r, _, _ = tls(q, pk)
    return _straightness_from_residuals(r, pk.lid, pk.n_lines)


# ----------------------------------------------------------------------------------------------
# Diagnostics
# ----------------------------------------------------------------------------------------------
def coverage_map(
    points: np.ndarray, image_size: Sequence[int], cells: tuple[int, int] = (8, 6)
) -> tuple[np.ndarray, str]:
    """How many line points fall in each cell of a grid over the frame.

    Parameters
    ----------
    points : ndarray of shape (N, 2)
    image_size : (W, H)
    cells : (nx, ny)
        Grid size (8 x 6 by default).

    Returns
    -------
    counts : ndarray of int, shape (ny, nx)
        Row 0 is the top of the frame.
    text : str
        The counts as a small table, with ``.`` for empty cells.
    """
    w, h = image_size
    nx, ny = cells
    ix = np.clip(np.floor((points[:, 0] + 0.5) / w * nx).astype(int), 0, nx - 1)
    iy = np.clip(np.floor((points[:, 1] + 0.5) / h * ny).astype(int), 0, ny - 1)
    counts = np.zeros((ny, nx), dtype=int)
    np.add.at(counts, (iy, ix), 1)
    width = max(4, len(str(counts.max())) + 1)
    rows = [f"coverage: line points per cell ({nx} x {ny} cells of the frame, top row first)"]
    for row in counts:
        rows.append("".join(f"{c:>{width}d}" if c else f"{'.':>{width}}" for c in row))
    return counts, "\n".join(rows)


def _orientations_deg(lines: Sequence[LineObs]) -> np.ndarray:
    """Orientation (deg, modulo 180) of each line's TLS fit to its raw points."""
    pk = Packed(lines, range(len(lines)),
                {i: np.ones(len(o.points), bool) for i, o in enumerate(lines)})
    _, t, _, _, _ = tls(pk.points, pk)
    return np.degrees(np.arctan2(t[:, 1], t[:, 0])) % 180.0


def _orientation_spread_deg(angles: np.ndarray) -> float:
    """Width of the smallest arc (modulo 180 deg) holding all orientations."""
    a = np.sort(np.asarray(angles) % 180.0)
    if a.size < 2:
        return 0.0
    gaps = np.diff(np.concatenate([a, [a[0] + 180.0]]))
    return float(180.0 - gaps.max())


def orientation_groups(angles_deg: np.ndarray, gap_deg: float = 10.0) -> list[float]:
    """Cluster line orientations (modulo 180 deg); return the mean orientation of each group.

    Two orientations belong to one group when a chain of orientations less than `gap_deg` apart
    joins them (the lines of one harp photo vary by a few degrees under distortion).
    """
    a = np.sort(np.asarray(angles_deg, dtype=float) % 180.0)
    if a.size == 0:
        return []
    gaps = np.diff(np.concatenate([a, [a[0] + 180.0]]))
    big = np.flatnonzero(gaps > gap_deg)
    if big.size == 0:
        return [float(np.degrees(0.5 * np.angle(np.exp(2j * np.radians(a)).mean())) % 180.0)]
    start = (big[-1] + 1) % a.size
    rolled = np.roll(a, -start)
    cut = np.flatnonzero(np.diff(rolled) % 180.0 > gap_deg) + 1
    out = []
    for grp in np.split(rolled, cut):
        mean = np.degrees(0.5 * np.angle(np.exp(2j * np.radians(grp)).mean())) % 180.0
        out.append(float(mean))
    return sorted(out)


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
    obs = list(lines)
    pk = Packed(obs, range(len(obs)), {i: np.ones(len(o.points), bool) for i, o in enumerate(obs)})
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


# ----------------------------------------------------------------------------------------------
# Result
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FitResult:
    """What `fit_model` found, and what it could not see.

    Attributes
    ----------
    model : DistortionModel
        The fitted model (its ``meta["fit"]`` holds these statistics for the model file).
    rms_before_px, rms_after_px : float
        Pooled RMS distance of the kept points to their lines, before and after correction.
    mean_line_rms_before_px, mean_line_rms_after_px : float
        Mean over kept lines of the line RMS.
    max_abs_after_px : float
        Largest absolute residual of a kept point after correction.
    line_rms_px : ndarray of shape (L,)
        Per input line, the RMS after correction of its kept points (NaN for dropped lines).
    image_rms_px : dict of int to float
        Pooled RMS after correction per photo index.
    dropped_lines : tuple of int
        Indices (into the input) of the lines dropped as outliers or for too few points.
    dropped_points : dict of int to int
        Per line index, how many of its points were dropped as outliers.
    coverage : ndarray of int, shape (6, 8)
        Kept points per frame cell (see `coverage_map`); `coverage_text` renders it.
    degree_history : tuple of dict
        Per stage: ``{"stage", "degree", "n_params", "rms_px", "nfev"}``.
    warnings : tuple of str
    notes : tuple of str
        What the data cannot tell (always the homography note).
    residuals_px : tuple of ndarray
        Per input line, the signed residual of every point after correction (NaN if dropped).
    field_sigma_px : ndarray of shape (17, 25)
        Predicted 1-sigma uncertainty of the corrected position on a grid over the frame (corners
        included), from the point noise and the fit's Jacobian (`predicted_field_sigma`).
    field_sigma_max_px : float
        Its maximum; above ``max_field_sigma_px`` the result warns "POORLY CONSTRAINED".
    noise_px : float
        Point noise estimated from the residuals (degrees of freedom: points - parameters - 2 per
        line).
    orientations_deg : tuple of float
        Mean orientation of each group of lines (`orientation_groups`).
    n_lines, n_points : int
        Lines and points kept.
    elapsed_s : float
        Wall time of the fit (for information).
    """

    model: DistortionModel
    rms_before_px: float
    rms_after_px: float
    mean_line_rms_before_px: float
    mean_line_rms_after_px: float
    max_abs_after_px: float
    line_rms_px: np.ndarray
    image_rms_px: dict[int, float]
    dropped_lines: tuple[int, ...]
    dropped_points: dict[int, int]
    coverage: np.ndarray
    coverage_text: str
    degree_history: tuple[dict[str, Any], ...]
    warnings: tuple[str, ...]
    notes: tuple[str, ...]
    residuals_px: tuple[np.ndarray, ...] = field(repr=False)
    field_sigma_px: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 0)))
    field_sigma_max_px: float = 0.0
    noise_px: float = 0.0
    orientations_deg: tuple[float, ...] = ()
    n_lines: int = 0
    n_points: int = 0
    elapsed_s: float = 0.0

    def summary(self) -> str:
        """A few lines of text for a terminal."""
        lines = [
            f"model {self.model.type_name}, {self.model.n_params} parameters, "
            f"{self.n_lines} lines, {self.n_points} points",
            f"RMS before {self.rms_before_px:.4f} px, after {self.rms_after_px:.4f} px "
            f"(mean line RMS {self.mean_line_rms_after_px:.4f} px, "
            f"max {self.max_abs_after_px:.4f} px)",
            f"dropped {len(self.dropped_lines)} lines {list(self.dropped_lines)} and "
            f"{sum(self.dropped_points.values())} points",
            f"orientations {', '.join(f'{a:.1f}' for a in self.orientations_deg)} deg; "
            f"point noise {self.noise_px:.4f} px; predicted 1-sigma uncertainty of the "
            f"correction up to {self.field_sigma_max_px:.3g} px",
        ]
        lines += [f"warning: {w}" for w in self.warnings]
        lines += [f"note: {n}" for n in self.notes]
        lines.append(self.coverage_text)
        return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Fitting
# ----------------------------------------------------------------------------------------------
def _initial_model(model: str | DistortionModel, image_size, options: dict[str, Any]):
    if isinstance(model, DistortionModel):
        return model
    kind = str(model).lower()
    if kind == "poly":
        return PolyModel(image_size, 3, centre=options.get("centre"), scale=options.get("scale"))
    if kind == "radial":
        nk = int(options.get("n_radial", 3))
        tang = (0.0, 0.0) if options.get("tangential", False) else None
        return RadialModel(image_size, [0.0] * nk, centre=options.get("centre"), tangential=tang,
                           scale=options.get("scale"))
    if kind == "division":
        nk = int(options.get("n_division", 2))
        return DivisionModel(image_size, [0.0] * nk, centre=options.get("centre"),
                             scale=options.get("scale"))
    if kind == "opencv":
        return OpenCVModel(image_size, centre=options.get("centre"), focal=options.get("focal"))
    raise ValueError(f"unknown model {model!r} (poly, radial, division or opencv)")


_OPENCV_TERMS = {
    "radial": ("k1", "k2", "k3"),
    "brown": ("k1", "k2", "k3", "p1", "p2"),
    "rational": ("k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2"),
    "full": ("k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2", "s1", "s2", "s3", "s4"),
}


def _fit_poly_degree(model: PolyModel, pk: Packed, max_nfev: int | None):
    _, dq3 = model.dundistort_dparams(pk.points)
    dq = (np.ascontiguousarray(dq3[:, 0, :]), np.ascontiguousarray(dq3[:, 1, :]))
    p0 = pk.points

    def fun_jac(theta, want_jac):
        q = p0 + np.column_stack([dq[0] @ theta, dq[1] @ theta])
        return residual_jac(q, dq, pk, want_jac)

    theta, nfev = lm(fun_jac, model.params, max_nfev)
    return model.with_params(theta), dq, nfev


def _linear_refine(model: PolyModel, dq: tuple[np.ndarray, np.ndarray], pk: Packed,
                   tol_px: float = 1e-3, max_rounds: int = 20) -> tuple[PolyModel, int]:
    """Fix normals, solve for coefficients (offsets eliminated), re-estimate normals; repeat."""
    dqx, dqy = dq
    theta = model.params
    p0 = pk.points

    def corrected(th):
        return p0 + np.column_stack([dqx @ th, dqy @ th])

    n, _, r, _, _ = tls(corrected(theta), pk)
    rms = np.sqrt(np.mean(r * r))
    rounds = 0
    cnt = pk.counts[:, None]
    for rounds in range(1, max_rounds + 1):  # noqa: B007
        nl = n[pk.lid]
        # Offsets per line eliminated: centre the rows of each line.
        a = dqx * nl[:, 0, None]
        a += dqy * nl[:, 1, None]
        a -= (np.add.reduceat(a, pk.starts, axis=0) / cnt)[pk.lid]
        b = nl[:, 0] * p0[:, 0] + nl[:, 1] * p0[:, 1]
        b -= (np.bincount(pk.lid, b, pk.n_lines) / pk.counts)[pk.lid]
        if not pk.unit_weights:
            a *= pk.sqrt_w[:, None]
            b *= pk.sqrt_w
        new_theta = solve_normal(a, -b)
        n_new, _, r_new, _, _ = tls(corrected(new_theta), pk)
        new_rms = np.sqrt(np.mean(r_new * r_new))
        if new_rms > rms + 1e-9:
            break  # keep the better (LM) solution
        change = rms - new_rms
        theta, n, rms = new_theta, n_new, new_rms
        if change < tol_px:
            break
    return model.with_params(theta), rounds


def _fit_generic(model: DistortionModel, pk: Packed, free_names: Sequence[str],
                 max_nfev: int | None, scale_invariant: bool = False):
    names = model.param_names
    free = np.array([names.index(f) for f in free_names])
    base = model.params

    def full(theta):
        t = base.copy()
        t[free] = theta
        return t

    pc = pk.points - pk.points.mean(axis=0)
    spread_p = float(np.sum(pc * pc))

    def fun_jac(theta, want_jac):
        m = model.with_params(full(theta))
        if not want_jac:
            q = m.undistort(pk.points)
            res, _ = residual_jac(q, None, pk, False)
            return (res / _spread_ratio(q, spread_p) if scale_invariant else res), None
        q, dq = m.dundistort_dparams(pk.points, free)
        dqx, dqy = dq[:, 0, :].copy(), dq[:, 1, :].copy()
        res, jac = residual_jac(q, (dqx, dqy), pk)
        if scale_invariant:
            # Residuals divided by rho = (spread of corrected points / spread of photo points),
            # so that shrinking the corrected image gains nothing.
            rho = _spread_ratio(q, spread_p)
            qc = q - q.mean(axis=0)
            drho = (qc[:, 0] @ dqx + qc[:, 1] @ dqy) / (spread_p * rho)
            jac = jac / rho - np.outer(res / rho**2, drho)
            res = res / rho
        return res, jac

    theta, nfev = lm(fun_jac, base[free], max_nfev)
    return model.with_params(full(theta)), nfev


def _spread_ratio(q: np.ndarray, spread_p: float) -> float:
    qc = q - q.mean(axis=0)
    return float(np.sqrt(np.sum(qc * qc) / spread_p))


def _residuals(model: DistortionModel, pk: Packed) -> np.ndarray:
    _, _, r, _, _ = tls(model.undistort(pk.points), pk)
    return r


def _group_median(values: np.ndarray, pk: Packed, keep: np.ndarray | None = None) -> np.ndarray:
    """Median of `values` within each line (over the points where `keep` is true)."""
    lid = pk.lid if keep is None else pk.lid[keep]
    vals = values if keep is None else values[keep]
    counts = np.bincount(lid, minlength=pk.n_lines)
    starts = np.concatenate([[0], np.cumsum(counts[:-1])])
    srt = vals[np.lexsort((vals, lid))]
    lo = starts + np.maximum(counts - 1, 0) // 2
    hi = starts + counts // 2
    out = np.full(pk.n_lines, np.nan)
    ok = counts > 0
    out[ok] = 0.5 * (srt[lo[ok]] + srt[np.minimum(hi[ok], srt.size - 1)])
    return out


def _robust_line_rms(q: np.ndarray, pk: Packed) -> np.ndarray:
    """Per line, 1.4826 x median |distance| to a TLS line refitted without its worst points.

    The TLS line is first fitted to all points, then to the points within 3 median absolute
    distances of it, so that a few spikes neither move the line nor raise the figure.
    """
    lid, nl = pk.lid, pk.n_lines
    keep = np.ones(q.shape[0], dtype=bool)
    for _ in range(3):
        w = keep.astype(np.float64)
        cnt = np.maximum(np.bincount(lid, w, nl), 1.0)
        mx = np.bincount(lid, w * q[:, 0], nl) / cnt
        my = np.bincount(lid, w * q[:, 1], nl) / cnt
        dx, dy = q[:, 0] - mx[lid], q[:, 1] - my[lid]
        sxx = np.bincount(lid, w * dx * dx, nl)
        syy = np.bincount(lid, w * dy * dy, nl)
        sxy = np.bincount(lid, w * dx * dy, nl)
        phi = 0.5 * np.arctan2(2 * sxy, sxx - syy)
        dist = np.abs(-np.sin(phi)[lid] * dx + np.cos(phi)[lid] * dy)
        med = _group_median(dist, pk, keep)
        new_keep = dist <= 3 * med[lid] + 1e-12
        if np.all(new_keep == keep) or (np.bincount(lid, new_keep, nl) < 3).any():
            break
        keep = new_keep
    return 1.4826 * _group_median(dist, pk)


def _mad_sigma(x: np.ndarray) -> float:
    med = np.median(x)
    return float(1.4826 * np.median(np.abs(x - med)))


def fit_model(
    lines: Iterable[Any],
    *,
    model: str | DistortionModel = "poly",
    degree: int | str = 11,
    max_degree: int = 11,
    image_size: Sequence[int],
    centre: Sequence[float] | None = None,
    scale: float | None = None,
    n_radial: int = 3,
    tangential: bool = False,
    n_division: int = 2,
    focal: float | None = None,
    opencv_terms: str | Sequence[str] = "brown",
    refine: bool = True,
    robust: bool = True,
    outlier_sigma: float = 4.0,
    outlier_min_px: float = 0.5,
    line_outlier_sigma: float = 6.0,
    line_outlier_min_px: float = 0.1,
    min_points: int = 10,
    max_rounds: int = 10,
    allow_single_orientation: bool = False,
    min_orientation_spread_deg: float = 20.0,
    max_field_sigma_px: float = 0.2,
    max_nfev: int | None = None,
    command: str | None = None,
) -> FitResult:
    """Fit a distortion model so that the given lines become straight.

    Parameters
    ----------
    lines : sequence of LineObs, or of (points, image_index), or of (N, 2) arrays
        Photo points of lines that are straight in the scene, in pixels.
    model : {"poly", "radial", "division", "opencv"} or DistortionModel
        Model family, or an initial model (its type, centre, scale and free parameters are kept).
    degree : int or "auto"
        Final total degree of the "poly" model (odd, 3..11 usual); fitted as 3, 5, ..., degree.
        "auto": climb 3, 5, ..., `max_degree` and keep the degree of lowest BIC
        (``N log(RSS / N) + P log N``). With sparse lines a high degree mostly adds variance at
        the corners of the frame (see `FitResult.field_sigma_px`).
    max_degree : int
        Highest degree tried by ``degree="auto"``.
    image_size : (W, H)
        Photo size in pixels.
    centre, scale : optional
        Normalisation centre and length (poly) or initial centre and fixed scale (other models).
    n_radial : int
        Number of radial coefficients of the "radial" model (1 to 3).
    tangential : bool
        Include p1, p2 in the "radial" model.
    n_division : int
        Number of coefficients of the "division" model (1 or 2).
    focal : float, optional
        Nominal focal length of the "opencv" model (default: half the diagonal; unobservable).
    opencv_terms : {"radial", "brown", "rational", "full"} or sequence of str
        Coefficients of the "opencv" model to fit (besides the centre): "brown" is k1, k2, k3,
        p1, p2; "rational" adds k4, k5, k6; "full" adds s1..s4. Rational terms are fitted after a
        Brown stage (k1..k3 and k4..k6 are degenerate at zero), with residuals divided by the
        ratio of corrected to photo point spread: otherwise the rational model can shrink the
        corrected image (R(r) ~ k1/k4 away from the centre) and "straighten" lines by shrinking.
    refine : bool
        Run the linear refinement after LM (poly only).
    robust : bool
        Drop outlier lines and points and refit (reported in the result).
    outlier_sigma, outlier_min_px : float
        A point is an outlier when ``|residual| > max(outlier_sigma * sigma, outlier_min_px)``,
        sigma being the MAD-based spread of all residuals.
    line_outlier_sigma, line_outlier_min_px : float
        A line is an outlier when its robust RMS (1.4826 x median |residual|) exceeds
        ``max(median + line_outlier_sigma * MAD-sigma, 2 * median, line_outlier_min_px)``.
    min_points : int
        Lines with fewer kept points are dropped.
    max_rounds : int
        Maximum number of drop-and-refit rounds.
    allow_single_orientation : bool
        Fit even if all lines share one orientation (within `min_orientation_spread_deg`); the
        result then carries a warning instead of raising.
    min_orientation_spread_deg : float
        Orientation spread below which the lines count as one orientation.
    max_field_sigma_px : float
        Warn when the predicted 1-sigma uncertainty of the correction (`predicted_field_sigma`)
        exceeds this anywhere in the frame.
    max_nfev : int, optional
        Cap on function evaluations per LM stage.
    command : str, optional
        Command line recorded in the model's provenance.

    Returns
    -------
    FitResult

    Raises
    ------
    ValueError
        On malformed lines, too few lines, or a single orientation (unless allowed).

    Notes
    -----
    The residual of a point is its distance to the TLS line of its corrected line (the nuisance
    orientation and offset are eliminated, with the exact Jacobian of that elimination). The poly
    Jacobian costs one product per iteration since the corrected point is linear in the
    coefficients.
    """
    t_start = time.perf_counter()
    obs = _as_lines(lines)
    size = (int(image_size[0]), int(image_size[1]))
    auto_degree = isinstance(degree, str)
    if auto_degree:
        if degree != "auto":
            raise ValueError(f"degree should be an integer or 'auto', got {degree!r}")
        degree = int(max_degree)
    if isinstance(model, str) and model.lower() == "poly":
        if int(degree) < 2:
            raise ValueError(f"degree should be >= 2, got {degree}")
    warns: list[str] = []
    notes: list[str] = [HOMOGRAPHY_NOTE]

    masks = {i: np.ones(o.points.shape[0], dtype=bool) for i, o in enumerate(obs)}
    active = [i for i, o in enumerate(obs) if o.points.shape[0] >= min_points]
    dropped_lines: list[int] = [i for i in range(len(obs)) if i not in active]
    if dropped_lines:
        warns.append(f"{len(dropped_lines)} lines have fewer than {min_points} points and were "
                     f"left out: {dropped_lines}")
    if len(active) < 3:
        raise ValueError(f"at least 3 lines with >= {min_points} points are needed, "
                         f"got {len(active)}")

    spread = _orientation_spread_deg(_orientations_deg([obs[i] for i in active]))
    if spread < min_orientation_spread_deg:
        msg = (f"all lines share one orientation (spread {spread:.1f} deg < "
               f"{min_orientation_spread_deg:g} deg): the model is unconstrained along the lines; "
               "photograph the harp in several orientations")
        if not allow_single_orientation:
            raise ValueError(msg + " (pass allow_single_orientation=True to fit anyway)")
        warns.append("SINGLE ORIENTATION: " + msg)
        _warnings.warn("SINGLE ORIENTATION: " + msg, UserWarning, stacklevel=2)
    groups = orientation_groups(_orientations_deg([obs[i] for i in active]))
    is_poly = isinstance(model, PolyModel) or (isinstance(model, str) and model.lower() == "poly")
    if is_poly and len(groups) < 4 and spread >= min_orientation_spread_deg:
        msg = (f"only {len(groups)} line orientations ({', '.join(f'{g:.0f}' for g in groups)} "
               "deg): a polynomial model is not constrained by fewer than 4 (three families of "
               "lines can be kept straight by maps that are not homographies); expect errors of "
               "pixels away from the lines; add harp orientations")
        warns.append("FEW ORIENTATIONS: " + msg)
        _warnings.warn("FEW ORIENTATIONS: " + msg, UserWarning, stacklevel=2)

    options = {"centre": centre, "scale": scale, "n_radial": n_radial, "tangential": tangential,
               "n_division": n_division, "focal": focal}
    current = _initial_model(model, size, options)
    if isinstance(current, OpenCVModel):
        notes.append(f"opencv: the focal length f = {current.focal:.6g} px is a nominal "
                     "normalisation, unobservable from straightness (only k1/f^2, k2/f^4, ... "
                     "matter)")
    history: list[dict[str, Any]] = []
    free_final: list[str] | None = None  # parameters of the last fit stage (None: all)

    pk0 = Packed(obs, active, masks)

    def run_fit(start: DistortionModel, pk: Packed, full_ladder: bool) -> DistortionModel:
        nonlocal free_final
        if isinstance(start, PolyModel):
            if full_ladder:
                degrees = list(range(3, int(degree) + 1, 2))
                if not degrees or degrees[-1] != int(degree):
                    degrees.append(int(degree))
                if start.degree > degrees[0]:
                    degrees = [d for d in degrees if d >= start.degree] or [start.degree]
            else:
                degrees = [start.degree]
            m = start
            dq = None
            stages: list[tuple[float, PolyModel, Any]] = []
            for d in degrees:
                m = m.with_degree(d) if d != m.degree else m
                m, dq, nfev = _fit_poly_degree(m, pk, max_nfev)
                r = _residuals(m, pk)
                rss = float(r @ r)
                # Bayesian information criterion (the 2 nuisance parameters per line are the
                # same at every degree and cancel).
                bic = r.size * np.log(max(rss, 1e-300) / r.size) + m.n_params * np.log(r.size)
                stages.append((bic, m, dq))
                history.append({"stage": "lm", "degree": d, "n_params": m.n_params,
                                "rms_px": float(np.sqrt(np.mean(r * r))), "nfev": nfev,
                                "bic": float(bic)})
            if auto_degree and full_ladder:
                _, m, dq = min(stages, key=lambda s: s[0])
                history.append({"stage": "auto", "degree": m.degree, "n_params": m.n_params,
                                "rms_px": float(np.sqrt(np.mean(_residuals(m, pk) ** 2))),
                                "nfev": 0})
            if refine and dq is not None:
                m, rounds = _linear_refine(m, dq, pk)
                r = _residuals(m, pk)
                history.append({"stage": "linear", "degree": m.degree, "n_params": m.n_params,
                                "rms_px": float(np.sqrt(np.mean(r * r))), "nfev": rounds})
            return m
        if isinstance(start, OpenCVModel):
            terms = _OPENCV_TERMS[opencv_terms] if isinstance(opencv_terms, str) else tuple(
                opencv_terms)
            unknown = set(terms) - set(start.param_names)
            if unknown:
                raise ValueError(f"unknown opencv terms {sorted(unknown)}")
            stages = [tuple(t for t in terms if t in ("k1", "k2", "k3", "p1", "p2"))]
            if full_ladder and set(terms) - set(stages[0]):
                stages.append(tuple(terms))
            elif not full_ladder:
                stages = [tuple(terms)]
            m = start
            free_final = ["cx", "cy", *stages[-1]]
            for st in stages:
                rational = bool(set(st) - {"k1", "k2", "k3", "p1", "p2"})
                m, nfev = _fit_generic(m, pk, ("cx", "cy", *st), max_nfev,
                                       scale_invariant=rational)
                r = _residuals(m, pk)
                history.append({"stage": "lm", "degree": None, "terms": list(st),
                                "n_params": 2 + len(st), "rms_px": float(np.sqrt(np.mean(r * r))),
                                "nfev": nfev})
            return m
        m, nfev = _fit_generic(start, pk, start.param_names, max_nfev)
        r = _residuals(m, pk)
        history.append({"stage": "lm", "degree": None, "n_params": m.n_params,
                        "rms_px": float(np.sqrt(np.mean(r * r))), "nfev": nfev})
        return m

    with _warnings.catch_warnings(), blas_limits():
        _warnings.simplefilter("ignore", RuntimeWarning)
        current = run_fit(current, pk0, True)
        pk = pk0
        dropped_points: dict[int, int] = {}
        for _ in range(max_rounds if robust else 0):
            r = _residuals(current, pk)
            # Robust per-line spread, so that a few spikes on a good line go to the point test
            # below instead of condemning the whole line.
            lr = _robust_line_rms(current.undistort(pk.points), pk)
            med = float(np.median(lr))
            thr_line = max(med + line_outlier_sigma * _mad_sigma(lr), 2 * med,
                           line_outlier_min_px)
            # Worst first: a gross outlier bends the fit and inflates its neighbours, so only
            # lines within a factor 2 of the worst go in one round; the next round re-judges.
            thr_round = max(thr_line, 0.5 * float(lr.max()))
            bad_lines = [int(pk.line_idx[k]) for k in np.flatnonzero(lr > thr_round)]
            if not (lr > thr_line).any():
                bad_lines = []
            changed = False
            if bad_lines:
                for li in bad_lines:
                    active.remove(li)
                    dropped_lines.append(li)
                warns.append(f"dropped {len(bad_lines)} outlier lines {bad_lines} (robust line "
                             f"RMS > {thr_line:.3g} px)")
                changed = True
            else:
                sigma = _mad_sigma(r)
                thr = max(outlier_sigma * sigma, outlier_min_px)
                bad = np.abs(r) > thr
                if bad.any():
                    changed = True
                    n_bad = 0
                    for k in np.unique(pk.lid[bad]):
                        li = int(pk.line_idx[k])
                        sel = np.flatnonzero(masks[li])
                        local = bad[pk.lid == k]
                        masks[li] = masks[li].copy()
                        masks[li][sel[local]] = False
                        dropped_points[li] = dropped_points.get(li, 0) + int(local.sum())
                        n_bad += int(local.sum())
                        if masks[li].sum() < min_points:
                            active.remove(li)
                            dropped_lines.append(li)
                    warns.append(f"dropped {n_bad} outlier points (|residual| > {thr:.3g} px)")
            if not changed:
                break
            if len(active) < 3:
                raise ValueError("fewer than 3 lines left after dropping outliers")
            pk = Packed(obs, active, masks)
            current = run_fit(current, pk, False)

    # Final statistics.
    r = _residuals(current, pk)
    after = _straightness_from_residuals(r, pk.lid, pk.n_lines)
    r_before = _residuals(_initial_model("poly", size, options), pk)  # the identity map
    before = _straightness_from_residuals(r_before, pk.lid, pk.n_lines)
    line_rms = np.full(len(obs), np.nan)
    line_rms[pk.line_idx] = after.line_rms_px
    residuals = [np.full(o.points.shape[0], np.nan) for o in obs]
    for k, li in enumerate(pk.line_idx):
        residuals[li][np.flatnonzero(masks[li])] = r[pk.lid == k]
    images = np.array([obs[li].image for li in pk.line_idx])[pk.lid]
    image_rms = {int(im): float(np.sqrt(np.mean(r[images == im] ** 2))) for im in np.unique(images)}

    counts, text = coverage_map(pk.points, size)
    empty = int((counts == 0).sum())
    if empty:
        cells = [(int(c), int(rw)) for rw, c in zip(*np.nonzero(counts == 0), strict=True)]
        warns.append(f"{empty} of {counts.size} frame cells hold no line point (col, row): "
                     f"{cells}; the model is extrapolated there")
    kept = [LineObs(obs[li].points[masks[li]], obs[li].image, obs[li].weight)
            for li in pk.line_idx]
    with blas_limits():
        sigma_map, noise = predicted_field_sigma(current, kept, size, free_names=free_final)
    sigma_max = float(sigma_map.max())
    if sigma_max > max_field_sigma_px:
        iy, ix = np.unravel_index(int(sigma_map.argmax()), sigma_map.shape)
        warns.append(f"POORLY CONSTRAINED: the predicted 1-sigma uncertainty of the correction "
                     f"reaches {sigma_max:.3g} px (grid cell col {ix}, row {iy} of "
                     f"{sigma_map.shape[1]} x {sigma_map.shape[0]}; point noise {noise:.3g} px): "
                     "the lines do not pin the model down there; add orientations or cover the "
                     "frame")
    if isinstance(current, PolyModel):
        current.fit_inverse()
    if isinstance(current, OpenCVModel):
        big = [n for n in ("k4", "k5", "k6") if abs(current.coeffs[n]) > 1.0]
        if big:
            notes.append(f"opencv: {', '.join(big)} are large: numerator and denominator of the "
                         "rational term nearly cancel, so the coefficients are poorly determined "
                         "even though the map is (compare maps with field_difference)")

    stats = {
        "rms_before_px": before.rms_px,
        "rms_after_px": after.rms_px,
        "mean_line_rms_after_px": after.mean_line_rms_px,
        "max_abs_after_px": after.max_abs_px,
        "n_lines": pk.n_lines,
        "n_points": int(pk.points.shape[0]),
        "n_images": len(image_rms),
        "image_rms_px": {str(k): v for k, v in image_rms.items()},
        "dropped_lines": sorted(dropped_lines),
        "field_sigma_max_px": sigma_max,
        "noise_px": noise,
        "orientations_deg": groups,
        "n_dropped_points": int(sum(dropped_points.values())),
        "degree_history": history,
        "warnings": warns,
        "notes": notes,
    }
    current.meta["fit"] = stats
    from .models.io import provenance

    current.meta["provenance"] = provenance(command)
    return FitResult(
        model=current,
        rms_before_px=before.rms_px,
        rms_after_px=after.rms_px,
        mean_line_rms_before_px=before.mean_line_rms_px,
        mean_line_rms_after_px=after.mean_line_rms_px,
        max_abs_after_px=after.max_abs_px,
        line_rms_px=line_rms,
        image_rms_px=image_rms,
        dropped_lines=tuple(sorted(dropped_lines)),
        dropped_points=dropped_points,
        coverage=counts,
        coverage_text=text,
        degree_history=tuple(history),
        warnings=tuple(warns),
        notes=tuple(notes),
        residuals_px=tuple(residuals),
        field_sigma_px=sigma_map,
        field_sigma_max_px=sigma_max,
        noise_px=noise,
        orientations_deg=tuple(groups),
        n_lines=pk.n_lines,
        n_points=int(pk.points.shape[0]),
        elapsed_s=time.perf_counter() - t_start,
    )


# ----------------------------------------------------------------------------------------------
# Cross-validation
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CrossValidationRow:
    """Straightness of one photo's lines, fitted with them (in-sample) and without (held out)."""

    image: int
    n_lines: int
    in_sample_rms_px: float
    in_sample_mean_line_rms_px: float
    held_out_rms_px: float
    held_out_mean_line_rms_px: float


@dataclass(frozen=True)
class CrossValidation:
    """Result of `cross_validate`.

    Attributes
    ----------
    rows : tuple of CrossValidationRow
        One per photo with held-out lines.
    held_out_rms_px, held_out_mean_line_rms_px : float
        Pooled over all held-out lines.
    split : {"photos", "lines"}
        How lines were held out: whole photos, or alternate lines within every photo.
    n_folds : int
    in_sample : FitResult
        The fit on all lines.
    notes : tuple of str
    """

    rows: tuple[CrossValidationRow, ...]
    held_out_rms_px: float
    held_out_mean_line_rms_px: float
    split: str
    n_folds: int
    in_sample: FitResult
    notes: tuple[str, ...]

    def table(self) -> str:
        """The rows as a text table."""
        out = [f"cross-validation: {self.n_folds} folds, held out by {self.split}",
               "image  lines  in-sample RMS  (mean line)  held-out RMS  (mean line)   [px]"]
        for r in self.rows:
            out.append(f"{r.image:>5d} {r.n_lines:>6d} {r.in_sample_rms_px:>14.4f} "
                       f"{r.in_sample_mean_line_rms_px:>12.4f} {r.held_out_rms_px:>13.4f} "
                       f"{r.held_out_mean_line_rms_px:>12.4f}")
        out.append(f"pooled held-out RMS {self.held_out_rms_px:.4f} px, mean line RMS "
                   f"{self.held_out_mean_line_rms_px:.4f} px")
        out += [f"note: {n}" for n in self.notes]
        return "\n".join(out)


def _needed_groups(model: Any) -> int:
    poly = isinstance(model, PolyModel) or (isinstance(model, str) and model.lower() == "poly")
    return 4 if poly else 2


def cross_validate(
    lines: Iterable[Any],
    *,
    held_out: Sequence[int] | None = None,
    folds: int | None = None,
    split: str = "auto",
    **fit_kwargs: Any,
) -> CrossValidation:
    """Fit without some lines, measure their straightness with the model fitted without them.

    Parameters
    ----------
    lines : sequence of LineObs or (points, image_index)
    held_out : sequence of int, optional
        Photo indices to hold out (one fold; implies ``split="photos"``).
    folds : int, optional
        With ``split="photos"``: group the photos into this many folds (default one per photo).
    split : {"auto", "photos", "lines"}
        "photos": hold out whole photos. "lines": hold out alternate lines (even, then odd index
        within each photo) of every photo, so that each fold keeps every orientation. "auto":
        photos when every training fold keeps enough line orientations (4 for "poly", 2 for the
        other models), else lines, with a note; lines for a single photo.
    **fit_kwargs
        Passed to `fit_model` (``image_size`` is required).

    Returns
    -------
    CrossValidation
        In-sample (fit on all lines) and held-out straightness side by side for each photo.

    Notes
    -----
    With one harp orientation per photo, leaving a photo out of four leaves 3 orientations,
    which do not constrain a polynomial (held-out errors of pixels to tens of pixels); "auto"
    then splits lines instead. Neighbouring lines of one photo carry nearly the same
    information, so a line split underestimates the error on a new photo.
    """
    obs = _as_lines(lines)
    if split not in ("auto", "photos", "lines"):
        raise ValueError(f"split should be 'auto', 'photos' or 'lines', got {split!r}")
    images = np.array([o.image for o in obs])
    uniq = [int(u) for u in np.unique(images)]
    angles = _orientations_deg(obs)
    notes: list[str] = [
        "held-out figures use every held-out line with >= 3 points (no outlier rejection); "
        "in-sample figures are those of the fit on all lines, after its outlier rejection"
    ]
    need = _needed_groups(fit_kwargs.get("model", "poly"))

    def photo_folds() -> np.ndarray:
        if held_out is not None:
            ho = {int(h) for h in held_out}
            missing = ho - set(uniq)
            if missing:
                raise ValueError(f"held_out photos {sorted(missing)} have no lines")
            return np.where(np.isin(images, sorted(ho)), 0, -1)
        nf = len(uniq) if folds is None else max(1, min(int(folds), len(uniq)))
        assign = {u: k % nf for k, u in enumerate(uniq)}
        return np.array([assign[int(i)] for i in images])

    def line_folds() -> np.ndarray:
        out = np.empty(len(obs), dtype=int)
        for u in uniq:
            idx = np.flatnonzero(images == u)
            out[idx] = np.arange(idx.size) % 2
        return out

    if split == "lines" or (split == "auto" and len(uniq) == 1 and held_out is None):
        fold_of, used = line_folds(), "lines"
        if len(uniq) == 1:
            notes.append("one photo only: its lines were split alternately (even / odd)")
    else:
        fold_of, used = photo_folds(), "photos"
        weak = []
        for f in sorted(set(fold_of[fold_of >= 0].tolist())):
            n_groups = len(orientation_groups(angles[fold_of != f]))
            if n_groups < need:
                weak.append((f, n_groups))
        if weak and split == "auto" and held_out is None:
            fold_of, used = line_folds(), "lines"
            notes.append(f"holding out whole photos would leave folds with fewer than {need} "
                         f"line orientations ({weak[0][1]} in fold {weak[0][0]}), which do not "
                         "constrain the model: alternate lines of every photo were held out "
                         "instead")
        elif weak:
            notes.append(f"WARNING: training folds with fewer than {need} line orientations "
                         f"(fold, orientations) {weak}: their held-out figures mostly measure "
                         "the unconstrained model")
    if used == "lines":
        notes.append("lines split within photos: neighbouring lines carry nearly the same "
                     "information, so this underestimates the error on a new photo")

    full = fit_model(obs, **fit_kwargs)
    held_rms = np.full(len(obs), np.nan)
    held_ss = np.zeros(len(obs))
    held_n = np.zeros(len(obs), dtype=int)
    fold_ids = sorted(set(fold_of[fold_of >= 0].tolist()))
    with _warnings.catch_warnings():
        _warnings.simplefilter("ignore", UserWarning)  # reported through the notes above
        for f in fold_ids:
            train = [o for o, fo in zip(obs, fold_of, strict=True) if fo != f]
            test = [i for i in np.flatnonzero(fold_of == f) if obs[i].points.shape[0] >= 3]
            if not test:
                continue
            model = fit_model(train, **fit_kwargs).model
            st = straightness([obs[i] for i in test], model)
            held_rms[test] = st.line_rms_px
            held_n[test] = [obs[i].points.shape[0] for i in test]
            held_ss[test] = st.line_rms_px ** 2 * held_n[test]
    rows = []
    for u in uniq:
        idx = np.flatnonzero((images == u) & (held_n > 0))
        if idx.size == 0:
            continue
        ins = np.concatenate([full.residuals_px[i] for i in idx])
        ins = ins[np.isfinite(ins)]
        rows.append(CrossValidationRow(
            image=u, n_lines=int(idx.size),
            in_sample_rms_px=float(np.sqrt(np.mean(ins**2))) if ins.size else float("nan"),
            in_sample_mean_line_rms_px=float(np.nanmean(full.line_rms_px[idx])),
            held_out_rms_px=float(np.sqrt(held_ss[idx].sum() / held_n[idx].sum())),
            held_out_mean_line_rms_px=float(held_rms[idx].mean())))
    sel = held_n > 0
    return CrossValidation(
        rows=tuple(rows),
        held_out_rms_px=float(np.sqrt(held_ss[sel].sum() / held_n[sel].sum())),
        held_out_mean_line_rms_px=float(held_rms[sel].mean()),
        split=used, n_folds=len(fold_ids), in_sample=full, notes=tuple(notes))
