"""One page to look at: a self-contained HTML report of a harp measurement.

The page is built from a :class:`~calharp.results.MeasureResult`: a fresh measurement as it is,
or a saved ``calharp measure --json`` file read back by
:meth:`~calharp.results.MeasureResult.from_dict` (what it carries beyond the schema, another
tool's diagnostics, in the results' ``extra``), so a saved file and measuring again give the same
page. It holds, with no network access and every picture embedded:

- a summary: the headline figures (photos, strings, mean line RMS, pooled RMS, d_max; with a
  model the figures after the correction, those of the photos the calibration was fitted to
  and of the held-out ones apart, and the calibration's own cross-validation), then the verdict
  (:mod:`calharp.report.verdict`: at most 3 grouped items per photo, the details folded);
- per photo (natural order), about one screen: the photo with every line coloured by its RMS
  and labelled by string, its figures, its diagnostics as a table (plain names, value,
  threshold, status), each line's residual profile on one shared scale (folded);
- over the set: straightness against distance from the image centre, the bow of every line over
  the frame, a coverage map naming the zones no string crosses, the orientations photographed;
- with a model: its correction field, its predicted uncertainty over the frame, and the residual
  bow of the corrected lines.

Example
-------
>>> import calharp, calharp.report as rep                          # doctest: +SKIP
>>> res = calharp.measure(["h000.jpg", "h045.jpg"])                 # doctest: +SKIP
>>> html = rep.build_report(res)                                    # doctest: +SKIP
>>> rep.write_report("report.html", html)                           # doctest: +SKIP
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..errors import InputError, Name, ParameterError
from ..io import natural_key
from ..numbers import table
from ..plot import line_profile as plot_line_profile
from ..results import SCHEMA_MEASURE, ImageResult, MeasureResult, Summary, summarize
from . import analysis as an
from . import figures as fg
from . import verdict as vd
from .figures import esc
from .page import CSS, PAGE, card, diag_table, figures_table

__all__ = ["report", "build_report", "report_data", "write_report", "load_results",
           "named_photos", "photo_counts", "photo_for_report", "keep_photo"]


def report_data(result: Any, *, raw: bool = True) -> dict[str, Any]:
    """The ``calharp.measure/1`` dictionary of a :class:`~calharp.results.MeasureResult`, exactly
    as a ``calharp measure --json`` file reads back (NaN as null, floats through JSON): what a
    saved file gives :func:`build_report` (the page itself is built from the results).

    `raw` keeps each line's raw edge points (needed to correct the lines by a model)."""
    # as write_json_atomic writes it (non-finite numbers as null) and json reads it back
    d = json.loads(json.dumps(result.to_dict(raw=False)), parse_constant=lambda _: None)
    if raw:
        # the raw points as the JSON holds them (4 decimals: the same floats as reading a
        # --raw-points file back), kept as arrays rather than sent through the JSON text
        for im_d, im in zip(d["images"], result.images, strict=True):
            for key in ("lines", "centres"):
                for ln_d, ln in zip(im_d.get(key) or [], getattr(im, key), strict=True):
                    ln_d["raw_points"] = np.round(np.asarray(ln.raw_points, np.float64), 4)
    return d


def load_results(path: str | os.PathLike) -> dict[str, Any]:
    """Read a ``calharp measure --json`` file.

    Raises
    ------
    ValueError
        Not JSON, or not of the schema ``calharp.measure/1``.
    """
    from ..io import check_regular_file

    p = Path(path)
    check_regular_file(p, "results file")
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{p}: not a JSON file ({exc})") from None
    except RecursionError:
        raise ValueError(f"{p}: not a usable JSON file (nested too deeply)") from None
    if not isinstance(d, dict) or d.get("schema") != SCHEMA_MEASURE:
        got = d.get("schema") if isinstance(d, dict) else type(d).__name__
        raise ValueError(f"{p}: not a calharp measure --json file (schema {got!r}, expected "
                         f"{SCHEMA_MEASURE!r})")
    _check_results(d, p)
    return d


def named_photos(data: Mapping[str, Any], base_dir: str | os.PathLike) -> list[str]:
    """Every path a results file's photos may be read from (:func:`load_results`'s
    dictionary; each path as written, and relative to `base_dir`, the file's folder): the
    files a page of it reads, which nothing it writes may replace."""
    out = []
    for im in data.get("images") or []:
        p = im.get("path")
        if isinstance(p, str) and p:
            out.append(p)
            if not Path(p).is_absolute():
                out.append(str(Path(base_dir) / p))
    return out


def photo_counts(images: MeasureResult | Mapping[str, Any]) -> tuple[int, int]:
    """The photos of a measurement (or of a results file's dictionary) and how many of them
    failed."""
    ims = (images.get("images") or []) if isinstance(images, Mapping) else images.images
    failed = sum(bool(im.get("error") if isinstance(im, Mapping) else im.error) for im in ims)
    return len(ims), failed


def _check_results(d: dict[str, Any], p: Path) -> None:
    """Refuse a results file whose structure is not the one ``calharp measure`` writes."""
    images = d.get("images")
    if not isinstance(images, list):
        raise ValueError(f"{p}: 'images' should be a list of photos, got "
                         f"{type(images).__name__}")
    for i, im in enumerate(images):
        where = f"{p}: images[{i}]"
        if not isinstance(im, dict):
            raise ValueError(f"{where} should be an object, got {type(im).__name__}")
        if not isinstance(im.get("path"), (str, type(None))):
            raise ValueError(f"{where}.path should be text")
        for key in ("width", "height"):
            v = im.get(key)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise ValueError(f"{where}.{key} should be a whole number of pixels, got {v!r}")
        if im.get("error") is not None:
            continue
        for key in ("lines", "centres"):
            lines = im.get(key)
            if key == "centres" and lines is None:
                continue
            if not isinstance(lines, list) or not all(isinstance(ln, dict) for ln in lines):
                raise ValueError(f"{where}.{key} should be a list of line objects")


def write_report(path: str | os.PathLike, text: str) -> Path:
    """Write the page atomically."""
    from ..io import write_atomic

    dest = Path(path)
    write_atomic(dest, lambda p: p.write_text(text, encoding="utf-8"))
    return dest


def photo_for_report(gray: np.ndarray, width: int, height: int) -> np.ndarray:
    """The photo as the report shows it (uint8, dimmed, long side <= 1100 px).

    Give these to :func:`build_report` (``photos=``) to avoid reading the photos again."""
    return fg.display_photo(gray, width, height)


def keep_photo(img: Any, result: Any) -> np.ndarray:
    """The per-photo hook of :func:`calharp.batch.measure` (``keep=``) that keeps the photo as
    the report shows it (:func:`photo_for_report`), made where the photo was decoded."""
    return photo_for_report(img.gray, img.width, img.height)


def _default_reader(base: Path | None, channel: str | None) -> Callable[[str], np.ndarray | None]:
    def read(path: str) -> np.ndarray | None:
        from ..io import InputError, _jpeg_size, read_image
        from ..plot import shown_plane

        cands = [Path(path)]
        if base is not None and not Path(path).is_absolute():
            cands.insert(0, base / path)
        for c in cands:
            if c.is_file():
                try:
                    size = None
                    if c.suffix.lower() in (".jpg", ".jpeg"):
                        with open(c, "rb") as f:
                            size = _jpeg_size(f.read(1 << 18))
                    if size is not None:  # a JPEG is decoded no larger than it is shown
                        plane = shown_plane(c, *size, max_size=fg.PHOTO_MAX_PX,
                                            min_size=1, channel=channel)
                        return photo_for_report(plane, *size)
                    img = read_image(c, channel=channel)
                except (InputError, OSError, MemoryError):
                    return None
                return photo_for_report(img.gray, img.width, img.height)
        return None

    return read


def _fit_model(model: Any, size: tuple[int, int], scale: bool) -> tuple[Any, str | None]:
    """The model for a photo's frame (:func:`calharp.models.base.sized_for_frame`), or why
    not, in the page's words."""
    from ..models.base import sized_for_frame

    w, h = int(size[0]), int(size[1])
    try:
        return sized_for_frame(model, w, h, scale=scale), None
    except InputError:
        made = getattr(model, "image_size", None) or ("?", "?")
        crop = ", another aspect ratio" if scale and hasattr(model, "scaled_to") else ""
        return None, f"the model is for {made[0]}x{made[1]} images, the photo is {w}x{h}{crop}"


def _summary_row(s: Summary) -> list[float | None]:
    return [s.rms_px, s.mean_line_rms_px, s.d_max_px, s.max_px, s.shape_rms_px, s.noise_px]


def _n_out(s: Summary) -> str:
    return f"{s.n_outliers} outlier line{'s' * (s.n_outliers != 1)}"


def _outliers_html(lines: Sequence[Any], after: Sequence[Any] | None) -> str:
    """The outlier lines of a photo (as measured, and corrected), named: the rule of
    :mod:`calharp.outliers`, the headline figures keep them."""
    parts = []
    for lab, lns in (("as measured", lines), ("corrected by the model", after)):
        bad = [ln for ln in lns or [] if ln.outlier]
        if bad:
            names = ", ".join(f"line {ln.id}" + (f" (string {ln.string})"
                                                  if ln.string is not None else "")
                              + f": RMS {ln.rms_px:.4f} px" for ln in bad)
            parts.append(f"{lab}: {names}")
    if not parts:
        return ""
    return ('<p class="note">Outlier lines, far outside their photo\'s others (median + 6 '
            'MAD-sigma, at least twice the median and 0.1 px; the rule calibrate drops lines '
            'by): ' + esc("; ".join(parts)) + '. The figures above count them; the rows '
            '"without" leave them out.</p>')


@dataclass(frozen=True)
class _Calibration:
    """What the page shows of a calibration: its photos' figures (before, fitted, held out),
    its predicted error and what its cross-validation held out; from a :class:`Calibration`
    or a :class:`CalibrationReport` (a saved ``calharp calibrate --json`` report, read by
    :meth:`CalibrationReport.from_dict`, holds these but not the fit)."""

    photos: list[Any]
    predicted_error_px: Any
    split: str

    @classmethod
    def of(cls, calibration: Any) -> _Calibration | None:
        from ..calibration import CalibrationReport

        if calibration is None:
            return None
        if isinstance(calibration, Mapping):
            calibration = CalibrationReport.from_dict(dict(calibration))
        return cls(list(calibration.photos), calibration.predicted_error_px,
                   str(calibration.validation_split or "orientations"))

    def rows(self) -> dict[str, Any]:
        """Its photos by path, and by file name."""
        rows: dict[str, Any] = {}
        for ph in self.photos:
            if ph.path:
                rows[str(ph.path)] = ph
                rows.setdefault(Path(str(ph.path)).name, ph)
        return rows


def report(
    images: Any,
    *,
    model: Any = None,
    model_label: str | None = None,
    calibration: Any = None,
    params: Any = None,
    scale_model: bool = False,
    title: str | None = None,
    base_dir: str | os.PathLike | None = None,
    generated: _dt.datetime | None = None,
    **batch: Any,
) -> str:
    """The page of a set of harp photos (:func:`build_report`).

    Parameters
    ----------
    images : photos, MeasureResult, or a calharp.measure/1 dictionary
        Photos are measured through the one runner, :func:`calharp.batch.measure` (``params``
        and ``**batch``: ``executor``, ``journal``, ``resume``, ``progress``), each photo's
        picture made from the decoded photo where it was measured (its ``keep`` hook,
        :func:`keep_photo`). A MeasureResult is used as it is (its full-precision points), its
        kept pictures with it (the others read from disk); a saved results file's dictionary
        (:func:`load_results`) is read back by :meth:`MeasureResult.from_dict` and rendered
        the same way, its photos read relative to `base_dir` first.
    model, model_label, calibration, scale_model, title, generated
        As :func:`build_report`.

    Returns
    -------
    str
        The page (:func:`write_report` writes it).
    """
    photos: dict[str, np.ndarray] = {}
    if isinstance(images, Mapping):
        result = _from_dict(images)
    else:
        if not isinstance(images, MeasureResult):
            from ..batch import measure

            images = measure(list(images), params, keep=keep_photo, **batch)
        result = images
        kept = images.kept or [None] * len(images.images)
        photos = {str(r.path): k for r, k in zip(images.images, kept, strict=True)
                  if k is not None}
    return build_report(result, model=model, model_label=model_label, calibration=calibration,
                        photos=photos, base_dir=base_dir, scale_model=scale_model, title=title,
                        generated=generated)


def _from_dict(data: Mapping[str, Any]) -> MeasureResult:
    """The results of a ``calharp.measure/1`` dictionary (:meth:`MeasureResult.from_dict`);
    ValueError for anything else."""
    if data.get("schema") != SCHEMA_MEASURE:
        raise ValueError(f"not a {SCHEMA_MEASURE} measurement (schema {data.get('schema')!r})")
    return MeasureResult.from_dict(dict(data))


def build_report(
    result: MeasureResult | Mapping[str, Any],
    *,
    model: Any = None,
    model_label: str | None = None,
    calibration: Any = None,
    photos: Mapping[str, np.ndarray] | None = None,
    read_photo: Callable[[str], np.ndarray | None] | None = None,
    base_dir: str | os.PathLike | None = None,
    scale_model: bool = False,
    title: str | None = None,
    generated: _dt.datetime | None = None,
) -> str:
    """The HTML page of a measurement.

    Parameters
    ----------
    result : MeasureResult or dict
        The measurement (:func:`calharp.measure`), or a ``calharp.measure/1`` dictionary
        (:func:`load_results`), read by :meth:`MeasureResult.from_dict` first.
    model : object with ``undistort(xy)``, optional
        A correction: the lines are corrected by it (from their raw points, which `result`
        must hold) and the page shows before and after, the correction field and its
        uncertainty.
    model_label : str, optional
        How the page names the model (its file name).
    calibration : Calibration, CalibrationReport or dict, optional
        The :class:`calharp.Calibration` (or its saved report, a
        :class:`~calharp.calibration.CalibrationReport` or its dictionary) the model
        came from: per-photo in-sample and held-out figures, and the fit's own uncertainty map.
    photos : mapping of path to ndarray, optional
        The photos as :func:`photo_for_report` gives them; the others are read from disk
        (`read_photo`, default: the path, relative to `base_dir` first). A photo that cannot
        be read is drawn as a grey frame.
    scale_model : bool
        Rescale a model made for another image size (plain resizes) instead of refusing.
    title : str, optional
    generated : datetime, optional
        The time stamp (default: now, UTC).

    Returns
    -------
    str
        The page.

    Raises
    ------
    ValueError
        `result` is not a measurement, or a model is given and `result` lacks the raw points or
        was already corrected.

    Notes
    -----
    The page is built in named steps: :func:`_check_data`, :func:`_prepare` (the photos'
    results, their correction by the model, the frame, orientations, coverage and the
    calibration's roles: a :class:`_Set`), then its parts in the page's order of work: each
    photo (:func:`_photo_part`), the set (:func:`_set_part`), the model
    (:func:`_model_section`), the summary (:func:`_summary_part`) and the verdict; the page
    itself is :data:`calharp.report.page.PAGE` filled by :func:`_page`.
    """
    res = result if isinstance(result, MeasureResult) else _from_dict(result)
    _check_data(res, model)
    s = _prepare(res, model, model_label, calibration, photos, read_photo, base_dir,
                 scale_model)
    parts = [_photo_part(s, k) for k in s.order]
    table_rows = [p.table_row for p in parts]
    photo_sections = [p.section for p in parts]
    findings = {k: p.findings for k, p in zip(s.order, parts, strict=True)}
    any_external = any(p.external for p in parts)
    set_html, bow_svg = _set_part(s)
    model_html = ""
    if model is not None and s.size:
        model_html = _model_section(model, model_label, calibration, s.before, s.after,
                                    s.set_idx, s.size, s.params, scale_model, s.profile,
                                    bow_svg, s.role)
    cards, rows = _summary_part(s)
    verdict = _verdict_html([(s.names[k], f"photo-{k + 1}", s.role.get(k), findings[k])
                             for k in s.order], s.cov, s.groups, any_external, len(s.ok_idx))
    return _page(s, title or "calharp report", generated, cards, verdict, rows, table_rows,
                 photo_sections, set_html, model_html)


@dataclass
class _Set:
    """What the steps of :func:`build_report` read: the photos' results, their correction by
    the model, the frame of the set, its orientations and coverage, the calibration's rows
    and each photo's role in it, how the photos are found."""

    params: dict[str, Any]
    corrected_by: Any
    model: Any
    before: list[ImageResult]
    ok_idx: list[int]
    after: dict[int, ImageResult]
    after_err: dict[int, str]
    size: tuple[int, int] | None
    set_idx: list[int]
    groups: list[tuple[float, int]]
    cov: an.Coverage | None
    cal_rows: dict[str, Any]
    cal: _Calibration | None
    names: list[str]
    order: list[int]
    role: dict[int, str]
    photos: dict[str, np.ndarray]
    reader: Callable[[str], np.ndarray | None]
    saved_summary: Summary | None = None
    counter: Any = field(default_factory=lambda: iter(range(10**9)))
    profiles: dict[int, Any] = field(default_factory=dict)

    def profile(self, ln: Any) -> Any:
        """plot.line_profile, once per line of this page (the lines live as long as it)."""
        if id(ln) not in self.profiles:
            self.profiles[id(ln)] = (ln, plot_line_profile(ln))
        return self.profiles[id(ln)][1]


def _check_data(result: MeasureResult, model: Any) -> None:
    """Refuse what cannot be corrected by a model."""
    corrected_by = result.parameters.get("model")
    if model is not None:
        if corrected_by:
            raise ValueError(f"these results were measured through a model already "
                             f"({corrected_by}); report the photos measured without one")
        if not an.has_raw_points(result.images):
            raise ParameterError("these results hold no raw edge points, which correcting the "
                                 "lines by a model needs: measure with ",
                                 Name("raw_points", "raw=True"), ", or report the photos")


def _prepare(result: MeasureResult, model: Any, model_label: str | None, calibration: Any,
             photos: Mapping[str, np.ndarray] | None,
             read_photo: Callable[[str], np.ndarray | None] | None,
             base_dir: str | os.PathLike | None, scale_model: bool) -> _Set:
    """The photos' results, corrected by the model; the set's frame, orientations, coverage;
    the calibration's rows and each photo's role in it; the natural order of the photos."""
    params = result.parameters
    reader = read_photo or _default_reader(Path(base_dir) if base_dir else None,
                                           params.get("channel"))
    before = list(result.images)
    ok_idx = [k for k, im in enumerate(before) if not im.error]
    after, after_err = _correct(model, before, ok_idx, params, scale_model)
    size = an.main_size(before)
    set_idx = [k for k in ok_idx if size and (before[k].width, before[k].height) == size]
    # orientations and coverage over the photos of one camera frame (the most common size)
    # (an orientation needs more than one string: calharp.counts, as calibrate counts them)
    groups = an.string_orientations([before[k] for k in set_idx])
    cov = an.coverage([before[k] for k in set_idx], size, groups) if size else None
    cal = _Calibration.of(calibration)
    cal_rows = cal.rows() if cal is not None else {}
    names = [Path(str(im.path or f"photo {k + 1}")).name for k, im in enumerate(before)]
    order = sorted(range(len(before)), key=lambda k: natural_key(names[k]))
    # which photos the model was fitted to
    role: dict[int, str] = {}
    if cal is not None:
        for k in ok_idx:
            found = cal_rows.get(str(before[k].path)) or cal_rows.get(names[k])
            role[k] = "fit" if found else "held"
    return _Set(params=params, corrected_by=params.get("model"),
                model=model, before=before, ok_idx=ok_idx, after=after, after_err=after_err,
                size=size, set_idx=set_idx, groups=groups, cov=cov, cal_rows=cal_rows,
                cal=cal, names=names, order=order, role=role, photos=dict(photos or {}),
                reader=reader, saved_summary=result.saved_summary)


def _correct(model: Any, before: list[ImageResult],
             ok_idx: list[int], params: dict[str, Any], scale_model: bool
             ) -> tuple[dict[int, ImageResult], dict[int, str]]:
    """Each measured photo's edges corrected by the model (the page shows no corrected centre
    line), or why the model was refused for it."""
    after: dict[int, ImageResult] = {}
    after_err: dict[int, str] = {}
    if model is None:
        return after, after_err
    from ..pipeline import MeasureParams, remeasure

    mp = MeasureParams(t=float(params.get("t", 30.0)), m=int(params.get("m", 1)))
    for k in ok_idx:
        m, err = _fit_model(model, before[k].size, scale_model)
        if m is None:
            after_err[k] = str(err)
            continue
        after[k] = remeasure(replace(before[k], centres=[]), m, mp)
    return after, after_err


@dataclass(frozen=True)
class _PhotoPart:
    """One photo's row of the summary table, its section, its findings for the verdict, and
    whether it carries photo-quality figures (its own, or another tool's)."""

    table_row: str
    section: str
    findings: list[vd.Finding]
    external: bool


def _photo_part(s: _Set, k: int) -> _PhotoPart:
    """One photo: its row in the summary's table and its section (the photo with its lines,
    its figures, its diagnostics, the residual profiles)."""
    name = s.names[k]
    anchor = f"photo-{k + 1}"
    res = s.before[k]
    role = s.role
    if res.error:
        return _PhotoPart(
            f'<tr><td><a href="#{anchor}">{esc(name)}</a></td>'
            f'<td colspan="8" class="bad">{esc(res.error)}</td></tr>',
            f'<section class="photo" id="{anchor}"><h3>{esc(name)}</h3>'
            f'<p class="bad">Not measured: {esc(res.error)}</p></section>',
            vd.photo_diagnostics(res).findings, False)
    w, h = res.size
    shown = res.lines
    aft = s.after.get(k)
    if aft is not None:
        by_id = {ln.id: ln for ln in aft.lines}
        shown = [replace(ln, rms_px=by_id[ln.id].rms_px,
                         peak_to_peak_px=by_id[ln.id].peak_to_peak_px)
                 if ln.id in by_id else ln for ln in res.lines]
    prof_lines = aft.lines if aft is not None else res.lines
    pal = fg.Palette([ln.rms_px for ln in shown])
    gray = s.photos.get(str(res.path)) if res.path else None
    if gray is None and res.path:
        gray = s.reader(str(res.path))
    uri = fg.jpeg_data_uri(gray) if gray is not None else None
    pd = vd.photo_diagnostics(res)
    external = vd.carries_diagnostics(res)
    if aft is None and k in s.after_err:
        pd.rows.append(an.Diagnostic("corrected by the model", "no", None, False,
                                     s.after_err[k]))
        pd.findings.append(vd.model_finding(s.after_err[k]))
    o_row, o_find = vd.outliers(res.lines, aft.lines if aft is not None else None)
    pd.rows.append(o_row)
    if o_find is not None:
        pd.findings.append(o_find)
    sm = res.summary
    nstr = an.n_strings(res.lines)
    badge = _role_badge(role.get(k))
    n_warn = len(pd.findings)
    status = "OK" if not n_warn else f"{n_warn} warning{'s' * (n_warn > 1)}"
    cells = [("pooled RMS", sm.rms_px), ("mean line RMS", sm.mean_line_rms_px),
             ("d_max", sm.d_max_px)]
    if s.model is not None:
        cells.append(("after", aft.summary.mean_line_rms_px if aft else None))
    rcls = f' class="{role[k]}"' if k in role else ""
    table_row = (
        f'<tr{rcls}><td><a href="#{anchor}">{esc(name)}</a></td>'
        + (f'<td data-label="model">{_ROLE_TEXT[role[k]]}</td>' if role else "")
        + f'<td data-label="strings">{nstr}</td><td data-label="lines">{len(res.lines)}</td>'
        + "".join(f'<td data-label="{lab}">{_f(v)}</td>' for lab, v in cells)
        + f'<td data-label="verdict" class="{"ok" if not n_warn else "bad"}">'
        f'<a href="#{anchor}-diag">{status}</a></td></tr>')
    cap = ("Lines coloured by their RMS" + (" after the correction" if aft is not None else "")
           + "; labels id\u00b7s<string>; dashed: an edge paired with no other")
    svg_title = f"{name}: {len(res.lines)} lines of {nstr} strings. {cap}"
    prof_html, prof_cap = fg.profiles_html(prof_lines, pal, profile=s.profile)
    photo_note = "" if uri else ('<p class="note">The photo could not be read (not found '
                                 'next to the results); the lines are drawn on grey.</p>')
    fig_rows = _photo_figures(sm, aft, role.get(k, ""), res)
    out_html = _outliers_html(res.lines, aft.lines if aft is not None else None)
    cal_html = _photo_calibration(s, k, name)
    role_txt = f", {_ROLE_TEXT[role[k]]}" if k in role else ""
    section = (
        f'<section class="photo" id="{anchor}" data-photo="{esc(name)}">'
        f'<h3>{esc(name)}{badge} <small>{w}x{h} px, {nstr} strings, {len(res.lines)} '
        f'lines</small></h3><div class="pgrid"><div><figure>'
        f'{fg.photo_svg(shown, w, h, uri, pal, caption=svg_title)}'
        f'<figcaption>{esc(cap)}. Colour: line RMS (px) {pal.bar(f"cb{next(s.counter)}")}'
        f'</figcaption></figure>{photo_note}{figures_table(fig_rows, "px")}{out_html}'
        f'{cal_html}</div>'
        f'<div><h4 id="{anchor}-diag">Diagnostics</h4>{diag_table(pd.rows)}'
        + (diag_table(pd.string_rows, (f"per string ({pd.n_strings})", "median (range)"))
           if pd.string_rows else "") + '</div></div>'
        f'<details class="resid"><summary>Residual profile of each line'
        f'{" after the correction" if aft is not None else ""} ({len(prof_lines)} lines'
        f'{esc(role_txt)})</summary>'
        f'<p class="note">{esc(prof_cap)}</p><div class="profiles">{prof_html}</div>'
        '</details></section>')
    return _PhotoPart(table_row, section, pd.findings, external)


def _photo_figures(sm: Summary, aft: ImageResult | None, role: str, res: ImageResult
                   ) -> list[tuple[Any, ...]]:
    """A photo's table of figures: as measured, corrected, its centre lines."""
    fig_rows: list[tuple[Any, ...]] = [("as measured", _summary_row(sm))]
    if sm.n_outliers:
        fig_rows.append((f"as measured, without the {_n_out(sm)}", _summary_row(sm.clean)))
    if aft is not None:
        sa_k = aft.summary
        fig_rows.append(("corrected by the model", _summary_row(sa_k), role))
        if sa_k.n_outliers:
            fig_rows.append((f"corrected, without the {_n_out(sa_k)}",
                             _summary_row(sa_k.clean), role))
    if res.centres:
        fig_rows.append(("string centre lines", _summary_row(summarize(res.centres))))
    return fig_rows


def _figure(row: Any, key: str, sub: str = "mean_line_rms_px") -> float | None:
    """A figure of a calibration's photo (a :class:`~calharp.calibration.PhotoReport`):
    `sub` of its ``before`` or ``in_sample`` summary, or of its held-out figures; None where
    it has none."""
    if key == "held_out":
        v = {"rms_px": row.held_out_rms_px, "mean_line_rms_px": row.held_out_mean_line_rms_px,
             "shape_rms_px": row.held_out_shape_rms_px}.get(sub)
    else:
        v = getattr(getattr(row, key), sub)
    return None if v is None else float(v)


def _photo_calibration(s: _Set, k: int, name: str) -> str:
    """What the calibration says of a photo: its figures there, or that it was held out."""
    row = s.cal_rows.get(str(s.before[k].path)) or s.cal_rows.get(name)
    if row:
        return (f'<p class="note">In the calibration (its fitted lines of this photo, '
                f'mean line RMS): before {_f(_figure(row, "before"))}, '
                f'fitted {_f(_figure(row, "in_sample"))}, in its own '
                f'cross-validation (held out by {esc(s.cal.split if s.cal else "")}) '
                f'{_f(_figure(row, "held_out"))} px.</p>')
    if s.role.get(k) == "held":
        return ('<p class="note">Not one of the calibration\'s photos: its figures '
                'after the correction test the model on a photo it was not fitted to.'
                '</p>')
    return ""


def _set_part(s: _Set) -> tuple[list[str], str]:
    """Over the set: straightness against the distance from the centre, the bow of every
    line, the coverage of the frame, the orientations; and the bow map (for the model's)."""
    set_html: list[str] = []
    bow_svg = ""
    size, set_idx, names, role, before, after = (s.size, s.set_idx, s.names, s.role,
                                                 s.before, s.after)
    if not (size and set_idx):
        return set_html, bow_svg
    cov = s.cov
    assert cov is not None
    others = [names[k] for k in s.order if k in s.ok_idx and k not in set_idx]
    if others:
        set_html.append(
            f'<p class="note">Over the {len(set_idx)} photos of {size[0]}x{size[1]} px (the '
            f'most common size: one camera frame); not in these charts: '
            f'{esc(", ".join(others))}.</p>')
    series = []
    for j, k in enumerate(sorted(set_idx, key=lambda k: natural_key(names[k]))):
        name = names[k] + (f" ({_ROLE_TEXT[role[k]]})" if k in role else "")
        col = fg.categorical(j)
        xs = [an.centre_distance(ln, size) for ln in before[k].lines]
        series.append({"x": xs, "y": [ln.rms_px for ln in before[k].lines],
                       "colour": col, "label": name, "hollow": k in after})
        if k in after:
            series.append({"x": [an.centre_distance(ln, size) for ln in after[k].lines],
                           "y": [ln.rms_px for ln in after[k].lines], "colour": col,
                           "label": f"{name}, corrected"})
    log_y = bool(after)
    set_html.append(
        '<h3>Straightness against distance from the image centre</h3>'
        f'{fg.scatter_svg(series, "distance of the line from the image centre (px)", "line RMS (px)", log_y=log_y)}'  # noqa: E501
        f'{fg.legend_html(series)}<p class="note">Each point is one line: its RMS against '
        'the distance from the image centre to its TLS line. Radial distortion bends lines '
        'more the further they pass from the centre'
        + ('; hollow: before the correction, filled: after (log scale)' if after else '')
        + '.</p>')
    set_lines = [ln for k in set_idx for ln in before[k].lines]
    pal = fg.Palette([ln.rms_px for ln in set_lines])
    bow_lines = [(ln, pal(ln.rms_px)) for ln in set_lines]
    kb = fg.magnification([ln for ln, _ in bow_lines], size)
    bow_svg = fg.bow_map_svg(bow_lines, size, kb, profile=s.profile)
    set_html.append(
        f'<h3>The bow of every line over the frame</h3><div class="narrow">'
        f'{bow_svg}</div><p class="note">The '
        f'smoothed points of '
        f'every line of the {len(set_idx)} photos of {size[0]}x{size[1]} px, their residual '
        f'magnified \u00d7{kb:g} about the line\'s TLS line (grey); colour: line RMS.</p>')
    cov_text = _coverage_text(cov)
    set_html.append(
        '<div class="two"><div><h3>Coverage of the frame</h3>'
        f'{fg.coverage_svg(cov.strings, cov.orientations, size, cov.n_orientations)}'
        f'<p class="note">Strings crossing each of {cov.strings.shape[1]} x '
        f'{cov.strings.shape[0]} cells of the frame over all photos'
        + (' / their orientations' if cov.n_orientations > 1 else '')
        + f'; hatched: no string.</p><p>{esc(cov_text)}</p></div>'
        '<div><h3>Orientations photographed</h3>'
        f'{fg.orientations_svg(_group_photos(s.groups, before, s.ok_idx))}'
        f'<p>{esc(_orientation_text(s.groups))}</p></div></div>')
    return set_html, bow_svg


def _summary_part(s: _Set) -> tuple[list[str], list[tuple[Any, ...]]]:
    """The headline cards and the table of figures over all photos: as measured, corrected
    (fitted and held-out photos apart), the calibration's own figures, the centre lines."""
    ok_idx, before, after, role, order = s.ok_idx, s.before, s.after, s.role, s.order
    corrected_by, cal = s.corrected_by, s.cal
    all_lines = [ln for k in ok_idx for ln in before[k].lines]
    n_ok = len(ok_idx)
    s_all = summarize(all_lines, strings=[c for k in ok_idx for c in before[k].centres])
    # a saved file's stated figures (from the full-precision residuals it does not hold)
    js = s.saved_summary or s_all
    pooled = js.rms_px
    n_fit = sum(r == "fit" for r in role.values())
    n_held = sum(r == "held" for r in role.values())
    cards = [card("photos", f"{n_ok}" + (f" (+{len(before) - n_ok} failed)"
                                         if n_ok < len(before) else ""),
                  f"{n_fit} fitted, {n_held} held out" if role else ""),
             card("strings", str(sum(an.n_strings(before[k].lines) for k in ok_idx))),
             card("lines", str(len(all_lines))),
             card("mean line RMS", _f(js.mean_line_rms_px, " px"),
                  "as measured" + (f", through {corrected_by}" if corrected_by else "")),
             ]
    tail = [card("pooled RMS", _f(pooled, " px")),
            card("d_max", _f(js.d_max_px, " px"))]
    rows: list[tuple[Any, ...]] = [
        ("as measured" + (f" (through {corrected_by})" if corrected_by else ""),
         [pooled, js.mean_line_rms_px, js.d_max_px, js.max_px, js.shape_rms_px,
          js.noise_px])]
    if s_all.n_outliers:
        rows.append((f"as measured, without the {_n_out(s_all)}", _summary_row(s_all.clean)))
    if after:
        groups_after = ([("fit", "fitted photos"), ("held", "held-out photos")] if role
                        else [("", "")])
        for r, lab in groups_after:
            ks = [k for k in order if k in after and role.get(k, "") == r]
            if not ks:
                continue
            sa = summarize([ln for k in ks for ln in after[k].lines],
                           strings=[c for k in ks for c in after[k].centres])
            if r:
                cards.append(card(f"{lab}, corrected", _f(sa.mean_line_rms_px, " px"),
                                  f"mean line RMS, {len(ks)} photo{'s' * (len(ks) > 1)}", r))
                rows.append((f"corrected by the model: {lab} ({len(ks)})", _summary_row(sa), r))
                if sa.n_outliers:
                    rows.append((f"corrected: {lab}, without the {_n_out(sa)}",
                                 _summary_row(sa.clean), r))
            else:
                cards.append(card("after correction", _f(sa.mean_line_rms_px, " px"),
                                  "mean line RMS"))
                rows.append(("corrected by the model", _summary_row(sa)))
                if sa.n_outliers:
                    rows.append((f"corrected, without the {_n_out(sa)}", _summary_row(sa.clean)))
    if cal is not None and cal.photos:
        ph = cal.photos
        split = cal.split
        mean = lambda key, sub: _mean([_figure(p, key, sub) for p in ph])  # noqa: E731
        for lab, key in (("calibration, its fitted lines: before", "before"),
                         ("calibration, its fitted lines: fitted", "in_sample"),
                         (f"calibration's own cross-validation (held out by {split})",
                          "held_out")):
            rows.append((lab + " (mean over its photos)",
                         [mean(key, "rms_px"), mean(key, "mean_line_rms_px"),
                          mean(key, "d_max_px"), mean(key, "max_px"),
                          mean(key, "shape_rms_px"), mean(key, "noise_px")], "fit"))
        pred = cal.predicted_error_px
        if pred is None:
            pred = mean("held_out", "mean_line_rms_px")
        cards.append(card("calibration's own cross-validation", _f(pred, " px"),
                          f"held out by {split}, mean line RMS", "fit"))
    cards += tail  # the model's figures beside the measured ones, the secondary ones after
    cen = [ln for k in ok_idx for ln in before[k].centres]
    if cen:
        rows.append(("string centre lines", _summary_row(summarize(cen))))
    return cards, rows


def _page(s: _Set, title: str, generated: _dt.datetime | None, cards: list[str], verdict: str,
          rows: list[tuple[Any, ...]], table_rows: list[str], photo_sections: list[str],
          set_html: list[str], model_html: str) -> str:
    """The page: :data:`calharp.report.page.PAGE` filled with its parts."""
    after_head = "<th>after</th>" if s.model is not None else ""
    role_head = "<th>model</th>" if s.role else ""
    stamp = (generated or _dt.datetime.now(_dt.UTC)).isoformat(timespec="seconds")
    nav = ('<nav><a href="#summary">Summary</a><a href="#photos">Photos</a>'
           + ('<a href="#set">Over the set</a>' if set_html else '')
           + ('<a href="#model">Model</a>' if model_html else '') + '</nav>')
    notes = (
        (' After: mean line RMS of the lines corrected by the model.' if s.model is not None
         else '')
        + (' Fitted: one of the photos of the calibration (its figures after the correction '
           'are in-sample); held out: a photo it was not fitted to (a test of the model).'
           if s.role else ''))
    return PAGE.substitute(
        title=esc(title), css=CSS, nav=nav, cards="".join(cards), verdict=verdict,
        figures=figures_table(rows, "all photos, px"), role_head=role_head,
        after_head=after_head, table_rows="".join(table_rows), table_notes=notes,
        photos="".join(photo_sections),
        set=(f'<section id="set"><h2>Over the set</h2>{"".join(set_html)}</section>'
             if set_html else ""),
        model=model_html, params=esc(json.dumps(s.params, indent=1, sort_keys=True)),
        version=esc(__version__), stamp=stamp)


# -- pieces --------------------------------------------------------------------------------------
_f = table  # a figure of a table (calharp.numbers)


def _mean(vals: Sequence[float | None]) -> float | None:
    v = [x for x in vals if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else None


def _group_photos(groups: Sequence[tuple[float, int]], before: Sequence[ImageResult],
                  ok_idx: Sequence[int]) -> list[tuple[float, int, int]]:
    photos: list[set[int]] = [set() for _ in groups]
    for k in ok_idx if groups else []:
        for ln in before[k].lines:
            if ln.string is not None:
                photos[an.group_of(ln.angle_deg, groups)].add(k)
    return [(g, n, len(p)) for (g, n), p in zip(groups, photos, strict=True)]


def _orientation_text(groups: Sequence[tuple[float, int]]) -> str:
    n = len(groups)
    angles = ", ".join(fg.angle_text(g) for g, _ in sorted(groups,
                                                            key=lambda g: round(g[0]) % 180))
    if n == 0:
        return "No string found."
    if n == 1:
        return (f"One orientation ({angles}): the lines cannot constrain a distortion model "
                "across the strings (calharp calibrate refuses). Turn the camera (or the harp) "
                "and photograph it at 0, 45, 90 and 135 degrees.")
    if n < 4:
        return (f"{n} orientations ({angles}): enough for a radial model; a polynomial model "
                "is poorly constrained away from the lines. Four orientations (0, 45, 90, 135 "
                "degrees) pin it down.")
    return f"{n} orientations ({angles}): enough to constrain a polynomial model."


def _coverage_text(cov: an.Coverage) -> str:
    parts = [f"Strings cross {100 * cov.covered_fraction:.0f}% of the frame's cells."]
    if cov.uncovered:
        parts.append("No string crosses the " + ", ".join(cov.uncovered) + ": a correction "
                     "fitted to these photos is extrapolated there; move the harp (or the "
                     "camera) so that strings reach it.")
    else:
        parts.append("Every zone of the frame (corners, edges, centre) is crossed by strings.")
    if cov.one_orientation:
        parts.append("Seen in one orientation only: the " + ", ".join(cov.one_orientation)
                     + ".")
    return " ".join(parts)


_ROLE_TEXT = {"fit": "fitted", "held": "held out"}
_ROLE_TIP = {"fit": "one of the photos the calibration fitted the model to: its figures after "
                    "the correction are in-sample",
             "held": "not one of the calibration's photos: its figures after the correction "
                     "test the model on a photo it was not fitted to"}


def _role_badge(r: str | None) -> str:
    if r is None:
        return ""
    return f'<span class="role {r}" title="{esc(_ROLE_TIP[r])}">{_ROLE_TEXT[r]}</span>'


def _item(f: vd.Finding) -> str:
    """One verdict item; its full warnings folded beneath."""
    if not f.details:
        return f'<li class="vi">{esc(f.line())}</li>'
    more = "".join(f"<li>{esc(d)}</li>" for d in f.details)
    return (f'<li class="vi"><details><summary>{esc(f.line())}</summary><ul>{more}</ul>'
            '</details></li>')


def _verdict_html(per_photo: list[tuple[str, str, str | None, list[vd.Finding]]],
                  cov: an.Coverage | None, groups: Sequence[tuple[float, int]],
                  any_external: bool, n_ok: int) -> str:
    """The verdict: what concerns the whole set, then at most :data:`verdict.MAX_ITEMS` items
    per photo that warns (grouped by kind, with counts and the worst case), the photos that do
    not warn named on one line."""
    measured = [fs for _, _, _, fs in per_photo if not any(f.kind == "failed" for f in fs)]
    common = frozenset(vd.common_kinds(measured))
    set_items = []
    for kind in sorted(common, key=lambda k: vd.KINDS.get(k, (99, ""))[0]):
        named = [(n, next(f for f in fs if f.kind == kind)) for n, _, _, fs in per_photo
                 if any(f.kind == kind for f in fs)]
        set_items.append(_item(vd.set_finding(kind, named)))
    if cov is not None and cov.uncovered:
        set_items.append(f'<li class="vi">coverage: no string crosses the '
                         f'{esc(", ".join(cov.uncovered))}</li>')
    if len(groups) < 4 and n_ok:
        set_items.append(f'<li class="vi">orientations: {esc(_orientation_text(groups))}</li>')
    photo_items, quiet = [], []
    for name, anchor, r, fs in per_photo:
        items = vd.photo_items(fs, common)
        link = f'<a href="#{anchor}">{esc(name)}</a>{_role_badge(r)}'
        if not items:
            quiet.append(link)
            continue
        photo_items.append(f'<li class="vphoto" data-photo="{esc(name)}">{link}'
                           f'<ul class="items">{"".join(_item(f) for f in items)}</ul></li>')
    note = ("" if any_external else
            '<p class="note">These results carry no photo-quality figures (SNR, blur, JPEG '
            'blocking, clipping): the diagnostics below are those of the measurement itself '
            '(strings found and paired, how far they cross the frame, coverage, '
            'orientations).</p>')
    if not set_items and not photo_items:
        return (f'<div class="verdict ok" id="verdict"><b>Verdict:</b> no diagnostic warns.'
                f'</div>{note}')
    parts = ['<div class="verdict warn" id="verdict"><h3>Verdict</h3>']
    if set_items:
        parts.append(f'<ul class="set">{"".join(set_items)}</ul>')
    if photo_items:
        parts.append(f'<ul class="photos">{"".join(photo_items)}</ul>')
    if quiet and photo_items:
        parts.append(f'<p class="quiet">No further warning: {", ".join(quiet)}.</p>')
    elif quiet and not set_items:
        parts.append(f'<p class="quiet">No warning: {", ".join(quiet)}.</p>')
    parts.append("</div>")
    return "".join(parts) + note


def _ambiguity_html(rows: Any) -> str:
    """The candidates the calibration could not tell from the model (``fit.ambiguity`` of the
    model file), and how far their fields are from it modulo a homography."""
    try:
        body = "".join(
            f"<tr><td>{esc(str(a['name']))}</td><td>{_f(a.get('held_out_mean_line_rms_px'))}"
            f"</td><td>{_f(a['max_px'])}</td><td>{_f(a['rms_px'])}</td>"
            f"<td>({a['at_px'][0]:.0f}, {a['at_px'][1]:.0f})</td></tr>" for a in rows or [])
    except (KeyError, TypeError, IndexError, ValueError):
        return ""
    if not body:
        return ""
    return ('<div><h3>Ambiguity</h3><table><tr><th>candidate</th><th>predicted (px)</th>'
            '<th>field difference max (px)</th><th>RMS (px)</th><th>where (x, y)</th></tr>'
            f'{body}</table><p class="note">Candidates whose predicted error on held-out lines '
            'was within the noise of the best, and how far their corrections are from this '
            'one modulo a homography: what the photos cannot decide.</p></div>')


def _model_section(model: Any, label: str | None, calibration: Any,
                   before: Sequence[ImageResult], after: dict[int, ImageResult],
                   set_idx: Sequence[int], size: tuple[int, int], params: dict[str, Any],
                   scale: bool, profile: Callable[[Any], Any], bow_before: str,
                   role: Mapping[int, str]) -> str:
    from ..plot import CMAP, FIELD_CMAP, field_samples

    name = label or getattr(model, "type_name", "") or type(model).__name__
    m, err = _fit_model(model, size, scale)
    parts = [f'<section id="model"><h2>The model: {esc(name)}</h2>']
    desc = getattr(model, "type_name", type(model).__name__)
    if hasattr(model, "degree"):
        desc += f", degree {model.degree}"
    fit = (getattr(model, "meta", None) or {}).get("fit") or {}
    if fit:
        desc += (f"; fitted on {fit.get('n_lines', '?')} lines, RMS "
                 f"{_f(fit.get('rms_before_px'))} \u2192 {_f(fit.get('rms_after_px'))} px")
    parts.append(f"<p>{esc(desc)}.</p>")
    if m is None:
        parts.append(f'<p class="bad">{esc(err)}</p></section>')
        return "".join(parts)
    samp = field_samples(m, size)
    parts.append(
        '<div class="two"><div><h3>Correction field</h3>'
        f'{fg.field_svg(samp, size)}'
        f'{fg.colour_bar(samp["max_px"], FIELD_CMAP, "cbf", "displacement (px)")}'
        f'<p class="note">undistort(p) \u2212 p: magnitude (px, contours) and direction (arrows '
        f'magnified \u00d7{samp["gain"]:.3g}); largest {_f(samp["max_px"])} px. Straightness '
        'cannot see a homography of the corrected image: the field is known modulo one.</p>'
        '</div>')
    sigma, note = None, ""
    if calibration is not None and hasattr(calibration, "fit"):
        fs = np.asarray(getattr(calibration.fit, "field_sigma_px", np.zeros((0, 0))))
        if fs.ndim == 2 and fs.size:
            sigma, note = fs, "the calibration's own (first-order, from its fit)"
    if sigma is None:
        sigma, note = an.uncertainty(m, [before[k] for k in set_idx], size,
                                     float(params.get("t", 30.0)))
    if sigma is not None:
        gs = fg.grid_samples(sigma, size)
        parts.append(
            f'<div><h3>Predicted uncertainty</h3>{fg.field_svg(gs, size, cmap=CMAP)}'
            f'{fg.colour_bar(gs["max_px"], CMAP, "cbu", "1-sigma (px)")}<p class="note">'
            '1-sigma uncertainty of the corrected position modulo a homography (what '
            'straightness can see), a band for the whole frame at once, up to '
            f'{_f(float(np.nanmax(sigma)))} px: {esc(note)}. '
            'Where it is large the lines do not pin the model down.</p></div></div>')
    else:
        parts.append(f'<div><h3>Predicted uncertainty</h3><p class="note">{esc(note)}</p>'
                     '</div></div>')
    parts.append(_ambiguity_html(fit.get("ambiguity")))
    lines_b = [ln for k in set_idx for ln in before[k].lines]
    kinds = [("fit", "fitted photos"), ("held", "held-out photos")] if role else [("", "")]
    afters = [(r, lab, [ln for k in set_idx if k in after and role.get(k, "") == r
                        for ln in after[k].lines]) for r, lab in kinds]
    afters = [x for x in afters if x[2]]
    if afters:
        kb = fg.magnification(lines_b, size)
        # the same lines, scale and colours as over the set
        cols = [f'<div><h4>Before the correction</h4>{bow_before}<p class="note">Residuals '
                f'magnified \u00d7{kb:g}.</p></div>']
        for r, lab, lines_a in afters:
            pal = fg.Palette([ln.rms_px for ln in lines_a])
            ka = fg.magnification(lines_a, size)
            whose = f" of the {lab}" if lab else ""
            cols.append(
                f'<div><h4>After the correction{esc(whose)}{_role_badge(r or None)}</h4>'
                f'{fg.bow_map_svg([(ln, pal(ln.rms_px)) for ln in lines_a], size, ka, profile=profile)}'  # noqa: E501
                f'<p class="note">Residuals magnified \u00d7{ka:g}; mean line RMS '
                f'{_f(summarize(lines_a).mean_line_rms_px)} px (colour: line RMS, 0 to '
                f'{_f(pal.vmax)} px).</p></div>')
        parts.append(
            '<h3>What the corrected lines still show</h3><div class="two">' + "".join(cols)
            + '</div><p class="note">A pattern shared by neighbouring lines is distortion the '
            'model leaves; independent wiggles are the strings and the noise.'
            + (' Fitted photos show what the fit could not remove; held-out photos, how the '
               'model does on photos it has not seen.' if role else '') + '</p>')
    parts.append("</section>")
    return "".join(parts)

