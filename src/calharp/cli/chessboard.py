"""``calharp chessboard``: OpenCV's calibration from chessboard photos, as a baseline."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .options import EXIT_FAILED, EXIT_OK, UsageError, bounded, check_outputs, warn, words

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


#: the largest board side, inner corners (OpenCV's detectors allocate by the board's size)
MAX_CORNERS_SIDE = 200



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


def find_corners(gray, pattern: tuple[int, int], sb: bool):
    """Sub-pixel inner corners (N, 2) of a chessboard in a uint8 image, or None."""
    import cv2
    import numpy as np

    if sb:
        ok, c = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_NORMALIZE_IMAGE
                                            | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
        return c.reshape(-1, 2).astype(np.float64) if ok else None
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, c = cv2.findChessboardCorners(gray, pattern, flags=flags)
    if not ok:
        return None
    c = c.reshape(-1, 2)
    # the search window: a quarter of the smallest corner spacing, 2 to 11 px
    g = c.reshape(pattern[1], pattern[0], 2)
    spacing = min(np.hypot(*np.diff(g, axis=1).reshape(-1, 2).T).min(),
                  np.hypot(*np.diff(g, axis=0).reshape(-1, 2).T).min())
    half = int(np.clip(spacing / 4, 2, 11))
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    c = cv2.cornerSubPix(gray, np.ascontiguousarray(c.reshape(-1, 1, 2), dtype=np.float32),
                         (half, half), (-1, -1), crit)
    return c.reshape(-1, 2).astype(np.float64)


def run(a: argparse.Namespace) -> int:
    """Run ``calharp chessboard``; return the exit status."""
    import cv2
    import numpy as np

    from ..io import InputError, expand_inputs, read_image, write_json_atomic
    from ..models.formats import CameraCalibration, write_calibration

    if Path(a.output).suffix.lower() not in (".yml", ".yaml", ".xml", ".json"):
        raise UsageError(f"the output is an OpenCV file: .yml, .yaml, .xml or .json, not "
                         f"{a.output}")
    if not a.square > 0:
        raise UsageError(f"--square should be > 0, got {a.square}")
    paths = expand_inputs(a.images)
    check_outputs([a.output, a.json], paths)
    cols, rows = a.pattern
    obj = np.zeros((cols * rows, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * a.square
    found, used, failed, size = [], [], 0, None
    for path in paths:
        try:
            img = read_image(path)
        except InputError as exc:
            print(f"calharp chessboard: {words(exc)}", file=sys.stderr)
            failed += 1
            continue
        if size is not None and (img.width, img.height) != size:
            warn("chessboard", f"{path}: {img.width}x{img.height}, the others are "
                 f"{size[0]}x{size[1]}; left out")
            failed += 1
            continue
        if min(img.width, img.height) < 4 * (min(cols, rows) + 1):
            warn("chessboard", f"{path}: {img.width}x{img.height} is too small to hold a "
                 f"{cols}x{rows} board (4 px per square at least); left out")
            failed += 1
            continue
        size = (img.width, img.height)
        gray = np.clip(np.rint(img.gray), 0, 255).astype(np.uint8)
        try:
            c = find_corners(gray, (cols, rows), a.sb)
        except cv2.error as exc:  # OpenCV's own checks on odd photos: the photo's failure
            what = str(exc).strip().splitlines()[-1][:120] if str(exc).strip() else "error"
            warn("chessboard", f"{path}: OpenCV's board detector failed ({what}); left out")
            failed += 1
            continue
        if c is None:
            warn("chessboard", f"{path}: no {cols}x{rows} board found; left out")
            continue
        found.append(c.astype(np.float32))
        used.append(str(path))
    if len(found) < 3:
        raise InputError(f"the board was found in {len(found)} photo(s); a calibration needs at "
                         "least 3 (check --pattern: it counts INNER corners, COLSxROWS)")
    flags = {4: cv2.CALIB_FIX_K3, 5: 0, 8: cv2.CALIB_RATIONAL_MODEL,
             12: cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_THIN_PRISM_MODEL}[a.terms]
    if a.fix_aspect:
        flags |= cv2.CALIB_FIX_ASPECT_RATIO
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    k0 = np.eye(3) if a.fix_aspect else None
    try:
        rms, k, d, rvecs, tvecs = cv2.calibrateCamera([obj] * len(found), found, size, k0,
                                                      None, flags=flags, criteria=crit)
    except cv2.error as exc:
        what = str(exc).strip().splitlines()[-1][:120] if str(exc).strip() else "error"
        raise InputError(f"OpenCV's calibration failed on the {len(found)} boards found "
                         f"({what}); photograph the board in more positions") from None
    n_coef = {4: 4, 5: 5, 8: 8, 12: 12}[a.terms]
    d = np.asarray(d, dtype=np.float64).ravel()[:n_coef]
    print(f"{'photo':<40} {'corners':>7} {'reproj RMS px':>13}")
    per = []
    for path, c, rv, tv in zip(used, found, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(obj, rv, tv, k, d)
        e = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - c) ** 2, axis=1))))
        per.append({"path": path, "reprojection_rms_px": e})
        print(f"{Path(path).name:<40} {len(c):>7} {e:>13.4f}")
    print(f"\n{len(used)} photo(s), reprojection RMS {rms:.4f} px; fx {k[0, 0]:.3f} "
          f"fy {k[1, 1]:.3f} cx {k[0, 2]:.3f} cy {k[1, 2]:.3f}; "
          f"dist {np.array2string(d, precision=6, separator=', ')}")
    notes = ["calharp chessboard " + " ".join(getattr(a, "argv", []) or []),
             f"cv2.calibrateCamera on {len(used)} photo(s) of a {cols}x{rows} board: "
             f"reprojection RMS {rms:.4f} px"]
    cam = CameraCalibration(np.asarray(k, dtype=np.float64), d, False, size,
                            "calharp chessboard", {"notes": notes})
    write_calibration(cam, a.output, "opencv")
    if a.json:
        write_json_atomic(a.json, {
            "schema": "calharp.chessboard/1", "pattern": [cols, rows], "image_size": size,
            "reprojection_rms_px": float(rms), "camera_matrix": np.asarray(k).tolist(),
            "distortion_coefficients": d.tolist(), "photos": per,
            "not_found": [str(p) for p in paths if str(p) not in used]})
    return EXIT_FAILED if failed else EXIT_OK
