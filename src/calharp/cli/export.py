"""``calharp export``: the closest OpenCV, COLMAP, mrcal or ROS camera to a calharp model."""

from __future__ import annotations

import argparse
import sys

from .options import EXIT_OK, UsageError, bounded, check_outputs, load_model_arg, warn, words

HELP = """Export a distortion correction to OpenCV, COLMAP, mrcal or ROS.

Fits the closest camera of the target's lens model to the correction (any calharp model, poly
included, or another tool's calibration), by least squares over a dense grid of the frame, and
prints that fit's residual (max and RMS, px): what the format loses. Straightness cannot see a
homography of the corrected image, so the camera is fitted modulo one: it maps photo pixels to
the pinhole pixels of its camera matrix K, and equals calharp's correction followed by the
homography recorded in the file's notes.

K: with --camera-matrix FILE (any calibration file calharp reads, e.g. a chessboard
calibration's OpenCV YAML), fx, fy, cx, cy are adopted as given and only the distortion is
fitted. Otherwise K is nominal: fx = fy = half the image diagonal (straightness cannot observe
the focal length; for the OpenCV model it does not change the pixel map) and the principal
point is the fitted distortion centre; a note says so in the file and on stderr.

Formats (--to):
  opencv   cv2.FileStorage YAML/XML/JSON by the extension of -o (camera_matrix,
           distortion_coefficients, image_width, image_height)
  colmap   cameras.txt, OPENCV (--terms 4) or FULL_OPENCV (8; OPENCV_FISHEYE with --fisheye);
           principal point in COLMAP's convention (centre of the top-left pixel at 0.5, 0.5)
  mrcal    .cameramodel with LENSMODEL_OPENCV4/5/8/12
  ros      camera_info YAML: plumb_bob (5), rational_polynomial (8), equidistant (--fisheye)

Pixel convention of calharp, OpenCV, mrcal and ROS: (0, 0) is the centre of the top-left pixel.
"""

_DEFAULT_TERMS = {"opencv": 8, "colmap": 8, "mrcal": 8, "ros": 8}


def model_notes(model: object) -> list[str]:
    """What a calharp model's calibration could not decide (its uncertainty and ambiguity, from
    ``meta["fit"]``), for the exported file's notes."""
    fit = (getattr(model, "meta", None) or {}).get("fit") or {}
    out = []
    sigma = fit.get("field_sigma_max_px")
    if isinstance(sigma, (int, float)) and sigma == sigma:
        out.append(f"calharp calibration: 1-sigma of the field modulo a homography up to "
                   f"{sigma:.3g} px over the frame")
    for a in fit.get("ambiguity") or []:
        try:
            out.append(f"calharp calibration: ambiguity: {a['name']} predicts held-out lines "
                       f"within the noise of the chosen model, and its field differs by max "
                       f"{a['max_px']:.4f} px, RMS {a['rms_px']:.4f} px modulo a homography "
                       f"(largest at pixel {a['at_px'][0]:.1f}, {a['at_px'][1]:.1f})")
        except (KeyError, TypeError, IndexError, ValueError):
            continue
    from ..models.composite import CompositeModel

    if isinstance(model, CompositeModel):  # no other tool's camera holds its polynomial residual
        physical = model.physical
        added = model.residual_field()
        out.append(f"calharp model: composite ({physical.type_name} then a polynomial residual "
                   f"of degree {model.residual.degree}); the residual moves the "
                   f"{physical.type_name} correction by up to {added['max_px']:.4f} px "
                   f"(RMS {added['rms_px']:.4f} px) modulo a homography, which the exported "
                   "camera's terms hold only as far as its fit residual says")
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``calharp export``."""
    p.add_argument("--model", required=True, metavar="MODEL",
                   help="the correction to export: a calharp.model/1 JSON, or another tool's "
                        "calibration")
    p.add_argument("--to", required=True, choices=("opencv", "colmap", "mrcal", "ros"),
                   help="target format")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="file to write")
    p.add_argument("--terms", type=int, choices=(4, 5, 8, 12),
                   help="distortion coefficients: 4 (k1 k2 p1 p2), 5 (+k3), 8 (+k4 k5 k6, "
                        "rational), 12 (+s1..s4 thin prism) (default: every set the target "
                        "takes, keeping the fewest terms whose residual is within 10%% (or "
                        "0.005 px) of the best; COLMAP takes 4 or 8, ROS 5 or 8; ignored with "
                        "--fisheye, always k1..k4)")
    p.add_argument("--fisheye", action="store_true",
                   help="OpenCV's fisheye (Kannala-Brandt k1..k4) model instead (opencv, colmap, "
                        "ros; its fit depends on the focal length: give --camera-matrix)")
    p.add_argument("--camera-matrix", metavar="FILE",
                   help="adopt fx, fy, cx, cy from this calibration file (OpenCV, ROS, COLMAP, "
                        "mrcal); default: a nominal K")
    p.add_argument("--image-size", metavar="WxH",
                   help="the frame, for a model that records no image size (discorpy)")
    p.add_argument("--camera-id", type=bounded(0, 2**31 - 1, integer=True),
                   help="camera of a COLMAP file holding several (for --model or "
                        "--camera-matrix), 0..2^31-1")


def run(a: argparse.Namespace) -> int:
    """Run ``calharp export``; return the exit status."""
    from pathlib import Path

    from ..export import TERMS, fit_camera, fit_simplest
    from ..io import InputError
    from ..models.formats import write_calibration

    terms = a.terms or _DEFAULT_TERMS[a.to]
    choose = a.terms is None and not a.fisheye
    if a.fisheye and a.to == "mrcal":
        raise UsageError("mrcal's OpenCV lens models have no fisheye variant; use --to opencv, "
                         "colmap or ros")
    if not a.fisheye and terms not in TERMS[a.to]:
        raise UsageError(f"--to {a.to} takes --terms {' or '.join(map(str, TERMS[a.to]))}, "
                         f"not {terms}")
    if a.to == "opencv" and Path(a.output).suffix.lower() not in (".yml", ".yaml", ".xml",
                                                                  ".json"):
        raise UsageError(f"an OpenCV file is .yml, .yaml, .xml or .json: {a.output}")
    inputs = [a.model] + ([a.camera_matrix] if a.camera_matrix else [])
    check_outputs([a.output], inputs)
    model = load_model_arg(a.model, a.camera_id)
    size = getattr(model, "image_size", None)
    if a.image_size:
        try:
            given = tuple(int(v) for v in a.image_size.lower().split("x"))
        except ValueError:
            given = ()
        if len(given) != 2 or min(given) < 2:
            raise UsageError(f"--image-size should be WxH, e.g. 1920x1080, got {a.image_size}")
        if size is not None and tuple(size) != given:
            raise UsageError(f"--image-size {a.image_size} differs from the model's "
                             f"{size[0]}x{size[1]}")
        size = given
    if size is None:
        raise InputError(f"{a.model}: the model records no image size; give --image-size WxH")
    from ..models.base import DegenerateModelError, check_correction

    try:  # a degenerate model would be "fitted" by absurd coefficients, exit 0
        check_correction(model, int(size[0]), int(size[1]))
    except DegenerateModelError as exc:
        raise InputError(f"{a.model}: refused: {exc}") from None
    k = None
    if a.camera_matrix:
        cam = load_model_arg(a.camera_matrix, a.camera_id)
        k = getattr(cam, "K", None)
        if k is None:
            raise InputError(f"{a.camera_matrix}: holds no camera matrix")
        csize = getattr(cam, "image_size", None)
        if csize is not None and tuple(csize) != tuple(size):
            raise InputError(f"{a.camera_matrix}: the camera matrix is for {csize[0]}x{csize[1]}"
                             f" images, the model for {size[0]}x{size[1]}")
    try:
        if choose:
            fit, tried = fit_simplest(model, TERMS[a.to], fisheye=False, camera_matrix=k,
                                      image_size=size, source=str(a.model))
            terms = len(fit.camera.dist)
        else:
            fit = fit_camera(model, terms=terms, fisheye=a.fisheye, camera_matrix=k,
                             image_size=size, source=str(a.model))
            tried = []
    except ValueError as exc:
        raise InputError(f"{a.model}: {words(exc)}") from None
    command = "calharp export " + " ".join(getattr(a, "argv", []) or [])
    fit.camera.meta["notes"] = [command, *fit.notes, *model_notes(model)]
    try:
        write_calibration(fit.camera, a.output, a.to)
    except ValueError as exc:
        raise InputError(f"{a.output}: {words(exc)}") from None
    family = ("fisheye k1..k4" if a.fisheye else
              {4: "k1 k2 p1 p2", 5: "k1 k2 p1 p2 k3", 8: "k1 k2 p1 p2 k3 k4 k5 k6 (rational)",
               12: "rational + thin prism s1..s4"}[terms])
    kk = fit.camera.K
    print(f"{a.output}: {a.to} camera, {family}, fx {kk[0, 0]:.6g} fy {kk[1, 1]:.6g} "
          f"cx {kk[0, 2]:.6g} cy {kk[1, 2]:.6g}")
    print(f"fit residual over the {size[0]}x{size[1]} frame (modulo a homography, "
          f"{fit.n_points} points): max {fit.max_px:.4f} px, RMS {fit.rms_px:.4f} px")
    if tried:
        print("terms tried: " + ", ".join(f"{n} (max {f.max_px:.4f}, RMS {f.rms_px:.4f} px)"
                                          for n, f in tried)
              + f"; kept {terms}, the fewest within 10% (or 0.005 px) of the best")
    for n in model_notes(model):
        print(f"note: {n}", file=sys.stderr)
    if fit.nominal_k:
        warn("export", "the camera matrix is NOMINAL (fx = fy = half the image diagonal; "
             "straightness cannot observe the focal length): give --camera-matrix FILE for real "
             "ray directions")
    sys.stdout.flush()
    return EXIT_OK
