"""The ``calibrate``, ``validate`` and ``undistort`` commands (thin layers over the API).

Each has a ``*_main(argv)`` that returns the exit status: 0 when every photo was processed, 1 when
some failed (the others are still processed), 2 for usage errors. Results go to stdout,
diagnostics (warnings, coverage map, notes) to stderr.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .io import InputError

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2

CALIBRATE_HELP = """Fit a distortion model to harp photos (plumb-line method).

The lines of every photo are measured as by `calharp measure` (same options), and one model is
fitted to all of them so that they become straight: Levenberg-Marquardt over increasing degrees,
then, for the polynomial, the linear refinement until the RMS changes by < 0.001 px. Outlier
lines and points (the frame merged into a string, dust) are dropped and reported. Photograph the
harp in several orientations (at least two, 0/45/90/135 degrees is good) so that the model is
constrained everywhere: with a single orientation the fit is refused (--allow-single-orientation
overrides), and a coverage map of the frame shows what the lines leave unseen. Straightness
cannot see a homography of the corrected image: compare models modulo a homography.

With several photos, each is held out in turn (--validate, default: leave-one-out; K groups the
photos into K folds; 0 turns it off): the report shows per photo its straightness before the fit,
in-sample after the fit, and held out (fitted without it). With one photo its lines are split in
two halves instead.
"""

VALIDATE_HELP = """Straightness of photos corrected by a model, before and after.

The photos should be ones the model was not fitted on. The edge points are corrected by the
model (no image resampling) and measured as by `calharp measure --model`; the table shows each
photo's figures before and after.
"""

UNDISTORT_HELP = """Resample photos into corrected images.

For every output pixel the photo position is given by the model's `distort` (exact on a 16 px
grid of nodes, interpolated by bicubic splines in between, map error reported), and the photo is
interpolated there with order-5 B-splines (default; --method lanczos4 for OpenCV's 8x8 Lanczos).
Order-5 splines are used because they reproduce polynomials to degree 5 and add the least
straightness error among the interpolators measured (see docs). 8/16-bit and colour are kept;
JPEG outputs keep the photo's EXIF. The inputs are never overwritten: outputs go to -o DIR, which
must not be the photos' own folder unless --suffix is given.
"""


def _measure_options(p: argparse.ArgumentParser) -> None:
    from .cli import add_measurement_options

    add_measurement_options(p.add_argument_group("measurement (as calharp measure)"))


def _params(a: argparse.Namespace):
    from .cli import params_from_args

    return params_from_args(a)


def _measure_all(paths: list[str], params) -> tuple[list, list[str]]:
    """Measure every photo; return the results (None for failures) and the error lines."""
    from .measure import measure_image

    out, errors = [], []
    for path in paths:
        try:
            out.append(measure_image(path, params))
        except InputError as exc:
            errors.append(str(exc))
            print(f"calharp: {exc}", file=sys.stderr)
            out.append(None)
    return out, errors


def _fmt(v: float | None) -> str:
    return "     -" if v is None or not np.isfinite(v) else f"{v:8.4f}"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> Any:  # one-line usage errors, exit status 2
        print(f"{self.prog}: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def calibrate_main(argv: list[str] | None = None) -> int:
    """``calharp calibrate``: fit a model to harp photos; see :data:`CALIBRATE_HELP`."""
    p = _Parser(prog="calharp calibrate", description=CALIBRATE_HELP,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("images", nargs="+", help="harp photos, all of one camera and size")
    p.add_argument("-o", "--output", required=True, metavar="MODEL.json",
                   help="model file to write (calharp.model/1)")
    p.add_argument("--model", choices=("auto", "poly", "radial", "division", "opencv"),
                   default="auto",
                   help="model family (default: auto = poly where the lines constrain it, i.e. "
                        "its predicted uncertainty stays below 0.2 px over the frame, else "
                        "radial with tangential terms, and say why)")
    p.add_argument("--degree", default="auto",
                   help="total degree of the poly model, odd 3..11, or 'auto' (default): the "
                        "degree of lowest BIC up to 11 with 4 or more line orientations, else "
                        "the degree that best predicts held-out lines")
    p.add_argument("--tangential", action="store_true",
                   help="radial model: also fit p1, p2 (default: off)")
    p.add_argument("--terms", default="brown", choices=("radial", "brown", "rational", "full"),
                   help="opencv model: coefficients fitted (default: brown = k1..k3, p1, p2)")
    p.add_argument("--validate", default="loo", metavar="K",
                   help="cross-validation: 'loo' (leave one photo out, default), K folds, or 0")
    p.add_argument("--lines", choices=("centres", "edges"), default="centres",
                   help="fit the strings' centre lines (default: the two edges of a thin string "
                        "push each other apart by an amount that varies with its image width; "
                        "the centre is free of it) or their edges; photos without paired "
                        "strings use their edges")
    p.add_argument("--fit-t", type=float, default=10.0, metavar="T",
                   help="smoothing of the points the model is fitted to (default: 10; they are "
                        "then kept at the density of -t). A Gaussian as wide as t = 30 (sigma 24 "
                        "spacings) moves a curved string towards its centre of curvature by "
                        "curvature x sigma^2 / 2, which varies along the string: enough to bias "
                        "the fitted field by several hundredths of a pixel in the corners")
    p.add_argument("--allow-single-orientation", action="store_true",
                   help="fit even when all strings have one orientation (warned)")
    p.add_argument("--json", metavar="FILE", help="write the report as JSON")
    p.add_argument("--plot", metavar="DIR",
                   help="write a picture of the fitted correction field (DIR/<model>_field.png)")
    _measure_options(p)
    a = p.parse_args(argv)
    if a.degree != "auto":
        if not a.degree.isdigit() or int(a.degree) % 2 == 0 or not 3 <= int(a.degree) <= 15:
            p.error(f"--degree should be 'auto' or odd, 3 to 11 (up to 15), got {a.degree}")
        a.degree = int(a.degree)
    if a.validate not in ("loo", "0") and not a.validate.isdigit():
        p.error(f"--validate should be 'loo', 0 or a number of folds, got {a.validate!r}")
    params = _params(a)

    from .calibration import calibrate
    from .io import expand_inputs, write_json_atomic
    from .models import save_model

    extra: dict[str, Any] = {"allow_single_orientation": a.allow_single_orientation}
    if a.model == "radial":
        extra["tangential"] = a.tangential
    elif a.model == "opencv":
        extra["opencv_terms"] = a.terms
    command = "calharp calibrate " + shlex.join(argv if argv is not None else sys.argv[2:])
    try:
        cal = calibrate(expand_inputs(a.images), model=a.model, degree=a.degree,
                        lines=a.lines, fit_t=a.fit_t, validate=a.validate, params=params,
                        command=command, **extra)
    except InputError as exc:
        raise InputError(str(exc).replace("allow_single_orientation=True",
                                          "--allow-single-orientation")) from None
    for e in cal.errors:
        print(f"calharp calibrate: {e}", file=sys.stderr)
    fit = cal.fit
    save_model(cal.model, a.output, command=command)
    for w in fit.warnings:
        print(f"warning: {w}", file=sys.stderr)
    for n in fit.notes + (cal.cross_validation.notes if cal.cross_validation else ()):
        print(f"note: {n}", file=sys.stderr)
    print(fit.coverage_text, file=sys.stderr)
    print(f"{'photo':<28} {'lines':>5} {'dropped':>7} {'before':>9} {'fit':>9} {'held-out':>9}"
          f"   pooled RMS before / fit: {'':>4} [px]")
    for ph in cal.photos:
        name = Path(ph.path or "?").name
        print(f"{name[:28]:<28} {ph.n_lines:>5} {ph.n_dropped:>7} "
              f"{_fmt(ph.before.mean_line_rms_px):>9} {_fmt(ph.in_sample.mean_line_rms_px):>9} "
              f"{_fmt(ph.held_out_mean_line_rms_px):>9}   {_fmt(ph.before.rms_px)} / "
              f"{_fmt(ph.in_sample.rms_px)}")
    print("(mean line RMS of the fitted lines, px; held-out: corrected by a model fitted "
          "without this photo)")
    degree = (f" degree {cal.model.degree} ({cal.degree_chosen_by})"
              if hasattr(cal.model, "degree") else "")
    if cal.model_chosen_by != "given":
        print(f"model: {cal.model_chosen_by}", file=sys.stderr)
    print(f"fit: {cal.model.type_name}{degree}, {fit.n_lines} {a.lines}, {fit.n_points} points, "
          f"RMS {fit.rms_before_px:.4f} -> {fit.rms_after_px:.4f} px; dropped "
          f"{len(fit.dropped_lines)} lines and {sum(fit.dropped_points.values())} points; "
          f"model written to {a.output}")
    for j in fit.dropped_lines:
        print(f"  dropped: {cal.labels[j]}", file=sys.stderr)
    if a.json:
        write_json_atomic(a.json, {**cal.to_dict(), "model": str(a.output)})
    if a.plot:
        from .plot import plot_field

        out = Path(a.plot) / f"{Path(a.output).stem}_field.png"
        plot_field(cal.model, cal.model.image_size, out,
                   title=f"{cal.model.type_name} correction (modulo a homography)")
        print(f"field picture: {out}", file=sys.stderr)
    return EXIT_FAILED if cal.errors else EXIT_OK


def validate_main(argv: list[str] | None = None) -> int:
    """``calharp validate``: straightness of held-out photos under a model."""
    p = _Parser(prog="calharp validate", description=VALIDATE_HELP,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("images", nargs="+", help="harp photos the model was not fitted on")
    p.add_argument("--model", required=True, metavar="MODEL",
                   help="calharp.model/1 JSON or a third-party calibration")
    p.add_argument("--json", metavar="FILE", help="write before/after figures as JSON")
    _measure_options(p)
    a = p.parse_args(argv)
    params = _params(a)
    from .cli import _load_model, _model_for
    from .io import expand_inputs, write_json_atomic
    from .measure import remeasure

    model = _load_model(a.model)
    a.images = expand_inputs(a.images)
    results, errors = _measure_all(a.images, params)
    rows = []
    print(f"{'photo':<32} {'lines':>5} {'RMS before':>10} {'after':>9} {'mean line before':>17} "
          f"{'after':>9} {'d_max after':>11}   [px]")
    for path, r in zip(a.images, results, strict=True):
        if r is None:
            continue
        try:
            m = _model_for(model, a.model, r.width, r.height, False, str(path))
        except InputError as exc:
            print(f"calharp validate: {exc}", file=sys.stderr)
            errors.append(str(exc))
            continue
        after = remeasure(r, m, params)
        b, f = r.summary, after.summary
        print(f"{Path(path).name:<32} {len(r.lines):>5} {_fmt(b.rms_px):>10} {_fmt(f.rms_px):>9} "
              f"{_fmt(b.mean_line_rms_px):>17} {_fmt(f.mean_line_rms_px):>9} "
              f"{_fmt(f.d_max_px):>11}")
        rows.append({"path": str(path), "before": b.to_dict(), "after": f.to_dict()})
    if a.json:
        write_json_atomic(a.json, {"schema": "calharp.validate/1", "model": a.model,
                                   "photos": rows, "errors": errors})
    return EXIT_FAILED if errors else EXIT_OK


def _write_like(src: Path, dest: Path, image: np.ndarray) -> None:
    """Write an image in the format of its extension, keeping the depth; JPEG keeps EXIF."""
    import cv2

    from .io import write_atomic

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


def undistort_main(argv: list[str] | None = None) -> int:
    """``calharp undistort``: resample photos into corrected images."""
    p = _Parser(prog="calharp undistort", description=UNDISTORT_HELP,
                formatter_class=argparse.RawDescriptionHelpFormatter)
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
    a = p.parse_args(argv)
    if not 1 <= a.order <= 5:
        p.error(f"--order should be 1 to 5, got {a.order}")
    from .cli import _load_model, _model_for
    from .io import RAW_EXTENSIONS, _read_pixels
    from .undistort import undistort_image

    model = _load_model(a.model)
    out_dir = Path(a.output)
    failed = 0
    for path in a.images:
        src = Path(path)
        try:
            if not src.exists():
                raise InputError(f"{src}: no such file")
            if src.suffix.lower() in RAW_EXTENSIONS:
                raise InputError(f"{src}: RAW photos cannot be resampled; convert them first")
            dest = out_dir / f"{src.stem}{a.suffix}{src.suffix}"
            if dest.resolve() == src.resolve():
                raise InputError(f"{src}: the output would overwrite the photo; choose another "
                                 "-o folder or a --suffix")
            arr, _depth = _read_pixels(src, int(a.max_pixels))
            h, w = arr.shape[:2]
            m = model
            if getattr(m, "image_size", "x") is None:
                m = replace(m, image_size=(w, h))
            m = _model_for(m, a.model, w, h, False, str(src))
            res = undistort_image(arr, m, fit=a.fit, order=a.order, method=a.method)
            _write_like(src, dest, res.image)
            print(f"{src} -> {dest} ({res.image.shape[1]}x{res.image.shape[0]}, offset "
                  f"({res.offset[0]:.1f}, {res.offset[1]:.1f}), map error "
                  f"{res.map_error_px:.1e} px)")
        except InputError as exc:
            print(f"calharp undistort: {exc}", file=sys.stderr)
            failed += 1
    return EXIT_FAILED if failed else EXIT_OK
