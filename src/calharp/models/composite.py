"""A physical correction followed by a polynomial residual, photo to corrected.

::

    q = R(P(p))

``P`` is a physical model (``radial``, ``division`` or ``opencv``) fitted to the lines, and ``R`` a
bivariate polynomial (`PolyModel`, normalised about the physically corrected frame) fitted after
it with a ridge penalty on its field, so that it bends the physical correction only where the
lines ask it to (`calharp.fit.residual`). ``distort`` is ``P^-1(R^-1(q))``, each by its own
model's method.

A residual polynomial is defined modulo a homography, as `PolyModel` is (its affine part is the
identity and two projective terms are fixed): the composite is thus one member of a class of
maps equal modulo a homography, which straightness cannot tell apart.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .base import DistortionModel, as_points, frame_grid, require
from .poly import PolyModel

__all__ = ["CompositeModel"]

#: types a composite's physical part may be
PHYSICAL_TYPES = ("radial", "division", "opencv")


class CompositeModel(DistortionModel):
    """A physical model, then a polynomial residual of the corrected points.

    Parameters
    ----------
    physical : DistortionModel
        The physical correction (radial, division or opencv).
    residual : PolyModel
        The polynomial applied to the physically corrected points (same `image_size`).
    weight : float
        The ridge weight the residual was fitted with (for the record; see
        `calharp.fit.residual.fit_residual`).
    """

    type_name = "composite"

    def __init__(self, physical: DistortionModel, residual: PolyModel, *,
                 weight: float = 0.0) -> None:
        super().__init__(physical.image_size)
        if physical.type_name not in PHYSICAL_TYPES:
            raise ValueError(f"the physical part of a composite model should be one of "
                             f"{', '.join(PHYSICAL_TYPES)}, got {physical.type_name!r}")
        if not isinstance(residual, PolyModel):
            raise ValueError("the residual of a composite model should be a poly model")
        if tuple(residual.image_size) != tuple(physical.image_size):
            raise ValueError(f"the residual's image size {residual.image_size} differs from "
                             f"the physical model's {physical.image_size}")
        self.physical = physical
        self.residual = residual
        self.weight = float(weight)

    @classmethod
    def residual_template(cls, physical: DistortionModel, degree: int) -> PolyModel:
        """The identity polynomial of `degree` normalised about the frame as `physical`
        corrects it (the centre and half the diagonal of its bounding box): the residual acts
        on corrected points, which a strong correction moves away from the photo's frame."""
        g = physical.undistort(frame_grid(physical.image_size, max(physical.image_size) / 24))
        g = g[np.all(np.isfinite(g), axis=1)]
        if not len(g):
            raise ValueError("the physical model cannot correct the frame")
        lo, hi = g.min(axis=0), g.max(axis=0)
        return PolyModel(physical.image_size, degree, centre=tuple((lo + hi) / 2),
                         scale=0.5 * float(np.hypot(*(hi - lo))))

    def fit_inverse(self) -> None:
        """Fit the residual's inverse polynomial on the frame as the physical model corrects
        it (with a 3% margin), where `distort` uses it."""
        big = max(self.image_size)
        g = self.physical.undistort(frame_grid(self.image_size, big / 60.0, big * 0.03))
        self.residual.fit_inverse(points=g[np.all(np.isfinite(g), axis=1)])

    @property
    def centre(self) -> tuple[float, float]:
        return self.physical.centre

    @property
    def scale(self) -> float:
        return self.physical.scale

    def undistort(self, xy: Any) -> np.ndarray:
        return self.residual.undistort(self.physical.undistort(as_points(xy)))

    def distort(self, xy: Any) -> np.ndarray:
        return self.physical.distort(self.residual.distort(as_points(xy)))

    def jacobian(self, xy: Any) -> np.ndarray:
        p = as_points(xy)
        q = self.physical.undistort(p)
        return np.einsum("nij,njk->nik", self.residual.jacobian(q), self.physical.jacobian(p))

    @property
    def n_physical(self) -> int:
        """How many of `params` are the physical model's (they come first)."""
        return self.physical.n_params

    @property
    def param_names(self) -> list[str]:
        return ([f"physical.{n}" for n in self.physical.param_names]
                + [f"residual.{n}" for n in self.residual.param_names])

    @property
    def params(self) -> np.ndarray:
        return np.concatenate([self.physical.params, self.residual.params])

    def with_params(self, params: np.ndarray) -> CompositeModel:
        t = np.asarray(params, dtype=np.float64)
        k = self.n_physical
        return CompositeModel(self.physical.with_params(t[:k]), self.residual.with_params(t[k:]),
                              weight=self.weight)

    def dundistort_dparams(self, xy: Any, free: np.ndarray | None = None
                           ) -> tuple[np.ndarray, np.ndarray]:
        """Corrected points and their derivatives by the chain rule through both parts:
        ``dq/dtheta_P = J_R(P(p)) dP/dtheta_P`` and ``dq/dtheta_R = dR/dtheta_R (P(p))``."""
        p = as_points(xy)
        k = self.n_physical
        idx = np.arange(self.n_params) if free is None else np.asarray(free, dtype=int)
        fp, fr = idx[idx < k], idx[idx >= k] - k
        qp, dqp = self.physical.dundistort_dparams(p, fp)
        q, dqr = self.residual.dundistort_dparams(qp, fr)
        jr = self.residual.jacobian(qp)
        dq = np.concatenate([np.einsum("nij,njk->nik", jr, dqp), dqr], axis=2)
        order = np.argsort(np.concatenate([np.flatnonzero(idx < k), np.flatnonzero(idx >= k)]),
                           kind="stable")
        return q, dq[:, :, order]

    def residual_field(self, grid: int | tuple[int, int] = (36, 24)) -> dict[str, Any]:
        """What the residual adds to the physical correction over the frame, modulo a
        homography: ``{"max_px", "rms_px", "at_px"}`` (`field_difference` of the composite and
        its physical part)."""
        from .compare import field_difference

        fd = field_difference(self, self.physical, self.image_size, grid=grid)
        return {"max_px": fd.max_px, "rms_px": fd.rms_px,
                "at_px": [float(v) for v in fd.max_at_px]}

    def _parameters_dict(self) -> dict[str, Any]:
        if self.residual._inv is None:
            self.fit_inverse()

        def part(m: DistortionModel) -> dict[str, Any]:
            return {"type": m.type_name, "centre": [float(v) for v in m.centre],
                    "scale": float(m.scale), "parameters": m._parameters_dict()}

        return {"weight": self.weight, "physical": part(self.physical),
                "residual": part(self.residual),
                "order": "undistort = residual(physical(p)); distort = physical^-1(residual^-1(q))"}

    @classmethod
    def _from_parameters(cls, image_size, centre, scale, parameters):
        from .division import DivisionModel
        from .opencv import OpenCVModel
        from .radial import RadialModel

        reg: dict[str, type[DistortionModel]] = {
            m.type_name: m for m in (RadialModel, DivisionModel, OpenCVModel, PolyModel)}

        def part(key: str, allowed: Sequence[str]) -> DistortionModel:
            d = require(parameters, key, "parameters")
            kind = require(d, "type", f"parameters.{key}")
            if kind not in allowed:
                raise ValueError(f"parameters.{key}.type should be one of {', '.join(allowed)}, "
                                 f"got {kind!r}")
            c = require(d, "centre", f"parameters.{key}")
            s = float(require(d, "scale", f"parameters.{key}"))
            if len(c) != 2 or not (np.all(np.isfinite(np.asarray(c, dtype=float))) and s > 0):
                raise ValueError(f"parameters.{key}: centre should be two numbers and scale > 0")
            return reg[kind]._from_parameters(image_size, (float(c[0]), float(c[1])), s,
                                              require(d, "parameters", f"parameters.{key}"))

        physical = part("physical", PHYSICAL_TYPES)
        residual = part("residual", ("poly",))
        assert isinstance(residual, PolyModel)
        return cls(physical, residual, weight=float(parameters.get("weight", 0.0)))
