"""Several corrections judged on the same harp photos (the library behind ``calharp compare``).

Each photo is measured once (through the one runner, :func:`calharp.batch.measure`); its raw
edge points are then corrected by each model and measured again exactly as ``measure
--model`` does (:func:`calharp.pipeline.remeasure`). For each pair of models, the difference
of their corrections over the frame modulo a homography of the corrected image
(:func:`calharp.models.compare.field_difference`).

Example
-------
>>> import calharp                                                       # doctest: +SKIP
>>> from calharp.comparison import compare                               # doctest: +SKIP
>>> cmp = compare(["h020.png"], [calharp.load_model("a.json"),
...                              calharp.load_model("b.yml")], model_names=["a.json", "b.yml"])
>>> cmp.pooled(0).mean_line_rms_px, cmp.fields[0].difference.max_px     # doctest: +SKIP
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import DegenerateModelError
from .io import InputError, require_schema
from .pipeline import MeasureParams, remeasure
from .results import ImageResult, MeasureResult, Summary, counts_of

if TYPE_CHECKING:
    from .models import DistortionModel
    from .models.compare import FieldDifference

__all__ = ["SCHEMA_COMPARE", "ComparedPhoto", "ComparedPhotoReport", "FieldComparison",
           "FieldDifferenceReport", "Comparison", "ComparisonReport", "PooledFigures", "compare",
           "field_plot_names", "model_labels", "model_pairs"]

SCHEMA_COMPARE = "calharp.compare/1"


def model_labels(names: Sequence[str]) -> list[str]:
    """Short distinct labels of models: their file names, else the paths given, else numbered."""
    labels = [Path(m).name for m in names]
    if len(set(labels)) < len(labels):
        labels = list(names)
    if len(set(labels)) < len(labels):
        labels = [f"{n} #{i + 1}" for i, n in enumerate(labels)]
    return labels


def model_pairs(n_models: int) -> list[tuple[int, int]]:
    """Every pair of `n_models` models, in the order the comparison gives their fields."""
    return [(i, j) for i in range(n_models) for j in range(i + 1, n_models)]


def field_plot_names(labels: Sequence[str], pairs: Sequence[tuple[int, int]] | None = None
                     ) -> list[str]:
    """The pictures of each pair's field difference, named after the models:
    ``field_<a>_vs_<b>.png`` (their file names without extension, characters other than
    letters, digits, ``.``, ``-`` and ``_`` replaced by ``_``; a pair whose name is taken gets
    ``_2``, ``_3``...). `pairs` default: :func:`model_pairs` of the labels."""
    import re

    def safe(label: str) -> str:
        return re.sub(r"[^A-Za-z0-9._-]+", "_", Path(label).stem or label).strip("_") or "model"

    out: list[str] = []
    for i, j in model_pairs(len(labels)) if pairs is None else pairs:
        base = f"field_{safe(labels[i])}_vs_{safe(labels[j])}"
        name, k = f"{base}.png", 2
        while name in out:
            name, k = f"{base}_{k}.png", k + 1
        out.append(name)
    return out


@dataclass(frozen=True)
class ComparedPhoto:
    """One photo: uncorrected, and under each model (in the order of the models).

    ``error`` is set (``before`` None, ``after`` empty) for a photo that could not be
    measured or for which a model was refused."""

    path: str | None
    before: ImageResult | None
    after: list[ImageResult] = field(default_factory=list)
    error: str | None = None

    def saved(self, labels: Sequence[str]) -> ComparedPhotoReport:
        """What the saved document holds of the photo (the models by their `labels`)."""
        r = self.before
        if r is None:
            return ComparedPhotoReport(path=self.path, error=self.error)
        after = list(zip(labels, self.after, strict=True))
        return ComparedPhotoReport(
            path=self.path, width=r.width, height=r.height, uncorrected=r.summary,
            uncorrected_centres=r.centre_summary,
            models={lb: a.summary for lb, a in after},
            centres={lb: a.centre_summary for lb, a in after},
            outliers={"(uncorrected)": [ln.id for ln in r.lines if ln.outlier],
                      **{lb: [ln.id for ln in a.lines if ln.outlier] for lb, a in after}})

    def to_dict(self, labels: Sequence[str]) -> dict[str, Any]:
        """:meth:`saved`'s dictionary."""
        return self.saved(labels).to_dict()


@dataclass(frozen=True)
class FieldComparison:
    """Two models' corrections compared over the frame (models ``a`` and ``b``, indices).

    ``difference``: :class:`calharp.models.compare.FieldDifference`; ``fitted``: the two
    models fitted to the frame compared."""

    a: int
    b: int
    difference: FieldDifference
    fitted: tuple[DistortionModel, DistortionModel]

    def residual_map(self, p: np.ndarray) -> np.ndarray:
        """``p`` moved by the difference of the two corrections after the homography
        (``p + a(p) - H(b(p))``): the map a picture of the difference draws."""
        from .models.compare import apply_homography

        ma, mb = self.fitted
        return p + (ma.undistort(p) - apply_homography(self.difference.homography,
                                                       mb.undistort(p)))


def _summaries(d: dict[str, Any]) -> dict[str, Summary]:
    return {k: Summary.from_dict(v) for k, v in d.items()}


@dataclass(frozen=True)
class ComparedPhotoReport:
    """One photo of a saved comparison: its figures uncorrected and under each model (by
    label), its outlier lines' ids; or its error (``uncorrected`` None)."""

    path: str | None
    width: int | None = None
    height: int | None = None
    uncorrected: Summary | None = None
    uncorrected_centres: Summary | None = None
    models: dict[str, Summary] = field(default_factory=dict)
    centres: dict[str, Summary] = field(default_factory=dict)
    outliers: dict[str, list[int]] = field(default_factory=dict)
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        if self.uncorrected is None or self.uncorrected_centres is None:
            return {"path": self.path, "error": self.error}
        return {"path": self.path, "width": self.width, "height": self.height,
                "uncorrected": self.uncorrected.to_dict(),
                "uncorrected_centres": self.uncorrected_centres.to_dict(),
                "models": {k: v.to_dict() for k, v in self.models.items()},
                "centres": {k: v.to_dict() for k, v in self.centres.items()},
                "outliers": {k: list(v) for k, v in self.outliers.items()}}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ComparedPhotoReport:
        if "uncorrected" not in d:
            return cls(path=d["path"], error=d.get("error"))
        return cls(path=d["path"], width=d["width"], height=d["height"],
                   uncorrected=Summary.from_dict(d["uncorrected"]),
                   uncorrected_centres=Summary.from_dict(d["uncorrected_centres"]),
                   models=_summaries(d["models"]), centres=_summaries(d["centres"]),
                   outliers={k: list(v) for k, v in d["outliers"].items()})


@dataclass(frozen=True)
class PooledFigures:
    """A model's figures pooled over the photos measured under it, and what they hold."""

    summary: Summary
    n_images: int
    n_failed: int
    counts: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return {**self.summary.to_dict(), "n_images": self.n_images, "n_failed": self.n_failed,
                "counts": self.counts}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PooledFigures:
        return cls(summary=Summary.from_dict(d), n_images=d["n_images"],
                   n_failed=d["n_failed"], counts=d["counts"])


@dataclass(frozen=True)
class FieldDifferenceReport:
    """Two models' corrections compared over the frame, by label (:class:`FieldComparison`
    as saved)."""

    a: str
    b: str
    max_px: float
    rms_px: float
    raw_max_px: float
    raw_rms_px: float
    n_points: int
    homography_b_to_a: list[list[float]]

    def to_dict(self) -> dict[str, Any]:
        return {"a": self.a, "b": self.b, "max_px": self.max_px, "rms_px": self.rms_px,
                "raw_max_px": self.raw_max_px, "raw_rms_px": self.raw_rms_px,
                "n_points": self.n_points, "homography_b_to_a": self.homography_b_to_a}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FieldDifferenceReport:
        return cls(**{k: d[k] for k in ("a", "b", "max_px", "rms_px", "raw_max_px",
                                         "raw_rms_px", "n_points", "homography_b_to_a")})


@dataclass(frozen=True)
class ComparisonReport:
    """A comparison as its saved document holds it (schema ``calharp.compare/1``): the
    figures per photo, pooled, and the fields' differences; not the lines nor the fitted
    models (a :class:`Comparison` saved by :meth:`Comparison.saved`, read back by
    :meth:`from_dict`)."""

    model_names: list[str]
    labels: list[str]
    parameters: dict[str, Any]
    photos: list[ComparedPhotoReport]
    pooled: dict[str, PooledFigures]
    field_differences: list[FieldDifferenceReport]
    errors: list[str]

    def to_dict(self) -> dict[str, Any]:
        """The ``calharp.compare/1`` document (docs/schemas.md)."""
        return {"schema": SCHEMA_COMPARE, "models": list(self.model_names),
                "labels": list(self.labels), "parameters": self.parameters,
                "photos": [ph.to_dict() for ph in self.photos],
                "pooled": {k: v.to_dict() for k, v in self.pooled.items()},
                "field_differences": [f.to_dict() for f in self.field_differences],
                "errors": list(self.errors)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ComparisonReport:
        """Read a saved comparison (:meth:`to_dict`).

        Raises
        ------
        ValueError
            Not a ``calharp.compare/1`` document.
        """
        require_schema(d, SCHEMA_COMPARE, "comparison document")
        return cls(model_names=list(d["models"]), labels=list(d["labels"]),
                   parameters=d["parameters"],
                   photos=[ComparedPhotoReport.from_dict(ph) for ph in d["photos"]],
                   pooled={k: PooledFigures.from_dict(v) for k, v in d["pooled"].items()},
                   field_differences=[FieldDifferenceReport.from_dict(f)
                                      for f in d["field_differences"]],
                   errors=[str(e) for e in d["errors"]])


@dataclass(frozen=True)
class Comparison:
    """What :func:`compare` found: per photo, pooled, and the fields' differences."""

    model_names: list[str]
    labels: list[str]
    parameters: dict[str, Any]
    photos: list[ComparedPhoto]
    fields: list[FieldComparison]
    size: tuple[int, int] | None

    @property
    def measured(self) -> list[ComparedPhoto]:
        """The photos measured under every model."""
        return [ph for ph in self.photos if ph.before is not None]

    @property
    def errors(self) -> list[str]:
        return [ph.error for ph in self.photos if ph.error is not None]

    def pooled_before(self) -> Summary:
        """The uncorrected figures pooled over the measured photos."""
        return MeasureResult(images=[ph.before for ph in self.measured if ph.before],
                             parameters={}).summary

    def pooled(self, k: int) -> Summary:
        """The figures under model ``k`` pooled over the measured photos."""
        return MeasureResult(images=[ph.after[k] for ph in self.measured],
                             parameters={}).summary

    def saved(self) -> ComparisonReport:
        """What its saved document holds (:class:`ComparisonReport`): the figures, not the
        lines nor the fitted models."""
        ok = self.measured
        pooled = {}
        if ok:
            for k, lb in enumerate(self.labels):
                pooled[lb] = PooledFigures(self.pooled(k), n_images=len(self.photos),
                                           n_failed=len(self.photos) - len(ok),
                                           counts=counts_of([ph.after[k] for ph in ok]))
        diffs = []
        for fc in self.fields:
            fd = fc.difference
            diffs.append(FieldDifferenceReport(
                a=self.labels[fc.a], b=self.labels[fc.b], max_px=fd.max_px, rms_px=fd.rms_px,
                raw_max_px=fd.raw_max_px, raw_rms_px=fd.raw_rms_px, n_points=fd.n_points,
                homography_b_to_a=fd.homography.tolist()))
        return ComparisonReport(model_names=list(self.model_names), labels=list(self.labels),
                                parameters=self.parameters,
                                photos=[ph.saved(self.labels) for ph in self.photos],
                                pooled=pooled, field_differences=diffs, errors=self.errors)

    def to_dict(self) -> dict[str, Any]:
        """The ``calharp.compare/1`` document (docs/schemas.md): :meth:`saved`'s."""
        return self.saved().to_dict()


def compare(
    images: MeasureResult | Sequence[str | os.PathLike | Any],
    models: Sequence[Any],
    params: MeasureParams | None = None,
    *,
    model_names: Sequence[str] | None = None,
    scale_model: bool = False,
    **batch: Any,
) -> Comparison:
    """Straightness of the same photos under several models, and the models' differences.

    Parameters
    ----------
    images : MeasureResult, or photos
        Photos measured without a model (:func:`calharp.batch.measure`), or the photos to
        measure through it (``**batch``: ``executor``, ``journal``, ``resume``,
        ``progress``).
    models : sequence of loaded models
        calharp models or third-party calibrations; each is fitted to every photo's frame and
        checked (:func:`calharp.models.base.model_for_frame`): a photo for which one is
        refused is an error, the others go on.
    params : MeasureParams, optional
        The measurement's parameters (its smoothing is that of the corrected lines).
    model_names : sequence of str, optional
        The models' file names (labels, messages and the JSON); "model 1", ... by default.
    scale_model : bool
        Rescale a third-party calibration made for another size of the same aspect ratio.

    Returns
    -------
    Comparison

    Raises
    ------
    InputError
        Two models or more, no photo measured and no model records its image size.
    """
    from .batch import measure
    from .models.base import model_for_frame
    from .models.compare import field_difference

    p = params or MeasureParams()
    names = list(model_names) if model_names is not None else [
        f"model {k + 1}" for k in range(len(models))]
    if len(names) != len(models):
        raise ValueError(f"{len(names)} model names for {len(models)} models")
    res = images if isinstance(images, MeasureResult) else measure(list(images), p, **batch)
    photos: list[ComparedPhoto] = []
    size: tuple[int, int] | None = None
    for r in res.images:
        if r.error is not None or r.width is None or r.height is None:
            photos.append(ComparedPhoto(path=r.path, before=None, error=r.error))
            continue
        try:
            ms = [model_for_frame(m, *r.size, scale=scale_model, name=str(r.path),
                                  source=f"the model {n}") for m, n in zip(models, names,
                                                                          strict=True)]
        except InputError as exc:
            photos.append(ComparedPhoto(path=r.path, before=None, error=exc.text))
            continue
        size = size or r.size
        photos.append(ComparedPhoto(path=r.path, before=r,
                                    after=[remeasure(r, m, p) for m in ms]))
    pairs = model_pairs(len(models))
    fields = []
    if pairs:
        if size is None:
            size = next((tuple(m.image_size) for m in models
                         if getattr(m, "image_size", None) is not None), None)
        if size is None:
            raise InputError("no photo measured and no model records its image size: cannot "
                             "compare the fields")
        for i, j in pairs:
            mi, mj = (model_for_frame(models[k], size[0], size[1], scale=scale_model,
                                      name="the comparison", source=f"the model {names[k]}")
                      for k in (i, j))
            try:
                difference = field_difference(mi, mj, size)
            except DegenerateModelError as exc:
                raise InputError(f"cannot compare the fields of {names[i]} and {names[j]}: "
                                 f"{exc}") from None
            fields.append(FieldComparison(a=i, b=j, difference=difference, fitted=(mi, mj)))
    return Comparison(model_names=names, labels=model_labels(names), parameters=p.to_dict(),
                      photos=photos, fields=fields, size=size)
