"""``calharp validate``: straightness of held-out photos corrected by a model."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..io import InputError
from .options import (
    EXIT_FAILED,
    EXIT_OK,
    add_measurement_group,
    check_outputs,
    fmt,
    load_model_arg,
    model_for_image,
    params_from_args,
)

HELP = """Straightness of photos corrected by a model, before and after.

The photos should be ones the model was not fitted on. The edge points are corrected by the
model (no image resampling) and measured as by `calharp measure --model`; the table shows each
photo's figures before and after.
"""



def fmt8(v: float | None) -> str:
    return fmt(v, 4, 8)


def _measure_all(paths: list[str], params) -> tuple[list, list[str]]:
    """Measure every photo; return the results (None for failures) and the error lines."""
    from ..measure import measure_image

    out, errors = [], []
    for path in paths:
        try:
            out.append(measure_image(path, params))
        except InputError as exc:
            errors.append(str(exc))
            print(f"calharp: {exc}", file=sys.stderr)
            out.append(None)
    return out, errors



def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``calharp validate``."""
    p.add_argument("images", nargs="+", help="harp photos the model was not fitted on")
    p.add_argument("--model", required=True, metavar="MODEL",
                   help="calharp.model/1 JSON or a third-party calibration")
    p.add_argument("--json", metavar="FILE", help="write before/after figures as JSON")
    add_measurement_group(p)


def run(a: argparse.Namespace) -> int:
    """Run ``calharp validate``; return the exit status."""
    params = params_from_args(a)
    from ..io import expand_inputs, write_json_atomic
    from ..measure import remeasure

    a.images = expand_inputs(a.images)
    check_outputs([a.json], a.images)
    model = load_model_arg(a.model)
    results, errors = _measure_all(a.images, params)
    rows = []
    print(f"{'photo':<32} {'lines':>5} {'RMS before':>10} {'after':>9} {'mean line before':>17} "
          f"{'after':>9} {'d_max after':>11}   [px]")
    for path, r in zip(a.images, results, strict=True):
        if r is None:
            continue
        try:
            m = model_for_image(model, a.model, r.width, r.height, False, str(path))
        except InputError as exc:
            print(f"calharp validate: {exc}", file=sys.stderr)
            errors.append(str(exc))
            continue
        after = remeasure(r, m, params)
        b, f = r.summary, after.summary
        print(f"{Path(path).name:<32} {len(r.lines):>5} {fmt8(b.rms_px):>10} {fmt8(f.rms_px):>9} "
              f"{fmt8(b.mean_line_rms_px):>17} {fmt8(f.mean_line_rms_px):>9} "
              f"{fmt8(f.d_max_px):>11}")
        rows.append({"path": str(path), "before": b.to_dict(), "after": f.to_dict()})
    if a.json:
        write_json_atomic(a.json, {"schema": "calharp.validate/1", "model": a.model,
                                   "photos": rows, "errors": errors})
    return EXIT_FAILED if errors else EXIT_OK


