"""Render synthetic calibration-harp photos with exactly known distortion.

Synopsis::

    calharp synth OUT.png --truth OUT.json [--width 1600] [--height 1200] [--strings 12]
                  [--angle 0] [--string-width 4] [--k1 0 | --corner-shift PX] [--k2 0]
                  [--noise 1] [--blur 1] [--vignetting 0] [--bit-depth 8] [--colour]
                  [--frame] [--seed 0]

What it draws
-------------
A back-lit harp: ``n_strings`` dark, opaque, parallel bars of width ``string_width_px`` on a
bright background, straight in the *ideal* (pinhole) image, then seen through a known radial
(+ tangential) lens, :class:`RadialLens`.  Every photo pixel is mapped to its ideal position
(``lens.undistort``) and its value is computed analytically there::

    I = V(r) * (background - contrast * coverage)
    coverage = Phi((d + w/2) / s) - Phi((d - w/2) / s),   s = sqrt(blur**2 + 1 / (12 n**2))

``d`` is the signed distance of the ideal position to the string's centre line, ``w`` the string
width, ``Phi`` the standard normal CDF, ``blur`` the Gaussian optical blur (sigma, px) and the
``1/(12 n**2)`` term the pixel-area integration (box of side ``1/n``, with ``n`` the
``supersample`` factor; ``n = 1`` by default, where the box is approximated by its variance).
With a frame, the frame's coverage ``F`` is combined as ``1 - (1 - coverage) (1 - F)``.

The blur is applied in ideal coordinates: the local scale of the lens is *not* taken into
account (the photo-space blur differs from ``blur`` by the local magnification, less than 1 %
for the usual distortions).  This does not move the half-contrast transition.

Ground truth
------------
The TRUE edge curve of a string edge is the distorted image (``lens.distort``) of the ideal edge
line ``d = +/- w/2``, i.e. where the image crosses the nominal half contrast
``V * (background - contrast / 2)``, up to the tail of the string's other edge, which moves
that crossing inwards by ``s Phi(-w/s) / phi(0)`` (1.6e-4 px with the defaults, 0.003 px at
``w / s = 3``).  A thin, blurred string may not reach full darkness in its middle: this is half
of the *nominal* contrast, not half of the observed dip.  Vignetting is not taken into account
either (its gradient moves a local half-level crossing by a negligible amount): the truth is
geometric.  Each edge is given as a dense polyline in photo
coordinates (spacing <= 0.25 px; decimated to about 1 px in the JSON file), clipped to the
image with a ``margin_px`` border, to inside a vignetting ring and to inside the frame (with
a further ``4 s + 1`` px so that the frame's blur does not touch the edge); the longest
visible run is kept and edges shorter than ``min_edge_length_px`` are dropped.

Geometry and conventions
------------------------
(0, 0) is the centre of the top-left pixel, x to the right (column), y down (row); arrays are
indexed ``[row, col]``.  ``angle_deg`` is the angle of the strings' normal from the +x axis
towards +y (the Hough normal form): string ``i`` is the ideal line
``x cos(angle) + y sin(angle) = c_i``; 0 gives vertical strings, 90 horizontal ones.  All
strings and edges share the normal ``n = (a, b) = (cos, sin)`` and the direction
``t = (-b, a)`` (pointing down, +y, for vertical strings; towards -x for horizontal ones).
Edge polylines are ordered along ``t``.

Polarity is measure's (``LineResult.polarity``): which side of its string an edge lies on,
``+1`` for the edge on the side of ``N = calharp.lines.string_normal(t)`` (``N = +n`` or
``-n``, pointing to the right for strings closer to vertical, down for strings closer to
horizontal), ``-1`` for the other; the same for dark and bright (negative ``contrast``)
strings.  With ``N = +n`` (``angle_deg`` in [-45, 135)) the ``+1`` edge is ``c = c_i + w/2``,
otherwise ``c = c_i - w/2``.  String indices count along ``+n``, so for ``angle_deg`` in
[135, 180) they run the other way from measure's numbering (which counts along ``N``).

Lens: with ``(x, y) = (ideal - centre) / r_norm`` and ``r2 = x**2 + y**2``::

    L  = 1 + k1 r2 + k2 r2**2 + k3 r2**3
    x' = x L + 2 p1 x y + p2 (r2 + 2 x**2)
    y' = y L + p1 (r2 + 2 y**2) + 2 p2 x y
    photo = centre + r_norm (x', y')

(the OpenCV/Brown-Conrady form with an explicit normalising radius, ``r_norm`` = half the image
diagonal by default).  Negative ``k1`` is barrel distortion (corners pulled inwards).
``corner_shift_px`` chooses ``k1`` so that the ideal point at the image corner moves radially by
that many pixels (signed: ``-40`` is a 40 px barrel).

Other effects
-------------
``noise``: additive Gaussian noise, sigma in 8-bit units (``SNR = contrast / noise``), from
``numpy.random.default_rng(seed)``, added before quantisation.  ``vignetting`` ``v`` in [0, 1):
``V(r) = 1 - v (r / r_max)**2`` with ``r`` the photo distance to the lens centre and ``r_max``
that of the farthest corner; ``ring_radius_frac`` adds a black image-circle border of that
radius (fraction of ``r_max``), blurred like the strings.  ``frame``: a dark band of
``frame_px`` (default 6 % of the smaller image side) along the border of the ideal image,
straight in the ideal image like the harp's frame, crossing the strings' ends (and parallel to
the outer strings).  ``bit_depth`` 16 scales the 8-bit values by 65535/255 before rounding.
``colour``: an RGB ``(H, W, 3)`` image with a light-blue tint whose BT.601 luminance
(0.299 R + 0.587 G + 0.114 B, as ``cv2.COLOR_RGB2GRAY``) equals the gray value (up to rounding
and to clipping of saturated channels); the noise is added to the gray value before tinting.
Files are written in BGR order by OpenCV (PNG) and RGB by tifffile (TIFF).

Rendering maps the image through a quintic spline of the exact inverse lens sampled every 16 px
(error well below 1e-5 px; see :func:`ideal_map`).  When not to use it: the renderer has no
lens blur variation, no chromatic aberration, no string vibration or sag, no sensor
non-linearity nor demosaicing; it cannot invert lenses that fold (very strong barrel).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .lines import string_normal
from .straightness import tls_fit

__all__ = [
    "EdgeTruth",
    "RadialLens",
    "StringTruth",
    "SynthHarp",
    "HarpScene",
    "Look",
    "Props",
    "Strings",
    "degrade_photo",
    "edge_truth_distance",
    "ideal_map",
    "lens_for",
    "render",
    "SCHEMA",
]

SCHEMA = "calharp.synth/1"

_LUMA = (0.299, 0.587, 0.114)
# light-blue tint with unit BT.601 luminance: 0.299 R + 0.587 G + 0.114 B = 1
_TINT_RGB = (0.92, (1.0 - 0.299 * 0.92 - 0.114 * 1.20) / 0.587, 1.20)
_MAP_STEP_PX = 16


# --------------------------------------------------------------------------------------------
# lens
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RadialLens:
    """Radial + tangential lens mapping ideal (pinhole) pixels to photo pixels.

    Parameters
    ----------
    cx, cy : float
        Distortion centre in pixels.
    k1, k2, k3 : float
        Radial coefficients of ``r2, r2**2, r2**3`` with ``r = |ideal - centre| / r_norm``.
    p1, p2 : float
        Tangential (decentring) coefficients, OpenCV convention.
    s1, s2, s3, s4 : float
        Thin-prism coefficients, OpenCV convention (``x += s1 r2 + s2 r2**2``,
        ``y += s3 r2 + s4 r2**2``); with them the lens is OpenCV's model with ``f = r_norm``.
    r_norm : float, keyword-only
        Normalising radius in pixels (:meth:`for_image` uses half the image diagonal).

    Notes
    -----
    See the module docstring for the formula.  ``distort`` maps ideal to photo coordinates,
    ``undistort`` is its exact inverse (Newton iterations).
    """

    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    s1: float = 0.0
    s2: float = 0.0
    s3: float = 0.0
    s4: float = 0.0
    r_norm: float = field(kw_only=True)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.r_norm) and self.r_norm > 0):
            raise ValueError(f"r_norm should be a positive number, got {self.r_norm}")
        for name in ("cx", "cy", "k1", "k2", "k3", "p1", "p2", "s1", "s2", "s3", "s4"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} should be finite")

    # ---- constructors ------------------------------------------------------------------
    @classmethod
    def for_image(
        cls,
        width: int,
        height: int,
        *,
        k1: float = 0.0,
        k2: float = 0.0,
        k3: float = 0.0,
        p1: float = 0.0,
        p2: float = 0.0,
        cx: float | None = None,
        cy: float | None = None,
        r_norm: float | None = None,
        s1: float = 0.0,
        s2: float = 0.0,
        s3: float = 0.0,
        s4: float = 0.0,
    ) -> RadialLens:
        """Lens centred on the image, ``r_norm`` = half the image diagonal.

        Parameters
        ----------
        width, height : int
            Image size in pixels.
        k1, k2, k3, p1, p2, s1, s2, s3, s4 : float
            Distortion coefficients.
        cx, cy : float, optional
            Centre; default the image centre ``((width - 1) / 2, (height - 1) / 2)``.
        r_norm : float, optional
            Normalising radius; default ``hypot(width, height) / 2``.

        Returns
        -------
        RadialLens
        """
        return cls(
            (width - 1) / 2.0 if cx is None else float(cx),
            (height - 1) / 2.0 if cy is None else float(cy),
            float(k1), float(k2), float(k3), float(p1), float(p2),
            float(s1), float(s2), float(s3), float(s4),
            r_norm=math.hypot(width, height) / 2.0 if r_norm is None else float(r_norm),
        )

    @classmethod
    def for_corner_shift(
        cls,
        width: int,
        height: int,
        shift_px: float,
        *,
        k2: float = 0.0,
        cx: float | None = None,
        cy: float | None = None,
        r_norm: float | None = None,
    ) -> RadialLens:
        """Lens whose ``k1`` moves the farthest image corner radially by ``shift_px``.

        Parameters
        ----------
        width, height : int
            Image size in pixels.
        shift_px : float
            Signed radial displacement ``|distort(corner) - c| - |corner - c|`` of the ideal
            point at the corner pixel centre farthest from the centre: negative for barrel
            (corners pulled inwards, ``k1 < 0``), positive for pincushion.
        k2 : float, optional
            Fixed ``k2``; ``k1`` absorbs the rest of the shift.
        cx, cy, r_norm : float, optional
            As in :meth:`for_image`.

        Returns
        -------
        RadialLens
        """
        base = cls.for_image(width, height, cx=cx, cy=cy, r_norm=r_norm)
        corners = np.array([[0, 0], [width - 1, 0], [0, height - 1], [width - 1, height - 1]],
                           dtype=float)
        r_c = float(np.max(np.hypot(corners[:, 0] - base.cx, corners[:, 1] - base.cy)))
        if r_c == 0:
            raise ValueError("the image should be larger than one pixel")
        rho2 = (r_c / base.r_norm) ** 2
        k1 = (shift_px / r_c - k2 * rho2**2) / rho2
        return cls(base.cx, base.cy, k1, float(k2), r_norm=base.r_norm)

    # ---- mapping -----------------------------------------------------------------------
    def _forward(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
        """Normalised forward model and its Jacobian."""
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        dradial = self.k1 + r2 * (2.0 * self.k2 + 3.0 * self.k3 * r2)
        xy = x * y
        xd = x * radial + 2.0 * self.p1 * xy + self.p2 * (r2 + 2.0 * x * x)
        yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * xy
        j_xx = radial + 2.0 * x * x * dradial + 2.0 * self.p1 * y + 6.0 * self.p2 * x
        j_xy = 2.0 * xy * dradial + 2.0 * self.p1 * x + 2.0 * self.p2 * y
        j_yy = radial + 2.0 * y * y * dradial + 6.0 * self.p1 * y + 2.0 * self.p2 * x
        j_yx = j_xy
        if self.s1 or self.s2 or self.s3 or self.s4:  # thin prism: the Jacobian is not symmetric
            sx = self.s1 + 2.0 * self.s2 * r2  # d(s1 r2 + s2 r2^2) / d(r2)
            sy = self.s3 + 2.0 * self.s4 * r2
            xd = xd + r2 * (self.s1 + self.s2 * r2)
            yd = yd + r2 * (self.s3 + self.s4 * r2)
            j_xx = j_xx + 2.0 * x * sx
            j_yx = j_xy + 2.0 * x * sy
            j_xy = j_xy + 2.0 * y * sx
            j_yy = j_yy + 2.0 * y * sy
        return xd, yd, j_xx, j_xy, j_yx, j_yy

    def distort(self, xy_ideal: np.ndarray) -> np.ndarray:
        """Map ideal (pinhole) pixel coordinates to photo pixel coordinates.

        Parameters
        ----------
        xy_ideal : ndarray of shape (N, 2)
            Ideal points ``(x, y)`` in pixels.

        Returns
        -------
        ndarray of shape (N, 2)
            Photo points in pixels.
        """
        p = np.asarray(xy_ideal, dtype=np.float64)
        x = (p[..., 0] - self.cx) / self.r_norm
        y = (p[..., 1] - self.cy) / self.r_norm
        # the displacement alone, so that a null lens is exactly the identity
        r2 = x * x + y * y
        extra = r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xy = x * y
        dx = x * extra + 2.0 * self.p1 * xy + self.p2 * (r2 + 2.0 * x * x)
        dy = y * extra + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * xy
        if self.s1 or self.s2 or self.s3 or self.s4:
            dx = dx + r2 * (self.s1 + self.s2 * r2)
            dy = dy + r2 * (self.s3 + self.s4 * r2)
        return np.stack([p[..., 0] + self.r_norm * dx, p[..., 1] + self.r_norm * dy], axis=-1)

    def jacobian(self, xy_ideal: np.ndarray) -> np.ndarray:
        """Jacobian ``d photo / d ideal`` at ideal points.

        Parameters
        ----------
        xy_ideal : ndarray of shape (N, 2)

        Returns
        -------
        ndarray of shape (N, 2, 2)
            ``J[i, row, col] = d photo_row / d ideal_col``.
        """
        p = np.asarray(xy_ideal, dtype=np.float64)
        x = (p[..., 0] - self.cx) / self.r_norm
        y = (p[..., 1] - self.cy) / self.r_norm
        _, _, j_xx, j_xy, j_yx, j_yy = self._forward(x, y)
        return np.stack([np.stack([j_xx, j_xy], -1), np.stack([j_yx, j_yy], -1)], -2)

    def undistort(
        self, xy_photo: np.ndarray, *, max_iter: int = 50, strict: bool = True
    ) -> np.ndarray:
        """Map photo pixel coordinates to ideal ones (exact inverse of :meth:`distort`).

        Parameters
        ----------
        xy_photo : ndarray of shape (N, 2)
            Photo points in pixels.
        max_iter : int, optional
            Newton iterations at most (default 50; 3 to 6 are typical).
        strict : bool, optional
            Raise when a point has no valid inverse (default True); otherwise return NaN
            there.

        Returns
        -------
        ndarray of shape (N, 2)
            Ideal points; ``distort(undistort(p))`` equals ``p`` to about 1e-12 px.

        Raises
        ------
        ValueError
            If ``strict`` and Newton does not converge for some point, or converges beyond
            the fold of the lens (radial factor or Jacobian determinant not positive).
        """
        p = np.asarray(xy_photo, dtype=np.float64)
        shape = p.shape
        p = p.reshape(-1, 2)
        tx = (p[:, 0] - self.cx) / self.r_norm
        ty = (p[:, 1] - self.cy) / self.r_norm
        # start from a one-term radial inverse, then Newton on the full model
        r2 = tx * tx + ty * ty
        start = 1.0 / (1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3)))
        start = np.where(np.isfinite(start) & (start > 0.2) & (start < 5.0), start, 1.0)
        x = tx * start
        y = ty * start
        tol = 1e-13 * max(1.0, 1.0 / self.r_norm)
        todo = np.arange(x.size)
        for _ in range(max_iter):
            xs, ys = x[todo], y[todo]
            xd, yd, j_xx, j_xy, j_yx, j_yy = self._forward(xs, ys)
            fx = xd - tx[todo]
            fy = yd - ty[todo]
            det = j_xx * j_yy - j_xy * j_yx
            with np.errstate(divide="ignore", invalid="ignore"):
                dx = (j_yy * fx - j_xy * fy) / det
                dy = (j_xx * fy - j_yx * fx) / det
            x[todo] = xs - dx
            y[todo] = ys - dy
            step = np.hypot(dx, dy)
            keep = ~(step <= tol)
            todo = todo[keep]
            if todo.size == 0:
                break
        bad = np.zeros(x.size, dtype=bool)
        bad[todo] = True
        # reject roots beyond the fold (radial factor or Jacobian not positive)
        xd, yd, j_xx, j_xy, j_yx, j_yy = self._forward(x, y)
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        bad |= ~((radial > 0) & (j_xx * j_yy - j_xy * j_yx > 0))
        if bad.any():
            if strict:
                raise ValueError(
                    f"undistort did not converge for {int(bad.sum())} point(s): the lens is "
                    "not invertible there (distortion too strong for the field of view?)"
                )
            x[bad] = np.nan
            y[bad] = np.nan
        out = np.stack([self.cx + self.r_norm * x, self.cy + self.r_norm * y], axis=-1)
        return out.reshape(shape)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable parameters (model name, coefficients, centre, ``r_norm``)."""
        d = {
            "model": "radial-tangential",
            "cx_px": self.cx, "cy_px": self.cy, "r_norm_px": self.r_norm,
            "k1": self.k1, "k2": self.k2, "k3": self.k3, "p1": self.p1, "p2": self.p2,
        }
        if self.s1 or self.s2 or self.s3 or self.s4:
            d.update(model="radial-tangential-prism", s1=self.s1, s2=self.s2, s3=self.s3,
                     s4=self.s4)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RadialLens:
        """The lens :meth:`to_dict` wrote (the thin-prism terms 0 when it has none)."""
        if d.get("model") not in ("radial-tangential", "radial-tangential-prism"):
            raise ValueError(f"not a synthetic lens (model {d.get('model')!r})")
        return cls(d["cx_px"], d["cy_px"], d["k1"], d["k2"], d["k3"], d["p1"], d["p2"],
                   d.get("s1", 0.0), d.get("s2", 0.0), d.get("s3", 0.0), d.get("s4", 0.0),
                   r_norm=d["r_norm_px"])


def ideal_map(
    lens: RadialLens,
    width: int,
    height: int,
    *,
    offset: tuple[float, float] = (0.0, 0.0),
    step_px: int = _MAP_STEP_PX,
) -> tuple[np.ndarray, np.ndarray]:
    """Ideal coordinates of every photo pixel, ``lens.undistort`` over the whole image.

    Parameters
    ----------
    lens : RadialLens
    width, height : int
        Image size.
    offset : (float, float), optional
        Sub-pixel offset ``(dx, dy)`` added to the pixel centres (supersampling).
    step_px : int, optional
        Spacing of the exactly undistorted grid (default 16); ``0`` undistorts every pixel.

    Returns
    -------
    x_ideal, y_ideal : ndarray of shape (height, width), float64

    Notes
    -----
    The exact inverse is computed on a grid every ``step_px`` pixels, extended 3 nodes beyond
    the image (fewer if the lens folds there), and interpolated by a quintic tensor spline;
    for ordinary lenses the map error is far below 1e-5 px (the tests check < 1e-4 px).
    """
    xs = np.arange(width, dtype=np.float64) + offset[0]
    ys = np.arange(height, dtype=np.float64) + offset[1]
    if step_px <= 0 or min(width, height) < 4 * step_px:
        gx, gy = np.meshgrid(xs, ys)
        q = lens.undistort(np.stack([gx.ravel(), gy.ravel()], axis=1))
        return q[:, 0].reshape(height, width), q[:, 1].reshape(height, width)
    from scipy.interpolate import RectBivariateSpline

    for pad_nodes in (3, 1, 0):
        pad = pad_nodes * step_px
        nx = np.arange(-pad, width - 1 + pad + step_px, step_px, dtype=np.float64) + offset[0]
        ny = np.arange(-pad, height - 1 + pad + step_px, step_px, dtype=np.float64) + offset[1]
        gx, gy = np.meshgrid(nx, ny)
        q = lens.undistort(np.stack([gx.ravel(), gy.ravel()], axis=1), strict=False)
        if np.isfinite(q).all():
            break
    else:  # the lens folds just outside the image: exact inverse pixel by pixel
        return ideal_map(lens, width, height, offset=offset, step_px=0)
    # interpolate the displacement (small and smooth), not the coordinates
    dx = (q[:, 0] - gx.ravel()).reshape(gx.shape)
    dy = (q[:, 1] - gy.ravel()).reshape(gy.shape)
    sx = RectBivariateSpline(ny, nx, dx, kx=5, ky=5, s=0)
    sy = RectBivariateSpline(ny, nx, dy, kx=5, ky=5, s=0)
    x_ideal = sx(ys, xs, grid=True)
    x_ideal += xs[None, :]
    y_ideal = sy(ys, xs, grid=True)
    y_ideal += ys[:, None]
    return x_ideal, y_ideal


# --------------------------------------------------------------------------------------------
# truth
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StringTruth:
    """One string in the ideal image.

    Attributes
    ----------
    index : int
        Position in :attr:`SynthHarp.strings` (increasing along the normal).
    point : (float, float)
        The point of the centre line nearest to the lens centre (ideal pixels).
    direction : (float, float)
        Unit direction ``t = (-sin, cos)`` of the angle.
    normal : (float, float)
        Unit normal ``n = (cos, sin)``.
    c_px : float
        Offset of the centre line ``n . p = c_px``.
    width_px : float
        String width in ideal pixels.
    """

    index: int
    point: tuple[float, float]
    direction: tuple[float, float]
    normal: tuple[float, float]
    c_px: float
    width_px: float


@dataclass(frozen=True, eq=False)
class EdgeTruth:
    """The true curve of one string edge.

    Attributes
    ----------
    string : int
        Index of the string.
    polarity : int
        ``+1`` for the edge on the side of its string that
        :func:`calharp.lines.string_normal` points to (right of a near-vertical string, below
        a near-horizontal one), ``-1`` for the other (see the module docstring).
    line : (float, float, float)
        Ideal edge line ``(a, b, c)``: ``a x + b y = c``, ``a**2 + b**2 = 1``.
    points : ndarray of shape (N, 2)
        Dense polyline of the true edge in photo coordinates, ordered along ``(-b, a)``,
        spacing <= 0.25 px, clipped to the visible region.
    t_range : (float, float)
        Range of the ideal arc-length parameter ``t`` of the polyline: the ideal point is
        ``origin + t (-b, a)``, ``origin`` being the point of the line nearest to the lens
        centre (see :meth:`ideal_point`).
    lens : RadialLens
        The lens that maps the ideal line to the curve.
    rms_px : float
        True straightness: RMS distance of ``points`` to their total-least-squares line.
    ptp_px : float
        Peak-to-peak of the signed distances to that line.
    """

    string: int
    polarity: int
    line: tuple[float, float, float]
    points: np.ndarray
    t_range: tuple[float, float]
    lens: RadialLens
    rms_px: float
    ptp_px: float

    @property
    def origin(self) -> np.ndarray:
        """Ideal point of the line nearest to the lens centre (``t = 0``)."""
        a, b, c = self.line
        d = c - (a * self.lens.cx + b * self.lens.cy)
        return np.array([self.lens.cx + a * d, self.lens.cy + b * d])

    @property
    def direction(self) -> np.ndarray:
        """Unit direction ``(-b, a)`` of the ideal line."""
        a, b, _ = self.line
        return np.array([-b, a])

    @property
    def length_px(self) -> float:
        """Length of the photo polyline in pixels."""
        return float(np.sum(np.hypot(*np.diff(self.points, axis=0).T)))

    def ideal_point(self, t: np.ndarray) -> np.ndarray:
        """Ideal points ``origin + t * direction`` of shape ``t.shape + (2,)``."""
        t = np.asarray(t, dtype=np.float64)
        return self.origin + t[..., None] * self.direction

    def curve(self, t: np.ndarray) -> np.ndarray:
        """Photo points of the true curve at ideal parameters ``t``."""
        return self.lens.distort(self.ideal_point(t))

    def to_dict(self, *, spacing_px: float = 1.0) -> dict[str, Any]:
        """JSON-serialisable truth, polyline decimated to about ``spacing_px``."""
        pts = self.points
        if len(pts) > 2 and spacing_px > 0:
            seg = np.hypot(*np.diff(pts, axis=0).T)
            k = max(1, int(spacing_px / max(float(seg.mean()), 1e-12)))
            idx = np.arange(0, len(pts), k)
            if idx[-1] != len(pts) - 1:
                idx = np.append(idx, len(pts) - 1)
            pts = pts[idx]
        return {
            "string": self.string,
            "polarity": self.polarity,
            "line": [float(v) for v in self.line],
            "t_range_px": [float(v) for v in self.t_range],
            "length_px": self.length_px,
            "straightness_rms_px": self.rms_px,
            "straightness_ptp_px": self.ptp_px,
            "n_points": int(len(pts)),
            "polyline_px": np.round(pts, 6).tolist(),
        }


def _tls(points: np.ndarray) -> tuple[float, float]:
    """RMS and peak-to-peak distance of points to their total-least-squares line."""
    if len(points) < 3:
        return 0.0, 0.0
    fit = tls_fit(points)
    return fit.rms_px, fit.peak_to_peak_px


def edge_truth_distance(
    points_photo: np.ndarray, edge: EdgeTruth, *, iterations: int = 4
) -> tuple[np.ndarray, np.ndarray]:
    """Signed perpendicular distances of photo points to the true edge curve.

    Parameters
    ----------
    points_photo : ndarray of shape (N, 2)
        Points in photo coordinates (e.g. detected edge points).
    edge : EdgeTruth
        The true edge.
    iterations : int, optional
        Foot-point refinements (default 4; convergence is quadratic-like).

    Returns
    -------
    distance : ndarray of shape (N,)
        Signed distance in pixels, positive on the side the ideal normal ``(a, b)`` points to
        (the outer side of the edge whose string lies on the ``-(a, b)`` side).
    foot : ndarray of shape (N, 2)
        The nearest points of the curve, in photo coordinates.

    Notes
    -----
    The curve is the exact distorted ideal line, extended beyond the clipped polyline; the
    foot parameter starts at the projection of the undistorted point on the ideal line and is
    refined by Gauss-Newton on ``(C(t) - p) . C'(t) = 0``.
    """
    p = np.asarray(points_photo, dtype=np.float64).reshape(-1, 2)
    if p.size == 0:
        return np.zeros(0), np.zeros((0, 2))
    origin, direction = edge.origin, edge.direction
    q = edge.lens.undistort(p)
    t = (q - origin) @ direction
    for _ in range(iterations):
        ideal = edge.ideal_point(t)
        c = edge.lens.distort(ideal)
        dc = edge.lens.jacobian(ideal) @ direction
        t = t - np.einsum("ij,ij->i", c - p, dc) / np.einsum("ij,ij->i", dc, dc)
    ideal = edge.ideal_point(t)
    foot = edge.lens.distort(ideal)
    dc = edge.lens.jacobian(ideal) @ direction
    normal = np.stack([dc[:, 1], -dc[:, 0]], axis=1)
    normal /= np.hypot(normal[:, 0], normal[:, 1])[:, None]
    return np.einsum("ij,ij->i", p - foot, normal), foot


# --------------------------------------------------------------------------------------------
# result
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class SynthHarp:
    """A rendered harp photo and its ground truth.

    Attributes
    ----------
    image : ndarray of shape (H, W) or (H, W, 3)
        ``uint8`` or ``uint16``; RGB order when colour.
    lens : RadialLens
        The true lens.
    strings : list of StringTruth
        Every string of the ideal harp (visible or not).
    edges : list of EdgeTruth
        Every visible string edge.
    params : dict
        The rendering parameters.
    """

    image: np.ndarray
    lens: RadialLens
    strings: list[StringTruth]
    edges: list[EdgeTruth]
    params: dict[str, Any] = field(default_factory=dict)

    def truth_dict(self, *, spacing_px: float = 1.0) -> dict[str, Any]:
        """JSON-serialisable truth, schema ``calharp.synth/1``.

        Parameters
        ----------
        spacing_px : float, optional
            Approximate spacing of the stored polylines (default 1 px; 0 keeps them dense).

        Returns
        -------
        dict
            Keys ``schema``, ``width_px``, ``height_px``, ``bit_depth``, ``colour``,
            ``params``, ``lens``, ``strings``, ``edges`` (with ``straightness_rms_px``,
            ``straightness_ptp_px``, ``polyline_px``) and ``conventions``.
        """
        h, w = self.image.shape[:2]
        rms = [e.rms_px for e in self.edges]
        return {
            "schema": SCHEMA,
            "width_px": int(w),
            "height_px": int(h),
            "bit_depth": int(self.image.dtype.itemsize * 8),
            "colour": bool(self.image.ndim == 3),
            "conventions": (
                "(0,0) = centre of top-left pixel, x right, y down; lines a x + b y = c with "
                "(a,b) the common string normal; polarity +1 = the edge on the side of its string "
                "that N points to, N = +-(a,b) pointing right (+x) for strings closer to "
                "vertical, down (+y) for strings closer to horizontal; "
                "polylines ordered along (-b,a); truth = distorted ideal edge line"
            ),
            "params": _jsonable(self.params),
            "lens": self.lens.to_dict(),
            "strings": [
                {
                    "index": s.index, "point_px": list(s.point), "direction": list(s.direction),
                    "normal": list(s.normal), "c_px": s.c_px, "width_px": s.width_px,
                }
                for s in self.strings
            ],
            "edges": [e.to_dict(spacing_px=spacing_px) for e in self.edges],
            "straightness_rms_px": {
                "max": max(rms) if rms else 0.0,
                "pooled": float(math.sqrt(np.mean(np.square(rms)))) if rms else 0.0,
            },
        }


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


# --------------------------------------------------------------------------------------------
# rendering
# --------------------------------------------------------------------------------------------
def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(message)


def _smooth_box(x: np.ndarray, lo: float, hi: float, s: float) -> np.ndarray:
    """Gaussian-blurred indicator of ``lo <= x <= hi``."""
    from scipy.special import ndtr

    return ndtr((x - lo) / s) - ndtr((x - hi) / s)


def _string_cover(
    u: np.ndarray, c0: float, spacing: float, n: int, w2: float, s: float
) -> np.ndarray:
    """Blurred coverage of the strings ``|u - c0 - k spacing| <= w2``; ``u`` is overwritten."""
    from scipy.special import ndtr

    u -= c0
    k = np.rint(u / spacing)
    np.clip(k, 0, n - 1, out=k)
    # only the nearest string matters unless neighbours' blur tails reach (> 1e-16)
    neighbours = (spacing - 2.0 * w2) / 2.0 < 8.5 * s and n > 1
    cover: np.ndarray | None = np.zeros_like(u) if neighbours else None
    for dk in (-1, 0, 1) if neighbours else (0,):
        kk = k + dk
        d = u - kk * spacing
        hi = d + w2
        hi /= s
        ndtr(hi, out=hi)
        d -= w2
        d /= s
        ndtr(d, out=d)
        hi -= d
        if cover is None:
            cover = hi
        else:
            hi[(kk < 0) | (kk > n - 1)] = 0.0
            cover += hi
    assert cover is not None  # the nearest string's (dk = 0) at least
    return cover


@dataclass(frozen=True)
class Strings:
    """The harp's strings.

    Attributes
    ----------
    n_strings : int
        Number of strings (default 12).
    angle_deg : float
        Angle of the strings' normal from +x towards +y (default 0: vertical strings; 90:
        horizontal).
    string_width_px : float
        String width in ideal pixels (default 4).
    spacing_px : float, optional
        Distance between string centre lines; default: the strings cover the (ideal) visible
        field, or the inside of the frame, evenly, half a spacing from its ends.
    """

    n_strings: int = 12
    angle_deg: float = 0.0
    string_width_px: float = 4.0
    spacing_px: float | None = None


@dataclass(frozen=True)
class Look:
    """How the photo records the scene: the sheet's levels, noise, optics, sampling, encoding.

    Attributes
    ----------
    background : float
        Bright level in 8-bit units (default 200).
    contrast : float
        Background minus the level of a fully opaque string (default 100; negative: bright
        strings).
    noise : float
        Standard deviation of the additive Gaussian noise in 8-bit units (default 1; 0: none).
    blur : float
        Gaussian optical blur sigma in pixels (default 1).
    vignetting : float
        ``v`` in [0, 1): brightness falls as ``1 - v (r / r_max)**2`` (default 0).
    ring_radius_frac : float, optional
        Black border outside a circle of radius ``ring_radius_frac * r_max`` (default none).
    bit_depth : {8, 16}
        Output depth (default 8); 16-bit values are the 8-bit ones times 65535/255.
    colour : bool
        RGB output with a light-blue tint of the same luminance (default False).
    supersample : int
        Sub-pixel samples per axis (default 1; the pixel box is then modelled by its variance).
    seed : int
        Seed of ``numpy.random.default_rng`` for the noise (default 0).
    """

    background: float = 200.0
    contrast: float = 100.0
    noise: float = 1.0
    blur: float = 1.0
    vignetting: float = 0.0
    ring_radius_frac: float | None = None
    bit_depth: int = 8
    colour: bool = False
    supersample: int = 1
    seed: int = 0


@dataclass(frozen=True)
class Props:
    """What else the photo shows besides the strings on the sheet: a frame, a corner of a
    frame, a shadow, the sheet's end (none by default).

    Attributes
    ----------
    frame : bool
        Draw a dark frame band around the ideal image (default False).
    frame_px : float, optional
        Frame band width (default 6 % of the smaller side).
    corner_frame_px : float, optional
        A dark frame edge crossing the top-left corner, in front of the strings: the ideal
        points with ``(x + y) / sqrt(2) < corner_frame_px`` are at the strings' level (a step
        from the sheet to the frame, bent by the lens like the strings).
    shadow : (offset_px, width_px, depth, angle_deg), optional
        A shadow band across the sheet and the strings: the ideal points whose distance along
        the band's normal (``angle_deg`` from +x towards +y) from the image centre is within
        ``width_px / 2`` of ``offset_px`` are darkened by the factor ``1 - depth``; its edges
        are blurred 3 times as much as the strings'.
    sheet_border_px : float, optional
        The back-lit sheet ends this far from the right border of the ideal image: beyond it
        a uniform dark level (background less 0.75 contrast), in front of which no string is
        seen.
    """

    frame: bool = False
    frame_px: float | None = None
    corner_frame_px: float | None = None
    shadow: tuple[float, float, float, float] | None = None
    sheet_border_px: float | None = None


@dataclass(frozen=True)
class HarpScene:
    """Everything `render` draws, grouped: the frame, the strings, the one true lens, the look
    of the photo, the props, and which truth is reported.

    Attributes
    ----------
    width, height : int
        Image size in pixels (default 1600 x 1200).
    strings : Strings
    lens : RadialLens or None
        The true lens, the one way to give the distortion (None: no distortion). Build it with
        :meth:`RadialLens.for_image` (k1, k2, ...), or give the scene the lens of a corner
        shift with :meth:`with_corner_shift`.
    look : Look
    props : Props
    margin_px : float
        Truth polylines keep at least this distance from the image border (default 2).
    min_edge_length_px : float
        Visible edges shorter than this are not reported (default 20).
    corner_shift_px : float, optional
        The corner shift the lens was made for, recorded in the truth (``params``) only.

    Examples
    --------
    >>> scene = HarpScene(320, 240, Strings(n_strings=4), look=Look(noise=0))
    >>> harp = render(scene.with_corner_shift(-5))
    >>> harp.image.shape, len(harp.edges)
    ((240, 320), 8)
    >>> render(scene.with_look(noise=2.0, seed=1)).image.dtype
    dtype('uint8')
    """

    width: int = 1600
    height: int = 1200
    strings: Strings = Strings()
    lens: RadialLens | None = None
    look: Look = Look()
    props: Props = Props()
    margin_px: float = 2.0
    min_edge_length_px: float = 20.0
    corner_shift_px: float | None = None

    def with_corner_shift(self, shift_px: float, *, k2: float = 0.0) -> HarpScene:
        """This scene seen through the radial lens whose ``k1`` moves the farthest image corner
        radially by ``shift_px`` (signed, negative = barrel; :meth:`RadialLens.for_corner_shift`),
        the shift recorded in the truth."""
        return replace(self, lens=lens_for(self.width, self.height, k2=k2,
                                           corner_shift_px=shift_px),
                       corner_shift_px=shift_px)

    def with_strings(self, **changes: Any) -> HarpScene:
        """This scene with its `Strings` changed (e.g. another angle)."""
        return replace(self, strings=replace(self.strings, **changes))

    def with_look(self, **changes: Any) -> HarpScene:
        """This scene photographed otherwise: its `Look` with ``changes`` (e.g. another noise
        and seed)."""
        return replace(self, look=replace(self.look, **changes))


def lens_for(width: float, height: float, *, k1: float = 0.0, k2: float = 0.0,
             corner_shift_px: float | None = None) -> RadialLens:
    """The true lens of a `HarpScene` from the coefficients ``calharp synth`` takes: a corner
    shift (which sets ``k1``, :meth:`RadialLens.for_corner_shift`) or ``k1``, with ``k2``."""
    _check(all(math.isfinite(v) for v in (k1, k2)), "parameters should be finite")
    if corner_shift_px is not None:
        return RadialLens.for_corner_shift(int(width), int(height), corner_shift_px, k2=k2)
    return RadialLens.for_image(int(width), int(height), k1=k1, k2=k2)


def render(scene: HarpScene) -> SynthHarp:
    """Render a synthetic calibration-harp photo of `scene` with its ground truth.

    Parameters
    ----------
    scene : HarpScene
        What to draw: the frame, the strings, the true lens, the photo's look, the props.

    Returns
    -------
    SynthHarp
        The photo and its truth (the lens, every string, every visible edge).

    Raises
    ------
    ValueError
        A field out of its range (e.g. "n_strings should be >= 1").

    Examples
    --------
    >>> harp = render(HarpScene(320, 240, Strings(n_strings=4), look=Look(noise=0)))
    >>> harp.image.shape, len(harp.strings), harp.lens.k1
    ((240, 320), 4, 0.0)
    """
    sc, st, lk, pr = scene, scene.strings, scene.look, scene.props
    width, height, lens = sc.width, sc.height, sc.lens
    margin_px, min_edge_length_px, corner_shift_px = (sc.margin_px, sc.min_edge_length_px,
                                                      sc.corner_shift_px)
    n_strings, angle_deg = st.n_strings, st.angle_deg
    string_width_px, spacing_px = st.string_width_px, st.spacing_px
    background, contrast, noise, blur = lk.background, lk.contrast, lk.noise, lk.blur
    vignetting, ring_radius_frac, bit_depth = lk.vignetting, lk.ring_radius_frac, lk.bit_depth
    colour, supersample, seed = lk.colour, lk.supersample, lk.seed
    frame, frame_px, corner_frame_px = pr.frame, pr.frame_px, pr.corner_frame_px
    shadow, sheet_border_px = pr.shadow, pr.sheet_border_px
    _check(int(width) == width and width >= 8, "width should be an integer >= 8")
    _check(int(height) == height and height >= 8, "height should be an integer >= 8")
    width, height = int(width), int(height)
    _check(int(n_strings) == n_strings and n_strings >= 1, "n_strings should be >= 1")
    _check(string_width_px > 0, "string_width_px should be positive")
    _check(noise >= 0, "noise should be >= 0")
    _check(blur >= 0, "blur should be >= 0")
    _check(0 <= vignetting < 1, "vignetting should be in [0, 1)")
    _check(bit_depth in (8, 16), "bit_depth should be 8 or 16")
    _check(int(supersample) == supersample and supersample >= 1, "supersample should be >= 1")
    _check(margin_px >= 0, "margin_px should be >= 0")
    _check(ring_radius_frac is None or ring_radius_frac > 0, "ring_radius_frac should be > 0")
    _check(corner_frame_px is None or corner_frame_px > 0, "corner_frame_px should be > 0")
    _check(sheet_border_px is None or 0 < sheet_border_px < width / 2,
           "sheet_border_px should be in (0, width / 2)")
    _check(shadow is None or (len(shadow) == 4 and shadow[1] > 0 and 0 < shadow[2] < 1),
           "shadow should be (offset_px, width_px > 0, depth in (0, 1), angle_deg)")
    _check(all(math.isfinite(v) for v in (angle_deg, background, contrast)),
           "parameters should be finite")
    n_strings, supersample = int(n_strings), int(supersample)
    if lens is None:
        lens = RadialLens.for_image(width, height)
    s = math.sqrt(blur**2 + 1.0 / (12.0 * supersample**2))
    theta = math.radians(angle_deg)
    a, b = math.cos(theta), math.sin(theta)
    a, b = (0.0 if abs(a) < 1e-15 else a), (0.0 if abs(b) < 1e-15 else b)
    tdir = np.array([-b, a])
    ndir = np.array([a, b])
    w2 = string_width_px / 2.0

    # ideal image of the photo border: extent of the visible ideal field
    border = _border_points(width, height)
    ideal_border = lens.undistort(border)
    if frame:
        fw = 0.06 * min(width, height) if frame_px is None else float(frame_px)
        _check(0 < fw < min(width, height) / 2 - 2, "frame_px should fit inside the image")
        inner = (fw, width - 1 - fw, fw, height - 1 - fw)
        field_pts = np.array([[inner[0], inner[2]], [inner[1], inner[2]],
                              [inner[0], inner[3]], [inner[1], inner[3]]])
    else:
        fw, inner = 0.0, None
        field_pts = ideal_border
    u_field = field_pts @ ndir
    u_lo, u_hi = float(u_field.min()), float(u_field.max())
    if spacing_px is None:
        spacing = (u_hi - u_lo) / n_strings
    else:
        spacing = float(spacing_px)
    _check(spacing > string_width_px, "the string spacing should exceed the string width")
    u_centre = 0.5 * (u_lo + u_hi)
    c_strings = u_centre + (np.arange(n_strings) - (n_strings - 1) / 2.0) * spacing

    centre = np.array([lens.cx, lens.cy])
    strings = []
    for i, c in enumerate(c_strings):
        foot = centre + (c - centre @ ndir) * ndir
        strings.append(StringTruth(i, (float(foot[0]), float(foot[1])),
                                   (float(tdir[0]), float(tdir[1])), (a, b), float(c),
                                   float(string_width_px)))

    # ---- image ---------------------------------------------------------------------------
    from scipy.special import ndtr

    acc = np.zeros((height, width), dtype=np.float64)
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    steps = sheet_border_px is not None or shadow is not None
    for oy in offsets:
        for ox in offsets:
            xi, yi = ideal_map(lens, width, height, offset=(float(ox), float(oy)))
            cover = _string_cover(xi * a + yi * b, c_strings[0], spacing, n_strings, w2, s)
            if inner is not None:
                inside = _smooth_box(xi, inner[0], inner[1], s) * _smooth_box(
                    yi, inner[2], inner[3], s)
                cover = 1.0 - (1.0 - cover) * inside
            if corner_frame_px is not None:
                cover = 1.0 - (1.0 - cover) * ndtr(
                    ((xi + yi) / math.sqrt(2.0) - corner_frame_px) / s)
            if steps:
                gray_k = background - contrast * cover
                if sheet_border_px is not None:
                    off = ndtr((xi - (width - 1 - sheet_border_px)) / s)
                    gray_k = gray_k * (1.0 - off) + (background - 0.75 * contrast) * off
                if shadow is not None:
                    sa = math.radians(shadow[3])
                    u = (xi - 0.5 * (width - 1)) * math.cos(sa) + (
                        yi - 0.5 * (height - 1)) * math.sin(sa)
                    gray_k *= 1.0 - shadow[2] * _smooth_box(
                        u, shadow[0] - 0.5 * shadow[1], shadow[0] + 0.5 * shadow[1], 3.0 * s)
                acc += (background - gray_k) / contrast
            else:
                acc += cover
            del xi, yi, cover
    acc /= supersample**2
    gray = background - contrast * acc
    del acc

    r_max = float(np.max(np.hypot(border[:, 0] - lens.cx, border[:, 1] - lens.cy)))
    ring_r = None if ring_radius_frac is None else ring_radius_frac * r_max
    if vignetting > 0 or ring_r is not None:
        rr = np.hypot(np.arange(width, dtype=np.float64)[None, :] - lens.cx,
                      np.arange(height, dtype=np.float64)[:, None] - lens.cy)
        if vignetting > 0:
            gray *= 1.0 - vignetting * (rr / r_max) ** 2
        if ring_r is not None:
            gray *= ndtr((ring_r - rr) / s)
        del rr
    if noise > 0:
        rng = np.random.default_rng(seed)
        gray += rng.normal(0.0, noise, size=gray.shape)

    image = _quantise(gray, bit_depth, colour)

    # ---- truth ---------------------------------------------------------------------------
    edges = []
    t_extent = float(np.max(np.abs((ideal_border - centre) @ tdir))) + 10.0
    # polarity: +1 for the edge on the side of string_normal (+n or -n), as measure reads it
    plus = 1 if float(string_normal(tdir) @ ndir) > 0 else -1
    for truth in strings:
        for pol, cc in ((-plus, truth.c_px - w2), (plus, truth.c_px + w2)):
            e = _edge_truth(lens, truth.index, pol, (a, b, float(cc)), t_extent, width, height,
                            margin_px, inner, 4.0 * s + 1.0, centre, ring_r,
                            corner_frame_px, sheet_border_px)
            if e is not None and e.length_px >= min_edge_length_px:
                edges.append(e)

    params = {
        "width": width, "height": height, "n_strings": n_strings, "angle_deg": angle_deg,
        "string_width_px": string_width_px, "spacing_px": spacing, "k1": lens.k1,
        "k2": lens.k2, "corner_shift_px": corner_shift_px, "background": background,
        "contrast": contrast, "noise": noise, "blur": blur, "sigma_total_px": s,
        "vignetting": vignetting, "ring_radius_frac": ring_radius_frac,
        "bit_depth": bit_depth, "colour": colour, "margin_px": margin_px, "frame": frame,
        "frame_px": fw if frame else None, "supersample": supersample,
        "min_edge_length_px": min_edge_length_px, "corner_frame_px": corner_frame_px,
        "shadow": None if shadow is None else [float(v) for v in shadow],
        "sheet_border_px": sheet_border_px, "seed": seed,
    }
    return SynthHarp(image=image, lens=lens, strings=strings, edges=edges, params=params)


def degrade_photo(
    image: np.ndarray,
    *,
    gradient: float = 0.0,
    gradient_deg: float = 0.0,
    n_dust: int = 0,
    dust_radius_px: tuple[float, float] = (1.0, 3.5),
    dust_depth: float = 0.35,
    jpeg_quality: int | None = None,
    resave_quality: int | None = None,
    seed: int = 0,
) -> np.ndarray:
    """Give a clean synthetic photo the faults of real ones, without moving any edge.

    Parameters
    ----------
    image : ndarray of shape (M, N), uint8
        A grey photo, e.g. ``render(scene).image``.
    gradient : float
        Back-light falling linearly by this fraction from one side of the frame to the other
        (default 0).
    gradient_deg : float
        Direction of the fall, degrees from +x towards +y (default 0: bright on the left).
    n_dust : int
        Number of dust specks: dark Gaussian blobs at random places (default 0).
    dust_radius_px : (float, float)
        Range of the blobs' radius (their Gaussian sigma), px (default 1 to 3.5).
    dust_depth : float
        Fraction of the light a blob takes away at its centre (default 0.35).
    jpeg_quality : int, optional
        Save as JPEG at this quality (blocking 8x8) and decode (default: no JPEG).
    resave_quality : int, optional
        Then save and decode once more at this quality, as photos edited after the camera are.
    seed : int
        Seed of the dust places and sizes (default 0).

    Returns
    -------
    ndarray of shape (M, N), uint8

    Notes
    -----
    Gradient and dust multiply the light, as a sheet's uneven back-light and specks on it do;
    the geometric truth of :func:`render` is unchanged (a speck changes the edge only where
    it lies on it). JPEG goes through Pillow (libjpeg, 4:2:0 is irrelevant for grey images).
    """
    _check(image.ndim == 2 and image.dtype == np.uint8, "degrade_photo needs a grey uint8 image")
    h, w = image.shape
    out = image.astype(np.float64)
    if gradient:
        th = math.radians(gradient_deg)
        u = (np.arange(w)[None, :] * math.cos(th) + np.arange(h)[:, None] * math.sin(th))
        u = (u - u.min()) / max(float(np.ptp(u)), 1.0)
        out *= 1.0 - gradient * u
    if n_dust:
        rng = np.random.default_rng(seed)
        xs, ys = rng.uniform(0, w - 1, n_dust), rng.uniform(0, h - 1, n_dust)
        rs = rng.uniform(dust_radius_px[0], dust_radius_px[1], n_dust)
        for x, y, r in zip(xs, ys, rs, strict=True):
            k = int(math.ceil(4 * r))
            x0, x1 = max(0, int(x) - k), min(w, int(x) + k + 2)
            y0, y1 = max(0, int(y) - k), min(h, int(y) + k + 2)
            gx = np.arange(x0, x1)[None, :] - x
            gy = np.arange(y0, y1)[:, None] - y
            out[y0:y1, x0:x1] *= 1.0 - dust_depth * np.exp(-0.5 * (gx**2 + gy**2) / r**2)
    img = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    for q in (jpeg_quality, resave_quality):
        if q is None:
            continue
        import io as _io

        from PIL import Image

        buf = _io.BytesIO()
        Image.fromarray(img).save(buf, format="JPEG", quality=int(q))
        buf.seek(0)
        img = np.asarray(Image.open(buf).convert("L")).copy()
    return img


def _border_points(width: int, height: int, step: float = 4.0) -> np.ndarray:
    """Points along the image border (pixel-centre rectangle)."""
    xs = np.linspace(0, width - 1, max(2, int((width - 1) / step) + 1))
    ys = np.linspace(0, height - 1, max(2, int((height - 1) / step) + 1))
    return np.concatenate([
        np.stack([xs, np.zeros_like(xs)], 1),
        np.stack([xs, np.full_like(xs, height - 1)], 1),
        np.stack([np.zeros_like(ys), ys], 1),
        np.stack([np.full_like(ys, width - 1), ys], 1),
    ])


def _quantise(gray: np.ndarray, bit_depth: int, colour: bool) -> np.ndarray:
    if colour:
        gray = gray[..., None] * np.asarray(_TINT_RGB)
    if bit_depth == 16:
        return np.clip(np.rint(gray * (65535.0 / 255.0)), 0, 65535).astype(np.uint16)
    return np.clip(np.rint(gray), 0, 255).astype(np.uint8)


def _longest_run(mask: np.ndarray) -> tuple[int, int] | None:
    """Start and stop (exclusive) of the longest run of True."""
    if not mask.any():
        return None
    m = np.concatenate([[0], mask.astype(np.int8), [0]])
    d = np.diff(m)
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    j = int(np.argmax(stops - starts))
    return int(starts[j]), int(stops[j])


def _edge_truth(
    lens: RadialLens,
    string: int,
    polarity: int,
    line: tuple[float, float, float],
    t_extent: float,
    width: int,
    height: int,
    margin: float,
    inner: tuple[float, float, float, float] | None,
    inner_margin: float,
    centre: np.ndarray,
    ring_r: float | None,
    corner_frame_px: float | None = None,
    sheet_border_px: float | None = None,
) -> EdgeTruth | None:
    a, b, c = line
    origin = centre + (c - centre @ np.array([a, b])) * np.array([a, b])
    tdir = np.array([-b, a])
    dt = 0.2
    for _ in range(6):
        t = np.arange(-t_extent, t_extent + dt, dt)
        ideal = origin + t[:, None] * tdir
        photo = lens.distort(ideal)
        ok = ((photo[:, 0] >= margin) & (photo[:, 0] <= width - 1 - margin)
              & (photo[:, 1] >= margin) & (photo[:, 1] <= height - 1 - margin))
        if inner is not None:
            ok &= ((ideal[:, 0] >= inner[0] + inner_margin)
                   & (ideal[:, 0] <= inner[1] - inner_margin)
                   & (ideal[:, 1] >= inner[2] + inner_margin)
                   & (ideal[:, 1] <= inner[3] - inner_margin))
        if ring_r is not None:
            ok &= np.hypot(photo[:, 0] - centre[0], photo[:, 1] - centre[1]) <= (
                ring_r - inner_margin)
        if corner_frame_px is not None:
            ok &= (ideal[:, 0] + ideal[:, 1]) / math.sqrt(2.0) >= corner_frame_px + inner_margin
        if sheet_border_px is not None:
            ok &= ideal[:, 0] <= width - 1 - sheet_border_px - inner_margin
        run = _longest_run(ok)
        if run is None or run[1] - run[0] < 2:
            return None
        pts = photo[run[0]:run[1]]
        spacing = float(np.max(np.hypot(*np.diff(pts, axis=0).T)))
        if spacing <= 0.25:
            break
        dt *= 0.9 * 0.25 / spacing
    else:
        return None
    rms, ptp = _tls(pts)
    return EdgeTruth(string=string, polarity=polarity, line=(a, b, c), points=pts,
                     t_range=(float(t[run[0]]), float(t[run[1] - 1])), lens=lens,
                     rms_px=rms, ptp_px=ptp)
