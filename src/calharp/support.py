"""Line segments from OpenCV's LSD, on the photo reduced to a working scale.

OpenCV's ``createLineSegmentDetector`` (Apache-2.0) validates line segments a contrario. Here it
only proposes where the strings are (:mod:`calharp.strings` groups its segments into whole
edges; the sub-pixel edges come from the full-resolution photo, :mod:`calharp.trace`), so it
runs on the photo reduced by an integer factor (area averaging, ``cv2.INTER_AREA``): 4 on
photos of 1.5 Mpx or more. There, JPEG's 8x8 blocks and dust specks of a few pixels are
averaged out while a string, even 3 px wide, stays a clear pair of edges, and LSD's cost falls
with the number of pixels. LSD orients each segment so that ``cross(direction, gradient) < 0``
(y down), so the two edges of a dark string are segments of opposite direction.

A reduction can also lose what it should show: in a grid of thin lines, the crossings cut each
line into pieces of a dozen reduced pixels whose two edges, a reduced pixel apart, LSD hardly
sees. :func:`detect_segments` checks
this on the photo itself: LSD at half the reduction on a central crop; when it finds much more
long edge there than the reduction did on the same crop (:data:`LOST_EDGE_RATIO`), the
reduction is halved.
"""

from __future__ import annotations

from concurrent.futures import Executor

import cv2
import numpy as np

from ._record import record

__all__ = ["Segments", "auto_factor", "detect_segments", "reduce"]

ANGLE_TOL_DEG = 22.5
# more long edge (segments of 10 reduced px or more) seen at half the reduction than this many
# times what the reduction saw, on the same crop: the reduction loses structure. A resolved
# edge gives the same length at both scales (ratio ~1 however noisy or blurred the photo); a
# grid of lines merged at the coarse scale gives several times more at the finer one
LOST_EDGE_RATIO = 1.5


@record(frozen=True)
class Segments:
    """LSD segments in photo-plane pixel coordinates ((0, 0) = centre of the top-left pixel).

    Attributes
    ----------
    p0, p1 : ndarray of shape (K, 2)
        End points, oriented as LSD does: ``cross(p1 - p0, gradient) < 0`` with x right and
        y down (the gradient is on the left of the direction of travel as seen on screen).
    width : ndarray of shape (K,)
        Width of each segment's rectangle in pixels.
    nfa : ndarray of shape (K,)
        -log10(NFA) of each segment (larger is more meaningful).
    """

    p0: np.ndarray
    p1: np.ndarray
    width: np.ndarray
    nfa: np.ndarray

    def __len__(self) -> int:
        return len(self.p0)

    @property
    def direction(self) -> np.ndarray:
        d = self.p1 - self.p0
        n = np.hypot(d[:, 0], d[:, 1])[:, None]
        return d / np.maximum(n, 1e-12)

    @property
    def length(self) -> np.ndarray:
        return np.hypot(*(self.p1 - self.p0).T)


def auto_factor(width: int, height: int) -> int:
    """Integer reduction of the photo for LSD: 4 from 1.5 Mpx, 2 from 0.3 Mpx, else 1."""
    npix = width * height
    return 4 if npix >= 1_500_000 else 2 if npix >= 300_000 else 1


def reduce(gray: np.ndarray, factor: int) -> np.ndarray:
    """The photo reduced ``factor`` times by area averaging, as uint8 (LSD's input).

    A pixel (i, j) of the result covers photo pixels ``factor * i .. factor * i + factor - 1``:
    its centre is at ``factor * i + (factor - 1) / 2`` in photo coordinates.
    """
    h, w = gray.shape
    if factor > 1:
        hh, ww = h // factor, w // factor
        small = cv2.resize(gray[: hh * factor, : ww * factor], (ww, hh),
                           interpolation=cv2.INTER_AREA)
    else:
        small = gray
    if small.dtype != np.uint8:
        small = np.clip(small + 0.5, 0, 255).astype(np.uint8)
    return small


def _lsd(small: np.ndarray, inner: float, density_th: float
         ) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    lsd = cv2.createLineSegmentDetector(
        cv2.LSD_REFINE_STD, inner, 0.6, 2.0, ANGLE_TOL_DEG, 0.0, density_th, 1024
    )
    lines, widths, _prec, nfa = lsd.detect(small)
    return lines, widths, nfa


def _long_edge(lines: np.ndarray | None, min_len: float) -> float:
    if lines is None or len(lines) == 0:
        return 0.0
    seg = lines.reshape(-1, 4)
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    return float(length[length >= min_len].sum())


def _crop_box(shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """(row0, col0, rows, cols) of the central crop of the reduction check."""
    h, w = shape
    return h // 4, w // 4, h // 2, w // 2


def _clipped_length(lines: np.ndarray | None, box: tuple[float, float, float, float],
                    min_len: float) -> float:
    """Total length of the segments (x1, y1, x2, y2) inside a box (x0, y0, x1, y1), counting
    only the clipped pieces of ``min_len`` or more (Liang-Barsky clipping)."""
    if lines is None or len(lines) == 0:
        return 0.0
    seg = lines.reshape(-1, 4).astype(np.float64)
    p0, d = seg[:, :2], seg[:, 2:] - seg[:, :2]
    t0, t1 = np.zeros(len(seg)), np.ones(len(seg))
    for k, (lo, hi) in enumerate(((box[0], box[2]), (box[1], box[3]))):
        with np.errstate(divide="ignore", invalid="ignore"):
            ta, tb = (lo - p0[:, k]) / d[:, k], (hi - p0[:, k]) / d[:, k]
        flat = d[:, k] == 0
        outside = flat & ((p0[:, k] < lo) | (p0[:, k] > hi))
        ta, tb = np.where(flat, -np.inf, np.minimum(ta, tb)), np.where(flat, np.inf,
                                                                        np.maximum(ta, tb))
        t0, t1 = np.maximum(t0, ta), np.minimum(t1, tb)
        t1 = np.where(outside, -1.0, t1)
    length = np.maximum(t1 - t0, 0.0) * np.hypot(d[:, 0], d[:, 1])
    return float(length[length >= min_len].sum())


def _fine_edge(gray: np.ndarray, factor: int, density_th: float) -> float:
    """Total length (photo px) of the segments of ``10 factor`` photo px or more that LSD finds
    at ``factor // 2`` on the central crop (half the width and height)."""
    r0, c0, rows, cols = _crop_box(gray.shape)
    crop = gray[r0:r0 + rows, c0:c0 + cols]
    half = factor // 2
    return _long_edge(_lsd(reduce(crop, half), 0.8, density_th)[0], 10.0 * factor / half) * half


def _loses_edges(gray: np.ndarray, factor: int, coarse_lines: np.ndarray | None,
                 density_th: float, fine: float | None = None) -> bool:
    """Whether the reduction by ``factor`` loses edges that half of it shows.

    LSD at ``factor // 2`` on the central crop (half the width and height; :func:`_fine_edge`,
    or ``fine`` when already known) against the segments that LSD found on the whole photo
    reduced ``factor`` times (``coarse_lines``, in reduced pixels), clipped to the crop: the
    total length of the pieces of 10 reduced pixels (at ``factor``) or more, in photo pixels,
    compared (:data:`LOST_EDGE_RATIO`). The check costs about one LSD of the whole photo at
    ``factor``.
    """
    r0, c0, rows, cols = _crop_box(gray.shape)
    # the crop in the coarse photo's pixel coordinates (centre of its top-left pixel: 0)
    off = 0.5 * (factor - 1)
    box = ((c0 - 0.5 - off) / factor, (r0 - 0.5 - off) / factor,
           (c0 + cols - 0.5 - off) / factor, (r0 + rows - 0.5 - off) / factor)
    coarse = _clipped_length(coarse_lines, box, 10.0) * factor
    if fine is None:
        fine = _fine_edge(gray, factor, density_th)
    return fine > LOST_EDGE_RATIO * max(coarse, 1.0)


def detect_segments(
    gray: np.ndarray, *, scale: float | None = None, density_th: float = 0.7,
    executor: Executor | None = None,
) -> tuple[Segments, int]:
    """Detect line segments with OpenCV's LSD on the reduced photo.

    Parameters
    ----------
    gray : ndarray of shape (M, N)
        Intensity in units 0..255 (float or uint8).
    scale : float, optional
        LSD's overall working scale relative to the photo; when None, LSD's own 0.8 on the
        photo reduced by :func:`auto_factor`, halved while that reduction loses edges (see
        the module's notes).
    density_th : float, optional
        LSD's minimal density of aligned region points in the rectangle.
    executor : concurrent.futures.Executor, optional
        Where the first check of the reduction runs while LSD works on the whole photo
        (OpenCV releases the GIL: two cores do both at once); in this thread when None.

    Returns
    -------
    segments : Segments
        In photo pixel coordinates.
    factor : int
        The integer reduction used; one of its pixels is ``factor`` photo pixels.
    """
    h, w = gray.shape
    if scale is None:
        factor, inner = auto_factor(w, h), 0.8
        first = (executor.submit(_fine_edge, gray, factor, density_th)
                 if executor is not None and factor > 1 else None)
        lines, widths, nfa = _lsd(reduce(gray, factor), inner, density_th)
        fine = first.result() if first is not None else None
        while factor > 1 and _loses_edges(gray, factor, lines, density_th, fine=fine):
            factor //= 2
            fine = None
            lines, widths, nfa = _lsd(reduce(gray, factor), inner, density_th)
    else:
        if not 0 < scale <= 1:
            raise ValueError(f"the LSD scale should be in (0, 1], got {scale}")
        factor = max(1, int(np.floor(0.8 / scale)))
        inner = min(1.0, scale * factor)
        lines, widths, nfa = _lsd(reduce(gray, factor), inner, density_th)
    if lines is None or len(lines) == 0:
        z = np.zeros((0, 2))
        return Segments(z, z.copy(), np.zeros(0), np.zeros(0)), factor
    lines = lines.reshape(-1, 4).astype(np.float64)
    # LSD's coordinates put the centre of the reduced top-left pixel at (0, 0)
    lines = lines * factor + 0.5 * (factor - 1)
    widths = np.ones(len(lines)) if widths is None else widths.reshape(-1).astype(np.float64)
    nfa = np.zeros(len(lines)) if nfa is None else nfa.reshape(-1).astype(np.float64)
    return Segments(lines[:, :2], lines[:, 2:], widths * factor, nfa), factor
