"""``calharp calibrate``: fit a distortion model to harp photos (plumb-line method)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

from ..io import InputError
from .options import (
    EXIT_FAILED,
    EXIT_OK,
    UsageError,
    add_measurement_group,
    check_outputs,
    fmt,
    params_from_args,
)

HELP = """Fit a distortion model to harp photos (plumb-line method).

The lines of every photo are measured as by `calharp measure` (same options), and one model is
fitted to all of them so that they become straight: Levenberg-Marquardt over increasing degrees,
then, for the polynomial, the linear refinement until the RMS changes by < 0.001 px. Outlier
lines and points (the frame merged into a string, dust) are dropped and reported. Photograph the
harp in several orientations (at least two, 0/45/90/135 degrees is good) so that the model is
constrained everywhere: with a single orientation the fit is refused (--allow-single-orientation
overrides), and a coverage map of the frame shows what the lines leave unseen. Straightness
cannot see a homography of the corrected image: compare models modulo a homography.

With several photos, each is held out in turn (--validate, default: leave-one-out; K groups the
photos into K folds; 0 turns it off): the report shows per photo its straightness before the fit,
in-sample after the fit, and held out (fitted without it). With one photo its lines are split in
two halves instead.
"""



def fmt8(v: float | None) -> str:
    return fmt(v, 4, 8)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``calharp calibrate``."""
    p.add_argument("images", nargs="+", help="harp photos, all of one camera and size")
    p.add_argument("-o", "--output", required=True, metavar="MODEL.json",
                   help="model file to write (calharp.model/1)")
    p.add_argument("--model", choices=("auto", "poly", "radial", "division", "opencv"),
                   default="auto",
                   help="model family (default: auto = poly where the lines constrain it, i.e. "
                        "its predicted uncertainty stays below 0.2 px over the frame, else "
                        "radial with tangential terms, and say why)")
    p.add_argument("--degree", default="auto",
                   help="total degree of the poly model, odd 3..11, or 'auto' (default): the "
                        "degree of lowest BIC up to 11 with 4 or more line orientations, else "
                        "the degree that best predicts held-out lines")
    p.add_argument("--tangential", action="store_true",
                   help="radial model: also fit p1, p2 (default: off)")
    p.add_argument("--terms", default="brown", choices=("radial", "brown", "rational", "full"),
                   help="opencv model: coefficients fitted (default: brown = k1..k3, p1, p2)")
    p.add_argument("--validate", default="loo", metavar="K",
                   help="cross-validation: 'loo' (leave one photo out, default), K folds, or 0")
    p.add_argument("--lines", choices=("centres", "edges"), default="centres",
                   help="fit the strings' centre lines (default: the two edges of a thin string "
                        "push each other apart by an amount that varies with its image width; "
                        "the centre is free of it) or their edges; photos without paired "
                        "strings use their edges")
    p.add_argument("--fit-t", type=float, default=10.0, metavar="T",
                   help="smoothing of the points the model is fitted to (default: 10; they are "
                        "then kept at the density of -t). A Gaussian as wide as t = 30 (sigma 24 "
                        "spacings) moves a curved string towards its centre of curvature by "
                        "curvature x sigma^2 / 2, which varies along the string: enough to bias "
                        "the fitted field by several hundredths of a pixel in the corners")
    p.add_argument("--allow-single-orientation", action="store_true",
                   help="fit even when all strings have one orientation (warned)")
    p.add_argument("--json", metavar="FILE", help="write the report as JSON")
    p.add_argument("--plot", metavar="DIR",
                   help="write a picture of the fitted correction field (DIR/<model>_field.png)")
    add_measurement_group(p)


def run(a: argparse.Namespace) -> int:
    """Run ``calharp calibrate``; return the exit status."""
    if a.degree != "auto":
        if not a.degree.isdigit() or int(a.degree) % 2 == 0 or not 3 <= int(a.degree) <= 15:
            raise UsageError("--degree should be 'auto' or odd, 3 to 11 (up to 15), "
                             f"got {a.degree}")
        a.degree = int(a.degree)
    if a.validate not in ("loo", "0") and not a.validate.isdigit():
        raise UsageError(f"--validate should be 'loo', 0 or a number of folds, got {a.validate!r}")
    params = params_from_args(a)

    from ..calibration import calibrate
    from ..io import expand_inputs, write_json_atomic
    from ..models import save_model

    inputs = expand_inputs(a.images)
    field_png = Path(a.plot) / f"{Path(a.output).stem}_field.png" if a.plot else None
    check_outputs([a.output, a.json, field_png], inputs)

    extra: dict[str, Any] = {"allow_single_orientation": a.allow_single_orientation}
    if a.model == "radial":
        extra["tangential"] = a.tangential
    elif a.model == "opencv":
        extra["opencv_terms"] = a.terms
    command = "calharp calibrate " + shlex.join(a.argv)
    try:
        cal = calibrate(inputs, model=a.model, degree=a.degree,
                        lines=a.lines, fit_t=a.fit_t, validate=a.validate, params=params,
                        command=command, **extra)
    except InputError as exc:
        raise InputError(str(exc).replace("allow_single_orientation=True",
                                          "--allow-single-orientation")) from None
    for e in cal.errors:
        print(f"calharp calibrate: {e}", file=sys.stderr)
    fit = cal.fit
    save_model(cal.model, a.output, command=command)
    for w in fit.warnings:
        print(f"warning: {w}", file=sys.stderr)
    for n in fit.notes + (cal.cross_validation.notes if cal.cross_validation else ()):
        print(f"note: {n}", file=sys.stderr)
    print(fit.coverage_text, file=sys.stderr)
    print(f"{'photo':<28} {'lines':>5} {'dropped':>7} {'before':>9} {'fit':>9} {'held-out':>9}"
          f"   pooled RMS before / fit: {'':>4} [px]")
    for ph in cal.photos:
        name = Path(ph.path or "?").name
        print(f"{name[:28]:<28} {ph.n_lines:>5} {ph.n_dropped:>7} "
              f"{fmt8(ph.before.mean_line_rms_px):>9} {fmt8(ph.in_sample.mean_line_rms_px):>9} "
              f"{fmt8(ph.held_out_mean_line_rms_px):>9}   {fmt8(ph.before.rms_px)} / "
              f"{fmt8(ph.in_sample.rms_px)}")
    print("(mean line RMS of the fitted lines, px; held-out: corrected by a model fitted "
          "without this photo)")
    degree = (f" degree {cal.model.degree} ({cal.degree_chosen_by})"
              if hasattr(cal.model, "degree") else "")
    if cal.model_chosen_by != "given":
        print(f"model: {cal.model_chosen_by}", file=sys.stderr)
    print(f"fit: {cal.model.type_name}{degree}, {fit.n_lines} {a.lines}, {fit.n_points} points, "
          f"RMS {fit.rms_before_px:.4f} -> {fit.rms_after_px:.4f} px; dropped "
          f"{len(fit.dropped_lines)} lines and {sum(fit.dropped_points.values())} points; "
          f"model written to {a.output}")
    for j in fit.dropped_lines:
        print(f"  dropped: {cal.labels[j]}", file=sys.stderr)
    if a.json:
        write_json_atomic(a.json, {**cal.to_dict(), "model": str(a.output)})
    if a.plot:
        from ..plot import plot_field

        out = field_png
        plot_field(cal.model, cal.model.image_size, out,
                   title=f"{cal.model.type_name} correction (modulo a homography)")
        print(f"field picture: {out}", file=sys.stderr)
    return EXIT_FAILED if cal.errors else EXIT_OK


