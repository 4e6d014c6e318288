"""``calharp chessboard``: OpenCV's calibration from chessboard photos, as a baseline."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .options import EXIT_FAILED, EXIT_OK, UsageError, bounded, check_outputs, words

HELP = """OpenCV's camera calibration from chessboard photos, to judge beside the harp's.

Finds the inner corners of a chessboard in each photo (cv2.findChessboardCorners refined by
cv2.cornerSubPix, or cv2.findChessboardCornersSB with --sb), then runs cv2.calibrateCamera and
prints its reprojection error (overall and per photo, px). The result is an OpenCV YAML/XML/JSON
file (camera_matrix, distortion_coefficients, image size) that `calharp measure --model`,
`calharp compare` and `calharp export --camera-matrix` read: measure a harp photo of the same
camera through it to see what the chessboard calibration leaves of the distortion.

--pattern is the number of INNER corners per row and per column (COLSxROWS, e.g. 9x6 for a
board of 10x7 squares). Photos where the board is not found are listed and left out.
Pixel convention (OpenCV's and calharp's): (0, 0) is the centre of the top-left pixel.
"""


def _pattern(s: str) -> tuple[int, int]:
    from ..chessboard import MAX_CORNERS_SIDE

    try:
        c, r = (int(v) for v in s.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"should be COLSxROWS inner corners, e.g. 9x6, got {s}"
                                         ) from None
    if c < 2 or r < 2:
        raise argparse.ArgumentTypeError(f"a board has at least 2x2 inner corners, got {s}")
    if c > MAX_CORNERS_SIDE or r > MAX_CORNERS_SIDE:
        raise argparse.ArgumentTypeError(f"at most {MAX_CORNERS_SIDE} inner corners a side, "
                                         f"got {s}")
    return c, r


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``calharp chessboard``."""
    p.add_argument("images", nargs="+", help="chessboard photos of one camera (or folders)")
    p.add_argument("--pattern", required=True, type=_pattern, metavar="COLSxROWS",
                   help="inner corners per row x per column, e.g. 9x6")
    p.add_argument("-o", "--output", required=True, metavar="FILE",
                   help="OpenCV calibration file to write (.yml, .yaml, .xml or .json)")
    p.add_argument("--square", type=bounded(0, 1e9, open_low=True), default=1.0, metavar="SIZE",
                   help="square size in your unit, above 0 up to 1e9 (default: 1; only scales "
                        "the extrinsics)")
    p.add_argument("--sb", action="store_true",
                   help="use cv2.findChessboardCornersSB (sub-pixel by itself) instead of "
                        "findChessboardCorners + cornerSubPix")
    p.add_argument("--terms", type=int, choices=(4, 5, 8, 12), default=5,
                   help="distortion coefficients: 4 (k1 k2 p1 p2), 5 (+k3, default), 8 "
                        "(rational), 12 (+thin prism)")
    p.add_argument("--fix-aspect", action="store_true",
                   help="fx = fy (CALIB_FIX_ASPECT_RATIO)")
    p.add_argument("--json", metavar="FILE", help="write the per-photo figures as JSON")


def run(a: argparse.Namespace) -> int:
    """Run ``calharp chessboard``; return the exit status."""
    import numpy as np

    from ..chessboard import calibrate_chessboard
    from ..io import expand_inputs, write_json_atomic
    from ..models.formats import write_calibration

    if Path(a.output).suffix.lower() not in (".yml", ".yaml", ".xml", ".json"):
        raise UsageError(f"the output is an OpenCV file: .yml, .yaml, .xml or .json, not "
                         f"{a.output}")
    if not a.square > 0:
        raise UsageError(f"--square should be > 0, got {a.square}")
    paths = expand_inputs(a.images)
    check_outputs([a.output, a.json], paths)
    cal = calibrate_chessboard(paths, a.pattern, square=a.square, sb=a.sb, terms=a.terms,
                               fix_aspect=a.fix_aspect)
    for problem in cal.problems:
        print(f"calharp chessboard: {words(problem)}", file=sys.stderr)
    k, d, rms = cal.camera_matrix, cal.distortion, cal.reprojection_rms_px
    print(f"{'photo':<40} {'corners':>7} {'reproj RMS px':>13}")
    for path, n, e in cal.photos:
        print(f"{Path(path).name:<40} {n:>7} {e:>13.4f}")
    print(f"\n{len(cal.photos)} photo(s), reprojection RMS {rms:.4f} px; fx {k[0, 0]:.3f} "
          f"fy {k[1, 1]:.3f} cx {k[0, 2]:.3f} cy {k[1, 2]:.3f}; "
          f"dist {np.array2string(d, precision=6, separator=', ')}")
    cam = cal.camera(command="calharp chessboard " + " ".join(getattr(a, "argv", []) or []))
    write_calibration(cam, a.output, "opencv")
    if a.json:
        write_json_atomic(a.json, cal.to_dict())
    return EXIT_FAILED if cal.n_failed else EXIT_OK
