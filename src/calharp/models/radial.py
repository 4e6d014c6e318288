"""Brown's radial (and decentring) plumb-line model, photo to corrected.

With ``u = (x - cx) / s``, ``v = (y - cy) / s`` and ``r^2 = u^2 + v^2``::

    L  = 1 + k1 r^2 + k2 r^4 + k3 r^6
    qu = u L + p1 (r^2 + 2 u^2) + 2 p2 u v
    qv = v L + p2 (r^2 + 2 v^2) + 2 p1 u v
    q  = c + s (qu, qv)

The centre c is free; s is a fixed normalisation length (default half the image diagonal).

References
----------
D. C. Brown, "Close-range camera calibration", Photogrammetric Engineering 37(8), 1971.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .base import ExplicitUndistort, as_points, default_centre, default_scale, require

__all__ = ["RadialModel"]


class RadialModel(ExplicitUndistort):
    """Brown radial model k1..k3 with a free centre and optional tangential p1, p2.

    Parameters
    ----------
    image_size : (W, H)
    k : sequence of float
        Radial coefficients k1.. (1 to 3 of them) in normalised units.
    centre : (cx, cy), optional
        Distortion centre in pixels (default: the image centre). A fitted parameter.
    tangential : (p1, p2), optional
        Decentring coefficients; None to leave them out of the model.
    scale : float, optional
        Normalisation length in pixels (default: half the diagonal). Not fitted.
    """

    type_name = "radial"

    def __init__(
        self,
        image_size: Sequence[int],
        k: Sequence[float] | np.ndarray = (0.0,),
        *,
        centre: Sequence[float] | np.ndarray | None = None,
        tangential: Sequence[float] | np.ndarray | None = None,
        scale: float | None = None,
    ) -> None:
        super().__init__(image_size)
        k = [float(v) for v in k]
        if not 1 <= len(k) <= 3:
            raise ValueError(f"k should hold 1 to 3 radial coefficients, got {len(k)}")
        self.k = np.array(k)
        self.tangential = None if tangential is None else np.array(tangential, dtype=np.float64)
        if self.tangential is not None and self.tangential.shape != (2,):
            raise ValueError("tangential should be (p1, p2)")
        self._centre = np.array(centre if centre is not None else default_centre(self.image_size),
                                dtype=np.float64)
        self._scale = float(scale) if scale is not None else default_scale(self.image_size)

    @property
    def centre(self) -> tuple[float, float]:
        return (float(self._centre[0]), float(self._centre[1]))

    @property
    def scale(self) -> float:
        return self._scale

    def _forward(self, p: np.ndarray, want_jac: bool = True
                 ) -> tuple[np.ndarray, np.ndarray]:
        s = self._scale
        u = (p[:, 0] - self._centre[0]) / s
        v = (p[:, 1] - self._centre[1]) / s
        r2 = u * u + v * v
        lam = np.ones_like(r2)
        dlam = np.zeros_like(r2) if want_jac else None  # dL / d(r^2)
        rp = np.ones_like(r2)
        for n, kn in enumerate(self.k, start=1):
            if dlam is not None:
                dlam += n * kn * rp
            rp = rp * r2
            lam += kn * rp
        qu, qv = u * lam, v * lam
        if self.tangential is not None:
            p1, p2 = self.tangential
            qu = qu + p1 * (r2 + 2 * u * u) + 2 * p2 * u * v
            qv = qv + p2 * (r2 + 2 * v * v) + 2 * p1 * u * v
        q = np.column_stack([self._centre[0] + s * qu, self._centre[1] + s * qv])
        if dlam is None:
            return q, np.empty((0, 2, 2))
        jac = np.empty((u.size, 2, 2))
        jac[:, 0, 0] = lam + 2 * u * u * dlam
        jac[:, 0, 1] = 2 * u * v * dlam
        jac[:, 1, 0] = jac[:, 0, 1]
        jac[:, 1, 1] = lam + 2 * v * v * dlam
        if self.tangential is not None:
            jac[:, 0, 0] += 6 * p1 * u + 2 * p2 * v
            jac[:, 0, 1] += 2 * p1 * v + 2 * p2 * u
            jac[:, 1, 0] += 2 * p2 * u + 2 * p1 * v
            jac[:, 1, 1] += 6 * p2 * v + 2 * p1 * u
        return q, jac

    @property
    def param_names(self) -> list[str]:
        names = ["cx", "cy"] + [f"k{n}" for n in range(1, self.k.size + 1)]
        if self.tangential is not None:
            names += ["p1", "p2"]
        return names

    @property
    def params(self) -> np.ndarray:
        parts = [self._centre, self.k]
        if self.tangential is not None:
            parts.append(self.tangential)
        return np.concatenate(parts)

    def with_params(self, params: np.ndarray) -> RadialModel:
        t = np.asarray(params, dtype=np.float64)
        nk = self.k.size
        return RadialModel(
            self.image_size, t[2:2 + nk], centre=t[:2],
            tangential=None if self.tangential is None else t[2 + nk:4 + nk], scale=self._scale,
        )

    def dundistort_dparams(self, xy, free=None):
        p = as_points(xy)
        s = self._scale
        u = (p[:, 0] - self._centre[0]) / s
        v = (p[:, 1] - self._centre[1]) / s
        q, jac = self._forward(p)
        cols = []
        # d q / d c = I - J (q moves with c, and u depends on -c / s)
        cols.append(np.stack([1 - jac[:, 0, 0], -jac[:, 1, 0]], axis=1))
        cols.append(np.stack([-jac[:, 0, 1], 1 - jac[:, 1, 1]], axis=1))
        r2 = u * u + v * v
        rp = np.ones_like(r2)
        for _ in range(self.k.size):
            rp = rp * r2
            cols.append(np.stack([s * u * rp, s * v * rp], axis=1))
        if self.tangential is not None:
            cols.append(np.stack([s * (r2 + 2 * u * u), s * 2 * u * v], axis=1))
            cols.append(np.stack([s * 2 * u * v, s * (r2 + 2 * v * v)], axis=1))
        dq = np.stack(cols, axis=2)
        if free is not None:
            dq = dq[:, :, np.asarray(free)]
        return q, dq

    def _parameters_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"k": self.k.tolist()}
        d["tangential"] = None if self.tangential is None else self.tangential.tolist()
        return d

    @classmethod
    def _from_parameters(cls, image_size, centre, scale, parameters):
        k = require(parameters, "k", "parameters")
        return cls(image_size, k, centre=centre, tangential=parameters.get("tangential"),
                   scale=scale)
