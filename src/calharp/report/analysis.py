"""What the report computes from a measurement: coverage, orientations, distance from the
centre, diagnostics, and the uncertainty of a correction.

Everything here works on the results (:class:`~calharp.results.ImageResult`, a saved
``calharp measure --json`` file read back by ``from_dict``), so that a saved file and a fresh
measurement give the same numbers. Coordinates: (0, 0) is the centre of the top-left pixel, x to
the right, y down.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..numbers import is_number

# the schema's keys of a photo and of a line (what is not a diagnostic), where they were
from ..results import IMAGE_KEYS as IMAGE_KEYS
from ..results import LINE_KEYS as LINE_KEYS
from ..results import ImageResult, LineResult

ZONE_NAMES = (("top-left corner", "top edge", "top-right corner"),
              ("left edge", "centre", "right edge"),
              ("bottom-left corner", "bottom edge", "bottom-right corner"))


def has_raw_points(images: Iterable[ImageResult]) -> bool:
    """Whether every line of every measured photo carries its raw edge points."""
    return all(len(ln.raw_points) for im in images if not im.error
               for ln in [*im.lines, *im.centres])


# -- strings, their orientations and where they are ----------------------------------------
def string_key(ln: LineResult) -> tuple[str, int]:
    """The two edges of a string share a key; an unpaired line has its own."""
    return ("s", ln.string) if ln.string is not None else ("l", ln.id)


def n_strings(lines: Sequence[LineResult]) -> int:
    """Number of strings: pairs of edges (:func:`calharp.counts.n_strings`; an unpaired line
    is no string)."""
    from ..counts import n_strings as count

    return count(lines)


def string_orientations(images: Sequence[ImageResult]) -> list[tuple[float, int]]:
    """The orientations of the photos' strings, (direction, number of strings) each:
    :func:`calharp.counts.orientations` (an orientation needs more than one string)."""
    from ..counts import orientations, string_angles_of

    return orientations([a for im in images for a in string_angles_of(im)])


def orientation_groups(angles_deg: Sequence[float], gap_deg: float = 10.0
                       ) -> list[tuple[float, int]]:
    """Cluster orientations modulo 180 degrees: (mean orientation, count) of each group.

    Two orientations belong to one group when a chain of orientations less than `gap_deg` apart
    joins them (the strings of one photo differ by a few degrees under distortion). The same
    clustering as :func:`calharp.counts.orientations`, keeping groups of a single line.
    """
    from ..counts import orientations

    return orientations(angles_deg, gap_deg=gap_deg, min_strings=1)


def group_of(angle: float, groups: Sequence[tuple[float, int]]) -> int:
    """Index of the orientation group nearest to `angle` (modulo 180 degrees)."""
    d = [abs((angle - g + 90.0) % 180.0 - 90.0) for g, _ in groups]
    return int(np.argmin(d))


def densify(xy: np.ndarray, step: float) -> np.ndarray:
    """Points along a polyline at most `step` apart (gaps of more than 8 spacings left open)."""
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if len(xy) < 2:
        return xy
    d = np.diff(xy, axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    med = float(np.median(seg)) or 1.0
    n = np.maximum(1, np.ceil(seg / step)).astype(int)
    n[(seg > 8 * med) & (seg > 4 * step)] = 1  # a gap: its end point only
    start = np.repeat(np.arange(len(seg)), n)
    t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n) + 1) / np.repeat(n, n)
    gap = np.repeat((seg > 8 * med) & (seg > 4 * step), n)
    t[gap] = 1.0
    return np.vstack([xy[:1], xy[start] + t[:, None] * d[start]])


def _line_fit(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroid, direction and normal of the total-least-squares line of `pts` (closed form,
    the principal axis of their scatter)."""
    c = pts.mean(axis=0)
    q = pts - c
    sxx, syy, sxy = float(q[:, 0] @ q[:, 0]), float(q[:, 1] @ q[:, 1]), float(q[:, 0] @ q[:, 1])
    a = 0.5 * math.atan2(2 * sxy, sxx - syy)
    d = np.array([math.cos(a), math.sin(a)])
    return c, d, np.array([-d[1], d[0]])


@dataclass(frozen=True)
class Coverage:
    """Strings over a grid of the frame, from all photos of one size.

    Attributes
    ----------
    strings : ndarray of int, shape (ny, nx)
        Distinct strings crossing each cell (row 0 at the top).
    orientations : ndarray of int, shape (ny, nx)
        Distinct orientation groups among them.
    uncovered : list of str
        Zones of the frame (corners, edges, centre) where at least half the cells see no
        string.
    one_orientation : list of str
        Covered zones where at least half the cells see strings of a single orientation (only
        when the set has several orientations).
    n_orientations : int
    """

    strings: np.ndarray
    orientations: np.ndarray
    uncovered: list[str]
    one_orientation: list[str]
    n_orientations: int

    @property
    def covered_fraction(self) -> float:
        return float(np.mean(self.strings > 0))


def coverage(images: Sequence[ImageResult], size: tuple[int, int],
             groups: Sequence[tuple[float, int]], cells: tuple[int, int] = (12, 8)) -> Coverage:
    """Which cells of the frame the strings of all photos cross, and the zones they leave out."""
    w, h = size
    nx, ny = cells
    step = 0.3 * min(w / nx, h / ny)
    sets: list[list[set[tuple[Any, ...]]]] = [[set() for _ in range(nx)] for _ in range(ny)]
    ors: list[list[set[int]]] = [[set() for _ in range(nx)] for _ in range(ny)]
    for k, im in enumerate(images):
        for ln in im.lines:
            if len(ln.points) < 2:
                continue
            q = densify(ln.points, step)
            ix = np.clip(np.floor((q[:, 0] + 0.5) / w * nx).astype(int), 0, nx - 1)
            iy = np.clip(np.floor((q[:, 1] + 0.5) / h * ny).astype(int), 0, ny - 1)
            key = (k, *string_key(ln))
            g = group_of(ln.angle_deg, groups) if groups else 0
            for cx, cy in set(zip(ix.tolist(), iy.tolist(), strict=True)):
                sets[cy][cx].add(key)
                ors[cy][cx].add(g)
    strings = np.array([[len(c) for c in row] for row in sets], dtype=int)
    orient = np.array([[len(c) for c in row] for row in ors], dtype=int)
    zone_cells: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for cy in range(ny):
        for cx in range(nx):
            zr = min(2, int(3 * (cy + 0.5) / ny))
            zc = min(2, int(3 * (cx + 0.5) / nx))
            zone_cells.setdefault((zr, zc), []).append((cy, cx))
    uncovered, single = [], []
    for (zr, zc), cl in sorted(zone_cells.items()):
        empty = sum(strings[c] == 0 for c in cl)
        if empty >= 0.5 * len(cl):
            uncovered.append(ZONE_NAMES[zr][zc])
        elif len(groups) > 1 and sum(orient[c] == 1 for c in cl) >= 0.5 * len(cl):
            single.append(ZONE_NAMES[zr][zc])
    return Coverage(strings, orient, uncovered, single, len(groups))


def centre_distance(ln: LineResult, size: tuple[int, int]) -> float:
    """Distance (px) from the image centre to the TLS line of a line's smoothed points."""
    if len(ln.points) < 2:
        return float("nan")
    centroid, _, normal = _line_fit(ln.points)
    c = np.array([(size[0] - 1) / 2.0, (size[1] - 1) / 2.0])
    return float(abs((c - centroid) @ normal))


def chord_fraction(ln: LineResult, size: tuple[int, int]) -> float:
    """How far a line crosses the frame: the extent of its points along its TLS line over the
    length of that line inside the frame (1 = border to border; gaps in the line, such as the
    crossings of a line grid, are bridged)."""
    if len(ln.points) < 2:
        return float("nan")
    p, d, _ = _line_fit(ln.points)
    extent = float(np.ptp((ln.points - p) @ d))
    w, h = size
    lo, hi = -np.inf, np.inf
    for k, (a, b) in enumerate(((-0.5, w - 0.5), (-0.5, h - 0.5))):
        if abs(d[k]) < 1e-12:
            continue
        t1, t2 = (a - p[k]) / d[k], (b - p[k]) / d[k]
        lo, hi = max(lo, min(t1, t2)), min(hi, max(t1, t2))
    chord = hi - lo
    return extent / chord if chord > 0 else float("nan")


def main_size(images: Sequence[ImageResult]) -> tuple[int, int] | None:
    """The most common photo size of the measured photos."""
    sizes = Counter((int(im.width), int(im.height)) for im in images
                    if not im.error and im.width and im.height)
    return sizes.most_common(1)[0][0] if sizes else None


# -- diagnostics -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Diagnostic:
    """One figure of a photo's quality, with its threshold and verdict.

    ``ok`` is None when the figure has no verdict; ``message`` is the plain-language warning
    (or note) that goes with it; ``meaning`` says what the figure is (the page's tooltip) and
    ``key`` is where it comes from in the results.
    """

    name: str
    value: Any
    threshold: Any = None
    ok: bool | None = None
    message: str = ""
    meaning: str = ""
    key: str = ""


def _fmt_value(v: Any) -> Any:
    if isinstance(v, float):
        return float(f"{v:.4g}")
    return v


def _records(name: str, rows: list[dict[str, Any]], thresholds: dict[str, Any]
             ) -> list[Diagnostic]:
    """One row per figure of a list of records (one per string, say): median and range."""
    out = []
    keys = [k for k in rows[0] if k not in ("string", "id", "name", "warnings", "line")]
    for k in keys:
        vals = [r.get(k) for r in rows]
        nums = [float(x) for x in vals if is_number(x)]
        if not nums:
            continue
        value = (f"median {_fmt_value(float(np.median(nums)))} "
                 f"({_fmt_value(min(nums))} to {_fmt_value(max(nums))}, {len(nums)})")
        out.append(Diagnostic(f"{name}: {k}", value, _fmt_value(thresholds.get(k))))
    return out


def _diag_from(name: str, v: Any) -> list[Diagnostic]:
    """Diagnostics from any JSON value: a {value, threshold, ok, warning} record, a dict of them,
    a dict of figures with a ``thresholds`` dict and a ``warnings`` list beside them, a list of
    records (per string: summarised), a list of warnings, or a plain number."""
    if isinstance(v, dict) and isinstance(v.get("thresholds"), dict):
        thr = v["thresholds"]
        out = []
        for k, x in v.items():
            if k in ("thresholds", "warnings"):
                continue
            if isinstance(x, list) and x and all(isinstance(r, dict) for r in x):
                out += _records(f"{name}.{k}", x, thr)
            elif is_number(x) or x is None:
                out.append(Diagnostic(f"{name}.{k}", _fmt_value(x), _fmt_value(thr.get(k))))
        warns = [str(w) for w in v.get("warnings") or []]
        for w in warns:
            out.append(Diagnostic(f"{name}", None, None, False, w))
        if not warns and thr:
            out.append(Diagnostic(f"{name}", "every figure within its threshold", None, True))
        return out
    if isinstance(v, dict):
        if any(k in v for k in ("value", "ok", "warning", "threshold")):
            thr = v.get("threshold", v.get("limit", v.get("min", v.get("max"))))
            ok = v.get("ok")
            msg = v.get("warning") or v.get("message") or ""
            return [Diagnostic(name, _fmt_value(v.get("value")), _fmt_value(thr),
                               None if ok is None else bool(ok), str(msg or ""))]
        out = []
        for k, x in v.items():
            out += _diag_from(f"{name}.{k}" if name else str(k), x)
        return out
    if isinstance(v, list):
        if all(isinstance(x, str) for x in v):
            return [Diagnostic(name, None, None, False, x) for x in v]
        out = []
        for x in v:
            if isinstance(x, dict):
                sub = x.get("name", name)
                out += _diag_from(f"{name}.{sub}" if name and sub != name else str(sub),
                                  {k: y for k, y in x.items() if k != "name"})
        return out
    if isinstance(v, bool):
        return [Diagnostic(name, v, None, v, "")]
    if isinstance(v, (int, float, str)) or v is None:
        return [Diagnostic(name, _fmt_value(v))]
    return []


def external_diagnostics(figures: Mapping[str, Any], lines: Sequence[LineResult] = ()
                         ) -> list[Diagnostic]:
    """Diagnostics of any records, rendered generically: a photo's `figures` by name (what a
    file carries beyond the schema, :attr:`ImageResult.extra`; the photo's counts), and its
    `lines`' own (:attr:`LineResult.extra`) aggregated over the lines: how many fail each."""
    out: list[Diagnostic] = []
    for key, v in figures.items():
        out += _diag_from(key, v)
    per_name: dict[str, list[Diagnostic]] = {}
    for ln in lines:
        for key, v in ln.extra.items():
            for d in _diag_from(key, v):
                per_name.setdefault(d.name, []).append(d)
    for name, ds in per_name.items():
        bad = [d for d in ds if d.ok is False]
        vals = [d.value for d in ds if is_number(d.value)]
        value = f"median {_fmt_value(float(np.median(vals)))}" if vals else None
        judged = [d for d in ds if d.ok is not None]
        ok = (not bad) if judged else None
        msg = ""
        if bad:
            msg = f"{len(bad)} of {len(lines)} lines: {bad[0].message or 'outside the threshold'}"
        out.append(Diagnostic(f"lines: {name}", value, ds[0].threshold, ok, msg))
    return out


# -- the uncertainty of a correction -----------------------------------------------------------
def uncertainty(model: Any, images: Sequence[ImageResult], size: tuple[int, int],
                t: float) -> tuple[np.ndarray | None, str]:
    """First-order 1-sigma uncertainty of the correction over the frame, from these lines.

    The same propagation as ``calharp calibrate`` (the fit's Jacobian at the model, the point
    noise from the residuals), on the strings' centre lines of the given photos, with all the
    model's parameters free (for an OpenCV model: the centre and its non-zero coefficients).

    Returns
    -------
    sigma : ndarray of shape (ny, nx) or None
        On a grid over the frame, corners included; None when it cannot be computed.
    note : str
        How it was computed, or why it was not.
    """
    try:
        from ..calibration import fit_lines
        from ..fit import predicted_field_sigma
    except ImportError as exc:  # pragma: no cover - the fit package moved
        return None, f"not available ({exc})"
    if not hasattr(model, "dundistort_dparams") or not hasattr(model, "param_names"):
        return None, "not available for this model (no parameter Jacobian)"
    if getattr(model, "image_size", None) is not None and tuple(model.image_size) != size:
        return None, "not computed: the model is for another image size"
    try:
        obs, _, _ = fit_lines([im for im in images if im.error is None], t=t)
        if len(obs) < 2:
            return None, "not computed: fewer than 2 lines"
        free = None
        if getattr(model, "type_name", "") == "opencv":
            free = [n for n, v in zip(model.param_names, model.params, strict=True)
                    if n in ("cx", "cy") or v != 0]
        sigma, noise = predicted_field_sigma(model, obs, size, free_names=free)
    except Exception as exc:  # noqa: BLE001 - a figure of the report, not a result
        return None, f"not computed ({type(exc).__name__}: {exc})"
    return sigma, (f"first-order, from the point noise of these photos' lines ({noise:.3g} px) "
                   f"through the model's Jacobian, {len(obs)} lines")
