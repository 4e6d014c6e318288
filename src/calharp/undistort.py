"""Resample a photo into the corrected image of a distortion model.

For every output pixel q (corrected coordinates) the photo position ``p = model.distort(q)`` is
computed on a coarse grid, interpolated to every pixel by bicubic splines (the map error is measured
against the exact map and reported, typically < 1e-4 px), and the photo is sampled there.

Sampling uses order-5 B-splines (`scipy.ndimage.map_coordinates`) by default, as in the harp papers.
``cv2.remap`` with ``INTER_LANCZOS4`` is available as ``method="lanczos4"`` but quantises the map to
1/32 px (``INTER_BITS`` = 5) and stores it in float32, which alone moves points by up to ~0.016 px,
the size of the precision the harp measures; it is there for comparison only.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from scipy import ndimage
from scipy.interpolate import RectBivariateSpline

from .models.base import DistortionModel

__all__ = ["UndistortedImage", "output_frame", "undistort_file", "undistort_image",
           "undistort_maps", "plan_outputs", "MAX_MAP_ERROR_PX", "MAX_FRAME_FACTOR"]

#: Largest accepted interpolation error of the coarse map against the exact ``distort`` (px):
#: the map is typically good to 1e-4 px; beyond this the model varies too fast for it.
MAX_MAP_ERROR_PX = 0.05
#: Largest output frame (``fit="all"``/``"valid"``) as a multiple of the photo's area.
MAX_FRAME_FACTOR = 4.0


@dataclass(frozen=True)
class UndistortedImage:
    """A corrected image and how its pixels relate to corrected coordinates.

    Attributes
    ----------
    image : ndarray
        The corrected image, same dtype and channels as the photo.
    offset : (float, float)
        Output pixel (row i, column j) is the corrected point ``(j + offset[0], i + offset[1])``;
        (0, 0) for ``fit="same"``.
    valid : ndarray of bool, shape (H', W')
        Pixels whose photo position lies inside the photo (others are filled with `cval`).
    map_error_px : float
        Largest difference, on check points between the coarse nodes, between the interpolated map
        and the exact ``model.distort`` (px).
    """

    image: np.ndarray
    offset: tuple[float, float]
    valid: np.ndarray
    map_error_px: float


def output_frame(
    model: DistortionModel, fit: Literal["same", "all", "valid"] = "same", samples: int = 400
) -> tuple[tuple[int, int], tuple[float, float]]:
    """Size (W', H') and offset (ox, oy) of the corrected image.

    Parameters
    ----------
    model : DistortionModel
    fit : {"same", "all", "valid"}
        "same": the photo's frame; "all": the bounding box of the corrected photo (no photo pixel
        lost); "valid": the largest frame-aligned box whose pixels all come from inside the photo
        (bounded by the corrected images of the four photo edges).
    samples : int
        Points per photo edge used to trace the corrected border.
    """
    w, h = model.image_size
    if fit == "same":
        return (w, h), (0.0, 0.0)
    if fit not in ("all", "valid"):
        raise ValueError(f"fit should be 'same', 'all' or 'valid', got {fit!r}")
    xs = np.linspace(0, w - 1, samples)
    ys = np.linspace(0, h - 1, samples)
    left = model.undistort(np.column_stack([np.zeros_like(ys), ys]))
    right = model.undistort(np.column_stack([np.full_like(ys, w - 1), ys]))
    top = model.undistort(np.column_stack([xs, np.zeros_like(xs)]))
    bottom = model.undistort(np.column_stack([xs, np.full_like(xs, h - 1)]))
    if not all(np.all(np.isfinite(b)) for b in (left, right, top, bottom)):
        raise ValueError("the model's correction of the photo's border is not finite; cannot "
                         f"frame the corrected image with fit={fit!r} (use fit='same')")
    if fit == "all":
        allp = np.concatenate([left, right, top, bottom])
        x0, y0 = np.floor(allp.min(axis=0))
        x1, y1 = np.ceil(allp.max(axis=0))
    elif fit == "valid":
        eps = 1e-6
        x0 = np.ceil(left[:, 0].max() - eps)
        x1 = np.floor(right[:, 0].min() + eps)
        y0 = np.ceil(top[:, 1].max() - eps)
        y1 = np.floor(bottom[:, 1].min() + eps)
        if x1 < x0 or y1 < y0:
            raise ValueError("no valid region: the corrected photo holds no frame-aligned box "
                             "(use fit='same' or 'all')")
    ow, oh = float(x1 - x0) + 1, float(y1 - y0) + 1
    if ow * oh > MAX_FRAME_FACTOR * w * h:
        raise ValueError(f"the corrected frame with fit={fit!r} would be {ow:.3g} x {oh:.3g} px, "
                         f"more than {MAX_FRAME_FACTOR:g} times the photo: the model stretches "
                         "the border without bound; use fit='same' or 'valid'")
    return (int(ow), int(oh)), (float(x0), float(y0))


def undistort_maps(
    model: DistortionModel,
    size: tuple[int, int],
    offset: tuple[float, float] = (0.0, 0.0),
    *,
    grid_step: int = 16,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Photo coordinates of every output pixel: ``map_x, map_y`` of shape (H', W'), float64.

    Parameters
    ----------
    model : DistortionModel
    size : (W', H')
        Output size.
    offset : (ox, oy)
        Corrected coordinates of output pixel (0, 0).
    grid_step : int
        Spacing of the nodes where `model.distort` is evaluated exactly; bicubic splines of the
        displacement fill in the rest.

    Returns
    -------
    map_x, map_y : ndarray of shape (H', W')
    map_error_px : float
        Largest interpolation error on check points halfway between the nodes.
    """
    w, h = size
    ox, oy = offset
    gx = np.unique(np.append(np.arange(0, w, grid_step, dtype=float), w - 1))
    gy = np.unique(np.append(np.arange(0, h, grid_step, dtype=float), h - 1))
    # Extend by two nodes each side so the spline is accurate up to the border.
    gx = np.concatenate([[gx[0] - 2 * grid_step, gx[0] - grid_step], gx,
                         [gx[-1] + grid_step, gx[-1] + 2 * grid_step]])
    gy = np.concatenate([[gy[0] - 2 * grid_step, gy[0] - grid_step], gy,
                         [gy[-1] + grid_step, gy[-1] + 2 * grid_step]])
    mx, my = np.meshgrid(gx + ox, gy + oy)
    nodes = np.column_stack([mx.ravel(), my.ravel()])
    src = model.distort(nodes)
    disp = src - nodes
    # Points where distort failed (far outside the model's domain): carry the neighbours' value.
    bad = ~np.all(np.isfinite(disp), axis=1)
    if bad.any():
        disp[bad] = np.nanmedian(disp[~bad], axis=0) if (~bad).any() else 0.0
    dx = disp[:, 0].reshape(mx.shape)
    dy = disp[:, 1].reshape(mx.shape)
    sx = RectBivariateSpline(gy, gx, dx, kx=3, ky=3)
    sy = RectBivariateSpline(gy, gx, dy, kx=3, ky=3)
    cols = np.arange(w, dtype=float)
    rows = np.arange(h, dtype=float)
    map_x = sx(rows, cols) + cols[None, :] + ox
    map_y = sy(rows, cols) + rows[:, None] + oy
    # Check points halfway between nodes, over the output frame.
    rng = np.random.default_rng(0)
    chk = np.column_stack([rng.uniform(0, w - 1, 2000), rng.uniform(0, h - 1, 2000)])
    exact = model.distort(chk + (ox, oy))
    approx = np.column_stack([sx.ev(chk[:, 1], chk[:, 0]) + chk[:, 0] + ox,
                              sy.ev(chk[:, 1], chk[:, 0]) + chk[:, 1] + oy])
    ok = np.all(np.isfinite(exact), axis=1)
    err = float(np.abs(exact[ok] - approx[ok]).max()) if ok.any() else float("nan")
    return map_x, map_y, err


def _to_dtype(out: np.ndarray, dtype: np.dtype) -> np.ndarray:
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        return np.clip(np.rint(out), info.min, info.max).astype(dtype)
    return out.astype(dtype, copy=False)


def undistort_image(
    image: np.ndarray,
    model: DistortionModel,
    *,
    fit: Literal["same", "all", "valid"] = "same",
    order: int = 5,
    method: Literal["spline", "lanczos4"] = "spline",
    grid_step: int = 16,
    cval: float = 0.0,
    max_map_error_px: float = MAX_MAP_ERROR_PX,
) -> UndistortedImage:
    """Resample a photo into the corrected image of `model`.

    Parameters
    ----------
    image : ndarray of shape (H, W) or (H, W, C)
        The photo (any dtype; 8- and 16-bit are kept, with rounding and clipping).
    model : DistortionModel
        Its ``image_size`` must be (W, H).
    fit : {"same", "all", "valid"}
        Output frame, see `output_frame`.
    order : int
        B-spline order for ``method="spline"`` (5 by default; 3 is faster).
    method : {"spline", "lanczos4"}
        "spline": `scipy.ndimage.map_coordinates` on a spline-prefiltered photo (mirror border);
        "lanczos4": ``cv2.remap`` with ``INTER_LANCZOS4`` (float32 map quantised to 1/32 px; for
        comparison).
    grid_step : int
        Node spacing of the coarse map (see `undistort_maps`).
    cval : float
        Value of output pixels whose photo position falls outside the photo.
    max_map_error_px : float
        Refuse (ValueError) when the interpolated map is further than this from the exact one.

    Returns
    -------
    UndistortedImage
    """
    img = np.asarray(image)
    if img.ndim not in (2, 3):
        raise ValueError(f"image should have shape (H, W) or (H, W, C), got {img.shape}")
    h, w = img.shape[:2]
    if (w, h) != tuple(model.image_size):
        raise ValueError(f"image is {w}x{h} but the model is for {model.image_size[0]}x"
                         f"{model.image_size[1]}")
    size, offset = output_frame(model, fit)
    map_x, map_y, err = undistort_maps(model, size, offset, grid_step=grid_step)
    if not err <= max_map_error_px:
        raise ValueError(f"the interpolated map is off by {err:.3g} px from the model's exact "
                         f"distort (limit {max_map_error_px:g} px): the model varies too fast "
                         "or is not invertible over this frame")
    valid = (map_x >= -0.5) & (map_x <= w - 0.5) & (map_y >= -0.5) & (map_y <= h - 0.5)
    if fit == "valid":
        valid_inner = (map_x >= 0) & (map_x <= w - 1) & (map_y >= 0) & (map_y <= h - 1)
        valid = valid & valid_inner
    chans = [img] if img.ndim == 2 else [img[..., c] for c in range(img.shape[2])]
    outs = []
    for ch in chans:
        data = ch.astype(np.float64)
        nan = ~np.isfinite(data)
        if nan.any():
            # non-finite pixels must not spread through the spline filter to the whole image:
            # fill them for the interpolation, and mark every output pixel whose sample
            # reaches them (within the kernel's support) as NaN
            data[nan] = np.mean(data[~nan]) if (~nan).any() else 0.0
            reach = ndimage.binary_dilation(nan, iterations=max(order, 4) // 2 + 1)
            hit = ndimage.map_coordinates(reach.astype(np.float32), [map_y, map_x], order=0,
                                          mode="nearest") > 0
        if method == "spline":
            coef = ndimage.spline_filter(data, order=order, mode="mirror") if order > 1 else data
            res = ndimage.map_coordinates(coef, [map_y, map_x], order=order, prefilter=False,
                                          mode="mirror")
        elif method == "lanczos4":
            import cv2

            res = cv2.remap(data.astype(np.float32), map_x.astype(np.float32),
                            map_y.astype(np.float32), interpolation=cv2.INTER_LANCZOS4,
                            borderMode=cv2.BORDER_REFLECT_101)
            res = res.astype(np.float64)
        else:
            raise ValueError(f"method should be 'spline' or 'lanczos4', got {method!r}")
        res[~valid] = cval
        if nan.any():
            res[hit & valid] = np.nan
        outs.append(res)
    out = outs[0] if img.ndim == 2 else np.stack(outs, axis=-1)
    return UndistortedImage(image=_to_dtype(out, img.dtype), offset=offset, valid=valid,
                            map_error_px=err)


def undistort_file(
    src: str | os.PathLike,
    dest: str | os.PathLike,
    model: object,
    *,
    fit: Literal["same", "all", "valid"] = "same",
    order: int = 5,
    method: Literal["spline", "lanczos4"] = "spline",
    max_pixels: int | None = None,
    scale_model: bool = False,
    max_map_error_px: float = MAX_MAP_ERROR_PX,
) -> UndistortedImage:
    """Correct a photo file into ``dest``, same format and depth (JPEG keeps its EXIF).

    The model is fitted to the photo's frame and checked to be a correction of it
    (:func:`calharp.models.base.model_for_frame`); the output is written with the one output
    writer (:func:`calharp.io.write_atomic`: atomic, never over an input of the command).

    Parameters
    ----------
    src, dest : path-like
        Photo and output; ``dest`` may not be ``src``.
    model : DistortionModel or a third-party calibration
    fit, order, method, max_map_error_px
        As :func:`undistort_image`.
    max_pixels : int, optional
        Refuse bigger photos (default :data:`calharp.io.DEFAULT_MAX_PIXELS`).
    scale_model : bool
        Rescale a third-party calibration made for another size of the same aspect ratio.

    Returns
    -------
    UndistortedImage

    Raises
    ------
    calharp.io.InputError
        The photo cannot be read, the model is refused, the frame or map is refused.
    """
    from dataclasses import is_dataclass, replace

    from .io import DEFAULT_MAX_PIXELS, RAW_EXTENSIONS, InputError, read_pixels, write_image
    from .models.base import model_for_frame

    src_p, dest_p = Path(src), Path(dest)
    if src_p.suffix.lower() in RAW_EXTENSIONS:
        raise InputError(f"{src_p}: RAW photos cannot be resampled; convert them first")
    if os.path.realpath(src_p) == os.path.realpath(dest_p):
        raise InputError(f"{src_p}: the output is the photo itself; choose another path")
    arr, _depth = read_pixels(src_p, int(max_pixels or DEFAULT_MAX_PIXELS))
    h, w = arr.shape[:2]
    m = model
    if getattr(m, "image_size", "x") is None and is_dataclass(m) and not isinstance(m, type):
        try:
            m = replace(m, image_size=(w, h))
        except TypeError:
            pass
    m = model_for_frame(m, w, h, scale=scale_model, name=str(src_p))
    try:
        res = undistort_image(arr, m, fit=fit, order=order, method=method,
                              max_map_error_px=max_map_error_px)
    except MemoryError:
        raise InputError(f"{src_p}: out of memory resampling it (fit={fit!r}); use fit='same'"
                         ) from None
    except ValueError as exc:
        raise InputError(f"{src_p}: {exc}") from None
    write_image(dest_p, res.image, exif_from=src_p)
    return res


def plan_outputs(photos: Sequence[str | os.PathLike], out_dir: str | os.PathLike, *,
                 suffix: str = "") -> list[tuple[Path, Path]]:
    """The output of each photo, ``out_dir/<stem><suffix><ext>``, all known before any is
    written (what :func:`undistort_file` is then called with).

    Paths are compared as the file system resolves them (links followed, case folded where
    the system folds it).

    Returns
    -------
    list of (photo, output)
        In the order given.

    Raises
    ------
    calharp.errors.OutputClash
        An output that is one of the photos (``other`` None), or that two photos share
        (``other``, the first of them).
    """
    from .errors import OutputClash

    def key(p: Path) -> str:
        return os.path.normcase(os.path.realpath(p))

    srcs = [Path(p) for p in photos]
    inputs = {key(p) for p in srcs}
    taken: dict[str, Path] = {}
    plan = []
    for src in srcs:
        dest = Path(out_dir) / f"{src.stem}{suffix}{src.suffix}"
        k = key(dest)
        if k in inputs:
            raise OutputClash(f"{src}: the output {dest} would overwrite an input photo",
                              source=str(src), output=str(dest))
        if k in taken:
            raise OutputClash(f"{src}: the output {dest} is also the output of {taken[k]}",
                              source=str(src), output=str(dest), other=str(taken[k]))
        taken[k] = src
        plan.append((src, dest))
    return plan
