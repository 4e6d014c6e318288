"""OpenCV's rational + tangential + thin-prism model, corrected to photo (as ``cv2.projectPoints``).

With ``x = (qx - cx) / f``, ``y = (qy - cy) / f`` and ``r^2 = x^2 + y^2``::

    R  = (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6)
    xd = x R + 2 p1 x y + p2 (r^2 + 2 x^2) + s1 r^2 + s2 r^4
    yd = y R + p1 (r^2 + 2 y^2) + 2 p2 x y + s3 r^2 + s4 r^4
    p  = (cx + f xd, cy + f yd)

``distort`` is this explicit map (OpenCV's camera matrix ``[[f, 0, cx], [0, f, cy], [0, 0, 1]]``);
``undistort`` solves it with Newton's method (tolerance 1e-9 px), which is what
``cv2.undistortPoints(..., P=K, criteria=(COUNT | EPS, 100, 1e-14))`` computes.

The focal length f is a *nominal* normalisation here: straightness cannot observe it (scaling f by
a and k1, k2, k3 by a^2, a^4, a^6 gives the same pixel map; likewise for the other terms), so only
the combinations k1 / f^2, ... are measured. Quote f with the coefficients.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .base import DistortionModel, as_points, default_centre, default_scale, newton_solve

__all__ = ["OpenCVModel", "OPENCV_COEFFS"]

OPENCV_COEFFS = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4")
"""The order of OpenCV's ``distCoeffs`` vector (14-coefficient form without tau_x, tau_y)."""


class OpenCVModel(DistortionModel):
    """OpenCV rational model with fx = fy = f, a free centre and 12 coefficients.

    Parameters
    ----------
    image_size : (W, H)
    coeffs : dict or sequence, optional
        Coefficients by name (``{"k1": ..., "p1": ...}``, missing ones are 0) or a sequence in
        OpenCV's ``distCoeffs`` order (k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4; shorter is
        padded with zeros).
    centre : (cx, cy), optional
        Principal point in pixels (default: the image centre). A fitted parameter.
    focal : float, optional
        Nominal focal length f in pixels (default: half the diagonal). Not fitted (unobservable).
    """

    type_name = "opencv"

    def __init__(
        self,
        image_size: Sequence[int],
        coeffs: dict[str, float] | Sequence[float] | None = None,
        *,
        centre: Sequence[float] | None = None,
        focal: float | None = None,
    ) -> None:
        super().__init__(image_size)
        vals = dict.fromkeys(OPENCV_COEFFS, 0.0)
        if isinstance(coeffs, dict):
            unknown = set(coeffs) - set(OPENCV_COEFFS)
            if unknown:
                raise ValueError(f"unknown OpenCV coefficients {sorted(unknown)}")
            vals.update({k: float(v) for k, v in coeffs.items()})
        elif coeffs is not None:
            seq = [float(c) for c in coeffs]
            if len(seq) > len(OPENCV_COEFFS):
                raise ValueError(
                    f"at most {len(OPENCV_COEFFS)} OpenCV coefficients, got {len(seq)}")
            vals.update(zip(OPENCV_COEFFS, seq, strict=False))
        self.coeffs = vals
        self._centre = np.array(centre if centre is not None else default_centre(self.image_size),
                                dtype=np.float64)
        self.focal = float(focal) if focal is not None else default_scale(self.image_size)
        if not self.focal > 0:
            raise ValueError(f"focal should be > 0, got {focal}")

    @property
    def centre(self) -> tuple[float, float]:
        return (float(self._centre[0]), float(self._centre[1]))

    @property
    def scale(self) -> float:
        return self.focal

    def camera_matrix(self) -> np.ndarray:
        """OpenCV's 3x3 camera matrix K."""
        return np.array([[self.focal, 0, self._centre[0]], [0, self.focal, self._centre[1]],
                         [0, 0, 1.0]])

    def dist_coeffs(self) -> np.ndarray:
        """OpenCV's ``distCoeffs`` vector (12 entries)."""
        return np.array([self.coeffs[n] for n in OPENCV_COEFFS])

    def _terms(self, q: np.ndarray):
        c = self.coeffs
        x = (q[:, 0] - self._centre[0]) / self.focal
        y = (q[:, 1] - self._centre[1]) / self.focal
        r2 = x * x + y * y
        r4 = r2 * r2
        r6 = r4 * r2
        a = 1 + c["k1"] * r2 + c["k2"] * r4 + c["k3"] * r6
        b = 1 + c["k4"] * r2 + c["k5"] * r4 + c["k6"] * r6
        return x, y, r2, r4, r6, a, b

    def _forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distort with its Jacobian d p / d q."""
        c = self.coeffs
        x, y, r2, r4, r6, a, b = self._terms(q)
        rad = a / b
        da = c["k1"] + 2 * c["k2"] * r2 + 3 * c["k3"] * r4
        db = c["k4"] + 2 * c["k5"] * r2 + 3 * c["k6"] * r4
        drad = (da * b - a * db) / (b * b)  # d R / d(r^2)
        p1, p2 = c["p1"], c["p2"]
        sx = c["s1"] + 2 * c["s2"] * r2  # d(s1 r^2 + s2 r^4) / d(r^2)
        sy = c["s3"] + 2 * c["s4"] * r2
        xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + c["s1"] * r2 + c["s2"] * r4
        yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + c["s3"] * r2 + c["s4"] * r4
        jac = np.empty((x.size, 2, 2))
        jac[:, 0, 0] = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x + 2 * x * sx
        jac[:, 0, 1] = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y + 2 * y * sx
        jac[:, 1, 0] = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y + 2 * x * sy
        jac[:, 1, 1] = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x + 2 * y * sy
        p = np.column_stack([self._centre[0] + self.focal * xd, self._centre[1] + self.focal * yd])
        return p, jac

    def distort(self, xy: Any) -> np.ndarray:
        return self._forward(as_points(xy))[0]

    def undistort(self, xy: Any) -> np.ndarray:
        p = as_points(xy)
        q, _ = newton_solve(self._forward, p, p.copy(), tol=1e-9, max_iter=50,
                            max_step=0.1 * self.focal)
        return q

    def jacobian(self, xy: Any) -> np.ndarray:
        q = self.undistort(xy)
        return np.linalg.inv(self._forward(q)[1])

    @property
    def param_names(self) -> list[str]:
        return ["cx", "cy", "k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2", "s1", "s2", "s3", "s4"]

    @property
    def params(self) -> np.ndarray:
        return np.concatenate([self._centre, [self.coeffs[n] for n in self.param_names[2:]]])

    def with_params(self, params: np.ndarray) -> OpenCVModel:
        t = np.asarray(params, dtype=np.float64)
        return OpenCVModel(self.image_size, dict(zip(self.param_names[2:], t[2:], strict=True)),
                           centre=t[:2], focal=self.focal)

    def dundistort_dparams(self, xy, free=None, *, start=None):
        # Implicit function theorem: distort(q(theta), theta) = p, so
        # dq/dtheta = -(dD/dq)^-1 dD/dtheta.
        p = as_points(xy)
        if start is None:  # a fit passes the undistorted points it already has
            q = self.undistort(p)
        else:
            q, _ = newton_solve(self._forward, p, start, tol=1e-9, max_iter=50,
                                max_step=0.1 * self.focal)
        x, y, r2, r4, r6, a, b = self._terms(q)
        _, jac = self._forward(q)
        f = self.focal
        cols = [
            np.stack([1 - jac[:, 0, 0], -jac[:, 1, 0]], axis=1),
            np.stack([-jac[:, 0, 1], 1 - jac[:, 1, 1]], axis=1),
        ]
        for rn in (r2, r4, r6):
            cols.append(np.stack([f * x * rn / b, f * y * rn / b], axis=1))
        for rn in (r2, r4, r6):
            g = -a * rn / (b * b)
            cols.append(np.stack([f * x * g, f * y * g], axis=1))
        zero = np.zeros_like(x)
        cols.append(np.stack([f * 2 * x * y, f * (r2 + 2 * y * y)], axis=1))  # p1
        cols.append(np.stack([f * (r2 + 2 * x * x), f * 2 * x * y], axis=1))  # p2
        cols.append(np.stack([f * r2, zero], axis=1))  # s1
        cols.append(np.stack([f * r4, zero], axis=1))  # s2
        cols.append(np.stack([zero, f * r2], axis=1))  # s3
        cols.append(np.stack([zero, f * r4], axis=1))  # s4
        dd = np.stack(cols, axis=2)
        if free is not None:
            dd = dd[:, :, np.asarray(free)]
        inv = np.linalg.inv(jac)
        return q, -np.einsum("nij,njk->nik", inv, dd)

    def _parameters_dict(self) -> dict[str, Any]:
        return {
            "focal": self.focal,
            "focal_note": "nominal normalisation, not observable from straightness",
            "coeffs": {n: self.coeffs[n] for n in OPENCV_COEFFS},
        }

    @classmethod
    def _from_parameters(cls, image_size, centre, scale, parameters):
        from .io import require

        coeffs = require(parameters, "coeffs", "parameters")
        if not isinstance(coeffs, dict):
            raise ValueError("parameters.coeffs should be an object of named coefficients")
        return cls(image_size, coeffs, centre=centre, focal=parameters.get("focal", scale))
