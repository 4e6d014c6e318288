"""Other tools' camera calibrations: readers and writers, detected by content.

A calibration made by another tool is turned into a *camera*: an object with ``undistort(xy)``
(photo pixels to the pixels of an ideal pinhole camera with the same camera matrix),
``distort(xy)`` (the inverse) and ``image_size``, which ``calharp measure --model FILE`` applies
to the harp's edge points: the straightness that remains is the residual distortion of that
calibration, on one absolute yardstick for every tool.

Formats read (recognised by their content; the extension is only a hint):

OpenCV (``cv2.FileStorage`` YAML, XML or JSON)
    ``camera_matrix`` / ``cameraMatrix`` / ``K`` / ``M1`` and ``distortion_coefficients`` /
    ``dist_coeffs`` / ``distCoeffs`` / ``D`` / ``D1`` (4, 5, 8, 12 or 14 coefficients), with
    ``image_width`` / ``image_height`` when present. Fisheye files (``distortion_model:
    fisheye`` / ``equidistant`` or ``fisheye: 1``, 4 coefficients) use ``cv2.fisheye``.
ROS ``camera_info`` YAML (``camera_calibration_parsers``)
    ``camera_matrix.data``, ``distortion_model`` (``plumb_bob``, ``rational_polynomial``,
    ``equidistant``) and ``distortion_coefficients.data``. Same pixel convention as OpenCV.
COLMAP ``cameras.txt``
    SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV, OPENCV_FISHEYE,
    SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE and FOV. COLMAP puts the centre of the top-left pixel
    at (0.5, 0.5): its principal point is shifted by -0.5 px to calharp's convention (and back
    when writing).
mrcal ``.cameramodel``
    LENSMODEL_PINHOLE, LENSMODEL_OPENCV4/5/8/12 (read as a Python literal, never executed).
    Splined and other mrcal-only models are refused with that reason.
discorpy coefficients (``save_metadata_txt``: ``xcenter = ..``, ``ycenter = ..``,
``factor0 = ..``; or JSON with ``xcenter``, ``ycenter``, ``list_fact``)
    The backward radial polynomial ``x_d = c + (x_u - c) (k0 + k1 r_u + k2 r_u^2 + ...)``,
    ``r_u = |x_u - c|`` in pixels: corrected to photo. Same pixel convention (pixel centres at
    integers).

Every reader raises :class:`calharp.io.InputError` (a ``ValueError``), one line naming the file,
the format and what is wrong, on anything it cannot use: empty or binary files, syntax errors,
missing or malformed keys, non-finite or non-positive focal lengths, unsupported models.

Coordinates: (0, 0) is the centre of the top-left pixel, x right, y down.
"""

from __future__ import annotations

import ast
import json
import math
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError, Name, ParameterError

__all__ = [
    "CameraCalibration",
    "DiscorpyCamera",
    "FOVCamera",
    "detect_format",
    "is_third_party",
    "load_calibration",
    "parse_calibration",
    "write_calibration",
    "WRITERS",
]

_MAX_BYTES = 50_000_000
_MAX_SIZE = 1_000_000  # largest image side accepted, px


def _criteria():
    import cv2

    return (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)


class _Bad(InputError):
    """A reader's complaint; :func:`parse_calibration` turns it into one InputError line."""


# ----------------------------------------------------------------------------------------------
# cameras
# ----------------------------------------------------------------------------------------------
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
    meta : dict
        Format details kept for writing back (``colmap_model``, ``camera_id``, ``notes``).
    """

    K: np.ndarray
    dist: np.ndarray
    fisheye: bool = False
    image_size: tuple[int, int] | None = None
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def undistort(self, xy: np.ndarray) -> np.ndarray:
        """Photo pixels (N, 2) -> pixels of the ideal pinhole camera with matrix ``K``.

        ``cv2.undistortPoints`` (or ``cv2.fisheye.undistortPoints``) with tight criteria
        (COUNT + EPS, 200, 1e-15): the default ones stop up to 0.035 px short at the frame edge.
        """
        import cv2

        p = np.ascontiguousarray(np.asarray(xy, dtype=np.float64).reshape(-1, 1, 2))
        if len(p) == 0:
            return np.zeros((0, 2))
        if self.fisheye:
            out = cv2.fisheye.undistortPoints(p, self.K, self.dist, P=self.K,
                                              criteria=_criteria())
        else:
            out = cv2.undistortPoints(p, self.K, self.dist, R=None, P=self.K,
                                      criteria=_criteria())
        return out.reshape(-1, 2)

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Ideal pinhole pixels (N, 2) -> photo pixels (the camera's projection)."""
        import cv2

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

    @property
    def type_name(self) -> str:
        return "opencv-fisheye" if self.fisheye else "opencv-camera"


@dataclass(frozen=True)
class FOVCamera:
    """COLMAP's FOV model (Devernay and Faugeras' field-of-view model).

    With ``x = K^-1 q`` (normalised pinhole coordinates) and ``r = |x|``, the photo point is
    ``K (x r_d / r)`` with ``r_d = atan(2 r tan(omega / 2)) / omega``; both directions are
    closed-form.
    """

    K: np.ndarray
    omega: float
    image_size: tuple[int, int] | None = None
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict)
    type_name = "colmap-fov"

    def _ratio(self, r: np.ndarray, inverse: bool) -> np.ndarray:
        w = self.omega
        t = math.tan(w / 2)
        out = np.ones_like(r)
        big = r > 1e-12
        if abs(w) < 1e-12:
            return out
        rb = r[big]
        out[big] = (np.tan(rb * w) / (2 * t) if inverse else np.arctan(2 * rb * t) / w) / rb
        # r -> 0: the first-order slope of each map
        out[~big] = (w / (2 * t)) if inverse else (2 * t / w)
        return out

    def _apply(self, xy: np.ndarray, inverse: bool) -> np.ndarray:
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        kinv = np.linalg.inv(self.K)
        x = np.column_stack([p, np.ones(len(p))]) @ kinv.T
        x = x[:, :2] / x[:, 2:]
        s = self._ratio(np.hypot(x[:, 0], x[:, 1]), inverse)
        y = x * s[:, None]
        return (np.column_stack([y, np.ones(len(y))]) @ self.K.T)[:, :2]

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Ideal pinhole pixels -> photo pixels."""
        return self._apply(xy, False)

    def undistort(self, xy: np.ndarray) -> np.ndarray:
        """Photo pixels -> ideal pinhole pixels."""
        return self._apply(xy, True)

    def scaled_to(self, width: int, height: int) -> FOVCamera:
        cam = CameraCalibration(self.K, np.zeros(0), image_size=self.image_size).scaled_to(
            width, height)
        return FOVCamera(cam.K, self.omega, (width, height), self.source, dict(self.meta))


@dataclass(frozen=True)
class DiscorpyCamera:
    """discorpy's backward radial polynomial about a centre (corrected -> photo).

    ``x_d = c + (x_u - c) F(r_u)``, ``F(r) = k0 + k1 r + k2 r^2 + ...``, ``r_u = |x_u - c|`` in
    pixels. ``undistort`` solves ``r_u F(r_u) = r_d`` along each ray by Newton's method
    (tolerance 1e-12 px); points whose ray has no solution are NaN.
    """

    centre: tuple[float, float]
    factors: np.ndarray
    image_size: tuple[int, int] | None = None
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict)
    type_name = "discorpy"

    def _f(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = np.asarray(self.factors, dtype=np.float64)
        f = np.zeros_like(r)
        df = np.zeros_like(r)
        for i in range(len(k) - 1, -1, -1):  # Horner, with the derivative
            df = df * r + f
            f = f * r + k[i]
        return f, df

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Ideal (corrected) pixels -> photo pixels."""
        q = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        c = np.asarray(self.centre)
        d = q - c
        f, _ = self._f(np.hypot(d[:, 0], d[:, 1]))
        return c + d * f[:, None]

    def undistort(self, xy: np.ndarray) -> np.ndarray:
        """Photo pixels -> corrected pixels."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        c = np.asarray(self.centre)
        d = p - c
        rd = np.hypot(d[:, 0], d[:, 1])
        f0 = float(self.factors[0]) if len(self.factors) else 1.0
        ru = rd / f0 if f0 != 0 else rd.copy()
        for _ in range(100):
            f, df = self._f(ru)
            g = ru * f - rd
            step = g / (f + ru * df)
            ru = ru - step
            if np.all(np.abs(step[np.isfinite(step)]) < 1e-12):
                break
        f, _ = self._f(ru)
        ok = np.isfinite(ru) & (np.abs(ru * f - rd) < 1e-6)
        s = np.where(rd > 0, ru / np.where(rd > 0, rd, 1.0), 1.0 / f0 if f0 else 1.0)
        out = c + d * s[:, None]
        out[~ok] = np.nan
        return out


# ----------------------------------------------------------------------------------------------
# checks shared by the readers
# ----------------------------------------------------------------------------------------------
def _num(v: Any, what: str) -> float:
    """A finite number (int, float, or a numeric string), else _Bad naming ``what``."""
    if isinstance(v, bool) or v is None:
        raise _Bad(f"{what} should be a number, got {v!r}")
    if isinstance(v, str):
        try:
            v = float(v)
        except ValueError:
            raise _Bad(f"{what} should be a number, got the text {v[:30]!r}") from None
    try:
        x = float(v)
    except (TypeError, ValueError, OverflowError):
        raise _Bad(f"{what} should be a number, got {type(v).__name__}") from None
    if not math.isfinite(x):
        raise _Bad(f"{what} is not finite ({x})")
    return x


def _nums(v: Any, what: str) -> list[float]:
    if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__"):
        raise _Bad(f"{what} should be a list of numbers, got {type(v).__name__}")
    out = [_num(x, f"{what}[{i}]") for i, x in enumerate(v)]
    return out


def _size(w: Any, h: Any, what: str = "image size") -> tuple[int, int]:
    wf, hf = _num(w, f"{what} width"), _num(h, f"{what} height")
    if wf != int(wf) or hf != int(hf) or not (1 <= wf <= _MAX_SIZE and 1 <= hf <= _MAX_SIZE):
        raise _Bad(f"{what} should be two positive whole numbers of pixels, got {w!r} x {h!r}")
    return int(wf), int(hf)


def _k(fx: float, fy: float, cx: float, cy: float, skew: float = 0.0) -> np.ndarray:
    return np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _check_k(k: np.ndarray) -> np.ndarray:
    k = np.asarray(k, dtype=np.float64)
    if k.shape != (3, 3):
        raise _Bad(f"the camera matrix should be 3x3, got shape {k.shape}")
    if not np.all(np.isfinite(k)):
        raise _Bad("the camera matrix holds a non-finite number")
    if not (k[0, 0] > 0 and k[1, 1] > 0):
        raise _Bad(f"the focal lengths should be > 0, got fx={k[0, 0]:g}, fy={k[1, 1]:g}")
    if abs(k[1, 0]) > 0 or abs(k[2, 0]) > 0 or abs(k[2, 1]) > 0 or k[2, 2] != 1:
        raise _Bad("the camera matrix should be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    if max(abs(k[0, 2]), abs(k[1, 2]), k[0, 0], k[1, 1]) > 1e8:
        raise _Bad("the camera matrix holds implausible values (> 1e8 px)")
    return k


def _check_dist(d: np.ndarray, fisheye: bool) -> np.ndarray:
    d = np.asarray(d, dtype=np.float64).ravel()
    if not np.all(np.isfinite(d)):
        raise _Bad("a distortion coefficient is not finite")
    if fisheye and len(d) != 4:
        raise _Bad(f"a fisheye model has 4 coefficients, got {len(d)}")
    if not fisheye and len(d) not in (0, 4, 5, 8, 12, 14):
        raise _Bad(f"OpenCV has 4, 5, 8, 12 or 14 distortion coefficients, got {len(d)}")
    return d


def _camera(k, d, fisheye, size, source, meta=None) -> CameraCalibration:
    return CameraCalibration(_check_k(k), _check_dist(d, fisheye), fisheye, size, source,
                             meta or {})


# ----------------------------------------------------------------------------------------------
# readers: text -> camera
# ----------------------------------------------------------------------------------------------
def _opencv_tree(text: str) -> Any:
    """The content of an OpenCV FileStorage text (YAML, XML or JSON) as plain Python values.

    Parsed here rather than by ``cv2.FileStorage``, which aborts the process on some malformed
    files (a C++ assertion cannot be caught): YAML by PyYAML's safe loader once the ``%YAML:1.0``
    directive and the ``!!opencv-matrix`` tags are removed, XML by ElementTree, JSON by json.
    A matrix becomes a mapping with ``rows``, ``cols`` and ``data``.
    """
    head = text.lstrip()
    if head.startswith(("<?xml", "<opencv_storage")):
        import xml.etree.ElementTree as ET

        try:
            root = ET.fromstring(text)
        except ET.ParseError as exc:
            raise _Bad(f"not well-formed XML ({exc})") from None

        def conv(el):
            kids = list(el)
            if kids:
                return {c.tag: conv(c) for c in kids}
            tok = (el.text or "").split()
            return tok[0] if len(tok) == 1 else tok

        return conv(root)
    if head.startswith("{"):
        try:
            return json.loads(text)
        except ValueError as exc:
            raise _Bad(f"invalid JSON ({str(exc)[:80]})") from None
    import yaml

    body = re.sub(r"^\s*%YAML[:\s][^\n]*\n", "", text, count=1)
    body = re.sub(r"!!opencv-[A-Za-z-]+", "", body)
    try:
        return yaml.safe_load(body)
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "syntax error"
        raise _Bad(f"not valid YAML ({first[:100]})") from None


def _matrix(node: Any, what: str) -> np.ndarray:
    """A matrix node (mapping with rows, cols, data; or a plain list) as a float array."""
    if isinstance(node, dict):
        if "data" not in node:
            raise _Bad(f"{what} should have rows, cols and data")
        data = node["data"]
        data = [data] if isinstance(data, (int, float, str)) and not isinstance(data, bool) \
            else data
        vals = np.array(_nums(data, what))
        if "rows" in node and "cols" in node:
            r, c = _num(node["rows"], f"{what} rows"), _num(node["cols"], f"{what} cols")
            if r != int(r) or c != int(c) or r < 1 or c < 1 or r * c != len(vals):
                raise _Bad(f"{what}: rows x cols is {node['rows']} x {node['cols']} but data "
                           f"holds {len(vals)} numbers")
            return vals.reshape(int(r), int(c))
        return vals
    if isinstance(node, list):
        if node and all(isinstance(r, list) for r in node):  # [[fx, 0, cx], [0, fy, cy], ...]
            if len({len(r) for r in node}) != 1:
                raise _Bad(f"{what}: rows of different lengths")
            return np.array([_nums(r, what) for r in node])
        return np.array(_nums(node, what))
    kind = "text" if isinstance(node, str) else type(node).__name__
    raise _Bad(f"{what} should be a matrix, got {kind}")


def _camera_from_tree(d: Any, source: str, ros: bool) -> CameraCalibration:
    if not isinstance(d, dict):
        raise _Bad("the file should be a mapping of named entries")

    def get(*names: str) -> Any:
        for n in names:
            if n in d and d[n] is not None:
                return d[n]
        return None

    kn = get("camera_matrix", "cameraMatrix", "K", "M1", "M", "intrinsics")
    if kn is None:
        raise _Bad("no camera matrix (camera_matrix, cameraMatrix, K or M1)")
    k = _matrix(kn, "the camera matrix")
    if k.size != 9:
        raise _Bad(f"the camera matrix should be 3x3, got {k.size} numbers")
    k = k.reshape(3, 3)
    dn = get("distortion_coefficients", "dist_coeffs", "distCoeffs", "D", "D1", "distortion")
    dist = np.zeros(0) if dn is None else _matrix(dn, "the distortion coefficients").ravel()
    size = None
    w, h = get("image_width", "imageWidth", "width"), get("image_height", "imageHeight",
                                                             "height")
    if w is not None or h is not None:
        size = _size(w, h)
    else:
        sn = get("image_size", "imageSize")
        if sn is not None:
            if isinstance(sn, dict) and "data" in sn:
                sn = sn["data"]
            if not isinstance(sn, list) or len(sn) != 2:
                raise _Bad(f"image_size should be [width, height], got {str(sn)[:40]}")
            size = _size(sn[0], sn[1])
    model = get("distortion_model", "model")
    if model is not None and not isinstance(model, str):
        raise _Bad(f"distortion_model should be text, got {str(model)[:30]}")
    model = (model or "").strip().lower()
    fisheye = any(w in model for w in ("fish", "equidistant", "kannala"))
    fl = get("fisheye")
    if fl is not None:
        fisheye = fisheye or bool(_num(fl, "fisheye"))
    meta: dict[str, Any] = {}
    if ros:
        model = model or "plumb_bob"
        if model not in _ROS_MODELS:
            raise _Bad(f"ROS distortion model '{model[:40]}' is not supported (use plumb_bob, "
                       "rational_polynomial or equidistant)")
        want = _ROS_MODELS[model]
        if len(dist) == 0:
            dist = np.zeros(want[0])
        if len(dist) not in want:
            raise _Bad(f"ROS {model} has {' or '.join(map(str, want))} coefficients, got "
                       f"{len(dist)}")
        meta["ros_model"] = model
        if isinstance(d.get("camera_name"), str):
            meta["camera_name"] = d["camera_name"]
        source = f"ROS {model} {source}"
    else:
        source = f"OpenCV {source}"
    return _camera(k, dist, fisheye, size, source, meta)


def _read_opencv(text: str, name: str) -> CameraCalibration:
    return _camera_from_tree(_opencv_tree(text), name, ros=False)


_ROS_MODELS = {"plumb_bob": (5,), "rational_polynomial": (8, 12, 14), "equidistant": (4,),
               "fisheye": (4,)}


def _read_ros(text: str, name: str) -> CameraCalibration:
    import yaml

    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "syntax error"
        raise _Bad(f"not valid YAML ({first[:100]})") from None
    return _camera_from_tree(d, name, ros=True)


_COLMAP = {
    # name: (n params, builder of (K, dist, fisheye))
    "SIMPLE_PINHOLE": (3, lambda p: (_k(p[0], p[0], p[1], p[2]), np.zeros(0), False)),
    "PINHOLE": (4, lambda p: (_k(p[0], p[1], p[2], p[3]), np.zeros(0), False)),
    "SIMPLE_RADIAL": (4, lambda p: (_k(p[0], p[0], p[1], p[2]), np.array([p[3], 0, 0, 0]),
                                    False)),
    "RADIAL": (5, lambda p: (_k(p[0], p[0], p[1], p[2]), np.array([p[3], p[4], 0, 0]), False)),
    "OPENCV": (8, lambda p: (_k(*p[:4]), np.array(p[4:8]), False)),
    "FULL_OPENCV": (12, lambda p: (_k(*p[:4]), np.array(p[4:12]), False)),
    "OPENCV_FISHEYE": (8, lambda p: (_k(*p[:4]), np.array(p[4:8]), True)),
    "SIMPLE_RADIAL_FISHEYE": (4, lambda p: (_k(p[0], p[0], p[1], p[2]),
                                            np.array([p[3], 0, 0, 0]), True)),
    "RADIAL_FISHEYE": (5, lambda p: (_k(p[0], p[0], p[1], p[2]), np.array([p[3], p[4], 0, 0]),
                                     True)),
    "FOV": (5, None),
}


def _read_colmap(text: str, name: str, camera_id: int | None = None):
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        if len(tok) < 4:
            raise _Bad(f"line {n}: a camera line is 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...', "
                       f"got {len(tok)} token(s)")
        rows.append((n, tok))
    if not rows:
        raise _Bad("no camera in the COLMAP cameras file")
    if camera_id is None:
        if len(rows) > 1:
            raise _Bad(f"{len(rows)} cameras in the file; say which with ", Name("camera_id"))
        n, row = rows[0]
    else:
        match = [(n, r) for n, r in rows if r[0] == str(camera_id)]
        if not match:
            raise _Bad(f"no camera {camera_id} in the file")
        n, row = match[0]
    model = row[1].upper()
    if model not in _COLMAP:
        raise _Bad(f"COLMAP model {model[:40]} is not supported (use one of "
                   f"{', '.join(_COLMAP)})")
    try:
        cam_id = int(row[0])
    except ValueError:
        raise _Bad(f"line {n}: the camera id should be a whole number, got {row[0][:20]!r}"
                   ) from None
    size = _size(row[2], row[3], f"line {n}: image size")
    nparam, build = _COLMAP[model]
    params = [_num(v, f"line {n}: parameter {i + 1}") for i, v in enumerate(row[4:])]
    if len(params) != nparam:
        raise _Bad(f"line {n}: COLMAP {model} has {nparam} parameters, got {len(params)}")
    meta = {"camera_id": cam_id, "colmap_model": model}
    source = f"COLMAP {model} {name}"
    if build is None:  # FOV: no OpenCV model
        k = _check_k(_k(*params[:4]))
        k[0, 2] -= 0.5
        k[1, 2] -= 0.5
        return FOVCamera(k, params[4], size, source, meta)
    k, d, fisheye = build(params)
    # COLMAP's pixel centres are at half-integers; ours at integers
    k[0, 2] -= 0.5
    k[1, 2] -= 0.5
    return _camera(k, d, fisheye, size, source, meta)


_MRCAL_OPENCV = {"LENSMODEL_OPENCV4": 4, "LENSMODEL_OPENCV5": 5, "LENSMODEL_OPENCV8": 8,
                 "LENSMODEL_OPENCV12": 12}


def _read_mrcal(text: str, name: str) -> CameraCalibration:
    try:
        d = ast.literal_eval(text)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError) as exc:
        what = type(exc).__name__
        raise _Bad(f"not an mrcal .cameramodel (a Python literal dict): {what}") from None
    if not isinstance(d, dict) or "lensmodel" not in d or "intrinsics" not in d:
        raise _Bad("an mrcal .cameramodel needs 'lensmodel' and 'intrinsics'")
    lens = d["lensmodel"]
    if not isinstance(lens, str):
        raise _Bad(f"lensmodel should be text, got {type(lens).__name__}")
    v = _nums(d["intrinsics"], "intrinsics")
    size = None
    if "imagersize" in d:
        s = d["imagersize"]
        if isinstance(s, (str, bytes)) or not hasattr(s, "__len__") or len(s) != 2:
            raise _Bad(f"imagersize should be [width, height], got {str(s)[:40]}")
        size = _size(s[0], s[1], "imagersize")
    if lens == "LENSMODEL_PINHOLE":
        n = 0
    elif lens in _MRCAL_OPENCV:
        n = _MRCAL_OPENCV[lens]
    else:
        raise _Bad(f"mrcal lens model {lens.split('_order')[0][:60]} is not supported here "
                   "(it needs mrcal itself); convert it with mrcal-convert-lensmodel to "
                   "LENSMODEL_OPENCV8")
    if len(v) != 4 + n:
        raise _Bad(f"{lens} needs {4 + n} intrinsics (fx, fy, cx, cy, {n} distortion), "
                   f"got {len(v)}")
    return _camera(_k(*v[:4]), np.array(v[4:]), False, size, f"mrcal {lens} {name}",
                   {"mrcal_model": lens})


def _discorpy_from(xc: Any, yc: Any, facts: Any, name: str) -> DiscorpyCamera:
    c = (_num(xc, "xcenter"), _num(yc, "ycenter"))
    if isinstance(facts, list) and len(facts) > MAX_FACTORS:
        raise _Bad(f"{len(facts)} factors; a distortion polynomial needs far fewer (at most "
                   f"{MAX_FACTORS})")
    k = np.array(_nums(facts, "factors"))
    if len(k) == 0:
        raise _Bad("no coefficient (factor0, factor1, ...)")
    if k[0] == 0:
        raise _Bad("factor0 is 0: the backward polynomial maps every point to the centre")
    if max(abs(c[0]), abs(c[1])) > 1e8:
        raise _Bad("the centre holds implausible values (> 1e8 px)")
    return DiscorpyCamera(c, k, None, f"discorpy {name}")


_DISCORPY_LINE = re.compile(r"^\s*(xcenter|ycenter|factor(\d+))\s*[=:]\s*(\S+)\s*$")


def _read_discorpy(text: str, name: str) -> DiscorpyCamera:
    if text.lstrip().startswith("{"):
        try:
            d = json.loads(text)
        except (ValueError, RecursionError) as exc:
            raise _Bad(f"invalid JSON ({str(exc)[:80]})") from None
        if not isinstance(d, dict) or not {"xcenter", "ycenter", "list_fact"} <= set(d):
            raise _Bad("a discorpy JSON needs xcenter, ycenter and list_fact")
        return _discorpy_from(d["xcenter"], d["ycenter"], d["list_fact"], name)
    vals: dict[str, str] = {}
    facts: dict[int, str] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        m = _DISCORPY_LINE.match(line)
        if m is None:
            raise _Bad(f"line {n}: expected 'xcenter = X', 'ycenter = Y' or 'factorN = K'")
        if m.group(2) is not None:
            facts[int(m.group(2))] = m.group(3)
        else:
            vals[m.group(1)] = m.group(3)
    if "xcenter" not in vals or "ycenter" not in vals:
        raise _Bad("xcenter and ycenter are both needed")
    if sorted(facts) != list(range(len(facts))):
        raise _Bad("factor0, factor1, ... should be numbered from 0 without gaps")
    return _discorpy_from(vals["xcenter"], vals["ycenter"], [facts[i] for i in sorted(facts)],
                          name)


# ----------------------------------------------------------------------------------------------
# detection
# ----------------------------------------------------------------------------------------------
_COLMAP_LINE = re.compile(r"^\s*\S+\s+[A-Za-z][A-Za-z0-9_]*\s")


def _decode(data: bytes) -> str:
    if not data.strip():
        raise _Bad("the file is empty")
    if b"\x00" in data[:65536]:
        raise _Bad("a binary file, not a calibration text file")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise _Bad("not UTF-8 text (a binary file?), not a calibration file") from None


def _body(text: str) -> str:
    """The text without its leading comment lines and blank lines."""
    lines = text.splitlines()
    i = 0
    while i < len(lines) and (not lines[i].strip() or lines[i].lstrip().startswith("#")):
        i += 1
    return "\n".join(lines[i:])


def detect_format(text: str, suffix: str = "") -> str:
    """Which reader a calibration text is for.

    Parameters
    ----------
    text : str
    suffix : str
        The file's extension, a hint only where the content is ambiguous.

    Returns
    -------
    str
        One of "calharp", "opencv", "ros", "colmap", "mrcal", "discorpy".

    Raises
    ------
    ValueError
        The text is none of them.
    """
    body = _body(text)
    head = body.lstrip()[:200]
    if not head:
        raise _Bad("the file holds only comments")
    if head.startswith(("%YAML", "<?xml", "<opencv_storage")) or "!!opencv-" in text[:100000]:
        return "opencv"
    if "calharp.model/" in text[:4000] and head.startswith("{"):
        return "calharp"
    if head.startswith("{"):
        if "lensmodel" in text[:100000] or suffix == ".cameramodel":
            return "mrcal"
        if re.search(r'"(xcenter|list_fact)"', text[:4000]):
            return "discorpy"
        return "opencv"
    if suffix == ".cameramodel":
        return "mrcal"
    first = body.splitlines()[0]
    if _DISCORPY_LINE.match(first):
        return "discorpy"
    if re.search(r"^\s*(camera_matrix|distortion_model|distortion_coefficients)\s*:", body,
                 re.MULTILINE):
        return "ros"
    if _COLMAP_LINE.match(first + " ") or "# Camera list" in text[:400]:
        return "colmap"
    raise _Bad("not a calibration file this calharp reads (OpenCV YAML/XML/JSON, ROS "
               "camera_info YAML, COLMAP cameras.txt, mrcal .cameramodel, discorpy "
               "coefficients, calharp.model/1 JSON)")


#: What a camera model needs, by format, checked before parsing (a parser's time and memory
#: grow with what it is given: 10 MB of YAML took 3.4 GB and 158 s).
MAX_CAMERA_TEXT = 256_000         # the entries a reader uses: matrices of a few numbers
MAX_TREE_BYTES = 8_000_000        # XML / JSON, parsed by C parsers
MAX_LITERAL_ITEMS = 100_000       # mrcal: items of its Python literal outside strings
MAX_FACTORS = 64                  # discorpy: polynomial coefficients
_TOP_KEY = re.compile(r"^([A-Za-z_][\w-]*)\s*:")
_CAMERA_KEYS = {"camera_matrix", "cameraMatrix", "K", "M1", "M", "intrinsics",
                "distortion_coefficients", "dist_coeffs", "distCoeffs", "D", "D1", "distortion",
                "image_width", "imageWidth", "width", "image_height", "imageHeight", "height",
                "image_size", "imageSize", "distortion_model", "model", "fisheye",
                "camera_name"}
_STRING_LITERAL = re.compile(r"""[bB]?'(?:[^'\\\n]|\\.)*'|[bB]?"(?:[^"\\\n]|\\.)*\"""")


def _bounded(text: str, fmt: str) -> str:
    """The part of a calibration text its reader parses, bounded by what a camera needs.

    OpenCV and ROS YAML: only the top-level entries a camera is read from are kept (the
    per-view extrinsics and image points an OpenCV sample writes are dropped), at most
    :data:`MAX_CAMERA_TEXT` characters; XML and JSON at most :data:`MAX_TREE_BYTES`; an mrcal
    literal at most :data:`MAX_LITERAL_ITEMS` items outside its strings; discorpy at most
    :data:`MAX_FACTORS` coefficients. Raises :class:`_Bad` beyond.
    """
    head = text.lstrip()[:20]
    if fmt in ("opencv", "ros") and not head.startswith(("<", "{")):
        kept, keep = [], True
        for line in text.splitlines():
            m = _TOP_KEY.match(line)
            if m is not None:
                keep = m.group(1) in _CAMERA_KEYS
            elif line.startswith(("%", "---")):
                kept.append(line)
                continue
            if keep:
                kept.append(line)
        body = "\n".join(kept)
        if len(body) > MAX_CAMERA_TEXT:
            raise _Bad(f"its camera entries hold {len(body)} characters; a camera model needs "
                       f"far fewer (at most {MAX_CAMERA_TEXT})")
        return body
    if fmt in ("opencv", "ros", "discorpy") and len(text) > MAX_TREE_BYTES:
        raise _Bad(f"{len(text)} characters, more than a camera model needs (at most "
                   f"{MAX_TREE_BYTES})")
    if fmt == "mrcal":
        items = _STRING_LITERAL.sub("''", text).count(",")
        if items > MAX_LITERAL_ITEMS:
            raise _Bad(f"{items} items in the model; an mrcal camera with an OpenCV lens needs "
                       f"far fewer (at most {MAX_LITERAL_ITEMS})")
    if fmt == "discorpy" and len(re.findall(r"factor\d+", text)) > MAX_FACTORS:
        raise _Bad(f"more than {MAX_FACTORS} factors; a distortion polynomial needs far fewer")
    return text


_READERS: dict[str, Callable[..., Any]] = {
    "opencv": _read_opencv, "ros": _read_ros, "mrcal": _read_mrcal, "discorpy": _read_discorpy,
}
_NAMES = {"opencv": "OpenCV", "ros": "ROS camera_info", "colmap": "COLMAP", "mrcal": "mrcal",
          "discorpy": "discorpy"}


def parse_calibration(data: bytes | str, name: str = "<text>", *, suffix: str = "",
                      camera_id: int | None = None) -> Any:
    """A camera from the content of a calibration file.

    Parameters
    ----------
    data : bytes or str
        The file's content.
    name : str
        For the messages.
    suffix : str
        The file's extension (lower case, with the dot), a hint for ambiguous content.
    camera_id : int, optional
        Which camera of a COLMAP file with several.

    Returns
    -------
    CameraCalibration, FOVCamera or DiscorpyCamera

    Raises
    ------
    InputError
        One line: the file, the format, and what is wrong.
    """
    fmt = ""
    try:
        text = data if isinstance(data, str) else _decode(data)
        if isinstance(data, str) and not text.strip():
            raise _Bad("the file is empty")
        if "\x00" in text[:65536]:
            raise _Bad("a binary file, not a calibration text file")
        fmt = detect_format(text, suffix)
        text = _bounded(text, fmt)
        if fmt == "calharp":
            raise _Bad("a calharp.model/1 file; read it with calharp.models.load_model")
        if fmt == "colmap":
            return _read_colmap(text, name, camera_id)
        return _READERS[fmt](text, name)
    except _Bad as exc:
        what = f" ({_NAMES[fmt]})" if fmt in _NAMES else ""
        if exc.text.names:  # it asks for a parameter (camera_id)
            raise ParameterError(f"{name}{what}: ", exc.text) from None
        raise InputError(f"{name}{what}: ", exc.text) from None
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, OverflowError,
            RecursionError, MemoryError) as exc:
        what = f" ({_NAMES[fmt]})" if fmt in _NAMES else ""
        raise InputError(f"{name}{what}: malformed calibration file ({type(exc).__name__}: "
                         f"{str(exc)[:100]})") from None


def load_calibration(path: str | os.PathLike, *, camera_id: int | None = None) -> Any:
    """Read another tool's calibration file (the format is recognised by its content).

    Parameters
    ----------
    path : str or path-like
        OpenCV YAML/XML/JSON, ROS camera_info YAML, COLMAP ``cameras.txt``, mrcal
        ``.cameramodel`` or discorpy coefficients.
    camera_id : int, optional
        Which camera of a COLMAP file with several.

    Returns
    -------
    CameraCalibration, FOVCamera or DiscorpyCamera
        With ``undistort``, ``distort`` and ``image_size``.

    Raises
    ------
    FileNotFoundError
        No such file.
    InputError
        The file is none of the formats, is malformed, or holds an unsupported model; one line
        saying which.
    """
    from ..io import check_regular_file

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such calibration file")
    check_regular_file(p, "calibration file")
    if p.stat().st_size > _MAX_BYTES:
        raise InputError(f"{p}: {p.stat().st_size} bytes, too big for a calibration file")
    return parse_calibration(p.read_bytes(), str(p), suffix=p.suffix.lower(),
                             camera_id=camera_id)


def is_third_party(path: str | os.PathLike) -> bool:
    """Whether a model path is another tool's calibration rather than a ``calharp.model/1``.

    Decided by content: a JSON object naming the ``calharp.model/`` schema (or with the
    ``type`` and ``parameters`` keys of one, so that a damaged model file gets calharp's own
    message) is calharp's, anything else is handed to :func:`load_calibration` (whose errors
    say what it is not).
    A missing or unreadable file is not third-party (the calharp loader reports it).
    """
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            head = fh.read(4000)
    except OSError:
        return False
    text = head.decode("utf-8", errors="replace").lstrip("\ufeff").lstrip()
    calharp_like = "calharp.model/" in text or ('"parameters"' in text and '"type"' in text)
    return not (text.startswith("{") and calharp_like)


# ----------------------------------------------------------------------------------------------
# writers: camera -> file
# ----------------------------------------------------------------------------------------------
def _r(v: float) -> str:
    """A float with every digit, readable by YAML 1.1 (which wants a dot in 1.0e-05)."""
    s = repr(float(v))
    if "e" in s and "." not in s.split("e")[0]:
        s = s.replace("e", ".0e")
    return s


def _need_size(cam: CameraCalibration) -> tuple[int, int]:
    if cam.image_size is None:
        raise ValueError("the camera has no image size; the format needs one")
    return int(cam.image_size[0]), int(cam.image_size[1])


def _notes(cam: Any) -> list[str]:
    return [str(n) for n in cam.meta.get("notes", [])]


def _fov_line(cam: FOVCamera, camera_id: int) -> str:
    w, h = _need_size(cam)  # type: ignore[arg-type]
    k = cam.K
    params = [k[0, 0], k[1, 1], k[0, 2] + 0.5, k[1, 2] + 0.5, cam.omega]
    return " ".join([str(int(cam.meta.get("camera_id", camera_id))), "FOV", str(w), str(h),
                     *(repr(float(v)) for v in params)])


def _check_writable(cam: Any) -> CameraCalibration:
    if not isinstance(cam, CameraCalibration):
        raise ValueError(f"a {getattr(cam, 'type_name', type(cam).__name__)} camera cannot be "
                         "written in OpenCV-family formats; export a calharp model instead")
    return cam


def write_opencv(cam: CameraCalibration, path: Path) -> None:
    """An OpenCV FileStorage file (YAML, XML or JSON by the extension of ``path``)."""
    import cv2

    cam = _check_writable(cam)
    w, h = _need_size(cam)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    try:
        ext = path.suffix.lower()
        if ext != ".json":
            for n in _notes(cam):
                # XML comments cannot hold "--" (command-line options)
                fs.writeComment(re.sub(r"-(?=-)", "- ", n) if ext == ".xml" else n)
        fs.write("image_width", w)
        fs.write("image_height", h)
        fs.write("camera_matrix", np.asarray(cam.K, dtype=np.float64))
        fs.write("distortion_model", "fisheye" if cam.fisheye else
                 ("plumb_bob" if len(cam.dist) <= 5 else "rational_polynomial"))
        fs.write("distortion_coefficients",
                 np.asarray(cam.dist, dtype=np.float64).reshape(-1, 1))
        if ext == ".json" and _notes(cam):
            fs.write("notes", " | ".join(_notes(cam)))
    finally:
        fs.release()


def _colmap_model(cam: CameraCalibration) -> tuple[str, list[float]]:
    k, d = cam.K, np.zeros(8) if len(cam.dist) == 0 else np.asarray(cam.dist, dtype=np.float64)
    if abs(k[0, 1]) > 0:
        raise ValueError("COLMAP has no skew term; the camera matrix has K[0, 1] != 0")
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2] + 0.5, k[1, 2] + 0.5
    want = cam.meta.get("colmap_model")
    if cam.fisheye:
        return "OPENCV_FISHEYE", [fx, fy, cx, cy, *d[:4]]
    if len(d) > 8 and np.any(d[8:] != 0):
        raise ValueError("COLMAP has no thin-prism or tilt terms (s1..s4, tx, ty)")
    d8 = np.zeros(8)
    d8[:min(8, len(d))] = d[:8]
    simple = fx == fy and d8[2] == 0 and d8[3] == 0 and not np.any(d8[4:])
    if want == "SIMPLE_RADIAL" and simple and d8[1] == 0:
        return want, [fx, cx, cy, d8[0]]
    if want == "RADIAL" and simple:
        return want, [fx, cx, cy, d8[0], d8[1]]
    if want in ("SIMPLE_PINHOLE", "PINHOLE") and not np.any(d8):
        return want, ([fx, cx, cy] if want == "SIMPLE_PINHOLE" and fx == fy else
                      [fx, fy, cx, cy])
    if not np.any(d8[4:]) and want != "FULL_OPENCV":
        return "OPENCV", [fx, fy, cx, cy, *d8[:4]]
    return "FULL_OPENCV", [fx, fy, cx, cy, *d8]


def colmap_text(cam: CameraCalibration, camera_id: int = 1) -> str:
    """A COLMAP ``cameras.txt`` holding one camera (principal point shifted by +0.5 px)."""
    lines = ["# Camera list with one line of data per camera:",
             "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
             "# Number of cameras: 1"]
    lines += [f"# {n}" for n in _notes(cam)]
    if isinstance(cam, FOVCamera):
        return "\n".join([*lines, _fov_line(cam, camera_id)]) + "\n"
    cam = _check_writable(cam)
    w, h = _need_size(cam)
    model, params = _colmap_model(cam)
    lines.append(" ".join([str(int(cam.meta.get("camera_id", camera_id))), model, str(w),
                           str(h), *(repr(float(v)) for v in params)]))
    return "\n".join(lines) + "\n"


def mrcal_text(cam: CameraCalibration) -> str:
    """An mrcal ``.cameramodel`` with a LENSMODEL_OPENCV4/5/8/12 (or PINHOLE) lens model."""
    cam = _check_writable(cam)
    if cam.fisheye:
        raise ValueError("mrcal's OpenCV lens models have no fisheye variant")
    if abs(cam.K[0, 1]) > 0:
        raise ValueError("mrcal has no skew term; the camera matrix has K[0, 1] != 0")
    w, h = _need_size(cam)
    d = np.asarray(cam.dist, dtype=np.float64)
    if len(d) > 12:
        if np.any(d[12:] != 0):
            raise ValueError("mrcal has no tilt terms (tx, ty)")
        d = d[:12]
    lens = "LENSMODEL_PINHOLE" if len(d) == 0 else f"LENSMODEL_OPENCV{len(d)}"
    intr = [cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2], *d]
    out = [f"# {n}" for n in _notes(cam)]
    out += ["{", f"    'lensmodel':  '{lens}',",
            "    # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....",
            "    'intrinsics': [ " + ", ".join(repr(float(v)) for v in intr) + ",],",
            "    'extrinsics': [ 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,],",
            f"    'imagersize': [ {w}, {h},],", "}"]
    return "\n".join(out) + "\n"


def ros_text(cam: CameraCalibration) -> str:
    """A ROS ``camera_info`` YAML (plumb_bob, rational_polynomial or equidistant)."""
    cam = _check_writable(cam)
    w, h = _need_size(cam)
    d = np.asarray(cam.dist, dtype=np.float64)
    if cam.fisheye:
        model = "equidistant"
    elif len(d) <= 5:
        model = "plumb_bob"
        d = np.concatenate([d, np.zeros(5 - len(d))])
    else:
        model = "rational_polynomial"
        if len(d) not in (8, 12, 14):
            d = np.concatenate([d, np.zeros(8 - len(d))])
    k = np.asarray(cam.K, dtype=np.float64)
    proj = np.zeros((3, 4))
    proj[:, :3] = k

    def block(name, m):
        m = np.atleast_2d(m)
        return [f"{name}:", f"  rows: {m.shape[0]}", f"  cols: {m.shape[1]}",
                "  data: [" + ", ".join(_r(v) for v in m.ravel()) + "]"]

    out = [f"# {n}" for n in _notes(cam)]
    out += [f"image_width: {w}", f"image_height: {h}",
            f"camera_name: {cam.meta.get('camera_name', 'camera')}"]
    out += block("camera_matrix", k)
    out.append(f"distortion_model: {model}")
    out += block("distortion_coefficients", d.reshape(1, -1))
    out += block("rectification_matrix", np.eye(3))
    out += block("projection_matrix", proj)
    return "\n".join(out) + "\n"


def discorpy_text(cam: DiscorpyCamera) -> str:
    """discorpy's ``save_metadata_txt`` layout (xcenter, ycenter, factor0, ...)."""
    lines = [f"xcenter = {cam.centre[0]!r}", f"ycenter = {cam.centre[1]!r}"]
    lines += [f"factor{i} = {float(v)!r}" for i, v in enumerate(cam.factors)]
    return "\n".join(lines) + "\n"


def _text_writer(fn: Callable[[Any], str]) -> Callable[[Any, Path], None]:
    def w(cam: Any, path: Path) -> None:
        path.write_text(fn(cam), encoding="utf-8")

    return w


#: format name -> writer(camera, path); the writer fills ``path`` (a temporary file).
WRITERS: dict[str, Callable[[Any, Path], None]] = {
    "opencv": write_opencv,
    "colmap": _text_writer(colmap_text),
    "mrcal": _text_writer(mrcal_text),
    "ros": _text_writer(ros_text),
    "discorpy": _text_writer(discorpy_text),
}


def write_calibration(cam: Any, path: str | os.PathLike, to: str) -> None:
    """Write a camera atomically in one of :data:`WRITERS`' formats.

    Raises
    ------
    ValueError
        The format cannot hold this camera (skew in COLMAP, thin prism in COLMAP, ...).
    """
    from ..io import write_atomic

    if to not in WRITERS:
        raise ValueError(f"unknown format {to!r} (use {', '.join(WRITERS)})")
    if to == "discorpy" and not isinstance(cam, DiscorpyCamera):
        raise ValueError("only a discorpy camera is written as discorpy coefficients")
    if to == "opencv" and Path(path).suffix.lower() not in (".yml", ".yaml", ".xml", ".json"):
        raise ValueError(f"an OpenCV file is .yml, .yaml, .xml or .json, not {path}")
    write_atomic(path, lambda tmp: WRITERS[to](cam, tmp))
