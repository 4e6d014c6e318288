"""OpenCV's camera calibration from chessboard photos, a baseline to judge with the harp
(the library behind ``calharp chessboard``).

The inner corners of a chessboard are found in each photo (``cv2.findChessboardCorners``
refined by ``cv2.cornerSubPix``, or ``cv2.findChessboardCornersSB``), then
``cv2.calibrateCamera`` fits the camera; its reprojection error is given overall and per photo.
Pixel convention (OpenCV's and calharp's): (0, 0) is the centre of the top-left pixel.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import Name
from .io import InputError, require_schema

if TYPE_CHECKING:
    from .models.formats import CameraCalibration

__all__ = ["SCHEMA_CHESSBOARD", "ChessboardCalibration", "calibrate_chessboard",
           "find_corners", "MAX_CORNERS_SIDE", "TERMS"]

SCHEMA_CHESSBOARD = "calharp.chessboard/1"

#: the largest board side, inner corners (OpenCV's detectors allocate by the board's size)
MAX_CORNERS_SIDE = 200

#: distortion coefficients fitted: 4 (k1 k2 p1 p2), 5 (+k3), 8 (rational), 12 (+thin prism)
TERMS = (4, 5, 8, 12)


def find_corners(gray: np.ndarray, pattern: tuple[int, int], sb: bool) -> np.ndarray | None:
    """Sub-pixel inner corners (N, 2) of a chessboard in a uint8 image, or None."""
    import cv2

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


@dataclass(frozen=True)
class ChessboardCalibration:
    """What :func:`calibrate_chessboard` found.

    Attributes
    ----------
    camera_matrix : ndarray (3, 3)
    distortion : ndarray
        The distortion coefficients fitted (``terms`` of them).
    image_size : (int, int)
    reprojection_rms_px : float
        ``cv2.calibrateCamera``'s overall reprojection RMS.
    photos : list of (path, n_corners, reprojection RMS px)
        The photos whose board was found.
    not_found : list of str
        The photos whose board was not found, or that were left out.
    problems : list of str
        One line per photo left out, in order, and why (unreadable, another size, too small,
        OpenCV's detector failed, no board found).
    n_failed : int
        Photos left out for a fault of the photo (all of ``problems`` but "no board found").
    pattern : (int, int)
    """

    camera_matrix: np.ndarray
    distortion: np.ndarray
    image_size: tuple[int, int]
    reprojection_rms_px: float
    photos: list[tuple[str, int, float]]
    not_found: list[str]
    problems: list[str] = field(default_factory=list)
    n_failed: int = 0
    pattern: tuple[int, int] = (0, 0)

    def to_dict(self) -> dict[str, Any]:
        """The ``calharp.chessboard/1`` document."""
        return {
            "schema": SCHEMA_CHESSBOARD, "pattern": list(self.pattern),
            "image_size": self.image_size, "reprojection_rms_px": float(self.reprojection_rms_px),
            "camera_matrix": np.asarray(self.camera_matrix).tolist(),
            "distortion_coefficients": self.distortion.tolist(),
            "photos": [{"path": p, "reprojection_rms_px": e} for p, _n, e in self.photos],
            "not_found": list(self.not_found)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ChessboardCalibration:
        """Read a ``calharp.chessboard/1`` document (:meth:`to_dict`). Each photo listed had
        its whole board found (all ``cols x rows`` corners); the document keeps no problems
        (they are reported as they happen), so ``problems`` is empty and ``n_failed`` 0.

        Raises
        ------
        ValueError
            Not a ``calharp.chessboard/1`` document.
        """
        require_schema(d, SCHEMA_CHESSBOARD, "chessboard calibration")
        cols, rows = (int(v) for v in d["pattern"])
        w, h = (int(v) for v in d["image_size"])
        return cls(camera_matrix=np.asarray(d["camera_matrix"], dtype=np.float64),
                   distortion=np.asarray(d["distortion_coefficients"], dtype=np.float64),
                   image_size=(w, h), reprojection_rms_px=float(d["reprojection_rms_px"]),
                   photos=[(str(ph["path"]), cols * rows, float(ph["reprojection_rms_px"]))
                           for ph in d["photos"]],
                   not_found=[str(p) for p in d["not_found"]], pattern=(cols, rows))

    def camera(self, command: str = "") -> CameraCalibration:
        """The calibration as an OpenCV camera (:class:`calharp.models.formats.CameraCalibration`,
        what :func:`calharp.models.formats.write_calibration` writes), its notes saying how it
        was made: `command` (the command line that ran it, if any) and the reprojection RMS."""
        from .models.formats import CameraCalibration

        cols, rows = self.pattern
        notes = [command,
                 f"cv2.calibrateCamera on {len(self.photos)} photo(s) of a {cols}x{rows} board: "
                 f"reprojection RMS {self.reprojection_rms_px:.4f} px"]
        return CameraCalibration(np.asarray(self.camera_matrix, dtype=np.float64),
                                 self.distortion, False, self.image_size, "calharp chessboard",
                                 {"notes": notes})


def _cv_error(exc: Exception) -> str:
    return str(exc).strip().splitlines()[-1][:120] if str(exc).strip() else "error"


def calibrate_chessboard(
    images: Sequence[str | os.PathLike],
    pattern: tuple[int, int],
    *,
    square: float = 1.0,
    sb: bool = False,
    terms: int = 5,
    fix_aspect: bool = False,
) -> ChessboardCalibration:
    """OpenCV's calibration from chessboard photos.

    Parameters
    ----------
    images : sequence of paths
        Chessboard photos of one camera; photos of another size, too small to hold the board,
        unreadable, or where the board is not found are left out (``problems``).
    pattern : (cols, rows)
        Inner corners per row and per column.
    square : float
        Square size (only scales the extrinsics).
    sb : bool
        ``cv2.findChessboardCornersSB`` instead of findChessboardCorners + cornerSubPix.
    terms : {4, 5, 8, 12}
        Distortion coefficients fitted.
    fix_aspect : bool
        fx = fy.

    Returns
    -------
    ChessboardCalibration

    Raises
    ------
    InputError
        Fewer than 3 boards found, or OpenCV's calibration failed.
    """
    import cv2

    from .io import read_image

    if terms not in TERMS:
        raise ValueError(f"terms should be one of {TERMS}, got {terms!r}")
    paths = [str(p) for p in images]
    cols, rows = pattern
    obj = np.zeros((cols * rows, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    found: list[np.ndarray] = []
    used: list[str] = []
    problems: list[str] = []
    failed = 0
    size: tuple[int, int] | None = None
    for path in paths:
        try:
            img = read_image(path)
        except InputError as exc:
            problems.append(exc.text)
            failed += 1
            continue
        if size is not None and (img.width, img.height) != size:
            problems.append(f"{path}: {img.width}x{img.height}, the others are "
                            f"{size[0]}x{size[1]}; left out")
            failed += 1
            continue
        if min(img.width, img.height) < 4 * (min(cols, rows) + 1):
            problems.append(f"{path}: {img.width}x{img.height} is too small to hold a "
                            f"{cols}x{rows} board (4 px per square at least); left out")
            failed += 1
            continue
        size = (img.width, img.height)
        gray = np.clip(np.rint(img.gray), 0, 255).astype(np.uint8)
        try:
            c = find_corners(gray, (cols, rows), sb)
        except cv2.error as exc:  # OpenCV's own checks on odd photos: the photo's failure
            problems.append(f"{path}: OpenCV's board detector failed ({_cv_error(exc)}); "
                            "left out")
            failed += 1
            continue
        if c is None:
            problems.append(f"{path}: no {cols}x{rows} board found; left out")
            continue
        found.append(c.astype(np.float32))
        used.append(path)
    if len(found) < 3 or size is None:
        raise InputError(f"the board was found in {len(found)} photo(s); a calibration needs at "
                         "least 3 (check ", Name("pattern"), ": it counts INNER corners, "
                         "COLSxROWS)")
    flags = {4: cv2.CALIB_FIX_K3, 5: 0, 8: cv2.CALIB_RATIONAL_MODEL,
             12: cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_THIN_PRISM_MODEL}[terms]
    if fix_aspect:
        flags |= cv2.CALIB_FIX_ASPECT_RATIO
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    k0 = np.eye(3) if fix_aspect else None
    try:
        rms, k, d, rvecs, tvecs = cv2.calibrateCamera([obj] * len(found), found, size, k0,
                                                      None, flags=flags, criteria=crit)
    except cv2.error as exc:
        raise InputError(f"OpenCV's calibration failed on the {len(found)} boards found "
                         f"({_cv_error(exc)}); photograph the board in more positions"
                         ) from None
    d = np.asarray(d, dtype=np.float64).ravel()[:terms]
    per = []
    for path, c, rv, tv in zip(used, found, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(obj, rv, tv, k, d)
        e = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - c) ** 2, axis=1))))
        per.append((path, len(c), e))
    return ChessboardCalibration(
        camera_matrix=np.asarray(k, dtype=np.float64), distortion=d, image_size=size,
        reprojection_rms_px=float(rms), photos=per,
        not_found=[p for p in paths if p not in used], problems=problems, n_failed=failed,
        pattern=(cols, rows))
