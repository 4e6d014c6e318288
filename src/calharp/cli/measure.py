"""``calharp measure``: straightness of the string edges in harp photos."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from .options import (
    EXIT_FAILED,
    EXIT_OK,
    add_batch_options,
    add_camera_options,
    add_journal_options,
    add_measurement_options,
    check_outputs,
    fmt,
    harp_doubts,
    journal_path,
    load_model_arg,
    measure_batch,
    outlier_notes,
    params_from_args,
    split_text,
    without_outliers,
    words,
)

HELP = """Measure the straightness of the string edges in calibration-harp photos.

For every photo, strings first: LSD, on the photo reduced (4 times from 1.5 Mpx, 2 from 0.3 Mpx;
halved where the reduction loses thin lines), proposes where the strings' edges are, and its
segments are chained into whole edge curves (a curved string edge that LSD cuts into pieces is
one curve). Devernay's sub-pixel edge points are computed on the full photo in a band around
each curve only, traced along the string (gaps bridged, dust specks left out), and the two edges
of each string paired; a string too thin or too sharp for them (they err with the edge's place
in its pixel) has its edges fitted row by row with the image model of a blurred bar instead
(docs/method.md, section 3). Each line's points are then re-sampled uniformly, smoothed by a
Gaussian of sigma 0.8 sqrt(t^2-1) and sub-sampled by t, and its straightness is the RMS distance
of these points to their total-least-squares line. Each string's two edges also split that
figure into the photo's noise (from their difference) and the shape the lines keep without it
(the "noise separated" lines and the per-string table; docs/method.md, section 6b). Results: a
table on stdout, and on request JSON (schema calharp.measure/1, docs/schema-measure.md), CSV and
pictures.

Batches: photos may be folders; one bad photo is reported in one line and recorded, the others
go on; --jobs N measures N photos at a time (--scheduler: on a Dask cluster), with identical
results. With --json each photo's result is appended to a journal as soon as it is done
(JSON.journal.jsonl, removed once the JSON is written), so an interrupted batch keeps its work
and --resume continues it. Progress is shown on stderr for runs longer than 2 s (not with -q).

Outlier lines, far outside their photo's others (RMS above max(median + 6 MAD-sigma, 2 x the
median, 0.1 px), the rule calibrate drops lines by), are flagged: the pooled figures are given
over all lines (the headline, as in validate, compare and report) and without them. Edges that
are steps (their two far sides differ: a frame, a shadow, the sheet's border) are refused as
lines and named once in the photo's warnings (--keep-steps measures them).

With --model, the edge points are corrected by a distortion model before smoothing: the figures
are then the residual straightness of the correction, with no image resampling. The model is a
calharp.model/1 JSON (calharp calibrate), or any tool's calibration, recognised by its content:
OpenCV YAML/XML/JSON (camera_matrix + distortion_coefficients, rational or fisheye), ROS
camera_info YAML (plumb_bob, rational_polynomial, equidistant), COLMAP cameras.txt (OPENCV,
FULL_OPENCV, RADIAL, SIMPLE_RADIAL, OPENCV_FISHEYE, FOV, ...; its half-pixel offset is
removed), mrcal .cameramodel (LENSMODEL_OPENCV4..12) or discorpy coefficients (xcenter,
ycenter, factor0..): one absolute yardstick for every calibration tool.
The model is first checked to be a correction of the photo's frame (finite, no fold or
collapse, a sane change of area): a degenerate one would make every line "straight" and is
refused.
"""



def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``calharp measure``."""
    p.add_argument("images", nargs="+",
                   help="harp photos (PNG, JPEG, TIFF, PGM/PPM, BMP, WebP; RAW with rawpy), or "
                        "folders of them")
    p.add_argument("--json", metavar="FILE",
                   help="write the results as JSON (calharp.measure/1); - = standard output")
    p.add_argument("--raw-points", action="store_true",
                   help="also write each line's raw edge points into the JSON (default: off)")
    p.add_argument("--csv", metavar="FILE", help="write one row per line as CSV; - = stdout")
    p.add_argument("--plot", metavar="DIR",
                   help="write for each photo a picture of its lines and of their residuals")
    add_journal_options(p)
    p.add_argument("--model", metavar="MODEL",
                   help="correct the edge points with this distortion model before measuring: "
                        "a calharp.model/1 JSON, or a third-party calibration (OpenCV YAML/XML/"
                        "JSON, ROS camera_info, COLMAP cameras.txt, mrcal .cameramodel, discorpy)")
    add_camera_options(p)
    add_measurement_options(p)
    add_batch_options(p)


def print_table(result, file=None) -> None:
    """Print a readable table of a MeasureResult."""
    from ..counts import n_strings
    from ..quality import blur_text

    file = sys.stdout if file is None else file
    for im in result.images:
        if im.error is not None:
            continue
        n_str = n_strings(im.lines)
        print(f"\n{im.path}  ({im.width}x{im.height}, {len(im.lines)} lines of {n_str} strings)",
              file=file)
        print(f"{'line':>4} {'str':>4} {'pol':>3} {'points':>6} {'len px':>8} {'angle':>7} "
              f"{'rms px':>8} {'raw rms':>8} {'max px':>8} {'p-p px':>8}", file=file)
        for ln in im.lines:
            s = "-" if ln.string is None else str(ln.string)
            print(f"{ln.id:>4} {s:>4} {ln.polarity:>+3d} {ln.n_points:>6} {ln.length_px:>8.1f} "
                  f"{ln.angle_deg:>7.2f} {ln.rms_px:>8.4f} {ln.rms_raw_px:>8.4f} "
                  f"{ln.max_px:>8.4f} {ln.peak_to_peak_px:>8.4f}"
                  + ("  outlier" if ln.outlier else ""), file=file)
        s = im.summary
        print(f"  image: pooled RMS {fmt(s.rms_px)} px, max {fmt(s.max_px)} px, "
              f"mean line RMS {fmt(s.mean_line_rms_px)} px, d_max {fmt(s.d_max_px)} px",
              file=file)
        for note in outlier_notes(im.lines):
            print(f"  {note}", file=file)
        if (wo := without_outliers(s)) is not None:
            print(f"  image {wo}", file=file)
        if im.centres:
            c = im.centre_summary
            print(f"  {c.n_lines} string centre lines: pooled RMS {fmt(c.rms_px)} px, "
                  f"mean line RMS {fmt(c.mean_line_rms_px)} px, d_max {fmt(c.d_max_px)} px",
                  file=file)
            for note in outlier_notes(im.centres, "centre line"):
                print(f"  {note}", file=file)
            if (wo := without_outliers(c)) is not None:
                print(f"  centre lines {wo}", file=file)
            print(f"{'str':>8} {'centre rms':>10} {'shape px':>9} {'+-':>7} {'noise px':>9} "
                  f"{'indep':>6}", file=file)
            for ln in im.centres:
                sp = ln.split
                if sp is None:
                    print(f"{ln.string:>8} {ln.rms_px:>10.4f}   (too short to split)", file=file)
                    continue
                print(f"{ln.string:>8} {ln.rms_px:>10.4f} {sp.shape_rms_px:>9.4f} "
                      f"{sp.shape_rms_err_px:>7.4f} {sp.noise_px:>9.4f} "
                      f"{sp.n_independent:>6.1f}"
                      + ("  (left out: noise 3x the others')" if sp.left_out else ""),
                      file=file)
        print(f"  {split_text(s)}", file=file)
        q = getattr(im, "quality", None)
        if q is not None:
            print(f"  photo: {q.snr_text()}, {blur_text(q.edge_blur_px)}, "
                  f"JPEG blocking {fmt(q.blockiness, 2)}, clipped {100 * q.clipped_frac:.2f}%, "
                  f"sheet non-uniformity {fmt(q.background_nonuniformity, 2)}"
                  + (f"; {im.string_polarity} strings" if im.string_polarity else ""),
                  file=file)
            for w in q.warnings:
                print(f"  WARNING: {w}", file=file)
    s = result.summary
    n, n_ok = len(result.images), len(result.images) - result.n_failed
    failed = f" ({result.n_failed} failed)" if result.n_failed else ""
    print(f"\nall: {n_ok} of {n} photo{'s' if n != 1 else ''} measured{failed}, "
          f"{s.n_lines} lines of {sum(n_strings(im.lines) for im in result.images)} strings, "
          f"pooled RMS {fmt(s.rms_px)} px, "
          f"max {fmt(s.max_px)} px, mean line RMS {fmt(s.mean_line_rms_px)} px, "
          f"d_max {fmt(s.d_max_px)} px; {split_text(s)}", file=file)
    if (wo := without_outliers(s)) is not None:
        print(f"all {wo}", file=file)



def run(a: argparse.Namespace) -> int:
    """Run ``calharp measure``; return the exit status."""
    import contextlib

    with contextlib.ExitStack() as stack:
        # --plot's pictures drawn by a child process, which imports matplotlib from now on
        drawer = _start_drawer(a)
        if drawer is not None:
            stack.enter_context(drawer)
        return _run(a, drawer)


def _start_drawer(a: argparse.Namespace) -> Any:
    """A :class:`calharp.cli.drawing.Drawer` for --plot in a process that has not imported
    matplotlib yet (the command line's), where the photos are measured on this machine and a
    CPU is free for it; else None: this process draws."""
    if not a.plot or getattr(a, "scheduler", None) or "matplotlib" in sys.modules:
        return None
    from .._memory import other_cpu_free

    if not other_cpu_free():
        return None
    from .drawing import Drawer

    try:
        return Drawer()
    except OSError:
        return None


def _run(a: argparse.Namespace, drawer: Any) -> int:
    from ..io import expand_inputs, write_json_atomic, write_text_atomic
    from ..results import MeasureResult

    params = params_from_args(a)
    model = load_model_arg(a.model, a.camera_id) if a.model else None
    paths = expand_inputs(a.images)
    journal, keep = journal_path(a, [a.json, a.csv])
    plots = []
    if a.plot:
        from ..plot import photo_plot_paths

        plots = [p for path in paths for p in photo_plot_paths(path, a.plot)]
    # the model is read too: no output may replace it (nor the photos)
    check_outputs([a.json, a.csv, journal, *plots], [*paths, *([a.model] if a.model else [])])
    plot_one, keep_hook = None, None
    if a.plot:
        from ..plot import keep_backdrop, preload

        if drawer is None:
            # matplotlib's import (without its 3-D axes: this process draws only calharp's
            # pictures) overlaps the measurement
            preload(without_3d=True)
        plot_one, keep_hook = _plotter(a, model), keep_backdrop
    # with --plot each photo's picture is made where it is decoded and measured (keep=): no
    # photo is read twice; only one taken from the journal (--resume) is read to be drawn
    res = measure_batch(a, paths, params, name="measure", model=model, model_path=a.model,
                        scale_model=a.scale_model, journal=journal, resume=a.resume,
                        journal_raw=bool(a.raw_points or a.plot), keep=keep_hook)
    for r in res.images:
        for doubt in harp_doubts(r):
            print(f"calharp measure: warning: {doubt}", file=sys.stderr)
    failed = 0
    if plot_one is not None:
        kept = res.kept or [None] * len(res.images)
        todo = [(r, backdrop) for r, backdrop in zip(res.images, kept, strict=True)
                if r.error is None]
        drawn = None if drawer is None else drawer.draw(
            [(r, backdrop, _plot_keywords(a, model)) for r, backdrop in todo])
        if drawn is None:  # this process draws them
            for r, backdrop in todo:
                failed += plot_one(r, backdrop)
        else:
            import warnings

            errors, said = drawn
            for err in errors:
                if err is not None:
                    print(f"calharp measure: {err}", file=sys.stderr)
                    failed += 1
            for text in said:
                warnings.warn(text, UserWarning, stacklevel=1)
    res = MeasureResult(images=res.images, parameters=params.to_dict())
    if a.json:
        d = res.to_dict(raw=a.raw_points)
        if a.model:
            d["parameters"]["model"] = str(a.model)
        write_json_atomic(a.json, d)
    if a.csv:
        write_text_atomic(a.csv, res.to_csv())
    if journal and not keep:
        Path(journal).unlink(missing_ok=True)
    if not a.quiet and "-" not in (a.json, a.csv):
        print_table(res)
    return EXIT_FAILED if res.n_failed or failed else EXIT_OK


def _plot_keywords(a: argparse.Namespace, model: Any) -> dict[str, Any]:
    """The keywords of :func:`calharp.plot.plot_photo` for a photo of this command line."""
    return {"out_dir": a.plot, "model": model, "model_name": a.model,
            "scale_model": a.scale_model, "channel": a.channel,
            "max_pixels": int(a.max_pixels)}


def _plotter(a: argparse.Namespace, model):
    """Draw one photo's pictures (:func:`calharp.plot.plot_photo`) over its backdrop (kept
    where it was measured), or, for a photo taken from the journal, over the photo read now;
    errors are one line."""
    from ..io import InputError

    def plot_one(r, backdrop=None) -> int:
        from ..plot import plot_photo

        try:
            plot_photo(r, backdrop=backdrop, **_plot_keywords(a, model))
        except InputError as exc:
            print(f"calharp measure: {words(exc)}", file=sys.stderr)
            return 1
        return 0

    return plot_one
