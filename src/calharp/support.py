"""Line-support regions from OpenCV's LSD, and the assignment of edge points to them.

OpenCV's ``createLineSegmentDetector`` (Apache-2.0) validates line segments a contrario but gives no
region map, so each segment's support region is rebuilt: its rectangle (widened by a margin), and in
it the edge points whose gradient agrees with the segment's orientation within the LSD angle
tolerance. LSD orients each segment so that ``cross(direction, gradient) < 0`` (y down), so the two
edges of a dark string are segments of opposite direction.

Rectangles are painted into four orientation maps (one per quadrant of the segment's oriented
direction, a segment near a quadrant border going into both), at half resolution on large photos.
Two segments of opposite direction, such as the two sides of a thin string, never share a map, so
overlapping rectangles of the two edges of a string do not hide each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["Segments", "detect_segments", "assign_points", "auto_lsd_scale"]

ANGLE_TOL_DEG = 22.5


@dataclass(frozen=True)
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


def auto_lsd_scale(width: int, height: int) -> float:
    """LSD working scale: 0.5 up to 4 Mpx, then smaller as 1/sqrt(pixels), never below 0.35.

    LSD only validates the line support here, while the edge points come from the full
    resolution. At half scale a thin string's two edges give LSD clean, well separated gradients
    (on a real harp photo 94% of the string-edge points are supported at scale 0.5, 83% at
    LSD's default 0.8), and big photos stay fast.
    """
    npix = max(width * height, 1)
    return float(np.clip(0.5 * np.sqrt(4e6 / npix), 0.35, 0.5))


def detect_segments(
    gray: np.ndarray, *, scale: float | None = None, density_th: float = 0.7
) -> Segments:
    """Detect line segments with OpenCV's LSD.

    Parameters
    ----------
    gray : ndarray of shape (M, N)
        Intensity in units 0..255 (float or uint8); converted to uint8 for LSD, which only
        accepts 8-bit input.
    scale : float, optional
        LSD's Gaussian sub-sampling scale; :func:`auto_lsd_scale` when None.
    density_th : float, optional
        LSD's minimal density of aligned region points in the rectangle.

    Returns
    -------
    Segments
    """
    h, w = gray.shape
    if scale is None:
        scale = auto_lsd_scale(w, h)
    img8 = gray if gray.dtype == np.uint8 else np.clip(gray + 0.5, 0, 255).astype(np.uint8)
    lsd = cv2.createLineSegmentDetector(
        cv2.LSD_REFINE_STD, scale, 0.6, 2.0, ANGLE_TOL_DEG, 0.0, density_th, 1024
    )
    lines, widths, _prec, nfa = lsd.detect(img8)
    if lines is None or len(lines) == 0:
        z = np.zeros((0, 2))
        return Segments(z, z.copy(), np.zeros(0), np.zeros(0))
    lines = lines.reshape(-1, 4).astype(np.float64)
    widths = np.ones(len(lines)) if widths is None else widths.reshape(-1).astype(np.float64)
    nfa = np.zeros(len(lines)) if nfa is None else nfa.reshape(-1).astype(np.float64)
    return Segments(lines[:, :2], lines[:, 2:], widths, nfa)


def _quadrants(angle: np.ndarray) -> list[np.ndarray]:
    """For each quadrant q (angles [q*90, q*90 + 90) degrees), which angles belong to it.

    An angle within the tolerance of a quadrant's border belongs to both neighbours.
    """
    a = np.mod(angle, 360.0)
    out = []
    for q in range(4):
        lo, hi = q * 90.0 - ANGLE_TOL_DEG, q * 90.0 + 90.0 + ANGLE_TOL_DEG
        out.append(((a >= lo) & (a < hi)) | ((a - 360 >= lo) & (a - 360 < hi))
                   | ((a + 360 >= lo) & (a + 360 < hi)))
    return out


def assign_points(
    segments: Segments,
    xy: np.ndarray,
    grad: np.ndarray,
    shape: tuple[int, int],
    *,
    margin_px: float = 1.5,
    min_length_px: float = 0.0,
) -> np.ndarray:
    """Assign edge points to the support region of an LSD segment.

    Parameters
    ----------
    segments : Segments
    xy : ndarray of shape (N, 2)
        Sub-pixel edge points.
    grad : ndarray of shape (N, 2)
        Image gradient at each point.
    shape : (height, width)
        Size of the plane the points live on.
    margin_px : float, optional
        Widening of each rectangle on every side.
    min_length_px : float, optional
        Segments shorter than this support nothing.

    Returns
    -------
    ndarray of shape (N,), int64
        Index of the segment supporting each point, or -1.
    """
    n = len(xy)
    out = np.full(n, -1, dtype=np.int64)
    if n == 0 or len(segments) == 0:
        return out
    h, w = shape
    f = 2 if h * w > 4_000_000 else 1
    hs, ws = (h + f - 1) // f, (w + f - 1) // f
    d = segments.direction
    seg_angle = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    nrm = np.column_stack([-d[:, 1], d[:, 0]])
    keep = segments.length >= min_length_px
    order = np.argsort(segments.length)  # longer segments painted last win overlaps
    # a point's oriented direction, as LSD orients its segments: cross(d, g) < 0 (y down)
    pd = np.column_stack([-grad[:, 1], grad[:, 0]])
    p_angle = np.degrees(np.arctan2(pd[:, 1], pd[:, 0]))
    seg_q = _quadrants(seg_angle)
    pt_q = np.floor(np.mod(p_angle, 360.0) / 90.0).astype(np.int64) % 4
    cols = np.clip(np.rint(xy[:, 0] / f).astype(np.int64), 0, ws - 1)
    rows = np.clip(np.rint(xy[:, 1] / f).astype(np.int64), 0, hs - 1)
    cos_tol = np.cos(np.radians(ANGLE_TOL_DEG))
    for q in range(4):
        sel = np.nonzero(pt_q == q)[0]
        if len(sel) == 0:
            continue
        label = np.zeros((hs, ws), dtype=np.int32)
        for k in order:
            if not (seg_q[q][k] and keep[k]):
                continue
            half_w = 0.5 * segments.width[k] + margin_px
            a, b = segments.p0[k] - margin_px * d[k], segments.p1[k] + margin_px * d[k]
            off = half_w * nrm[k]
            poly = np.array([a - off, b - off, b + off, a + off]) / f
            cv2.fillConvexPoly(label, np.rint(poly * 16).astype(np.int32), int(k) + 1,
                               lineType=cv2.LINE_8, shift=4)
        lab = label[rows[sel], cols[sel]].astype(np.int64) - 1
        ok = lab >= 0
        s = lab[ok]
        agree = np.einsum("ij,ij->i", pd[sel[ok]], d[s]) >= cos_tol * np.hypot(*pd[sel[ok]].T)
        idx = sel[ok][agree]
        out[idx] = s[agree]
    return out
