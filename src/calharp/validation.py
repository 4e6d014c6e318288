"""Validation of a correction model on harp photos it was not fitted on.

Each photo is measured (:func:`calharp.batch.measure`, on any executor), the model is fitted
to its frame and checked (:func:`calharp.models.base.model_for_frame`), and the same raw edge
points are measured again corrected by the model (:func:`calharp.pipeline.remeasure`): the
figures before and after, over the string edges.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

from .batch import measure
from .io import InputError, require_schema
from .pipeline import MeasureParams, remeasure
from .results import ImageResult, MeasureResult, Summary

__all__ = ["SCHEMA_VALIDATE", "OutlierLine", "ValidatedPhoto", "Validation", "ValidationReport",
           "ValidationRow", "validate"]

SCHEMA_VALIDATE = "calharp.validate/1"


@dataclass(frozen=True)
class ValidationRow:
    """One photo: its measurement before and after correction."""

    path: str | None
    before: ImageResult
    after: ImageResult


@dataclass(frozen=True)
class OutlierLine:
    """A line flagged as an outlier after the correction: its id, its string, its RMS."""

    line: int
    string: int | None
    rms_px: float

    def to_dict(self) -> dict[str, Any]:
        return {"line": self.line, "string": self.string, "rms_px": self.rms_px}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> OutlierLine:
        return cls(line=d["line"], string=d["string"], rms_px=d["rms_px"])


@dataclass(frozen=True)
class ValidatedPhoto:
    """One photo of a saved validation: its figures before and after, its outlier lines."""

    path: str | None
    before: Summary
    after: Summary
    outliers_after: list[OutlierLine] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "before": self.before.to_dict(),
                "after": self.after.to_dict(),
                "outliers_after": [o.to_dict() for o in self.outliers_after]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ValidatedPhoto:
        return cls(path=d["path"], before=Summary.from_dict(d["before"]),
                   after=Summary.from_dict(d["after"]),
                   outliers_after=[OutlierLine.from_dict(o) for o in d["outliers_after"]])


@dataclass(frozen=True)
class ValidationReport:
    """A validation as its saved document holds it (schema ``calharp.validate/1``): the
    figures of each photo before and after, not the lines (a :class:`Validation` saved by
    :meth:`Validation.saved`, read back by :meth:`from_dict`)."""

    model: str
    photos: list[ValidatedPhoto]
    after: Summary
    n_images: int
    errors: list[str] = field(default_factory=list)
    lines: str = "edges"
    calharp_version: str | None = None

    @property
    def n_failed(self) -> int:
        return len(self.errors)

    def to_dict(self) -> dict[str, Any]:
        """The ``calharp.validate/1`` document (docs/schemas.md)."""
        return {"schema": SCHEMA_VALIDATE, "calharp_version": self.calharp_version,
                "model": self.model, "lines": self.lines,
                "photos": [ph.to_dict() for ph in self.photos], "after": self.after.to_dict(),
                "n_images": self.n_images, "n_failed": self.n_failed,
                "errors": list(self.errors)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ValidationReport:
        """Read a saved validation (:meth:`to_dict`).

        Raises
        ------
        ValueError
            Not a ``calharp.validate/1`` document.
        """
        require_schema(d, SCHEMA_VALIDATE, "validation document")
        return cls(model=d["model"], photos=[ValidatedPhoto.from_dict(ph) for ph in d["photos"]],
                   after=Summary.from_dict(d["after"]), n_images=d["n_images"],
                   errors=[str(e) for e in d["errors"]], lines=d["lines"],
                   calharp_version=d.get("calharp_version"))


@dataclass(frozen=True)
class Validation:
    """Result of :func:`validate`: the photos validated, and the errors of the others."""

    rows: list[ValidationRow]
    errors: list[str]
    n_images: int
    model: str

    def saved(self) -> ValidationReport:
        """What its saved document holds (:class:`ValidationReport`): the figures, not the
        lines."""
        from . import __version__

        photos = [ValidatedPhoto(path=r.path, before=r.before.summary, after=r.after.summary,
                                 outliers_after=[OutlierLine(ln.id, ln.string, ln.rms_px)
                                                 for ln in r.after.lines if ln.outlier])
                  for r in self.rows]
        return ValidationReport(model=self.model, photos=photos, after=self.after,
                                n_images=self.n_images, errors=list(self.errors),
                                calharp_version=__version__)

    def to_dict(self) -> dict[str, Any]:
        """The ``calharp.validate/1`` document (docs/schemas.md): :meth:`saved`'s."""
        return self.saved().to_dict()

    def to_csv(self) -> str:
        """One row per validated photo: its figures before and after (``calharp validate
        --csv``)."""
        import csv
        import io

        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["path", "n_lines", "rms_before_px", "rms_after_px",
                    "mean_line_rms_before_px", "mean_line_rms_after_px", "d_max_after_px",
                    "shape_rms_before_px", "shape_rms_after_px", "shape_rms_after_err_px",
                    "noise_px"])
        for row in self.rows:
            b, s = row.before.summary, row.after.summary
            w.writerow([row.path, b.n_lines, b.rms_px, s.rms_px, b.mean_line_rms_px,
                        s.mean_line_rms_px, s.d_max_px,
                        *("" if v is None else v for v in (b.shape_rms_px, s.shape_rms_px,
                                                           s.shape_rms_err_px, s.noise_px))])
        return buf.getvalue()

    @property
    def after(self) -> Summary:
        """The corrected figures pooled over every validated photo."""
        from .results import summarize

        return summarize([ln for r in self.rows for ln in r.after.lines],
                         strings=[c for r in self.rows for c in r.after.centres])


def validate(
    images: MeasureResult | Sequence[str | os.PathLike | Any],
    model: Any,
    params: MeasureParams | None = None,
    *,
    scale_model: bool = False,
    executor: Executor | None = None,
    progress: Callable[[ImageResult], None] | None = None,
    model_name: str = "model",
    **batch: Any,
) -> Validation:
    """Straightness of photos before and after correction by ``model``.

    Parameters
    ----------
    images : MeasureResult, or a sequence of paths or arrays
        Harp photos the model was not fitted on: measured without a model
        (:func:`calharp.batch.measure`), or measured here through it (``executor``,
        ``progress`` and ``**batch``: ``journal``, ``resume``).
    model : DistortionModel or third-party calibration
        Fitted to each photo's frame and checked to be a correction of it; a photo for which
        it is refused (another size, a degenerate map) is an error, the others go on.
    params : MeasureParams, optional
    scale_model : bool
        Rescale a third-party calibration made for another size of the same aspect ratio.
    executor : concurrent.futures.Executor, optional
        Where the photos are measured (:mod:`calharp.parallel`).
    progress : callable, optional
        Called with each photo's measurement as it is done.
    model_name : str
        Recorded in the JSON (the model file's path).

    Returns
    -------
    Validation
    """
    from .models.base import model_for_frame

    p = params or MeasureParams()
    res = images if isinstance(images, MeasureResult) else measure(
        list(images), p, executor=executor, progress=progress, **batch)
    rows, errors = [], [r.error for r in res.images if r.error is not None]
    for r in res.images:
        if r.error is not None:
            continue
        try:
            m = model_for_frame(model, *r.size, scale=scale_model, name=str(r.path),
                                source=f"the model {model_name}")
        except InputError as exc:
            errors.append(exc.text)
            continue
        rows.append(ValidationRow(path=r.path, before=r, after=remeasure(r, m, p)))
    return Validation(rows=rows, errors=errors, n_images=len(res.images), model=model_name)
