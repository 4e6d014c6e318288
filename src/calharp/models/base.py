"""The protocol every distortion model follows, and the shared numerical helpers.

A model maps *photo* pixels (where a point is seen in the photo) to *corrected* pixels (where an
ideal pinhole camera would have seen it), ``undistort``, and back, ``distort``. Both take and return
float arrays of shape (N, 2) in pixels, with (0, 0) the centre of the top-left pixel, x to the right
and y down.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import numpy as np

from ..errors import DegenerateModelError, InputError, Name, ParameterError

__all__ = ["DistortionModel", "DegenerateModelError", "as_points", "check_correction",
           "model_for_frame", "newton_solve"]


def as_points(xy: Any, name: str = "xy") -> np.ndarray:
    """Return `xy` as a float64 array of shape (N, 2), or raise ValueError.

    Parameters
    ----------
    xy : array_like of shape (N, 2) or (2,)
        Points in pixels.
    name : str
        Name used in the error message.

    Returns
    -------
    ndarray of shape (N, 2)
    """
    arr = np.asarray(xy, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == 2:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} should have shape (N, 2), got {np.shape(xy)}")
    return arr


def newton_solve(
    func_jac: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    target: np.ndarray,
    x0: np.ndarray,
    *,
    tol: float = 1e-10,
    max_iter: int = 50,
    max_step: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``f(x) = target`` point by point with Newton's method on 2x2 Jacobians.

    Parameters
    ----------
    func_jac : callable
        ``func_jac(x) -> (f, J)`` with `x`, `f` of shape (N, 2) and `J` of shape (N, 2, 2),
        ``J[:, i, j] = d f_i / d x_j``.
    target : ndarray of shape (N, 2)
        Right-hand side.
    x0 : ndarray of shape (N, 2)
        Initial guess.
    tol : float
        Stop when every residual ``|f(x) - target|`` is below `tol` (same units as `f`).
    max_iter : int
        Maximum number of iterations.
    max_step : float, optional
        Clip each Newton step to this length (same units as `x`) to keep far guesses stable.

    Returns
    -------
    x : ndarray of shape (N, 2)
        The solution; points that did not converge are NaN.
    converged : ndarray of bool, shape (N,)
    """
    x = np.array(x0, dtype=np.float64, copy=True)
    active = np.arange(x.shape[0])
    converged = np.zeros(x.shape[0], dtype=bool)
    for _ in range(max_iter):
        if active.size == 0:
            break
        f, jac = func_jac(x[active])
        res = f - target[active]
        err = np.hypot(res[:, 0], res[:, 1])
        done = err < tol
        converged[active[done]] = True
        keep = ~done & np.isfinite(err)
        active, res, jac = active[keep], res[keep], jac[keep]
        if active.size == 0:
            break
        det = jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            dx = (jac[:, 1, 1] * res[:, 0] - jac[:, 0, 1] * res[:, 1]) / det
            dy = (-jac[:, 1, 0] * res[:, 0] + jac[:, 0, 0] * res[:, 1]) / det
        step = np.stack([dx, dy], axis=1)
        if max_step is not None:
            length = np.hypot(dx, dy)
            factor = np.minimum(1.0, max_step / np.maximum(length, 1e-300))
            step *= factor[:, None]
        x[active] -= step
    if active.size:
        f, _ = func_jac(x[active])
        err = np.hypot(*(f - target[active]).T)
        converged[active[err < tol]] = True
    x[~converged] = np.nan
    return x, converged


#: The schema of a calharp model file (docs/model-format.md): written by ``to_dict``, read by
#: :func:`calharp.models.io.model_from_dict`.
SCHEMA = "calharp.model/1"


def require(d: Any, key: str, where: str = "") -> Any:
    """``d[key]``, or a ValueError saying which key is missing (and where)."""
    if not isinstance(d, dict):
        raise ValueError(f"{where or 'model'} should be a JSON object, got {type(d).__name__}")
    if key not in d:
        loc = f" in '{where}'" if where else ""
        raise ValueError(f"missing key '{key}'{loc}")
    return d[key]


class DistortionModel(ABC):
    """Base class of the distortion models.

    Subclasses define `type_name`, the forward and backward maps, their parameter vector (the
    quantities a plumb-line fit may adjust) and their JSON form.

    Attributes
    ----------
    image_size : tuple of int
        (width, height) of the photos the model describes, in pixels.
    meta : dict
        Free-form ``{"fit": {...}, "provenance": {...}}`` carried through the model file.
    """

    type_name: ClassVar[str] = ""

    def __init__(self, image_size: Sequence[int]) -> None:
        if len(image_size) != 2 or min(int(image_size[0]), int(image_size[1])) <= 0:
            raise ValueError(f"image_size should be (width, height) > 0, got {image_size!r}")
        self.image_size: tuple[int, int] = (int(image_size[0]), int(image_size[1]))
        self.meta: dict[str, Any] = {}

    # -- the two maps -------------------------------------------------------------------------
    @abstractmethod
    def undistort(self, xy: Any) -> np.ndarray:
        """Map photo pixels (N, 2) to corrected pixels (N, 2).

        Where the map is implicit (``opencv``), points whose Newton iterations do not converge
        come back as NaN.
        """

    @abstractmethod
    def distort(self, xy: Any) -> np.ndarray:
        """Map corrected pixels (N, 2) to photo pixels (N, 2).

        Where the map is implicit (``poly``, ``radial``, ``division``), points whose Newton
        iterations do not converge (far outside the frame) come back as NaN.
        """

    def jacobian(self, xy: Any) -> np.ndarray:
        """Jacobian of `undistort` at photo points, shape (N, 2, 2), ``J[:, i, j] = dq_i/dp_j``.

        The default uses central finite differences; subclasses override it analytically.
        """
        p = as_points(xy)
        h = 1e-3
        jac = np.empty((p.shape[0], 2, 2))
        for j in range(2):
            e = np.zeros(2)
            e[j] = h
            jac[:, :, j] = (self.undistort(p + e) - self.undistort(p - e)) / (2 * h)
        return jac

    # -- parameters seen by the fit -------------------------------------------------------------
    @property
    @abstractmethod
    def param_names(self) -> list[str]:
        """Names of the entries of `params`."""

    @property
    @abstractmethod
    def params(self) -> np.ndarray:
        """The adjustable parameters as a flat float64 vector."""

    @abstractmethod
    def with_params(self, params: np.ndarray) -> DistortionModel:
        """Return a copy of the model with `params` replaced."""

    @property
    def n_params(self) -> int:
        """Number of adjustable parameters."""
        return len(self.param_names)

    def dundistort_dparams(
        self, xy: np.ndarray, free: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Corrected points and their derivatives with respect to the parameters.

        Parameters
        ----------
        xy : ndarray of shape (N, 2)
            Photo points.
        free : ndarray of int, optional
            Indices of the parameters to differentiate (all by default).

        Returns
        -------
        q : ndarray of shape (N, 2)
        dq : ndarray of shape (N, 2, P)
            ``dq[:, i, k] = d q_i / d params[free[k]]`` (central finite differences by default).
        """
        p = as_points(xy)
        theta = self.params
        idx = np.arange(theta.size) if free is None else np.asarray(free)
        q = self.undistort(p)
        dq = np.empty((p.shape[0], 2, idx.size))
        for k, i in enumerate(idx):
            h = 1e-6 * max(1.0, abs(theta[i]))
            tp, tm = theta.copy(), theta.copy()
            tp[i] += h
            tm[i] -= h
            plus = self.with_params(tp).undistort(p)
            minus = self.with_params(tm).undistort(p)
            dq[:, :, k] = (plus - minus) / (2 * h)
        return q, dq

    # -- serialisation --------------------------------------------------------------------------
    @abstractmethod
    def _parameters_dict(self) -> dict[str, Any]:
        """The type-specific ``parameters`` block of the model file."""

    @classmethod
    @abstractmethod
    def _from_parameters(
        cls, image_size: tuple[int, int], centre: tuple[float, float], scale: float,
        parameters: dict[str, Any],
    ) -> DistortionModel:
        """Build a model from the blocks of a model file (already checked for presence)."""

    @property
    @abstractmethod
    def centre(self) -> tuple[float, float]:
        """The distortion centre (or the normalisation centre), in pixels."""

    @property
    @abstractmethod
    def scale(self) -> float:
        """The normalisation length, in pixels: normalised = (pixel - centre) / scale."""

    def to_dict(self) -> dict[str, Any]:
        """The model as a JSON-ready ``calharp.model/1`` dictionary (see docs/model-format.md)."""
        return {
            "schema": SCHEMA,
            "type": self.type_name,
            "image_size": [int(self.image_size[0]), int(self.image_size[1])],
            "centre": [float(self.centre[0]), float(self.centre[1])],
            "scale": float(self.scale),
            "parameters": self._parameters_dict(),
            "fit": self.meta.get("fit"),
            "provenance": self.meta.get("provenance"),
        }

    def __repr__(self) -> str:
        names = self.param_names
        vals = self.params
        shown = ", ".join(f"{n}={v:.6g}" for n, v in list(zip(names, vals, strict=True))[:8])
        more = ", ..." if len(names) > 8 else ""
        return f"{type(self).__name__}(image_size={self.image_size}, {shown}{more})"


def default_centre(image_size: Sequence[int]) -> tuple[float, float]:
    """The image centre, ((W - 1) / 2, (H - 1) / 2), in the pixel-centre convention."""
    return ((image_size[0] - 1) / 2.0, (image_size[1] - 1) / 2.0)


def default_scale(image_size: Sequence[int]) -> float:
    """Half the image diagonal, in pixels: the default normalisation length."""
    return 0.5 * float(np.hypot(image_size[0], image_size[1]))


def frame_grid(image_size: Sequence[int], step: float, margin: float = 0.0) -> np.ndarray:
    """Points of a regular grid over the frame (edges and corners included), shape (N, 2).

    Parameters
    ----------
    image_size : (W, H)
    step : float
        Approximate spacing in pixels.
    margin : float
        Extend the frame by this many pixels on every side.
    """
    w, h = image_size
    x0, x1 = -0.5 - margin, w - 0.5 + margin
    y0, y1 = -0.5 - margin, h - 0.5 + margin
    nx = max(2, int(np.ceil((x1 - x0) / step)) + 1)
    ny = max(2, int(np.ceil((y1 - y0) / step)) + 1)
    gx, gy = np.meshgrid(np.linspace(x0, x1, nx), np.linspace(y0, y1, ny))
    return np.column_stack([gx.ravel(), gy.ravel()])


class ExplicitUndistort(DistortionModel):
    """A model whose ``undistort`` is explicit (``_forward``, with its Jacobian); ``distort`` is
    solved by Newton's method to 1e-9 px."""

    @abstractmethod
    def _forward(self, p: np.ndarray, want_jac: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Corrected points of photo points ``p`` (N, 2), and d corrected / d photo (N, 2, 2)
        (with ``want_jac``; else an empty array, the same points without that work)."""

    def undistort(self, xy: Any) -> np.ndarray:
        return self._forward(as_points(xy), False)[0]

    def jacobian(self, xy: Any) -> np.ndarray:
        return self._forward(as_points(xy))[1]

    def distort(self, xy: Any) -> np.ndarray:
        q = as_points(xy)
        p, _ = newton_solve(self._forward, q, q.copy(), tol=1e-9, max_iter=50,
                            max_step=0.1 * self.scale)
        return p


#: Sanity bounds of a correction over its frame (see :func:`check_correction`).
MIN_AREA_RATIO, MAX_AREA_RATIO = 1.0 / 3.0, 10.0
MIN_LOCAL_SCALE, MAX_LOCAL_SCALE = 0.02, 50.0
MAX_ROUND_TRIP_PX = 0.1


def check_correction(model: Any, width: int, height: int, *, n: int = 17,
                     check_area: bool = True) -> None:
    """Refuse a model whose correction of a ``width`` x ``height`` frame is not a correction.

    A distortion correction moves pixels by a fraction of the frame and keeps it one piece: it
    does not collapse it to a point, shrink or blow it up wholesale, fold it over itself, or
    give non-finite points. Over an ``n`` x ``n`` grid of the frame (edges and corners
    included) this checks that

    - every corrected point is finite;
    - the Jacobian determinant of the correction (central differences, 1 px) is positive,
      between 0.02 and 50 (a local area change), at every node: no fold, no collapse;
    - the area of the corrected frame (its border polygon), modulo the homography that best
      maps it back onto the frame's border, is 1/3 to 10 times the frame's;
    - where the model has ``distort``, ``distort(undistort(p))`` returns within 0.1 px.

    Degenerate files (OpenCV coefficients of 1e300 that map every point to the principal
    point, an all-zero polynomial, a polynomial scaled by 1e-3) would otherwise make every
    line "straight" and score as perfect.

    Parameters
    ----------
    model : object with ``undistort(xy)`` (and optionally ``distort(xy)``)
    width, height : int
        The frame, pixels.
    n : int
        Grid nodes per side.
    check_area : bool
        Whether the area of the whole corrected frame is checked too (modulo a homography,
        which a plumb-line model is known only up to; the local checks alone catch collapses
        and folds).

    Raises
    ------
    DegenerateModelError
        One line saying what is wrong.
    """
    xs = np.linspace(0.0, width - 1.0, n)
    ys = np.linspace(0.0, height - 1.0, n)
    gx, gy = np.meshgrid(xs, ys)
    p = np.column_stack([gx.ravel(), gy.ravel()])
    h = 1.0
    stack = np.concatenate([p, p + (h, 0), p - (h, 0), p + (0, h), p - (0, h)])
    with np.errstate(all="ignore"):
        try:
            q = np.asarray(model.undistort(stack), dtype=np.float64).reshape(-1, 2)
        except Exception as exc:  # third-party readers may raise anything on absurd numbers
            raise DegenerateModelError(f"the model cannot correct points of the frame "
                                       f"({type(exc).__name__}: {exc})") from None
        if q.shape != stack.shape or not np.all(np.isfinite(q)):
            bad = int((~np.all(np.isfinite(q), axis=1)).sum()) if q.shape == stack.shape else -1
            raise DegenerateModelError(
                f"the model's correction is not finite over the frame ({bad} of {len(stack)} "
                "check points are NaN or infinite): a broken model file")
        q0, qxp, qxm, qyp, qym = np.split(q, 5)
        dx, dy = (qxp - qxm) / (2 * h), (qyp - qym) / (2 * h)
        det = dx[:, 0] * dy[:, 1] - dx[:, 1] * dy[:, 0]
        if not np.all(det > MIN_LOCAL_SCALE) or not np.all(det < MAX_LOCAL_SCALE):
            worst = float(det[np.argmin(det)] if np.any(det <= MIN_LOCAL_SCALE)
                          else det[np.argmax(det)])
            raise DegenerateModelError(
                f"the model's correction is degenerate over the {width}x{height} frame: a local "
                f"area change of {worst:.3g} (a correction keeps it between {MIN_LOCAL_SCALE} "
                f"and {MAX_LOCAL_SCALE}; it collapses, folds or explodes the frame)")
        ratio = _area_ratio_modulo_homography(p.reshape(n, n, 2), q0.reshape(n, n, 2))
        if check_area and not MIN_AREA_RATIO <= ratio <= MAX_AREA_RATIO:
            raise DegenerateModelError(
                f"the model's correction changes the area of the {width}x{height} frame by "
                f"{ratio:.3g} times modulo a homography (a correction keeps it within "
                f"{MIN_AREA_RATIO:.2g} to {MAX_AREA_RATIO:g}): it shrinks or blows up the frame")
        if hasattr(model, "distort"):
            try:
                back = np.asarray(model.distort(q0), dtype=np.float64).reshape(-1, 2)
            except Exception:
                back = np.full_like(q0, np.nan)
            err = np.hypot(*(back - p).T)
            if not np.all(err <= MAX_ROUND_TRIP_PX):
                worst = float(np.nanmax(err)) if np.isfinite(err).any() else float("nan")
                raise DegenerateModelError(
                    f"the model's distort does not invert its undistort over the frame (off by "
                    f"{worst:.3g} px): a broken or inconsistent model")


def _border(grid: np.ndarray) -> np.ndarray:
    """The border nodes of an (n, n, 2) grid, once round, clockwise from the top-left."""
    return np.concatenate([grid[0, :], grid[1:, -1], grid[-1, -2::-1], grid[-2:0:-1, 0]])


def _area_ratio_modulo_homography(frame: np.ndarray, corrected: np.ndarray) -> float:
    """Area of the corrected frame's border polygon over the frame's, modulo a homography.

    Straightness cannot see a homography of the corrected image, and a plumb-line fit may take
    one on (the discorpy line grid's OpenCV fit shrinks the raw frame 0.33 times); so the
    corrected border is first brought back by the homography that best maps it onto the
    frame's border (least squares over the border nodes), and what is left is the correction's
    own change of area. ``nan`` when no homography maps it back (a collapsed border).
    """
    import cv2

    src = _border(corrected).astype(np.float64)
    dst = _border(frame).astype(np.float64)
    homography, _ = cv2.findHomography(src, dst, 0)
    if homography is None or not np.all(np.isfinite(homography)):
        return float("nan")
    back = cv2.perspectiveTransform(src.reshape(-1, 1, 2), homography).reshape(-1, 2)
    x, y = back[:, 0], back[:, 1]
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    fx, fy = dst[:, 0], dst[:, 1]
    full = 0.5 * abs(float(np.dot(fx, np.roll(fy, -1)) - np.dot(fy, np.roll(fx, -1))))
    return area / max(full, 1.0)


def check_model_file(model: Any) -> None:
    """Refuse a model that is not a correction of the frame it records (its ``image_size``):
    the gate before a model is written (``calibrate``), exported, or shown (``report``).

    A model that records no image size is left to :func:`model_for_frame`, which checks it
    on each photo's frame.

    Raises
    ------
    DegenerateModelError
        As :func:`check_correction`.
    """
    size = getattr(model, "image_size", None)
    if size is None:
        return
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError, OverflowError):
        raise DegenerateModelError(f"an unusable image size {size!r}") from None
    # the same check as every use of the model (measure, validate, undistort), so that no
    # model is written that those would refuse; its area is judged modulo a homography
    check_correction(model, w, h)


def model_for_frame(model: Any, width: int, height: int, *, scale: bool = False,
                    name: str = "photo", source: str = "the model") -> Any:
    """The model fitted to a ``width`` x ``height`` photo, checked to be a correction of it.

    The model for the frame (:func:`sized_for_frame`); one that records no size is used on a
    photo whose centre is near its principal point. Then :func:`check_correction`.

    Raises
    ------
    calharp.errors.InputError
        One line naming the photo and the model (a :class:`ParameterError` naming
        ``scale_model`` where it would help or was the trouble).
    """
    model = sized_for_frame(model, width, height, scale=scale, name=name, source=source)
    if getattr(model, "image_size", None) is None:
        _check_sizeless(model, width, height, name, source)
    try:
        check_correction(model, width, height)
    except DegenerateModelError as exc:
        raise InputError(f"{name}: {source} is refused: {exc}") from None
    return model


def sized_for_frame(model: Any, width: int, height: int, *, scale: bool = False,
                    name: str = "photo", source: str = "the model") -> Any:
    """The one fitting of a model to a ``width`` x ``height`` frame (no check of its map).

    The model itself when it is for that size or records none; rescaled with ``scale`` (a
    third-party calibration, which has ``scaled_to``) when the aspect ratio is the same (a
    crop is not a resize, one pixel of rounding allowed); else refused.

    Raises
    ------
    calharp.errors.InputError
        Another size (or an unusable one), as :func:`model_for_frame`.
    """
    size = getattr(model, "image_size", None)
    if size is not None:
        try:
            sw, sh = (int(v) for v in size)
        except (TypeError, ValueError, OverflowError):
            raise InputError(f"{name}: {source} records an unusable image size {size!r}"
                             ) from None
    if size is not None and (sw, sh) != (width, height):
        if scale and hasattr(model, "scaled_to"):
            if abs(width * sh - height * sw) > max(sw, sh):  # one pixel of rounding allowed
                raise ParameterError(f"{name}: ", Name("scale_model"), f": {source} is for "
                                     f"{sw}x{sh} images, the photo is {width}x{height}, another "
                                     "aspect ratio; a crop is not a resize: use a model made for "
                                     "this frame", value=True)
            model = model.scaled_to(width, height)
        else:
            what = f"{name}: {source} is for {sw}x{sh} images, the photo is {width}x{height};"
            if hasattr(model, "scaled_to"):
                raise ParameterError(what, " pass ", Name("scale_model", "scale_model=True"),
                                     " if the photo is a resize of the calibrated frame",
                                     value=False)
            raise InputError(what + " use a model made for this image size")
    return model


#: how far from the photo's centre (a fraction of its size) the principal point of a
#: calibration that records no image size may lie before the size is taken to differ
SIZELESS_CENTRE_FRAC = 0.2


def _check_sizeless(model: Any, width: int, height: int, name: str, source: str) -> None:
    """A camera that records no image size (an OpenCV file without ``image_width``) is used on
    a photo only when its principal point lies near the photo's centre: one made for a 4000 x
    3000 sensor would otherwise be applied to a 640 x 480 photo without a word."""
    k = getattr(model, "K", None)
    if k is None:
        return
    cx, cy = float(k[0][2]), float(k[1][2])
    off_x = abs(cx - (width - 1) / 2) / width
    off_y = abs(cy - (height - 1) / 2) / height
    if not (off_x <= SIZELESS_CENTRE_FRAC and off_y <= SIZELESS_CENTRE_FRAC):
        raise InputError(
            f"{name}: {source} records no image size, and its principal point ({cx:.0f}, "
            f"{cy:.0f}) is far from the centre of this {width}x{height} photo: it was made for "
            "another image size; add image_width and image_height to the file")
