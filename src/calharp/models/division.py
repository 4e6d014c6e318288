"""Division model (Fitzgibbon; Aleman-Flores et al.), photo to corrected.

With ``r = |p - c| / s``::

    q = c + (p - c) / (1 + k1 r^2 + k2 r^4)

The centre c is free; s is a fixed normalisation length (default half the image diagonal).

References
----------
A. W. Fitzgibbon, "Simultaneous linear estimation of multiple view geometry and lens distortion",
CVPR 2001, doi:10.1109/CVPR.2001.990465.
M. Aleman-Flores et al., "Automatic Lens Distortion Correction Using One-Parameter Division
Models", IPOL 4, 2014, doi:10.5201/ipol.2014.106.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .base import ExplicitUndistort, as_points, default_centre, default_scale, require

__all__ = ["DivisionModel"]


class DivisionModel(ExplicitUndistort):
    """One- or two-parameter division model with a free centre.

    Parameters
    ----------
    image_size : (W, H)
    k : sequence of float
        (k1,) or (k1, k2), in normalised units.
    centre : (cx, cy), optional
        Distortion centre in pixels (default: the image centre). A fitted parameter.
    scale : float, optional
        Normalisation length in pixels (default: half the diagonal). Not fitted.
    """

    type_name = "division"

    def __init__(
        self,
        image_size: Sequence[int],
        k: Sequence[float] | np.ndarray = (0.0,),
        *,
        centre: Sequence[float] | np.ndarray | None = None,
        scale: float | None = None,
    ) -> None:
        super().__init__(image_size)
        k = [float(v) for v in k]
        if len(k) not in (1, 2):
            raise ValueError(f"k should hold 1 or 2 coefficients, got {len(k)}")
        self.k = np.array(k)
        self._centre = np.array(centre if centre is not None else default_centre(self.image_size),
                                dtype=np.float64)
        self._scale = float(scale) if scale is not None else default_scale(self.image_size)

    @property
    def centre(self) -> tuple[float, float]:
        return (float(self._centre[0]), float(self._centre[1]))

    @property
    def scale(self) -> float:
        return self._scale

    def _terms(self, p: np.ndarray):
        s = self._scale
        u = (p[:, 0] - self._centre[0]) / s
        v = (p[:, 1] - self._centre[1]) / s
        r2 = u * u + v * v
        k1 = self.k[0]
        k2 = self.k[1] if self.k.size > 1 else 0.0
        den = 1 + k1 * r2 + k2 * r2 * r2
        dden = k1 + 2 * k2 * r2  # d den / d(r^2)
        return u, v, r2, den, dden

    def _forward(self, p: np.ndarray, want_jac: bool = True
                 ) -> tuple[np.ndarray, np.ndarray]:
        u, v, _, den, dden = self._terms(p)
        q = np.column_stack([self._centre[0] + self._scale * u / den,
                             self._centre[1] + self._scale * v / den])
        if not want_jac:
            return q, np.empty((0, 2, 2))
        jac = np.empty((u.size, 2, 2))
        g = -2 * dden / (den * den)  # d(1/den)/du = g u
        jac[:, 0, 0] = 1 / den + u * u * g
        jac[:, 0, 1] = u * v * g
        jac[:, 1, 0] = jac[:, 0, 1]
        jac[:, 1, 1] = 1 / den + v * v * g
        return q, jac

    @property
    def param_names(self) -> list[str]:
        return ["cx", "cy"] + [f"k{n}" for n in range(1, self.k.size + 1)]

    @property
    def params(self) -> np.ndarray:
        return np.concatenate([self._centre, self.k])

    def with_params(self, params: np.ndarray) -> DivisionModel:
        t = np.asarray(params, dtype=np.float64)
        return DivisionModel(self.image_size, t[2:], centre=t[:2], scale=self._scale)

    def dundistort_dparams(self, xy, free=None):
        p = as_points(xy)
        u, v, r2, den, _ = self._terms(p)
        q, jac = self._forward(p)
        s = self._scale
        cols = [
            np.stack([1 - jac[:, 0, 0], -jac[:, 1, 0]], axis=1),
            np.stack([-jac[:, 0, 1], 1 - jac[:, 1, 1]], axis=1),
        ]
        rp = np.ones_like(r2)
        for _ in range(self.k.size):
            rp = rp * r2
            f = -s * rp / (den * den)
            cols.append(np.stack([f * u, f * v], axis=1))
        dq = np.stack(cols, axis=2)
        if free is not None:
            dq = dq[:, :, np.asarray(free)]
        return q, dq

    def _parameters_dict(self) -> dict[str, Any]:
        return {"k": self.k.tolist()}

    @classmethod
    def _from_parameters(cls, image_size, centre, scale, parameters):
        return cls(image_size, require(parameters, "k", "parameters"), centre=centre, scale=scale)
