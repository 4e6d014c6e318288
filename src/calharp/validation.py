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
from dataclasses import dataclass
from typing import Any

from .batch import measure
from .io import InputError
from .pipeline import MeasureParams, remeasure
from .results import ImageResult, MeasureResult, Summary

__all__ = ["SCHEMA_VALIDATE", "Validation", "ValidationRow", "validate"]

SCHEMA_VALIDATE = "calharp.validate/1"


@dataclass(frozen=True)
class ValidationRow:
    """One photo: its measurement before and after correction."""

    path: str | None
    before: ImageResult
    after: ImageResult


@dataclass(frozen=True)
class Validation:
    """Result of :func:`validate`: the photos validated, and the errors of the others."""

    rows: list[ValidationRow]
    errors: list[str]
    n_images: int
    model: str

    def to_dict(self) -> dict[str, Any]:
        """The ``calharp.validate/1`` document (docs/schemas.md)."""
        from . import __version__

        return {"schema": SCHEMA_VALIDATE, "calharp_version": __version__, "model": self.model,
                "lines": "edges",
                "photos": [{"path": r.path, "before": r.before.summary.to_dict(),
                            "after": r.after.summary.to_dict(),
                            "outliers_after": [{"line": ln.id, "string": ln.string,
                                                "rms_px": ln.rms_px}
                                               for ln in r.after.lines if ln.outlier]}
                           for r in self.rows],
                "after": self.after.to_dict(),
                "n_images": self.n_images, "n_failed": len(self.errors),
                "errors": list(self.errors)}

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
