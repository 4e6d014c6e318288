"""Sub-pixel edge points (Canny/Devernay) and their chains.

Step 1 of the harp pipeline: blur the photo with a Gaussian, take the gradient by central
differences, keep the pixels whose gradient norm is a local maximum along the gradient
(non-maximum suppression), and place each edge point at the vertex of the parabola through three
gradient norms.  Points are then chained to their neighbours along the edge, and hysteresis
thresholds are applied to whole chains.

Two variants of the sub-pixel step are implemented (see :func:`devernay`):

``"ipol"``
    Grompone von Gioi & Randall (IPOL 2017): compare and fit horizontally when ``|gx| >= |gy|``,
    vertically otherwise.  The default: it is the more accurate of the two on harp-like edges
    (``docs/devernay.md`` has the measurements).
``"seed"``
    The 2011 harp note (its Fig. 5): norms one step along and against the gradient direction,
    interpolated linearly between two of the 8 neighbours, and the offset applied along the
    gradient direction.

Coordinates: (0, 0) is the centre of the top-left pixel, x to the right (column), y down (row).
Written from the papers (F. Devernay, INRIA RR-2724, 1995; R. Grompone von Gioi and G. Randall,
IPOL 2017, doi:10.5201/ipol.2017.216; Z. Tang et al., 2011 harp note) and ``METHOD.md``; no code
of their implementations (all GPL/AGPL) was used.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from ._record import record
from ._stats import median

__all__ = ["BandPoints", "EdgePoints", "band_points", "chains", "devernay", "edge_blur_px",
           "noise_gradient_sigma"]

VARIANTS = ("ipol", "seed")
VERTICES = ("gaussian", "parabola")

#: Automatic thresholds, in units of the estimated standard deviation of one gradient component
#: due to noise (see :func:`noise_gradient_sigma`).
HIGH_NOISE_FACTOR = 6.0
LOW_NOISE_FACTOR = 3.0

#: Lower bound of the estimated noise of a gradient component, intensity units per pixel (images
#: are in 0..255 units).  Only matters on (nearly) noise-free images.
MIN_NOISE_GRADIENT = 0.01

# The noise probe: the mixed fourth difference d2/dx2 d2/dy2 (Immerkaer's mask), which vanishes on
# flat areas, on linear shading and on vertical and horizontal edges.
_PROBE = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]], dtype=np.float32)

# Half-size of the chaining neighbourhood: 5x5 pixels.
_CHAIN_RADIUS = 2
_DIFF_X = np.array([[-0.5, 0.0, 0.5]], dtype=np.float32)
_DIFF_Y = _DIFF_X.T.copy()
# Pixels this close to the image border never produce points: their 3x3 norms are not all valid.
_BORDER = 2


@record(frozen=True, eq=False)
class EdgePoints:
    """Sub-pixel edge points and the links that chain them.

    Attributes
    ----------
    xy : ndarray of shape (N, 2), float64
        Sub-pixel edge positions (x, y), pixel-centre convention.
    pixel : ndarray of shape (N, 2), int32
        (col, row) of the pixel that produced each point.
    grad : ndarray of shape (N, 2), float64
        Gradient (gx, gy) of the blurred image at that pixel, by central differences divided by 2
        (intensity units per pixel).  It points from dark to bright.
    strength : ndarray of shape (N,), float64
        Gradient norm at that pixel.
    next, prev : ndarray of shape (N,), int64
        Index of the next / previous point along its chain, -1 if none.  Links are mutual
        (``prev[next[i]] == i``).  Walking along ``next``, the dark side is on the right (the
        direction of travel is the gradient rotated by +90 degrees in image coordinates, y down).
    """

    xy: np.ndarray
    pixel: np.ndarray
    grad: np.ndarray
    strength: np.ndarray
    next: np.ndarray
    prev: np.ndarray

    def __len__(self) -> int:
        return int(self.strength.shape[0])


def devernay(
    image: np.ndarray,
    *,
    sigma: float = 1.0,
    low: float | None = None,
    high: float | None = None,
    variant: str = "ipol",
    vertex: str = "gaussian",
    mask: np.ndarray | None = None,
) -> EdgePoints:
    """Detect sub-pixel edge points with Devernay's method, chain them, apply hysteresis.

    Parameters
    ----------
    image : ndarray of shape (M, N)
        Grey image, float32 or float64 (integer types are converted), in intensity units 0..255
        whatever the original bit depth (scale 16-bit data by 255/65535, as floats).
    sigma : float, optional
        Standard deviation of the Gaussian pre-filter, pixels.  0 means no blur.
    low, high : float, optional
        Hysteresis thresholds on the gradient norm (intensity units per pixel): a point is kept
        when its norm exceeds `low` and its chain holds at least one point of norm >= `high`.
        When None, ``LOW_NOISE_FACTOR`` (3) and ``HIGH_NOISE_FACTOR`` (6) times the standard
        deviation of a gradient component due to noise, estimated by
        :func:`noise_gradient_sigma` (for Gaussian noise 1 % of the pixels exceed `low` and
        1.5e-8 exceed `high`).  If only one is given, the other keeps the ratio 2.
    variant : {"ipol", "seed"}, optional
        Sub-pixel method.  ``"ipol"`` (default; Grompone von Gioi & Randall 2017) compares and
        fits the gradient norm along x only when ``|gx| >= |gy|``, else along y only.
        ``"seed"`` (the 2011 harp note, Fig. 5) interpolates the norms along the gradient
        direction between two of the 8 neighbours and moves the point along the gradient.
        ``"ipol"`` is the default because it is the more accurate: both are unbiased on straight
        edges, but the spread of ``"ipol"`` does not grow with the edge angle (0.017-0.021 px at
        SNR 100), while ``"seed"`` oscillates on oblique edges, 2-3 times more at 30-45 degrees
        (0.040-0.048 px at SNR 100; ``docs/devernay.md``).
    vertex : {"gaussian", "parabola"}, optional
        How the offset is found from the three gradient norms a, b, c. ``"parabola"``
        (Devernay's) takes the vertex of the parabola through them, 0.5 (a - c) / (a - 2b + c):
        on a blurred step its error depends on where the edge falls in the pixel, up to
        +-0.019 px for a blur of 1 px (+-0.024 px at 0.7), a "pixel-locking" bias that
        smoothing along a line cannot remove where a curved edge's sub-pixel phase drifts
        slowly (near-vertical or near-horizontal strings under distortion). ``"gaussian"``
        (default) fits the parabola to the logarithms of the norms, which is exact for the
        Gaussian gradient profile of a blurred step: the bias falls to +-0.0002 px at blur 1
        (+-0.0009 px at 0.7) with the same noise (``docs/devernay.md``).
    mask : ndarray of bool of shape (M, N), optional
        Only pixels where True may produce points.  The automatic thresholds are still
        estimated on the whole image.

    Returns
    -------
    EdgePoints
        Points in raster order of their pixels, with their chain links.

    Raises
    ------
    ValueError
        On a non-2-D or non-real image, non-finite values, a negative `sigma`, ``low > high``,
        an unknown `variant` or a mask of the wrong shape.

    See Also
    --------
    chains : the ordered index arrays of the chains.
    noise_gradient_sigma : the noise estimate behind the automatic thresholds.

    Notes
    -----
    Full-image work is done in float32, the sub-pixel work on the local maxima (``"ipol"``) or
    on the pixels above `low` (``"seed"``) only, in float64.

    1. Blur with ``cv2.GaussianBlur`` (kernel truncated at 4 sigma, mirrored borders).
    2. Gradient ``g = (I[x+1] - I[x-1]) / 2`` along x and y, norm ``|g|``.
    3. Candidates: pixels with ``|g| > low``, at least 2 pixels from the border, inside `mask`.
    4. Non-maximum suppression: with the norms ``a`` behind, ``b`` at and ``c`` ahead of the
       pixel, keep it when ``a < b >= c`` (strict on one side so that a plateau of two equal
       values gives one point).  ``"ipol"``: behind/ahead are the left/right (or up/down)
       neighbours.  ``"seed"``: they are where the line through the pixel along the gradient
       crosses the ring of the 8 neighbours, interpolated linearly between the two neighbours
       on either side; the distance ``d`` to them is ``1 / max(|ux|, |uy|)`` with ``u`` the
       unit gradient.
    5. Offset ``0.5 (a - c) / (a - 2b + c)``, in [-0.5, 0.5], applied along x or y
       (``"ipol"``) or, times ``d``, along ``u`` (``"seed"``).
    6. Chaining: each point links to the closest point of its 5x5 neighbourhood that lies ahead
       along the edge (the gradient rotated by +90 degrees, seen from both points) with a
       gradient less than 90 degrees away; a link is kept only if it is also the closest
       backward choice of the other point, so links are mutual and chains keep one polarity.
    7. Hysteresis: chains without a point of norm >= `high` are dropped.

    References
    ----------
    .. [1] F. Devernay, "A non-maxima suppression method for edge detection with sub-pixel
           accuracy", INRIA RR-2724, 1995.
    .. [2] R. Grompone von Gioi, G. Randall, "A Sub-Pixel Edge Detector: an Implementation of
           the Canny/Devernay Algorithm", Image Processing On Line, 2017,
           doi:10.5201/ipol.2017.216.
    .. [3] Z. Tang, R. Grompone von Gioi, P. Monasse, J.-M. Morel, "Lens distortion correction
           with a calibration harp", ICIP 2011.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.arange(40.0)
    >>> image = np.tile(np.where(x < 20, 50.0, 150.0), (30, 1))
    >>> edges = devernay(image, low=1.0, high=5.0)
    >>> bool(np.allclose(edges.xy[:, 0], 19.5, atol=1e-6))
    True
    >>> len(chains(edges))
    1
    """
    img = _check_image(image)
    sigma = _check_sigma(sigma)
    variant = _check_variant(variant)
    if vertex not in VERTICES:
        raise ValueError(f"vertex should be one of {VERTICES}, got {vertex!r}")
    if mask is not None:
        mask = _check_mask(mask, img.shape)

    blurred = _blur(img, sigma)
    gx, gy, mag = _gradient(blurred)
    low, high = _thresholds(blurred, sigma, low, high)

    if variant == "ipol":
        lin, xy = _subpixel_ipol(_peaks_ipol(gx, gy, mag, low, mask), gx, gy, mag, vertex)
    else:
        lin, xy = _subpixel_seed(_candidates(mag, low, mask), gx, gy, mag, vertex)

    px, py = xy
    gpx = gx.ravel()[lin].astype(np.float64)
    gpy = gy.ravel()[lin].astype(np.float64)
    strength = mag.ravel()[lin].astype(np.float64)
    nxt, prv = _link(px, py, gpx, gpy, lin, img.shape)

    keep = _hysteresis(nxt, strength, high)
    if not keep.all():
        nxt, prv = _renumber(nxt, keep), _renumber(prv, keep)
        lin, px, py, gpx, gpy, strength = (a[keep] for a in (lin, px, py, gpx, gpy, strength))
    row, col = np.divmod(lin, img.shape[1])
    return EdgePoints(
        xy=np.stack([px, py], axis=1),
        pixel=np.stack([col, row], axis=1).astype(np.int32),
        grad=np.stack([gpx, gpy], axis=1),
        strength=strength,
        next=nxt,
        prev=prv,
    )


@record(frozen=True, eq=False)
class BandPoints:
    """Sub-pixel edge points found inside a mask, without chains.

    Attributes
    ----------
    xy : ndarray of shape (N, 2), float64
        Sub-pixel positions (x, y), pixel-centre convention, in the photo.
    grad : ndarray of shape (N, 2), float64
        Gradient (gx, gy) of the blurred photo at the point's pixel (see :class:`EdgePoints`).
    strength : ndarray of shape (N,), float64
        Gradient norm at that pixel.
    sigma_px : ndarray of shape (N,), float64
        Gaussian sigma of the gradient-norm profile across the edge (photo blur and
        pre-filter together), from the three norms around the peak; NaN where undefined.
    noise : float
        Standard deviation of a gradient component due to noise, estimated on the rectangles
        that were processed (:func:`noise_gradient_sigma`'s method).
    low : float
        The threshold on the gradient norm that was applied.
    n_pixels : int
        Number of photo pixels that went through the blur and gradient (rectangles with
        their margins).
    """

    xy: np.ndarray
    grad: np.ndarray
    strength: np.ndarray
    sigma_px: np.ndarray
    noise: float
    low: float
    n_pixels: int

    def __len__(self) -> int:
        return int(self.strength.shape[0])


def band_points(
    image: np.ndarray,
    mask: np.ndarray,
    *,
    sigma: float = 1.0,
    low: float | None = None,
    variant: str = "ipol",
    vertex: str = "gaussian",
    block: int = 64,
) -> BandPoints:
    """Devernay's sub-pixel edge points, computed only around the pixels of a mask.

    Parameters
    ----------
    image : ndarray of shape (M, N)
        Grey photo in intensity units 0..255.
    mask : ndarray of bool or uint8 of shape (M, N)
        Where points may be produced (the bands around the strings).
    sigma, variant, vertex
        As in :func:`devernay`.
    low : float, optional
        Threshold on the gradient norm; ``LOW_NOISE_FACTOR`` (3) times the noise estimated on
        the processed pixels when None.
    block : int, optional
        Height (width) of the blocks of rows (columns) in which the mask is cut into runs, px.

    Returns
    -------
    BandPoints

    Notes
    -----
    The mask is cut into blocks of `block` rows; in each, the columns that hold a mask pixel
    form runs, and each run, widened by a margin of ``ceil(4 sigma) + 3`` px on every side
    (mirrored at the photo's border; runs closer than two margins merged), is one rectangle cut
    from the photo. A run wider than four blocks (a near-horizontal band) is left to the same
    cut by blocks of columns. The rectangles of each kind are put side by side into one
    mosaic (one wide, one tall) and blur, gradient, non-maximum suppression and the sub-pixel
    step of :func:`devernay` run once on each, with its mask restricted to the rectangles'
    cores, which do not overlap. The margin holds the whole support of the blur, the
    gradient, the 3x3 comparison and the vertex of every core pixel, so each point is the one
    :func:`devernay` would give on the whole photo, at a cost that grows with the area of the
    bands (about twice it for a band 40 px wide) instead of the photo's. No chaining, no
    hysteresis: the points are traced along their string by :mod:`calharp.trace`.
    """
    # the rectangles are cut from the photo as it is, and only they are checked for finite
    # values (they are all that is read)
    img = np.asarray(image)
    if img.ndim != 2 or min(img.shape) < 2 * _BORDER + 2 or not (
            np.issubdtype(img.dtype, np.integer) or np.issubdtype(img.dtype, np.floating)):
        _check_image(img)
    sigma = _check_sigma(sigma)
    variant = _check_variant(variant)
    if vertex not in VERTICES:
        raise ValueError(f"vertex should be one of {VERTICES}, got {vertex!r}")
    m8 = np.asarray(mask)
    if m8.shape != img.shape:
        raise ValueError(f"mask should have the image's shape {img.shape}, got {m8.shape}")
    block = int(block)
    if block < 1:
        raise ValueError(f"block should be a positive number of pixels, got {block}")
    m8 = (m8 != 0).view(np.uint8)
    mg = int(np.ceil(4.0 * sigma)) + _BORDER + 1
    h, w = m8.shape
    rb, ra, rz = _block_runs(m8, block, mg)
    is_wide = (rz - ra) - 2 * mg > 4 * block
    cb = ca = cz = np.zeros(0, dtype=np.int64)
    left = None
    if is_wide.any():
        lw = np.zeros((-(-h // block), w + 2 * mg), dtype=np.uint8)
        for r, s, t in zip(rb[is_wide], ra[is_wide], rz[is_wide], strict=True):
            lw[r, s:t] = 1
        lw = np.repeat(lw[:, mg:mg + w], block, axis=0)[:h]
        left = cv2.bitwise_and(lw, m8)
        cb, ca, cz = _block_runs(np.ascontiguousarray(left.T), block, mg)
        rb, ra, rz = rb[~is_wide], ra[~is_wide], rz[~is_wide]
    parts = []
    for m, (blk, a, z), tall in ((m8, (rb, ra, rz), False), (left, (cb, ca, cz), True)):
        if m is not None and len(blk):
            parts.append(_cut(img, m, blk, a, z, block, mg, tall=tall))
    empty = np.zeros((0, 2))
    if not parts:
        return BandPoints(empty, empty.copy(), np.zeros(0), np.zeros(0), MIN_NOISE_GRADIENT,
                          0.0, 0)
    if not all(np.isfinite(p.mosaic).all() for p in parts):
        raise ValueError("image should hold finite values only (no NaN or inf)")
    blurred = [_blur(p.mosaic, sigma) for p in parts]
    noise = _noise_from_samples(np.concatenate([_noise_sample(b) for b in blurred]), sigma)
    low = LOW_NOISE_FACTOR * noise if low is None else float(low)
    xs, gs, ss, ws = [], [], [], []
    # the gradient and the suppression only on the cores' rows (columns) and the 2 on each
    # side that they read: the rest of the margin only fed the blur
    lo_, hi_ = mg - _BORDER, mg + block + _BORDER
    for p, bl in zip(parts, blurred, strict=True):
        cut = np.s_[:, lo_:hi_] if p.tall else np.s_[lo_:hi_, :]
        r0, c0 = (0, lo_) if p.tall else (lo_, 0)
        gx, gy, mag = _gradient(bl[cut])
        core = p.core[cut] > 0
        if variant == "ipol":
            lin, (px, py), width = _subpixel_ipol(_peaks_ipol(gx, gy, mag, low, core), gx, gy,
                                                  mag, vertex, with_width=True)
            grad = np.stack([gx.ravel()[lin], gy.ravel()[lin]], axis=1).astype(np.float64)
        else:
            lin, (px, py) = _subpixel_seed(_candidates(mag, low, core), gx, gy, mag, vertex)
            grad = np.stack([gx.ravel()[lin], gy.ravel()[lin]], axis=1).astype(np.float64)
            width = _profile_sigma(lin, grad, mag)
        gs.append(grad)
        ss.append(mag.ravel()[lin].astype(np.float64))
        ws.append(width)
        row, col = np.divmod(lin, mag.shape[1])
        xs.append(np.stack([p.x_of(row + r0, col + c0) + (px - col),
                            p.y_of(row + r0, col + c0) + (py - row)], axis=1))
    return BandPoints(np.concatenate(xs), np.concatenate(gs), np.concatenate(ss),
                      np.concatenate(ws), float(noise), float(low),
                      int(sum(p.mosaic.size for p in parts)))


@record(frozen=True, eq=False)
class _Mosaic:
    """Rectangles of a photo side by side (``tall``: one above the other), with their offsets.

    The pixel (row, col) of the mosaic is the photo's (``row + oy[k]``, ``col + ox[k]``), k
    being ``rect[col]`` (``rect[row]`` when ``tall``).
    """

    mosaic: np.ndarray
    core: np.ndarray
    rect: np.ndarray
    ox: np.ndarray
    oy: np.ndarray
    tall: bool

    def x_of(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        return col + self.ox[self.rect[row if self.tall else col]]

    def y_of(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        return row + self.oy[self.rect[row if self.tall else col]]


def _block_runs(m8: np.ndarray, block: int, mg: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs of the mask's columns in blocks of ``block`` rows, each widened by ``mg``.

    Returns (block, start, stop), start and stop in columns of the mask padded by ``mg`` on
    each side; runs closer than ``2 mg`` are merged.
    """
    h, w = m8.shape
    nb, full = -(-h // block), h // block
    occ = np.zeros((nb, w + 2 * mg), dtype=np.uint8)
    occ[:full, mg:mg + w] = m8[:full * block].reshape(full, block, w).max(axis=1)
    if nb > full:
        occ[full, mg:mg + w] = m8[full * block:].max(axis=0)
    occ = cv2.dilate(occ, np.ones((1, 2 * mg + 1), np.uint8))
    pad = np.zeros((nb, w + 2 * mg + 2), dtype=np.int8)
    pad[:, 1:-1] = occ != 0
    d = np.diff(pad, axis=1)
    row, start = np.nonzero(d == 1)
    _, stop = np.nonzero(d == -1)
    return row.astype(np.int64), start.astype(np.int64), stop.astype(np.int64)


def _cut(img: np.ndarray, m8: np.ndarray, blk: np.ndarray, a: np.ndarray, z: np.ndarray,
         block: int, mg: int, *, tall: bool) -> _Mosaic:
    """The mosaic of the runs (``blk``, [a, z)) of :func:`_block_runs` of the mask ``m8``
    (of its transpose when ``tall``), cut from the photo, mirrored past its border."""
    h, w = img.shape
    side = block + 2 * mg
    length = z - a
    start = np.concatenate([[0], np.cumsum(length)[:-1]]).astype(np.int64)
    total = int(length.sum())
    shape = (total, side) if tall else (side, total)
    # each rectangle assigned into place (joining 600 pieces with one concatenate along the
    # mosaic's long axis costs twice as much)
    mosaic = np.empty(shape, dtype=np.float32)
    core = np.empty(shape, dtype=np.uint8)
    for bk, ak, n, s in zip(blk.tolist(), a.tolist(), length.tolist(), start.tolist(),
                            strict=True):
        o = bk * block - mg
        # photo rows and columns of the rectangle
        r0, c0, hh, ww = (ak - mg, o, n, side) if tall else (o, ak - mg, side, n)
        dst = np.s_[s:s + n, :] if tall else np.s_[:, s:s + n]
        if r0 >= 0 and c0 >= 0 and r0 + hh <= h and c0 + ww <= w:
            mosaic[dst] = img[r0:r0 + hh, c0:c0 + ww]
            core[dst] = m8[r0:r0 + hh, c0:c0 + ww]
        else:
            # past the photo's border: its part inside, mirrored (the mask: zeros) outside
            top, left = max(0, -r0), max(0, -c0)
            bottom, right = max(0, r0 + hh - h), max(0, c0 + ww - w)
            ri, ci = slice(r0 + top, r0 + hh - bottom), slice(c0 + left, c0 + ww - right)
            if top < h and bottom < h and left < w and right < w:
                mosaic[dst] = cv2.copyMakeBorder(np.ascontiguousarray(img[ri, ci]), top,
                                                 bottom, left, right, cv2.BORDER_REFLECT_101)
            else:   # a border wider than the photo: mirrored more than once
                rr, cc = np.arange(r0, r0 + hh), np.arange(c0, c0 + ww)
                mosaic[dst] = img[np.ix_(_reflect101(rr, h), _reflect101(cc, w))]
            core[dst] = cv2.copyMakeBorder(np.ascontiguousarray(m8[ri, ci]), top, bottom,
                                           left, right, cv2.BORDER_CONSTANT, value=0)
    # only the block's own rows (columns) produce points: the rectangles' cores are disjoint
    if tall:
        core[:, :mg] = 0
        core[:, mg + block:] = 0
        ox, oy = blk * block - mg, a - start - mg
    else:
        core[:mg] = 0
        core[mg + block:] = 0
        ox, oy = a - start - mg, blk * block - mg
    rect = np.repeat(np.arange(len(blk)), length)
    return _Mosaic(mosaic, core, rect, ox, oy, tall)


def _reflect101(i: np.ndarray, n: int) -> np.ndarray:
    """Indices mirrored into [0, n) without repeating the border (OpenCV's REFLECT_101)."""
    if n == 1:
        return np.zeros_like(i)
    period = 2 * (n - 1)
    i = np.mod(i, period)
    return np.where(i >= n, period - i, i)


def _profile_sigma(lin: np.ndarray, grad: np.ndarray, mag: np.ndarray) -> np.ndarray:
    """Gaussian sigma of the gradient-norm profile across the edge at each point, px.

    The norm of a blurred step falls as a Gaussian across the edge; along x (or y, whichever
    is closer to the gradient) the second difference of its logarithm at the peak is
    ``-cos(phi)**2 / sigma**2``, phi being the gradient's angle to that axis. NaN where the
    three norms are not log-concave (noise).
    """
    horiz = np.abs(grad[:, 0]) >= np.abs(grad[:, 1])
    la, lb, lc = _logs(*_norms_across(lin, horiz, mag))
    return _width(la - 2.0 * lb + lc, grad[:, 0], grad[:, 1], horiz)


def _norms_across(lin: np.ndarray, horiz: np.ndarray, mag: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The gradient norms before, at and after each point `lin`, along x where `horiz`, else
    along y (float64)."""
    m = mag.ravel()
    step = np.where(horiz, 1, mag.shape[1])
    return tuple(m[lin + k].astype(np.float64) for k in (-step, 0, step))


def _logs(a: np.ndarray, b: np.ndarray, c: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return tuple(np.log(np.maximum(v, 1e-12)) for v in (a, b, c))


def _width(curv: np.ndarray, g_x: np.ndarray, g_y: np.ndarray, horiz: np.ndarray
           ) -> np.ndarray:
    """:func:`_profile_sigma` from the second difference of the logarithms, ``curv``."""
    cos2 = np.where(horiz, g_x, g_y) ** 2 / np.maximum(g_x * g_x + g_y * g_y, 1e-24)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(curv < 0, np.sqrt(cos2 / -curv), np.nan)


def chains(edges: EdgePoints, *, min_points: int = 2) -> list[np.ndarray]:
    """Ordered index arrays of the chains of `edges`.

    Parameters
    ----------
    edges : EdgePoints
        Points and links, as returned by :func:`devernay`.
    min_points : int, optional
        Chains with fewer points are left out.

    Returns
    -------
    list of ndarray of int64
        One array per chain, the indices of its points in order along ``next``.  A closed chain
        starts at its smallest index and does not repeat it at the end.  Chains are sorted by
        decreasing length, ties by smallest index.
    """
    n = len(edges)
    if n == 0:
        return []
    labels = _components(edges.next)
    count = int(labels.max()) + 1
    smallest = np.full(count, n, dtype=np.int64)
    np.minimum.at(smallest, labels, np.arange(n, dtype=np.int64))
    # Cut each closed chain just before its smallest index so that every chain is a path.  A
    # chain is closed when none of its points lacks a predecessor (an open chain whose smallest
    # index lies inside it must not be cut there).
    has_head = np.zeros(count, dtype=bool)
    has_head[labels[edges.prev < 0]] = True
    succ = edges.next.copy()
    closed = smallest[~has_head]
    succ[edges.prev[closed]] = -1
    rank = _distance_to_end(succ)

    order = np.lexsort((-rank, labels))
    sizes = np.bincount(labels, minlength=count)
    pieces = np.split(order, np.cumsum(sizes)[:-1])
    keep = np.flatnonzero(sizes >= min_points)
    keep = keep[np.lexsort((smallest[keep], -sizes[keep]))]
    return [pieces[k] for k in keep]


def noise_gradient_sigma(image: np.ndarray, sigma: float = 1.0) -> float:
    """Robust estimate of the noise in the gradient that :func:`devernay` computes.

    Parameters
    ----------
    image : ndarray of shape (M, N)
        Grey image in intensity units.
    sigma : float, optional
        Standard deviation of the Gaussian pre-filter, pixels.

    Returns
    -------
    float
        Standard deviation of one gradient component (gx or gy, intensity units per pixel) due
        to noise, at least ``MIN_NOISE_GRADIENT``.

    Notes
    -----
    The blurred image is filtered with Immerkaer's mask ``[[1, -2, 1], [-2, 4, -2], [1, -2, 1]]``
    (a mixed fourth difference).  It vanishes on flat areas, on smooth shading and on vertical or
    horizontal edges, and responds only weakly to oblique edges once blurred, so the median of
    its absolute value over the image measures the noise even on a dense harp.  Responses 100
    times below the floor's equivalent are left out first, so that clipped or blank areas (which
    are exactly flat) do not pull the estimate to zero.  The robust standard deviation (median
    of absolute value / 0.6745) is converted to the standard deviation of a gradient component
    with the ratio of the two filters' gains on white noise.  Correlated noise (demosaicing,
    JPEG) has less power at the probe's frequencies than at the gradient's, so the estimate errs
    on the low side there.  Every 4th row and column of the response is used.
    """
    img = _check_image(image)
    sigma = _check_sigma(sigma)
    return _noise_from_blurred(_blur(img, sigma), sigma)


def edge_blur_px(profile_sigma: np.ndarray, sigma: float, *, min_points: int = 20
                 ) -> float | None:
    """The edges' own blur (Gaussian sigma, px): the median profile sigma of edge points
    (`BandPoints.sigma_px`), less the pre-filter `sigma` in quadrature.

    Parameters
    ----------
    profile_sigma : ndarray of float
        The profile sigma of each edge point (NaN where it was not measured).
    sigma : float
        The pre-filter's Gaussian sigma, px, which every measured profile includes.
    min_points : int
        None with fewer finite values than this.

    Returns
    -------
    float or None
        ``sqrt(max(median^2 - sigma^2, 0))``: 0 for edges no wider than the pre-filter.
    """
    st = np.asarray(profile_sigma)
    st = st[np.isfinite(st)]
    if len(st) < min_points:
        return None
    return float(np.sqrt(max(float(median(st)) ** 2 - sigma**2, 0.0)))


def _noise_from_blurred(blurred: np.ndarray, sigma: float) -> float:
    return _noise_from_samples(_noise_sample(blurred), sigma)


def _noise_sample(blurred: np.ndarray) -> np.ndarray:
    """The noise probe on every 4th row and column: separable second differences, y then x."""
    rows = blurred[1:-3:4] - 2.0 * blurred[2:-2:4] + blurred[3:-1:4]
    return np.abs(rows[:, 1:-3:4] - 2.0 * rows[:, 2:-2:4] + rows[:, 3:-1:4]).ravel()


def _noise_from_samples(sample: np.ndarray, sigma: float) -> float:
    probe_gain, grad_gain = _noise_gains(sigma)
    sample = sample[sample > 0.01 * MIN_NOISE_GRADIENT * probe_gain / grad_gain]
    if sample.size == 0:
        return MIN_NOISE_GRADIENT
    noise = float(median(sample)) / 0.6745
    return max(noise * grad_gain / probe_gain, MIN_NOISE_GRADIENT)


@functools.lru_cache(maxsize=16)
def _noise_gains(sigma: float) -> tuple[float, float]:
    """Root sums of squared weights of the blurred probe and of the blurred gx filter."""
    half = int(np.ceil(4.0 * sigma)) + 3
    delta = np.zeros((2 * half + 1, 2 * half + 1), dtype=np.float32)
    delta[half, half] = 1.0
    blurred = _blur(delta, sigma)
    probe = cv2.filter2D(blurred, cv2.CV_32F, _PROBE, borderType=cv2.BORDER_CONSTANT)
    gx = cv2.filter2D(blurred, cv2.CV_32F, _DIFF_X, borderType=cv2.BORDER_CONSTANT)
    probe_gain = float(np.linalg.norm(probe.astype(np.float64)))
    grad_gain = float(np.linalg.norm(gx.astype(np.float64)))
    return probe_gain, grad_gain


# --- input checks -------------------------------------------------------------------------------


def _check_image(image: np.ndarray) -> np.ndarray:
    arr = np.asarray(image)
    if arr.ndim != 2:
        raise ValueError(
            f"image should be a 2-D grey array of shape (rows, cols), got shape {arr.shape}"
        )
    if arr.dtype == bool or not (
        np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)
    ):
        raise ValueError(f"image should hold real numbers, got dtype {arr.dtype}")
    # 6, not 5: OpenCV would take the 1x1 inner part of a 5x5 image for a scalar.
    if min(arr.shape) < 2 * _BORDER + 2:
        raise ValueError(
            f"image should be at least {2 * _BORDER + 2} pixels on each side, got {arr.shape}"
        )
    img = np.ascontiguousarray(arr, dtype=np.float32)
    if not np.isfinite(img).all():
        raise ValueError("image should hold finite values only (no NaN or inf)")
    return img


def _check_sigma(sigma: float) -> float:
    sigma = float(sigma)
    if not np.isfinite(sigma) or sigma < 0:
        raise ValueError(f"sigma should be a finite number >= 0, got {sigma}")
    return sigma


def _check_variant(variant: str) -> str:
    if variant not in VARIANTS:
        raise ValueError(f"variant should be one of {VARIANTS}, got {variant!r}")
    return variant


def _check_mask(mask: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    m = np.asarray(mask)
    if m.shape != shape:
        raise ValueError(f"mask should have the image's shape {shape}, got {m.shape}")
    return m.astype(bool, copy=False)


def _thresholds(
    blurred: np.ndarray, sigma: float, low: float | None, high: float | None
) -> tuple[float, float]:
    if low is None:
        if high is None:
            s = _noise_from_blurred(blurred, sigma)
            low, high = LOW_NOISE_FACTOR * s, HIGH_NOISE_FACTOR * s
        else:
            low = float(high) * LOW_NOISE_FACTOR / HIGH_NOISE_FACTOR
    elif high is None:
        high = float(low) * HIGH_NOISE_FACTOR / LOW_NOISE_FACTOR
    low, high = float(low), float(high)
    if not (np.isfinite(low) and np.isfinite(high)) or low < 0:
        raise ValueError(f"low and high should be finite and >= 0, got low={low}, high={high}")
    if low > high:
        raise ValueError(f"low should be lower than or equal to high, got low={low} > high={high}")
    return low, high


# --- detection ----------------------------------------------------------------------------------


def _blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur truncated at 4 sigma, mirrored borders; sigma 0 returns the image."""
    if sigma == 0:
        return img
    ksize = 2 * int(np.ceil(4.0 * sigma)) + 1
    return cv2.GaussianBlur(
        img, (ksize, ksize), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT_101
    )


def _gradient(blurred: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Central-difference gradient (halved) and its norm, all float32."""
    # The outer rows/columns only feed pixels that never produce points: the border rule does
    # not matter.
    gx = cv2.filter2D(blurred, cv2.CV_32F, _DIFF_X, borderType=cv2.BORDER_REFLECT_101)
    gy = cv2.filter2D(blurred, cv2.CV_32F, _DIFF_Y, borderType=cv2.BORDER_REFLECT_101)
    return gx, gy, cv2.magnitude(gx, gy, _aligned_empty(gx.shape))


def _aligned_empty(shape: tuple[int, ...], align: int = 64) -> np.ndarray:
    """An uninitialised float32 array whose data starts on an ``align``-byte boundary.

    OpenCV's vector loops handle an output's unaligned head and tail with scalar code, which
    rounds differently (no fused multiply-add): ``cv2.magnitude`` into a fresh array gave a few
    norms one unit in the last place apart from run to run, and with them a few edge points
    (4 of 57000 on a hard photo). Into an aligned array its result is the same every time.
    """
    n = int(np.prod(shape)) * 4
    buf = np.empty(n + align, dtype=np.uint8)
    start = (-buf.ctypes.data) % align
    return buf[start:start + n].view(np.float32).reshape(shape)


def _inner_to_linear(k: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Linear indices in the full image of flat indices `k` into the inner (un-bordered) view."""
    b = _BORDER
    rows, cols = np.divmod(k.astype(np.int64), shape[1] - 2 * b)
    return (rows + b) * shape[1] + (cols + b)


def _candidates(mag: np.ndarray, low: float, mask: np.ndarray | None) -> np.ndarray:
    """Linear indices of the pixels that may produce points, in raster order."""
    b = _BORDER
    inner = mag[b:-b, b:-b] > low
    if mask is not None:
        inner &= mask[b:-b, b:-b]
    return _inner_to_linear(np.flatnonzero(inner), mag.shape)


def _peaks_ipol(
    gx: np.ndarray, gy: np.ndarray, mag: np.ndarray, low: float, mask: np.ndarray | None
) -> np.ndarray:
    """Linear indices of the horizontal/vertical local maxima above `low` (full-image NMS).

    OpenCV's element-wise operations (on views, 0/255 masks) are 2-3 times faster than numpy's
    here, which matters on 8-40 Mpx images.
    """
    b = _BORDER
    centre = mag[b:-b, b:-b]
    # OpenCV takes a scalar for an array operand; its type stubs do not say so
    horiz = cv2.compare(
        cv2.absdiff(gx[b:-b, b:-b], 0.0),  # type: ignore[call-overload]
        cv2.absdiff(gy[b:-b, b:-b], 0.0),  # type: ignore[call-overload]
        cv2.CMP_GE,
    )
    along_x = cv2.bitwise_and(
        cv2.compare(mag[b:-b, b - 1 : -b - 1], centre, cv2.CMP_LT),
        cv2.compare(centre, mag[b:-b, b + 1 : 1 - b], cv2.CMP_GE),
    )
    along_y = cv2.bitwise_and(
        cv2.compare(mag[b - 1 : -b - 1, b:-b], centre, cv2.CMP_LT),
        cv2.compare(centre, mag[b + 1 : 1 - b, b:-b], cv2.CMP_GE),
    )
    peak = cv2.bitwise_or(
        cv2.bitwise_and(horiz, along_x), cv2.bitwise_and(cv2.bitwise_not(horiz), along_y)
    )
    peak = cv2.bitwise_and(peak, cv2.compare(centre, float(low),  # type: ignore[call-overload]
                                             cv2.CMP_GT))
    if mask is not None:
        peak = cv2.bitwise_and(peak, np.ascontiguousarray(mask[b:-b, b:-b]).view(np.uint8))
    return _nonzero_to_linear(peak, mag.shape)


def _nonzero_to_linear(inner: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Linear indices in the full image of the nonzero pixels of a uint8 mask of its inner
    (un-bordered) view, in raster order: :func:`_inner_to_linear` of ``np.flatnonzero(inner)``,
    from OpenCV's ``findNonZero`` (numpy's nonzero of a 0/255 uint8 mask of a few Mpx costs
    seven times more)."""
    p = cv2.findNonZero(inner)
    if p is None:
        return np.zeros(0, dtype=np.int64)
    p = p.reshape(-1, 2).astype(np.int64)
    b = _BORDER
    return (p[:, 1] + b) * shape[1] + (p[:, 0] + b)


def _vertex(a: np.ndarray, b: np.ndarray, c: np.ndarray, kind: str = "gaussian") -> np.ndarray:
    """Abscissa of the vertex of the parabola through (-1, a), (0, b), (1, c); b is a maximum.

    With ``kind="gaussian"`` the parabola goes through the logarithms of the values (the peak
    of the Gaussian through the three points).
    """
    return _parabola(*_logs(a, b, c)) if kind == "gaussian" else _parabola(a, b, c)


def _parabola(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """:func:`_vertex` of the parabola through the values themselves."""
    den = a - 2.0 * b + c
    off = 0.5 * (a - c) / np.where(den < 0, den, -1.0)
    return np.clip(np.where(den < 0, off, 0.0), -0.5, 0.5)


def _subpixel_ipol(
    lin: np.ndarray, gx: np.ndarray, gy: np.ndarray, mag: np.ndarray, vertex: str = "gaussian",
    *, with_width: bool = False,
) -> tuple:
    """Sub-pixel (x, y) of the local maxima `lin`, offset along x or y.

    With `with_width`, also their :func:`_profile_sigma`, from the same three norms (and
    the logarithms that the Gaussian vertex takes anyway).
    """
    g_x = gx.ravel()[lin].astype(np.float64)
    g_y = gy.ravel()[lin].astype(np.float64)
    horiz = np.abs(g_x) >= np.abs(g_y)
    a, b, c = _norms_across(lin, horiz, mag)
    logs = _logs(a, b, c) if vertex == "gaussian" or with_width else None
    off = _parabola(*logs) if logs is not None and vertex == "gaussian" else _vertex(a, b, c,
                                                                                    vertex)
    row, col = np.divmod(lin, mag.shape[1])
    xy = (col + np.where(horiz, off, 0.0), row + np.where(horiz, 0.0, off))
    if not with_width:
        return lin, xy
    assert logs is not None  # computed with_width
    la, lb, lc = logs
    return lin, xy, _width(la - 2.0 * lb + lc, g_x, g_y, horiz)


def _subpixel_seed(
    lin: np.ndarray, gx: np.ndarray, gy: np.ndarray, mag: np.ndarray, vertex: str = "gaussian"
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """The candidates `lin` that are maxima along the gradient, and their sub-pixel (x, y)."""
    width = mag.shape[1]
    m = mag.ravel()
    b = m[lin].astype(np.float64)
    ux = gx.ravel()[lin] / b
    uy = gy.ravel()[lin] / b
    ax, ay = np.abs(ux), np.abs(uy)
    sx = np.sign(ux).astype(np.int64)
    sy = np.sign(uy).astype(np.int64)
    horiz = ax >= ay
    # The line along u crosses the ring of the 8 neighbours between an axis neighbour and a
    # diagonal one, at the fraction t of the way; it is d pixels from the centre.
    t = np.where(horiz, ay / np.where(horiz, ax, 1.0), ax / np.where(horiz, 1.0, ay))
    d = 1.0 / np.maximum(ax, ay)
    axis = np.where(horiz, sx, sy * width)
    diag = sx + sy * width
    ahead = (1.0 - t) * m[lin + axis] + t * m[lin + diag]
    behind = (1.0 - t) * m[lin - axis] + t * m[lin - diag]
    peak = (behind < b) & (b >= ahead)
    off = _vertex(behind[peak], b[peak], ahead[peak], vertex) * d[peak]
    lin = lin[peak]
    row, col = np.divmod(lin, width)
    return lin, (col + off * ux[peak], row + off * uy[peak])


# --- chaining -----------------------------------------------------------------------------------


def _link(
    x: np.ndarray,
    y: np.ndarray,
    gx: np.ndarray,
    gy: np.ndarray,
    lin: np.ndarray,
    shape: tuple[int, ...],
) -> tuple[np.ndarray, np.ndarray]:
    """Mutual closest forward/backward links within the 5x5 neighbourhood.

    `x`, `y`, `gx`, `gy` are the points' positions and gradients, `lin` their pixels' linear
    indices in an image of `shape`.
    """
    n = x.shape[0]
    nxt = np.full(n, -1, dtype=np.int64)
    prv = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return nxt, prv
    r = _CHAIN_RADIUS
    pw = shape[1] + 2 * r
    index = np.full((shape[0] + 2 * r) * pw, -1, dtype=np.int32)
    row, col = np.divmod(lin, shape[1])
    plin = (row + r) * pw + (col + r)
    index[plin] = np.arange(n, dtype=np.int32)
    points = (x, y, gx, gy)

    # Each pair is seen once, from the point whose neighbour lies at a "positive" offset.
    half = [(dy, dx) for dy in range(r + 1) for dx in range(-r, r + 1) if dy > 0 or dx > 0]
    inner = [o for o in half if max(abs(o[0]), abs(o[1])) == 1]
    outer = [o for o in half if max(abs(o[0]), abs(o[1])) > 1]
    found = []
    for dy, dx in inner:
        j = index[plin + (dy * pw + dx)]
        i = np.flatnonzero(j >= 0)
        found.append(_oriented_pairs(points, i, j[i].astype(np.int64)))
    # A pair of the outer ring can only matter to a point whose best forward or backward link so
    # far is no shorter than the pair's shortest possible length (its pixel offset less both
    # sub-pixel shifts): skip the others, which are most of them.
    src, dst, dist = (np.concatenate(a) for a in zip(*found, strict=True))
    best_f_len = np.full(n, np.inf)
    best_b_len = np.full(n, np.inf)
    np.minimum.at(best_f_len, src, dist)
    np.minimum.at(best_b_len, dst, dist)
    reach = np.maximum(best_f_len, best_b_len) + 1e-9
    shift = np.hypot(x - col, y - row)
    for dy, dx in outer:
        j = index[plin + (dy * pw + dx)]
        i = np.flatnonzero(j >= 0)
        j = j[i].astype(np.int64)
        useful = np.hypot(dx, dy) - shift[i] - shift[j] <= np.maximum(reach[i], reach[j])
        found.append(_oriented_pairs(points, i[useful], j[useful]))

    src, dst, dist = (np.concatenate(a) for a in zip(*found, strict=True))
    best_f = _closest(n, src, dst, dist)
    best_b = _closest(n, dst, src, dist)
    has = np.flatnonzero(best_f >= 0)
    mutual = has[best_b[best_f[has]] == has]
    nxt[mutual] = best_f[mutual]
    prv[best_f[mutual]] = mutual
    return nxt, prv


def _oriented_pairs(
    points: tuple[np.ndarray, ...], i: np.ndarray, j: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pairs (i, j) that may be links, each as (from, to, length) in its forward direction.

    A link goes forward along the tangent, the gradient rotated by +90 degrees (x right, y
    down): (-gy, gx).  It must go forward for both points, whose gradients must agree in
    sign (less than 90 degrees apart).
    """
    x, y, gx, gy = points
    gxi, gyi, gxj, gyj = gx[i], gy[i], gx[j], gy[j]
    vx = x[j] - x[i]
    vy = y[j] - y[i]
    along_i = vy * gxi - vx * gyi
    along_j = vy * gxj - vx * gyj
    same = gxi * gxj + gyi * gyj > 0
    d = np.hypot(vx, vy)
    fwd = same & (along_i > 0) & (along_j > 0)  # i -> j
    bwd = same & (along_i < 0) & (along_j < 0)  # j -> i
    return (
        np.concatenate([i[fwd], j[bwd]]),
        np.concatenate([j[fwd], i[bwd]]),
        np.concatenate([d[fwd], d[bwd]]),
    )


def _closest(n: int, who: np.ndarray, other: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """For each of n points, the `other` of its closest pair in (`who`, `other`), or -1.

    The distance (< 5 px within a 5x5 neighbourhood, quantised to 2**-24 px) and the index are
    packed in one int64 key so that one unbuffered minimum gives both; ties go to the smaller
    index.
    """
    key = (np.round(dist * 2.0**24).astype(np.int64) << 31) | other
    best = np.full(n, np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(best, who, key)
    return np.where(best == np.iinfo(np.int64).max, -1, best & (2**31 - 1))


def _components(nxt: np.ndarray) -> np.ndarray:
    """Chain label of each point (0, 1, ...)."""
    # scipy.sparse costs 0.3 s to import: only the whole-photo detector links chains
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = nxt.shape[0]
    src = np.flatnonzero(nxt >= 0)
    graph = coo_matrix((np.ones(src.size, dtype=np.int8), (src, nxt[src])), shape=(n, n))
    _, labels = connected_components(graph, directed=True, connection="weak")
    return labels.astype(np.int64)


def _distance_to_end(succ: np.ndarray) -> np.ndarray:
    """Number of links from each point to the end of its path (pointer jumping)."""
    dist = (succ >= 0).astype(np.int64)
    jump = succ.copy()
    active = np.flatnonzero(jump >= 0)
    while active.size:
        target = jump[active]
        dist[active] += dist[target]
        jump[active] = jump[target]
        active = active[jump[active] >= 0]
    return dist


def _hysteresis(nxt: np.ndarray, strength: np.ndarray, high: float) -> np.ndarray:
    """Boolean mask of the points whose chain holds a point of norm >= high."""
    if strength.size == 0 or strength.min() >= high:
        return np.ones(strength.size, dtype=bool)
    labels = _components(nxt)
    chain_max = np.zeros(int(labels.max()) + 1)
    np.maximum.at(chain_max, labels, strength)
    return chain_max[labels] >= high


def _renumber(link: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Links of the kept points, in the kept points' numbering (links to dropped points cut)."""
    new_index = np.cumsum(keep) - 1
    new_index[~keep] = -1
    link = link[keep]
    return np.where(link >= 0, new_index[link], -1)
