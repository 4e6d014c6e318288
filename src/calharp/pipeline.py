"""The measurement of one photo: photo -> strings -> sub-pixel edges in their bands -> traced
lines -> smoothed points -> figures (:func:`measure_image`), and the same figures again for
lines corrected by a model (:func:`remeasure`). Batches of photos are run by
:func:`calharp.batch.measure`.

Coordinates: (0, 0) is the centre of the top-left pixel, x to the right, y down.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, field, fields, replace
from typing import Any

import numpy as np

from ._record import record
from ._stats import median
from .edges import band_points, edge_blur_px
from .io import DEFAULT_MAX_PIXELS, ImageData, InputError, as_image_data
from .lines import LineParams, RawLine, build_lines, min_length_for
from .profiles import BarJob, fit_bars, may_need_bar_fit, needs_bar_fit
from .quality import assess, photo_figures, unparallel_warning
from .ranges import OPEN_LOW, PARAM_RANGES
from .results import ImageResult, LineResult, RefusedLine, flag_outliers
from .straightness import (
    flag_noisy_strings,
    separate_noise,
    smooth_points,
    smoothing_covariance,
    tls_fit,
)
from .strings import group_segments
from .support import detect_segments
from .trace import (
    TraceParams,
    band_half_width,
    band_mask,
    sample_tiles,
    strong_blur,
    trace_all,
)

__all__ = ["MeasureParams", "measure_image", "remeasure", "remeasure_all", "NoLinesError",
           "split_strings", "string_angles", "string_centres", "edge_blur"]


#: Edge blur (Gaussian sigma, px) above which the automatic pre-filter follows the blur.
BLURRED_EDGE_PX = 1.5


class NoLinesError(InputError):
    """The photo holds no usable string edge."""


@record(frozen=True)
class MeasureParams:
    """Every parameter of a measurement, with its default.

    Attributes
    ----------
    t : float
        Smoothing and sub-sampling factor (Gaussian sigma 0.8 sqrt(t^2 - 1)); 30 as DistCorr.
    m : int
        Over-sampling of the uniform re-sampling step.
    sigma : float or None
        Gaussian pre-filter of the edge detector, pixels. None (default): 1 px, or, on photos
        whose edges are blurred more than ``BLURRED_EDGE_PX`` (the edge blur measured on the
        traced edges at 1 px), that blur, up to 3 px: a pre-filter matched to a broad edge
        keeps the noise from moving its maximum (measured in ``docs/method.md``).
    variant : str
        Devernay sub-pixel variant: 'ipol' (default, more accurate) or 'seed'.
    vertex : str
        Offset from the three gradient norms: 'gaussian' (default, parabola through their
        logarithms, free of pixel-locking bias) or 'parabola' (Devernay's).
    low, high : float or None
        Thresholds on the gradient norm (units 0..255 per pixel): edge points need ``low``
        (automatic when None: 3 times the noise of a gradient component), a traced edge a
        median norm of ``high`` (none when None: LSD validated the string).
    lsd_scale : float or None
        LSD's working scale relative to the photo, where strings are first found (automatic when
        None: LSD's 0.8 on the photo reduced 4 times from 1.5 Mpx, see
        :func:`calharp.support.detect_segments`).
    lsd_density : float
        LSD's density threshold.
    lines : LineParams
        Tracing, rejection and pairing of lines.
    channel : str or None
        Colour channel ('r', 'g', 'b'), luminance when None.
    max_pixels : int
        Largest photo accepted.
    """

    t: float = 30.0
    m: int = 1
    sigma: float | None = None
    variant: str = "ipol"
    vertex: str = "gaussian"
    low: float | None = None
    high: float | None = None
    lsd_scale: float | None = None
    lsd_density: float = 0.7
    lines: LineParams = field(default_factory=LineParams)
    channel: str | None = None
    max_pixels: int = DEFAULT_MAX_PIXELS

    def __post_init__(self) -> None:
        for name, (lo, hi) in PARAM_RANGES.items():
            v = getattr(self, name)
            if v is None and name in _OPTIONAL:
                continue
            _check_number(name, v, lo, hi, integer=name in ("m", "max_pixels"))
        for name, allowed in (("variant", ("ipol", "seed")), ("vertex", ("gaussian", "parabola")),
                              ("channel", (None, "r", "g", "b"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} should be one of {allowed}, got "
                                 f"{getattr(self, name)!r}")
        if not isinstance(self.lines, LineParams):
            raise TypeError(f"lines should be a LineParams, got {type(self.lines).__name__}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MeasureParams:
        """The parameters `to_dict` wrote (``lines`` as a dictionary of `LineParams`).

        Raises
        ------
        ValueError
            For a key that is no parameter (a file of another version or tool), naming it;
            the values are checked as the constructor checks them.
        """
        known = {f.name for f in fields(cls)}
        line_known = {f.name for f in fields(LineParams)}
        lines = d.get("lines", {})
        if not isinstance(lines, dict):
            raise TypeError(f"lines should be a dictionary, got {type(lines).__name__}")
        unknown = sorted(set(d) - known) + sorted(f"lines.{k}" for k in set(lines) - line_known)
        if unknown:
            raise ValueError(f"not a measurement parameter: {', '.join(unknown)}")
        return cls(**{**d, "lines": LineParams(**lines)})


_OPTIONAL = ("sigma", "low", "high", "lsd_scale")
_OPEN_LOW = OPEN_LOW


def _check_number(name: str, v: Any, lo: float, hi: float, *, integer: bool = False) -> None:
    import math
    import numbers

    kind = numbers.Integral if integer else numbers.Real
    if isinstance(v, bool) or not isinstance(v, kind):
        raise TypeError(f"{name} should be a {'whole ' if integer else ''}number, got "
                        f"{type(v).__name__} {v!r}")
    x = float(v)
    low_ok = x > lo if name in _OPEN_LOW else x >= lo
    if not (math.isfinite(x) and low_ok and x <= hi):
        sign = ">" if name in _OPEN_LOW else ">="
        raise ValueError(f"{name} should be {sign} {lo:g} and <= {hi:g}, got {v!r}")


Corrector = Callable[[np.ndarray], np.ndarray]


def _corrector(model: Any) -> Corrector | None:
    if model is None:
        return None
    if callable(model) and not hasattr(model, "undistort"):
        return model
    return model.undistort


def _line_result(k: int, string: int | None, polarity: int, pts: np.ndarray, length: float,
                 p: MeasureParams, correct: Corrector | None) -> LineResult:
    if correct is not None:
        pts = correct_all([pts], correct)[0]
    sm = smooth_points(pts, t=p.t, m=p.m)
    raw_fit = tls_fit(pts)
    fit = tls_fit(sm) if len(sm) >= 2 else raw_fit
    return LineResult(
        id=k, string=string, polarity=polarity, n_points=len(pts), length_px=float(length),
        angle_deg=fit.angle_deg, rms_px=fit.rms_px, rms_raw_px=raw_fit.rms_px,
        max_px=fit.max_px, peak_to_peak_px=fit.peak_to_peak_px, points=sm, raw_points=pts,
        residuals_px=fit.residuals_px,
    )


#: an angle this close below 180 degrees reads 180.0 once rounded (JSON keeps 4 decimals)
_ANGLE_TOP_DEG = 180.0 - 5e-5
#: how far below 0 a string's edge may fall and still read 0 (a string lying across the horizontal)
_ANGLE_FOLD_DEG = 0.1


def string_angles(lines: list[LineResult]) -> list[LineResult]:
    """The lines with the angles of each string's edges and centre line wrapped together.

    Each line's ``angle_deg`` is its own modulo 180; here those of one string (same
    ``string``) are taken within 90 degrees of its longest line's, then shifted together into
    [0, 180), so that the two edges of a near-horizontal string read 0.002 and 0.004 rather
    than 0.002 and 179.998. Where a string lies across the horizontal (one edge just above it,
    the other just below: the angles cannot all be in [0, 180) then), those less than
    ``_ANGLE_FOLD_DEG`` below 0 read 0; an angle that would round to 180 reads 0 too.

    Parameters
    ----------
    lines : list of LineResult

    Returns
    -------
    list of LineResult
        The same lines in the same order (new objects where an angle changed).
    """
    groups: dict[Any, list[int]] = {}
    for i, ln in enumerate(lines):
        groups.setdefault(ln.string if ln.string is not None else ("line", i), []).append(i)
    out = list(lines)
    for idx in groups.values():
        a = np.array([lines[i].angle_deg for i in idx], dtype=np.float64) % 180.0
        ref = a[int(np.argmax([lines[i].length_px for i in idx]))]
        a = ref + (a - ref + 90.0) % 180.0 - 90.0
        if a.max() >= _ANGLE_TOP_DEG:
            a -= 180.0
        if a.min() < 0.0:
            a = np.where(a > -_ANGLE_FOLD_DEG, np.maximum(a, 0.0), a % 180.0)
        a = np.where(a >= _ANGLE_TOP_DEG, 0.0, a)
        for i, v in zip(idx, a, strict=True):
            if v != lines[i].angle_deg:
                out[i] = replace(lines[i], angle_deg=float(v))
    return out


def string_centres(lines: list[tuple[int | None, int, np.ndarray]]
                   ) -> list[tuple[int, np.ndarray]]:
    """Centre lines of the strings: the mid-line of each string's two edges.

    Parameters
    ----------
    lines : list of (string, polarity, points)
        Edge lines with their string index and ordered points (photo pixels).

    Returns
    -------
    list of (string, points)
        For each string with an edge of each polarity (the longest of each when an edge comes
        in pieces), the midpoints of the two edges where both exist, ordered along the string.

    Notes
    -----
    Both edges are expressed in the frame of the first edge's TLS line (abscissa s along it,
    offset across it); the offsets are interpolated at the first edge's abscissae and averaged.
    Cutting two nearly parallel curves by a line at a small angle to their normal gives the
    midpoint of the centre curve to first order.
    """
    by: dict[int, dict[int, np.ndarray]] = {}
    for string, pol, pts in lines:
        if string is None:
            continue
        cur = by.setdefault(string, {})
        if pol not in cur or len(pts) > len(cur[pol]):
            cur[pol] = pts
    out = []
    for string in sorted(by):
        pair = by[string]
        if set(pair) != {-1, 1}:
            continue
        a, b = pair[1], pair[-1]
        f = tls_fit(a)
        sa, pa = f.coordinates(a)
        sb, pb = f.coordinates(b)
        oa, ob = np.argsort(sa), np.argsort(sb)
        lo, hi = max(sa.min(), sb.min()), min(sa.max(), sb.max())
        s = np.sort(sa[(sa >= lo) & (sa <= hi)])
        if len(s) < 10:
            continue
        mid = 0.5 * (np.interp(s, sa[oa], pa[oa]) + np.interp(s, sb[ob], pb[ob]))
        out.append((string, f.centroid + s[:, None] * f.direction + mid[:, None] * f.normal))
    return out


def correct_all(point_sets: Sequence[np.ndarray], correct: Corrector | None,
                where: str | None = None) -> list[np.ndarray]:
    """Every set of photo points corrected in one call (an implicit model, OpenCV's Newton,
    then solves them together from a start interpolated on a coarse grid); the sets as given
    without a model.

    Raises
    ------
    InputError
        Some points cannot be corrected (NaN: a map that cannot be inverted there), counted.
    """
    sets = [np.asarray(q, dtype=np.float64) for q in point_sets]
    if correct is None or not sets:
        return sets
    flat = np.asarray(correct(np.concatenate(sets)), dtype=np.float64)
    # every value finite, at once (a reduction over the rows of an (N, 2) array is slow)
    if not np.isfinite(flat).all():
        bad = ~np.all(np.isfinite(flat), axis=1)
        from .io import InputError

        raise InputError(
            f"{where or 'the photo'}: the model cannot correct {int(bad.sum())} of {len(flat)} "
            f"edge points of its {len(sets)} lines (its map cannot be inverted there: not a "
            "correction of this photo); use another model or fewer terms")
    return np.split(flat, np.cumsum([len(q) for q in sets])[:-1])


def split_strings(lines: list[LineResult], centres: list[LineResult], p: MeasureParams
                  ) -> list[LineResult]:
    """The centre lines with each string's noise split (``split``) from its two edges.

    The longest edge of each polarity of a string (as :func:`string_centres` takes) gives
    its smoothed points to :func:`calharp.straightness.separate_noise`, with the covariance
    the smoothing gives their noise (:func:`calharp.straightness.smoothing_covariance`).
    A string whose noise is far above the photo's others is marked ``left_out`` of the
    pooled figures (:func:`calharp.straightness.flag_noisy_strings`).
    """
    by: dict[int, dict[int, LineResult]] = {}
    for ln in lines:
        if ln.string is None or ln.polarity == 0:
            continue
        cur = by.setdefault(ln.string, {})
        if ln.polarity not in cur or ln.n_points > cur[ln.polarity].n_points:
            cur[ln.polarity] = ln
    splits = []
    for c in centres:
        pair = by.get(c.string) if c.string is not None else None
        split = None
        if pair is not None and set(pair) == {-1, 1}:
            a, b = pair[1], pair[-1]
            cov = smoothing_covariance(a.raw_points, t=p.t, m=p.m)
            if len(cov) == len(a.points):
                split = separate_noise(a.points, b.points, cov=cov)
        splits.append(split)
    return [replace(c, split=sp)
            for c, sp in zip(centres, flag_noisy_strings(splits), strict=True)]


def remeasure(result: ImageResult, model: Any, params: MeasureParams | None = None
              ) -> ImageResult:
    """The figures of an already measured photo after correcting its edge points by a model.

    The raw edge points of each line (in photo pixels, uncorrected) go through ``model`` and the
    same smoothing and straightness as :func:`measure_image` with ``model=``, without detecting
    the edges again.

    Parameters
    ----------
    result : ImageResult
        A measurement made without a model.
    model : object with ``undistort(xy)`` or a callable
    params : MeasureParams, optional
        Smoothing parameters (``t``, ``m``); those of the measurement by default.

    Returns
    -------
    ImageResult
    """
    return remeasure_all([result], model, params)[0]


def remeasure_all(results: Sequence[ImageResult], model: Any, params: MeasureParams | None = None
                  ) -> list[ImageResult]:
    """:func:`remeasure` of several results, each line corrected and smoothed once.

    Results may share lines (a photo, and the same photo with only the lines a fit kept): a
    line object found in several of them (as an edge or as a centre line) goes through
    ``model`` and the smoothing once, and each result gets what :func:`remeasure` would give it
    alone (the angles, outlier flags and noise splits are worked out per result).

    Parameters
    ----------
    results : sequence of ImageResult
        Measurements made without a model.
    model : object with ``undistort(xy)`` or a callable
    params : MeasureParams, optional
        Smoothing parameters (``t``, ``m``); those of the measurement by default.

    Returns
    -------
    list of ImageResult
        One per result, in order.
    """
    p = params or MeasureParams()
    correct = _corrector(model)
    # keyed by the line object and the polarity given; the object is kept so its id stays its own
    todo: dict[tuple[int, int], tuple[LineResult, int]] = {}
    for r in results:
        for ln, polarity in [(ln, ln.polarity) for ln in r.lines] + [(ln, 0) for ln in r.centres]:
            todo.setdefault((id(ln), polarity), (ln, polarity))
    where = ", ".join(sorted({str(r.path) for r in results if r.path})) or None
    raw = correct_all([ln.raw_points for ln, _ in todo.values()], correct, where)
    done = {key: _line_result(ln.id, ln.string, polarity, pts, ln.length_px, p, None)
            for (key, (ln, polarity)), pts in zip(todo.items(), raw, strict=True)}
    return [_remeasured(r, [done[(id(ln), ln.polarity)] for ln in r.lines],
                        [done[(id(ln), 0)] for ln in r.centres], p) for r in results]


def _remeasured(result: ImageResult, lines: list[LineResult], centres: list[LineResult],
                p: MeasureParams) -> ImageResult:
    both = string_angles(lines + centres)
    lines, centres = both[: len(lines)], both[len(lines):]
    centres = flag_outliers(split_strings(lines, centres, p))
    lines = flag_outliers(lines)
    return ImageResult(path=result.path, width=result.width, height=result.height, lines=lines,
                       error=result.error, n_edge_points=result.n_edge_points,
                       n_segments=result.n_segments, centres=centres, refused=result.refused,
                       string_polarity=result.string_polarity, sigma_px=result.sigma_px)


def edge_blur(pts: Any, traced: list, sigma: float) -> float | None:
    """The photo's edge blur (Gaussian sigma, px, pre-filter removed) on its traced edges.

    The median over the points of the strongest edges of the profile sigma measured by
    :func:`calharp.edges.band_points`, less the pre-filter in quadrature; None without edges.
    """
    strong = [e for e in traced if e.length_px >= 100]
    if not strong:
        return None
    return edge_blur_px(np.concatenate([pts.sigma_px[e.index] for e in strong]), sigma)


_POOL: tuple[int, ThreadPoolExecutor] | None = None


def _background() -> ThreadPoolExecutor:
    """One worker thread of the process, for work that overlaps a measurement.

    A new one in a forked child (the parent's thread does not exist there).
    """
    global _POOL
    if _POOL is None or _POOL[0] != os.getpid():
        _POOL = (os.getpid(), ThreadPoolExecutor(max_workers=1, thread_name_prefix="calharp"))
    return _POOL[1]


def measure_image(
    image: np.ndarray | str | os.PathLike | ImageData,
    params: MeasureParams | None = None,
    *,
    model: Any = None,
) -> ImageResult:
    """Measure the straightness of the string edges of one photo.

    Parameters
    ----------
    image : ndarray, path or ImageData
        The photo (gray or RGB array, any of PNG/JPEG/TIFF/PGM/RAW on disk).
    params : MeasureParams, optional
    model : object with ``undistort(xy)`` or a callable, optional
        A distortion correction applied to the raw edge points before smoothing, so the
        figures are those of the corrected lines (no image resampling).

    Returns
    -------
    ImageResult

    Raises
    ------
    InputError
        The photo cannot be read, is blank, or holds no string edge (:class:`NoLinesError`).

    Notes
    -----
    Strings first (``docs/method.md``): LSD on the photo reduced 4 times proposes segments,
    which :func:`calharp.strings.group_segments` chains into whole edge curves; Devernay's
    sub-pixel points are computed only in a band around each (:func:`calharp.edges.band_points`),
    traced along the whole string (:func:`calharp.trace.trace_all`), then paired into strings
    and numbered (:func:`calharp.lines.build_lines`); the edges of thin or sharp strings are
    then fitted with the model of a blurred bar (:func:`bar_edges`).
    """
    if params is not None and not isinstance(params, MeasureParams):
        raise TypeError(f"params should be a MeasureParams, got {type(params).__name__}")
    p = params or MeasureParams()
    tm: dict[str, float] = {}
    t0 = time.perf_counter()
    img = as_image_data(image, channel=p.channel, max_pixels=p.max_pixels)
    name = img.path or "<array>"
    gray = img.gray
    if gray.size == 0 or min(gray.shape) < 16:
        raise InputError(f"{name}: image too small ({gray.shape[1]}x{gray.shape[0]})")
    lo, hi = float(np.min(gray)), float(np.max(gray))
    if hi - lo < 1.0:
        raise InputError(f"{name}: the image is uniform (all pixels near {lo:.0f}); no strings")
    tm["read"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    # the check of LSD's reduction, then the photo's own diagnostics (whole-photo array and
    # OpenCV operations, which release the GIL) in a thread while the strings are found and
    # traced
    segs, factor = detect_segments(gray, scale=p.lsd_scale, density_th=p.lsd_density,
                                   executor=_background())
    figures = _background().submit(photo_figures, gray, (lo, hi))
    curves = group_segments(segs, gray.shape, work_px=float(factor))
    tm["strings"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    # the shortest line, at most a third of a small photo's smaller side
    lparams = replace(p.lines, min_length_px=min_length_for(p.lines, gray.shape))
    tp = TraceParams(max_gap_px=p.lines.max_gap_px, min_length_px=lparams.min_length_px,
                     border_px=p.lines.border_px)
    mask = band_mask(curves, gray.shape, band_half_width(factor, tp))
    sigma = 1.0 if p.sigma is None else p.sigma
    blur = None
    if p.sigma is None:
        # the edges' blur, from a sample of the bands (one 64 px tile in 8): a pre-filter
        # matched to a broad edge keeps the noise from moving its maximum
        probe = band_points(gray, sample_tiles(mask), sigma=sigma, low=p.low,
                            variant=p.variant, vertex=p.vertex)
        blur = strong_blur(probe.sigma_px, probe.strength, sigma)
        if blur is not None and blur > BLURRED_EDGE_PX:
            sigma = float(min(3.0, round(4 * blur) / 4))
    pts = band_points(gray, mask, sigma=sigma, low=p.low, variant=p.variant, vertex=p.vertex)
    traced = trace_all(pts, curves, gray.shape, float(factor), tp)
    measured_blur = edge_blur(pts, traced, sigma)
    blur = measured_blur if measured_blur is not None else blur
    del mask
    tm["edges"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    # LSD validated the strings a contrario and the tracing keeps an edge's strong points:
    # a floor on the edges' strength only when asked for
    high = 0.0 if p.high is None else p.high
    raw = [RawLine(points=e.points, grad=e.grad, direction=-e.sense * e.curve.axis,
                   length_px=e.length_px, gaps_px=e.gaps_px,
                   blur_px=edge_blur_px(pts.sigma_px[e.index], sigma))
           for e in traced if median(pts.strength[e.index]) >= high]
    unparallel: list[tuple[list[RawLine], float, float]] = []
    refused_raw: list[tuple[RawLine, str]] = []
    raw_lines, polarity = build_lines(raw, gray.shape, lparams, unparallel=unparallel,
                                      gray=gray, refused=refused_raw)
    refused = [_refused(rl, why, img) for rl, why in refused_raw]
    blur_of: dict[int, list[float]] = {}
    for rl in raw_lines:
        if rl.string is not None and rl.blur_px is not None:
            blur_of.setdefault(rl.string, []).append(rl.blur_px)
    dropped = [unparallel_warning(np.concatenate([ln.points for ln in edges]) * img.scale
                                  + img.offset, var * img.scale, limit * img.scale,
                                  p.lines.max_width_variation)
               for edges, var, limit in unparallel]
    quality = assess(gray, raw_lines, blur=blur, photo=figures.result(),
                     blur_of={k: float(np.mean(v)) for k, v in blur_of.items()},
                     unparallel=dropped, steps=[r for r in refused if r.kind == "step"])
    tm["lines"] = time.perf_counter() - t1
    if not raw_lines:
        raise NoLinesError(
            f"{name}: no string edge found ({len(segs)} LSD segments, {len(curves)} edge "
            "curves); is this a harp photo? strings should cross most of the frame"
        )
    t1 = time.perf_counter()
    # sharp or thin strings: their edges from the bar model fitted across them
    bar = bar_edges(gray, raw_lines, polarity, sigma)
    photo = []
    for rl in raw_lines:
        q = bar.get(id(rl), rl.points)
        photo.append((rl.string, rl.polarity, q * img.scale + img.offset if img.scale != 1 else q))
    # centre lines from the photo's points (uncorrected), corrected like the edges
    cen = string_centres(photo)
    lengths = [float(np.hypot(*np.diff(c, axis=0).T).sum()) for _, c in cen]
    corrected = correct_all([q for *_, q in photo] + [c for _, c in cen], _corrector(model),
                            img.path)
    out = [_line_result(k, rl.string, rl.polarity, q, rl.length_px * img.scale, p, None)
           for k, (rl, q) in enumerate(zip(raw_lines, corrected, strict=False))]
    centres = [_line_result(k, string, 0, q, length, p, None) for k, ((string, _), q, length)
               in enumerate(zip(cen, corrected[len(out):], lengths, strict=True))]
    both = string_angles(out + centres)
    out, centres = both[: len(out)], both[len(out):]
    # outlier lines flagged among the photo's lines of their kind (calharp.outliers)
    centres = flag_outliers(split_strings(out, centres, p))
    out = flag_outliers(out)
    tm["straightness"] = time.perf_counter() - t1
    tm["total"] = time.perf_counter() - t0
    return ImageResult(path=img.path, width=img.width, height=img.height, lines=out,
                       centres=centres, timings_s=tm, n_edge_points=len(pts),
                       n_segments=len(segs), string_polarity=polarity, quality=quality,
                       sigma_px=sigma, refused=refused)


def bar_edges(gray: np.ndarray, lines: list[RawLine], kind: str, prefilter_px: float
              ) -> dict[int, np.ndarray]:
    """The edges of the strings whose Devernay points are biased by their phase, from the bar
    model fitted across each (:mod:`calharp.profiles`).

    Parameters
    ----------
    gray : ndarray of shape (M, N)
        The photo.
    lines : list of RawLine
        Paired and numbered edges (:func:`calharp.lines.build_lines`).
    kind : {'dark', 'bright'}
        How the strings were read.
    prefilter_px : float
        The pre-filter of the edge detector (sigma, px).

    Returns
    -------
    dict
        ``id(line)`` -> its new points (ordered as the line's own), for the two edges (the
        longest of each polarity) of every string that :func:`calharp.profiles.needs_bar_fit`
        (a quick fit on about 100 rows tells, for the strings that
        :func:`calharp.profiles.may_need_bar_fit`); other lines are not in it.
    """
    by: dict[int, dict[int, RawLine]] = {}
    for rl in lines:
        if rl.string is None or rl.polarity == 0:
            continue
        cur = by.setdefault(rl.string, {})
        if rl.polarity not in cur or len(rl.points) > len(cur[rl.polarity].points):
            cur[rl.polarity] = rl
    out: dict[int, np.ndarray] = {}
    dark = kind != "bright"
    pairs, quick_jobs = [], []
    for pair in by.values():
        if set(pair) != {-1, 1}:
            continue
        a, b = pair[-1], pair[1]
        blurs = [v for v in (a.blur_px, b.blur_px) if v is not None]
        blur = max(blurs) if blurs else None
        width = float(median(np.abs(_offsets(a.points, b.points))))
        if not may_need_bar_fit(width, blur, prefilter_px):
            continue
        blur = 0.0 if blur is None else blur
        # the quick look: about 100 rows
        every = max(8, int(min(max(_ptp(a.points[:, 0]), _ptp(a.points[:, 1])),
                               max(_ptp(b.points[:, 0]), _ptp(b.points[:, 1]))) // 100))
        pairs.append((a, b))
        quick_jobs.append(BarJob(a.points, b.points, sigma0=max(blur, 0.5), every=every))
    # all the strings' fits together (calharp.profiles.fit_bars), the quick looks first
    quick = fit_bars(gray, quick_jobs, dark=dark)
    todo = [(ab, q) for ab, q in zip(pairs, quick, strict=True)
            if q is not None and needs_bar_fit(q, prefilter_px)]
    fits = fit_bars(gray, [BarJob(a.points, b.points, start=q) for (a, b), q in todo],
                    dark=dark)
    for ((a, b), _), fit in zip(todo, fits, strict=True):
        if fit is None:
            continue
        axis = 0 if np.ptp(fit.left[:, 1]) >= np.ptp(fit.left[:, 0]) else 1
        first_left = median(a.points[:, axis]) <= median(b.points[:, axis])
        for rl, pts in ((a, fit.left if first_left else fit.right),
                        (b, fit.right if first_left else fit.left)):
            along = 1 - axis
            if (rl.points[-1, along] - rl.points[0, along]) * (pts[-1, along] - pts[0, along]) < 0:
                pts = pts[::-1]
            out[id(rl)] = np.ascontiguousarray(pts)
    return out


def _ptp(v: np.ndarray) -> float:
    """``np.ptp`` of a vector (its maximum less its minimum), without its wrappers."""
    return float(np.maximum.reduce(v)) - float(np.minimum.reduce(v))


def _offsets(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances across the string from a sample of edge ``a``'s points to edge ``b`` (along
    the axis closer to the string's normal)."""
    pts = np.concatenate([a, b])
    across = 0 if np.ptp(pts[:, 1]) >= np.ptp(pts[:, 0]) else 1
    along = 1 - across
    sa = a[:: max(1, len(a) // 200)]
    ob = np.argsort(b[:, along], kind="stable")
    return np.interp(sa[:, along], b[ob, along], b[ob, across]) - sa[:, across]


def _refused(rl: RawLine, reason: str, img: ImageData) -> RefusedLine:
    pts = rl.points * img.scale + img.offset if img.scale != 1 else rl.points
    fit = tls_fit(pts[:: max(1, len(pts) // 500)])
    return RefusedLine(reason=reason, n_points=len(pts), length_px=rl.length_px * img.scale,
                       angle_deg=float(fit.angle_deg % 180.0),
                       start=(float(pts[0, 0]), float(pts[0, 1])),
                       end=(float(pts[-1, 0]), float(pts[-1, 1])))
