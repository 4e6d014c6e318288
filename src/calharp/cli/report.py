"""``calharp report``: one self-contained HTML page of harp photos, their strings and a model."""

from __future__ import annotations

import argparse
import sys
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
    journal_kept,
    journal_path,
    load_model_arg,
    measure_batch,
    params_from_args,
    words,
)

HELP = """Write one self-contained HTML page to look at: photos, strings, residuals, coverage.

    calharp report IMAGES... -o report.html [--model MODEL] [--calibration CAL.json]
    calharp report RESULTS.json -o report.html [--model MODEL]

The photos are measured as by `calharp measure` (same options), or a saved `calharp measure
--json` file is rendered without measuring again (the photos it names are read for the pictures,
relative to the JSON file's folder first; the page is the same as measuring again, up to the
last digit of figures computed again from the file's rounded points, such as those of lines
corrected by a model). The page needs no network: every picture is embedded (the photos
downscaled to 1100 px, as JPEG, the lines and charts as SVG); it reads on a phone and prints.

On the page: the set's headline figures (photos, strings, mean line RMS, pooled RMS, d_max),
then the verdict: what concerns the whole set (coverage, orientations, a warning every photo
shares), and at most 3 items per photo, grouped by kind with counts and the worst case ("13
strings clipped, 0.9-20.6% of their pixels: lower the exposure"), the full warnings folded
beneath. Per photo (in natural order: harp2 before harp10), about one screen: the photo with
every line coloured by its RMS and labelled by string, its figures, its diagnostics (plain
names, value, threshold, status; the meaning as a tooltip; the strings' figures in a table of
their own), and folded, the residual profile of each line on one shared scale. Over the set,
straightness against distance from the image centre, the bow of every line over the frame, a
coverage map naming the zones no string crosses, the orientations photographed.

With --model the lines are also corrected by the model (as `calharp measure --model`): the
figures before and after, the correction field, its predicted uncertainty over the frame, and the
residual bow of the corrected lines. A saved JSON must then hold the raw edge points (`calharp
measure --raw-points`) and have been measured without a model. --calibration (`calharp
calibrate --json`, whose model is used when --model is not given) tells which photos the model
was fitted to: each photo is marked "fitted" or "held out" (cards, tables, sections, charts),
their figures after the correction are given apart (fitted: in-sample; held out: a test of the
model), and the calibration's own cross-validation (its held-out orientations or photos) is
named as such.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``calharp report``."""
    p.add_argument("inputs", nargs="+", metavar="IMAGES|RESULTS.json",
                   help="harp photos or folders of them, or one calharp measure --json file")
    p.add_argument("-o", "--output", required=True, metavar="REPORT.html",
                   help="the page to write")
    p.add_argument("--model", metavar="MODEL",
                   help="a correction to show: a calharp.model/1 JSON or a third-party "
                        "calibration (as calharp measure --model; default: none)")
    p.add_argument("--calibration", metavar="CAL.json",
                   help="the calharp calibrate --json report of the model: per-photo in-sample "
                        "and held-out figures; its model is used without --model")
    add_camera_options(p)
    p.add_argument("--title", help="title of the page (default: calharp report)")
    add_journal_options(p, beside="-o", what="REPORT.html")
    add_batch_options(p, quiet_help="no progress on stderr while the photos are measured")
    add_measurement_group(p)


def _import_colours() -> None:
    import matplotlib.colors  # noqa: F401


def run(a: argparse.Namespace) -> int:
    """Run ``calharp report``; return the exit status."""
    from .._preload import in_background
    from ..io import InputError, expand_inputs

    # The page's colours come from matplotlib's colour maps (the style of --plot); its import
    # takes about a second, which runs while the photos are read and measured.
    in_background(_import_colours, "calharp-colours")

    from_json = len(a.inputs) == 1 and a.inputs[0].lower().endswith(".json")
    if not from_json and any(x.lower().endswith(".json") for x in a.inputs):
        raise UsageError("give either photos or one calharp measure --json file, not both")
    params = params_from_args(a)
    inputs = [a.inputs[0]] if from_json else expand_inputs(a.inputs)
    cal = None
    if a.calibration is not None:
        from ..calibration import read_calibration_report

        cal = read_calibration_report(a.calibration)
    model_path = a.model
    if model_path is None and cal is not None:
        model_path = cal.model_path(beside=Path(a.calibration).parent)

    from .. import report as rep

    base = None
    data = None
    if from_json:
        try:
            data = rep.load_results(inputs[0])
        except FileNotFoundError:
            raise InputError(f"{inputs[0]}: no such file") from None
        except ValueError as exc:
            raise InputError(words(exc)) from None
        base = Path(inputs[0]).parent
    # every file read is an input, with those named inside the inputs (the calibration's
    # model, the photos of a results file): none may be replaced by the page
    named = rep.named_photos(data, base) if data is not None and base is not None else []
    if from_json and (a.resume or a.journal):
        raise UsageError("--journal and --resume are for photos measured here; a results "
                         "file is not measured again")
    journal, keep = (None, False) if from_json else journal_path(a, [a.output], beside="-o")
    check_outputs([a.output, journal], [*inputs, *named,
                                        *[x for x in (a.model, a.calibration, model_path) if x]])
    model = load_model_arg(model_path, a.camera_id) if model_path else None
    if model is not None:
        from ..models.base import DegenerateModelError, check_model_file

        try:
            check_model_file(model)
        except DegenerateModelError as exc:
            raise InputError(f"{model_path}: refused: {exc}") from None
    with journal_kept(journal, keep):
        if data is None:
            # measured through the one runner; each photo's picture is made from the decoded
            # photo where it was measured (photos taken from the journal are read for it)
            measured = measure_batch(a, inputs, params, name="report", journal=journal,
                                     resume=a.resume, keep=rep.keep_photo)
        try:
            text = rep.report(data if data is not None else measured, model=model,
                              model_label=Path(model_path).name if model_path else None,
                              calibration=cal, base_dir=base, scale_model=a.scale_model,
                              title=a.title)
        except ValueError as exc:
            raise InputError(f"{inputs[0] if from_json else 'report'}: {words(exc)}") from None
        except (TypeError, KeyError, AttributeError, IndexError) as exc:
            if not from_json:
                raise
            # a hand-edited or foreign results file: its structure, not calharp, is at fault
            what = " ".join(str(exc).split())[:100]
            raise InputError(f"{inputs[0]}: a malformed calharp measure --json file "
                             f"({type(exc).__name__}: {what})") from None
        rep.write_report(a.output, text)
        n, n_failed = rep.photo_counts(data if data is not None else measured)
        print(f"report of {n - n_failed} photo(s) written to {a.output} "
              f"({len(text.encode('utf-8')) / 1e6:.2f} MB)", file=sys.stderr)
        return EXIT_FAILED if n_failed else EXIT_OK
