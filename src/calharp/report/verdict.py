"""What the report says of a photo: its diagnostics as plain rows, and the few findings of its
verdict.

A photo's diagnostics come from three places: the photo-quality block that ``calharp measure``
writes (``quality``: figures, thresholds, warnings, one record per string), the measurement
itself (strings found and paired, how far the lines cross the frame) and any other figures the
results carry (rendered generically by :mod:`calharp.report.analysis`). Each becomes a row of the
photo's table (a plain name, its value, its threshold, a status, its meaning), and every row
that warns becomes a :class:`Finding`. The verdict groups the findings of a photo by kind,
with counts and the worst case ("13 strings clipped, 0.9-20.6% of their pixels: lower the
exposure"), and shows at most :data:`MAX_ITEMS` of them; the full warnings are folded beneath.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..numbers import is_number, short
from ..quality import ADVICE
from ..results import ImageResult, LineResult, counts_of
from . import analysis as an
from .analysis import Diagnostic

#: At most this many verdict items per photo: the worst kinds, then one that names the rest.
MAX_ITEMS = 3

#: figure key -> plain name, meaning (a tooltip), unit ("px", "%", "x" or "")
FIGURES: dict[str, tuple[str, str, str]] = {
    "snr": ("signal-to-noise ratio",
            "string contrast over the pixel noise; the harp's 0.02 px needs about 100 (the "
            "edges' noise grows as 1 / SNR)", ""),
    "noise": ("pixel noise", "robust standard deviation of the grey levels (0-255)", ""),
    "edge_blur_px": ("edge blur (sigma)",
                     "Gaussian sigma of the edges' blur in the photo, the detector's pre-filter "
                     "removed: focus, motion, diffraction", "px"),
    "blockiness": ("JPEG blocking",
                   "mean step across 8x8 block borders over the mean step inside blocks (1: no "
                   "blocks); blocks make stair-stepped edges", "x"),
    "clipped_frac": ("clipped pixels",
                     "pixels at the darkest or brightest level: edges there are cut", "%"),
    "background_nonuniformity": ("back-light unevenness",
                                 "(brightest - darkest) / brightest of the sheet over the "
                                 "frame: vignetting, uneven back-light, a shadow", "%"),
    "contrast": ("string contrast", "sheet minus string grey level (0-255)", ""),
    "width_px": ("string width", "distance between a string's two edges", "px"),
    "width_variation_px": ("width variation along a string",
                           "RMS change of a string's width along it, its quadratic trend "
                           "removed: a twisted or fuzzy string, dust, an edge in a shadow",
                           "px"),
}

#: kind -> (rank: lower is shown first, advice)
KINDS: dict[str, tuple[int, str]] = {
    "failed": (0, "check the file"),
    "strings": (1, "is the harp in the frame, in focus and back-lit?"),
    "clipped_frac": (2, ADVICE["clipped_frac"]),
    "snr": (3, ADVICE["snr"]),
    "edge_blur_px": (4, ADVICE["edge_blur_px"]),
    "blockiness": (5, ADVICE["blockiness"]),
    "unparallel": (6, ADVICE["unparallel"]),
    "outliers": (6, "a bent, touched or dusty string, or an edge that is no string: look at "
                    "them on the photo (calibrate leaves such lines out)"),
    "width_variation_px": (7, ADVICE["width_variation_px"]),
    "background_nonuniformity": (8, ADVICE["background_nonuniformity"]),
    "steps": (9, "keep the harp's frame and the sheet's border out of the frame (or "
                 "--keep-steps to measure them)"),
    "unpaired": (9, "a string too thin or out of focus, or a border that is not a string"),
    "short": (10, "strings in pieces, the harp's frame in view, or strings too short for the "
                  "field of view"),
    "model": (11, "give a model of this photo's size, or --scale-model for a plain resize"),
}
_OTHER_RANK = 20

# The warnings of calharp.quality by kind (those not read from the figures themselves).
_PATTERNS = (("snr", re.compile(r"^SNR ")), ("edge_blur_px", re.compile(r"^edges blurred")),
             ("blockiness", re.compile(r"^JPEG blocking")),
             ("clipped_frac", re.compile(r"of pixels clipped")),
             ("background_nonuniformity", re.compile(r"^sheet brightness varies")),
             ("width_variation_px", re.compile(r"^width varies")),
             ("unparallel", re.compile(r"two edges are not parallel")),
             ("steps", re.compile(r"^\d+ step edges? refused")))
_STRING = re.compile(r"^string (\d+): ")


@dataclass(frozen=True)
class Finding:
    """One kind of trouble in one photo, grouped: what, how many, the worst case, what to do.

    Attributes
    ----------
    kind : str
        The group (a figure's key, or ``unparallel``, ``unpaired``, ``short``...).
    text : str
        What was found, with counts and the worst case.
    advice : str
        What to do (may be empty).
    details : tuple of str
        The full warnings behind it.
    worst : float or None
        The worst value, to compare photos (larger is worse once ``sign`` is applied).
    worst_text : str
        That value as the page writes it.
    sign : int
        +1 when a larger value is worse, -1 when a smaller one is.
    """

    kind: str
    text: str
    advice: str = ""
    details: tuple[str, ...] = ()
    worst: float | None = None
    worst_text: str = ""
    sign: int = 1

    @property
    def rank(self) -> int:
        return KINDS.get(self.kind, (_OTHER_RANK, ""))[0]

    def line(self) -> str:
        return f"{self.text}: {self.advice}" if self.advice else self.text


@dataclass
class PhotoDiagnostics:
    """The rows of a photo's diagnostics table and the findings of its verdict."""

    rows: list[Diagnostic] = field(default_factory=list)
    findings: list[Finding] = field(default_factory=list)
    #: the per-string figures: value "median (range)"
    string_rows: list[Diagnostic] = field(default_factory=list)
    n_strings: int = 0


# -- formatting --------------------------------------------------------------------------------
fmt = short  # a figure as the page writes it, in its unit (calharp.numbers)


def span(vals: Sequence[float], unit: str) -> str:
    """``0.9-20.6%``, or one value."""
    lo, hi = min(vals), max(vals)
    a, b = fmt(lo, unit), fmt(hi, unit)
    if a == b:
        return a
    if unit and a.endswith(unit):
        a = a[: -len(unit)].strip()
    return f"{a}\u2013{b}"


def _threshold(key: str, t: float | None) -> tuple[str, int]:
    """The threshold as text (``>= 100``) and its sign (+1: at most, -1: at least)."""
    from ..quality import THRESHOLDS

    if t is None:
        return "", 1
    kind = THRESHOLDS.get(key, (None, "max"))[1]
    unit = FIGURES.get(key, ("", "", ""))[2]
    return ("\u2265 " if kind == "min" else "\u2264 ") + fmt(t, unit), (
        -1 if kind == "min" else 1)


def _bad(v: float | None, t: float | None, sign: int) -> bool:
    return v is not None and t is not None and np.isfinite(v) and (
        v < t if sign < 0 else v > t)


def _n(k: int, one: str, many: str | None = None) -> str:
    return f"{k} {one if k == 1 else (many or one + 's')}"


# -- the photo-quality block -------------------------------------------------------------------
def _quality(q: dict[str, Any]) -> PhotoDiagnostics:
    out = PhotoDiagnostics()
    thr = q.get("thresholds") or {}
    strings = [s for s in q.get("strings") or [] if isinstance(s, dict)]
    warnings = [str(w) for w in q.get("warnings") or []]
    bad_photo: dict[str, float] = {}
    for key, v in q.items():
        if key in ("thresholds", "warnings", "strings", "snr_reason",
                   "edge_blur_below_measurable") or not (
                v is None or is_number(v)):
            continue
        name, meaning, unit = FIGURES.get(key, (key.replace("_", " "), "", ""))
        t_text, sign = _threshold(key, thr.get(key))
        is_bad = _bad(v, thr.get(key), sign)
        if is_bad and v is not None:
            bad_photo[key] = float(v)
        ok = None if thr.get(key) is None or v is None else not is_bad
        value, note = (fmt(v, unit) if v is not None else "not measured"), ""
        if v is None and key == "edge_blur_px" and q.get("edge_blur_below_measurable"):
            value, ok = "below what can be measured", True
            note = ("reads under a pixel's own blur (1/sqrt(12) px): sharp edges or thin "
                    "strings")
        elif v is None and key == "snr" and q.get("snr_reason"):
            note = str(q["snr_reason"])
        out.rows.append(Diagnostic(name, value, t_text, ok, note, meaning=meaning, key=key))
    # per string: one row per figure, the range and how many cross the threshold
    per_bad: dict[str, list[tuple[int, float]]] = {}
    keys = [k for k in (strings[0] if strings else {})
            if k not in ("string", "warnings", "id", "line")]
    for key in keys:
        vals = [(int(s.get("string", j)), float(s[key])) for j, s in enumerate(strings)
                if is_number(s.get(key))]
        below = sum(bool(st.get(f"{key[:-3]}_below_measurable")) for st in strings
                    if key.endswith("_px") and st.get(key) is None)
        name, meaning, unit = FIGURES.get(key, (key.replace("_", " "), "", ""))
        t = thr.get(key)
        t_text, sign = _threshold(key, t)
        if not vals:
            if below:
                out.string_rows.append(Diagnostic(name, "below what can be measured", t_text,
                                                  True, meaning=meaning, key=f"strings.{key}"))
            continue
        nums = [v for _, v in vals]
        bad = [(s, v) for s, v in vals if _bad(v, t, sign)]
        if bad:
            per_bad[key] = bad
        bare = "" if unit in ("px", "") else unit
        med, rng = fmt(float(np.median(nums)), bare), span(nums, bare)
        value = (f"{med} ({rng if rng != med else 'each'})" + (" px" if unit == "px" else ""))
        if below:
            value += f"; {below} below what can be measured"
        elif len(nums) < len(strings):
            value += f", {len(nums)} strings"
        status = None if t is None else (not bad)
        note = "" if not bad else f"{len(bad)} of {len(nums)} " + (
            "below" if sign < 0 else "above")
        out.string_rows.append(Diagnostic(name, value, t_text, status, note, meaning=meaning,
                                          key=f"strings.{key}"))
    out.n_strings = len(strings)
    # the findings
    details: dict[str, list[str]] = {}
    other: dict[str, list[str]] = {}
    for w in warnings:
        body = _STRING.sub("", w)
        kind = next((k for k, pat in _PATTERNS if pat.search(body)), None)
        if kind is None:
            other.setdefault(re.sub(r"[0-9.]+", "#", body), []).append(w)
        else:
            details.setdefault(kind, []).append(w)
    for s in strings:  # the strings' own warnings (the photo's list keeps only some)
        for w in s.get("warnings") or []:
            body = str(w)
            kind = next((k for k, pat in _PATTERNS if pat.search(body)), None)
            full = f"string {s.get('string')}: {body}"
            if kind is not None and full not in details.get(kind, []):
                details.setdefault(kind, []).append(full)
    f = out.findings
    t_clip = thr.get("clipped_frac")
    clip = per_bad.get("clipped_frac", [])
    if clip or "clipped_frac" in bad_photo:
        parts = []
        if clip:
            fracs = [v for _, v in clip]
            parts.append(f"{_n(len(clip), 'string')} clipped, {span(fracs, '%')} of their "
                         "pixels")
        if "clipped_frac" in bad_photo:
            parts.append(f"{fmt(bad_photo['clipped_frac'], '%')} of the photo's pixels "
                         f"clipped (> {fmt(t_clip, '%')})")
        worst = max([v for _, v in clip] + [bad_photo.get("clipped_frac", 0.0)])
        f.append(_finding("clipped_frac", "; ".join(parts), details, worst, fmt(worst, "%")))
    if "snr" in bad_photo:
        rng = _string_range(strings, "snr", "")
        f.append(_finding("snr", f"SNR {fmt(bad_photo['snr'])} < {fmt(thr.get('snr'))}"
                          + (f" (strings {rng})" if rng else ""), details,
                          bad_photo["snr"], fmt(bad_photo["snr"]), sign=-1))
    if "edge_blur_px" in bad_photo:
        sb = per_bad.get("edge_blur_px", [])
        more = (f", {len(sb)} of {len(strings)} strings above, up to "
                f"{fmt(max(v for _, v in sb), 'px')}" if sb else "")
        f.append(_finding("edge_blur_px", f"edges blurred: sigma "
                          f"{fmt(bad_photo['edge_blur_px'], 'px')} > "
                          f"{fmt(thr.get('edge_blur_px'), 'px')}{more}", details,
                          bad_photo["edge_blur_px"], fmt(bad_photo["edge_blur_px"], "px")))
    if "blockiness" in bad_photo:
        b = bad_photo["blockiness"]
        f.append(_finding("blockiness", f"JPEG blocking {fmt(b, 'x')} > "
                          f"{fmt(thr.get('blockiness'), 'x')}", details, b, fmt(b, "x")))
    unpar = details.get("unparallel", [])
    if unpar:
        where = [m.group(1) + "=" + m.group(2) for w in unpar
                 if (m := re.search(r"near ([xy])=(-?\d+)", w))]
        var = [float(m.group(1)) for w in unpar
               if (m := re.search(r"width varies by ([0-9.]+) px", w))]
        text = (f"{_n(len(unpar), 'string')} left unpaired, "
                f"{'its' if len(unpar) == 1 else 'their'} edges not parallel"
                + (f" (near {', '.join(where[:3])}{', ...' if len(where) > 3 else ''})"
                   if where else ""))
        f.append(_finding("unparallel", text, details, max(var) if var else None,
                          fmt(max(var), "px") if var else ""))
    steps = details.get("steps", [])
    if steps:
        n = sum(int(m.group(1)) for w in steps if (m := re.match(r"(\d+) step", w)))
        f.append(_finding("steps", f"{_n(n, 'step edge')} refused as lines (the two sides "
                          "differ: a frame, a shadow, the sheet's border)", details, float(n),
                          str(n)))
    wv = per_bad.get("width_variation_px", [])
    if wv:
        widths = [v for _, v in wv]
        t = thr.get("width_variation_px")
        names = ", ".join(str(s) for s, _ in wv[:4]) + (", ..." if len(wv) > 4 else "")
        text = (f"{_n(len(wv), 'string')} ({names}) whose width varies along "
                f"{'it' if len(wv) == 1 else 'them'} by {span(widths, 'px')} (> {fmt(t, 'px')})")
        f.append(_finding("width_variation_px", text, details, max(widths),
                          fmt(max(widths), "px")))
    if "background_nonuniformity" in bad_photo:
        b = bad_photo["background_nonuniformity"]
        f.append(_finding("background_nonuniformity",
                          f"sheet brightness varies by {fmt(b, '%')} (> "
                          f"{fmt(thr.get('background_nonuniformity'), '%')})", details, b,
                          fmt(b, "%")))
    for ws in other.values():
        body = _STRING.sub("", ws[0])
        text = body if len(ws) == 1 else f"{body} ({len(ws)} times)"
        f.append(Finding("other:" + body[:40], text, "", tuple(ws)))
    return out


def _string_range(strings: list[dict[str, Any]], key: str, unit: str) -> str:
    vals = [float(s[key]) for s in strings if is_number(s.get(key))]
    return span(vals, unit) if len(vals) > 1 else ""


def _finding(kind: str, text: str, details: dict[str, list[str]], worst: float | None,
             worst_text: str, sign: int = 1) -> Finding:
    return Finding(kind, text, KINDS[kind][1], tuple(details.get(kind, [])), worst, worst_text,
                   sign)


# -- a photo -----------------------------------------------------------------------------------
def _measurement(size: tuple[int, int], lines: Sequence[LineResult]) -> PhotoDiagnostics:
    """The rows and findings of the measurement itself: strings found, paired, whole."""
    out = PhotoDiagnostics()
    ns = an.n_strings(lines)
    paired = len({ln.string for ln in lines if ln.string is not None})
    unpaired = sum(ln.string is None for ln in lines)
    out.rows.append(Diagnostic("strings found", str(ns), "\u2265 2", ns >= 2,
                               meaning="strings measured (paired edges count once)"))
    if ns < 2:
        out.findings.append(Finding("strings", f"{_n(ns, 'string')} found",
                                    KINDS["strings"][1]))
    out.rows.append(Diagnostic("unpaired edges", str(unpaired), "0", unpaired == 0,
                               meaning="edges with no partner of the opposite polarity"))
    if unpaired:
        out.findings.append(Finding(
            "unpaired", f"{_n(unpaired, 'edge')} paired with no other (of "
            f"{_n(paired, 'paired string')})", KINDS["unpaired"][1], (), float(unpaired),
            str(unpaired)))
    fr = [f for f in (an.chord_fraction(ln, size) for ln in lines) if np.isfinite(f)]
    if fr:
        short = sum(f < 0.5 for f in fr)
        out.rows.append(Diagnostic(
            "frame crossed by the lines", f"median {np.median(fr):.2f}", "\u2265 0.50",
            short == 0, "" if short == 0 else f"{short} of {len(fr)} lines below",
            meaning="extent of a line over the length of its TLS line inside the frame "
                    "(1: border to border)"))
        if short:
            out.findings.append(Finding(
                "short", f"{_n(short, 'line')} crossing less than half the frame (shortest "
                f"{min(fr):.2f})", KINDS["short"][1], (), -min(fr), f"{min(fr):.2f}"))
    groups = an.string_orientations([ImageResult(path=None, width=None, height=None,
                                                 lines=list(lines))])
    out.rows.append(Diagnostic("orientation of the strings",
                               ", ".join(f"{round(g, 1) % 180:.1f}\u00b0" for g, _ in groups),
                               meaning="angle of the lines from the x axis, modulo 180 degrees"))
    return out


def photo_diagnostics(image: ImageResult) -> PhotoDiagnostics:
    """The rows of a photo's diagnostics table and the findings of its verdict.

    Parameters
    ----------
    image : ImageResult
        One photo: measured, or read back from a saved file (its ``extra``: what the file
        carries beyond the schema, rendered generically).

    Notes
    -----
    The rows, in order: the photo-quality block (:attr:`ImageResult.quality`, its figures as
    ``calharp measure --json`` writes them; or another version's block with its thresholds,
    as read), the pre-filter and the strings' polarity, the refused edges by kind, the
    photo's counts and what else it carries (generically), then the measurement's own.
    """
    if image.error:
        return PhotoDiagnostics([Diagnostic("measured", "no", None, False, str(image.error))],
                                [Finding("failed", f"not measured: {image.error}")])
    out = PhotoDiagnostics()
    extra = dict(image.extra)
    q: Any = image.quality.to_dict() if image.quality is not None else extra.get("quality")
    if isinstance(q, dict) and isinstance(q.get("thresholds"), dict):
        out = _quality(q)
        extra.pop("quality", None)
    if image.sigma_px is not None:
        out.rows.append(Diagnostic("edge detector's pre-filter (sigma)",
                                   fmt(image.sigma_px, "px"),
                                   meaning="Gaussian pre-filter the sub-pixel edges were found "
                                           "with", key="sigma_px"))
    if image.string_polarity is not None:
        out.rows.append(Diagnostic("strings against the sheet", image.string_polarity,
                                   meaning="darker or brighter than the back-lit sheet",
                                   key="string_polarity"))
    # refused edges: as measured, or another version's records as read (their reason only)
    refused: Any = [r.kind for r in image.refused] or extra.pop("refused", None)
    if isinstance(refused, list) and refused:
        kinds: dict[str, int] = {}
        for r in refused:
            k = (r if isinstance(r, str) else
                 str((r or {}).get("reason", "other")).split(":", 1)[0] if isinstance(r, dict)
                 else "other")
            kinds[k] = kinds.get(k, 0) + 1
        out.rows.append(Diagnostic(
            "edges left out of the figures", ", ".join(
                f"{n} {k}{'s' if n > 1 and k == 'step' else ''}"
                for k, n in sorted(kinds.items())),
            meaning="edges traced whole but not measured: steps (a frame, a shadow, the "
                    "sheet's border), strings whose edges are not parallel, unpaired clutter",
            key="refused"))
    generic = {"quality": extra.pop("quality")} if "quality" in extra else {}
    generic["counts"] = counts_of([image])
    for d in an.external_diagnostics(generic | extra, image.lines):
        out.rows.append(d)
        if d.ok is False:
            out.findings.append(Finding("other:" + d.name, f"{d.name}: {d.message or d.value}",
                                        "", (d.message,) if d.message else ()))
    m = _measurement(image.size, image.lines)
    out.rows += m.rows
    out.findings += m.findings
    return out


def carries_diagnostics(image: ImageResult) -> bool:
    """Whether a photo carries figures beyond its lines (its photo-quality block, the
    pre-filter, the polarity, refused edges; another tool's): if none does, the page says
    that its diagnostics are the measurement's own."""
    return bool(image.quality is not None or image.sigma_px is not None
                or image.string_polarity is not None or image.refused or image.extra
                or any(ln.extra for ln in image.lines))


def outliers(lines: Sequence[LineResult], corrected: Sequence[LineResult] | None = None
             ) -> tuple[Diagnostic, Finding | None]:
    """The row and the finding of a photo's outlier lines (:mod:`calharp.outliers`: the rule
    ``calibrate`` drops lines by), among the corrected lines when there are any."""
    from ..outliers import line_outlier_limit

    lns = list(corrected) if corrected else list(lines)
    what = "corrected lines" if corrected else "lines"
    rms = np.array([ln.rms_px for ln in lns if np.isfinite(ln.rms_px)])
    bad = [ln for ln in lns if ln.outlier]
    limit = line_outlier_limit(rms) if rms.size >= 3 else None
    row = Diagnostic(f"outlier {what}", f"{len(bad)} of {len(lns)}",
                     "" if limit is None else f"RMS \u2264 {fmt(limit, 'px')}",
                     None if limit is None else not bad,
                     meaning="lines whose RMS is far above their photo's others: above "
                             "max(median + 6 MAD-sigma, 2 x median, 0.1 px)", key="outliers")
    if not bad:
        return row, None

    def name(ln: LineResult) -> str:
        return f"line {ln.id}" + (f" (string {ln.string})" if ln.string is not None else "")

    names = ", ".join(name(ln) for ln in bad[:3]) + (", ..." if len(bad) > 3 else "")
    top = max(ln.rms_px for ln in bad)
    text = (f"{_n(len(bad), 'outlier ' + what[:-1])} ({names}): RMS up to "
            f"{fmt(top, 'px')}, the photo's median {fmt(float(np.median(rms)), 'px')}")
    details = tuple(f"{name(ln)}: RMS {fmt(ln.rms_px, 'px')}" for ln in bad)
    return row, Finding("outliers", text, KINDS["outliers"][1], details, top,
                        fmt(top, "px"))


def model_finding(message: str) -> Finding:
    """The finding of a photo the model could not correct."""
    return Finding("model", f"not corrected: {message}", KINDS["model"][1])


# -- the verdict -------------------------------------------------------------------------------
def photo_items(findings: Sequence[Finding], skip: frozenset[str] = frozenset()
                ) -> list[Finding]:
    """At most :data:`MAX_ITEMS` items: the worst kinds, the last one naming the rest."""
    fs = sorted((f for f in findings if f.kind not in skip), key=lambda f: f.rank)
    if len(fs) <= MAX_ITEMS:
        return fs
    keep, rest = fs[: MAX_ITEMS - 1], fs[MAX_ITEMS - 1:]
    text = f"{len(rest)} more: " + "; ".join(f.text for f in rest)
    return keep + [Finding("more", text, "", tuple(d for f in rest for d in (f.line(),)
                                                   + f.details))]


def common_kinds(per_photo: Sequence[Sequence[Finding]], min_photos: int = 3) -> list[str]:
    """Kinds found in every photo of a set of at least `min_photos`: said once for the set."""
    if len(per_photo) < min_photos:
        return []
    sets = [{f.kind for f in fs} for fs in per_photo]
    common = set.intersection(*sets) if sets else set()
    return sorted((k for k in common if not k.startswith("other:") and k != "more"),
                  key=lambda k: KINDS.get(k, (_OTHER_RANK, ""))[0])


def set_finding(kind: str, named: Sequence[tuple[str, Finding]]) -> Finding:
    """One finding for a kind every photo shares: how many, and the worst photo."""
    fs = [f for _, f in named]
    with_worst = [(n, f) for n, f in named if f.worst is not None]
    worst = ""
    if with_worst:
        n, f = max(with_worst, key=lambda nf: nf[1].sign * (nf[1].worst or 0.0))
        worst = f" (worst: {n}, {f.worst_text})" if f.worst_text else f" (worst: {n})"
    what = {"snr": "SNR below its threshold", "edge_blur_px": "edges blurred",
            "blockiness": "JPEG blocking", "clipped_frac": "clipped pixels",
            "background_nonuniformity": "uneven back-light",
            "width_variation_px": "strings whose width varies",
            "unparallel": "strings left unpaired (edges not parallel)",
            "unpaired": "unpaired edges", "short": "lines crossing less than half the frame",
            "steps": "step edges refused as lines", "outliers": "outlier lines",
            "strings": "fewer than 2 strings", "model": "not corrected by the model",
            "failed": "not measured"}.get(kind, kind)
    return Finding(kind, f"every photo ({len(fs)}): {what}{worst}", fs[0].advice,
                   tuple(f"{n}: {f.text}" for n, f in named))
