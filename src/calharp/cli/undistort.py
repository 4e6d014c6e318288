"""``calharp undistort``: resample photos into corrected images."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .options import (
    EXIT_FAILED,
    EXIT_OK,
    Progress,
    UsageError,
    add_camera_options,
    bounded,
    check_outputs,
    load_model_arg,
    words,
)

HELP = """Resample photos into corrected images.

For every output pixel the photo position is given by the model's `distort` (exact on a 16 px
grid of nodes, interpolated by bicubic splines in between, map error reported and refused above
--max-map-error), and the photo is interpolated there with order-5 B-splines (default; --method
lanczos4 for OpenCV's 8x8 Lanczos). Order-5 splines are used because they reproduce polynomials
to degree 5 and add the least straightness error among the interpolators measured (see docs).
8/16-bit and colour are kept; JPEG outputs keep the photo's EXIF; NaN pixels of float photos
stay NaN where they reach, and nowhere else. The model is checked to be a correction of each
photo's frame first (a broken or degenerate model is refused). The inputs are never
overwritten: outputs go to -o DIR, which must not be the photos' own folder unless --suffix is
given, and two photos of one name are refused rather than written over each other.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``calharp undistort``."""
    p.add_argument("images", nargs="+",
                   help="photos to correct (PNG, JPEG, TIFF, PGM/PPM, BMP, WebP), or folders")
    p.add_argument("--model", required=True, metavar="MODEL",
                   help="calharp.model/1 JSON or a third-party calibration")
    add_camera_options(p)
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    p.add_argument("--fit", choices=("same", "all", "valid"), default="same",
                   help="output frame: same size as the photo (default), all of the photo, or "
                        "only pixels with photo data (all/valid refused above 4 times the "
                        "photo's area)")
    p.add_argument("--method", choices=("spline", "lanczos4"), default="spline",
                   help="interpolation: order-5 B-splines (default) or OpenCV's Lanczos-4")
    p.add_argument("--order", type=bounded(1, 5, integer=True), default=5,
                   help="spline order 1..5 (default: 5)")
    p.add_argument("--suffix", default="",
                   help="added to each output file name (default: none)")
    p.add_argument("--max-pixels", type=bounded(1, 2e9), default=120e6, metavar="N",
                   help="refuse photos above N pixels, 1..2e9 (default: 120e6)")
    p.add_argument("--max-map-error", type=bounded(0, 100, open_low=True), default=0.05,
                   metavar="PX",
                   help="refuse a photo whose interpolated map is further than PX (above 0 up "
                        "to 100) from the "
                        "model's exact map (default: 0.05; it is typically 1e-4)")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no line per photo on stdout, no progress on stderr")


def run(a: argparse.Namespace) -> int:
    """Run ``calharp undistort``; return the exit status."""
    if not 1 <= a.order <= 5:
        raise UsageError(f"--order should be 1 to 5, got {a.order}")
    from ..errors import OutputClash
    from ..io import InputError, expand_inputs
    from ..undistort import plan_outputs, undistort_file

    paths = [Path(p) for p in expand_inputs(a.images)]
    out_dir = Path(a.output)
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"-o {out_dir} is a file; give a folder")
    # every output is known before any is written: one that is an input or that two photos
    # share is a usage error before any work (exit 2), and the writer refuses every input
    try:
        plan = plan_outputs(paths, out_dir, suffix=a.suffix)
    except OutputClash as exc:
        if exc.other is None:
            raise UsageError(f"{exc.source}: the output {exc.output} would overwrite an input "
                             "photo; choose another -o folder or a --suffix") from None
        raise UsageError(f"{exc.source}: the output {exc.output} is also the output of "
                         f"{exc.other}; photos of one name from several folders need separate "
                         "runs or a --suffix") from None
    check_outputs([d for _s, d in plan], [*paths, a.model])
    model = load_model_arg(a.model, a.camera_id)
    from types import SimpleNamespace

    failed = 0
    bar = Progress(len(plan), "undistort", a.quiet)
    for src, out in plan:
        try:
            res = undistort_file(src, out, model, fit=a.fit, order=a.order, method=a.method,
                                 max_pixels=int(a.max_pixels), scale_model=a.scale_model,
                                 max_map_error_px=a.max_map_error)
            if not a.quiet:
                print(f"{src} -> {out} ({res.image.shape[1]}x{res.image.shape[0]}, offset "
                      f"({res.offset[0]:.1f}, {res.offset[1]:.1f}), map error "
                      f"{res.map_error_px:.1e} px)")
            bar(SimpleNamespace(path=str(src), error=None))
        except InputError as exc:
            print(f"calharp undistort: {words(exc)}", file=sys.stderr)
            failed += 1
            bar(SimpleNamespace(path=str(src), error=words(exc)))
    bar.close()
    return EXIT_FAILED if failed else EXIT_OK
