"""Bivariate polynomial distortion model (Tang, Grompone von Gioi, Monasse, Morel).

``undistort`` is a pair of bivariate polynomials of total degree d in normalised photo coordinates
``u = (x - cx) / s``, ``v = (y - cy) / s`` (centre c and length s fixed, by default the image centre
and half the diagonal)::

    q = c + s * (Px(u, v), Py(u, v))

With the affine part fixed to the identity (``Px = u + ...``, ``Py = v + ...``) and the two
constraints ``a[u^2] + b[uv] = 0`` and ``a[uv] + b[v^2] = 0`` (see `PolyModel`), the polynomial is
the one representative of its class modulo a homography, which straightness cannot see.

``distort`` starts from a second polynomial, of higher degree, fitted to the inverse map on a dense
grid, and polishes it with Newton iterations on the analytic Jacobian of ``undistort``.

References
----------
Z. Tang et al., "A Precision Analysis of Camera Distortion Models", IEEE TIP 26(6), 2017,
doi:10.1109/TIP.2017.2686001.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .base import (
    DistortionModel,
    as_points,
    default_centre,
    default_scale,
    frame_grid,
    newton_solve,
    require,
)

__all__ = ["PolyModel", "monomial_exponents", "n_terms"]


def n_terms(degree: int) -> int:
    """Number of monomials of total degree <= `degree` in two variables."""
    return (degree + 1) * (degree + 2) // 2


def monomial_exponents(degree: int) -> np.ndarray:
    """Exponents (i, j) of the monomials u^i v^j, in the order used by the model file.

    By total degree k = 0..degree, then i from k down to 0:
    ``1; u, v; u^2, uv, v^2; u^3, u^2 v, u v^2, v^3; ...``.
    """
    out = [(i, k - i) for k in range(degree + 1) for i in range(k, -1, -1)]
    return np.array(out, dtype=int).reshape(-1, 2)


def _index(i: int, j: int) -> int:
    k = i + j
    return k * (k + 1) // 2 + (k - i)


def _powers(t: np.ndarray, degree: int) -> np.ndarray:
    out = np.empty((t.size, degree + 1))
    out[:, 0] = 1.0
    for k in range(1, degree + 1):
        out[:, k] = out[:, k - 1] * t
    return out


def basis(u: np.ndarray, v: np.ndarray, degree: int, derivatives: bool = False):
    """Monomial matrix M (N, T) and, optionally, dM/du and dM/dv."""
    e = monomial_exponents(degree)
    pu, pv = _powers(u, degree), _powers(v, degree)
    m = pu[:, e[:, 0]] * pv[:, e[:, 1]]
    if not derivatives:
        return m
    iu, iv = e[:, 0], e[:, 1]
    du = np.where(iu > 0, iu, 0) * pu[:, np.maximum(iu - 1, 0)] * pv[:, iv]
    dv = np.where(iv > 0, iv, 0) * pu[:, iu] * pv[:, np.maximum(iv - 1, 0)]
    return m, du, dv


def identity_coefficients(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Coefficient vectors of Px = u, Py = v at `degree`."""
    ax = np.zeros(n_terms(degree))
    ay = np.zeros(n_terms(degree))
    ax[_index(1, 0)] = 1.0
    ay[_index(0, 1)] = 1.0
    return ax, ay


def _param_map(degree: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Linear maps T_x, T_y (T, P): full coefficients = identity + T @ params.

    The free parameters are every coefficient of degree >= 2 of Px and Py, except b[uv] and b[v^2],
    which are set to -a[u^2] and -a[uv] (the homography gauge).
    """
    e = monomial_exponents(degree)
    t = n_terms(degree)
    high = [k for k in range(t) if e[k].sum() >= 2]
    b_free = [k for k in high if k not in (_index(1, 1), _index(0, 2))] if degree >= 2 else []
    p = len(high) + len(b_free)
    tx = np.zeros((t, p))
    ty = np.zeros((t, p))
    names = []
    for col, k in enumerate(high):
        tx[k, col] = 1.0
        names.append(f"a_{e[k, 0]}_{e[k, 1]}")
    if degree >= 2:
        ty[_index(1, 1), 0] = -1.0  # b[uv] = -a[u^2]
        ty[_index(0, 2), 1] = -1.0  # b[v^2] = -a[uv]
    for col, k in enumerate(b_free, start=len(high)):
        ty[k, col] = 1.0
        names.append(f"b_{e[k, 0]}_{e[k, 1]}")
    return tx, ty, names


class PolyModel(DistortionModel):
    """Two bivariate polynomials of total degree `degree` from photo to corrected pixels.

    Parameters
    ----------
    image_size : (W, H)
        Photo size in pixels.
    degree : int
        Total degree d of the undistort polynomials (odd 3..11 in the fits; any d >= 1 accepted).
    coef_x, coef_y : ndarray of shape (T,), optional
        Coefficients of Px and Py in the order of `monomial_exponents` (T = (d+1)(d+2)/2).
        Default: the identity.
    centre : (cx, cy), optional
        Normalisation centre in pixels (default: the image centre).
    scale : float, optional
        Normalisation length in pixels (default: half the diagonal).
    inverse_degree : int, optional
        Degree of the polynomial that starts `distort` (default: min(d + 4, 15)).
    inverse_coef : (ndarray, ndarray), optional
        Coefficients of that inverse polynomial (as stored in a model file); fitted when absent.

    Notes
    -----
    Gauge (what the fit leaves out). Straightness is invariant under any homography H of the
    corrected image, so (H o P) straightens lines as well as P. A homography whose value and
    Jacobian at the centre are those of the identity is ``w -> w / (1 + g.w)`` (two degrees of
    freedom g); it adds ``(-g1 u^2 - g2 uv, -g1 uv - g2 v^2)`` to the degree-2 terms. The model
    fixes:

    - the degree-0 and degree-1 terms to the identity (6 degrees of freedom: the affine part);
    - ``a[u^2] + b[uv] = 0`` and ``a[uv] + b[v^2] = 0`` (the remaining 2: the projective part).

    The fitted model is thus one member of a class of maps equal modulo a homography; compare models
    with `calharp.fit.field_difference`, never coefficient by coefficient. ``params`` holds the
    2 (T - 3) - 2 coefficients left free (148 at degree 11).
    """

    type_name = "poly"

    def __init__(
        self,
        image_size: Sequence[int],
        degree: int = 11,
        coef_x: np.ndarray | None = None,
        coef_y: np.ndarray | None = None,
        *,
        centre: Sequence[float] | None = None,
        scale: float | None = None,
        inverse_degree: int | None = None,
        inverse_coef: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        super().__init__(image_size)
        if int(degree) < 1:
            raise ValueError(f"degree should be >= 1, got {degree}")
        self.degree = int(degree)
        ix, iy = identity_coefficients(self.degree)
        t = n_terms(self.degree)
        self.coef_x = ix if coef_x is None else np.asarray(coef_x, dtype=np.float64).copy()
        self.coef_y = iy if coef_y is None else np.asarray(coef_y, dtype=np.float64).copy()
        if self.coef_x.shape != (t,) or self.coef_y.shape != (t,):
            raise ValueError(
                f"degree {self.degree} needs {t} coefficients per axis, got "
                f"{self.coef_x.shape} and {self.coef_y.shape}"
            )
        self._centre = tuple(map(float, centre)) if centre is not None else default_centre(
            self.image_size
        )
        self._scale = float(scale) if scale is not None else default_scale(self.image_size)
        if not self._scale > 0:
            raise ValueError(f"scale should be > 0, got {scale}")
        self.inverse_degree = int(inverse_degree) if inverse_degree else min(self.degree + 4, 15)
        self._inv: tuple[np.ndarray, np.ndarray] | None = None
        if inverse_coef is not None:
            bx, by = (np.asarray(c, dtype=np.float64) for c in inverse_coef)
            if bx.shape != (n_terms(self.inverse_degree),) or by.shape != bx.shape:
                raise ValueError("inverse coefficients do not match inverse_degree")
            self._inv = (bx, by)

    # -- geometry -----------------------------------------------------------------------------
    @property
    def centre(self) -> tuple[float, float]:
        return self._centre  # type: ignore[return-value]

    @property
    def scale(self) -> float:
        return self._scale

    def _normalise(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return (p[:, 0] - self._centre[0]) / self._scale, (p[:, 1] - self._centre[1]) / self._scale

    def _denormalise(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        cx, cy = self._centre
        return np.column_stack([cx + self._scale * u, cy + self._scale * v])

    def basis(self, xy: Any) -> np.ndarray:
        """Monomial matrix (N, T) at photo points (in normalised coordinates)."""
        u, v = self._normalise(as_points(xy))
        return basis(u, v, self.degree)

    def undistort(self, xy: Any) -> np.ndarray:
        m = self.basis(xy)
        return self._denormalise(m @ self.coef_x, m @ self.coef_y)

    def jacobian(self, xy: Any) -> np.ndarray:
        u, v = self._normalise(as_points(xy))
        _, du, dv = basis(u, v, self.degree, derivatives=True)
        jac = np.empty((u.size, 2, 2))
        jac[:, 0, 0] = du @ self.coef_x
        jac[:, 0, 1] = dv @ self.coef_x
        jac[:, 1, 0] = du @ self.coef_y
        jac[:, 1, 1] = dv @ self.coef_y
        return jac

    def _undistort_jac(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u, v = self._normalise(p)
        m, du, dv = basis(u, v, self.degree, derivatives=True)
        jac = np.empty((u.size, 2, 2))
        jac[:, 0, 0] = du @ self.coef_x
        jac[:, 0, 1] = dv @ self.coef_x
        jac[:, 1, 0] = du @ self.coef_y
        jac[:, 1, 1] = dv @ self.coef_y
        return self._denormalise(m @ self.coef_x, m @ self.coef_y), jac

    def fit_inverse(self, step: float | None = None, margin: float | None = None, *,
                    points: np.ndarray | None = None) -> None:
        """Fit the inverse polynomial on a dense grid of the frame (plus a margin).

        Parameters
        ----------
        step : float, optional
            Grid spacing in pixels (default: the larger image side / 60).
        margin : float, optional
            Extra border in pixels (default: 3 % of the larger side).
        points : ndarray of shape (N, 2), optional
            Fit it on these points instead (the domain the polynomial is used on, when it is
            not the frame: the residual of a `CompositeModel` acts on corrected points).
        """
        big = max(self.image_size)
        margin = big * 0.03 if margin is None else margin
        p = frame_grid(self.image_size, step or big / 60.0, margin) if points is None else \
            as_points(points)
        q = self.undistort(p)
        uq, vq = self._normalise(q)
        up, vp = self._normalise(p)
        m = basis(uq, vq, self.inverse_degree)
        norms = np.linalg.norm(m, axis=0)
        norms[norms == 0] = 1.0
        sol, *_ = np.linalg.lstsq(m / norms, np.column_stack([up, vp]), rcond=None)
        sol /= norms[:, None]
        self._inv = (sol[:, 0].copy(), sol[:, 1].copy())

    def distort_initial(self, xy: Any) -> np.ndarray:
        """The inverse polynomial alone (before Newton polishing)."""
        if self._inv is None:
            self.fit_inverse()
        assert self._inv is not None
        u, v = self._normalise(as_points(xy))
        m = basis(u, v, self.inverse_degree)
        return self._denormalise(m @ self._inv[0], m @ self._inv[1])

    def distort(self, xy: Any) -> np.ndarray:
        q = as_points(xy)
        p0 = self.distort_initial(q)
        p, _ = newton_solve(self._undistort_jac, q, p0, tol=1e-9, max_iter=30,
                            max_step=0.1 * self._scale)
        return p

    # -- parameters -----------------------------------------------------------------------------
    def _maps(self) -> tuple[np.ndarray, np.ndarray, list[str]]:
        if not hasattr(self, "_cached_maps"):
            self._cached_maps = _param_map(self.degree)
        return self._cached_maps

    @property
    def param_names(self) -> list[str]:
        return list(self._maps()[2])

    @property
    def params(self) -> np.ndarray:
        tx, ty, _ = self._maps()
        ix, iy = identity_coefficients(self.degree)
        # tx and ty select coefficients (columns with a single +1), so the least-squares inverse of
        # [tx; ty] recovers the free part exactly when the model satisfies the gauge.
        t = np.vstack([tx, ty])
        theta, *_ = np.linalg.lstsq(t, np.concatenate([self.coef_x - ix, self.coef_y - iy]),
                                    rcond=None)
        return theta

    def gauge_violation(self) -> float:
        """How far the coefficients are from the gauge (0 for a fitted model)."""
        back = self.with_params(self.params)
        return float(max(np.abs(back.coef_x - self.coef_x).max(),
                         np.abs(back.coef_y - self.coef_y).max()))

    def with_params(self, params: np.ndarray) -> PolyModel:
        tx, ty, _ = self._maps()
        ix, iy = identity_coefficients(self.degree)
        theta = np.asarray(params, dtype=np.float64)
        return PolyModel(
            self.image_size, self.degree, ix + tx @ theta, iy + ty @ theta,
            centre=self._centre, scale=self._scale, inverse_degree=self.inverse_degree,
        )

    def with_degree(self, degree: int) -> PolyModel:
        """The same polynomial expressed at another degree (truncated if lower)."""
        e_new = monomial_exponents(degree)
        cx, cy = np.zeros(len(e_new)), np.zeros(len(e_new))
        for k, (i, j) in enumerate(e_new):
            if i + j <= self.degree:
                cx[k] = self.coef_x[_index(i, j)]
                cy[k] = self.coef_y[_index(i, j)]
        return PolyModel(self.image_size, degree, cx, cy, centre=self._centre, scale=self._scale)

    def dundistort_dparams(
        self, xy: np.ndarray, free: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        m = self.basis(xy)
        tx, ty, _ = self._maps()
        dq = np.stack([m @ tx, m @ ty], axis=1) * self._scale
        if free is not None:
            dq = dq[:, :, np.asarray(free)]
        return self._denormalise(m @ self.coef_x, m @ self.coef_y), dq

    def dundistort_dparams_xy(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The derivatives of `dundistort_dparams` (every parameter) as the two C-contiguous
        (N, P) arrays of x and of y, the same values (without the (N, 2, P) array the fit
        would split again)."""
        m = self.basis(xy)
        tx, ty, _ = self._maps()
        return (m @ tx) * self._scale, (m @ ty) * self._scale

    # -- serialisation --------------------------------------------------------------------------
    def _parameters_dict(self) -> dict[str, Any]:
        if self._inv is None:
            self.fit_inverse()
        assert self._inv is not None
        return {
            "degree": self.degree,
            "monomial_order": "by total degree k, then u^i v^(k-i) for i = k..0",
            "undistort": {"x": self.coef_x.tolist(), "y": self.coef_y.tolist()},
            "distort_initial": {
                "degree": self.inverse_degree,
                "x": self._inv[0].tolist(),
                "y": self._inv[1].tolist(),
            },
        }

    @classmethod
    def _from_parameters(cls, image_size, centre, scale, parameters):
        degree = int(require(parameters, "degree", "parameters"))
        und = require(parameters, "undistort", "parameters")
        cx = np.asarray(require(und, "x", "parameters.undistort"), dtype=np.float64)
        cy = np.asarray(require(und, "y", "parameters.undistort"), dtype=np.float64)
        inv = parameters.get("distort_initial")
        inv_deg, inv_coef = None, None
        if inv is not None:
            inv_deg = int(require(inv, "degree", "parameters.distort_initial"))
            inv_coef = (
                np.asarray(require(inv, "x", "parameters.distort_initial"), dtype=np.float64),
                np.asarray(require(inv, "y", "parameters.distort_initial"), dtype=np.float64),
            )
        return cls(image_size, degree, cx, cy, centre=centre, scale=scale,
                   inverse_degree=inv_deg, inverse_coef=inv_coef)
