"""The measurement pipeline: photo -> strings -> sub-pixel edges in their bands -> traced lines ->
smoothed points -> figures.

Coordinates: (0, 0) is the centre of the top-left pixel, x to the right, y down.
"""

from __future__ import annotations

import os
import stat
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .edges import band_points
from .io import DEFAULT_MAX_PIXELS, ImageData, InputError, as_image_data
from .lines import LineParams, RawLine, build_lines, min_length_for
from .quality import assess, photo_figures, unparallel_warning
from .ranges import OPEN_LOW, PARAM_RANGES
from .results import ImageResult, LineResult, MeasureResult, RefusedLine, flag_outliers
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

__all__ = ["MeasureParams", "measure", "measure_image", "measure_one", "remeasure", "remeasure_all",
           "NoLinesError", "read_journal", "photo_key", "split_strings"]


#: Edge blur (Gaussian sigma, px) above which the automatic pre-filter follows the blur.
BLURRED_EDGE_PX = 1.5


class NoLinesError(InputError):
    """The photo holds no usable string edge."""


@dataclass(frozen=True)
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


_OPTIONAL = ("sigma", "low", "high", "lsd_scale")
_OPEN_LOW = OPEN_LOW


def _check_number(name: str, v: Any, lo: float, hi: float, *, integer: bool = False) -> None:
    import math
    import numbers

    kind = numbers.Integral if integer else numbers.Real
    if isinstance(v, bool) or not isinstance(v, kind):
        raise TypeError(f"{name} should be a {'whole ' if integer else ''}number, got "
                        f"{type(v).__name__} {v!r}")
    low_ok = v > lo if name in _OPEN_LOW else v >= lo
    if not (math.isfinite(v) and low_ok and v <= hi):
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
        pts = np.asarray(correct(pts), dtype=np.float64)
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


def _centres(lines: list[tuple[int | None, int, np.ndarray]], p: MeasureParams,
             correct: Corrector | None) -> list[LineResult]:
    cen = string_centres(lines)
    out = []
    for k, (string, pts) in enumerate(cen):
        length = float(np.hypot(*np.diff(pts, axis=0).T).sum())
        out.append(_line_result(k, string, 0, pts, length, p, correct))
    return out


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
    done: dict[tuple[int, int], tuple[LineResult, LineResult]] = {}

    def once(ln: LineResult, polarity: int) -> LineResult:
        key = (id(ln), polarity)
        if key not in done:
            done[key] = (ln, _line_result(ln.id, ln.string, polarity, ln.raw_points,
                                          ln.length_px, p, correct))
        return done[key][1]

    return [_remeasured(r, [once(ln, ln.polarity) for ln in r.lines],
                        [once(ln, 0) for ln in r.centres], p) for r in results]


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


def _blur_of(profile: np.ndarray, sigma: float) -> float | None:
    st = profile[np.isfinite(profile)]
    if len(st) < 20:
        return None
    return float(np.sqrt(max(float(np.median(st)) ** 2 - sigma**2, 0.0)))


def edge_blur(pts: Any, traced: list, sigma: float) -> float | None:
    """The photo's edge blur (Gaussian sigma, px, pre-filter removed) on its traced edges.

    The median over the points of the strongest edges of the profile sigma measured by
    :func:`calharp.edges.band_points`, less the pre-filter in quadrature; None without edges.
    """
    strong = [e for e in traced if e.length_px >= 100]
    if not strong:
        return None
    st = np.concatenate([pts.sigma_px[e.index] for e in strong])
    st = st[np.isfinite(st)]
    if len(st) < 20:
        return None
    return float(np.sqrt(max(float(np.median(st)) ** 2 - sigma**2, 0.0)))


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
    and numbered (:func:`calharp.lines.build_lines`).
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
                   blur_px=_blur_of(pts.sigma_px[e.index], sigma))
           for e in traced if np.median(pts.strength[e.index]) >= high]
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
    correct = _corrector(model)
    out, photo = [], []
    for k, rl in enumerate(raw_lines):
        pts_k = rl.points * img.scale + img.offset if img.scale != 1 else rl.points
        photo.append((rl.string, rl.polarity, pts_k))
        out.append(_line_result(k, rl.string, rl.polarity, pts_k, rl.length_px * img.scale,
                                p, correct))
    # centre lines from the photo's points (uncorrected), corrected like the edges
    centres = _centres(photo, p, correct)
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


def _refused(rl: RawLine, reason: str, img: ImageData) -> RefusedLine:
    pts = rl.points * img.scale + img.offset if img.scale != 1 else rl.points
    fit = tls_fit(pts[:: max(1, len(pts) // 500)])
    return RefusedLine(reason=reason, n_points=len(pts), length_px=rl.length_px * img.scale,
                       angle_deg=float(fit.angle_deg % 180.0),
                       start=(float(pts[0, 0]), float(pts[0, 1])),
                       end=(float(pts[-1, 0]), float(pts[-1, 1])))


def _error_result(item: Any, message: str) -> ImageResult:
    path = str(item) if isinstance(item, (str, os.PathLike)) else getattr(item, "path", None)
    return ImageResult(path=path, width=None, height=None, lines=[], error=message)


def measure_one(item: Any, params: MeasureParams, model: Any = None,
                scale_model: bool = False) -> ImageResult:
    """Measure one photo of a batch, never raising for a bad photo.

    The task every executor runs (:mod:`calharp.parallel`): the photo is read, the model
    fitted to its frame and checked (:func:`calharp.models.base.model_for_frame`), the photo
    measured. Any failure is the photo's ``error``: an :class:`InputError` with its message,
    anything else as ``internal error: ...``, so one bad file never ends a batch.
    """
    from .models.base import model_for_frame

    try:
        img = as_image_data(item, channel=params.channel, max_pixels=params.max_pixels)
        m = None
        if model is not None:
            m = model_for_frame(model, img.width, img.height, scale=scale_model,
                                name=img.path or "<array>")
        return measure_image(img, params, model=m)
    except InputError as exc:
        return _error_result(item, str(exc))
    except MemoryError:
        return _error_result(item, f"{_name(item)}: out of memory; lower --max-pixels or use "
                             "a smaller photo")
    except Exception as exc:
        text = str(exc)
        if "bad_alloc" in text or "Insufficient memory" in text or "Failed to allocate" in text:
            return _error_result(item, f"{_name(item)}: out of memory ({type(exc).__name__}); "
                                 "lower --max-pixels, use fewer --jobs or a smaller photo")
        return _error_result(item, f"{_name(item)}: internal error: {type(exc).__name__}: "
                             f"{exc} (please report it)")


def photo_key(item: Any) -> str | None:
    """The journal key of a photo on disk: its absolute path, size and modification time (a
    photo replaced since is measured again); None for arrays."""
    if not isinstance(item, (str, os.PathLike)):
        return None
    try:
        st = os.stat(item)
    except OSError:
        return None
    return f"{os.path.abspath(item)}|{st.st_size}|{st.st_mtime_ns}"


def model_identity(model: Any, scale_model: bool = False) -> str | None:
    """A fingerprint of a correction, recorded in a journal's header so that ``resume``
    never mixes photos corrected by two models (or corrected and uncorrected ones).

    The model's corrections of a 9 x 9 grid over its frame (1000 x 1000 px when it records
    no size), rounded to 1e-9 px, hashed with its type: any change of a coefficient, centre
    or size changes it. None without a model.
    """
    if model is None:
        return None
    import hashlib

    size = getattr(model, "image_size", None) or (1000, 1000)
    try:
        w, h = float(size[0]), float(size[1])
        gx, gy = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 9))
        q = np.asarray(_corrector(model)(np.column_stack([gx.ravel(), gy.ravel()])),
                       dtype=np.float64)
        digest = hashlib.sha256(np.round(q, 9).tobytes()).hexdigest()[:32]
    except Exception:  # noqa: BLE001 - a model that cannot correct is refused elsewhere
        digest = "unevaluable"
    return f"{type(model).__name__}:{list(size)}:{int(bool(scale_model))}:{digest}"


def read_journal(path: str | os.PathLike, parameters: dict[str, Any], *,
                 model: str | None = None) -> dict[str, ImageResult]:
    """The photos a journal records as done (key -> result), for ``resume``.

    The journal must begin with its header (schema ``calharp.journal/1``, the measurement
    parameters and the model's :func:`model_identity`), and both must be those of the resumed
    run: a journal with no header, of an unknown schema, or made with other parameters or
    another model (or none) is refused (:class:`JournalMismatchError`), since its figures would
    not be comparable. A record line that does not parse (the last one of a run killed while
    writing it) is skipped.
    """
    import json

    from .io import check_regular_file
    from .results import SCHEMA_JOURNAL, image_from_record

    done: dict[str, ImageResult] = {}
    try:
        check_regular_file(path, "journal (JSON lines)")
        with open(path, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        return done
    except OSError as exc:
        raise InputError(f"{path}: cannot read the journal ({exc.strerror or exc})") from None
    lines = data.decode("utf-8", "replace").splitlines()
    if not any(line.strip() for line in lines):
        return done
    want = json.loads(json.dumps(parameters, default=str))
    refuse = "remove it, or measure without --resume"
    try:
        head = json.loads(lines[0])
    except ValueError:
        head = None
    if not isinstance(head, dict) or "parameters" not in head:
        raise JournalMismatchError(f"{path}: not a calharp journal (its first line is not a "
                                   f"header of schema {SCHEMA_JOURNAL}); {refuse}")
    if head.get("schema") != SCHEMA_JOURNAL:
        raise JournalMismatchError(f"{path}: a journal of schema {str(head.get('schema'))[:40]!r}"
                                   f", this calharp reads {SCHEMA_JOURNAL}; {refuse}")
    if head["parameters"] != want:
        diff = sorted(k for k in set(want) | set(head["parameters"] if isinstance(
            head["parameters"], dict) else {}) if not isinstance(head["parameters"], dict)
            or head["parameters"].get(k) != want.get(k))
        raise JournalMismatchError(
            f"{path}: this journal was made with other measurement parameters "
            f"({', '.join(diff[:4]) or 'all'}); {refuse}")
    if head.get("model") != model:
        was, now = ("no model" if v is None else "a model" for v in (head.get("model"), model))
        what = "another model" if head.get("model") and model else f"{was}, this run {now}"
        raise JournalMismatchError(f"{path}: this journal was measured with {what}; resume "
                                   f"with the same --model, or {refuse}")
    for line in lines[1:]:
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if not isinstance(rec, dict) or rec.get("schema") != SCHEMA_JOURNAL \
                or "parameters" in rec:
            raise JournalMismatchError(f"{path}: a line of this journal is not a record of "
                                       f"schema {SCHEMA_JOURNAL}; {refuse}")
        try:
            done[str(rec["key"])] = image_from_record(rec["result"])  # the last record wins
        except (KeyError, TypeError, AttributeError, ValueError):
            continue
    return done


class JournalMismatchError(InputError):
    """A journal that the resumed run cannot continue: no header, another schema, other
    measurement parameters or another model."""


class _Journal:
    """Append-only JSON lines, one per finished photo, flushed and synced as they come."""

    def __init__(self, path: str | os.PathLike, parameters: dict[str, Any], fresh: bool, *,
                 model: str | None = None, raw: bool = True):
        import json

        from .results import SCHEMA_JOURNAL

        self._json = json
        self.schema = SCHEMA_JOURNAL
        self.path, self.raw = str(path), raw
        p = Path(path)
        try:
            st = os.stat(p)
        except FileNotFoundError:
            st = None
        except OSError as exc:
            raise self._error(exc) from None
        if st is not None and not stat.S_ISREG(st.st_mode):
            raise InputError(f"{p}: the journal is not a regular file (a device, FIFO or "
                             "folder); give --journal FILE")
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            self.fh = open(p, "w" if fresh or st is None else "a", encoding="utf-8")
        except OSError as exc:
            raise self._error(exc) from None
        if self.fh.tell() == 0:
            self._write({"schema": SCHEMA_JOURNAL, "parameters": parameters, "model": model})

    def _error(self, exc: OSError) -> InputError:
        from .io import _os_error

        return _os_error(f"{self.path} (the journal)", exc)

    def _write(self, rec: dict[str, Any]) -> None:
        import errno

        try:
            self.fh.write(self._json.dumps(rec, default=str) + "\n")
            self.fh.flush()
            try:
                os.fsync(self.fh.fileno())
            except OSError as exc:  # fsync unsupported here is fine; a failed write-back not
                if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EIO):
                    raise
        except OSError as exc:
            raise self._error(exc) from None

    def add(self, key: str, result: ImageResult) -> None:
        from .results import image_to_record

        rec = image_to_record(result)
        if not self.raw:  # what the outputs need, not the raw points (the journal's bulk)
            for ln in (*rec["lines"], *rec["centres"]):
                ln["raw_points"] = []
        self._write({"schema": self.schema, "key": key, "result": rec})

    def close(self) -> None:
        self.fh.close()


def measure(
    images: np.ndarray | str | os.PathLike | ImageData | Sequence[Any] | Iterable[Any],
    params: MeasureParams | None = None,
    *,
    model: Any = None,
    scale_model: bool = False,
    on_error: str = "record",
    progress: Callable[[ImageResult], None] | None = None,
    executor: Executor | None = None,
    journal: str | os.PathLike | None = None,
    resume: bool = False,
    journal_raw: bool = True,
    **overrides: Any,
) -> MeasureResult:
    """Measure the straightness of the string edges in one or several harp photos.

    Parameters
    ----------
    images : path, array, ImageData, or a sequence of them
        The photos.
    params : MeasureParams, optional
        Parameters; keyword ``overrides`` (``t=60``, ``sigma=1.5``...) replace single fields.
    model : object with ``undistort(xy)`` or a callable, optional
        A distortion correction applied to the edge points before smoothing. A model is fitted
        to each photo's frame and checked to be a correction of it
        (:func:`calharp.models.check_correction`); a degenerate one fails every photo.
    scale_model : bool
        Rescale a third-party calibration made for another image size of the same aspect ratio.
    on_error : {'record', 'raise'}
        Whether a bad photo is recorded (``error`` set, the others measured) or raises
        :class:`InputError` once the batch is done.
    progress : callable, optional
        Called with each :class:`ImageResult` as it is done (in the order they finish).
    executor : concurrent.futures.Executor, optional
        Where the photos are measured (:func:`calharp.parallel.executor`: processes, a Dask
        cluster); in this process by default. The results do not depend on it.
    journal : path, optional
        A JSON-lines file (schema ``calharp.journal/1``) to which each photo's result is
        appended as soon as it is done, so an interrupted batch keeps what it measured.
    resume : bool
        With ``journal``: photos the journal records (same path, size and modification time,
        same parameters, same model) are not measured again; their recorded results are used.
    journal_raw : bool
        Whether the journal records each line's raw edge points (needed to write them or to
        draw the lines of resumed photos; without them a journal is about the size of the
        JSON).

    Returns
    -------
    MeasureResult
        The photos in the order given.

    Examples
    --------
    >>> from calharp.synth import render_harp
    >>> harp = render_harp(640, 480, n_strings=4, noise=0.5, seed=1)
    >>> res = measure(harp.image)
    >>> res.summary.n_lines
    8
    """
    from concurrent.futures import as_completed

    from .parallel import SerialExecutor

    if params is not None and not isinstance(params, MeasureParams):
        raise TypeError(f"params should be a MeasureParams (keyword overrides such as t=10 "
                        f"replace single fields), got {type(params).__name__}")
    if executor is not None and not callable(getattr(executor, "submit", None)):
        raise TypeError(f"executor should be a concurrent.futures.Executor (see "
                        f"calharp.parallel.executor), got {type(executor).__name__}")
    if isinstance(model, (str, bytes, os.PathLike)):
        raise TypeError(f"model should be a loaded model, not the path {model!r}: give "
                        "calharp.load_model(path)")
    p = params or MeasureParams()
    if overrides:
        line_fields = {f for f in LineParams.__dataclass_fields__}
        lp = {k: v for k, v in overrides.items() if k in line_fields}
        mp = {k: v for k, v in overrides.items() if k not in line_fields}
        p = replace(p, **mp)
        if lp:
            p = replace(p, lines=replace(p.lines, **lp))
    if on_error not in ("record", "raise"):
        raise ValueError(f"on_error should be 'record' or 'raise', got {on_error!r}")
    if resume and journal is None:
        raise ValueError("resume needs a journal")
    items = _batch_items(images)
    if model is not None and getattr(model, "image_size", None) is not None \
            and not scale_model:
        from .models.base import check_correction

        check_correction(model, *model.image_size)  # a degenerate model: one ValueError
    pdict = p.to_dict()
    ident = model_identity(model, scale_model)
    done = read_journal(journal, pdict, model=ident) if resume and journal is not None else {}
    keys = [photo_key(it) for it in items]
    results: list[ImageResult | None] = [None] * len(items)
    log = (_Journal(journal, pdict, fresh=not resume, model=ident, raw=journal_raw)
           if journal is not None else None)
    ex = executor or SerialExecutor()

    def finish(fut: Any, i: int) -> None:
        try:
            r = fut.result()
        except Exception as exc:  # the worker itself died (killed, out of memory)
            r = _error_result(items[i], f"{_name(items[i])}: the worker measuring it failed "
                              f"({type(exc).__name__}: {exc})")
        if isinstance(items[i], (str, os.PathLike)) and r.path != str(items[i]):
            r = replace(r, path=str(items[i]))  # sent absolute; reported as given
        results[i] = r
        if log is not None and keys[i] is not None and r.error is None:
            log.add(keys[i], r)
        if progress is not None:
            progress(r)

    try:
        pending = {}
        for i, (item, key) in enumerate(zip(items, keys, strict=True)):
            if key is not None and key in done:
                results[i] = done[key]
                if progress is not None:
                    progress(done[key])
                continue
            # absolute: a worker elsewhere (Dask) resolves a relative path in its own folder
            sent = os.path.abspath(item) if isinstance(item, (str, os.PathLike)) else item
            fut = ex.submit(measure_one, sent, p, model, scale_model)
            if fut.done():  # this process (SerialExecutor): journal it before the next photo
                finish(fut, i)
            else:
                pending[fut] = i
        for fut in as_completed(pending):
            finish(fut, pending[fut])
    finally:
        if log is not None:
            log.close()
    out = [r for r in results if r is not None]
    if on_error == "raise":
        bad = [r.error for r in out if r.error is not None]
        if bad:
            raise InputError(bad[0])
    return MeasureResult(images=out, parameters=pdict)


def _batch_items(images: Any) -> list[Any]:
    """The photos of a batch: one path, array or ImageData, or a sequence of them; anything
    else (bytes, an open file, a 1-D or object array, a number) is refused."""
    one = (str, os.PathLike, ImageData)

    def check(x: Any, where: str) -> Any:
        if isinstance(x, str):
            if not x:
                raise InputError(f"{where}: an empty path; give a photo file or folder")
            return x
        if isinstance(x, one):
            return x
        if isinstance(x, np.ndarray):
            if x.ndim not in (2, 3) or x.dtype == object or x.dtype.kind not in "buif":
                raise TypeError(f"{where}: an image array should be 2-D (gray) or 3-D (RGB) "
                                f"of numbers, got shape {x.shape} dtype {x.dtype}")
            return x
        raise TypeError(f"{where}: a photo should be a path, an image array or an ImageData, "
                        f"got {type(x).__name__}")

    if isinstance(images, (*one, np.ndarray)):
        return [check(images, "images")]
    if isinstance(images, (bytes, bytearray, memoryview)) or hasattr(images, "read") \
            or not isinstance(images, Iterable):
        raise TypeError(f"images should be a path, an image array, an ImageData or a sequence "
                        f"of them, got {type(images).__name__}")
    return [check(x, f"images[{i}]") for i, x in enumerate(images)]


def _name(item: Any) -> str:
    return str(item) if isinstance(item, (str, os.PathLike)) else "<array>"
