"""Result types of a measurement and their versioned JSON schema ``calharp.measure/1``.

All lengths are in pixels of the photo, with (0, 0) at the centre of the top-left pixel, x to the
right and y down. See ``docs/schema-measure.md`` for the schema.
"""

from __future__ import annotations

import io
from dataclasses import field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from . import __version__
from ._record import record
from .straightness import NoiseSplit

if TYPE_CHECKING:  # read back from JSON on first use, not imported with the results
    from .quality import Quality

SCHEMA_MEASURE = "calharp.measure/1"
#: one line of a measurement journal (``calharp measure --journal``): docs/schema-measure.md
SCHEMA_JOURNAL = "calharp.journal/1"

__all__ = ["LineResult", "RefusedLine", "ImageResult", "Summary", "MeasureResult", "summarize",
           "SCHEMA_MEASURE", "SCHEMA_JOURNAL",
           "pool_splits", "split_dict", "NO_STRINGS", "SHORT_STRINGS"]

#: why a photo has no noise-separated figure: nothing to tell the noise from the shape by
NO_STRINGS = ("not available: no string has both of its edges measured (a line grid, or "
              "unpaired edges); the noise is told from the shape only by the two edges of one "
              "string")
#: why a photo with strings has none either
SHORT_STRINGS = ("not available: the two edges of each string share too short a stretch "
                 "(about 17 smoothed samples are needed: 500 px at t = 30)")

_SPLIT_KEYS = ("noise_px", "noise_err_px", "shape_rms_px", "shape_rms_err_px", "shape_ms_px2",
               "shape_ms_err_px2", "n_samples", "n_independent", "edge_correlation",
               "detrend_deg")


#: the keys of a line of ``calharp.measure/1`` (an edge's; a centre line adds its noise split)
LINE_KEYS = frozenset({"id", "string", "polarity", "n_points", "length_px", "angle_deg",
                       "rms_px", "rms_raw_px", "max_px", "peak_to_peak_px", "points",
                       "raw_points", "outlier"})
#: what :meth:`LineResult.from_dict` reads into the line's own fields (the rest is ``extra``)
_LINE_OWN = LINE_KEYS | set(_SPLIT_KEYS) | {"left_out", "split_note", "residuals_px", "split"}
#: the keys of a photo of ``calharp.measure/1`` that are its measurement (the figures of its
#: lines, recomputed from them when read back); the photo's diagnostics come beside them
IMAGE_KEYS = frozenset({"path", "width", "height", "error", "lines", "summary", "centres",
                        "centre_summary"})
#: what :meth:`ImageResult.from_dict` reads into the photo's own fields or recomputes (the
#: counts); the rest is ``extra``
_IMAGE_OWN = IMAGE_KEYS | {"counts", "string_polarity", "sigma_px", "quality", "refused",
                           "n_edge_points", "n_segments"}

#: why a string's figures are not in its photo's pooled ones
LEFT_OUT = ("left out of the pooled figures: its noise is more than 3 times the median of the "
            "photo's strings, so its half difference holds more than noise (a width that "
            "varies: a twisted or fuzzy string, an edge in a shadow)")


def split_dict(split: NoiseSplit | None) -> dict[str, Any]:
    """The JSON fields of a string's noise split (every one None without it)."""
    if split is None:
        return {k: None for k in _SPLIT_KEYS} | {"left_out": None, "split_note": SHORT_STRINGS}
    return split.to_dict() | {"split_note": LEFT_OUT if split.left_out else None}


def pool_splits(splits: list[NoiseSplit | None], *, note: str = NO_STRINGS
                ) -> dict[str, Any]:
    """The noise-separated figures of several strings pooled, as the classic pooled RMS is.

    Strings marked ``left_out`` (:func:`calharp.straightness.flag_noisy_strings`) are not pooled.
    The shape's mean squares are averaged unclipped, weighted by the strings' samples (the
    pooled RMS weights every smoothed point alike), then clipped once: averaging the strings'
    clipped ``shape_rms_px`` would add the noise's positive half back. The noise pools the
    same way; the standard errors as those of weighted means of independent strings.

    Returns
    -------
    dict
        ``noise_px``, ``noise_err_px``, ``shape_rms_px``, ``shape_rms_err_px``,
        ``n_strings_split`` and ``split_note`` (None when available, else why not: ``note``
        when there are no strings, :data:`SHORT_STRINGS` when there are but none could be
        split).
    """
    got = [s for s in splits if s is not None and not s.left_out]
    if not got:
        return {"noise_px": None, "noise_err_px": None, "shape_rms_px": None,
                "shape_rms_err_px": None, "n_strings_split": 0,
                "split_note": SHORT_STRINGS if splits else note}
    w = np.array([s.n_samples for s in got], dtype=np.float64)
    w /= w.sum()
    ms = float(np.sum(w * [s.shape_ms_px2 for s in got]))
    ms_se = float(np.sqrt(np.sum((w * [s.shape_ms_err_px2 for s in got]) ** 2)))
    n2 = np.array([s.noise_px**2 for s in got])
    n2_se = np.array([2.0 * s.noise_px * s.noise_err_px for s in got])
    noise2 = float(np.sum(w * n2))
    noise2_se = float(np.sqrt(np.sum((w * n2_se) ** 2)))
    noise = float(np.sqrt(noise2))
    shape = float(np.sqrt(max(ms, 0.0)))
    return {"noise_px": noise, "noise_err_px": noise2_se / (2.0 * noise) if noise > 0 else 0.0,
            "shape_rms_px": shape,
            "shape_rms_err_px": float(np.sqrt(max(ms, 0.0) + ms_se)) - shape,
            "n_strings_split": len(got), "split_note": None}


@record(frozen=True)
class LineResult:
    """Straightness of one edge line.

    Attributes
    ----------
    id : int
        Index of the line in its image.
    string : int or None
        Index of the string whose edge this is (the two edges of a string share it), counted
        across the strings' common normal; None for a line that is not paired with another.
    polarity : int
        Which side of its string the edge lies on: +1 on the side the strings' common normal
        points to (:func:`calharp.lines.string_normal`: the right edge of a string closer to
        vertical, the lower edge of one closer to horizontal, y down), -1 on the other; the
        same for dark and bright strings, and the side strings are numbered towards (string
        k's +1 edge faces string k + 1). For an unpaired line, the side it would be on as an
        edge of a string of the photo's kind (``string_polarity``). 0 for centre lines.
    n_points : int
        Number of raw edge points.
    length_px : float
        Length of the raw edge chain (the sum of its point spacings, gaps excluded).
    angle_deg : float
        Angle of the TLS line from the x axis, in [0, 180) degrees (y down); the edges and
        centre line of one string are wrapped together (:func:`calharp.pipeline.string_angles`),
        so a near-horizontal string's edges read 0.002 and 0.004, not 0.002 and 179.998.
    rms_px : float
        Straightness: RMS distance of the smoothed points to their TLS line (the seed's S).
    rms_raw_px : float
        The same on the raw edge points.
    max_px, peak_to_peak_px : float
        Largest absolute and peak-to-peak residual of the smoothed points.
    points : ndarray of shape (K, 2)
        The smoothed points the figures are computed on.
    raw_points : ndarray of shape (N, 2)
        The raw edge points (kept in memory, written to JSON only on request).
    split : NoiseSplit or None
        For a string's centre line: its straightness split into the noise of its edges and
        the shape the lens leaves (:func:`calharp.straightness.separate_noise`, from the two
        edges' smoothed points); None for edges, and for a string whose edges share too few
        samples.
    outlier : bool
        Flagged as an outlier among its photo's lines of its kind (edges, or centre lines):
        :mod:`calharp.outliers`, the rule calibrate drops lines by.
    extra : dict
        What a saved file's line holds beyond this schema (another tool's figures of the
        line), as it was read; written back by :meth:`to_dict`. Empty for a measured line.
    """

    id: int
    string: int | None
    polarity: int
    n_points: int
    length_px: float
    angle_deg: float
    rms_px: float
    rms_raw_px: float
    max_px: float
    peak_to_peak_px: float
    points: np.ndarray
    raw_points: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 2)))
    residuals_px: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    split: NoiseSplit | None = None
    outlier: bool = False
    extra: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def to_dict(self, *, raw: bool = False, full: bool = False) -> dict[str, Any]:
        """The line as JSON: as ``calharp measure --json`` writes it (figures and smoothed
        points rounded, the raw points with `raw`), or with `full` at full precision with
        every array (the journal's record). :meth:`from_dict` reads both."""
        if full:
            return _line_record(self)
        d: dict[str, Any] = {
            "id": self.id,
            "string": self.string,
            "polarity": self.polarity,
            "n_points": self.n_points,
            "length_px": round(self.length_px, 3),
            "angle_deg": round(self.angle_deg, 4),
            "rms_px": self.rms_px,
            "rms_raw_px": self.rms_raw_px,
            "max_px": self.max_px,
            "peak_to_peak_px": self.peak_to_peak_px,
            "outlier": self.outlier,
            "points": np.round(self.points, 5).tolist(),
        }
        if self.polarity == 0:  # a string's centre line: its straightness, noise separated
            d.update(split_dict(self.split))
        if raw:
            d["raw_points"] = np.round(self.raw_points, 4).tolist()
        d.update((k, v) for k, v in self.extra.items() if k not in d)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LineResult:
        """A line from either form of :meth:`to_dict`. Of a JSON file's line: the residuals
        are those of ``points`` to their TLS line (the JSON does not store them), the raw
        points when it has them, a centre line's noise split when it has one."""
        from .straightness import tls_fit

        def arr(key: str, cols: int) -> np.ndarray:
            v = d.get(key)
            return _arr(v if v is not None else [], cols)

        pts, raw = arr("points", 2), arr("raw_points", 2)
        if "residuals_px" in d:
            res = arr("residuals_px", 0)
        else:
            res = tls_fit(pts).residuals_px if len(pts) >= 2 else np.zeros(0)
        split = (NoiseSplit.from_dict(d["split"]) if d.get("split") else
                 NoiseSplit.from_dict(d) if d.get("shape_ms_px2") is not None else None)
        return cls(
            id=int(d["id"]), string=None if d.get("string") is None else int(d["string"]),
            polarity=int(d.get("polarity", 0)), n_points=int(d.get("n_points", len(raw))),
            length_px=_num(d.get("length_px")), angle_deg=_num(d.get("angle_deg")),
            rms_px=_num(d.get("rms_px")), rms_raw_px=_num(d.get("rms_raw_px")),
            max_px=_num(d.get("max_px")), peak_to_peak_px=_num(d.get("peak_to_peak_px")),
            points=pts, raw_points=raw, residuals_px=res, split=split,
            outlier=bool(d.get("outlier", False)),
            extra={k: v for k, v in d.items() if k not in _LINE_OWN})


@record(frozen=True)
class RefusedLine:
    """An edge traced whole but left out of the figures, and why.

    Attributes
    ----------
    reason : str
        ``"step: ..."`` (its two far sides differ: a frame, a shadow, the sheet's border, the
        vignetting's fall-off), ``"unparallel: ..."`` (its string's two edges are not
        parallel) or ``"unpaired: ..."`` (no partner edge: dropped as clutter).
    n_points : int
    length_px : float
    angle_deg : float
        Angle of its TLS line, [0, 180) degrees.
    start, end : (float, float)
        Its first and last points, photo pixels.
    """

    reason: str
    n_points: int
    length_px: float
    angle_deg: float
    start: tuple[float, float]
    end: tuple[float, float]

    @property
    def kind(self) -> str:
        """The reason's first word: ``step``, ``unparallel`` or ``unpaired``."""
        return self.reason.split(":", 1)[0]

    def to_dict(self) -> dict[str, Any]:
        return {"reason": self.reason, "n_points": self.n_points,
                "length_px": round(self.length_px, 3), "angle_deg": round(self.angle_deg, 4),
                "start": [round(v, 3) for v in self.start],
                "end": [round(v, 3) for v in self.end]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RefusedLine:
        return cls(reason=str(d["reason"]), n_points=int(d["n_points"]),
                   length_px=float(d["length_px"]), angle_deg=float(d["angle_deg"]),
                   start=(float(d["start"][0]), float(d["start"][1])),
                   end=(float(d["end"][0]), float(d["end"][1])))


@record(frozen=True)
class Summary:
    """Figures pooled over lines.

    The figures are over all the lines (the headline, in every command); ``without_outliers``
    holds the same figures over the lines not flagged as outliers (:mod:`calharp.outliers`).

    Attributes
    ----------
    n_lines : int
    n_points : int
        Number of smoothed points pooled.
    rms_px : float or None
        RMS distance of all smoothed points of all lines to their own line.
    max_px : float or None
        Largest absolute residual of any line.
    mean_line_rms_px : float or None
        Mean over lines of each line's ``rms_px``.
    d_max_px : float or None
        The JOSA peak-to-peak figure: RMS over lines of each line's peak-to-peak residual.
    noise_px, noise_err_px : float or None
        The noise of one edge after smoothing, pooled over the strings (:func:`pool_splits`),
        and its standard error.
    shape_rms_px, shape_rms_err_px : float or None
        The strings' straightness with that noise taken out (what the lens, or a correction,
        leaves), pooled, and its standard error.
    n_strings_split : int
        Strings whose noise was separated.
    split_note : str or None
        Why the noise-separated figures are not available (None when they are).
    n_outliers : int
        How many of the lines are flagged as outliers.
    without_outliers : Summary or None
        The figures without them (None when there is none: the same as these).
    """

    n_lines: int
    n_points: int
    rms_px: float | None
    max_px: float | None
    mean_line_rms_px: float | None
    d_max_px: float | None
    noise_px: float | None = None
    noise_err_px: float | None = None
    shape_rms_px: float | None = None
    shape_rms_err_px: float | None = None
    n_strings_split: int = 0
    split_note: str | None = NO_STRINGS
    n_outliers: int = 0
    without_outliers: Summary | None = None

    @property
    def clean(self) -> Summary:
        """The figures without the outlier lines (these when there is none)."""
        return self.without_outliers if self.without_outliers is not None else self

    def figures(self) -> dict[str, Any]:
        return {
            "n_lines": self.n_lines,
            "n_points": self.n_points,
            "rms_px": self.rms_px,
            "max_px": self.max_px,
            "mean_line_rms_px": self.mean_line_rms_px,
            "d_max_px": self.d_max_px,
            "noise_px": self.noise_px,
            "noise_err_px": self.noise_err_px,
            "shape_rms_px": self.shape_rms_px,
            "shape_rms_err_px": self.shape_rms_err_px,
            "n_strings_split": self.n_strings_split,
            "split_note": self.split_note,
        }

    def to_dict(self) -> dict[str, Any]:
        return {**self.figures(), "n_outliers": self.n_outliers,
                "without_outliers": self.clean.figures()}

    @classmethod
    def from_dict(cls, d: dict[str, Any], default: Summary | None = None) -> Summary:
        """The figures :meth:`to_dict` wrote; a figure the dictionary lacks (a file of another
        tool or version) is `default`'s (None without one)."""
        base = default or cls(0, 0, None, None, None, None)

        def get(key: str) -> Any:
            return d[key] if key in d else getattr(base, key)

        out = cls(**{k: get(k) for k in base.figures()})
        n_out = int(get("n_outliers") or 0)
        wo = d.get("without_outliers")
        if n_out and isinstance(wo, dict):
            return replace(out, n_outliers=n_out,
                           without_outliers=cls.from_dict(wo, base.clean))
        return replace(out, n_outliers=n_out, without_outliers=None)

def _pool(lines: list[LineResult], cen: list[LineResult]) -> Summary:
    split = pool_splits([ln.split for ln in cen])
    if not lines:
        return Summary(0, 0, None, None, None, None, **split)
    r2 = sum(float(np.sum(ln.residuals_px**2)) for ln in lines)
    n = sum(len(ln.residuals_px) for ln in lines)
    return Summary(
        n_lines=len(lines),
        n_points=n,
        rms_px=float(np.sqrt(r2 / max(n, 1))),
        max_px=float(max(ln.max_px for ln in lines)),
        mean_line_rms_px=float(np.mean([ln.rms_px for ln in lines])),
        d_max_px=float(np.sqrt(np.mean([ln.peak_to_peak_px**2 for ln in lines]))),
        **split,
    )


def summarize(lines: list[LineResult], strings: list[LineResult] | None = None) -> Summary:
    """Pool the figures of several lines (possibly from several images), with and without
    the lines flagged as outliers.

    Parameters
    ----------
    lines : list of LineResult
        The lines whose classic figures are pooled.
    strings : list of LineResult, optional
        The string centre lines whose noise splits are pooled (:func:`pool_splits`); by
        default the centre lines among ``lines``.
    """
    cen = [ln for ln in lines if ln.polarity == 0] if strings is None else strings
    full = _pool(lines, cen)
    n_out = sum(bool(ln.outlier) for ln in lines)
    if n_out == 0:
        return full
    return replace(full, n_outliers=n_out,
                   without_outliers=_pool([ln for ln in lines if not ln.outlier],
                                          [ln for ln in cen if not ln.outlier]))


def flag_outliers(lines: list[LineResult]) -> list[LineResult]:
    """The lines with ``outlier`` set by :func:`calharp.outliers.outlier_mask` on their RMS.

    Parameters
    ----------
    lines : list of LineResult
        The lines of one kind (edges, or centre lines) of one photo.
    """
    from .outliers import outlier_mask

    bad = outlier_mask(np.array([ln.rms_px for ln in lines], dtype=np.float64))
    return [ln if ln.outlier == bool(b) else replace(ln, outlier=bool(b))
            for ln, b in zip(lines, bad, strict=True)]


@record(frozen=True)
class ImageResult:
    """Measurement of one photo; ``error`` is set (and ``lines`` empty) when it failed.

    ``lines`` are the string edges. ``centres`` are the strings' centre lines (the mid-line of
    each string's two edges, polarity 0): free of the bias by which the two edges of a thin
    string push each other apart, which varies with the string's image width.

    ``extra`` holds what a saved file's photo carries beyond what this type holds, as it was
    read, in the file's order: another tool's diagnostics, and a ``quality`` or ``refused``
    of another version that does not read back exactly as :class:`~calharp.quality.Quality`
    or :class:`RefusedLine` (kept under its key, with ``quality``/``refused`` then empty).
    :meth:`to_dict` writes it back; a measured photo has none.
    """

    path: str | None
    width: int | None
    height: int | None
    lines: list[LineResult]
    error: str | None = None
    timings_s: dict[str, float] = field(default_factory=dict, repr=False)
    n_edge_points: int = 0
    n_segments: int = 0
    centres: list[LineResult] = field(default_factory=list)
    string_polarity: str | None = None
    quality: Quality | None = None
    sigma_px: float | None = None
    refused: list[RefusedLine] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the measured photo; ValueError for a photo that failed."""
        if self.width is None or self.height is None:
            raise ValueError(f"{self.path}: not measured ({self.error}), it has no size")
        return self.width, self.height

    @property
    def centre_summary(self) -> Summary:
        return summarize(self.centres)

    @property
    def summary(self) -> Summary:
        return summarize(self.lines, strings=self.centres)

    def to_dict(self, *, raw: bool = False, full: bool = False) -> dict[str, Any]:
        """The photo as JSON: as ``calharp measure --json`` writes it (see
        :meth:`LineResult.to_dict`), or with `full` every figure and array at full precision
        (the journal's record: :meth:`from_dict` gives back an equal result)."""
        if full:
            return {"path": self.path, "width": self.width, "height": self.height,
                    "error": self.error, "n_edge_points": self.n_edge_points,
                    "n_segments": self.n_segments,
                    "lines": [ln.to_dict(full=True) for ln in self.lines],
                    "centres": [ln.to_dict(full=True) for ln in self.centres],
                    "string_polarity": self.string_polarity, "sigma_px": self.sigma_px,
                    "quality": None if self.quality is None else self.quality.to_dict(),
                    "refused": [r.to_dict() for r in self.refused]} | (
                        {"extra": self.extra} if self.extra else {})
        d = {
            "path": self.path,
            "width": self.width,
            "height": self.height,
            "error": self.error,
            "lines": [ln.to_dict(raw=raw) for ln in self.lines],
            "summary": self.summary.to_dict(),
            "centres": [ln.to_dict(raw=raw) for ln in self.centres],
            "centre_summary": self.centre_summary.to_dict(),
            "string_polarity": self.string_polarity,
            "sigma_px": self.sigma_px,
            "quality": None if self.quality is None else self.quality.to_dict(),
            "refused": [r.to_dict() for r in self.refused],
            "counts": counts_of([self]),
        }
        d.update(self.extra)  # (a quality or refused kept as read replaces the empty one)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ImageResult:
        """A photo from either form of :meth:`to_dict`: a journal's record (``full``) whole;
        a ``calharp measure --json`` file's photo (which the report reads, leniently) its
        frame, error, lines, diagnostics and refused lines, what it carries beyond them in
        ``extra``. The JSON's per-photo summaries and counts are recomputed from the lines.
        Outlier lines are flagged by :func:`flag_outliers` where the dictionary does not say.
        Raises KeyError/TypeError/ValueError when malformed."""
        from .quality import Quality

        def lines(key: str) -> list[LineResult]:
            raw = d.get(key) or []
            out = [LineResult.from_dict(x) for x in raw]
            return out if all("outlier" in x for x in raw) else flag_outliers(out)

        out = cls(path=d.get("path"), width=d.get("width"), height=d.get("height"),
                  lines=lines("lines"), error=d.get("error"), centres=lines("centres"),
                  string_polarity=d.get("string_polarity"), sigma_px=d.get("sigma_px"))
        if "n_edge_points" in d:  # the journal's record
            q = d["quality"]
            return replace(out, n_edge_points=int(d["n_edge_points"]),
                           n_segments=int(d["n_segments"]),
                           quality=None if q is None else Quality.from_dict(q),
                           refused=[RefusedLine.from_dict(r) for r in d.get("refused", [])],
                           extra=dict(d.get("extra") or {}))
        # the JSON form: a quality and refused lines as this version writes them become
        # objects; anything else is kept as read, in the file's order
        quality: Quality | None = None
        refused: list[RefusedLine] | None = None
        extra: dict[str, Any] = {}
        for key, v in d.items():
            if key == "quality" and (quality := _read_back(Quality, v)) is not None:
                continue
            if key == "refused" and (refused := _read_back_all(RefusedLine, v)) is not None:
                continue
            if key not in _IMAGE_OWN or key in ("quality", "refused"):
                extra[key] = v
        return replace(out, quality=quality, refused=refused or [], extra=extra)


@record(frozen=True)
class MeasureResult:
    """Measurement of a set of photos.

    ``kept``: with :func:`calharp.batch.measure`'s ``keep`` hook, what it kept of each decoded
    photo (None where a photo failed or came from the journal); not part of the JSON.

    Read back from a saved file (:meth:`from_dict`): ``saved_summary`` is the summary the file
    states (computed when it was written from the lines' full-precision residuals, which the
    file does not hold; :attr:`summary` recomputes it from the rounded points), ``extra`` the
    file's other top-level keys (another tool's). None and empty for a measurement."""

    images: list[ImageResult]
    parameters: dict[str, Any]
    kept: list[Any] | None = field(default=None, repr=False, compare=False)
    saved_summary: Summary | None = field(default=None, repr=False, compare=False)
    extra: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def summary(self) -> Summary:
        return summarize([ln for im in self.images for ln in im.lines],
                         strings=[c for im in self.images for c in im.centres])

    @property
    def n_failed(self) -> int:
        return sum(im.error is not None for im in self.images)

    def to_dict(self, *, raw: bool = False) -> dict[str, Any]:
        """The ``calharp.measure/1`` document; a result read from one (:meth:`from_dict`)
        writes the summary the file stated (``saved_summary``), as it was read."""
        summary = self.saved_summary if self.saved_summary is not None else self.summary
        return {
            "schema": SCHEMA_MEASURE,
            "calharp_version": __version__,
            "parameters": self.parameters,
            "images": [im.to_dict(raw=raw) for im in self.images],
            "summary": {**summary.to_dict(), "n_images": len(self.images),
                        "n_failed": self.n_failed,
                        "counts": counts_of([im for im in self.images if im.error is None])},
        } | self.extra

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MeasureResult:
        """A measurement from :meth:`to_dict` (a ``calharp measure --json`` file, read
        leniently: a file of another tool or version keeps what it carries beyond the schema
        in ``extra``, its stated summary in ``saved_summary``). Raises KeyError/TypeError/
        ValueError when malformed."""
        images = [ImageResult.from_dict(im) for im in d.get("images") or []]
        out = cls(images=images, parameters=dict(d.get("parameters") or {}),
                  extra={k: v for k, v in d.items()
                         if k not in ("schema", "calharp_version", "parameters", "images",
                                      "summary")})
        js = d.get("summary")
        return replace(out, saved_summary=Summary.from_dict(js, out.summary)
                       if isinstance(js, dict) else None)

    def to_csv(self) -> str:
        """One row per line (and one per failed image), for spreadsheets.

        The last three columns are the line's string's noise-separated figures (its
        :class:`~calharp.straightness.NoiseSplit`: the same on both edges of a string), empty
        for a line whose string has none.
        """
        import csv  # (only for a CSV file)

        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        cols = ["path", "line", "string", "polarity", "n_points", "length_px", "angle_deg",
                "rms_px", "rms_raw_px", "max_px", "peak_to_peak_px", "outlier", "error",
                "string_noise_px", "string_shape_rms_px", "string_shape_rms_err_px"]
        w.writerow(cols)
        for im in self.images:
            if im.error is not None:
                w.writerow([im.path, "", "", "", "", "", "", "", "", "", "", "", im.error,
                            "", "", ""])
            splits = {c.string: c.split for c in im.centres if c.split is not None}
            for ln in im.lines:
                sp = splits.get(ln.string) if ln.string is not None else None
                extra = ["", "", ""] if sp is None else [
                    f"{sp.noise_px:.6f}", f"{sp.shape_rms_px:.6f}", f"{sp.shape_rms_err_px:.6f}"]
                w.writerow([im.path, ln.id, "" if ln.string is None else ln.string,
                            ln.polarity, ln.n_points, f"{ln.length_px:.2f}",
                            f"{ln.angle_deg:.3f}", f"{ln.rms_px:.6f}", f"{ln.rms_raw_px:.6f}",
                            f"{ln.max_px:.6f}", f"{ln.peak_to_peak_px:.6f}",
                            int(ln.outlier), "", *extra])
        return buf.getvalue()


def counts_of(images: list[ImageResult]) -> dict[str, Any]:
    """Strings, lines, centre lines and orientations of measured photos, counted as every
    command counts them (:mod:`calharp.counts`)."""
    from .counts import n_strings, orientations, string_angles_of

    groups = orientations([a for im in images for a in string_angles_of(im)])
    return {"strings": sum(n_strings(im.lines) for im in images),
            "lines": sum(len(im.lines) for im in images),
            "centres": sum(len(im.centres) for im in images),
            "orientations": [{"angle_deg": g, "strings": n} for g, n in groups],
            "n_orientations": len(groups)}


def _read_back(kind: Any, v: Any) -> Any:
    """``kind.from_dict(v)`` when it gives back exactly `v` (``to_dict`` of it, in its order:
    written by this version), else None (another version's or tool's record, kept as read)."""
    import json

    try:
        obj = kind.from_dict(v)
        same = json.dumps(obj.to_dict()) == json.dumps(v)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError):
        return None
    return obj if same else None


def _read_back_all(kind: Any, v: Any) -> list[Any] | None:
    """:func:`_read_back` of every record of a list, or None when one does not read back."""
    if not isinstance(v, list):
        return None
    out = [_read_back(kind, x) for x in v]
    return None if any(x is None for x in out) else out


def _num(v: Any) -> float:
    return float("nan") if v is None else float(v)


def _arr(a: Any, cols: int) -> np.ndarray:
    if isinstance(a, dict) and "f8_base64" in a:  # the exact form (`_packed`)
        import base64

        out = np.frombuffer(base64.b64decode(str(a["f8_base64"]), validate=True),
                            dtype="<f8").astype(np.float64)
    else:
        out = np.asarray(a, dtype=np.float64)
    return out.reshape(-1, cols) if cols else out.reshape(-1)


def _packed(a: np.ndarray) -> dict[str, str]:
    """An array of floats exactly, as base64 of its little-endian float64 bytes: a journal's
    points (hundreds of thousands on a line grid) are written ~20 times faster than as JSON
    numbers, and take a third of the room."""
    import base64

    return {"f8_base64": base64.b64encode(
        np.ascontiguousarray(a, dtype="<f8").tobytes()).decode("ascii")}


def _line_record(ln: LineResult) -> dict[str, Any]:
    d = {k: getattr(ln, k) for k in ("id", "string", "polarity", "n_points", "length_px",
                                     "angle_deg", "rms_px", "rms_raw_px", "max_px",
                                     "peak_to_peak_px", "outlier")}
    d.update(points=_packed(ln.points), raw_points=_packed(ln.raw_points),
             residuals_px=_packed(ln.residuals_px))
    if ln.split is not None:
        d["split"] = ln.split.to_dict() | {"centre_ms_px2": ln.split.centre_ms_px2,
                                           "n_independent": ln.split.n_independent,
                                           "edge_correlation": ln.split.edge_correlation,
                                           "raw_noise_var_px2": ln.split.raw_noise_var_px2}
    return d
