"""Export a correction to other tools: the closest camera of an OpenCV-family lens model.

calharp's correction ``U`` (photo pixels -> corrected pixels) is known only modulo a homography
of the corrected image: straightness cannot see one, so the poly model fixes its affine part to
the identity and its projective part by a gauge. Another tool's camera is a camera matrix ``K``
and a distortion ``D`` in normalised coordinates, ``photo = K D(K^-1 q)`` for a pinhole pixel
``q``, with ``D(x) = x + O(|x|^2)`` about the principal point.

What is fitted. With ``K`` given (``camera_matrix``) or nominal, the distortion coefficients and
a homography ``H`` (8 parameters) are chosen to minimise, over a dense grid of the frame (edges
and corners included),

    | undistort_K,D(p) - H(U(p)) |^2      (px, in the pinhole image of K)

so the exported camera maps photo pixels to the pinhole pixels of ``K`` and agrees with calharp's
correction up to the homography ``H`` that straightness cannot see. In the fit, the residual is
the photo-space error ``p - K D(K^-1 H(U(p)))`` mapped into the pinhole image by the inverse
Jacobian of the projection (first order in the residual; no iterative undistortion in the
loop), frozen per pass, two passes; the start is a linear least-squares solution for the
polynomial terms with H = I. The figures reported (``max_px``, ``rms_px``) are then computed
exactly, with ``cv2.undistortPoints`` (COUNT + EPS, 200, 1e-15): what OpenCV users will run.
The rational denominator (k4..k6) and the thin-prism terms (s1..s4) are nearly degenerate with
the numerator and with H's projective part; a faint pull towards their starting values (1e-3 px
per unit coefficient) keeps them from wandering to large cancelling values.

The choice of K. Without a camera matrix the focal length is nominal (fx = fy = half the image
diagonal): for the OpenCV rational model it is a pure gauge (scaling f by a and k1, k2, k3 by
a^2, a^4, a^6, p1, p2 by a gives the same pixel map), so the fit and its residual do not depend
on it, but ray directions ``K^-1 q`` do. The principal point is then fitted (it is the
distortion centre of the family, which straightness does see). With ``camera_matrix`` (from a
chessboard calibration, say), fx, fy, cx, cy (and skew) are kept as given and only the
distortion and ``H`` are fitted. For the fisheye family (angles ``atan |x|``) the focal length is
not a gauge: a nominal one may fit worse than the true one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from .models.base import frame_grid
from .models.compare import apply_homography
from .models.formats import CameraCalibration

__all__ = ["ExportFit", "TERMS", "fit_camera", "fit_simplest", "forward"]

#: distortion terms each target can hold (OpenCV's distCoeffs lengths)
TERMS: dict[str, tuple[int, ...]] = {"opencv": (4, 5, 8, 12), "colmap": (4, 8),
                                     "mrcal": (4, 5, 8, 12), "ros": (5, 8)}


@dataclass(frozen=True)
class ExportFit:
    """The closest camera of a family to a correction.

    Attributes
    ----------
    camera : CameraCalibration
        K and the fitted distortion; ``camera.undistort`` maps photo to pinhole pixels.
    homography : ndarray of shape (3, 3)
        H mapping the model's corrected pixels to the camera's pinhole pixels.
    max_px, rms_px : float
        Over the frame grid, ``|camera.undistort(p) - H(model.undistort(p))|``.
    n_points : int
        Grid points used.
    nominal_k : bool
        Whether K is nominal (no camera matrix given).
    notes : list of str
    """

    camera: CameraCalibration
    homography: np.ndarray
    max_px: float
    rms_px: float
    n_points: int
    nominal_k: bool
    notes: list[str] = field(default_factory=list)


def forward(q: np.ndarray, k: np.ndarray, dist: np.ndarray, fisheye: bool = False
            ) -> np.ndarray:
    """Pinhole pixels (N, 2) -> photo pixels, as ``cv2.projectPoints`` (or ``cv2.fisheye``).

    ``dist`` in OpenCV's order (k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4), any length up
    to 12 (missing terms are 0), or (k1, k2, k3, k4) with ``fisheye``.
    """
    kinv = np.linalg.inv(k)
    h = np.column_stack([q, np.ones(len(q))]) @ kinv.T
    x, y = h[:, 0] / h[:, 2], h[:, 1] / h[:, 2]
    r2 = x * x + y * y
    if fisheye:
        d = np.zeros(4)
        d[:len(dist)] = dist
        r = np.sqrt(r2)
        th = np.arctan(r)
        t2 = th * th
        thd = th * (1 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3]))))
        s = np.where(r > 1e-12, thd / np.where(r > 1e-12, r, 1.0), 1.0)
        xd, yd = x * s, y * s
    else:
        c = np.zeros(12)
        c[:len(dist)] = dist
        k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = c
        rad = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r2 * r2
        yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r2 * r2
    return np.column_stack([k[0, 0] * xd + k[0, 1] * yd + k[0, 2], k[1, 1] * yd + k[1, 2]])


def _jacobian(q: np.ndarray, k: np.ndarray, dist: np.ndarray, fisheye: bool) -> np.ndarray:
    h = 1e-3
    jac = np.empty((len(q), 2, 2))
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        jac[:, :, j] = (forward(q + e, k, dist, fisheye) - forward(q - e, k, dist, fisheye)) / (
            2 * h)
    return jac


def _linear_start(p: np.ndarray, q: np.ndarray, k: np.ndarray, n: int, fisheye: bool
                  ) -> np.ndarray:
    """Distortion coefficients by linear least squares with H = I (the rational denominator
    k4..k6 left at 0): the terms of ``D(x) - x`` are linear in them."""
    kinv = np.linalg.inv(k)

    def norm(a):
        h = np.column_stack([a, np.ones(len(a))]) @ kinv.T
        return h[:, 0] / h[:, 2], h[:, 1] / h[:, 2]

    x, y = norm(q)
    xp, yp = norm(p)
    r2 = x * x + y * y
    zero = np.zeros_like(x)
    cols: list[tuple[int, np.ndarray, np.ndarray]] = []
    if fisheye:
        r = np.sqrt(r2)
        th = np.arctan(r)
        g = np.where(r > 1e-12, th / np.where(r > 1e-12, r, 1.0), 1.0)
        base = (x * g, y * g)
        for i in range(4):
            cols.append((i, x * g * th ** (2 * i + 2), y * g * th ** (2 * i + 2)))
    else:
        base = (x, y)
        cols += [(0, x * r2, y * r2), (1, x * r2 * r2, y * r2 * r2),
                 (2, 2 * x * y, r2 + 2 * y * y), (3, r2 + 2 * x * x, 2 * x * y)]
        if n >= 5:
            cols.append((4, x * r2 ** 3, y * r2 ** 3))
        if n >= 12:
            cols += [(8, r2, zero), (9, r2 * r2, zero), (10, zero, r2), (11, zero, r2 * r2)]
    a = np.column_stack([np.concatenate([cx, cy]) for _, cx, cy in cols])
    b = np.concatenate([xp - base[0], yp - base[1]])
    sol = np.linalg.lstsq(a, b, rcond=None)[0]
    out = np.zeros(n)
    for (i, _, _), v in zip(cols, sol, strict=True):
        out[i] = v
    return out


def _same_family_start(model: Any, k: np.ndarray, n: int, fisheye: bool, nominal: bool
                       ) -> np.ndarray | None:
    """A camera of the target family with the same K starts from its own coefficients (and
    the soft pull holds them there): re-exporting a file into its format gives it back."""
    if nominal or not isinstance(model, CameraCalibration) or model.fisheye != fisheye:
        return None
    if not np.array_equal(np.asarray(model.K), k):
        return None
    d = np.asarray(model.dist, dtype=np.float64)
    if len(d) > n and np.any(d[n:] != 0):
        return None
    out = np.zeros(n)
    out[:min(n, len(d))] = d[:n]
    return out


def fit_camera(
    model: Any,
    *,
    terms: int = 8,
    fisheye: bool = False,
    camera_matrix: np.ndarray | None = None,
    image_size: Sequence[int] | None = None,
    step: float | None = None,
    source: str = "",
) -> ExportFit:
    """Fit the closest OpenCV-family camera to a correction, modulo a homography.

    Parameters
    ----------
    model : object with ``undistort(xy)`` (and ``image_size``)
        A calharp model (any type), or another tool's camera.
    terms : {4, 5, 8, 12}
        Distortion coefficients: k1 k2 p1 p2 (4), + k3 (5), + k4 k5 k6 (8, rational), + s1..s4
        (12, thin prism). Ignored with ``fisheye`` (k1..k4).
    fisheye : bool
        OpenCV's fisheye (Kannala-Brandt) family instead.
    camera_matrix : ndarray of shape (3, 3), optional
        Adopt this K (fx, fy, cx, cy, skew kept fixed); by default a nominal focal length (half
        the diagonal) and a fitted principal point.
    image_size : (W, H), optional
        The frame (default: the model's).
    step : float, optional
        Grid spacing, px (default: the long side / 60).
    source : str
        Recorded in the camera's ``source``.

    Returns
    -------
    ExportFit

    Raises
    ------
    ValueError
        An unknown number of terms, no image size, or a correction that is not finite on the
        frame.
    """
    if not fisheye and terms not in (4, 5, 8, 12):
        raise ValueError(f"terms should be 4, 5, 8 or 12, got {terms}")
    size = image_size if image_size is not None else getattr(model, "image_size", None)
    if size is None:
        raise ValueError("the model records no image size; give image_size")
    w, h = int(size[0]), int(size[1])
    p_all = frame_grid((w, h), step or max(w, h) / 60.0)
    q_all = np.asarray(model.undistort(p_all), dtype=np.float64)
    ok = np.all(np.isfinite(q_all), axis=1)
    if ok.sum() < 50:
        raise ValueError("the correction is not finite over the frame; nothing to export")
    p_all, q_all = p_all[ok], q_all[ok]
    # fitted on every other grid point, judged on all of them
    p, q0 = p_all[::2], q_all[::2]
    n = 4 if fisheye else terms
    nominal = camera_matrix is None
    if nominal:
        f = 0.5 * float(np.hypot(w, h))
        k0 = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    else:
        k0 = np.asarray(camera_matrix, dtype=np.float64).copy()
        f = float(k0[0, 0])
    # H acts in coordinates normalised about the image centre, so its 8 entries are O(1)
    s = 0.5 * float(np.hypot(w, h))
    t = np.array([[1 / s, 0, -(w - 1) / 2 / s], [0, 1 / s, -(h - 1) / 2 / s], [0, 0, 1.0]])
    tinv = np.linalg.inv(t)

    def unpack(theta):
        dist = theta[:n]
        hn = np.append(theta[n:n + 8], 1.0).reshape(3, 3) + np.diag([1.0, 1.0, 0.0])
        k = k0.copy()
        if nominal:
            k[0, 2] += theta[n + 8] * s
            k[1, 2] += theta[n + 9] * s
        return dist, tinv @ hn @ t, k

    # the rational denominator (k4..k6) and the thin-prism terms (s1..s4) are nearly
    # degenerate with the numerator and with H's projective part: a faint pull to 0 (1e-3 px per
    # unit coefficient and point, far below any residual that matters) keeps them from
    # wandering to large cancelling values, where cv2.undistortPoints converges badly
    soft = [i for i in (5, 6, 7, 8, 9, 10, 11) if i < n and not fisheye]
    weight = 1e-3 * np.sqrt(len(p))

    def residual(theta, winv):
        dist, hh, k = unpack(theta)
        e = p - forward(apply_homography(hh, q0), k, dist, fisheye)
        return np.concatenate([np.einsum("nij,nj->ni", winv, e).ravel(),
                               weight * (dist[soft] - start[soft])])

    # photo-space residuals mapped to the pinhole image through the inverse Jacobian of D,
    # frozen per pass (first order in the residual); the second pass re-evaluates it at the
    # first pass's solution, which changes the result by much less than the residual
    theta = np.zeros(n + 8 + (2 if nominal else 0))
    same = _same_family_start(model, k0, n, fisheye, nominal)
    start = same if same is not None else _linear_start(p, q0, k0, n, fisheye)
    theta[:n] = start
    winv = np.broadcast_to(np.eye(2), (len(p), 2, 2))
    for _ in range(2):
        sol = least_squares(residual, theta, args=(winv,), method="lm", x_scale="jac",
                            xtol=1e-10, ftol=1e-12, gtol=1e-12, max_nfev=500)
        theta = sol.x
        dist, hh, k = unpack(theta)
        winv = np.linalg.inv(_jacobian(apply_homography(hh, q0), k, dist, fisheye))
    dist, hh, k = unpack(theta)
    hh = hh / hh[2, 2]
    notes = list(source and [f"exported by calharp from {source}"] or [])
    cam = CameraCalibration(k, np.asarray(dist, dtype=np.float64), fisheye, (w, h),
                            f"calharp export of {source or 'a model'}", {})
    p, q0 = p_all, q_all
    d = np.hypot(*(cam.undistort(p) - apply_homography(hh, q0)).T)
    d = d[np.isfinite(d)] if np.isfinite(d).any() else np.array([np.inf])
    max_px, rms_px = float(d.max()), float(np.sqrt(np.mean(d * d)))
    notes.append(f"fit residual over the {w}x{h} frame ({len(p)} grid points, modulo a "
                 f"homography): max {max_px:.4f} px, RMS {rms_px:.4f} px")
    if nominal:
        notes.append(f"NOMINAL camera matrix: fx = fy = {f:.6g} px (half the image diagonal) is "
                     "not observable from straightness; the principal point is the fitted "
                     "distortion centre. Re-export with --camera-matrix for real ray directions")
    else:
        notes.append("camera matrix adopted as given (fx, fy, cx, cy fixed); distortion fitted")
    notes.append("pinhole pixels = H(calharp corrected pixels), H = "
                 + np.array2string(hh.ravel(), precision=10, separator=",",
                                   max_line_width=10_000).replace("\n", ""))
    cam.meta["notes"] = notes
    return ExportFit(camera=cam, homography=hh, max_px=max_px, rms_px=rms_px, n_points=len(p),
                     nominal_k=nominal, notes=notes)


#: a coefficient set fits as well as the best when its residual is within this fraction of the
#: best's, or within `SIMPLEST_ABS_PX`
SIMPLEST_REL = 0.10
SIMPLEST_ABS_PX = 0.005


def fit_simplest(model: Any, term_sets: Sequence[int], **kwargs: Any
                 ) -> tuple[ExportFit, list[tuple[int, ExportFit]]]:
    """The camera with the fewest terms that fits as well as the best of `term_sets`.

    Every set is fitted (`fit_camera`, the other arguments passed on); the one kept is the
    smallest whose max and RMS residuals are both within 10% (`SIMPLEST_REL`) or 0.005 px
    (`SIMPLEST_ABS_PX`) of the lowest. More terms than that do not describe the correction
    better; they trade against each other (the rational denominator against the numerator,
    k1 / k4 and k2 / k5 nearly cancelling) and against the homography.

    Parameters
    ----------
    model : object with ``undistort(xy)``
    term_sets : sequence of int
        Candidate numbers of terms (e.g. ``TERMS["opencv"]``).
    **kwargs
        Passed to `fit_camera` (not ``terms``).

    Returns
    -------
    kept : ExportFit
        With a note naming the sets tried and why it was kept.
    tried : list of (int, ExportFit)
        Every set, in the order given.
    """
    tried = [(n, fit_camera(model, terms=n, **kwargs)) for n in sorted(term_sets)]
    best_max = min(f.max_px for _, f in tried)
    best_rms = min(f.rms_px for _, f in tried)

    def close(v: float, best: float) -> bool:
        return v <= max(best * (1 + SIMPLEST_REL), best + SIMPLEST_ABS_PX)

    n, kept = next((n, f) for n, f in tried if close(f.max_px, best_max)
                   and close(f.rms_px, best_rms))
    kept.notes.append(
        f"{n} distortion terms: the fewest whose residual is within 10% (or 0.005 px) of the "
        f"best of " + ", ".join(f"{m} terms (max {f.max_px:.4f}, RMS {f.rms_px:.4f} px)"
                               for m, f in tried))
    return kept, tried
