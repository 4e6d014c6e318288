"""Photo-quality diagnostics: can the figures of this photo be trusted?

Per photo and per string, each figure with a threshold and a one-line plain-language warning
when it is crossed (``docs/method.md`` has the measurements behind the thresholds):

``snr``
    String contrast over the background noise (grey levels). The harp's 0.02 px needs about
    100 (the 2011 note); below it the edges' noise grows as 1 / SNR.
``edge_blur_px``
    Gaussian sigma of the edges' blur in the photo (pre-filter removed), from the three
    gradient norms around each edge point (:func:`calharp.edges.band_points`).
``blockiness``
    JPEG blocking: mean absolute step between neighbouring pixels across 8x8 block borders
    over the same inside blocks (1 for a photo without blocks).
``clipped_frac``
    Fraction of pixels at the darkest or brightest level (saturated): edges there are cut.
``background_nonuniformity``
    (brightest - darkest) / brightest of the sheet's brightness over the frame (vignetting,
    uneven back-light, a shadow).
``width_variation_px`` (per string)
    RMS variation of the string's width along it (medians in 64 px bins), once its quadratic
    trend (the harp's tilt; the lens's magnification, which changes along a string as the
    square of the distance) is removed: a twisted or fuzzy string, a speck on it, an edge
    that follows a shadow or the vignetting over part of its length.
"""

from __future__ import annotations

from dataclasses import field
from typing import Any

import numpy as np

from ._record import record
from ._stats import median, percentile
from .lines import PIXEL_BLUR_PX, LineParams, string_reach_px, width_variation

__all__ = ["THRESHOLDS", "WIDTH_DETREND_DEG", "PhotoFigures", "Quality", "StringQuality",
           "assess", "steps_warning", "blur_text", "measurable_blur", "blockiness", "photo_figures",
           "unparallel_warning", "HarpDoubt", "harp_doubts"]

#: figure -> (threshold, 'min' or 'max': the figure should be at least / at most the threshold)
#:
#: ``width_variation_px`` (measured, 64 px bins, trend of degree WIDTH_DETREND_DEG removed;
#: before, with a linear trend and 0.15, it fired on most strings of the bundled photo and of
#: any strongly distorted one): clean synthetic harps <= 0.006 px without distortion, <= 0.049
#: under a 40 px barrel (3 seeds, angles 0, 10, 90, 135; 8 px strings at blur 2, noise 3),
#: <= 0.035 under 100-130 px barrels with 12 px strings (0.23-0.28 with a linear trend: the
#: lens's change of magnification); real photos: discorpy's line grid <= 0.041, the bundled
#: harp (SNR 61: the detection noise of the binned medians) 0.074-0.134 on 9 strings. Flagged:
#: the bundled harp's string at the right border (0.45: its width falls from 12 to 5 px,
#: an edge in the dark ring), one edge of a synthetic string bulging by 1 px over a sixth of
#: its length (0.26; 0.6 px: 0.16) or S-bent by 0.5 px (0.34; 0.25 px: 0.17). 0.2 px passes
#: the clean ones with 1.5x margin over the noisiest and flags those. Below SNR 100 the noise
#: of the binned medians grows as 1 / SNR (the SNR warning says so first).
THRESHOLDS: dict[str, tuple[float, str]] = {
    "snr": (100.0, "min"),
    "edge_blur_px": (1.5, "max"),
    "blockiness": (1.3, "max"),
    "clipped_frac": (0.005, "max"),
    "background_nonuniformity": (0.5, "max"),
    "width_variation_px": (0.2, "max"),
}
#: degree of the trend taken off a string's binned width before its variation is measured
WIDTH_DETREND_DEG = 2

#: what to do about each kind of warning: the photo's warnings and the report's verdict say it
ADVICE = {
    "snr": "more light on the sheet, lower ISO, or average several frames",
    "edge_blur_px": "check focus, stop down a little, use a tripod and a timer",
    "blockiness": "save at high quality, or use PNG/TIFF/RAW",
    "clipped_frac": "lower the exposure",
    "background_nonuniformity": "light the sheet evenly",
    "width_variation_px": "a twisted or fuzzy string, dust on it, or an edge in a shadow",
    "unparallel": "a shadow or the vignetting along one edge, or a bent string",
}
_WARN = {
    "snr": "SNR {v:.0f} < {t:.0f}: noisy for sub-pixel work (the harp needs about 100); "
           + ADVICE["snr"],
    "edge_blur_px": "edges blurred (sigma {v:.1f} px > {t:.1f}): " + ADVICE["edge_blur_px"],
    "blockiness": "JPEG blocking ({v:.2f}x steps at 8x8 borders > {t:.2f}): "
                  + ADVICE["blockiness"],
    "clipped_frac": "{p:.1f}% of pixels clipped (> {tp:.1f}%): " + ADVICE["clipped_frac"]
                    + "; edges in saturated areas are cut",
    "background_nonuniformity": "sheet brightness varies by {p:.0f}% (> {tp:.0f}%): uneven "
                                "back-light, vignetting or a shadow; "
                                + ADVICE["background_nonuniformity"],
    "width_variation_px": "width varies by {v:.2f} px along the string (> {t:.2f}): "
                          + ADVICE["width_variation_px"],
}
_UNPARALLEL = ("string near {axis}={pos:.0f}: its two edges are not parallel (width varies by "
               "{v:.2f} px > {t:.2f}, {k:g} edge blurs); left unpaired, not measured as a "
               "string: " + ADVICE["unparallel"])


def measurable_blur(value: float | None) -> float | None:
    """An edge blur as reported: None when below :data:`calharp.lines.PIXEL_BLUR_PX`.

    No sampled edge is sharper than a pixel's own area makes it, so a smaller figure says only
    that the blur is below what the profile can measure (a sharp edge, or a string thin
    enough for its other edge to narrow the profile), not what it is.
    """
    if value is None or not np.isfinite(value) or value < PIXEL_BLUR_PX:
        return None
    return float(value)


def blur_text(value: float | None) -> str:
    """The edge blur in words: ``edge blur 0.42 px``, or why it has no figure."""
    if value is None or not np.isfinite(value):
        return "edge blur not measured (no traced edge long enough)"
    if measurable_blur(value) is None:
        return (f"edge blur below what can be measured (reads under {PIXEL_BLUR_PX:.2f} px, a "
                "pixel's own: sharp edges or thin strings)")
    return f"edge blur {value:.2f} px"


def _blur_dict(value: float | None) -> dict[str, Any]:
    return {"edge_blur_px": _r(measurable_blur(value)),
            "edge_blur_below_measurable": value is not None and bool(np.isfinite(value))
            and measurable_blur(value) is None}


def _blur_from(d: dict[str, Any]) -> float | None:
    # a blur below what can be measured comes back as 0 (still below, still reported so)
    if d.get("edge_blur_px") is None and d.get("edge_blur_below_measurable"):
        return 0.0
    return d.get("edge_blur_px")


def _check(name: str, value: float | None) -> str | None:
    if value is None or not np.isfinite(value):
        return None
    t, kind = THRESHOLDS[name]
    bad = value < t if kind == "min" else value > t
    if not bad:
        return None
    return _WARN[name].format(v=value, t=t, p=100 * value, tp=100 * t)


@record(frozen=True)
class StringQuality:
    """Diagnostics of one string (both edges)."""

    string: int
    snr: float | None
    contrast: float | None
    edge_blur_px: float | None
    width_px: float | None
    width_variation_px: float | None
    clipped_frac: float | None
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"string": self.string, "snr": _r(self.snr), "contrast": _r(self.contrast),
                **_blur_dict(self.edge_blur_px), "width_px": _r(self.width_px),
                "width_variation_px": _r(self.width_variation_px, 4),
                "clipped_frac": _r(self.clipped_frac, 5), "warnings": list(self.warnings)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StringQuality:
        """The inverse of :meth:`to_dict` (figures as rounded there)."""
        return cls(string=int(d["string"]), snr=d["snr"], contrast=d["contrast"],
                   edge_blur_px=_blur_from(d), width_px=d["width_px"],
                   width_variation_px=d["width_variation_px"], clipped_frac=d["clipped_frac"],
                   warnings=list(d.get("warnings", [])))


@record(frozen=True)
class Quality:
    """Diagnostics of one photo; ``warnings`` holds one line per figure that crosses its
    threshold (photo-wide first, then the strings')."""

    snr: float | None
    noise: float | None
    edge_blur_px: float | None
    blockiness: float | None
    clipped_frac: float
    background_nonuniformity: float | None
    strings: list[StringQuality] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    snr_reason: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"snr": _r(self.snr), "snr_reason": self.snr_reason, "noise": _r(self.noise, 3),
                **_blur_dict(self.edge_blur_px), "blockiness": _r(self.blockiness),
                "clipped_frac": _r(self.clipped_frac, 5),
                "background_nonuniformity": _r(self.background_nonuniformity),
                "thresholds": {k: v[0] for k, v in THRESHOLDS.items()},
                "warnings": list(self.warnings),
                "strings": [s.to_dict() for s in self.strings]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Quality:
        """The inverse of :meth:`to_dict` (figures as rounded there; the thresholds are the
        module's)."""
        return cls(snr=d["snr"], noise=d["noise"], edge_blur_px=_blur_from(d),
                   blockiness=d["blockiness"], clipped_frac=d["clipped_frac"],
                   background_nonuniformity=d["background_nonuniformity"],
                   strings=[StringQuality.from_dict(x) for x in d.get("strings", [])],
                   warnings=list(d.get("warnings", [])), snr_reason=d.get("snr_reason"))

    def snr_text(self) -> str:
        """The SNR in words: ``SNR 64``, or why it was not measured."""
        if self.snr is not None:
            return f"SNR {self.snr:.0f}"
        return f"SNR not measured ({self.snr_reason or 'no figure'})"


def _r(v: float | None, nd: int = 3) -> float | None:
    return None if v is None or not np.isfinite(v) else round(float(v), nd)


def blockiness(gray: np.ndarray, *, step: int = 4) -> float | None:
    """JPEG blocking: mean |step| across 8x8 block borders over the mean inside blocks.

    Parameters
    ----------
    gray : ndarray of shape (M, N)
    step : int, optional
        Every ``step``-th row (column) is used.

    Returns
    -------
    float or None
        About 1 without blocks, larger with them (the larger of the horizontal and vertical
        figures); None on photos smaller than 32 px.

    Examples
    --------
    >>> import numpy as np
    >>> flat = np.random.default_rng(0).normal(100, 2, (64, 64))
    >>> blocks = flat + np.kron(np.random.default_rng(1).normal(0, 3, (8, 8)), np.ones((8, 8)))
    >>> bool(blockiness(flat) < 1.1), bool(blockiness(blocks) > 1.5)
    (True, True)
    """
    g = np.asarray(gray, dtype=np.float32)
    if min(g.shape) < 32:
        return None
    out = []
    # steps between columns along every step-th row, then between rows along every step-th
    # column (no transposed copy); steps 7 -> 8, 15 -> 16, ... cross the block borders
    along_rows = np.abs(np.diff(g[::step], axis=1))
    along_cols = np.abs(np.diff(g[:, ::step], axis=0))
    for d, cross in ((along_rows, along_rows[:, 7::8]), (along_cols, along_cols[7::8])):
        total, border_sum = float(d.sum(dtype=np.float64)), float(cross.sum(dtype=np.float64))
        border = border_sum / cross.size
        inside = (total - border_sum) / max(d.size - cross.size, 1)
        out.append(float(border / max(inside, 1e-6)))
    return max(out)


def _nonuniformity(gray: np.ndarray) -> float | None:
    """(brightest - darkest) / brightest of the sheet over blocks of about 1/8 of the frame."""
    h, w = gray.shape
    if min(h, w) < 64:
        return None
    small = gray[:: max(1, h // 256), :: max(1, w // 256)]
    # 8 x 8 blocks of equal size (the last few rows and columns left out)
    bh, bw = small.shape[0] // 8, small.shape[1] // 8
    blocks = np.asarray(small[: 8 * bh, : 8 * bw], dtype=np.float64).reshape(8, bh, 8, bw)
    # the sheet is the bright side: a high percentile of each block
    lev = percentile(blocks.transpose(0, 2, 1, 3).reshape(64, bh * bw), 90, axis=1)
    top = float(lev.max())
    return float((top - lev.min()) / top) if top > 0 else None


def _noise(gray: np.ndarray) -> float | None:
    """Robust pixel noise (grey levels): Immerkaer's mask on every 4th row and column.

    The mixed fourth difference vanishes on flat areas, smooth shading and straight vertical
    or horizontal edges; exactly flat (clipped, blank) places are left out. Its response to
    white noise of deviation sigma has deviation 6 sigma.
    """
    g = np.asarray(gray, dtype=np.float32)
    if min(g.shape) < 8:
        return None
    rows = g[1:-3:4] - 2.0 * g[2:-2:4] + g[3:-1:4]
    probe = np.abs(rows[:, 1:-3:4] - 2.0 * rows[:, 2:-2:4] + rows[:, 3:-1:4])
    probe = probe[probe > 1e-3]
    return float(1.4826 * median(probe) / 6.0) if probe.size else None


def _sample(gray: np.ndarray, pts: np.ndarray) -> np.ndarray:
    h, w = gray.shape
    c = np.minimum(np.maximum(np.rint(pts[:, 0]).astype(np.int64), 0), w - 1)
    r = np.minimum(np.maximum(np.rint(pts[:, 1]).astype(np.int64), 0), h - 1)
    return gray[r, c].astype(np.float64)


def _string(gray: np.ndarray, k: int, a: Any, b: Any, blur: float | None, noise: float | None,
            clipped: np.ndarray | None) -> StringQuality:
    """Diagnostics of string ``k`` from its two edges ``a`` and ``b`` (RawLine-like)."""
    from .straightness import tls_fit

    fa = tls_fit(a.points[:: max(1, len(a.points) // 500)])
    sa, pa = fa.coordinates(a.points)
    sb, pb = fa.coordinates(b.points)
    lo, hi = max(sa.min(), sb.min()), min(sa.max(), sb.max())
    width = wvar = snr = contrast = clip = None
    if hi - lo > 64:
        oa, ob = np.argsort(sa), np.argsort(sb)
        # the width in bins of 64 px, and its variation along the string
        # (the binned widths are those the pairing computed when it checked the string)
        known = getattr(a, "width", None)
        prof = known if known is not None and known is getattr(b, "width", None) else None
        width, wvar = width_variation(a.points, b.points, detrend_deg=WIDTH_DETREND_DEG,
                                      profile=prof)
        s = np.arange(lo, hi, 2.0)
        ya = np.interp(s, sa[oa], pa[oa])
        yb = np.interp(s, sb[ob], pb[ob])
        mid = 0.5 * (ya + yb)
        half = 0.5 * np.abs(yb - ya)
        reach = half + 3.0 * (blur or 1.0) + 3.0
        sgn = np.sign(median(yb - ya))

        def at(off: np.ndarray) -> np.ndarray:
            return fa.centroid + s[:, None] * fa.direction + off[:, None] * fa.normal

        inside = _sample(gray, at(mid))
        outside = np.concatenate([_sample(gray, at(mid - sgn * reach)),
                                  _sample(gray, at(mid + sgn * reach))])
        contrast = float(abs(median(outside) - median(inside)))
        if noise:
            snr = contrast / noise
        if clipped is not None:
            clip = float(np.mean(np.concatenate([_sample(clipped, at(mid)),
                                                 _sample(clipped, at(mid + sgn * reach)),
                                                 _sample(clipped, at(mid - sgn * reach))])))
    sq = dict(snr=snr, edge_blur_px=blur, width_variation_px=wvar, clipped_frac=clip)
    warnings = [w for n, v in sq.items() if (w := _check(n, v)) is not None]
    return StringQuality(string=k, snr=snr, contrast=contrast, edge_blur_px=blur,
                         width_px=width, width_variation_px=wvar, clipped_frac=clip,
                         warnings=warnings)


def unparallel_warning(points: np.ndarray, variation: float, limit: float,
                       ratio: float) -> str:
    """The warning for a string left unpaired because its edges are not parallel.

    Parameters
    ----------
    points : ndarray of shape (N, 2)
        Points of its two edges, photo pixels: the string is named by its place (x for a
        string closer to vertical, y for one closer to horizontal).
    variation, limit : float
        Its width variation and the limit it crossed, px.
    ratio : float
        That limit in edge blurs (``LineParams.max_width_variation``).
    """
    from .straightness import tls_fit

    pts = np.asarray(points, dtype=np.float64)
    d = tls_fit(pts[:: max(1, len(pts) // 500)]).direction
    k = 0 if abs(d[1]) >= abs(d[0]) else 1
    return _UNPARALLEL.format(axis="xy"[k], pos=float(median(pts[:, k])), v=variation,
                              t=limit, k=ratio)


@record(frozen=True, eq=False)
class PhotoFigures:
    """The figures of a photo that do not depend on its strings (:func:`photo_figures`).

    Attributes
    ----------
    noise : float or None
        Robust pixel noise, grey levels.
    clipped_frac : float
        Fraction of pixels at 0 or 255.
    clipped_map : ndarray of uint8 or None
        1 at those pixels (None when there are none).
    blockiness : float or None
        :func:`blockiness`.
    nonuniformity : float or None
        Back-light non-uniformity of the sheet.
    """

    noise: float | None
    clipped_frac: float
    clipped_map: np.ndarray | None
    blockiness: float | None
    nonuniformity: float | None


def photo_figures(gray: np.ndarray, value_range: tuple[float, float] | None = None
                  ) -> PhotoFigures:
    """Noise, clipping, blockiness and back-light non-uniformity of a photo.

    Parameters
    ----------
    gray : ndarray of shape (M, N)
        The photo, grey levels 0..255.
    value_range : (float, float), optional
        Its smallest and largest grey levels, when already known.

    Returns
    -------
    PhotoFigures

    Notes
    -----
    Whole-photo array operations only (numpy releases the GIL in them), so that
    :func:`calharp.pipeline.measure_image` can compute them in a thread while it traces the
    strings.
    """
    lo, hi = (float(gray.min()), float(gray.max())) if value_range is None else value_range
    clipped_map = None
    clipped = 0.0
    if hi >= 254.5 or lo <= 0.5:
        clipped_map = ((gray >= 254.5) | (gray <= 0.5)).astype(np.uint8)
        clipped = float(clipped_map[::2, ::2].mean())
    return PhotoFigures(noise=_noise(gray), clipped_frac=clipped, clipped_map=clipped_map,
                        blockiness=blockiness(gray), nonuniformity=_nonuniformity(gray))


def steps_warning(steps: list[Any]) -> str | None:
    """The one warning naming a photo's step edges refused as lines (None without any).

    Parameters
    ----------
    steps : list of RefusedLine
        Those whose reason is a step, with their ends in photo pixels.
    """
    if not steps:
        return None
    where = "; ".join(f"({r.start[0]:.0f}, {r.start[1]:.0f})-({r.end[0]:.0f}, {r.end[1]:.0f})"
                      for r in steps)
    n = len(steps)
    return (f"{n} step edge{'s' if n != 1 else ''} refused as line{'s' if n != 1 else ''} "
            f"(the two sides differ: a frame, a shadow, the sheet's border or the vignetting's "
            f"fall-off, no string's edge): {where}")


def assess(gray: np.ndarray, lines: list[Any], *, blur_of: dict[int, float] | None = None,
           blur: float | None = None, unparallel: list[str] | None = None,
           photo: PhotoFigures | None = None, steps: list[Any] | None = None) -> Quality:
    """Diagnostics of a photo and of its strings.

    Parameters
    ----------
    gray : ndarray of shape (M, N)
        The photo, grey levels 0..255.
    lines : list of RawLine
        Its measured edges, with ``string`` and ``polarity`` set.
    blur_of : dict, optional
        Edge blur (px) of each string.
    blur : float, optional
        Edge blur of the photo.
    unparallel : list of str, optional
        One warning per string left unpaired because its edges are not parallel
        (:func:`unparallel_warning`), added after the strings' own.
    steps : list of RefusedLine, optional
        The step edges refused as lines, named in one warning (:func:`steps_warning`).
    photo : PhotoFigures, optional
        Its :func:`photo_figures`, when already computed.

    Returns
    -------
    Quality
    """
    if photo is None:
        photo = photo_figures(gray)
    noise, clipped, clipped_map = photo.noise, photo.clipped_frac, photo.clipped_map
    block, nonu = photo.blockiness, photo.nonuniformity
    strings = []
    by: dict[int, dict[int, Any]] = {}
    for ln in lines:
        if ln.string is not None:
            cur = by.setdefault(ln.string, {})
            if ln.polarity not in cur or ln.length_px > cur[ln.polarity].length_px:
                cur[ln.polarity] = ln
    for k in sorted(by):
        if set(by[k]) == {-1, 1}:
            strings.append(_string(gray, k, by[k][1], by[k][-1],
                                   (blur_of or {}).get(k, blur), noise, clipped_map))
    snrs = [s.snr for s in strings if s.snr is not None]
    snr = float(median(snrs)) if snrs else None
    reason = None
    if snr is None:
        reason = ("the photo's noise could not be measured" if not noise
                  else "no string with both edges found: it is the contrast across a string"
                  if not strings else "no string long enough for its contrast")
    figs = dict(snr=snr, edge_blur_px=blur, blockiness=block, clipped_frac=clipped,
                background_nonuniformity=nonu)
    warnings = [w for n, v in figs.items() if (w := _check(n, v)) is not None]
    for s in strings:
        warnings += [f"string {s.string}: {w}" for w in s.warnings
                     if w.split(" ")[0] not in {"SNR", "edges"}]
    warnings += list(unparallel or [])
    if (sw := steps_warning(list(steps or []))) is not None:
        warnings.append(sw)
    return Quality(snr=snr, noise=noise, edge_blur_px=blur, blockiness=block,
                   clipped_frac=clipped, background_nonuniformity=nonu, strings=strings,
                   warnings=warnings, snr_reason=reason)


@record(frozen=True)
class HarpDoubt:
    """A sign that a measured photo may not be a harp photo (:func:`harp_doubts`).

    Attributes
    ----------
    code : {"few_strings", "short_lines"}
        Fewer than 2 strings with both edges found; or the longest line under half the
        frame's smaller side.
    path : str or None
        The photo.
    figures : dict
        ``few_strings``: ``n_paired`` (strings with both edges), ``n_lines``,
        ``string_reach_px`` (the widest string the pairing takes by default);
        ``short_lines``: ``longest_px``, ``side_px`` (the frame's smaller side).
    """

    code: str
    path: str | None
    figures: dict[str, float]


def harp_doubts(result: Any) -> list[HarpDoubt]:
    """Why a measured photo may not be a harp photo (empty when it looks like one).

    A harp photo shows several strings, each a pair of opposite edges, crossing most of the
    frame. Two signs that the lines are something else (a portrait's stray edges, a door
    frame): fewer than 2 strings whose two edges were paired, and lines much shorter than the
    frame (the longest below half of the frame's smaller side). Either is a doubt: the
    figures describe those lines, not a lens.

    Parameters
    ----------
    result : ImageResult

    Returns
    -------
    list of HarpDoubt
    """
    if result.error is not None or not result.lines:
        return []
    out = []
    strings = {ln.string for ln in result.lines if ln.string is not None}
    paired = [s for s in strings
              if {ln.polarity for ln in result.lines if ln.string == s} >= {-1, 1}]
    if len(paired) < 2:
        reach = string_reach_px(LineParams(), (result.height or 0, result.width or 0))
        out.append(HarpDoubt("few_strings", result.path,
                             {"n_paired": len(paired), "n_lines": len(result.lines),
                              "string_reach_px": reach}))
    longest = max(ln.length_px for ln in result.lines)
    side = min(result.width or 0, result.height or 0)
    if side and longest < 0.5 * side:
        out.append(HarpDoubt("short_lines", result.path,
                             {"longest_px": float(longest), "side_px": side}))
    return out
