"""``calharp measure``: straightness of the string edges in harp photos."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .options import (
    EXIT_FAILED,
    EXIT_OK,
    add_measurement_options,
    check_outputs,
    fmt,
    load_model_arg,
    model_for_image,
    params_from_args,
)

HELP = """Measure the straightness of the string edges in calibration-harp photos.

For every photo: sub-pixel edge points (Devernay), validated by LSD line-support regions, chained
and joined into lines (a curved string edge that LSD cuts into pieces is one line), the two edges
of each string paired; then each line's points are re-sampled uniformly, smoothed by a Gaussian of
sigma 0.8 sqrt(t^2-1) and sub-sampled by t, and its straightness is the RMS distance of these
points to their total-least-squares line. Results: a table on stdout, and on request JSON
(schema calharp.measure/1, docs/schema-measure.md), CSV and pictures.

With --model, the edge points are corrected by a distortion model before smoothing: the figures
are then the residual straightness of the correction, with no image resampling. The model is a
calharp.model/1 JSON (calharp calibrate), or any tool's calibration, recognised by its content:
OpenCV YAML/XML/JSON (camera_matrix + distortion_coefficients, rational or fisheye), ROS
camera_info YAML (plumb_bob, rational_polynomial, equidistant), COLMAP cameras.txt (OPENCV,
FULL_OPENCV, RADIAL, SIMPLE_RADIAL, OPENCV_FISHEYE, FOV, ...; its half-pixel offset is
removed), mrcal .cameramodel (LENSMODEL_OPENCV4..12) or discorpy coefficients (xcenter,
ycenter, factor0..): one absolute yardstick for every calibration tool.
"""



def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``calharp measure``."""
    p.add_argument("images", nargs="+",
                   help="harp photos (PNG, JPEG, TIFF, PGM; RAW with rawpy), or folders of them")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON (calharp.measure/1)")
    p.add_argument("--raw-points", action="store_true",
                   help="also write each line's raw edge points into the JSON (default: off)")
    p.add_argument("--csv", metavar="FILE", help="write one row per line as CSV")
    p.add_argument("--plot", metavar="DIR",
                   help="write for each photo a picture of its lines and of their residuals")
    p.add_argument("--model", metavar="MODEL",
                   help="correct the edge points with this distortion model before measuring: "
                        "a calharp.model/1 JSON, or a third-party calibration (OpenCV YAML/XML/"
                        "JSON, ROS camera_info, COLMAP cameras.txt, mrcal .cameramodel, discorpy)")
    p.add_argument("--camera-id", type=int,
                   help="camera of a COLMAP cameras.txt holding several (default: the only one)")
    p.add_argument("--scale-model", action="store_true",
                   help="rescale a third-party calibration made for another image size (for "
                        "photos that are plain resizes of the calibrated frame; default: refuse)")
    add_measurement_options(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no table on stdout")



def print_table(result, file=None) -> None:
    """Print a readable table of a MeasureResult."""
    file = sys.stdout if file is None else file
    for im in result.images:
        if im.error is not None:
            continue
        print(f"\n{im.path}  ({im.width}x{im.height}, {len(im.lines)} lines)", file=file)
        print(f"{'line':>4} {'str':>4} {'pol':>3} {'points':>6} {'len px':>8} {'angle':>7} "
              f"{'rms px':>8} {'raw rms':>8} {'max px':>8} {'p-p px':>8}", file=file)
        for ln in im.lines:
            s = "-" if ln.string is None else str(ln.string)
            print(f"{ln.id:>4} {s:>4} {ln.polarity:>+3d} {ln.n_points:>6} {ln.length_px:>8.1f} "
                  f"{ln.angle_deg:>7.2f} {ln.rms_px:>8.4f} {ln.rms_raw_px:>8.4f} "
                  f"{ln.max_px:>8.4f} {ln.peak_to_peak_px:>8.4f}", file=file)
        s = im.summary
        print(f"  image: pooled RMS {fmt(s.rms_px)} px, max {fmt(s.max_px)} px, "
              f"mean line RMS {fmt(s.mean_line_rms_px)} px, d_max {fmt(s.d_max_px)} px",
              file=file)
        if im.centres:
            c = im.centre_summary
            print(f"  {c.n_lines} string centre lines: pooled RMS {fmt(c.rms_px)} px, "
                  f"mean line RMS {fmt(c.mean_line_rms_px)} px, d_max {fmt(c.d_max_px)} px",
                  file=file)
    s = result.summary
    n_ok = len(result.images) - result.n_failed
    print(f"\nall: {n_ok} image(s), {s.n_lines} lines, pooled RMS {fmt(s.rms_px)} px, "
          f"max {fmt(s.max_px)} px, mean line RMS {fmt(s.mean_line_rms_px)} px, "
          f"d_max {fmt(s.d_max_px)} px", file=file)



def run(a: argparse.Namespace) -> int:
    """Run ``calharp measure``; return the exit status."""
    from ..io import InputError, expand_inputs, read_image, write_atomic, write_json_atomic
    from ..measure import measure_image
    from ..results import ImageResult, MeasureResult

    params = params_from_args(a)
    model = load_model_arg(a.model, a.camera_id) if a.model else None
    paths = expand_inputs(a.images)
    plots = []
    if a.plot:
        for path in paths:
            stem = Path(path).stem
            plots += [Path(a.plot) / f"{stem}_lines.png", Path(a.plot) / f"{stem}_residuals.png"]
    check_outputs([a.json, a.csv, *plots], paths)
    results = []
    for path in paths:
        try:
            img = read_image(path, channel=params.channel, max_pixels=params.max_pixels)
            m = None if model is None else model_for_image(model, a.model, img.width, img.height,
                                                      a.scale_model, str(path))
            r = measure_image(img, params, model=m)
            if a.plot:
                from dataclasses import replace

                from ..plot import plot_lines, plot_residuals

                out, stem = Path(a.plot), Path(path).stem
                shown = r
                if m is not None:
                    # the figures are of the corrected lines; draw them where they are seen
                    shown = replace(r, lines=[replace(ln, raw_points=m.distort(ln.raw_points))
                                              for ln in r.lines])
                plot_lines(shown, img.gray, out / f"{stem}_lines.png")
                plot_residuals(r, out / f"{stem}_residuals.png")
        except InputError as exc:
            print(f"calharp measure: {exc}", file=sys.stderr)
            r = ImageResult(path=str(path), width=None, height=None, lines=[], error=str(exc))
        except MemoryError:
            msg = f"{path}: out of memory; lower --max-pixels or use a smaller photo"
            print(f"calharp measure: {msg}", file=sys.stderr)
            r = ImageResult(path=str(path), width=None, height=None, lines=[], error=msg)
        results.append(r)
    res = MeasureResult(images=results, parameters=params.to_dict())
    if not a.quiet:
        print_table(res)
    if a.json:
        d = res.to_dict(raw=a.raw_points)
        if a.model:
            d["parameters"]["model"] = str(a.model)
        write_json_atomic(a.json, d)
    if a.csv:
        text = res.to_csv()
        write_atomic(a.csv, lambda p: p.write_text(text, encoding="utf-8"))
    return EXIT_FAILED if res.n_failed else EXIT_OK
