"""``calharp compare``: several corrections judged on the same harp photos."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .options import (
    EXIT_FAILED,
    EXIT_OK,
    UsageError,
    add_camera_options,
    add_measurement_group,
    check_outputs,
    fmt,
    load_model_arg,
    model_for_image,
    outlier_notes,
    params_from_args,
    without_outliers,
    words,
)

HELP = """Judge several distortion corrections on the same harp photos.

Each photo is measured once (edges, lines, pairing); its raw edge points are then corrected by
each model and measured again exactly as `calharp measure --model` does (same smoothing, same
figures: the numbers are identical). The table shows, per photo and pooled over the photos, the
pooled RMS distance to the lines, the largest residual and the mean line RMS, for the photo
uncorrected and under each model, and beside them the shape: the strings' straightness with
the photo's noise (measured from each string's two edges) taken out, what each model leaves
(docs/method.md, section 6b).

Then, for each pair of models, the difference of their corrections over the frame after
removing the best homography of the corrected image (which straightness cannot see): max and
RMS (px), and the same without the homography. With --plot, a picture per pair named after the
two models (DIR/field_<A>_vs_<B>.png): the magnitude of the difference over the frame, with
arrows.

Models: calharp.model/1 JSON files, or any tool's calibration calharp reads (OpenCV, ROS,
COLMAP, mrcal, discorpy), recognised by content.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``calharp compare``."""
    p.add_argument("images", nargs="+", help="harp photos (ideally ones no model was fitted on)")
    p.add_argument("--model", action="append", required=True, metavar="MODEL", dest="models",
                   help="a model to judge (repeat the option for each)")
    p.add_argument("--json", metavar="FILE", help="write the figures as JSON (calharp.compare/1)")
    p.add_argument("--plot", metavar="DIR",
                   help="write a picture of each pair's field difference into DIR "
                        "(field_<A>_vs_<B>.png, after the models' file names)")
    add_camera_options(p)
    add_measurement_group(p)


def _labels(paths: list[str]) -> list[str]:
    names = [Path(m).name for m in paths]
    if len(set(names)) < len(names):
        names = list(paths)
    if len(set(names)) < len(names):
        names = [f"{n} #{i + 1}" for i, n in enumerate(names)]
    return names


def plot_names(labels: list[str], pairs: list[tuple[int, int]]) -> list[str]:
    """The pictures of --plot, named after the models: ``field_<a>_vs_<b>.png`` (their file
    names without extension, characters other than letters, digits, ``.``, ``-`` and ``_``
    replaced by ``_``; a pair whose name is taken gets ``_2``, ``_3``...)."""
    import re

    def safe(label: str) -> str:
        return re.sub(r"[^A-Za-z0-9._-]+", "_", Path(label).stem or label).strip("_") or "model"

    out: list[str] = []
    for i, j in pairs:
        base = f"field_{safe(labels[i])}_vs_{safe(labels[j])}"
        name, k = f"{base}.png", 2
        while name in out:
            name, k = f"{base}_{k}.png", k + 1
        out.append(name)
    return out


def run(a: argparse.Namespace) -> int:
    """Run ``calharp compare``; return the exit status."""
    from ..io import InputError, expand_inputs, natural_key, write_json_atomic
    from ..models.compare import apply_homography, field_difference
    from ..pipeline import measure_image, remeasure
    from ..results import MeasureResult, counts_of

    params = params_from_args(a)
    paths = sorted(expand_inputs(a.images), key=natural_key)  # harp2 before harp10
    labels = _labels(a.models)
    pairs = [(i, j) for i in range(len(a.models)) for j in range(i + 1, len(a.models))]
    plots = [Path(a.plot) / n for n in plot_names(labels, pairs)] if a.plot else []
    check_outputs([a.json, *plots], [*paths, *a.models])
    if len(set(a.models)) < len(a.models):
        raise UsageError("a model is given twice")
    models = [load_model_arg(m, a.camera_id) for m in a.models]
    errors: list[str] = []
    per_model: list[list] = [[] for _ in models]
    before, rows, size = [], [], None
    for path in paths:
        try:
            r = measure_image(path, params)
        except InputError as exc:
            print(f"calharp compare: {words(exc)}", file=sys.stderr)
            errors.append(words(exc))
            rows.append({"path": str(path), "error": words(exc)})
            continue
        try:
            ms = [model_for_image(m, mp, r.width, r.height, a.scale_model, str(path))
                  for m, mp in zip(models, a.models, strict=True)]
        except InputError as exc:
            print(f"calharp compare: {words(exc)}", file=sys.stderr)
            errors.append(words(exc))
            rows.append({"path": str(path), "error": words(exc)})
            continue
        size = size or (r.width, r.height)
        before.append(r)
        row = {"path": str(path), "width": r.width, "height": r.height,
               "uncorrected": r.summary.to_dict(),
               "uncorrected_centres": r.centre_summary.to_dict(), "models": {}, "centres": {}}
        row["outliers"] = {"(uncorrected)": [ln.id for ln in r.lines if ln.outlier]}
        for k, m in enumerate(ms):
            after = remeasure(r, m, params)
            per_model[k].append(after)
            row["models"][labels[k]] = after.summary.to_dict()
            row["centres"][labels[k]] = after.centre_summary.to_dict()
            row["outliers"][labels[k]] = [ln.id for ln in after.lines if ln.outlier]
        rows.append(row)

    w = max([len(lb) for lb in labels] + [13])
    head = (f"{'':<2}{'model':<{w}} {'lines':>5} {'RMS px':>9} {'max px':>9} "
            f"{'mean line RMS':>13} {'d_max':>9} {'shape':>9} {'+-':>7} {'noise':>7}")

    def line(label, s):
        return (f"  {label:<{w}} {s.n_lines:>5} {fmt(s.rms_px, 4, 9)} {fmt(s.max_px, 4, 9)} "
                f"{fmt(s.mean_line_rms_px, 4, 13)} {fmt(s.d_max_px, 4, 9)} "
                f"{fmt(s.shape_rms_px, 4, 9)} {fmt(s.shape_rms_err_px, 4, 7)} "
                f"{fmt(s.noise_px, 4, 7)}")

    for k, r in enumerate(before):
        print(f"\n{r.path}  ({r.width}x{r.height})")
        print(head)
        print(line("(uncorrected)", r.summary))
        for j in range(len(models)):
            print(line(labels[j], per_model[j][k].summary))
        for lb, im in [("(uncorrected)", r)] + [(labels[j], per_model[j][k])
                                                 for j in range(len(models))]:
            for note in outlier_notes(im.lines):
                print(f"  {lb}: {note}")
            if (wo := without_outliers(im.summary)) is not None:
                print(f"  {lb}: {wo}")
        if r.centres:
            print(f"  {len(r.centres)} string centre lines:")
            print(line("(uncorrected)", r.centre_summary))
            for j in range(len(models)):
                print(line(labels[j], per_model[j][k].centre_summary))
    pooled = {}
    if before:
        print("(shape: the strings' straightness with the photo's noise taken out, what the "
              "model leaves; noise: that of one edge; docs/method.md)")
        print(f"\nall {len(before)} photo(s)")
        print(head)
        print(line("(uncorrected)", MeasureResult(images=before, parameters={}).summary))
        for j in range(len(models)):
            s = MeasureResult(images=per_model[j], parameters={}).summary
            pooled[labels[j]] = {**s.to_dict(), "n_images": len(paths),
                                 "n_failed": len(paths) - len(before),
                                 "counts": counts_of(per_model[j])}
            print(line(labels[j], s))
            if (wo := without_outliers(s)) is not None:
                print(f"  {labels[j]}: {wo}")

    diffs = []
    if pairs:
        if size is None:
            size = next((tuple(m.image_size) for m in models
                         if getattr(m, "image_size", None) is not None), None)
        if size is None:
            raise InputError("no photo measured and no model records its image size: cannot "
                             "compare the fields")
        print(f"\nfield difference over the {size[0]}x{size[1]} frame, after the best homography "
              "(raw: without it)")
        for (i, j), plot in zip(pairs, plots or [None] * len(pairs), strict=True):
            mi = model_for_image(models[i], a.models[i], size[0], size[1], a.scale_model,
                                 "the comparison")
            mj = model_for_image(models[j], a.models[j], size[0], size[1], a.scale_model,
                                 "the comparison")
            fd = field_difference(mi, mj, size)
            print(f"  {labels[i]} vs {labels[j]}: max {fmt(fd.max_px)} px, RMS {fmt(fd.rms_px)} "
                  f"px (raw: max {fmt(fd.raw_max_px, 3)} px, RMS {fmt(fd.raw_rms_px, 3)} px)")
            diffs.append({"a": labels[i], "b": labels[j], "max_px": fd.max_px,
                          "rms_px": fd.rms_px, "raw_max_px": fd.raw_max_px,
                          "raw_rms_px": fd.raw_rms_px, "n_points": fd.n_points,
                          "homography_b_to_a": fd.homography.tolist()})
            if plot is not None:
                from ..plot import plot_field

                hh = fd.homography

                def diff(p, mi=mi, mj=mj, hh=hh):
                    return p + (mi.undistort(p) - apply_homography(hh, mj.undistort(p)))

                plot_field(diff, size, plot, title=f"{labels[i]} vs {labels[j]}",
                           what="difference of the two corrections",
                           bar_label="difference between the two models (px)",
                           note=f"{labels[i]} - H({labels[j]}), H the best homography; ")
    if a.json:
        write_json_atomic(a.json, {
            "schema": "calharp.compare/1", "models": list(a.models), "labels": labels,
            "parameters": params.to_dict(), "photos": rows, "pooled": pooled,
            "field_differences": diffs, "errors": errors})
    return EXIT_FAILED if errors else EXIT_OK
