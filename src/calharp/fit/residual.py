"""A physical model plus a regularised polynomial residual (`calharp.models.CompositeModel`).

A physical model (OpenCV with thin prism, radial, division) is right about the shape of a lens
where no line is seen; a lens may also bend lines in ways no physical family holds (a
moulded asphere's ripple, a sensor not flat). The composite keeps the physical fit and adds a
polynomial ``R`` of the physically corrected points, fitted to the same lines with a ridge
penalty on its field over the frame::

    sum_i r_i(theta)^2  +  lambda sum_g |R_theta(g) - g|^2,    lambda = weight * N / G

(``r_i`` the N line residuals after ``R o P``, the sum over the G nodes ``g`` of a grid of the
physically corrected frame): ``weight`` says how much the whole frame's residual field counts
against all the lines; large gives the physical model, small a free polynomial on top of it.
`calharp.fit.choose_model` scores the weights of `RESIDUAL_WEIGHTS` on held-out orientations
and keeps the composite only where it predicts them better than every other candidate beyond
the noise (`better_beyond_noise`).

Its uncertainty (`composite_field_sigma`) is propagated through both stages: the physical
parameters move with the point noise, ``d theta_P = -K_P e`` with
``K_P = (J_P^T J_P)^-1 J_P^T``, and the residual's with them and the noise,
``d theta_R = -A^-1 J_R^T (e - J_CP K_P e)``, ``A = J_R^T J_R + lambda Phi^T Phi`` (``J_P`` the
residuals' Jacobian of the physical fit, ``J_CP`` and ``J_R`` those of the composite by the
physical and the residual parameters, ``Phi`` the residual's field on the penalty grid).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from ..decisions import Notice, describe
from ..models import CompositeModel, DistortionModel, OpenCVModel
from ._lsq import Packed, blas_limits, residual_jac, tls
from .diagnostics import remove_homography, sigma_grid, simultaneous_factor
from .lines import LineObs, pack_all, straightness_from_residuals

__all__ = ["RESIDUAL_DEGREE", "RESIDUAL_WEIGHTS", "composite_field_sigma", "fit_composite",
           "fit_residual", "fit_residuals", "physical_free_names"]

RESIDUAL_DEGREE = 7
"""Total degree of the residual polynomial."""

RESIDUAL_WEIGHTS = (1e-3, 1e-2, 0.1, 1.0)
"""The ridge weights scored on held-out orientations."""

PENALTY_GRID = (33, 25)
"""Nodes of the grid (across, down) of the physically corrected frame the penalty sums over."""


def physical_free_names(model: DistortionModel, options: Any = None) -> list[str] | None:
    """The parameters a physical fit adjusted (OpenCV: the centre and the terms asked for;
    None: all of them)."""
    if isinstance(model, OpenCVModel):
        terms = options.terms if options is not None else ("k1", "k2", "k3", "p1", "p2")
        return ["cx", "cy", *terms]
    return None


def _penalty_grid(physical: DistortionModel, image_size: Sequence[int]) -> np.ndarray:
    g = physical.undistort(sigma_grid(image_size, PENALTY_GRID))
    return g[np.all(np.isfinite(g), axis=1)]


def _phi(residual: Any, g: np.ndarray) -> np.ndarray:
    _, dq = residual.dundistort_dparams(g)
    return dq.reshape(2 * g.shape[0], -1)


def fit_residual(physical: DistortionModel, pk: Packed, weight: float,
                 image_size: Sequence[int], *, degree: int = RESIDUAL_DEGREE,
                 tol_px: float = 1e-4, max_rounds: int = 10) -> CompositeModel:
    """The composite of `physical` and the polynomial residual fitted to the packed lines.

    Parameters
    ----------
    physical : DistortionModel
        The physical model fitted to the lines (kept fixed).
    pk : Packed
        The lines (photo points, kept points only).
    weight : float
        Ridge weight (> 0; see the module notes).
    image_size : (W, H)
    degree : int
        The residual's total degree.

    Returns
    -------
    CompositeModel

    Notes
    -----
    The corrected points are linear in the residual's coefficients; the lines' TLS normals
    and offsets are eliminated (variable projection, the exact Jacobian of
    `calharp.fit._lsq.residual_jac`), and Gauss-Newton on the lines' residuals with the
    penalty's rows runs from the zero residual until the cost falls by less than `tol_px`
    squared per point (damped when a step fails).
    """
    return fit_residuals(physical, pk, [weight], image_size, degree=degree, tol_px=tol_px,
                         max_rounds=max_rounds)[0]


def fit_residuals(physical: DistortionModel, pk: Packed, weights: Sequence[float],
                  image_size: Sequence[int], *, degree: int = RESIDUAL_DEGREE,
                  tol_px: float = 1e-4, max_rounds: int = 10) -> list[CompositeModel]:
    """`fit_residual` at several weights, sharing what does not depend on the weight (the
    residual's derivatives at the corrected points, the penalty's matrix, the first round's
    normal equations at the physical model's lines)."""
    if not all(w > 0 for w in weights):
        raise ValueError(f"weights should be > 0, got {list(weights)}")
    template = CompositeModel.residual_template(physical, degree)
    q = physical.undistort(pk.points)
    if not np.all(np.isfinite(q)):
        raise ValueError("the physical model cannot correct every point of the lines")
    g = _penalty_grid(physical, image_size)
    phi = _phi(template, g)
    ptp = phi.T @ phi
    dqx, dqy = template.dundistort_dparams_xy(q)
    pkq = copy.copy(pk)
    pkq.points = q
    n_pts = q.shape[0]
    dq = (dqx, dqy)

    def corrected(th: np.ndarray) -> np.ndarray:
        return q + np.column_stack([dqx @ th, dqy @ th])

    def resid(th: np.ndarray) -> np.ndarray:
        return residual_jac(corrected(th), None, pkq, False)[0]

    def jacobian(th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # the Jacobian and its normal matrix, only where a step starts (not at a trial step
        # that fails, nor at the last one), once for every weight at the zero residual
        jm = residual_jac(corrected(th), dq, pkq)[1]
        return jm, jm.T @ jm

    def cost(th: np.ndarray, r: np.ndarray, lam: float) -> float:
        return float(r @ r + lam * th @ ptp @ th)

    def step(r: np.ndarray, jm: np.ndarray, jtj: np.ndarray, th: np.ndarray, lam: float,
             mu: float) -> np.ndarray:
        m = jtj + lam * ptp
        d = np.sqrt(np.maximum(np.diag(m), 1e-300))
        ms = m / d[:, None] / d[None, :] + mu * np.eye(m.shape[0])
        g = (jm.T @ r + lam * ptp @ th) / d
        try:
            return -np.linalg.solve(ms, g) / d
        except np.linalg.LinAlgError:
            return -np.linalg.lstsq(ms, g, rcond=None)[0] / d

    theta0 = np.zeros(template.n_params)
    r0 = resid(theta0)
    c0 = cost(theta0, r0, 0.0)
    j0, jtj0 = jacobian(theta0)
    out = []
    for w in weights:
        # Gauss-Newton on the exact Jacobian of the TLS residuals (the residual is linear in
        # its coefficients; only the lines' normals move), damped when a step fails
        lam = float(w) * n_pts / g.shape[0]
        theta, c, r, jm, jtj, mu = theta0, c0, r0, j0, jtj0, 0.0
        for _ in range(max_rounds):
            new = theta + step(r, jm, jtj, theta, lam, mu)
            r_new = resid(new)
            c_new = cost(new, r_new, lam)
            if not c_new <= c:
                mu = max(10.0 * mu, 1e-6)
                if mu > 1e6:
                    break
                continue
            done = np.sqrt(max(c - c_new, 0.0) / n_pts) < tol_px
            theta, c, r, mu = new, c_new, r_new, mu / 10.0
            if done:
                break
            jm, jtj = jacobian(theta)
        out.append(CompositeModel(physical, template.with_params(theta), weight=float(w)))
    return out


def composite_field_sigma(model: CompositeModel, lines: Sequence[LineObs],
                          image_size: Sequence[int], *,
                          physical_free: Sequence[str] | None = None,
                          grid: tuple[int, int] = (25, 17),
                          simultaneous: bool = True) -> tuple[np.ndarray, float]:
    """1-sigma band of the composite's field modulo a homography, through both stages.

    The same figure as `calharp.fit.predicted_field_sigma` (a simultaneous band over the
    frame, each direction's homography part removed), for a two-stage fit whose residual is
    penalised: the physical parameters' own uncertainty is carried into the residual's (see
    the module notes), and the penalty, not the lines alone, bounds the residual where the
    lines do not reach.

    Parameters
    ----------
    model : CompositeModel
    lines : sequence of LineObs
        The fitted lines (kept points only).
    image_size : (W, H)
    physical_free : sequence of str, optional
        The physical parameters fitted (default all).
    grid : (nx, ny)
    simultaneous : bool
        A band for the whole frame at once (default), else the pointwise 1-sigma.

    Returns
    -------
    sigma_map : ndarray of shape (ny, nx)
    noise_px : float
        The point noise, from the composite's residuals.
    """
    pk = pack_all(list(lines))
    phys = model.physical
    names = phys.param_names
    fp = np.arange(len(names)) if physical_free is None else np.array(
        [names.index(n) for n in physical_free], dtype=int)
    kp = fp.size
    free = np.concatenate([fp, model.n_physical + np.arange(model.residual.n_params)])
    qp, dqp = phys.dundistort_dparams(pk.points, fp)
    _, jp = residual_jac(qp, (dqp[:, 0, :].copy(), dqp[:, 1, :].copy()), pk)
    q, dq = model.dundistort_dparams(pk.points, free)
    r, jc = residual_jac(q, (dq[:, 0, :].copy(), dq[:, 1, :].copy()), pk)
    jcp, jr = jc[:, :kp], jc[:, kp:]
    dof = max(r.size - jc.shape[1] - 2 * pk.n_lines, 1)
    noise = float(np.sqrt(r @ r / dof))
    # K_P = (J_P^T J_P)^-1 J_P^T, columns scaled; a null direction keeps a huge, finite variance
    k_p = np.zeros((0, r.size))
    if kp:
        norms = np.linalg.norm(jp, axis=0)
        norms[norms == 0] = 1.0
        w, v = np.linalg.eigh((jp / norms).T @ (jp / norms))
        w = np.maximum(w, w.max() * 1e-15)
        k_p = (((v / w) @ v.T) / norms[:, None] / norms[None, :]) @ jp.T
    g = _penalty_grid(phys, image_size)
    phi = _phi(model.residual, g)
    lam = model.weight * pk.points.shape[0] / g.shape[0]
    a = jr.T @ jr + lam * (phi.T @ phi)
    b = jr.T - (jr.T @ jcp) @ k_p
    lmat = np.vstack([k_p, np.linalg.solve(a, b)])  # d theta = -L e
    half_w, half_v = np.linalg.eigh(lmat @ lmat.T)
    half = half_v * np.sqrt(np.maximum(half_w, 0.0))  # L L^T = half half^T
    gg = sigma_grid(image_size, grid)
    qg, dg = model.dundistort_dparams(gg, free)
    fa = np.einsum("gcp,pk->gck", dg, half)
    if np.all(np.isfinite(qg)):
        fa = remove_homography(qg, fa)
    sigma = np.sqrt(np.sum(fa * fa, axis=(1, 2)))
    if simultaneous:
        sigma = sigma * simultaneous_factor(fa, sigma)
    return noise * sigma.reshape(grid[1], grid[0]), noise


def fit_composite(obs: Sequence[LineObs], physical: Any, weight: float,
                  image_size: Sequence[int], *, physical_free: Sequence[str] | None = None,
                  degree: int = RESIDUAL_DEGREE, diagnostics: bool = True) -> Any:
    """The composite fitted to all lines on top of a physical fit to them.

    Parameters
    ----------
    obs : sequence of LineObs
        The lines the physical fit was given.
    physical : FitResult
        The physical model's fit to them (its kept lines and points are the composite's).
    weight : float
        The ridge weight (chosen by held-out orientations).
    image_size : (W, H)
    physical_free : sequence of str, optional
        The physical parameters fitted (for the uncertainty).
    degree : int
    diagnostics : bool
        Compute the uncertainty band (`composite_field_sigma`).

    Returns
    -------
    FitResult
        The physical fit's record (lines kept and dropped, coverage, warnings) with the
        composite model and its figures.
    """
    t0 = time.perf_counter()
    idx_kept = sorted(physical.masks)
    kept = [o for _, o in physical.kept_lines(obs)]
    pk = pack_all(kept)
    with blas_limits():  # small products: a second BLAS thread only waits
        return _fit_composite(obs, physical, weight, image_size, physical_free, degree,
                              diagnostics, idx_kept, kept, pk, t0)


def _fit_composite(obs: Sequence[LineObs], physical: Any, weight: float,
                   image_size: Sequence[int], physical_free: Sequence[str] | None, degree: int,
                   diagnostics: bool, idx_kept: list[int], kept: list[LineObs], pk: Packed,
                   t0: float) -> Any:
    model = fit_residual(physical.model, pk, weight, image_size, degree=degree)
    _, _, r, _, _ = tls(model.undistort(pk.points), pk)
    st = straightness_from_residuals(r, pk.lid, pk.n_lines)
    line_rms = np.full(len(physical.line_rms_px), np.nan)
    line_rms[idx_kept] = st.line_rms_px
    res_px = [np.full(len(x), np.nan) for x in physical.residuals_px]
    images = np.array([obs[li].image for li in idx_kept])[pk.lid]
    for k, li in enumerate(idx_kept):
        res_px[li][np.flatnonzero(physical.masks[li])] = r[pk.lid == k]
    image_rms = {int(im): float(np.sqrt(np.mean(r[images == im] ** 2)))
                 for im in np.unique(images)}
    sigma_map, sigma_max, noise = np.zeros((0, 0)), float("nan"), float("nan")
    if diagnostics:
        sigma_map, noise = composite_field_sigma(model, kept, image_size,
                                                 physical_free=physical_free)
        sigma_max = float(sigma_map.max())
        model.fit_inverse()
    added = model.residual_field()
    notes = (*physical.notes, Notice("composite_residual", figures={
        "physical": physical.model.type_name, "degree": degree, "weight": weight,
        "max_px": added["max_px"], "rms_px": added["rms_px"]}))
    meta = dict(physical.model.meta.get("fit") or {})
    meta.update({"rms_after_px": st.rms_px, "mean_line_rms_after_px": st.mean_line_rms_px,
                 "max_abs_after_px": st.max_abs_px,
                 "image_rms_px": {str(k): v for k, v in image_rms.items()},
                 "field_sigma_max_px": sigma_max, "noise_px": noise,
                 "notes": [describe(n) for n in notes],
                 "residual_weight": weight, "residual_field": added})
    model.meta["fit"] = meta
    return replace(physical, model=model, rms_after_px=st.rms_px,
                   mean_line_rms_after_px=st.mean_line_rms_px, max_abs_after_px=st.max_abs_px,
                   line_rms_px=line_rms, image_rms_px=image_rms, notes=notes,
                   residuals_px=tuple(res_px), field_sigma_px=sigma_map,
                   field_sigma_max_px=sigma_max, noise_px=noise, ladder=(),
                   elapsed_s=physical.elapsed_s + time.perf_counter() - t0)
