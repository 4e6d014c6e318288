"""``calharp synth``: render a synthetic harp photo through a known lens, with its truth."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..io import write_atomic
from ..synth import HarpScene, Look, Props, Strings, lens_for, render
from .options import UsageError, bounded, check_outputs

#: Largest side and largest number of rendered pixels (side^2 x supersample^2) of synth.
MAX_SIDE = 50_000
MAX_RENDER_PIXELS = 200_000_000

HELP = """Render a synthetic harp photo through a known lens, with its true edge curves.

Dark, opaque, parallel strings on a bright back-lit background, straight in the ideal (pinhole)
image, are seen through a radial (+ tangential) lens and rendered analytically: each string's
coverage of a pixel is the difference of two normal CDFs of the signed distance to its edges,
blurred by --blur (sigma, px), with Gaussian noise (--noise, 8-bit units: SNR = contrast / noise),
vignetting, an optional dark frame and image-circle ring, in 8 or 16 bits, gray or colour.
Step edges that are no string's (--corner-frame, --shadow, --sheet-border) test that a
measurement refuses them.

The lens: with (x, y) = (ideal - centre) / r_norm (r_norm = half the image diagonal) and
r2 = x^2 + y^2, L = 1 + k1 r2 + k2 r2^2, photo = centre + r_norm (x L, y L). Negative k1 is barrel
distortion; --corner-shift PX chooses k1 so that the image corner moves radially by PX.

--truth writes the ground truth (schema calharp.synth/1): every edge as a dense polyline in
photo coordinates (where the ideal image crosses half contrast), with its true straightness
(RMS distance of the curve to its total-least-squares line, px).
Coordinates: (0, 0) is the centre of the top-left pixel, x to the right, y down.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``calharp synth``."""
    p.add_argument("out", metavar="OUT", help="output image: .png (8/16 bit) or .tif/.tiff")
    p.add_argument("--truth", metavar="JSON", default=None,
                   help="write the ground truth (schema calharp.synth/1) here (default: none)")
    p.add_argument("--width", type=bounded(16, MAX_SIDE, integer=True), default=1600,
                   help=f"image width in px, 16..{MAX_SIDE} (default 1600)")
    p.add_argument("--height", type=bounded(16, MAX_SIDE, integer=True), default=1200,
                   help=f"image height in px, 16..{MAX_SIDE} (default 1200)")
    p.add_argument("--strings", type=bounded(1, 1000, integer=True), default=12,
                   help="number of strings, 1..1000 (default 12)")
    p.add_argument("--angle", type=bounded(-360, 360), default=0.0,
                   help="angle of the strings' normal from +x towards +y, degrees, -360..360; "
                        "0 = vertical strings, 90 = horizontal (default 0)")
    p.add_argument("--string-width", type=bounded(0, 1000, open_low=True), default=4.0,
                   help="string width in px, above 0 up to 1000 (default 4)")
    p.add_argument("--spacing", type=bounded(0, 1e5, open_low=True), default=None,
                   help="distance between strings in px, above 0 up to 1e5 (default: cover the "
                        "field evenly)")
    p.add_argument("--k1", type=bounded(-10, 10), default=0.0,
                   help="radial k1, r normalised by half the diagonal, -10..10 (default 0)")
    p.add_argument("--k2", type=bounded(-10, 10), default=0.0,
                   help="radial k2, -10..10 (default 0)")
    p.add_argument("--corner-shift", type=bounded(-1e4, 1e4), default=None, metavar="PX",
                   help="choose k1 so that the corner moves radially by PX, -1e4..1e4, "
                        "negative = barrel; "
                        "overrides --k1 (default: not used)")
    p.add_argument("--noise", type=bounded(0, 255), default=1.0,
                   help="Gaussian noise sigma in 8-bit units, 0..255, 0 = none (default 1)")
    p.add_argument("--contrast", type=bounded(-255, 255), default=100.0,
                   help="background minus string level, 8-bit units, -255..255 (default 100)")
    p.add_argument("--background", type=bounded(0, 255), default=200.0,
                   help="background level, 8-bit units, 0..255 (default 200)")
    p.add_argument("--blur", type=bounded(0, 50), default=1.0,
                   help="Gaussian optical blur sigma in px, 0..50 (default 1)")
    p.add_argument("--vignetting", type=float, default=0.0,
                   help="brightness falloff 1 - v (r/r_max)^2, v in [0, 1) (default 0)")
    p.add_argument("--ring", type=bounded(0, 2, open_low=True), default=None, metavar="FRAC",
                   help="black border outside radius FRAC * r_max (default: none)")
    p.add_argument("--bit-depth", type=int, default=8, choices=(8, 16),
                   help="8 or 16 bits per sample (default 8)")
    p.add_argument("--colour", "--color", action="store_true",
                   help="RGB image with a light-blue tint of equal luminance (default: gray)")
    p.add_argument("--frame", action="store_true",
                   help="draw a dark frame band along the border (default: no frame)")
    p.add_argument("--corner-frame", type=bounded(0, 1e5), default=None, metavar="PX",
                   help="a dark frame edge across the top-left corner, PX from it along the "
                        "diagonal, in front of the strings (default: none)")
    p.add_argument("--shadow", type=_shadow, default=None,
                   metavar="OFFSET,WIDTH,DEPTH[,ANGLE]",
                   help="a shadow band: WIDTH px wide, OFFSET px from the centre along its "
                        "normal at ANGLE degrees from +x towards +y (default 90: a horizontal "
                        "band), darkening by the factor 1 - DEPTH (default: none)")
    p.add_argument("--sheet-border", type=bounded(0, 1e5), default=None, metavar="PX",
                   help="the back-lit sheet ends PX from the right border; beyond it a "
                        "uniform dark level and no string (default: the sheet fills the "
                        "frame)")
    p.add_argument("--supersample", type=bounded(1, 16, integer=True), default=1,
                   help="sub-pixel samples per axis, 1..16 (default 1)")
    p.add_argument("--seed", type=bounded(0, 2**32 - 1, integer=True), default=0,
                   help="noise seed, 0..2^32-1 (default 0)")


def _shadow(text: str) -> tuple[float, float, float, float]:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) not in (3, 4):
        raise argparse.ArgumentTypeError(
            f"expected OFFSET,WIDTH,DEPTH[,ANGLE] (numbers), got {text!r}")
    return (v[0], v[1], v[2], v[3] if len(v) == 4 else 90.0)


def _write_image(path: Path, image: np.ndarray) -> None:
    ext = path.suffix.lower()
    if ext in (".tif", ".tiff"):
        import tifffile

        def write(tmp: Path) -> None:
            tifffile.imwrite(tmp, image, photometric="rgb" if image.ndim == 3 else "minisblack")
    else:
        import cv2

        data = image[..., ::-1].copy() if image.ndim == 3 else image

        def write(tmp: Path) -> None:
            ok, buf = cv2.imencode(ext, data)  # in memory: a full disk is then an OSError
            if not ok:
                raise OSError(f"OpenCV could not encode {path}")
            with open(tmp, "wb") as fh:
                fh.write(buf.tobytes())
    write_atomic(path, write)


def _dump_truth(truth: dict[str, Any]) -> str:
    """Indented JSON, with each polyline on one line."""
    polylines = []
    for i, edge in enumerate(truth["edges"]):
        polylines.append(json.dumps(edge["polyline_px"], separators=(",", ":")))
        edge["polyline_px"] = f"@@polyline{i}@@"
    text = json.dumps(truth, indent=1)
    for i, poly in enumerate(polylines):
        text = text.replace(f'"@@polyline{i}@@"', poly, 1)
        truth["edges"][i]["polyline_px"] = json.loads(poly)
    return text


def run(args: argparse.Namespace) -> int:
    """Run ``calharp synth``; return the exit status (0, 1 on write errors, 2 on usage)."""
    out = Path(args.out)
    if out.suffix.lower() not in (".png", ".tif", ".tiff"):
        raise UsageError(f"unsupported image extension '{out.suffix}' (use .png, .tif or .tiff)")
    for name, v in (("--width", args.width), ("--height", args.height)):
        if not 16 <= v <= MAX_SIDE:
            raise UsageError(f"{name} should be 16 to {MAX_SIDE} px, got {v}")
    if args.supersample < 1:
        raise UsageError(f"--supersample should be >= 1, got {args.supersample}")
    work = args.width * args.height * args.supersample**2
    if work > MAX_RENDER_PIXELS:
        raise UsageError(f"{args.width}x{args.height} with --supersample {args.supersample} is "
                         f"{work / 1e6:.0f} Mpx to render, above {MAX_RENDER_PIXELS / 1e6:.0f} "
                         "Mpx (about 40 bytes per pixel of memory); render a smaller image")
    check_outputs([out, args.truth], [])
    try:
        harp = render(HarpScene(
            args.width, args.height,
            Strings(args.strings, args.angle, args.string_width, args.spacing),
            lens_for(args.width, args.height, k1=args.k1, k2=args.k2,
                     corner_shift_px=args.corner_shift),
            Look(args.background, args.contrast, args.noise, args.blur, args.vignetting,
                 args.ring, args.bit_depth, args.colour, args.supersample, args.seed),
            Props(args.frame, None, args.corner_frame, args.shadow, args.sheet_border),
            corner_shift_px=args.corner_shift))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    try:
        _write_image(out, harp.image)
        if args.truth:
            truth = harp.truth_dict()
            from .. import __version__

            truth["calharp_version"] = __version__
            truth["provenance"] = {
                "command": "calharp synth " + shlex.join(args.argv)
            }
            text = _dump_truth(truth)

            def write(tmp: Path) -> None:
                tmp.write_text(text + "\n", encoding="utf-8")
            write_atomic(Path(args.truth), write)
    except OSError as exc:  # the writer's own errors are InputErrors, printed by the caller
        print(f"calharp synth: error: {exc}", file=sys.stderr)
        return 1
    max_rms = max((e.rms_px for e in harp.edges), default=0.0)
    print(f"wrote {out} ({args.width}x{args.height}, {args.bit_depth}-bit "
          f"{'colour' if args.colour else 'gray'}, {len(harp.strings)} strings, "
          f"{len(harp.edges)} edges, k1={harp.lens.k1:.6g}, "
          f"max true straightness {max_rms:.4f} px)"
          + (f"; truth {args.truth}" if args.truth else ""))
    return 0


