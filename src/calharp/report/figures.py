"""The report's pictures: inline SVG, and PNG / JPEG embedded as base64.

The pictures are inline SVG (over a downscaled JPEG of the photo, or a small PNG of a field's
magnitude): they cost milliseconds where a matplotlib figure of the same costs about twice the
measurement of the photo (3.3 s for the residuals and 2.5 s for the lines of a 2 Mpx photo measured
in 1.4 s), stay sharp when zoomed on a phone, and print as vectors. They are drawn with the style
and the helpers of :mod:`calharp.plot` (the pictures of ``measure --plot`` and
``calibrate --plot``): its colour maps (matplotlib's, imported lazily), line width, outline and
dash, the labels ``id·s<string>`` and their placement, the dimmed photo, the line profiles, the
magnified residuals, the sampled correction field and its arrows.
"""

from __future__ import annotations

import base64
import functools
import html
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .. import plot
from ..results import LineResult

PHOTO_MAX_PX = 1100  # long side of the embedded photos
JPEG_QUALITY = 82


def esc(s: Any) -> str:
    return html.escape(str(s), quote=True)


def _n(v: float) -> str:
    """A coordinate for SVG: 2 decimals, no trailing zeros."""
    s = f"{v:.2f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _pts(xy: np.ndarray, nd: int = 1) -> list[str]:
    """SVG polyline point lists of `xy` (`nd` decimals), split at NaN rows (gaps)."""
    xy = np.asarray(xy, dtype=np.float64)
    ok = np.all(np.isfinite(xy), axis=1)
    out = []
    fmt = f"%.{nd}f,%.{nd}f"
    # runs of finite points
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        if b - a >= 2:
            r = np.round(xy[a:b], nd) + 0.0  # no "-0.0"
            out.append(" ".join([fmt % (x, y) for x, y in r.tolist()]))
    return out


@functools.cache
def _lut(name: str) -> list[str]:
    """A colour map's own entries (what it returns for a value in each of its bins), as hex."""
    cm = plot.colormap(name)
    return [plot.hex_colour(c) for c in cm(np.arange(cm.N))]


class Palette:
    """The line-RMS colours of :mod:`calharp.plot` as hex strings, for a scale 0..vmax."""

    def __init__(self, values: Sequence[float], name: str = plot.CMAP) -> None:
        self.norm = plot.rms_norm(list(values))
        self.cmap = plot.colormap(name)
        self._lut = _lut(name)

    @property
    def vmax(self) -> float:
        return plot.norm_limits(self.norm)[1]

    def __call__(self, v: float) -> str:
        if not np.isfinite(v):
            return "#888888"
        lo, hi = plot.norm_limits(self.norm)
        x = (float(v) - lo) / (hi - lo)  # Normalize's arithmetic, without masked arrays
        return self._lut[min(self.cmap.N - 1, max(0, int(x * self.cmap.N)))]

    def bar(self, gid: str, width: int = 260) -> str:
        """A horizontal colour bar as SVG; `gid` is a unique id in the page."""
        return _bar_svg(self.cmap, self.vmax, gid, width)


def jpeg_data_uri(gray8: np.ndarray) -> str:
    """A gray uint8 image as a base64 JPEG data URI."""
    import cv2

    ok, buf = cv2.imencode(".jpg", gray8, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:  # pragma: no cover
        raise ValueError("JPEG encoding failed")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def png_data_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def display_photo(gray: np.ndarray, width: int, height: int) -> np.ndarray:
    """The photo as shown in the report: dimmed like ``--plot``, long side <= PHOTO_MAX_PX."""
    import cv2

    s = min(1.0, PHOTO_MAX_PX / max(width, height))
    dw, dh = max(1, round(width * s)), max(1, round(height * s))
    g = np.asarray(gray)
    if g.ndim == 3:
        g = g[..., :3].mean(axis=2, dtype=np.float32)
    if g.shape != (dh, dw):
        # averaged down first (in its own dtype: fast), then dimmed as --plot dims
        if g.dtype not in (np.uint8, np.uint16, np.float32):
            g = g.astype(np.float32)
        interp = cv2.INTER_AREA if dw < g.shape[1] else cv2.INTER_LINEAR
        g = cv2.resize(np.ascontiguousarray(g), (dw, dh), interpolation=interp)
    return np.clip(np.round(plot.dimmed(g, dw, dh) * 255.0), 0, 255).astype(np.uint8)


# -- the photo with its lines -------------------------------------------------------------------
def photo_svg(lines: Sequence[LineResult], width: int, height: int, photo_uri: str | None,
              palette: Palette, *, caption: str = "") -> str:
    """The photo with every line drawn as a polyline coloured by its RMS, labelled by string.

    The SVG's user units are photo pixels (viewBox ``-0.5 -0.5 W H``); strokes do not scale.
    """
    long_side = max(width, height)
    fs = long_side / 70.0
    parts = [f'<svg class="photo" viewBox="-0.5 -0.5 {width} {height}" role="img" '
             f'preserveAspectRatio="xMidYMid meet"><title>{esc(caption)}</title>']
    if photo_uri:
        parts.append(f'<image href="{photo_uri}" x="-0.5" y="-0.5" width="{width}" '
                     f'height="{height}" preserveAspectRatio="none"/>')
    else:
        parts.append(f'<rect x="-0.5" y="-0.5" width="{width}" height="{height}" '
                     'fill="#d9d9d9"/>')
    dash = " ".join(f"{d * plot.LINE_PX:g}" for d in plot.UNPAIRED_DASH)
    drawn = []
    for ln in sorted(lines, key=lambda x: x.id):
        xy = ln.points if len(ln.points) >= 2 else ln.raw_points
        if len(xy) >= 2:
            xy = plot.break_gaps(np.asarray(xy, dtype=np.float64))
            pos = plot.label_anchor(xy, ln.polarity, width, height, long_side / 1000.0)
            drawn.append((ln, xy, pos))
    if len(drawn) >= 2:
        # dense strings (a line grid): smaller labels, so that neighbours do not overprint
        pos = np.array([p for _, _, p in drawn])
        dist = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1))
        np.fill_diagonal(dist, np.inf)
        nn = float(np.median(dist.min(axis=1)))
        chars = max(len(plot.line_label(ln)) for ln, _, _ in drawn)
        fs = max(long_side / 200.0, min(fs, nn / (0.62 * chars)))
    labels = []
    for ln, xy, pos in drawn:
        colour = palette(ln.rms_px)
        extra = f' stroke-dasharray="{dash}"' if ln.string is None else ""
        s = "" if ln.string is None else f' data-string="{ln.string}"'
        tip = (f"line {ln.id}" + ("" if ln.string is None else f", string {ln.string}")
               + f": RMS {plot.fmt_px(ln.rms_px)}, peak-to-peak "
               f"{plot.fmt_px(ln.peak_to_peak_px)}, {ln.length_px:.0f} px long")
        polys = "".join(
            f'<polyline points="{p}" class="ol"/><polyline points="{p}" stroke="{colour}"'
            f'{extra}/>' for p in _pts(xy))
        parts.append(f'<g class="line" data-line="{ln.id}"{s}><title>{esc(tip)}</title>'
                     f'{polys}</g>')
        half = 0.32 * fs * len(plot.line_label(ln)) + 0.2 * fs  # keep the whole label inside
        pos[0] = np.clip(pos[0], half, width - half)
        pos[1] = np.clip(pos[1], 0.7 * fs, height - 0.7 * fs)
        labels.append(f'<text x="{_n(pos[0])}" y="{_n(pos[1])}" class="lbl" '
                      f'font-size="{_n(fs)}" stroke="{colour}" data-line="{ln.id}">'
                      f'{esc(plot.line_label(ln))}</text>')
    parts += labels
    parts.append("</svg>")
    return "".join(parts)


# -- residual profiles (small multiples) ---------------------------------------------------------
def _nice(v: float) -> float:
    """The smallest 1, 2 or 5 x 10^k at least `v`."""
    if not (v > 0 and np.isfinite(v)):
        return 1.0
    e = math.floor(math.log10(v))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10**e >= v * (1 - 1e-9):
            return m * 10**e
    return 10.0 ** (e + 1)  # pragma: no cover


def profiles_html(lines: Sequence[LineResult], palette: Palette, *,
                  profile: Callable[[LineResult], Any] = plot.line_profile) -> tuple[str, str]:
    """One small panel per line: residual of the smoothed points against the position along
    the line, every panel on one scale. Returns the panels' HTML and the scale's caption.
    `profile` gives a line's :func:`calharp.plot.line_profile` (a cache of it)."""
    profs = [(ln, profile(ln)) for ln in sorted(lines, key=lambda x: x.id)]
    ext = [float(np.max(np.abs(p["sm_r"]))) for _, p in profs if p is not None and len(p["sm_r"])]
    lens = [float(np.ptp(p["sm_s"])) for _, p in profs if p is not None and len(p["sm_s"])]
    ymax = _nice(1.05 * max(ext)) if ext else 1.0
    xmax = max(lens) if lens else 1.0
    pw, ph, ml, mt, mb = 200.0, 92.0, 4.0, 16.0, 4.0
    iw, ih = pw - 2 * ml, ph - mt - mb
    out = []
    for ln, prof in profs:
        head = (f"{esc(plot.line_label(ln))} rms {esc(plot.fmt_px(ln.rms_px, ''))} "
                f"p2p {esc(plot.fmt_px(ln.peak_to_peak_px, ''))}")
        body = ""
        if prof is not None and len(prof["sm_s"]) >= 2:
            s = prof["sm_s"] - prof["sm_s"].min()
            r = np.clip(prof["sm_r"], -ymax, ymax)
            x = ml + s / xmax * iw
            y = mt + ih / 2 - r / ymax * (ih / 2)
            o = np.argsort(x, kind="stable")
            pts = " ".join(_pts(np.column_stack([x[o], y[o]])))
            body = (f'<polyline points="{pts}" stroke="{palette(ln.rms_px)}" class="pr"/>')
        else:
            body = (f'<text x="{pw / 2}" y="{mt + ih / 2}" text-anchor="middle" class="ax">'
                    'too few points</text>')
        s_attr = "" if ln.string is None else f' data-string="{ln.string}"'
        out.append(
            f'<svg class="prof" viewBox="0 0 {pw:g} {ph:g}" role="img" data-line="{ln.id}"'
            f'{s_attr}><rect x="{ml}" y="{mt}" width="{iw}" height="{ih}" class="frame"/>'
            f'<line x1="{ml}" x2="{ml + iw}" y1="{mt + ih / 2}" y2="{mt + ih / 2}" '
            f'class="zero"/>{body}<text x="{ml}" y="{mt - 4}" class="ph">{head}</text></svg>')
    caption = (f"every panel on one scale: x 0 to {xmax:.0f} px along the line, y "
               f"\u00b1{plot.fmt_px(ymax)} (residual of the smoothed points to the line's TLS "
               "line; colour: the line's RMS)")
    return "".join(out), caption


# -- charts --------------------------------------------------------------------------------------
def _ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi <= lo:
        return [lo]
    step = _nice((hi - lo) / n)
    start = math.ceil(lo / step) * step
    return [start + k * step for k in range(int((hi - start) / step + 1e-9) + 1)]


def scatter_svg(series: Sequence[dict[str, Any]], xlabel: str, ylabel: str,
                w: int = 640, h: int = 300, log_y: bool = False) -> str:
    """A scatter chart: series of ``{"x", "y", "colour", "label", "hollow"}``."""
    ml, mr, mt, mb = 58.0, 12.0, 10.0, 40.0
    xs = np.concatenate([np.asarray(s["x"], float) for s in series]) if series else np.zeros(0)
    ys = np.concatenate([np.asarray(s["y"], float) for s in series]) if series else np.zeros(0)
    ok = np.isfinite(xs) & np.isfinite(ys) & ((ys > 0) if log_y else True)
    if not ok.any():
        return '<p class="note">nothing to plot</p>'
    x0, x1 = 0.0, float(xs[ok].max()) * 1.04 or 1.0
    if log_y:
        y0 = 10 ** math.floor(math.log10(float(ys[ok].min())))
        y1 = 10 ** math.ceil(math.log10(float(ys[ok].max()) * 1.0001))
        ty = lambda v: mt + (h - mt - mb) * (1 - (math.log10(v) - math.log10(y0))  # noqa: E731
                                              / (math.log10(y1) - math.log10(y0)))
        yt = [10.0**k for k in range(round(math.log10(y0)), round(math.log10(y1)) + 1)]
    else:
        y0, y1 = 0.0, float(ys[ok].max()) * 1.08 or 1.0
        ty = lambda v: mt + (h - mt - mb) * (1 - (v - y0) / (y1 - y0))  # noqa: E731
        yt = _ticks(y0, y1)
    tx = lambda v: ml + (w - ml - mr) * (v - x0) / (x1 - x0)  # noqa: E731
    p = [f'<svg class="chart" viewBox="0 0 {w} {h}" role="img">',
         f'<rect x="{ml}" y="{mt}" width="{w - ml - mr}" height="{h - mt - mb}" class="frame"/>']
    for v in _ticks(x0, x1):
        p.append(f'<line x1="{_n(tx(v))}" x2="{_n(tx(v))}" y1="{mt}" y2="{h - mb}" class="grid"/>'
                 f'<text x="{_n(tx(v))}" y="{h - mb + 14}" text-anchor="middle" class="ax">'
                 f'{v:g}</text>')
    for v in yt:
        if not y0 <= v <= y1:
            continue
        p.append(f'<line x1="{ml}" x2="{w - mr}" y1="{_n(ty(v))}" y2="{_n(ty(v))}" class="grid"/>'
                 f'<text x="{ml - 4}" y="{_n(ty(v) + 4)}" text-anchor="end" class="ax">{v:g}'
                 '</text>')
    for s in series:
        fill = "none" if s.get("hollow") else s["colour"]
        for x, y in zip(s["x"], s["y"], strict=True):
            if np.isfinite(x) and np.isfinite(y) and (y > 0 or not log_y):
                p.append(f'<circle cx="{_n(tx(x))}" cy="{_n(ty(y))}" r="3" fill="{fill}" '
                         f'stroke="{s["colour"]}"/>')
    p.append(f'<text x="{(ml + w - mr) / 2}" y="{h - 6}" text-anchor="middle" class="ax">'
             f'{esc(xlabel)}</text><text x="12" y="{(mt + h - mb) / 2}" class="ax" '
             f'text-anchor="middle" transform="rotate(-90 12 {(mt + h - mb) / 2})">'
             f'{esc(ylabel)}</text></svg>')
    return "".join(p)


def legend_html(series: Sequence[dict[str, Any]]) -> str:
    items = []
    for s in series:
        style = (f"border:2px solid {s['colour']}" if s.get("hollow")
                 else f"background:{s['colour']};border:2px solid {s['colour']}")
        items.append(f'<span><i style="{style}"></i>{esc(s["label"])}</span>')
    return f'<div class="legend">{"".join(items)}</div>'


def categorical(k: int) -> str:
    return plot.hex_colour(plot.colormap("tab10")(k % 10))


def coverage_svg(strings: np.ndarray, orientations: np.ndarray, size: tuple[int, int],
                 n_orientations: int) -> str:
    """The frame as a grid: each cell shaded by the strings crossing it, with their count (and
    their orientations when the set has several); empty cells hatched red."""
    ny, nx = strings.shape
    w, h = size
    cw, ch = w / nx, h / ny
    vmax = max(1, int(strings.max()))
    cmap = plot.colormap("Greens")
    fs = min(cw, ch) / 3.2
    p = [f'<svg class="cover" viewBox="0 0 {w} {h}" role="img"><defs><pattern id="hatch" '
         f'width="{_n(cw / 4)}" height="{_n(cw / 4)}" patternUnits="userSpaceOnUse" '
         f'patternTransform="rotate(45)"><rect width="{_n(cw / 4)}" height="{_n(cw / 4)}" '
         f'fill="#fde0dd"/><line x1="0" y1="0" x2="0" y2="{_n(cw / 4)}" stroke="#d7301f" '
         f'stroke-width="{_n(cw / 16)}"/></pattern></defs>']
    for iy in range(ny):
        for ix in range(nx):
            c = int(strings[iy, ix])
            fill = "url(#hatch)" if c == 0 else plot.hex_colour(cmap(0.15 + 0.75 * c / vmax))
            txt = "" if c == 0 else str(c)
            if c and n_orientations > 1:
                txt += f"/{int(orientations[iy, ix])}"
            dark = c > 0.6 * vmax
            p.append(f'<rect x="{_n(ix * cw)}" y="{_n(iy * ch)}" width="{_n(cw)}" '
                     f'height="{_n(ch)}" fill="{fill}" stroke="#fff" stroke-width="'
                     f'{_n(min(cw, ch) / 40)}"/>')
            if txt:
                p.append(f'<text x="{_n((ix + 0.5) * cw)}" y="{_n((iy + 0.5) * ch + fs / 3)}" '
                         f'font-size="{_n(fs)}" text-anchor="middle" fill="'
                         f'{"#fff" if dark else "#111"}">{txt}</text>')
    p.append("</svg>")
    return "".join(p)


def orientations_svg(groups: Sequence[tuple[float, int, int]]) -> str:
    """A rose: one diameter per orientation group, as the strings lie in the photo (angle from
    +x, y down), its width by the number of strings; label ``angle (photos)``."""
    w, h, r0 = 360, 300, 110.0
    cx, cy = 180.0, 150.0
    p = [f'<svg class="rose" viewBox="0 0 {w} {h}" role="img">',
         f'<circle cx="{cx}" cy="{cy}" r="{r0}" class="frame"/>']
    nmax = max((n for _, n, _ in groups), default=1)
    for ang, n, photos in groups:
        a = math.radians(ang)
        dx, dy = math.cos(a), math.sin(a)
        if dy > 0 or (dy == 0 and dx < 0):
            dx, dy = -dx, -dy  # label at the upper end
        sw = 1.5 + 4.5 * n / nmax
        p.append(f'<line x1="{_n(cx - dx * r0)}" y1="{_n(cy - dy * r0)}" '
                 f'x2="{_n(cx + dx * r0)}" y2="{_n(cy + dy * r0)}" class="spoke" '
                 f'stroke-width="{sw:.1f}"/>')
        p.append(f'<text x="{_n(cx + dx * (r0 + 18))}" y="{_n(cy + dy * (r0 + 18) + 4)}" '
                 f'text-anchor="middle" class="ax">{angle_text(ang)} ({photos})</text>')
    p.append("</svg>")
    return "".join(p)


def angle_text(a: float) -> str:
    """An orientation modulo 180 degrees, rounded: ``0°`` rather than ``180°``."""
    return f"{round(a) % 180}\u00b0"


def bow_map_svg(lines: Sequence[tuple[LineResult, str]], size: tuple[int, int], k: float, *,
                profile: Callable[[LineResult], Any] = plot.line_profile) -> str:
    """Lines drawn as their smoothed points with the residuals magnified k times about their
    TLS line (grey): the bow the lines show, where they are in the frame."""
    w, h = size
    p = [f'<svg class="bow" viewBox="-0.5 -0.5 {w} {h}" role="img">'
         f'<rect x="-0.5" y="-0.5" width="{w}" height="{h}" class="frame"/>']
    for ln, colour in lines:
        prof = profile(ln)
        if prof is None or len(prof["sm_s"]) < 2:
            continue
        ends, q = plot.magnified(prof, k)
        o = np.argsort(prof["sm_s"], kind="stable")
        p.append(f'<line x1="{_n(ends[0, 0])}" y1="{_n(ends[0, 1])}" x2="{_n(ends[1, 0])}" '
                 f'y2="{_n(ends[1, 1])}" class="tls"/>')
        p.append(f'<polyline points="{" ".join(_pts(q[o]))}" stroke="{colour}" class="bw"/>')
    p.append("</svg>")
    return "".join(p)


def magnification(lines: Sequence[LineResult], size: tuple[int, int]) -> float:
    """A round factor that brings the largest residual to about 3% of the long side."""
    ext = [float(np.max(np.abs(ln.residuals_px))) for ln in lines if len(ln.residuals_px)]
    top = max(ext) if ext else 0.0
    if top <= 0:
        return 1.0
    k = 0.03 * max(size) / top
    e = math.floor(math.log10(k))
    m = max((x for x in (1, 2, 5) if x * 10**e <= k), default=1)
    return float(m * 10**e)


# -- field maps ----------------------------------------------------------------------------------
def _bar_svg(cm: Any, vmax: float, gid: str, width: int, label: str | None = None) -> str:
    """A horizontal colour bar 0..vmax of colour map `cm` as SVG, with a caption if `label`."""
    stops = "".join(f'<stop offset="{k / 10:.1f}" stop-color="{plot.hex_colour(cm(k / 10))}"/>'
                    for k in range(11))
    m, height = 24, (52 if label else 40)
    ticks = "".join(
        f'<text x="{m + k * (width - 2 * m) / 4:.1f}" y="34" text-anchor="middle">'
        f'{esc(plot.fmt_px(vmax * k / 4, ""))}</text>' for k in range(5))
    caption = (f'<text x="{width / 2:.0f}" y="49" text-anchor="middle">{esc(label)}</text>'
               if label else "")
    return (f'<svg class="cbar" viewBox="0 0 {width} {height}" width="{width}" '
            f'height="{height}" role="img">'
            f'<defs><linearGradient id="{gid}">{stops}</linearGradient></defs>'
            f'<rect x="{m}" y="4" width="{width - 2 * m}" height="12" fill="url(#{gid})" '
            f'stroke="#333" stroke-width="0.5"/>{ticks}{caption}</svg>')


def colour_bar(vmax: float, cmap: str, gid: str, label: str, width: int = 300) -> str:
    """A horizontal colour bar 0..vmax of a named colour map, as SVG."""
    return _bar_svg(plot.colormap(cmap), vmax, gid, width, label)


def field_svg(samples: dict[str, Any], size: tuple[int, int], *, cmap: str = plot.FIELD_CMAP,
              arrows: bool = True, levels: int = 8) -> str:
    """A field map as ``calibrate --plot`` draws it (magnitude in a colour map, white contours,
    arrows in the arrow colour, magnified by the samples' gain), as SVG over a small PNG."""
    import cv2

    w, h = size
    mag = np.asarray(samples["mag"], dtype=np.float64)
    fin = mag[np.isfinite(mag)]
    vmax = float(fin.max()) if fin.size and fin.max() > 0 else 1.0
    cm = plot.colormap(cmap)
    rgba = cm(np.clip(np.nan_to_num(mag / vmax, nan=0.0), 0.0, 1.0))
    bgr = np.round(rgba[..., 2::-1] * 255).astype(np.uint8)
    uri = png_data_uri(cv2.imencode(".png", bgr)[1].tobytes())
    ny, nx = mag.shape
    # the samples are at the grid nodes from edge to edge: one image pixel per sample, centred
    px, py = w / max(nx - 1, 1), h / max(ny - 1, 1)
    p = [f'<svg class="field" viewBox="-0.5 -0.5 {w} {h}" role="img">',
         f'<image href="{uri}" x="{_n(-0.5 - px / 2)}" y="{_n(-0.5 - py / 2)}" '
         f'width="{_n(w + px)}" height="{_n(h + py)}" preserveAspectRatio="none"/>']
    if fin.size and np.ptp(fin) > 0:
        up = 4
        big = cv2.resize(np.nan_to_num(mag, nan=0.0).astype(np.float32),
                         ((nx - 1) * up + 1, (ny - 1) * up + 1), interpolation=cv2.INTER_LINEAR)
        sx, sy = w / ((nx - 1) * up), h / ((ny - 1) * up)
        step = plot_levels(float(fin.min()), vmax, levels)
        for lv in step:
            mask = (big >= lv).astype(np.uint8)
            cs, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
            for c in cs:
                if len(c) < 3:
                    continue
                q = c[:, 0, :].astype(np.float64) * [sx, sy] - 0.5
                p.append(f'<polygon points="{" ".join(_pts(q))}" class="iso"/>')
            if cs:
                c = max(cs, key=len)[:, 0, :]
                x, y = c[len(c) // 2] * [sx, sy] - 0.5
                p.append(f'<text x="{_n(x)}" y="{_n(y)}" class="isol" font-size="'
                         f'{_n(max(w, h) / 60)}">{lv:.3g}</text>')
    if arrows and len(samples["arrows"]):
        g = samples["gain"]
        sw = max(w, h) / 400
        for (x, y), (dx, dy) in zip(samples["arrows_at"], samples["arrows"], strict=True):
            if not (np.isfinite(dx) and np.isfinite(dy)):
                continue
            x2, y2 = x + g * dx, y + g * dy
            ln = math.hypot(x2 - x, y2 - y)
            if ln < 1e-9:
                continue
            ux, uy = (x2 - x) / ln, (y2 - y) / ln
            hl = min(0.35 * ln, 4 * sw)
            hx, hy = x2 - ux * hl, y2 - uy * hl
            p.append(f'<path d="M{_n(x)} {_n(y)}L{_n(x2)} {_n(y2)}M{_n(hx - uy * hl * 0.5)} '
                     f'{_n(hy + ux * hl * 0.5)}L{_n(x2)} {_n(y2)}L{_n(hx + uy * hl * 0.5)} '
                     f'{_n(hy - ux * hl * 0.5)}" class="arrow" stroke="{plot.ARROW_COLOUR}" '
                     f'stroke-width="{_n(sw)}"/>')
    p.append("</svg>")
    return "".join(p)


def plot_levels(lo: float, hi: float, n: int) -> list[float]:
    """About `n` round contour levels strictly inside (lo, hi)."""
    t = _ticks(lo, hi, n)
    return [v for v in t if lo < v < hi]


def grid_samples(values: np.ndarray, size: tuple[int, int]) -> dict[str, Any]:
    """A map given on a grid over the frame (corners included), as :func:`field_svg` takes."""
    w, h = size
    ny, nx = values.shape
    fin = values[np.isfinite(values)]
    return {"x": np.linspace(-0.5, w - 0.5, nx), "y": np.linspace(-0.5, h - 0.5, ny),
            "mag": values, "arrows_at": np.zeros((0, 2)), "arrows": np.zeros((0, 2)),
            "gain": 1.0, "step": 1.0, "max_px": float(fin.max()) if fin.size else 0.0}
