"""``calharp undistort``: resample photos into corrected images."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..io import InputError
from .options import EXIT_FAILED, EXIT_OK, UsageError, load_model_arg, model_for_image, path_key

HELP = """Resample photos into corrected images.

For every output pixel the photo position is given by the model's `distort` (exact on a 16 px
grid of nodes, interpolated by bicubic splines in between, map error reported), and the photo is
interpolated there with order-5 B-splines (default; --method lanczos4 for OpenCV's 8x8 Lanczos).
Order-5 splines are used because they reproduce polynomials to degree 5 and add the least
straightness error among the interpolators measured (see docs). 8/16-bit and colour are kept;
JPEG outputs keep the photo's EXIF. The inputs are never overwritten: outputs go to -o DIR, which
must not be the photos' own folder unless --suffix is given.
"""




def _write_like(src: Path, dest: Path, image: np.ndarray) -> None:
    """Write an image in the format of its extension, keeping the depth; JPEG keeps EXIF."""
    import cv2

    from ..io import write_atomic

    ext = dest.suffix.lower()

    def writer(tmp: Path) -> None:
        if ext in (".tif", ".tiff"):
            import tifffile

            tifffile.imwrite(tmp, image)
        elif ext in (".jpg", ".jpeg"):
            from PIL import Image

            exif = None
            try:
                with Image.open(src) as im:
                    exif = im.info.get("exif")
            except Exception:
                exif = None
            arr = image if image.dtype == np.uint8 else np.clip(image / 257.0, 0, 255).astype(
                np.uint8)
            out = Image.fromarray(arr)
            kw = {"quality": 95, "subsampling": 0}
            if exif:
                kw["exif"] = exif
            out.save(tmp, format="JPEG", **kw)
        else:
            arr = image[..., ::-1] if image.ndim == 3 else image
            if not cv2.imwrite(str(tmp), np.ascontiguousarray(arr)):
                raise InputError(f"{dest}: cannot write this image format")

    write_atomic(dest, writer)



def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``calharp undistort``."""
    p.add_argument("images", nargs="+", help="photos to correct (PNG, JPEG, TIFF, PGM)")
    p.add_argument("--model", required=True, metavar="MODEL",
                   help="calharp.model/1 JSON or a third-party calibration")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    p.add_argument("--fit", choices=("same", "all", "valid"), default="same",
                   help="output frame: same size as the photo (default), all of the photo, or "
                        "only pixels with photo data")
    p.add_argument("--method", choices=("spline", "lanczos4"), default="spline",
                   help="interpolation: order-5 B-splines (default) or OpenCV's Lanczos-4")
    p.add_argument("--order", type=int, default=5, help="spline order 3..5 (default: 5)")
    p.add_argument("--suffix", default="",
                   help="added to each output file name (default: none)")
    p.add_argument("--max-pixels", type=float, default=120e6, metavar="N",
                   help="refuse photos above N pixels (default: 120e6)")


def run(a: argparse.Namespace) -> int:
    """Run ``calharp undistort``; return the exit status."""
    if not 1 <= a.order <= 5:
        raise UsageError(f"--order should be 1 to 5, got {a.order}")
    from ..io import RAW_EXTENSIONS, _read_pixels, expand_inputs
    from ..undistort import undistort_image

    paths = [Path(p) for p in expand_inputs(a.images)]
    out_dir = Path(a.output)
    inputs = {path_key(p) for p in paths}
    model = load_model_arg(a.model)
    out_dir.mkdir(parents=True, exist_ok=True)
    failed = 0
    taken: dict[str, Path] = {}
    for src in paths:
        try:
            if not src.exists():
                raise InputError(f"{src}: no such file")
            if src.suffix.lower() in RAW_EXTENSIONS:
                raise InputError(f"{src}: RAW photos cannot be resampled; convert them first")
            dest = out_dir / f"{src.stem}{a.suffix}{src.suffix}"
            if path_key(dest) in inputs:
                raise InputError(f"{src}: the output {dest} would overwrite an input photo; "
                                 "choose another -o folder or a --suffix")
            if path_key(dest) in taken:
                raise InputError(f"{src}: the output {dest} is already written for "
                                 f"{taken[path_key(dest)]}; photos of one name from several "
                                 "folders need separate runs or a --suffix")
            taken[path_key(dest)] = src
            arr, _depth = _read_pixels(src, int(a.max_pixels))
            h, w = arr.shape[:2]
            m = model
            if getattr(m, "image_size", "x") is None:
                m = replace(m, image_size=(w, h))
            m = model_for_image(m, a.model, w, h, False, str(src))
            res = undistort_image(arr, m, fit=a.fit, order=a.order, method=a.method)
            _write_like(src, dest, res.image)
            print(f"{src} -> {dest} ({res.image.shape[1]}x{res.image.shape[0]}, offset "
                  f"({res.offset[0]:.1f}, {res.offset[1]:.1f}), map error "
                  f"{res.map_error_px:.1e} px)")
        except InputError as exc:
            print(f"calharp undistort: {exc}", file=sys.stderr)
            failed += 1
    return EXIT_FAILED if failed else EXIT_OK
