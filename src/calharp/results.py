"""Result types of a measurement and their versioned JSON schema ``calharp.measure/1``.

All lengths are in pixels of the photo, with (0, 0) at the centre of the top-left pixel, x to the
right and y down. See ``docs/schema-measure.md`` for the schema.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import __version__

SCHEMA_MEASURE = "calharp.measure/1"
#: one line of a measurement journal (``calharp measure --journal``): docs/schema-measure.md
SCHEMA_JOURNAL = "calharp.journal/1"

__all__ = ["LineResult", "RefusedLine", "ImageResult", "Summary", "MeasureResult", "summarize",
           "SCHEMA_MEASURE", "SCHEMA_JOURNAL", "image_to_record", "image_from_record"]


@dataclass(frozen=True)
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
        centre line of one string are wrapped together (:func:`calharp.measure.string_angles`),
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

    def to_dict(self, *, raw: bool = False) -> dict[str, Any]:
        d = {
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
            "points": np.round(self.points, 5).tolist(),
        }
        if raw:
            d["raw_points"] = np.round(self.raw_points, 4).tolist()
        return d


@dataclass(frozen=True)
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


@dataclass(frozen=True)
class Summary:
    """Figures pooled over lines.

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
    """

    n_lines: int
    n_points: int
    rms_px: float | None
    max_px: float | None
    mean_line_rms_px: float | None
    d_max_px: float | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "n_lines": self.n_lines,
            "n_points": self.n_points,
            "rms_px": self.rms_px,
            "max_px": self.max_px,
            "mean_line_rms_px": self.mean_line_rms_px,
            "d_max_px": self.d_max_px,
        }


def summarize(lines: list[LineResult]) -> Summary:
    """Pool the figures of several lines (possibly from several images)."""
    if not lines:
        return Summary(0, 0, None, None, None, None)
    r2 = sum(float(np.sum(ln.residuals_px**2)) for ln in lines)
    n = sum(len(ln.residuals_px) for ln in lines)
    return Summary(
        n_lines=len(lines),
        n_points=n,
        rms_px=float(np.sqrt(r2 / max(n, 1))),
        max_px=float(max(ln.max_px for ln in lines)),
        mean_line_rms_px=float(np.mean([ln.rms_px for ln in lines])),
        d_max_px=float(np.sqrt(np.mean([ln.peak_to_peak_px**2 for ln in lines]))),
    )


@dataclass(frozen=True)
class ImageResult:
    """Measurement of one photo; ``error`` is set (and ``lines`` empty) when it failed.

    ``lines`` are the string edges. ``centres`` are the strings' centre lines (the mid-line of
    each string's two edges, polarity 0): free of the bias by which the two edges of a thin
    string push each other apart, which varies with the string's image width.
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
    quality: Any = None
    sigma_px: float | None = None
    refused: list[RefusedLine] = field(default_factory=list)

    @property
    def centre_summary(self) -> Summary:
        return summarize(self.centres)

    @property
    def summary(self) -> Summary:
        return summarize(self.lines)

    def to_dict(self, *, raw: bool = False) -> dict[str, Any]:
        return {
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
        }


@dataclass(frozen=True)
class MeasureResult:
    """Measurement of a set of photos."""

    images: list[ImageResult]
    parameters: dict[str, Any]

    @property
    def summary(self) -> Summary:
        return summarize([ln for im in self.images for ln in im.lines])

    @property
    def n_failed(self) -> int:
        return sum(im.error is not None for im in self.images)

    def to_dict(self, *, raw: bool = False) -> dict[str, Any]:
        return {
            "schema": SCHEMA_MEASURE,
            "calharp_version": __version__,
            "parameters": self.parameters,
            "images": [im.to_dict(raw=raw) for im in self.images],
            "summary": {**self.summary.to_dict(), "n_images": len(self.images),
                        "n_failed": self.n_failed},
        }

    def to_csv(self) -> str:
        """One row per line (and one per failed image), for spreadsheets."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        cols = ["path", "line", "string", "polarity", "n_points", "length_px", "angle_deg",
                "rms_px", "rms_raw_px", "max_px", "peak_to_peak_px", "error"]
        w.writerow(cols)
        for im in self.images:
            if im.error is not None:
                w.writerow([im.path, "", "", "", "", "", "", "", "", "", "", im.error])
            for ln in im.lines:
                w.writerow([im.path, ln.id, "" if ln.string is None else ln.string,
                            ln.polarity, ln.n_points, f"{ln.length_px:.2f}",
                            f"{ln.angle_deg:.3f}", f"{ln.rms_px:.6f}", f"{ln.rms_raw_px:.6f}",
                            f"{ln.max_px:.6f}", f"{ln.peak_to_peak_px:.6f}", ""])
        return buf.getvalue()


def _arr(a: Any, cols: int) -> np.ndarray:
    out = np.asarray(a, dtype=np.float64)
    return out.reshape(-1, cols) if cols else out.reshape(-1)


def _line_record(ln: LineResult) -> dict[str, Any]:
    d = {k: getattr(ln, k) for k in ("id", "string", "polarity", "n_points", "length_px",
                                     "angle_deg", "rms_px", "rms_raw_px", "max_px",
                                     "peak_to_peak_px")}
    d.update(points=ln.points.tolist(), raw_points=ln.raw_points.tolist(),
             residuals_px=ln.residuals_px.tolist())
    return d


def _line_from(d: dict[str, Any]) -> LineResult:
    return LineResult(
        id=int(d["id"]), string=None if d["string"] is None else int(d["string"]),
        polarity=int(d["polarity"]), n_points=int(d["n_points"]),
        length_px=float(d["length_px"]), angle_deg=float(d["angle_deg"]),
        rms_px=float(d["rms_px"]), rms_raw_px=float(d["rms_raw_px"]), max_px=float(d["max_px"]),
        peak_to_peak_px=float(d["peak_to_peak_px"]), points=_arr(d["points"], 2),
        raw_points=_arr(d["raw_points"], 2), residuals_px=_arr(d["residuals_px"], 0))


def image_to_record(im: ImageResult) -> dict[str, Any]:
    """An :class:`ImageResult` at full precision (every array, every float as ``repr``), for
    the measurement journal: :func:`image_from_record` gives back an equal result."""
    return {"path": im.path, "width": im.width, "height": im.height, "error": im.error,
            "n_edge_points": im.n_edge_points, "n_segments": im.n_segments,
            "lines": [_line_record(ln) for ln in im.lines],
            "centres": [_line_record(ln) for ln in im.centres],
            "string_polarity": im.string_polarity, "sigma_px": im.sigma_px,
            "quality": None if im.quality is None else im.quality.to_dict(),
            "refused": [r.to_dict() for r in im.refused]}


def image_from_record(d: dict[str, Any]) -> ImageResult:
    """The inverse of :func:`image_to_record`; raises KeyError/TypeError/ValueError on a
    malformed record."""
    from .quality import Quality

    q = d.get("quality")
    return ImageResult(path=d["path"], width=d["width"], height=d["height"],
                       lines=[_line_from(x) for x in d["lines"]], error=d["error"],
                       n_edge_points=int(d["n_edge_points"]), n_segments=int(d["n_segments"]),
                       centres=[_line_from(x) for x in d["centres"]],
                       string_polarity=d.get("string_polarity"), sigma_px=d.get("sigma_px"),
                       quality=None if q is None else Quality.from_dict(q),
                       refused=[RefusedLine.from_dict(r) for r in d.get("refused", [])])
