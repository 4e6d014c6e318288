"""calharp: measure lens distortion, and the precision of a distortion correction, with a harp.

Commands
--------
calharp measure IMAGES... [--json FILE] [--csv FILE] [--plot DIR] [--model MODEL.json]
    Detect the string edges in harp photos and report each line's straightness: the RMS
    distance of its smoothed sub-pixel edge points to their total-least-squares line.
calharp synth OUT.png --truth OUT.json [--k1 .. --angle .. --noise .. --blur ..]
    Render a synthetic harp photo through a known lens, with its true edge curves.
calharp calibrate IMAGES... -o MODEL.json [--model poly --degree 11] [--validate K]
    Fit a distortion model to the lines of several harp photos (plumb-line method).
calharp validate --model MODEL.json IMAGES...
    Straightness of photos the fit did not see, corrected by a model.
calharp undistort --model MODEL.json IMAGES... -o DIR
    Resample photos into corrected images.

Run ``calharp COMMAND --help`` for the options of each command. Exit status: 0 when every photo
was processed, 1 when some failed (the others are still processed), 2 for usage errors.
Coordinates everywhere: (0, 0) is the centre of the top-left pixel, x to the right, y down.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2

MEASURE_HELP = """Measure the straightness of the string edges in calibration-harp photos.

For every photo: sub-pixel edge points (Devernay), validated by LSD line-support regions, chained
and joined into lines (a curved string edge that LSD cuts into pieces is one line), the two edges
of each string paired; then each line's points are re-sampled uniformly, smoothed by a Gaussian of
sigma 0.8 sqrt(t^2-1) and sub-sampled by t, and its straightness is the RMS distance of these
points to their total-least-squares line. Results: a table on stdout, and on request JSON
(schema calharp.measure/1, docs/schema-measure.md), CSV and pictures.

With --model, the edge points are corrected by a distortion model before smoothing: the figures
are then the residual straightness of the correction, with no image resampling. The model is a
calharp.model/1 JSON (calharp calibrate), or any tool's calibration: OpenCV YAML/XML/JSON
(camera_matrix + distortion_coefficients, rational or fisheye), COLMAP cameras.txt (OPENCV,
FULL_OPENCV, RADIAL, OPENCV_FISHEYE, ...; its half-pixel offset is removed) or mrcal
.cameramodel (LENSMODEL_OPENCV4..12): one absolute yardstick for every calibration tool.
"""


def _positive_float(s: str) -> float:
    v = float(s)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"should be > 0, got {s}")
    return v


def _measure_parser(p: argparse.ArgumentParser) -> None:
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
                        "a calharp.model/1 JSON, or a third-party calibration (OpenCV YAML/XML, "
                        "COLMAP cameras.txt, mrcal .cameramodel)")
    p.add_argument("--camera-id", type=int,
                   help="camera of a COLMAP cameras.txt holding several (default: the only one)")
    p.add_argument("--scale-model", action="store_true",
                   help="rescale a third-party calibration made for another image size (for "
                        "photos that are plain resizes of the calibrated frame; default: refuse)")
    add_measurement_options(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no table on stdout")


def add_measurement_options(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """The options that set :class:`calharp.measure.MeasureParams` (shared by the commands)."""
    p.add_argument("-t", "--subsample", type=float, default=30.0, metavar="T",
                   help="smoothing/sub-sampling factor t, Gaussian sigma 0.8 sqrt(t^2-1) "
                        "(default: 30; 1 = no smoothing)")
    p.add_argument("-m", "--oversample", type=int, default=1, metavar="M",
                   help="re-sampling step = mean point spacing / M (default: 1)")
    p.add_argument("--sigma", type=float, default=1.0,
                   help="Gaussian pre-filter of the edge detector, px (default: 1.0)")
    p.add_argument("--variant", choices=("ipol", "seed"), default="ipol",
                   help="Devernay sub-pixel variant (default: ipol, the more accurate; "
                        "docs/devernay.md)")
    p.add_argument("--vertex", choices=("gaussian", "parabola"), default="gaussian",
                   help="sub-pixel offset from the three gradient norms: parabola through their "
                        "logarithms (gaussian, default: no pixel-locking bias) or through the "
                        "norms (parabola, Devernay's)")
    p.add_argument("--low", type=float, help="low hysteresis threshold on the gradient norm, "
                   "0..255 units per px (default: automatic from the noise)")
    p.add_argument("--high", type=float, help="high hysteresis threshold (default: automatic)")
    p.add_argument("--min-length", type=_positive_float, default=200.0, metavar="PX",
                   help="shortest line kept, px of edge chain (default: 200)")
    p.add_argument("--max-gap", type=float, default=60.0, metavar="PX",
                   help="largest gap bridged when joining pieces of one line (default: 60)")
    p.add_argument("--pairs", choices=("auto", "require", "keep"), default="auto",
                   help="lines not paired into a string: dropped once 2 strings are found "
                        "(auto, default), always dropped (require), or kept (keep)")
    p.add_argument("--strings", choices=("dark", "bright"), default="dark",
                   help="strings darker (default) or brighter than the background")
    p.add_argument("--lsd-scale", type=_positive_float,
                   help="LSD working scale (default: automatic, 0.5 down to 0.35 on big photos)")
    p.add_argument("--channel", choices=("luminance", "r", "g", "b"),
                   help="colour channel to measure (default: luminance)")
    p.add_argument("--max-pixels", type=float, default=120e6, metavar="N",
                   help="refuse photos above N pixels (default: 120e6, about 7 GB of memory)")


def params_from_args(a: argparse.Namespace):
    """:class:`calharp.measure.MeasureParams` from the options of
    :func:`add_measurement_options`."""
    from .lines import LineParams
    from .measure import MeasureParams

    if a.subsample < 1:
        raise _Usage(f"-t/--subsample should be >= 1, got {a.subsample}")
    if a.oversample < 1:
        raise _Usage(f"-m/--oversample should be >= 1, got {a.oversample}")
    lp = LineParams(min_length_px=a.min_length, max_gap_px=a.max_gap, pairs=a.pairs,
                    string_polarity=a.strings)
    return MeasureParams(t=a.subsample, m=a.oversample, sigma=a.sigma, variant=a.variant,
                         vertex=a.vertex, low=a.low, high=a.high, lsd_scale=a.lsd_scale, lines=lp,
                         channel=None if a.channel == "luminance" else a.channel,
                         max_pixels=int(a.max_pixels))


class _Usage(Exception):
    pass


def _fmt(v: float | None, nd: int = 4) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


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
        print(f"  image: pooled RMS {_fmt(s.rms_px)} px, max {_fmt(s.max_px)} px, "
              f"mean line RMS {_fmt(s.mean_line_rms_px)} px, d_max {_fmt(s.d_max_px)} px",
              file=file)
        if im.centres:
            c = im.centre_summary
            print(f"  {c.n_lines} string centre lines: pooled RMS {_fmt(c.rms_px)} px, "
                  f"mean line RMS {_fmt(c.mean_line_rms_px)} px, d_max {_fmt(c.d_max_px)} px",
                  file=file)
    s = result.summary
    n_ok = len(result.images) - result.n_failed
    print(f"\nall: {n_ok} image(s), {s.n_lines} lines, pooled RMS {_fmt(s.rms_px)} px, "
          f"max {_fmt(s.max_px)} px, mean line RMS {_fmt(s.mean_line_rms_px)} px, "
          f"d_max {_fmt(s.d_max_px)} px", file=file)


def _load_model(path: str, camera_id: int | None = None):
    """A calharp model file, or a third-party calibration (OpenCV, COLMAP, mrcal)."""
    from .io import InputError
    from .thirdparty import is_third_party, load_calibration

    try:
        if is_third_party(path):
            return load_calibration(path, camera_id=camera_id)
        from .models import load_model

        return load_model(path)
    except FileNotFoundError:
        raise InputError(f"{path}: no such model file") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: not a usable model file ({exc})") from None


def _model_for(model, path: str, width: int, height: int, scale: bool, name: str):
    """The model fitted to a photo's size: refuse a mismatch unless asked to rescale."""
    from .io import InputError

    size = getattr(model, "image_size", None)
    if size is None or (int(size[0]), int(size[1])) == (width, height):
        return model
    if scale and hasattr(model, "scaled_to"):
        return model.scaled_to(width, height)
    hint = (" pass --scale-model if the photo is a resize of the calibrated frame"
            if hasattr(model, "scaled_to") else "")
    raise InputError(f"{name}: the model {path} is for {size[0]}x{size[1]} images, the photo is "
                     f"{width}x{height};{hint or ' use a model made for this image size'}")


def cmd_measure(a: argparse.Namespace) -> int:
    from .io import InputError, expand_inputs, read_image, write_atomic, write_json_atomic
    from .measure import measure_image
    from .results import ImageResult, MeasureResult

    params = params_from_args(a)
    model = _load_model(a.model, a.camera_id) if a.model else None
    results = []
    for path in expand_inputs(a.images):
        try:
            img = read_image(path, channel=params.channel, max_pixels=params.max_pixels)
            m = None if model is None else _model_for(model, a.model, img.width, img.height,
                                                      a.scale_model, str(path))
            r = measure_image(img, params, model=m)
            if a.plot:
                from dataclasses import replace

                from .plot import plot_lines, plot_residuals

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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="calharp", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"calharp {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    pm = sub.add_parser("measure", help="measure the straightness of harp strings",
                        description=MEASURE_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    _measure_parser(pm)
    sub.add_parser("synth", help="render a synthetic harp photo with its truth", add_help=False)
    for name, helptext in (("calibrate", "fit a distortion model to harp photos"),
                           ("validate", "straightness of held-out photos under a model"),
                           ("undistort", "resample photos into corrected images")):
        sub.add_parser(name, help=helptext, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the calharp command line; return the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    if debug:
        argv.remove("--debug")
    # sub-commands with their own parsers take the rest of the line untouched
    if argv and argv[0] in ("synth", "calibrate", "validate", "undistort"):
        return _delegate(argv[0], argv[1:], debug)
    parser = build_parser()
    try:
        a = parser.parse_args(argv)
    except SystemExit as exc:
        return EXIT_USAGE if exc.code not in (0, None) else EXIT_OK
    if a.command is None:
        parser.print_help()
        return EXIT_USAGE
    return _run(lambda: cmd_measure(a), "measure", debug)


def _delegate(name: str, argv: list[str], debug: bool) -> int:
    if name == "synth":
        from .synth import synth_main as fn
    else:
        from . import commands

        fn = getattr(commands, f"{name}_main")
    return _run(lambda: fn(argv), name, debug)


def _run(fn, name: str, debug: bool) -> int:
    from .io import InputError

    try:
        return fn()
    except SystemExit as exc:
        return EXIT_USAGE if exc.code not in (0, None) else EXIT_OK
    except _Usage as exc:
        print(f"calharp {name}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (InputError, FileNotFoundError, PermissionError, IsADirectoryError) as exc:
        if debug:
            raise
        print(f"calharp {name}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"calharp {name}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if debug:
            raise
        print(f"calharp {name}: internal error: {type(exc).__name__}: {exc} "
              "(run with --debug for the traceback, and please report it)", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
