"""``calharp validate``: straightness of held-out photos corrected by a model."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from .options import (
    EXIT_FAILED,
    EXIT_OK,
    add_batch_options,
    add_camera_options,
    add_journal_options,
    add_measurement_group,
    check_outputs,
    fmt,
    harp_doubts,
    journal_kept,
    journal_path,
    load_model_arg,
    measure_batch,
    outlier_notes,
    params_from_args,
    split_text,
    without_outliers,
    words,
)

HELP = """Straightness of photos corrected by a model, before and after.

The photos should be ones the model was not fitted on. The edge points are corrected by the
model (no image resampling) and measured as by `calharp measure --model`; the table shows each
photo's figures before and after, over the string edges (as `calharp measure`; calibrate fits
and reports the strings' centre lines). The model is checked to be a correction of each photo's
frame first (a degenerate model, which would make every line "straight", is refused).
Beside the classic figures (the seed's S, noise included), "shape after" is the strings'
straightness with the photo's noise taken out, each string's noise measured from its two
edges: what the model leaves (docs/method.md, section 6b).
JSON: schema calharp.validate/1 (docs/schemas.md).
"""

SCHEMA_VALIDATE = "calharp.validate/1"


def fmt8(v: float | None) -> str:
    return fmt(v, 4, 8)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``calharp validate``."""
    p.add_argument("images", nargs="+", help="harp photos the model was not fitted on, or "
                   "folders of them")
    p.add_argument("--model", required=True, metavar="MODEL",
                   help="calharp.model/1 JSON or a third-party calibration")
    add_camera_options(p)
    p.add_argument("--json", metavar="FILE",
                   help="write before/after figures as JSON (calharp.validate/1); - = stdout")
    p.add_argument("--csv", metavar="FILE", help="write one row per photo as CSV; - = stdout")
    p.add_argument("--plot", metavar="DIR",
                   help="write for each photo a picture of the residuals of its lines "
                        "corrected by the model (DIR/<photo>_residuals.png)")
    add_journal_options(p)
    add_batch_options(p)
    add_measurement_group(p)


def run(a: argparse.Namespace) -> int:
    """Run ``calharp validate``; return the exit status."""
    from ..io import expand_inputs, natural_key, write_json_atomic, write_text_atomic
    from ..validation import validate

    params = params_from_args(a)
    paths = sorted(expand_inputs(a.images), key=natural_key)  # harp2 before harp10
    plots = [Path(a.plot) / f"{Path(p).stem}_residuals.png" for p in paths] if a.plot else []
    journal, keep = journal_path(a, [a.json, a.csv])
    check_outputs([a.json, a.csv, journal, *plots], [*paths, a.model])
    model = load_model_arg(a.model, a.camera_id)
    with journal_kept(journal, keep):
        measured = measure_batch(a, paths, params, name="validate", journal=journal,
                                 resume=a.resume)
        val = validate(measured, model, params, scale_model=a.scale_model, model_name=a.model)
        val = replace(val, errors=[words(e) for e in val.errors])  # in the command line's words
        for e in val.errors[measured.n_failed:]:  # refused models (measure errors are shown)
            print(f"calharp validate: {e}", file=sys.stderr)
        for row in val.rows:
            for d in harp_doubts(row.before):
                print(f"calharp validate: warning: {d}", file=sys.stderr)
            if a.plot:
                from ..plot import plot_residuals

                stem = Path(str(row.path)).stem
                plot_residuals(row.after, Path(a.plot) / f"{stem}_residuals.png",
                               corrected_by=Path(a.model).name)
        if a.json:
            write_json_atomic(a.json, val.to_dict())
        if a.csv:
            write_text_atomic(a.csv, val.to_csv())
        if not a.quiet and "-" not in (a.json, a.csv):
            print(f"{'photo':<32} {'edges':>5} {'RMS before':>10} {'after':>9} "
                  f"{'mean line before':>17} {'after':>9} {'d_max after':>11} "
                  f"{'shape after':>11} {'+-':>7} {'noise':>7}   [px]")
            for row in val.rows:
                b, s = row.before.summary, row.after.summary
                print(f"{Path(str(row.path)).name:<32} {b.n_lines:>5} {fmt8(b.rms_px):>10} "
                      f"{fmt8(s.rms_px):>9} {fmt8(b.mean_line_rms_px):>17} "
                      f"{fmt8(s.mean_line_rms_px):>9} {fmt8(s.d_max_px):>11} "
                      f"{fmt(s.shape_rms_px, 4, 11)} {fmt(s.shape_rms_err_px, 4, 7)} "
                      f"{fmt(s.noise_px, 4, 7)}")
                for note in outlier_notes(row.after.lines):
                    print(f"  after: {note}")
                if (wo := without_outliers(s)) is not None:
                    print(f"  after, {wo}")
            print(f"({len(val.rows)} of {val.n_images} photos validated; figures over the string "
                  "edges; shape: the strings' straightness with the photo's noise taken out, what "
                  "the model leaves, and noise: that of one edge, docs/method.md)")
            if val.rows and (wo := without_outliers(val.after)) is not None:
                a_ = val.after
                print(f"all after: pooled RMS {fmt8(a_.rms_px)} px, mean line RMS "
                      f"{fmt8(a_.mean_line_rms_px)} px, d_max {fmt8(a_.d_max_px)} px; {wo}")
            if val.rows:
                print(f"all: after {fmt(val.after.mean_line_rms_px)} px mean line RMS; "
                      f"{split_text(val.after)}")
        return EXIT_FAILED if val.errors else EXIT_OK
