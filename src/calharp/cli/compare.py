"""``calharp compare``: several corrections judged on the same harp photos."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from .options import (
    EXIT_FAILED,
    EXIT_OK,
    UsageError,
    add_batch_options,
    add_camera_options,
    add_journal_options,
    add_measurement_group,
    check_outputs,
    fmt,
    journal_kept,
    journal_path,
    load_model_arg,
    measure_batch,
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
    add_journal_options(p)
    add_batch_options(p, quiet_help="no progress on stderr while the photos are measured")
    add_measurement_group(p)


def run(a: argparse.Namespace) -> int:
    """Run ``calharp compare``; return the exit status."""
    from ..comparison import compare, field_plot_names, model_labels
    from ..io import expand_inputs, natural_key, write_json_atomic

    params = params_from_args(a)
    paths = sorted(expand_inputs(a.images), key=natural_key)  # harp2 before harp10
    labels = model_labels(a.models)
    plots = [Path(a.plot) / n for n in field_plot_names(labels)] if a.plot else []
    journal, keep = journal_path(a, [a.json])
    check_outputs([a.json, journal, *plots], [*paths, *a.models])
    if len(set(a.models)) < len(a.models):
        raise UsageError("a model is given twice")
    models = [load_model_arg(m, a.camera_id) for m in a.models]
    with journal_kept(journal, keep):
        measured = measure_batch(a, paths, params, name="compare", journal=journal,
                                 resume=a.resume)
        cmp = compare(measured, models, params, model_names=a.models, scale_model=a.scale_model)
        cmp = replace(cmp, photos=[replace(ph, error=words(ph.error)) if ph.error else ph
                                   for ph in cmp.photos])  # in the command line's words
        for r, ph in zip(measured.images, cmp.photos, strict=True):
            if r.error is None and ph.error is not None:  # a model refused (measure errors shown)
                print(f"calharp compare: {ph.error}", file=sys.stderr)
        print_comparison(cmp)
        if plots and cmp.size is not None:
            from ..plot import plot_field

            for fc, plot in zip(cmp.fields, plots, strict=True):
                la, lb = labels[fc.a], labels[fc.b]
                plot_field(fc.residual_map, cmp.size, plot, title=f"{la} vs {lb}",
                           what="difference of the two corrections",
                           bar_label="difference between the two models (px)",
                           note=f"{la} - H({lb}), H the best homography; ")
        if a.json:
            write_json_atomic(a.json, cmp.to_dict())
        return EXIT_FAILED if cmp.errors else EXIT_OK


def print_comparison(cmp) -> None:
    """The tables of ``calharp compare``: per photo, pooled, and the fields' differences."""
    labels = cmp.labels
    w = max([len(lb) for lb in labels] + [13])
    head = (f"{'':<2}{'model':<{w}} {'lines':>5} {'RMS px':>9} {'max px':>9} "
            f"{'mean line RMS':>13} {'d_max':>9} {'shape':>9} {'+-':>7} {'noise':>7}")

    def line(label, s):
        return (f"  {label:<{w}} {s.n_lines:>5} {fmt(s.rms_px, 4, 9)} {fmt(s.max_px, 4, 9)} "
                f"{fmt(s.mean_line_rms_px, 4, 13)} {fmt(s.d_max_px, 4, 9)} "
                f"{fmt(s.shape_rms_px, 4, 9)} {fmt(s.shape_rms_err_px, 4, 7)} "
                f"{fmt(s.noise_px, 4, 7)}")

    ok = cmp.measured
    for ph in ok:
        r = ph.before
        print(f"\n{r.path}  ({r.width}x{r.height})")
        print(head)
        print(line("(uncorrected)", r.summary))
        for j, after in enumerate(ph.after):
            print(line(labels[j], after.summary))
        for lb, im in [("(uncorrected)", r), *zip(labels, ph.after, strict=True)]:
            for note in outlier_notes(im.lines):
                print(f"  {lb}: {note}")
            if (wo := without_outliers(im.summary)) is not None:
                print(f"  {lb}: {wo}")
        if r.centres:
            print(f"  {len(r.centres)} string centre lines:")
            print(line("(uncorrected)", r.centre_summary))
            for j, after in enumerate(ph.after):
                print(line(labels[j], after.centre_summary))
    if ok:
        print("(shape: the strings' straightness with the photo's noise taken out, what the "
              "model leaves; noise: that of one edge; docs/method.md)")
        print(f"\nall {len(ok)} photo(s)")
        print(head)
        print(line("(uncorrected)", cmp.pooled_before()))
        for j, lb in enumerate(labels):
            s = cmp.pooled(j)
            print(line(lb, s))
            if (wo := without_outliers(s)) is not None:
                print(f"  {lb}: {wo}")
    if cmp.fields:
        size = cmp.size
        print(f"\nfield difference over the {size[0]}x{size[1]} frame, after the best homography "
              "(raw: without it)")
        for fc in cmp.fields:
            fd = fc.difference
            print(f"  {labels[fc.a]} vs {labels[fc.b]}: max {fmt(fd.max_px)} px, RMS "
                  f"{fmt(fd.rms_px)} px (raw: max {fmt(fd.raw_max_px, 3)} px, RMS "
                  f"{fmt(fd.raw_rms_px, 3)} px)")
