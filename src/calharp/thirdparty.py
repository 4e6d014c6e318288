"""Third-party camera calibrations as point corrections, to judge them with the harp.

A calibration made by another tool (OpenCV, COLMAP, mrcal, ...) is turned into an object with
``undistort(xy)`` (photo pixels to the pixels of an ideal pinhole camera with the same camera
matrix) and ``distort(xy)`` (the inverse), which ``calharp measure --model FILE`` applies to the
harp's edge points: the straightness that remains is the residual distortion of that calibration,
on one absolute yardstick for every tool.

Formats read (by content and extension):

``OpenCV`` (``.yml``, ``.yaml``, ``.xml``, ``.json`` through ``cv2.FileStorage``)
    ``camera_matrix`` / ``cameraMatrix`` / ``K`` / ``M1`` and ``distortion_coefficients`` /
    ``dist_coeffs`` / ``distCoeffs`` / ``D`` / ``D1`` (4, 5, 8, 12 or 14 coefficients), with
    ``image_width`` / ``image_height`` when present. ``--fisheye`` style files (key
    ``model: fisheye`` or 4 coefficients with ``fisheye: 1``) use ``cv2.fisheye``.
``COLMAP`` (``cameras.txt``)
    Models SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV, OPENCV_FISHEYE,
    SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE. COLMAP puts the centre of the top-left pixel at
    (0.5, 0.5): its principal point is shifted by -0.5 px to calharp's convention.
``mrcal`` (``.cameramodel``)
    LENSMODEL_PINHOLE, LENSMODEL_OPENCV4/5/8/12 (read as a Python literal, never executed).
    Splined and other mrcal-only models need mrcal itself and are refused with that reason.

Coordinates: (0, 0) is the centre of the top-left pixel, x right, y down (OpenCV and mrcal use
the same convention).
"""

from __future__ import annotations

import ast
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

__all__ = ["CameraCalibration", "load_calibration", "is_third_party"]

_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)


@dataclass(frozen=True)
class CameraCalibration:
    """A pinhole camera matrix with OpenCV-style (or fisheye) distortion.

    Attributes
    ----------
    K : ndarray of shape (3, 3)
        Camera matrix in calharp's pixel convention.
    dist : ndarray
        Distortion coefficients in OpenCV's order (k1, k2, p1, p2, k3, k4, k5, k6, s1..s4,
        tx, ty), or (k1, k2, k3, k4) for ``fisheye``.
    fisheye : bool
        Kannala-Brandt (``cv2.fisheye``) model instead of OpenCV's rational one.
    image_size : (W, H) or None
        Size of the images the calibration was made for.
    source : str
        Where it came from (format and file).
    """

    K: np.ndarray
    dist: np.ndarray
    fisheye: bool = False
    image_size: tuple[int, int] | None = None
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def undistort(self, xy: np.ndarray) -> np.ndarray:
        """Photo pixels (N, 2) -> pixels of the ideal pinhole camera with matrix ``K``."""
        p = np.ascontiguousarray(np.asarray(xy, dtype=np.float64).reshape(-1, 1, 2))
        if len(p) == 0:
            return np.zeros((0, 2))
        if self.fisheye:
            out = cv2.fisheye.undistortPoints(p, self.K, self.dist, P=self.K,
                                              criteria=_CRITERIA)
        else:
            out = cv2.undistortPoints(p, self.K, self.dist, R=None, P=self.K, criteria=_CRITERIA)
        return out.reshape(-1, 2)

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Ideal pinhole pixels (N, 2) -> photo pixels (the camera's projection)."""
        q = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if len(q) == 0:
            return np.zeros((0, 2))
        kinv = np.linalg.inv(self.K)
        h = np.column_stack([q, np.ones(len(q))]) @ kinv.T
        obj = np.ascontiguousarray(h.reshape(-1, 1, 3))
        z = np.zeros(3)
        if self.fisheye:
            out, _ = cv2.fisheye.projectPoints(obj, z, z, self.K, self.dist)
        else:
            out, _ = cv2.projectPoints(obj, z, z, self.K, self.dist)
        return out.reshape(-1, 2)

    def scaled_to(self, width: int, height: int) -> CameraCalibration:
        """The same calibration for images resized to ``width`` x ``height``.

        Pixel centres are mapped as a resize does (``x' = (x + 0.5) s - 0.5``), which is right
        for a plain resize of the whole frame; distortion coefficients are unchanged.
        """
        if self.image_size is None:
            raise ValueError("the calibration does not record its image size; cannot scale it")
        sx, sy = width / self.image_size[0], height / self.image_size[1]
        k = self.K.copy()
        k[0, 0] *= sx
        k[0, 1] *= sx
        k[1, 1] *= sy
        k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
        k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
        return CameraCalibration(k, self.dist.copy(), self.fisheye, (width, height),
                                 self.source + f" scaled to {width}x{height}", dict(self.meta))


def _k(fx: float, fy: float, cx: float, cy: float, skew: float = 0.0) -> np.ndarray:
    return np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _read_opencv(path: Path) -> CameraCalibration:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        raise ValueError("not an OpenCV FileStorage file")
    try:
        def node(*names: str):
            for n in names:
                nd = fs.getNode(n)
                if not nd.empty():
                    return nd
            return None

        kn = node("camera_matrix", "cameraMatrix", "K", "M1", "M", "intrinsics")
        dn = node("distortion_coefficients", "dist_coeffs", "distCoeffs", "D", "D1",
                  "distortion")
        if kn is None:
            raise ValueError("no camera matrix (camera_matrix, cameraMatrix, K or M1)")
        k = np.asarray(kn.mat(), dtype=np.float64)
        if k.shape != (3, 3):
            raise ValueError(f"camera matrix should be 3x3, got {k.shape}")
        d = np.zeros(0) if dn is None else np.asarray(dn.mat(), dtype=np.float64).ravel()
        size = None
        wn, hn = node("image_width", "imageWidth", "width"), node("image_height", "imageHeight",
                                                                     "height")
        if wn is not None and hn is not None:
            size = (int(wn.real()), int(hn.real()))
        else:
            sn = node("image_size", "imageSize")
            if sn is not None and sn.isSeq() and sn.size() == 2:
                size = (int(sn.at(0).real()), int(sn.at(1).real()))
        mn = node("model", "distortion_model")
        fisheye = mn is not None and "fish" in str(mn.string()).lower()
        fn = node("fisheye")
        if fn is not None and fn.real() != 0:
            fisheye = True
    finally:
        fs.release()
    if fisheye and len(d) != 4:
        raise ValueError(f"a fisheye model has 4 coefficients, got {len(d)}")
    if not fisheye and len(d) not in (0, 4, 5, 8, 12, 14):
        raise ValueError(f"OpenCV has 4, 5, 8, 12 or 14 distortion coefficients, got {len(d)}")
    return CameraCalibration(k, d, fisheye, size, f"OpenCV {path.name}")


_COLMAP = {
    # name: (n params, builder of (K, dist, fisheye))
    "SIMPLE_PINHOLE": (3, lambda p: (_k(p[0], p[0], p[1], p[2]), np.zeros(0), False)),
    "PINHOLE": (4, lambda p: (_k(p[0], p[1], p[2], p[3]), np.zeros(0), False)),
    "SIMPLE_RADIAL": (4, lambda p: (_k(p[0], p[0], p[1], p[2]), np.array([p[3], 0, 0, 0]),
                                    False)),
    "RADIAL": (5, lambda p: (_k(p[0], p[0], p[1], p[2]), np.array([p[3], p[4], 0, 0]), False)),
    "OPENCV": (8, lambda p: (_k(*p[:4]), np.array(p[4:8]), False)),
    "FULL_OPENCV": (12, lambda p: (_k(*p[:4]), np.array([p[4], p[5], p[6], p[7], p[8], p[9],
                                                          p[10], p[11]]), False)),
    "OPENCV_FISHEYE": (8, lambda p: (_k(*p[:4]), np.array(p[4:8]), True)),
    "SIMPLE_RADIAL_FISHEYE": (4, lambda p: (_k(p[0], p[0], p[1], p[2]),
                                            np.array([p[3], 0, 0, 0]), True)),
    "RADIAL_FISHEYE": (5, lambda p: (_k(p[0], p[0], p[1], p[2]), np.array([p[3], p[4], 0, 0]),
                                     True)),
}


def _read_colmap(path: Path, camera_id: int | None = None) -> CameraCalibration:
    rows = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        rows.append(line.split())
    if not rows:
        raise ValueError("no camera in the COLMAP cameras file")
    if camera_id is None:
        if len(rows) > 1:
            raise ValueError(f"{len(rows)} cameras in the file; say which with --camera-id")
        row = rows[0]
    else:
        match = [r for r in rows if r[0] == str(camera_id)]
        if not match:
            raise ValueError(f"no camera {camera_id} in the file")
        row = match[0]
    model = row[1].upper()
    if model not in _COLMAP:
        raise ValueError(f"COLMAP model {model} is not supported (use one of "
                         f"{', '.join(_COLMAP)})")
    n, build = _COLMAP[model]
    params = [float(v) for v in row[4:]]
    if len(params) != n:
        raise ValueError(f"COLMAP {model} has {n} parameters, got {len(params)}")
    k, d, fisheye = build(params)
    # COLMAP's pixel centres are at half-integers; ours at integers
    k[0, 2] -= 0.5
    k[1, 2] -= 0.5
    return CameraCalibration(k, np.asarray(d, dtype=np.float64), fisheye,
                             (int(row[2]), int(row[3])), f"COLMAP {model} {path.name}",
                             {"camera_id": int(row[0])})


_MRCAL_OPENCV = {"LENSMODEL_OPENCV4": 4, "LENSMODEL_OPENCV5": 5, "LENSMODEL_OPENCV8": 8,
                 "LENSMODEL_OPENCV12": 12}


def _read_mrcal(path: Path) -> CameraCalibration:
    text = path.read_text(encoding="utf-8", errors="replace")
    try:
        d = ast.literal_eval(text)
    except (ValueError, SyntaxError) as exc:
        raise ValueError(f"not an mrcal .cameramodel (a Python literal dict): {exc}") from None
    if not isinstance(d, dict) or "lensmodel" not in d or "intrinsics" not in d:
        raise ValueError("an mrcal .cameramodel needs 'lensmodel' and 'intrinsics'")
    lens = str(d["lensmodel"])
    v = [float(x) for x in d["intrinsics"]]
    size = tuple(int(x) for x in d["imagersize"]) if "imagersize" in d else None
    if lens == "LENSMODEL_PINHOLE":
        dist = np.zeros(0)
    elif lens in _MRCAL_OPENCV:
        n = _MRCAL_OPENCV[lens]
        dist = np.array(v[4:4 + n])
        if len(dist) != n:
            raise ValueError(f"{lens} needs {4 + n} intrinsics, got {len(v)}")
    else:
        raise ValueError(f"mrcal lens model {lens.split('_order')[0]} needs mrcal itself; "
                         "convert it with mrcal-convert-lensmodel to LENSMODEL_OPENCV8")
    return CameraCalibration(_k(*v[:4]), dist, False, size, f"mrcal {lens} {path.name}")


def is_third_party(path: str | os.PathLike) -> bool:
    """Whether a model path is a third-party calibration rather than a ``calharp.model/1``."""
    p = Path(path)
    if p.suffix.lower() in (".yml", ".yaml", ".xml", ".cameramodel", ".txt"):
        return True
    if p.suffix.lower() == ".json":
        try:
            head = p.read_text(encoding="utf-8", errors="replace")[:4000]
        except OSError:
            return False
        return "calharp.model/" not in head
    return False


def load_calibration(path: str | os.PathLike, *, camera_id: int | None = None
                     ) -> CameraCalibration:
    """Read a third-party calibration file.

    Parameters
    ----------
    path : str or path-like
        OpenCV YAML/XML/JSON, COLMAP ``cameras.txt`` or mrcal ``.cameramodel``.
    camera_id : int, optional
        Which camera of a COLMAP file with several.

    Returns
    -------
    CameraCalibration

    Raises
    ------
    ValueError
        The file is not one of the formats, or holds an unsupported model; the message says
        which.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such calibration file")
    ext = p.suffix.lower()
    if ext == ".cameramodel":
        return _read_mrcal(p)
    if ext == ".txt":
        return _read_colmap(p, camera_id)
    return _read_opencv(p)
