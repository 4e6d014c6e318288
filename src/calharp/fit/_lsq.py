"""Private kernels of the plumb-line fit: packed lines, TLS residuals and their exact Jacobian,
a normal-equation Levenberg-Marquardt, and a BLAS thread limit.

Kept apart from the stages of `calharp.fit` so that they read as the method does.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["Packed", "blas_limits", "lm", "residual_jac", "solve_normal", "tls"]


class Packed:
    """All points of the active lines, contiguous per line.

    `lines` holds objects with ``points`` (N, 2) and ``weight``; `masks` the kept points per line
    (None: all points).
    """

    def __init__(self, lines: Sequence[Any], line_idx: Sequence[int],
                 masks: dict[int, np.ndarray] | None) -> None:
        idx = [int(li) for li in line_idx]
        if masks is None:  # every point
            pts = [lines[li].points for li in idx]
        else:
            pts = [lines[li].points[masks[li]] for li in idx]
        n_pts = np.array([p.shape[0] for p in pts], dtype=int)
        w = np.array([lines[li].weight for li in idx], dtype=np.float64)
        self.line_idx = np.asarray(idx, dtype=int)
        self.points = np.concatenate(pts)
        self.n_lines = len(idx)
        self.lid = np.repeat(np.arange(self.n_lines), n_pts)
        self.n_points = n_pts
        self.counts = n_pts.astype(np.float64)
        self.starts = np.concatenate([[0], np.cumsum(n_pts[:-1])]).astype(int)
        self.sqrt_w = np.sqrt(w)[self.lid]
        self.unit_weights = bool(np.all(w == 1.0))


def tls(q: np.ndarray, pk: Packed):
    """Per-line TLS: normals n, directions t, signed residuals r, abscissae s, eigenvalue gap."""
    n, t, r, s, gap, _ = _tls(q, pk)
    return n, t, r, s, gap


def _tls(q: np.ndarray, pk: Packed):
    """`tls`, and each point's line direction (tx, ty) (the normal is (-ty, tx)): the lines
    are contiguous, so per-line values reach their points by ``np.repeat`` (two to three times
    faster than fancy indexing by line, the same values)."""
    lid, cnt, npts = pk.lid, pk.counts, pk.n_points
    qx, qy = np.ascontiguousarray(q[:, 0]), np.ascontiguousarray(q[:, 1])
    mx = np.bincount(lid, qx, pk.n_lines) / cnt
    my = np.bincount(lid, qy, pk.n_lines) / cnt
    dx = qx - np.repeat(mx, npts)
    dy = qy - np.repeat(my, npts)
    sxx = np.bincount(lid, dx * dx, pk.n_lines) / cnt
    syy = np.bincount(lid, dy * dy, pk.n_lines) / cnt
    sxy = np.bincount(lid, dx * dy, pk.n_lines) / cnt
    phi = 0.5 * np.arctan2(2 * sxy, sxx - syy)
    cos, sin = np.cos(phi), np.sin(phi)
    t = np.column_stack([cos, sin])
    n = np.column_stack([-sin, cos])
    gap = np.hypot(sxx - syy, 2 * sxy)
    tx, ty = np.repeat(cos, npts), np.repeat(sin, npts)
    r = dx * -ty + dy * tx
    s = dx * tx + dy * ty
    return n, t, r, s, gap, (tx, ty)


def residual_jac(q: np.ndarray, dq: tuple[np.ndarray, np.ndarray] | None, pk: Packed,
                  want_jac: bool = True):
    """Residuals (weighted) and their exact Jacobian under the TLS elimination.

    ``dq = (dqx, dqy)``, each of shape (N, P): derivatives of the corrected x and y. With
    r_i = n . (q_i - qbar), the derivative is
    ``n . (dq_i - dqbar) + s_i (t^T dC n) / (lambda_n - lambda_t)``, with
    ``t^T dC n = mean_j (r_j t . dq_j + s_j n . dq_j)`` (first-order eigenvector perturbation).
    """
    n, t, r, s, gap, (tx, ty) = _tls(q, pk)
    res = r * pk.sqrt_w
    if not want_jac or dq is None:
        return res, None
    dqx, dqy = dq
    nx, ny = -ty, tx
    # Lines are contiguous: per-line sums are np.add.reduceat over their rows.
    jac = dqx * nx[:, None]
    jac += dqy * ny[:, None]
    wx = (r * tx + s * nx)[:, None]
    wy = (r * ty + s * ny)[:, None]
    b = dqx * wx
    b += dqy * wy
    inv_cnt = (1.0 / pk.counts)[:, None]
    mean_n = np.add.reduceat(jac, pk.starts, axis=0) * inv_cnt
    dc = np.add.reduceat(b, pk.starts, axis=0) * (inv_cnt / np.maximum(gap, 1e-12)[:, None])
    # (lines are contiguous: np.repeat spreads per-line rows faster than fancy indexing)
    jac -= np.repeat(mean_n, pk.n_points, axis=0)
    dc = np.repeat(dc, pk.n_points, axis=0)
    dc *= s[:, None]
    jac -= dc
    if not pk.unit_weights:
        jac *= pk.sqrt_w[:, None]
    return res, jac



_OPENBLAS_SETTERS = (
    ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
    ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
    ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
    ("openblas_get_num_threads", "openblas_set_num_threads"),
)


_BLAS_FOUND: dict[str, Any] = {"n_modules": -1, "pairs": []}


def _openblas_pairs() -> list[tuple[Any, Any]]:
    """(getter, setter) of every loaded OpenBLAS, found via /proc/self/maps.

    The scan (a long file in a process that loaded numpy, scipy and OpenCV) is repeated only
    when modules were imported since the last one (an import may load another OpenBLAS).
    """
    import ctypes
    import sys

    if _BLAS_FOUND["n_modules"] == len(sys.modules):
        return _BLAS_FOUND["pairs"]
    pairs = []
    try:
        with open("/proc/self/maps", encoding="utf-8") as fh:
            paths = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower()})
        for path in paths:
            lib = ctypes.CDLL(path)
            for get_name, set_name in _OPENBLAS_SETTERS:
                if hasattr(lib, get_name) and hasattr(lib, set_name):
                    pairs.append((getattr(lib, get_name), getattr(lib, set_name)))
                    break
    except OSError:
        pass
    _BLAS_FOUND["n_modules"], _BLAS_FOUND["pairs"] = len(sys.modules), pairs
    return pairs


@contextlib.contextmanager
def openblas_one_thread():
    """Set every loaded OpenBLAS to one thread (Linux, via /proc/self/maps), then restore."""
    restore = []
    for getter, setter in _openblas_pairs():
        before = int(getter())
        setter(1)
        restore.append((setter, before))
    try:
        yield
    finally:
        for setter, before in restore:
            setter(before)


def blas_limits():
    """One BLAS thread during a fit.

    The products here are small (N x ~150); on a busy 2-core machine a multi-threaded BLAS spends
    more time waiting for its second thread than computing (measured 3x to 10x slower). Uses
    threadpoolctl when installed, else OpenBLAS's own setter where it can be found.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return openblas_one_thread()
    return threadpool_limits(limits=1, user_api="blas")



def lm(fun_jac, theta0: np.ndarray, max_nfev: int | None, *, ftol: float = 1e-7,
        max_iter: int = 100, lower: np.ndarray | None = None,
        upper: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """Levenberg-Marquardt on the normal equations (Marquardt's diagonal scaling).

    The problems here are small (P <= ~150 parameters) and tall (N ~ 1e4 residuals), so forming
    J^T J with BLAS and a Cholesky solve per trial step is far cheaper than MINPACK's QR.
    ``fun_jac(theta, want_jac)`` returns ``(r, J or None)``.

    `lower`, `upper` (optional, of theta's shape, +-inf where free) bound the parameters: a
    step is clipped to the box, and a parameter on its bound whose gradient points out of the
    box is held there for that step (an active set), so that the others are solved for without
    it.
    """
    theta = np.asarray(theta0, dtype=np.float64).copy()
    bounded = lower is not None or upper is not None
    lo = np.full(theta.shape, -np.inf) if lower is None else np.asarray(lower, dtype=np.float64)
    hi = np.full(theta.shape, np.inf) if upper is None else np.asarray(upper, dtype=np.float64)
    if bounded:
        theta = np.clip(theta, lo, hi)
    r, jac = fun_jac(theta, True)
    cost = float(r @ r)
    nfev = 1
    lam = 1e-4
    limit = max_nfev if max_nfev is not None else max_iter * 4
    for _ in range(max_iter):
        jtj = jac.T @ jac
        grad = jac.T @ r
        diag = np.maximum(np.diag(jtj).copy(), 1e-300)
        free = None
        if bounded:  # held on a bound where descent (-grad) points out of the box
            held = ((theta <= lo) & (grad > 0)) | ((theta >= hi) & (grad < 0))
            if held.any():
                free = np.flatnonzero(~held)
        accepted = False
        while nfev < limit:
            a = jtj + lam * np.diag(diag)
            try:
                step = (_bounded_step(a, grad, theta, lo, hi, free) if bounded
                        else -np.linalg.solve(a, grad))
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            new_theta = theta + step
            if bounded:
                new_theta = np.clip(new_theta, lo, hi)
            new_r, _ = fun_jac(new_theta, False)
            nfev += 1
            new_cost = float(new_r @ new_r)
            if np.isfinite(new_cost) and new_cost <= cost:
                accepted = True
                break
            lam *= 10.0
            if lam > 1e12:
                break
        if not accepted:
            break
        gain = cost - new_cost
        theta = new_theta
        r, jac = fun_jac(theta, True)
        nfev += 1
        cost = float(r @ r)
        lam = max(lam / 10.0, 1e-12)
        if gain <= ftol * max(cost, 1e-300) or nfev >= limit:
            break
    return theta, nfev


def _bounded_step(a: np.ndarray, grad: np.ndarray, theta: np.ndarray, lo: np.ndarray,
                  hi: np.ndarray, free: np.ndarray | None) -> np.ndarray:
    """The damped step ``a step = -grad`` over the parameters `free` (None: all), the others
    held; a parameter the step would carry out of ``[lo, hi]`` is moved onto its bound and
    held there, and the rest solved for again given that move (not merely clipped: the
    others' step assumed it moved further)."""
    n = theta.size
    if free is None:  # nothing held: the plain step, unless it leaves the box
        step = -np.linalg.solve(a, grad)
        new = theta + step
        if not np.any((new < lo) | (new > hi)):
            return step
    move = np.zeros(n)
    fixed = np.zeros(n, dtype=bool)
    if free is not None:
        fixed[:] = True
        fixed[free] = False
    for _ in range(n):
        f = np.flatnonzero(~fixed)
        step = move.copy()
        if f.size:
            rhs = grad[f] + a[np.ix_(f, fixed)] @ move[fixed]
            step[f] = -np.linalg.solve(a[np.ix_(f, f)], rhs)
        new = theta + step
        out = ~fixed & ((new < lo) | (new > hi))
        if not out.any():
            return step
        move[out] = np.clip(new[out], lo[out], hi[out]) - theta[out]
        fixed |= out
    return move


def solve_normal(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Least squares ``min |a x - b|`` by the column-scaled normal equations (a is tall)."""
    norms = np.linalg.norm(a, axis=0)
    norms[norms == 0] = 1.0
    an = a / norms
    try:
        x = np.linalg.solve(an.T @ an, an.T @ b)
    except np.linalg.LinAlgError:
        x, *_ = np.linalg.lstsq(an, b, rcond=None)
    return x / norms
