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

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .base import DistortionModel, as_points, default_centre, default_scale, require

__all__ = ["OpenCVModel", "OPENCV_COEFFS"]

OPENCV_COEFFS = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4")
"""The order of OpenCV's ``distCoeffs`` vector (14-coefficient form without tau_x, tau_y)."""

GRID_START_MIN = 4096
"""From this many points on, `OpenCVModel.undistort` starts Newton from a coarse grid's solution."""
GRID_START_NODES = 1024
"""Nodes of that grid (over the points' bounding box)."""
SOLVE_CHUNK = 8192
"""Points `OpenCVModel.undistort` iterates together (their arrays stay in the cache)."""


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
        centre: Sequence[float] | np.ndarray | None = None,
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

    def _map_n(self, x: np.ndarray, y: np.ndarray):
        """The map in normalised coordinates: (xd, yd), with the terms its Jacobian reuses
        (`_jac_n`)."""
        c = self.coeffs
        r2 = x * x + y * y
        r4 = r2 * r2
        r6 = r4 * r2
        a = 1 + c["k1"] * r2 + c["k2"] * r4 + c["k3"] * r6
        b = 1 + c["k4"] * r2 + c["k5"] * r4 + c["k6"] * r6
        rad = a / b
        p1, p2 = c["p1"], c["p2"]
        xy = x * y
        xd = x * rad + 2 * p1 * xy + p2 * (r2 + 2 * x * x) + c["s1"] * r2 + c["s2"] * r4
        yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * xy + c["s3"] * r2 + c["s4"] * r4
        return xd, yd, (r2, r4, r6, a, b, rad, xy)

    def _jac_n(self, x: np.ndarray, y: np.ndarray, terms: tuple[np.ndarray, ...]):
        """The Jacobian entries j00, j01, j10, j11 of the map (d xd / d x, ...; the same as
        d p / d q in pixels) at (x, y), from the terms `_map_n` gave there."""
        c = self.coeffs
        r2, r4, _, a, b, rad, xy = terms
        da = c["k1"] + 2 * c["k2"] * r2 + 3 * c["k3"] * r4
        db = c["k4"] + 2 * c["k5"] * r2 + 3 * c["k6"] * r4
        drad = (da * b - a * db) / (b * b)
        p1, p2 = c["p1"], c["p2"]
        sx = c["s1"] + 2 * c["s2"] * r2
        sy = c["s3"] + 2 * c["s4"] * r2
        off = 2 * xy * drad + 2 * p1 * x + 2 * p2 * y
        j00 = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x + 2 * x * sx
        j01 = off + 2 * y * sx
        j10 = off + 2 * x * sy
        j11 = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x + 2 * y * sy
        return j00, j01, j10, j11

    def _forward_n(self, x: np.ndarray, y: np.ndarray):
        """The map in normalised coordinates: (xd, yd) and the Jacobian entries j00, j01, j10,
        j11 (d xd / d x, ...; the same as d p / d q in pixels), with the terms the parameter
        derivatives need."""
        xd, yd, terms = self._map_n(x, y)
        j00, j01, j10, j11 = self._jac_n(x, y, terms)
        r2, r4, r6, a, b, _, _ = terms
        return xd, yd, j00, j01, j10, j11, (r2, r4, r6, a, b)

    def _solve(self, p: np.ndarray, start: np.ndarray | Callable[[np.ndarray], np.ndarray], *,
               tol: float = 1e-9, max_iter: int = 50) -> tuple[np.ndarray, np.ndarray]:
        """Newton's method for ``distort(q) = p`` from `start` (as `newton_solve`, in normalised
        coordinates: each point stops when its residual is below `tol` px, steps are clipped to
        0.1 f, points that do not converge are NaN).

        The points are solved `SOLVE_CHUNK` at a time (each point's iterations are its own,
        so the solution is the same; a chunk's arrays stay in the processor's cache).

        `start` may also be a function of a chunk's points giving their starts (made chunk by
        chunk, as `undistort` makes them from its grid).

        Returns the normalised solution (x, y), shape (N,) each.
        """
        n = p.shape[0]
        if n <= SOLVE_CHUNK:
            return self._solve_chunk(p, start(p) if callable(start) else start, tol, max_iter)
        x, y = np.empty(n), np.empty(n)
        for s in range(0, n, SOLVE_CHUNK):
            e = min(s + SOLVE_CHUNK, n)
            pc = p[s:e]
            x[s:e], y[s:e] = self._solve_chunk(pc, start(pc) if callable(start) else start[s:e],
                                               tol, max_iter)
        return x, y

    def _solve_chunk(self, p: np.ndarray, start: np.ndarray, tol: float, max_iter: int
                     ) -> tuple[np.ndarray, np.ndarray]:
        """`_solve` of one chunk of points: the map at every point still iterating, its
        Jacobian only at those that have not converged."""
        f = self.focal
        cx, cy = self._centre
        tx = (p[:, 0] - cx) / f
        ty = (p[:, 1] - cy) / f
        x = (start[:, 0] - cx) / f
        y = (start[:, 1] - cy) / f
        tol_n = tol / f
        max_step = 0.1
        n = x.size
        conv = np.zeros(n, dtype=bool)
        active = None  # None: all points, in place
        xa, ya, txa, tya = x.copy(), y.copy(), tx, ty
        for _ in range(max_iter):
            if xa.size == 0:
                break
            xd, yd, terms = self._map_n(xa, ya)
            rx = xd - txa
            ry = yd - tya
            err = np.hypot(rx, ry)
            done = err < tol_n
            if done.all():  # the usual last iteration: every point converged
                where = slice(None) if active is None else active
                conv[where] = True
                x[where] = xa
                y[where] = ya
                xa = xa[:0]
                break
            keep = ~done & np.isfinite(err)
            idx = np.arange(n) if active is None else active
            if done.any():
                sel = idx[done]
                conv[sel] = True
                x[sel] = xa[done]
                y[sel] = ya[done]
            if not keep.all():
                active = idx[keep]
                xa, ya, txa, tya, rx, ry = xa[keep], ya[keep], txa[keep], tya[keep], \
                    rx[keep], ry[keep]
                if xa.size == 0:
                    break
                terms = tuple(t[keep] for t in terms)
            j00, j01, j10, j11 = self._jac_n(xa, ya, terms)
            det = j00 * j11 - j01 * j10
            with np.errstate(divide="ignore", invalid="ignore"):
                dx = (j11 * rx - j01 * ry) / det
                dy = (-j10 * rx + j00 * ry) / det
                length = np.hypot(dx, dy)
                factor = np.minimum(1.0, max_step / np.maximum(length, 1e-300))
            xa -= dx * factor
            ya -= dy * factor
        if xa.size:
            idx = np.arange(n) if active is None else active
            xd, yd, _ = self._map_n(xa, ya)
            ok = np.hypot(xd - txa, yd - tya) < tol_n
            conv[idx[ok]] = True
            x[idx] = xa
            y[idx] = ya
        x[~conv] = np.nan
        y[~conv] = np.nan
        return x, y

    def _to_px(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.column_stack([self._centre[0] + self.focal * x, self._centre[1] + self.focal * y])

    def distort(self, xy: Any) -> np.ndarray:
        return self._forward(as_points(xy))[0]

    def undistort(self, xy: Any, *, start: Any = None, max_iter: int = 50) -> np.ndarray:
        """Photo pixels (N, 2) to corrected pixels, by Newton's method from `start`.

        Without `start`, many points (at least `GRID_START_MIN`) start from the solution on a
        coarse grid over their bounding box, interpolated (bilinear): Newton then converges in
        two or three steps instead of the tens a strong lens takes from the photo point (steps
        are clipped to 0.1 f). Points that do not converge from there are solved again from
        the photo point, so as many converge as from it; the solution is the same to the
        tolerance (1e-9 px).
        """
        p = as_points(xy)
        if start is not None:
            x, y = self._solve(p, as_points(start), max_iter=max_iter)
            return self._to_px(x, y)
        if p.shape[0] < GRID_START_MIN:
            x, y = self._solve(p, p, max_iter=max_iter)
            return self._to_px(x, y)
        grid = self._start_grid(p, max_iter)
        # each chunk's start, then its solution
        x, y = self._solve(p, lambda pc: self._grid_interp(grid, pc), max_iter=max_iter)
        bad = ~np.isfinite(x)
        if bad.any():
            x[bad], y[bad] = self._solve(p[bad], p[bad], max_iter=max_iter)
        return self._to_px(x, y)

    def _grid_start(self, p: np.ndarray, max_iter: int) -> np.ndarray:
        """Starting points for `undistort`: its solution on a grid of about `GRID_START_NODES`
        nodes over the bounding box of `p`, interpolated bilinearly (the photo point where a
        cell has a node that did not converge, or where `p` is not finite)."""
        return self._grid_interp(self._start_grid(p, max_iter), p)

    def _start_grid(self, p: np.ndarray, max_iter: int
                    ) -> tuple[float, float, float, int, int, np.ndarray, np.ndarray] | None:
        """The grid of `_grid_start`: (x0, y0, step, nx, ny, dx, dy), the solution's offsets
        from the nodes flat, row by row (None where no point of `p` is finite)."""
        px, py = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])
        ok = np.isfinite(px) & np.isfinite(py)
        if not ok.all():
            if not ok.any():
                return None
            px, py = px[ok], py[ok]
        lo = np.array([px.min(), py.min()])
        hi = np.array([px.max(), py.max()])
        span = np.maximum(hi - lo, 1e-9)
        step = max(float(np.sqrt(span[0] * span[1] / GRID_START_NODES)), 1.0)
        nx = int(np.ceil(span[0] / step)) + 1
        ny = int(np.ceil(span[1] / step)) + 1
        gx = np.linspace(lo[0], lo[0] + (nx - 1) * step, nx)
        gy = np.linspace(lo[1], lo[1] + (ny - 1) * step, ny)
        mx, my = np.meshgrid(gx, gy)
        nodes = np.column_stack([mx.ravel(), my.ravel()])
        qx, qy = self._solve(nodes, nodes, max_iter=max_iter)
        dx = self._centre[0] + self.focal * qx - nodes[:, 0]
        dy = self._centre[1] + self.focal * qy - nodes[:, 1]
        return float(lo[0]), float(lo[1]), step, nx, ny, dx, dy

    @staticmethod
    def _grid_interp(grid: tuple[float, float, float, int, int, np.ndarray, np.ndarray] | None,
                     p: np.ndarray) -> np.ndarray:
        """The starts of `_grid_start` at the points `p` from its grid (`_start_grid`)."""
        if grid is None:
            return p.copy()
        x0, y0, step, nx, ny, dx, dy = grid
        px, py = p[:, 0], p[:, 1]
        u = (px - x0) / step
        v = (py - y0) / step
        with np.errstate(invalid="ignore"):  # a point that is not finite: its start is itself
            i = np.clip(np.floor(u).astype(int), 0, max(nx - 2, 0))
            j = np.clip(np.floor(v).astype(int), 0, max(ny - 2, 0))
        fu, fv = u - i, v - j
        i1, j1 = np.minimum(i + 1, nx - 1), np.minimum(j + 1, ny - 1)
        k00, k01, k10, k11 = j * nx + i, j * nx + i1, j1 * nx + i, j1 * nx + i1
        gu, gv = 1 - fu, 1 - fv

        def interp(g: np.ndarray) -> np.ndarray:
            return (gv * (gu * g.take(k00) + fu * g.take(k01))
                    + fv * (gu * g.take(k10) + fu * g.take(k11)))

        sx, sy = interp(dx), interp(dy)
        good = np.isfinite(sx) & np.isfinite(sy)
        start = np.empty_like(p)
        start[:, 0] = np.where(good, px + sx, px)
        start[:, 1] = np.where(good, py + sy, py)
        return start

    def jacobian(self, xy: Any) -> np.ndarray:
        q = self.undistort(xy)
        return np.linalg.inv(self._forward(q)[1])

    def undistort_jac(self, q: np.ndarray, free: Sequence[int] | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Derivatives of the corrected points `q` (already solved: ``distort(q) = p``) with
        respect to the parameters ``free`` (indices into `param_names`; default all), by the
        implicit function theorem ``dq/dtheta = -(dD/dq)^-1 dD/dtheta``.

        Returns (dqx, dqy), C-contiguous arrays of shape (N, len(free)).
        """
        f = self.focal
        x = (q[:, 0] - self._centre[0]) / f
        y = (q[:, 1] - self._centre[1]) / f
        _, _, j00, j01, j10, j11, (r2, r4, r6, a, b) = self._forward_n(x, y)
        names = self.param_names
        cols = range(len(names)) if free is None else [int(k) for k in free]
        ddx = np.zeros((x.size, len(cols)))
        ddy = np.zeros((x.size, len(cols)))
        rn = {"2": r2, "4": r4, "6": r6}
        fb = f / b
        for j, k in enumerate(cols):
            name = names[k]
            if name == "cx":
                ddx[:, j] = 1 - j00
                ddy[:, j] = -j10
            elif name == "cy":
                ddx[:, j] = -j01
                ddy[:, j] = 1 - j11
            elif name in ("k1", "k2", "k3"):
                g = fb * rn[str(2 * int(name[1]))]
                ddx[:, j] = x * g
                ddy[:, j] = y * g
            elif name in ("k4", "k5", "k6"):
                g = -f * a * rn[str(2 * (int(name[1]) - 3))] / (b * b)
                ddx[:, j] = x * g
                ddy[:, j] = y * g
            elif name == "p1":
                ddx[:, j] = f * 2 * x * y
                ddy[:, j] = f * (r2 + 2 * y * y)
            elif name == "p2":
                ddx[:, j] = f * (r2 + 2 * x * x)
                ddy[:, j] = f * 2 * x * y
            elif name in ("s1", "s2"):
                ddx[:, j] = f * (r2 if name == "s1" else r4)
            else:  # s3, s4
                ddy[:, j] = f * (r2 if name == "s3" else r4)
        inv_det = -1.0 / (j00 * j11 - j01 * j10)
        dqx = ddx * (j11 * inv_det)[:, None]
        dqx -= ddy * (j01 * inv_det)[:, None]
        dqy = ddy * (j00 * inv_det)[:, None]
        dqy -= ddx * (j10 * inv_det)[:, None]
        return dqx, dqy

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
        # dq/dtheta = -(dD/dq)^-1 dD/dtheta (see `undistort_jac`).
        p = as_points(xy)
        q = self.undistort(p, start=start)
        dqx, dqy = self.undistort_jac(q, free)
        return q, np.stack([dqx, dqy], axis=1)

    def _parameters_dict(self) -> dict[str, Any]:
        return {
            "focal": self.focal,
            "focal_note": "nominal normalisation, not observable from straightness",
            "coeffs": {n: self.coeffs[n] for n in OPENCV_COEFFS},
        }

    @classmethod
    def _from_parameters(cls, image_size, centre, scale, parameters):
        coeffs = require(parameters, "coeffs", "parameters")
        if not isinstance(coeffs, dict):
            raise ValueError("parameters.coeffs should be an object of named coefficients")
        return cls(image_size, coeffs, centre=centre, focal=parameters.get("focal", scale))
