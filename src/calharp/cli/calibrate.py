"""``calharp calibrate``: fit a distortion model to harp photos (plumb-line method)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

from ..decisions import describe
from ..io import InputError
from .options import (
    EXIT_FAILED,
    EXIT_OK,
    UsageError,
    add_batch_options,
    add_journal_options,
    add_measurement_group,
    bounded,
    check_outputs,
    fmt,
    harp_doubts,
    journal_kept,
    journal_path,
    measure_batch,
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

The model is chosen by prediction (--model auto, default). The candidates: poly 3, poly 5,
poly 7, poly 9, poly 11 (bivariate polynomials of that total degree), opencv prism (k1..k3, p1,
p2, s1..s4 and the centre), radial (k1..k3, p1, p2, free centre) and division (k1, k2, free
centre). Each is fitted without some of the lines and scored on them, held out on the strongest
split the set affords it: whole orientations (the photos grouped by string direction, one group
left out at a time), which is what a new photo asks of a model, else photos, else alternate
lines; the table says which. A polynomial needs 4 orientations (in the set, and in every
training fold), a physical model 2: a candidate the set cannot constrain, or can only hold out
on a weaker split than the others', is not scored (it could not be chosen) and the table says
why; only when no candidate is constrained are they all scored. Where the set is held out by
orientations, one more candidate is scored: the best physical model then a polynomial residual
of degree 7 ("division + poly 7", say), fitted with a ridge penalty on its field whose weight
is chosen among 0.001, 0.01, 0.1 and 1 by the held-out orientations; it is chosen only when it
predicts them better than every other candidate beyond the noise (model type "composite"; its
export holds the residual only as far as the target's terms do). The table gives every scored
candidate's predicted error on a new photo (mean line RMS of its held-out lines); the per-photo
table, each photo's straightness before the fit,
in-sample after it, and held out (corrected by a model fitted without it), and beside it the
held-out shape: the held-out pooled RMS with the photo's noise taken out (the noise of each
string measured from its two edges), what the model leaves (docs/method.md, section 6b).

The uncertainty is that of what straightness sees: the point noise propagated through the fit
to the corrected field, modulo a homography (the gauge of field_difference), as a 1-sigma band
for the whole frame at once. The best-predicting candidate whose uncertainty stays within
--max-uncertainty is kept; only when none does is the fit refused, naming the candidate that
came closest and the photos that would constrain it. The ambiguity: every candidate whose
predicted error is within the noise of the best one's is fitted to all lines too, and its
field difference to the chosen model modulo a homography (max, RMS, where) is printed, written
to --json and to the model's notes: what the data cannot decide. --validate 0 skips the
validation (auto then keeps the polynomial of BIC degree where its predicted uncertainty stays
below 0.2 px, else radial with tangential terms).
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
                   help="model family (default: auto = the candidate that best predicts "
                        "held-out orientations, else photos, else lines; see above)")
    p.add_argument("--degree", default="auto",
                   help="total degree of the poly model, odd 3..11, or 'auto' (default): the "
                        "degree that best predicts held-out lines (BIC with --validate 0)")
    p.add_argument("--tangential", action="store_true",
                   help="radial model: also fit p1, p2 (default: off)")
    p.add_argument("--terms", default="brown",
                   choices=("radial", "brown", "prism", "rational", "full"),
                   help="opencv model: coefficients fitted (default: brown = k1..k3, p1, p2; "
                        "prism adds s1..s4; rational adds k4..k6; full is all twelve)")
    p.add_argument("--validate", default="loo", metavar="K",
                   help="validation: 'loo' (default: held-out orientations, else photos, else "
                        "lines), K folds of photos for the chosen model, or 0 (none)")
    p.add_argument("--lines", choices=("centres", "edges"), default="centres",
                   help="fit the strings' centre lines (default: the two edges of a thin string "
                        "push each other apart by an amount that varies with its image width; "
                        "the centre is free of it) or their edges; photos without paired "
                        "strings use their edges")
    p.add_argument("--fit-t", type=bounded(1, 1000), default=10.0, metavar="T",
                   help="smoothing of the points the model is fitted to, 1..1000 (default: 10; "
                        "they are "
                        "then kept at the density of -t). A Gaussian as wide as t = 30 (sigma 24 "
                        "spacings) moves a curved string towards its centre of curvature by "
                        "curvature x sigma^2 / 2, which varies along the string: enough to bias "
                        "the fitted field by several hundredths of a pixel in the corners")
    p.add_argument("--allow-single-orientation", action="store_true",
                   help="fit even when all strings have one orientation (warned)")
    p.add_argument("--json", metavar="FILE",
                   help="write the report as JSON (calharp.calibrate/1, docs/schemas.md)")
    p.add_argument("--max-uncertainty", type=bounded(0, 1e6, open_low=True), default=5.0,
                   metavar="PX",
                   help="keep the best candidate (PX above 0 up to 1e6) whose 1-sigma "
                        "uncertainty of the field "
                        "modulo a homography stays within PX over the frame; refuse (exit 1, "
                        "no model written) when none does (default: 5; the lines cannot "
                        "constrain such a model)")
    p.add_argument("--plot", metavar="DIR",
                   help="write a picture of the fitted correction field (DIR/<model>_field.png)")
    add_journal_options(p, beside="-o", what="MODEL.json")
    add_batch_options(p, quiet_help="no progress on stderr while the photos are measured")
    add_measurement_group(p)


def coverage_text(counts: Any) -> str:
    """A coverage map (`calharp.fit.coverage_map`) as a small table, ``.`` for empty cells."""
    ny, nx = counts.shape
    width = max(4, len(str(int(counts.max()))) + 1)
    rows = [f"coverage: line points per cell ({nx} x {ny} cells of the frame, top row first)"]
    for row in counts:
        rows.append("".join(f"{c:>{width}d}" if c else f"{'.':>{width}}" for c in row))
    return "\n".join(rows)


def candidates_table(scores: Any) -> str:
    """The candidates of a model choice and their predicted error on a new photo."""
    w = max([14, *(len(s.name) for s in scores)])
    out = [f"{'candidate':<{w}} {'held out by':<13} {'folds':>5} {'predicted':>10}   "
           "(mean line RMS of held-out lines, px)"]
    for s in scores:
        mark = "  <- chosen" if s.chosen else ""
        out.append(f"{s.name:<{w}} {s.split or '-':<13} {s.n_folds:>5} "
                   f"{fmt(s.held_out_mean_line_rms_px, 4, 10)}{mark}")
        # a composite's note says its weight, and whether it beat the others beyond the noise
        if s.note and (s.split is None or s.note.code == "composite_scored"):
            out.append(f"{'':<{w}} {describe(s.note)}")
    return "\n".join(out)


def uncertainty_text(cal: Any) -> str:
    """One line: the model's 1-sigma uncertainty of the field modulo a homography."""
    sigma = float(cal.fit.field_sigma_max_px)
    if sigma != sigma:
        return "uncertainty: not computed"
    at = cal.uncertainty_peak_px
    where = f" at pixel ({at[0]:.1f}, {at[1]:.1f})" if at else ""
    lim = cal.max_uncertainty_px
    verdict = "" if lim is None else (f" (limit {lim:g} px)" if cal.passed else
                                      f" (over the limit of {lim:g} px)")
    return (f"uncertainty: 1-sigma of the field modulo a homography up to {sigma:.3g} px over "
            f"the frame{where}{verdict}; point noise {cal.fit.noise_px:.3g} px")


def ambiguity_text(cal: Any) -> str:
    """The candidates the held-out lines cannot tell from the chosen one, and how far their
    fields are from it modulo a homography ('' when there are none)."""
    amb = cal.ambiguity
    if not amb:
        return ""
    w = max([14, *(len(c.name) for c in amb)])
    out = ["ambiguity: candidates whose predicted error is within the noise of the best, and "
           "their field difference to the chosen model modulo a homography",
           f"  {'candidate':<{w}} {'predicted':>10} {'max':>9} {'RMS':>9}   where (max, px)"
           f"   {'1-sigma':>9}"]
    for c in amb:
        d = c.difference
        where = f"({d['at_px'][0]:.1f}, {d['at_px'][1]:.1f})"
        out.append(f"  {c.name:<{w}} {fmt(c.held_out_mean_line_rms_px, 4, 10)} "
                   f"{fmt(d['max_px'], 4, 9)} {fmt(d['rms_px'], 4, 9)}   {where:<17}"
                   f"{fmt(c.field_sigma_max_px, 4, 9)}")
    return "\n".join(out)


def print_report(cal: Any, what: str, output: str, more_warnings: Any = ()) -> None:
    """The calibrate report: tables on stdout; warnings, notes, coverage on stderr.

    Each warning once, as one plain line: the fit's own list and the Python warnings the
    library issued (``more_warnings``) overlap."""
    fit = cal.fit
    said: list[str] = []
    for w in [*(describe(x) for x in fit.warnings), *(str(m) for m in more_warnings)]:
        if not any(w in x or x in w for x in said):
            said.append(w)
            print(f"calharp calibrate: warning: {w}", file=sys.stderr)
    cv = cal.cross_validation
    for n in list(fit.notes) + list(cal.notes) + (list(cv.notes) if cv else []):
        print(f"note: {describe(n)}", file=sys.stderr)
    print(coverage_text(fit.coverage), file=sys.stderr)
    if cal.candidates:
        print(candidates_table(cal.candidates))
    print(f"{'photo':<28} {'lines':>5} {'dropped':>7} {'before':>9} {'fit':>9} {'held-out':>9}"
          f" {'shape':>9} {'+-':>7} {'noise':>7}   pooled RMS before / fit: {'':>4} [px]")
    for ph in cal.photos:
        name = Path(ph.path or "?").name
        print(f"{name[:28]:<28} {ph.n_lines:>5} {ph.n_dropped:>7} "
              f"{fmt8(ph.before.mean_line_rms_px):>9} {fmt8(ph.in_sample.mean_line_rms_px):>9} "
              f"{fmt8(ph.held_out_mean_line_rms_px):>9} {fmt(ph.held_out_shape_rms_px, 4, 9)} "
              f"{fmt(ph.held_out_shape_rms_err_px, 4, 7)} {fmt(ph.in_sample.noise_px, 4, 7)}   "
              f"{fmt8(ph.before.rms_px)} / {fmt8(ph.in_sample.rms_px)}")
    how = {"orientations": "without the photos of its orientation",
           "photos": "without this photo",
           "lines": "without alternate lines of every photo"}.get(cv.split if cv else "", "")
    print("(mean line RMS of the fitted lines, px" + (f"; held-out: corrected by a model fitted "
                                                      f"{how}" if how else "")
          + "; shape: the held-out pooled RMS with the photo's noise taken out, what the model "
            "leaves, and noise: that of one edge, docs/method.md)")
    degree = (f" degree {cal.model.degree} ({describe(cal.degree_chosen_by)})"
              if hasattr(cal.model, "degree") else "")
    if cal.model_chosen_by.code != "given":
        print(f"model: {describe(cal.model_chosen_by)}", file=sys.stderr)
    print(uncertainty_text(cal))
    amb = ambiguity_text(cal)
    if amb:
        print(amb)
    c = cal.counts
    if what == "centres" and c["fitted"] != "centres":
        what = f"lines ({c['fitted']}: a photo without paired strings gives its edges)"
    print(f"photos hold {c['strings']} strings ({c['lines']} edges, {c['centres']} centre "
          f"lines) in {c['n_orientations']} orientation(s) of 2 or more strings: "
          + (", ".join(f"{o['angle_deg']:.0f} deg ({o['strings']})" for o in c["orientations"])
             or "none"), file=sys.stderr)
    print(f"fit: {cal.model.type_name}{degree}, {fit.n_lines} {what}, {fit.n_points} points, "
          f"RMS {fit.rms_before_px:.4f} -> {fit.rms_after_px:.4f} px; dropped "
          f"{len(fit.dropped_lines)} lines and {sum(fit.dropped_points.values())} points; "
          f"{cal.n_fits} fits; " + (f"model written to {output}" if output else
                                     "no model written"))
    for j in fit.dropped_lines:
        print(f"  dropped: {cal.labels[j]}", file=sys.stderr)


def refusal(cal: Any, limit: float) -> str:
    """The one line that refuses a calibration none of whose candidates passes the limit."""
    sigma = float(cal.fit.field_sigma_max_px)
    close = cal.closest()
    closest = ""
    if close is not None and not close.chosen:
        closest = (f"; the closest candidate, {close.name}, reaches "
                   f"{close.field_sigma_max_px:.3g} px")
    elif close is not None:
        closest = f", the closest of the {cal.n_fitted_to_all} candidates fitted to all lines"
    return (f"refused: no candidate's predicted uncertainty (1-sigma of the field modulo a "
            f"homography) is within --max-uncertainty {limit:g} px: the chosen "
            f"{cal.model.type_name} model reaches {sigma:.3g} px{closest}; "
            f"{photo_advice(cal)}; no model written")


def photo_advice(cal: Any) -> str:
    """What photos would constrain the model: the orientations missing from the set, and the
    part of the frame where the uncertainty peaks."""
    adv = cal.advice()
    have, missing = adv.orientations_deg, adv.missing_deg
    parts = []
    if missing:
        held = (f"{len(have)} orientation(s) of 2 or more strings: "
                f"{', '.join(f'{g:.0f}' for g in have)} deg" if have
                else "no orientation of 2 or more strings")
        parts.append(f"photograph the harp at {'/'.join(str(t) for t in missing)} degrees too "
                     f"(the lines hold {held})")
    else:
        parts.append("photograph the harp in more orientations (0/45/90/135 degrees), each "
                     "more than once")
    if adv.peak_px is not None:
        at, col, row = adv.peak_px, adv.peak_column, adv.peak_row
        where = "the centre" if (col, row) == ("centre", "middle") else f"the {row} {col}"
        parts.append(f"with strings reaching {where} of the frame, where the uncertainty peaks "
                     f"(pixel {at[0]:.1f}, {at[1]:.1f})")
    if adv.n_empty_cells:
        parts.append(f"{adv.n_empty_cells} of {adv.n_cells} cells of the frame hold no "
                     "line point")
    return ", ".join(parts)


def run(a: argparse.Namespace) -> int:
    """Run ``calharp calibrate``; return the exit status."""
    if a.degree != "auto":
        if not a.degree.isdigit() or int(a.degree) % 2 == 0 or not 3 <= int(a.degree) <= 11:
            raise UsageError(f"--degree should be 'auto' or odd, 3 to 11, got {a.degree}")
        a.degree = int(a.degree)
    if a.validate not in ("loo", "0") and not a.validate.isdigit():
        raise UsageError(f"--validate should be 'loo', 0 or a number of folds, got {a.validate!r}")
    params = params_from_args(a)

    from ..calibration import calibrate, preload
    from ..io import expand_inputs, write_json_atomic
    from ..models import save_model

    inputs = expand_inputs(a.images)
    field_png = Path(a.plot) / f"{Path(a.output).stem}_field.png" if a.plot else None
    journal, keep = journal_path(a, [a.output], beside="-o")
    check_outputs([a.output, a.json, field_png, journal], inputs)

    extra: dict[str, Any] = {"allow_single_orientation": a.allow_single_orientation}
    if a.model == "radial":
        extra["tangential"] = a.tangential
    elif a.model == "opencv":
        extra["opencv_terms"] = a.terms
    validate: str | int = a.validate if a.validate == "loo" else int(a.validate)
    # the photos are measured as a batch (--jobs, --scheduler, progress, each bad photo one
    # line), then fitted
    with journal_kept(journal, keep):
        preload()  # the fit's imports overlap the measurement
        measured = measure_batch(a, inputs, params, name="calibrate", journal=journal,
                                 resume=a.resume)
        ok = [r for r in measured.images if r.error is None]
        errors = [r.error for r in measured.images if r.error is not None]
        for r in ok:
            for d in harp_doubts(r):
                print(f"calharp calibrate: warning: {d}", file=sys.stderr)
        if not ok:
            raise InputError(f"no photo could be measured; nothing to fit ({errors[0]})"
                             if errors else "no photo given")
        import warnings

        import numpy as np

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                cal = calibrate(ok, model=a.model, degree=a.degree, lines=a.lines, fit_t=a.fit_t,
                                validate=validate, params=params,
                                max_uncertainty_px=a.max_uncertainty, **extra)
            except np.linalg.LinAlgError as exc:
                raise InputError(f"the fit did not converge ({exc}): the lines found give the "
                                 "model no usable constraint; are these harp photos, with strings "
                                 "crossing the frame in several orientations?") from None
        if not cal.passed:
            print_report(cal, a.lines, "", [c.message for c in caught])
            raise InputError(refusal(cal, a.max_uncertainty))
        from ..models.base import DegenerateModelError, check_model_file

        try:  # a gate of its own: a model that would make every line "straight" is never written
            check_model_file(cal.model)
        except DegenerateModelError as exc:
            raise InputError(f"refused: the fitted {cal.model.type_name} model is degenerate: "
                             f"{exc}; the lines cannot constrain it: photograph the harp in more "
                             "orientations covering the frame; no model written") from None
        # the provenance is the caller's: the command line that made the model file
        save_model(cal.model, a.output, command="calharp calibrate " + shlex.join(a.argv))
        print_report(cal, a.lines, a.output, [c.message for c in caught])
        if a.json:
            from .. import __version__

            saved = cal.saved(model=str(a.output), n_images=len(measured.images),
                              errors=errors, calharp_version=__version__)
            write_json_atomic(a.json, saved.to_dict())
        if field_png is not None:  # --plot
            from ..plot import plot_field

            plot_field(cal.model, cal.model.image_size, field_png,
                       title=f"{cal.model.type_name} correction (modulo a homography)")
            print(f"field picture: {field_png}", file=sys.stderr)
        return EXIT_FAILED if errors else EXIT_OK
