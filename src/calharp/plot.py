"""Figures of a measurement: the detected lines over the photo, and each line's residuals.

Every function draws on its own :class:`matplotlib.figure.Figure` with the Agg canvas (no pyplot,
no global state, no display needed), imports matplotlib only when called, and writes its file
atomically with :func:`calharp.io.write_atomic`.

Coordinates are those of the measurement: (0, 0) is the centre of the top-left pixel, x to the
right, y down; a photo of W x H pixels covers ``(-0.5, W - 0.5) x (-0.5, H - 0.5)``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .io import write_atomic
from .numbers import caption
from .results import ImageResult, LineResult
from .straightness import tls_fit

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.colors import Colormap, Normalize
    from matplotlib.figure import Figure

__all__ = [
    "plot_lines",
    "plot_residuals",
    "plot_image",
    "plot_field",
    "lines_png_size",
    "residual_page_paths",
    "photo_plot_paths",
    "plot_photo",
    "lines_as_seen",
    "CMAP",
    "FIELD_CMAP",
    "field_samples",
    "draw_field",
    "line_profile",
    "magnified",
    "label_anchor",
    "line_label",
    "rms_norm",
    "colormap",
    "hex_colour",
    "dimmed",
    "dimmed8",
    "Backdrop",
    "backdrop",
    "keep_backdrop",
    "fmt_px",
]

# -- the shared style (the figures here and the HTML report of calharp.report) --------------
#: Perceptual colour map of the line RMS, shared by all figures.
CMAP = "viridis"
#: Colour map of a displacement magnitude (correction fields, uncertainty).
FIELD_CMAP = "magma"
#: Arrows drawn over a field map.
ARROW_COLOUR = "cyan"
#: Raw edge points and reference lines.
GREY = "0.55"
#: Width of a detected line, its black outline each side (output pixels), and the dash of a line
#: paired with no other (in line widths): the two edges of a thin string stay apart and the
#: string shows between them.
LINE_PX, OUTLINE_PX, UNPAIRED_DASH = 1.8, 0.6, (4, 2.5)
DPI = 100
# Margins of the lines figure around the photo, in output pixels.
_ML, _MR, _MT, _MB = 8, 118, 64, 8
_PER_PAGE = 48


# -- helpers ------------------------------------------------------------------------------------
#: the start of the warning matplotlib gives when its 3-D axes cannot be imported
_NO_3D_WARNING = "Unable to import Axes3D"


def _import_projections_without_3d() -> None:
    """Import matplotlib's projections without its 3-D axes, unless either is imported.

    ``matplotlib.figure`` imports ``matplotlib.projections``, which imports
    ``mpl_toolkits.mplot3d`` as an optional part: a failed import only leaves the ``'3d'``
    projection unregistered, with a warning. No calharp picture is 3-D, and that import is
    about 60 ms of the 0.45 s matplotlib takes in a fresh process (4-7 % of ``calharp
    measure --plot`` on a 10 Mpx photo, alternated fresh processes). Made to fail (a None in
    ``sys.modules``), its warning filtered out, then allowed again: a later ``import
    mpl_toolkits.mplot3d`` works, but ``projection='3d'`` stays unknown in this process, so
    only the command line asks for it (:func:`preload`'s ``without_3d``). A matplotlib whose
    projections cannot do without it is imported whole.
    """
    import sys
    import warnings

    if "matplotlib.projections" in sys.modules or "mpl_toolkits.mplot3d" in sys.modules:
        return
    warnings.filterwarnings("ignore", message=_NO_3D_WARNING, category=UserWarning)
    sys.modules["mpl_toolkits.mplot3d"] = None  # type: ignore[assignment]
    try:
        import matplotlib.projections  # noqa: F401
    except ImportError:
        pass  # this matplotlib needs it: imported whole by the caller
    finally:
        if "mpl_toolkits.mplot3d" in sys.modules and sys.modules["mpl_toolkits.mplot3d"] is None:
            del sys.modules["mpl_toolkits.mplot3d"]


def _import_matplotlib(without_3d: bool = False) -> None:
    if without_3d:
        _import_projections_without_3d()
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401
    from matplotlib.cm import ScalarMappable  # noqa: F401
    from matplotlib.collections import LineCollection  # noqa: F401
    from matplotlib.figure import Figure  # noqa: F401
    from matplotlib.patheffects import withStroke  # noqa: F401
    from matplotlib.ticker import MaxNLocator  # noqa: F401


def preload(*, without_3d: bool = False) -> Any:
    """Import matplotlib in a thread (returned, started), to overlap its import (about 0.45 s)
    with the measurement of the photos the pictures are of. A picture started before it ends
    waits for the modules it needs (Python's import locks), and any error of the import is
    met again, and reported, by the picture itself. ``without_3d``: without matplotlib's 3-D
    axes (:func:`_import_projections_without_3d`; for a process that draws only calharp's
    pictures, as the command line's)."""
    from ._preload import in_background

    return in_background(lambda: _import_matplotlib(without_3d), "calharp-matplotlib")


def new_figure(width_px: float, height_px: float) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_px / DPI, height_px / DPI), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


#: within :func:`writing_behind` (in the thread that entered it): its writer thread and the
#: writes that :func:`_save` left to it
_BEHIND: ContextVar[tuple[Any, list[Any]] | None] = ContextVar("calharp_plot_behind",
                                                                default=None)


@contextmanager
def writing_behind() -> Iterator[None]:
    """Within it, the PNG pictures are encoded and written in a thread (OpenCV's encoder lets
    go of the interpreter) while the next one is drawn; all are written when it ends (the
    first error raised then). ``measure --plot``: a 10 Mpx photo's lines picture (2000 px,
    0.06-0.08 s of encoding) while its residual page is drawn."""
    if _BEHIND.get() is not None:  # nested: the outer one waits
        yield
        return
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="calharp-png")
    pending: list[Any] = []
    token = _BEHIND.set((pool, pending))
    try:
        yield
    finally:
        _BEHIND.reset(token)
        pool.shutdown(wait=True)
        for job in pending:
            job.result()


def _save(fig: Figure, path: str | os.PathLike) -> Path:
    dest = Path(path)
    if dest.suffix.lower() != ".png":
        write_atomic(dest, lambda tmp: fig.savefig(tmp, dpi=DPI))
        return dest
    import cv2

    # The canvas's pixels (the figure's dpi is DPI, so they are savefig's) encoded by OpenCV:
    # zlib's fastest level, each row filtered by the one above (half the time of matplotlib's
    # PIL writer at level 1 on a photo's picture, 0.08 s for 2000 px, files as large)
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = fig.canvas
    assert isinstance(canvas, FigureCanvasAgg)  # the figures of new_figure
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    opaque = bool(np.all(rgba[..., 3] == 255))
    img = cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR if opaque else cv2.COLOR_RGBA2BGRA)
    params = [cv2.IMWRITE_PNG_COMPRESSION, 1]
    if hasattr(cv2, "IMWRITE_PNG_FILTER"):  # OpenCV >= 4.11
        params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP]

    def write() -> None:
        ok, buf = cv2.imencode(".png", img, params)
        if not ok:  # pragma: no cover - OpenCV encodes any 8-bit image
            raise RuntimeError(f"{dest}: the picture could not be encoded as PNG")
        write_atomic(dest, lambda tmp: tmp.write_bytes(buf.tobytes()))

    behind = _BEHIND.get()
    if behind is None:
        write()
    else:
        pool, pending = behind
        pending.append(pool.submit(write))
    return dest


def _name(image_result: ImageResult) -> str:
    return Path(image_result.path).name if image_result.path else "<array>"


fmt_px = caption  # a length for a caption (calharp.numbers)


def rms_norm(lines: Sequence[LineResult] | Sequence[float]) -> Normalize:
    """The colour scale of the line RMS: 0 to the largest RMS of `lines` (or of the values)."""
    from matplotlib.colors import Normalize

    vals = [float(ln.rms_px if isinstance(ln, LineResult) else ln) for ln in lines]
    vals = [v for v in vals if np.isfinite(v)]
    vmax = max(vals) if vals else 1.0
    return Normalize(vmin=0.0, vmax=vmax if vmax > 0 else 1e-3)


def norm_limits(norm: Normalize) -> tuple[float, float]:
    """(vmin, vmax) of a colour scale whose limits are set (`rms_norm`, `draw_field`)."""
    if norm.vmin is None or norm.vmax is None:
        raise ValueError("the colour scale has no limits")
    return float(norm.vmin), float(norm.vmax)


def colormap(name: str = CMAP) -> Colormap:
    """A matplotlib colour map by name (the line-RMS map by default)."""
    import matplotlib

    return matplotlib.colormaps[name]


def line_label(ln: LineResult) -> str:
    """``id`` of an unpaired line, ``id·s<string>`` of a string's edge."""
    return f"{ln.id}" if ln.string is None else f"{ln.id}\u00b7s{ln.string}"


def break_gaps(xy: np.ndarray, factor: float = 6.0) -> np.ndarray:
    """Insert NaN rows where consecutive points are much further apart than usual."""
    if len(xy) < 3:
        return xy
    step = np.hypot(*np.diff(xy, axis=0).T)
    med = float(np.median(step))
    cut = np.flatnonzero(step > max(factor * med, 3.0))
    if cut.size == 0:
        return xy
    return np.insert(xy, cut + 1, np.nan, axis=0)


def label_anchor(xy: np.ndarray, polarity: int, width: float, height: float,
                 px: float = 1.0) -> np.ndarray:
    """Where the label of a line goes: a little beyond one of its ends, inside the frame.

    The end of larger y (x for near-horizontal lines) for polarity -1, the other end for +1, so
    the two edges of a string do not overprint. `px` is the size of one output pixel in photo
    pixels (the label is pushed about 14 output pixels beyond the end).
    """
    ok = xy[np.all(np.isfinite(xy), axis=1)]
    fit_axis = 1 if np.ptp(ok[:, 1]) >= np.ptp(ok[:, 0]) else 0
    order = np.argsort(ok[:, fit_axis])
    k = min(len(ok), 40)
    end = ok[order[-1]] if polarity < 0 else ok[order[0]]
    inner = ok[order[-k]] if polarity < 0 else ok[order[k - 1]]
    d = end - inner
    d = d / (np.hypot(*d) or 1.0)
    pos = end + d * 14.0 * px
    pos[0] = np.clip(pos[0], 18.0 * px, width - 18.0 * px)
    pos[1] = np.clip(pos[1], 10.0 * px, height - 10.0 * px)
    return pos


def hex_colour(rgba: Sequence[float]) -> str:
    """``#rrggbb`` of a matplotlib RGBA tuple."""
    r, g, b = (min(255, max(0, round(255 * float(c)))) for c in rgba[:3])
    return f"#{r:02x}{g:02x}{b:02x}"


def _frame_size(image_result: ImageResult, gray: np.ndarray | Backdrop | None
                ) -> tuple[int, int]:
    if image_result.width and image_result.height:
        return int(image_result.width), int(image_result.height)
    if isinstance(gray, Backdrop):
        gray = gray.levels
    if gray is not None:
        return int(gray.shape[1]), int(gray.shape[0])
    pts = [ln.raw_points for ln in image_result.lines if len(ln.raw_points)]
    pts += [ln.points for ln in image_result.lines if len(ln.points)]
    if pts:
        hi = np.nanmax(np.vstack(pts), axis=0)
        return max(int(np.ceil(hi[0] + 1)), 16), max(int(np.ceil(hi[1] + 1)), 16)
    return 640, 480


def display_scale(width: int, height: int, max_size: int, min_size: int) -> float:
    long_side = max(width, height)
    if long_side > max_size:
        return max_size / long_side
    if long_side < min_size:
        return min_size / long_side
    return 1.0


def lines_png_size(
    width: int, height: int, *, max_size: int = 2000, min_size: int = 640
) -> tuple[int, int]:
    """Size (width, height) in pixels of the PNG :func:`plot_lines` writes for a W x H photo.

    The photo is shown ``round(W s) x round(H s)`` pixels, ``s`` bringing its long side down to
    `max_size` (or up to `min_size` for small photos), with fixed margins for the title and the
    colour bar.
    """
    s = display_scale(width, height, max_size, min_size)
    dw, dh = max(1, round(width * s)), max(1, round(height * s))
    return dw + _ML + _MR, dh + _MT + _MB


def shown_plane(path: str | os.PathLike, width: int, height: int, *, max_size: int = 2000,
                min_size: int = 640, channel: str | None = None,
                max_pixels: int | None = None) -> np.ndarray:
    """The photo's gray plane for :func:`plot_lines`, read no larger than it is shown.

    A JPEG shown at half its size or less is decoded reduced by 2, 4 or 8 (libjpeg's scaled
    decoding: a 10 Mpx photo in a tenth of the time of its full decoding and luminance); its
    plane is then the JPEG's own luma (or the channel asked for), which only the dimmed
    background shows. Other photos are read whole (:func:`calharp.io.read_image`).

    Parameters
    ----------
    path : path-like
        A photo already measured (width x height).
    width, height : int
        Its frame in pixels.
    max_size, min_size : int
        As :func:`plot_lines`.
    channel : {None, 'luminance', 'r', 'g', 'b'}, optional
    max_pixels : int, optional
        As :func:`calharp.io.read_image`.

    Returns
    -------
    ndarray of shape (M, N)
        A plane of the frame, possibly reduced.
    """
    from .io import DEFAULT_MAX_PIXELS, read_image

    p = Path(path)
    shown = max(width, height) * display_scale(width, height, max_size, min_size)
    k = 1
    while k < 8 and max(width, height) / (2 * k) >= shown:
        k *= 2
    if k > 1 and p.suffix.lower() in (".jpg", ".jpeg"):
        import cv2

        colour = channel in ("r", "g", "b")
        flag = {(2, False): cv2.IMREAD_REDUCED_GRAYSCALE_2,
                (4, False): cv2.IMREAD_REDUCED_GRAYSCALE_4,
                (8, False): cv2.IMREAD_REDUCED_GRAYSCALE_8,
                (2, True): cv2.IMREAD_REDUCED_COLOR_2, (4, True): cv2.IMREAD_REDUCED_COLOR_4,
                (8, True): cv2.IMREAD_REDUCED_COLOR_8}[(k, colour)]
        try:
            buf = np.frombuffer(p.read_bytes(), dtype=np.uint8)
            arr = cv2.imdecode(buf, flag | cv2.IMREAD_IGNORE_ORIENTATION)
        except (OSError, cv2.error):
            arr = None
        if arr is not None and arr.size:
            plane = np.asarray(arr)
            return (plane[..., "bgr".index(channel)] if channel in ("r", "g", "b")
                    and plane.ndim == 3 else plane)
    return read_image(p, channel=channel,
                      max_pixels=DEFAULT_MAX_PIXELS if max_pixels is None else max_pixels).gray


def dimmed(gray: np.ndarray, dw: int, dh: int) -> np.ndarray:
    """The photo as a light, low-contrast float image of dh x dw pixels in [0, 1]."""
    import cv2

    g = np.asarray(gray)
    if g.ndim == 3:
        g = g[..., :3].mean(axis=2)
    g = np.ascontiguousarray(g, dtype=np.float32)
    if g.shape != (dh, dw):
        interp = cv2.INTER_AREA if dw < g.shape[1] else cv2.INTER_LINEAR
        g = cv2.resize(g, (dw, dh), interpolation=interp)
    fin = g[np.isfinite(g)]
    if fin.size == 0:
        return np.full((dh, dw), 0.8, dtype=np.float32)
    return _stretch(g, *_levels(fin))


def _levels(values: np.ndarray) -> tuple[float, float]:
    """The 0.5 and 99.5 percentiles of (a sample of about 200000 of) finite `values`."""
    sample = np.asarray(values[:: max(1, values.size // 200_000)], dtype=np.float32)
    lo, hi = np.percentile(sample, [0.5, 99.5])
    return lo, hi


def _stretch(g: np.ndarray, lo: float, hi: float) -> np.ndarray:
    v = np.clip((g - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
    return np.nan_to_num(0.5 + 0.42 * v, nan=0.8).astype(np.float32)


def _levels8(gray01: np.ndarray) -> np.ndarray:
    return np.clip(np.round(np.asarray(gray01, dtype=np.float32) * 255.0), 0, 255).astype(
        np.uint8)


def dimmed8(gray: np.ndarray, dw: int, dh: int) -> np.ndarray:
    """:func:`dimmed` as 8-bit levels (``round(255 v)``). An 8-bit plane already dh x dw (a
    JPEG decoded reduced to its picture's size) goes through a table of its 256 levels: the
    same levels, a tenth of the time."""
    import cv2

    g = np.asarray(gray)
    if g.dtype != np.uint8 or g.shape != (dh, dw):
        return _levels8(dimmed(g, dw, dh))
    flat = g.reshape(-1)
    table = _levels8(_stretch(np.arange(256, dtype=np.float32), *_levels(flat)))
    return cv2.LUT(g, table)


@dataclass(frozen=True)
class Backdrop:
    """The photo as :func:`plot_lines` draws it under the lines: :func:`dimmed8` of its plane
    at the picture's size (``levels``, uint8, dh x dw), made once where the photo was decoded
    (:func:`keep_backdrop`), so that the photo is not read again to be drawn. A few MB at the
    most (2000 px on the long side), not the photo."""

    levels: np.ndarray


def backdrop(gray: np.ndarray, width: int, height: int, *, max_size: int = 2000,
             min_size: int = 640) -> Backdrop:
    """The :class:`Backdrop` of a photo's plane (`gray`, a plane of its W x H frame) for
    :func:`plot_lines` with the same `max_size` and `min_size`."""
    s = display_scale(width, height, max_size, min_size)
    return Backdrop(dimmed8(gray, max(1, round(width * s)), max(1, round(height * s))))


def keep_backdrop(img: Any, result: ImageResult) -> Backdrop:
    """The per-photo hook of :func:`calharp.batch.measure` (``keep=``) for ``measure --plot``:
    the photo's :class:`Backdrop`, made from the decoded photo where it was measured (a worker
    process, a Dask worker), so that each photo is decoded once."""
    return backdrop(img.gray, img.width, img.height)


class _Pixels:
    """An 8-bit gray image drawn unresampled with its bottom-left corner at output pixel
    (x0, y0), below everything else (built on first use: matplotlib is imported lazily)."""

    def __new__(cls, gray8: np.ndarray, x0: int, y0: int) -> Any:
        import cv2
        from matplotlib.artist import Artist

        class Pixels(Artist):
            zorder = -1

            def __init__(self) -> None:
                super().__init__()
                # Agg's first row is the bottom one
                g = np.ascontiguousarray(np.asarray(gray8, dtype=np.uint8)[::-1])
                self.rgba, self.x0, self.y0 = cv2.cvtColor(g, cv2.COLOR_GRAY2RGBA), x0, y0

            def draw(self, renderer: Any) -> None:
                gc = renderer.new_gc()
                renderer.draw_image(gc, self.x0, self.y0, self.rgba)
                gc.restore()

        return Pixels()


class _Texts:
    """Small texts (a residual page's titles and tick labels, the lines' boxed labels) drawn
    by Pillow's FreeType in matplotlib's own font (DejaVu Sans, its basic layout) and blitted:
    0.4 ms a text where a matplotlib Text takes 2-3 ms (its shaping and glyph-by-glyph
    rendering), 0.15 s on a page of 22 panels. :meth:`add` takes matplotlib's alignments at
    output pixel (x, y)."""

    _H = {"left": "l", "center": "m", "right": "r"}
    _V = {"top": "a", "bottom": "d", "center": "m", "center_baseline": "m", "baseline": "s"}

    def __init__(self) -> None:
        self.items: list[tuple[str, float, float, float, str, bool, float, float | None,
                               int | None]] = []
        self.boxed: list[tuple[str, float, float, float, tuple[float, ...], float, float,
                               float]] = []

    def add(self, s: str, x: float, y: float, *, size: float, ha: str = "left",
            va: str = "baseline", bold: bool = False, grey: float = 0.0,
            wrap_px: float | None = None, max_rows: int | None = None) -> None:
        """A text at output pixel (x, y) (from the bottom) in `size` points, bold or not, in
        `grey` (0 black, 1 white); broken at spaces into lines of at most `wrap_px` pixels
        (matplotlib's ``wrap=True`` at the figure's edge), 1.2 sizes apart, at most `max_rows`
        of them (the last one then cut at a word and ended by an ellipsis)."""
        self.items.append((s, x, y, size, self._H[ha] + self._V[va], bold, grey, wrap_px,
                           max_rows))

    @property
    def texts(self) -> list[str]:
        """Every text, as given."""
        return [b[0] for b in self.boxed] + [i[0] for i in self.items]

    def add_boxed(self, s: str, x: float, y: float, *, size: float, edge: Sequence[float],
                  pad: float = 0.18, lw: float = 1.2, alpha: float = 0.85) -> None:
        """A label centred at (x, y) in a rounded white box edged with `edge` (RGB(A) in
        0..1): matplotlib's ``bbox=dict(boxstyle="round,pad=...", fc="white", ec=edge,
        lw=lw, alpha=alpha)`` around a Text of `size` points."""
        self.boxed.append((s, x, y, size, tuple(edge[:3]), pad, lw, alpha))

    def artist(self) -> Any:
        import cv2
        from matplotlib.artist import Artist
        from matplotlib.font_manager import FontProperties, findfont
        from PIL import Image, ImageDraw, ImageFont

        items, boxed = self.items, self.boxed
        paths: dict[bool, str] = {}
        fonts: dict[tuple[float, bool], Any] = {}

        def font_of(px: float, bold: bool = False) -> Any:
            if (px, bold) not in fonts:
                if bold not in paths:
                    paths[bold] = findfont(FontProperties(weight="bold" if bold else "normal"))
                fonts[px, bold] = ImageFont.truetype(paths[bold], size=px,
                                                     layout_engine=ImageFont.Layout.BASIC)
            return fonts[px, bold]

        def wrapped(s: str, font: Any, width: float | None, max_rows: int | None = None
                    ) -> list[str]:
            if width is None or font.getlength(s) <= width:
                return [s]
            rows: list[str] = []
            for word in s.split(" "):
                if rows and font.getlength(rows[-1] + " " + word) <= width:
                    rows[-1] += " " + word
                else:
                    rows.append(word)
            if max_rows is not None and len(rows) > max_rows:
                rows = rows[:max_rows]
                last = rows[-1]
                while " " in last and font.getlength(last + " \u2026") > width:
                    last = last.rsplit(" ", 1)[0]
                rows[-1] = last + " \u2026"
            return rows

        def boxed_label(s: str, size: float, edge: tuple[float, ...], pad: float, lw: float,
                        alpha: float) -> np.ndarray:
            k = 4  # drawn 4 times larger, then reduced: antialiased edges
            font = font_of(size * DPI / 72.0 * k)
            asc, desc = font.getmetrics()
            tw = font.getlength(s)
            p, e = pad * size * DPI / 72.0 * k, lw * DPI / 72.0 * k
            bw, bh = tw + 2 * p + e, asc + desc + 2 * p + e
            W, H = int(np.ceil(bw / k)) * k + k, int(np.ceil(bh / k)) * k + k
            im = Image.new("RGBA", (W, H), (255, 255, 255, 0))
            draw = ImageDraw.Draw(im)
            x0, y0 = (W - bw) / 2, (H - bh) / 2
            a8 = round(255 * alpha)
            draw.rounded_rectangle((x0, y0, x0 + bw, y0 + bh), radius=p + e / 2,
                                   fill=(255, 255, 255, a8),
                                   outline=tuple(round(255 * c) for c in edge) + (a8,),
                                   width=max(1, round(e)))
            draw.text((W / 2, H / 2), s, font=font, fill=(0, 0, 0, 255), anchor="mm")
            rgba = np.asarray(im).astype(np.float32)
            rgba[..., :3] *= rgba[..., 3:] / 255.0  # reduced premultiplied, then back
            small = cv2.resize(rgba, (W // k, H // k), interpolation=cv2.INTER_AREA)
            a = small[..., 3:]
            small[..., :3] = np.where(a > 0, small[..., :3] * 255.0 / np.maximum(a, 1e-6), 0)
            return np.clip(np.round(small), 0, 255).astype(np.uint8)[::-1]

        texts = self

        class Texts(Artist):
            zorder = 5

            @property
            def calharp_texts(self) -> list[str]:
                """Every text, as given (those added after the artist too)."""
                return texts.texts

            def draw(self, renderer: Any) -> None:
                gc = renderer.new_gc()
                for s, x, y, size, edge, pad, lw, alpha in boxed:
                    rgba = boxed_label(s, size, edge, pad, lw, alpha)
                    h, w = rgba.shape[:2]
                    renderer.draw_image(gc, round(x - w / 2), round(y - h / 2), rgba)
                for text, x, y0, size, anchor, bold, grey, wrap_px, max_rows in items:
                    px = size * DPI / 72.0
                    font = font_of(px, bold)
                    for j, s in enumerate(wrapped(text, font, wrap_px, max_rows)):
                        y = y0 - 1.2 * px * j
                        left, top, right, bottom = font.getbbox(s, anchor=anchor)
                        if right <= left or bottom <= top:
                            continue
                        im = Image.new("L", (right - left, bottom - top))
                        ImageDraw.Draw(im).text((-left, -top), s, font=font, fill=255,
                                                anchor=anchor)
                        ink = np.asarray(im)[::-1]
                        rgba = np.zeros(ink.shape + (4,), dtype=np.uint8)
                        rgba[..., :3] = round(255 * grey)
                        rgba[..., 3] = ink
                        renderer.draw_image(gc, round(x) + left, round(y) - bottom, rgba)
                gc.restore()

        return Texts()


# -- the lines over the photo -------------------------------------------------------------------
def plot_lines(
    image_result: ImageResult,
    gray_image: np.ndarray | Backdrop | None,
    path: str | os.PathLike,
    *,
    max_size: int = 2000,
    min_size: int = 640,
    corrected_by: str | None = None,
) -> Path:
    """Draw every detected line over the (dimmed) photo, coloured by its RMS straightness.

    Each line's raw edge points are drawn as a polyline (broken at gaps in the chain) coloured by
    the line's ``rms_px`` with a perceptual colour map, and labelled ``id·s<string>`` at one end
    (the two edges of a string at opposite ends). Lines paired with no other edge (``string`` is
    None) are dashed. The title gives the image name and the pooled figures.

    Parameters
    ----------
    image_result : ImageResult
        The measurement of the photo. Its points must be in photo pixels (a measurement made
        with a distortion ``model`` holds corrected points, which are drawn as they are).
    gray_image : ndarray of shape (M, N) or None
        The photo (any dtype; the gray plane of :func:`calharp.io.read_image`). It may be a
        reduced plane of the frame (a RAW green plane): it is stretched over the frame of
        ``image_result.width x image_result.height``. A :class:`Backdrop` (made with the same
        `max_size` and `min_size`) is drawn as it is. None draws on a plain background.
    path : str or path-like
        The file to write (PNG; the format follows the extension).
    max_size : int
        Photos with a long side above this are shown downscaled to it.
    min_size : int
        Photos with a long side below this are shown enlarged to it, for legible labels.
    corrected_by : str, optional
        The model the figures were measured through (its name): the title says that the
        lines' RMS is that of the lines corrected by it.

    Returns
    -------
    Path
        The file written; its pixel size is :func:`lines_png_size` of the frame.
    """
    from matplotlib.cm import ScalarMappable
    from matplotlib.patheffects import withStroke

    width, height = _frame_size(image_result, gray_image)
    s = display_scale(width, height, max_size, min_size)
    dw, dh = max(1, round(width * s)), max(1, round(height * s))
    fw, fh = lines_png_size(width, height, max_size=max_size, min_size=min_size)
    fig = new_figure(fw, fh)
    ax = fig.add_axes((_ML / fw, _MB / fh, dw / fw, dh / fh))
    extent = (-0.5, width - 0.5, height - 0.5, -0.5)
    if isinstance(gray_image, Backdrop):
        bg = gray_image.levels
        if bg.shape != (dh, dw):  # made for another size: resized
            import cv2

            bg = cv2.resize(bg, (dw, dh), interpolation=cv2.INTER_AREA
                            if dw < bg.shape[1] else cv2.INTER_LINEAR)
    elif gray_image is not None:
        bg = dimmed8(gray_image, dw, dh)
    else:
        bg = np.full((dh, dw), 217, dtype=np.uint8)  # 0.85
    # the photo's pixels are the axes' pixels: blitted as they are (imshow would resample and
    # colour-map them, 0.3 s at 2000 px)
    fig.add_artist(_Pixels(bg, _ML, _MB))
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_axis_off()

    lines = image_result.lines
    norm = rms_norm(lines)
    cmap = colormap()
    # About 1.8 output pixels of colour inside a 0.6 px black outline each side: the two edges
    # of a thin string stay apart and the string shows between them.
    lw = LINE_PX * 72.0 / DPI
    outline = [withStroke(linewidth=lw + 2 * OUTLINE_PX * 72.0 / DPI, foreground="black")]
    fontsize = 8.5 if max(dw, dh) < 1000 else 10
    labels = _Texts()
    fig.add_artist(labels.artist())
    for ln in lines:
        xy = ln.raw_points if len(ln.raw_points) >= 2 else ln.points
        if len(xy) < 2:
            continue
        xy = break_gaps(np.asarray(xy, dtype=np.float64))
        color = cmap(norm(ln.rms_px))
        ax.plot(xy[:, 0], xy[:, 1], color=color, lw=lw,
                ls=(0, UNPAIRED_DASH) if ln.string is None else "-",
                path_effects=outline, solid_capstyle="butt", zorder=3)
        pos = ax.transData.transform(label_anchor(xy, ln.polarity, width, height, 1.0 / s))
        labels.add_boxed(line_label(ln), pos[0], pos[1], size=fontsize, edge=color)

    summ = image_result.summary
    title = _name(image_result) + (f": lines corrected by {corrected_by}, drawn where the photo "
                                   "shows them" if corrected_by else "")
    if image_result.error:
        sub = f"measurement failed: {image_result.error}"
    else:
        sub = (f"{summ.n_lines} lines, pooled RMS {fmt_px(summ.rms_px)}, "
               f"mean line RMS {fmt_px(summ.mean_line_rms_px)}, d_max {fmt_px(summ.d_max_px)}, "
               f"max {fmt_px(summ.max_px)}")
    # the titles by Pillow too (a matplotlib Text costs 10-20 ms, wrapped)
    labels.add(title, _ML, fh - 6, size=12, va="top", bold=True)
    if image_result.error:
        # no line to explain: the message takes the caption's row too (two rows at most,
        # above the photo)
        labels.add(sub, _ML, fh - 26, size=10, va="top", wrap_px=fw - 2 * _ML, max_rows=2)
    else:
        labels.add(sub, _ML, fh - 26, size=10, va="top", wrap_px=fw - _ML)
        labels.add(f"{width}x{height} px; labels id\u00b7s<string>; solid: edge of a paired "
                   "string, dashed: unpaired edge", _ML, fh - 44, size=8.5, va="top", grey=0.3)

    if lines:  # the scale of the lines' colours (none for a photo without lines)
        cax = fig.add_axes(((_ML + dw + 16) / fw, (_MB + 0.1 * dh) / fh, 16 / fw,
                            0.8 * dh / fh))
        cb = fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), cax=cax)
        cb.set_label("line RMS (px)")
    return _save(fig, path)


# -- residuals along each line ------------------------------------------------------------------
def line_profile(ln: LineResult) -> dict[str, Any] | None:
    """Positions and residuals of the raw and smoothed points to the line of the smoothed ones."""
    sm = np.asarray(ln.points, dtype=np.float64).reshape(-1, 2)
    raw = np.asarray(ln.raw_points, dtype=np.float64).reshape(-1, 2)
    base = sm if len(sm) >= 2 else raw
    if len(base) < 2:
        return None
    fit = tls_fit(base)
    out: dict[str, Any] = {"fit": fit}
    for key, pts in (("sm", sm), ("raw", raw)):
        d = pts - fit.centroid
        out[key + "_s"] = d @ fit.direction
        out[key + "_r"] = d @ fit.normal
    if len(ln.residuals_px) == len(sm) and len(sm) >= 2:
        out["sm_r"] = np.asarray(ln.residuals_px, dtype=np.float64)
    out["s0"] = float(np.min(np.concatenate([out["sm_s"], out["raw_s"]])))
    extent = [np.max(np.abs(out["sm_r"]))] if len(sm) else [0.0]
    if len(raw):
        extent.append(float(np.percentile(np.abs(out["raw_r"]), 99.5)))
    out["extent"] = float(max(extent))
    return out


def magnified(profile: dict[str, Any], k: float) -> tuple[np.ndarray, np.ndarray]:
    """A line's TLS segment (2 x 2) and its smoothed points with residuals magnified by `k`.

    `profile` is a :func:`line_profile`; the points are moved to ``k`` times their distance from
    the TLS line, along its normal (the bow of a line made visible).
    """
    fit, s, r = profile["fit"], profile["sm_s"], profile["sm_r"]
    ends = fit.centroid + np.outer([s.min(), s.max()], fit.direction)
    return ends, fit.centroid + np.outer(s, fit.direction) + np.outer(k * r, fit.normal)


def residual_page_paths(
    path: str | os.PathLike, n_lines: int, per_page: int = _PER_PAGE
) -> list[Path]:
    """The files :func:`plot_residuals` writes: `path`, then ``<stem>_2<suffix>``, ``_3``..."""
    p = Path(path)
    n_pages = max(1, math.ceil(n_lines / per_page))
    return [p] + [p.with_name(f"{p.stem}_{k}{p.suffix}") for k in range(2, n_pages + 1)]


def photo_plot_paths(photo: str | os.PathLike, out_dir: str | os.PathLike
                     ) -> tuple[Path, Path]:
    """The pictures :func:`plot_photo` writes of a photo: ``out_dir/<stem>_lines.png`` and
    ``out_dir/<stem>_residuals.png`` (the first page of the residuals,
    :func:`residual_page_paths`)."""
    stem = Path(photo).stem
    return Path(out_dir) / f"{stem}_lines.png", Path(out_dir) / f"{stem}_residuals.png"


def lines_as_seen(image_result: ImageResult, model: Any) -> ImageResult:
    """A photo's lines measured through a correction, drawn where they are seen: each line's
    raw points (corrected pixels) mapped back into the photo by ``model.distort``; the
    figures are those of the corrected lines. `model` is the model for the photo's frame
    (:func:`calharp.models.base.model_for_frame`)."""
    from dataclasses import replace

    return replace(image_result, lines=[replace(ln, raw_points=model.distort(ln.raw_points))
                                        for ln in image_result.lines])


def plot_photo(
    image_result: ImageResult,
    out_dir: str | os.PathLike,
    *,
    backdrop: Backdrop | np.ndarray | None = None,
    model: Any = None,
    model_name: str | None = None,
    scale_model: bool = False,
    channel: str | None = None,
    max_pixels: int | None = None,
) -> tuple[Path, Path]:
    """The pictures of one measured photo (``calharp measure --plot``): its lines over the
    photo (:func:`plot_lines`) and their residuals (:func:`plot_residuals`), at
    :func:`photo_plot_paths`.

    Parameters
    ----------
    image_result : ImageResult
        The photo's measurement (with the lines' raw points).
    out_dir : path-like
        Where the pictures go.
    backdrop : Backdrop or ndarray, optional
        The photo's plane (:func:`keep_backdrop`, kept where it was measured); by default
        the photo is read now, no larger than it is shown (:func:`shown_plane`, with
        `channel` and `max_pixels`).
    model : DistortionModel or a third-party calibration, optional
        The correction the photo was measured through: it is fitted to the photo's frame
        (:func:`calharp.models.base.model_for_frame`, `scale_model`) and the corrected lines
        are drawn where they are seen (:func:`lines_as_seen`).
    model_name : str, optional
        The model's file: named as its source in errors, its file name in the titles.

    Returns
    -------
    (Path, Path)
        The lines picture and the residuals' first page.

    Raises
    ------
    calharp.io.InputError
        The photo cannot be read, or the model is refused for its frame.
    ValueError
        `image_result` is not of a measured photo (no path or frame).
    """
    r = image_result
    if r.path is None or r.width is None or r.height is None:
        raise ValueError("plot_photo draws a measured photo: its path and frame are needed")
    w, h = r.width, r.height
    lines_png, residuals_png = photo_plot_paths(r.path, out_dir)
    gray = backdrop if backdrop is not None else shown_plane(
        r.path, w, h, channel=channel, max_pixels=max_pixels)
    shown, by = r, None
    if model is not None:
        from .models.base import model_for_frame

        m = model_for_frame(model, w, h, scale=scale_model, name=str(r.path),
                            source=f"the model {model_name}" if model_name else "the model")
        shown = lines_as_seen(r, m)
        by = Path(model_name).name if model_name else getattr(model, "type_name", "model")
    # the lines picture encoded and written while the residual page is drawn
    with writing_behind():
        plot_lines(shown, gray, lines_png, corrected_by=by)
        plot_residuals(r, residuals_png, corrected_by=by)
    return lines_png, residuals_png


def _grid(n: int) -> tuple[int, int]:
    ncols = max(1, min(8, math.ceil(math.sqrt(n * 1.5))))
    return ncols, max(1, math.ceil(n / ncols))


def _panel_boxes(n: int, ncols: int, rect: tuple[float, float, float, float], *,
                hspace: float = 0.55, wspace: float = 0.28) -> np.ndarray:
    """The boxes of `n` panels in a grid of `ncols` columns filling `rect`, row by row.

    `rect` is (left, bottom, right, top) in output pixels (y up, as matplotlib's display
    coordinates); the gaps are `wspace` and `hspace` times the panel width and height (the
    geometry of a matplotlib grid spec). Returns an (n, 4) array of (x0, y0, w, h).
    """
    nrows = max(1, math.ceil(n / ncols))
    left, bottom, right, top = rect
    w = (right - left) / (ncols + wspace * (ncols - 1))
    h = (top - bottom) / (nrows + hspace * (nrows - 1))
    j = np.arange(n)
    x0 = left + (j % ncols) * w * (1 + wspace)
    y0 = top - (j // ncols) * h * (1 + hspace) - h
    return np.column_stack([x0, y0, np.full(n, w), np.full(n, h)])


def _tick_text(values: np.ndarray, lo: float, hi: float) -> list[str]:
    """Tick labels as matplotlib's default formatter writes them."""
    from matplotlib.ticker import ScalarFormatter

    f = ScalarFormatter()
    f.create_dummy_axis()
    assert f.axis is not None  # the dummy axis
    f.axis.set_view_interval(lo, hi)
    return list(f.format_ticks(list(values)))


def _ticks(locator: Any, lo: float, hi: float) -> np.ndarray:
    t = np.asarray(locator.tick_values(lo, hi), dtype=np.float64)
    tol = 1e-10 * max(abs(hi - lo), 1e-300)
    return t[(t >= lo - tol) & (t <= hi + tol)]


def _nonsingular(lo: float, hi: float, expander: float = 0.05) -> tuple[float, float]:
    """A view interval of positive length around (lo, hi) (matplotlib's rule for a single
    value: widened by `expander` times its size, or by `expander` about 0)."""
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return -expander, expander
    if hi - lo <= max(abs(lo), abs(hi)) * 1e-15:
        if hi == 0 and lo == 0:
            return -expander, expander
        return lo - expander * abs(lo), hi + expander * abs(hi)
    return lo, hi


def _runs(xy: np.ndarray) -> list[np.ndarray]:
    """The runs of finite rows of `xy` with 2 points or more (a polyline broken at NaN)."""
    ok = np.all(np.isfinite(xy), axis=1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    return [xy[a:b] for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a >= 2]


def plot_residuals(
    image_result: ImageResult,
    path: str | os.PathLike,
    *,
    exaggerate: float | None = None,
    per_page: int = _PER_PAGE,
    corrected_by: str | None = None,
) -> list[Path]:
    """Residuals of each line along its length, one small panel per line (the seed's Fig. 7).

    In each panel x is the position along the line (px, from its first point) and y the signed
    distance (px) to the TLS line of the smoothed points: raw edge points in thin grey, smoothed
    points coloured by the line's RMS (the colour map of :func:`plot_lines`) with markers. The
    panel title gives the line id, string, RMS and peak-to-peak of the smoothed points. All panels
    share one y range unless the lines differ by more than a factor 5 in extent (then each panel
    has its own, and the page says so).

    The panels are drawn straight in the page's pixels (frames, ticks and traces as a few
    collections, the labels as texts), not as one matplotlib Axes per line: their ticks were
    most of the page's cost (0.9 s for 22 lines).

    Parameters
    ----------
    image_result : ImageResult
    path : str or path-like
        The first page (PNG). With more than `per_page` lines the next pages are
        ``<stem>_2<suffix>``, ``<stem>_3<suffix>``... (see :func:`residual_page_paths`); lines go
        in id order. With no line a single page says so.
    exaggerate : float, optional
        When given, page 1 also shows a map of the frame with every line drawn as its smoothed
        points, their residual magnified by this factor about the TLS line (the bow of the
        lines made visible); the grey segment is the TLS line.
    per_page : int
        Panels per page.
    corrected_by : str, optional
        The model the lines were corrected by (its name), for the title: the residuals are
        then those of the corrected lines.

    Returns
    -------
    list of Path
        The pages written.
    """
    if per_page < 1:
        raise ValueError(f"per_page should be >= 1, got {per_page}")
    if exaggerate is not None and not (np.isfinite(exaggerate) and exaggerate > 0):
        raise ValueError(f"exaggerate should be a positive number, got {exaggerate!r}")
    lines = sorted(image_result.lines, key=lambda ln: ln.id)
    pages = residual_page_paths(path, len(lines), per_page)
    name = _name(image_result)
    if not lines:
        fig = new_figure(640, 240)
        msg = (f"measurement failed: {image_result.error}" if image_result.error
               else "no line detected")
        fig.text(0.5, 0.6, f"{name}: residuals" + (f" of the lines corrected by {corrected_by}"
                                                    if corrected_by else ""),
                 ha="center", fontsize=12, weight="bold")
        fig.text(0.5, 0.4, msg, ha="center", fontsize=10, wrap=True)
        return [_save(fig, pages[0])]

    profiles = [line_profile(ln) for ln in lines]
    extents = np.array([p["extent"] for p in profiles if p is not None and p["extent"] > 0])
    common = None
    if extents.size and float(np.max(extents)) <= 5.0 * float(np.median(extents)):
        common = 1.08 * float(np.max(extents))
    norm = rms_norm(lines)
    cmap = colormap()
    summ = image_result.summary
    written = []
    for k, page in enumerate(pages):
        chunk = list(range(k * per_page, min(len(lines), (k + 1) * per_page)))
        ncols, nrows = _grid(len(chunk))
        pw, ph = 250, 150
        map_h = 0
        if exaggerate is not None and k == 0:
            fw0, fh0 = _frame_size(image_result, None)
            map_h = int(min(560, max(300, ncols * pw * 0.5 * fh0 / fw0)))
        head = 86
        fw, fh = ncols * pw + 80, nrows * ph + head + 50 + map_h
        fig = new_figure(fw, fh)
        boxes = _panel_boxes(len(chunk), ncols, (70, 50, fw - 10, fh - head - map_h))
        _draw_panels(fig, [lines[i] for i in chunk], [profiles[i] for i in chunk], boxes,
                     common, norm, cmap)
        fig.supxlabel("position along the line (px)", fontsize=9, y=8 / fh, va="bottom")
        fig.supylabel("residual (px)", fontsize=9, x=8 / fw, ha="left")
        first, last = chunk[0], chunk[-1]
        page_note = (f"page {k + 1}/{len(pages)}: lines {lines[first].id}-{lines[last].id} "
                     f"of {len(lines)}; " if len(pages) > 1 else "")
        yr = (f"common y range \u00b1{fmt_px(common)}" if common is not None
              else "y range per panel (lines differ a lot)")
        what = (f"residuals of the lines corrected by {corrected_by}, to each corrected line's "
                "TLS line" if corrected_by else "residuals to each line's TLS line")
        # the page's titles by Pillow (as the panels' own: calharp.plot._Texts)
        head_texts = _Texts()
        head_texts.add(f"{name}: {what}", 10, fh - 6, size=12, va="top", bold=True)
        head_texts.add(f"{summ.n_lines} lines, pooled RMS {fmt_px(summ.rms_px)}, d_max "
                       f"{fmt_px(summ.d_max_px)}; grey: raw edge points, colour (line RMS): "
                       "smoothed points", 10, fh - 26, size=9, va="top")
        head_texts.add(page_note + yr + "; title: id\u00b7s<string>, rms and peak-to-peak of "
                       "the smoothed points (px)", 10, fh - 44, size=8.5, va="top", grey=0.3)
        fig.add_artist(head_texts.artist())
        if map_h:
            _residual_map(fig, image_result, lines, profiles, float(exaggerate or 1.0), norm,
                          rect=(70 / fw, 1 - (head + map_h - 30) / fh, 1 - 80 / fw,
                                (map_h - 50) / fh))
        written.append(_save(fig, page))
    return written


def _draw_panels(fig: Figure, lines: Sequence[LineResult],
                 profiles: Sequence[dict[str, Any] | None], boxes: np.ndarray,
                 common: float | None, norm: Normalize, cmap: Colormap) -> None:
    """One residual panel per line in `boxes` (output pixels, see :func:`_panel_boxes`): a
    frame with ticks below and left, the zero line, the raw points in grey and the smoothed
    ones coloured by the line's RMS with markers; the title above. The frames, ticks and zero
    lines are one collection for the page, the raw points one per panel (clipped to it)."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator
    from matplotlib.transforms import Bbox, IdentityTransform

    pix = IdentityTransform()
    tick_len = 2.0 * DPI / 72.0  # the ticks: 2 pt outwards, labels 1.5 pt beyond, 7 pt text
    pad = tick_len + 1.5 * DPI / 72.0
    xloc = MaxNLocator(nbins=3, integer=True)
    yloc = MaxNLocator(nbins=4, symmetric=common is not None)
    ncols = int(np.sum(boxes[:, 1] == boxes[0, 1]))
    texts = _Texts()
    frames: list[np.ndarray] = []
    zeros: list[np.ndarray] = []
    ticks: list[np.ndarray] = []
    for j, (ln, prof) in enumerate(zip(lines, profiles, strict=True)):
        x0, y0, w, h = (float(v) for v in boxes[j])
        frames.append(np.array([[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h],
                                [x0, y0]]))
        texts.add(f"{line_label(ln)}  rms {fmt_px(ln.rms_px, '')}  p2p "
                  f"{fmt_px(ln.peak_to_peak_px, '')}", x0 + w / 2, y0 + 1.03 * h, size=7.5,
                  ha="center", va="bottom")
        if prof is None:
            texts.add("too few points", x0 + w / 2, y0 + h / 2, size=8, ha="center",
                      va="center")
            continue
        raw_xy = np.zeros((0, 2))
        if len(prof["raw_s"]):
            o = np.argsort(prof["raw_s"], kind="stable")
            raw_xy = break_gaps(np.column_stack([prof["raw_s"][o] - prof["s0"],
                                                 prof["raw_r"][o]]), factor=8.0)
        sm_xy = np.column_stack([prof["sm_s"] - prof["s0"], prof["sm_r"]])
        both = np.vstack([raw_xy, sm_xy])
        both = both[np.all(np.isfinite(both), axis=1)]
        if not len(both):
            continue
        xlo, xhi = float(both[:, 0].min()), float(both[:, 0].max())
        xlo, xhi = xlo - 0.01 * (xhi - xlo), xhi + 0.01 * (xhi - xlo)
        xlo, xhi = _nonsingular(xlo, xhi)
        if common is not None:
            ylo, yhi = -common, common
        else:  # the data and the zero line, 5% margins (matplotlib's autoscaling)
            ylo, yhi = min(float(both[:, 1].min()), 0.0), max(float(both[:, 1].max()), 0.0)
            ylo, yhi = ylo - 0.05 * (yhi - ylo), yhi + 0.05 * (yhi - ylo)
            ylo, yhi = _nonsingular(ylo, yhi)
        sx, sy = w / (xhi - xlo), h / (yhi - ylo)

        def to_pix(xy: np.ndarray, x0: float = x0, y0: float = y0, xlo: float = xlo,
                   ylo: float = ylo, sx: float = sx, sy: float = sy) -> np.ndarray:
            return np.column_stack([x0 + (xy[:, 0] - xlo) * sx, y0 + (xy[:, 1] - ylo) * sy])

        zy = y0 + (0.0 - ylo) * sy
        if y0 <= zy <= y0 + h:
            zeros.append(np.array([[x0, zy], [x0 + w, zy]]))
        xt = _ticks(xloc, xlo, xhi)
        for t, s in zip(xt, _tick_text(xt, xlo, xhi), strict=True):
            tx = x0 + (t - xlo) * sx
            ticks.append(np.array([[tx, y0], [tx, y0 - tick_len]]))
            texts.add(s, tx, y0 - pad, size=7, ha="center", va="top")
        yt = _ticks(yloc, ylo, yhi)
        labels = _tick_text(yt, ylo, yhi) if common is None or j % ncols == 0 else None
        for i, t in enumerate(yt):
            ty = y0 + (t - ylo) * sy
            ticks.append(np.array([[x0, ty], [x0 - tick_len, ty]]))
            if labels is not None:
                texts.add(labels[i], x0 - pad, ty, size=7, ha="right",
                          va="center_baseline")
        if len(raw_xy):
            raw = LineCollection(_runs(to_pix(raw_xy)), colors="0.55", linewidths=0.5,
                                 transform=pix, zorder=2)
            raw.set_clip_box(Bbox.from_bounds(x0, y0, w, h))
            fig.add_artist(raw)
        if len(sm_xy):
            # a Line2D: its markers are rasterised once and stamped (a collection of circles
            # is rasterised circle by circle, 50 times slower)
            q = to_pix(sm_xy)
            fig.add_artist(Line2D(q[:, 0], q[:, 1], color=cmap(norm(ln.rms_px)), lw=1.1,
                                  marker="o", ms=2.4, mec="black", mew=0.4, transform=pix,
                                  zorder=3))
    fig.add_artist(LineCollection(zeros, colors="0.6", linewidths=0.6, transform=pix,
                                  zorder=1))
    fig.add_artist(texts.artist())
    fig.add_artist(LineCollection(frames + ticks, colors="black", linewidths=0.8,
                                  transform=pix, zorder=2.5))


def _residual_map(fig: Figure, image_result: ImageResult, lines: Sequence[LineResult],
                  profiles: Sequence[dict[str, Any] | None], k: float, norm: Normalize,
                  rect: tuple[float, float, float, float]) -> None:
    width, height = _frame_size(image_result, None)
    ax = fig.add_axes(rect)
    cmap = colormap()
    for ln, prof in zip(lines, profiles, strict=True):
        if prof is None or not len(prof["sm_s"]):
            continue
        ends, q = magnified(prof, k)
        ax.plot(ends[:, 0], ends[:, 1], color="0.7", lw=0.6, zorder=1)
        ax.plot(q[:, 0], q[:, 1], color=cmap(norm(ln.rms_px)), lw=1.3, zorder=2)
    ax.set_xlim(-0.5, width - 0.5)
    ax.set_ylim(height - 0.5, -0.5)
    ax.set_aspect("equal", adjustable="box")
    ax.tick_params(labelsize=7)
    ax.set_title(f"smoothed points, residuals magnified \u00d7{k:g} about each TLS line (grey)",
                 fontsize=9)


# -- everything for one photo -------------------------------------------------------------------
def plot_image(
    image_result: ImageResult,
    gray_image: np.ndarray | None,
    out_dir: str | os.PathLike,
    stem: str,
    *,
    max_size: int = 2000,
    exaggerate: float | None = None,
) -> list[Path]:
    """Write ``{stem}_lines.png`` and ``{stem}_residuals.png`` (plus any further pages).

    Parameters
    ----------
    image_result : ImageResult
    gray_image : ndarray or None
        The photo, see :func:`plot_lines`.
    out_dir : str or path-like
        Created if missing.
    stem : str
        File name prefix.
    max_size : int
        See :func:`plot_lines`.
    exaggerate : float, optional
        See :func:`plot_residuals`.

    Returns
    -------
    list of Path
        The files written, the lines figure first.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [plot_lines(image_result, gray_image, out / f"{stem}_lines.png", max_size=max_size)]
    paths += plot_residuals(image_result, out / f"{stem}_residuals.png", exaggerate=exaggerate)
    return paths


# -- a distortion field -------------------------------------------------------------------------
def field_samples(
    model: Any, image_size: Sequence[int], *, step: float | None = None, n: int = 160
) -> dict[str, Any]:
    """The displacement ``undistort(p) - p`` of a model sampled for a field picture.

    Parameters
    ----------
    model : object with ``undistort(xy)``, or a callable mapping (N, 2) to (N, 2)
    image_size : (width, height)
    step : float, optional
        Arrow spacing in pixels (about 1/16 of the long side by default).
    n : int
        Magnitude samples along the long side.

    Returns
    -------
    dict
        ``x``, ``y`` (the magnitude grid's axes), ``mag`` (ndarray of shape (len(y), len(x)),
        px), ``arrows_at`` and ``arrows`` (ndarrays of shape (K, 2): arrow bases and
        displacements, px), ``gain`` (the arrows' magnification so the longest is about 0.9
        step), ``step``, ``max_px`` (largest finite magnitude, 0 when none).
    """
    undistort = model.undistort if hasattr(model, "undistort") else model
    width, height = int(image_size[0]), int(image_size[1])
    if width <= 0 or height <= 0:
        raise ValueError(f"image_size should be (width, height) > 0, got {image_size!r}")
    long_side = max(width, height)
    gx = np.linspace(-0.5, width - 0.5, max(2, round(n * width / long_side)))
    gy = np.linspace(-0.5, height - 0.5, max(2, round(n * height / long_side)))
    xx, yy = np.meshgrid(gx, gy)
    p = np.column_stack([xx.ravel(), yy.ravel()])
    dq = np.asarray(undistort(p), dtype=np.float64).reshape(-1, 2) - p
    mag = np.hypot(dq[:, 0], dq[:, 1]).reshape(xx.shape)
    step = float(step) if step else long_side / 16.0
    qx, qy = np.meshgrid(np.arange(step / 2, width, step), np.arange(step / 2, height, step))
    qp = np.column_stack([qx.ravel(), qy.ravel()])
    qd = np.asarray(undistort(qp), dtype=np.float64).reshape(-1, 2) - qp
    qn = np.hypot(qd[:, 0], qd[:, 1])
    qmax = float(np.nanmax(qn)) if len(qd) and np.isfinite(qn).any() else 0.0
    fin = mag[np.isfinite(mag)]
    return {"x": gx, "y": gy, "mag": mag, "arrows_at": qp, "arrows": qd,
            "gain": 0.9 * step / qmax if qmax > 0 else 1.0, "step": step,
            "max_px": float(fin.max()) if fin.size else 0.0}


def draw_field(ax: Any, samples: dict[str, Any], width: int, height: int, *,
               norm: Normalize | None = None, cmap: str = FIELD_CMAP, arrows: bool = True,
               contours: bool = True) -> Normalize:
    """Draw a sampled field (:func:`field_samples`) on an axes: magnitude, contours, arrows.

    Returns the normalisation of the magnitude (for a colour bar).
    """
    from matplotlib.colors import Normalize

    mag = samples["mag"]
    fin = mag[np.isfinite(mag)]
    if norm is None:
        vmax = float(fin.max()) if fin.size and fin.max() > 0 else 1.0
        norm = Normalize(0.0, vmax)
    ax.imshow(mag, cmap=cmap, norm=norm, extent=(-0.5, width - 0.5, height - 0.5, -0.5),
              interpolation="bilinear", aspect="auto")
    if contours and fin.size and np.ptp(fin) > 0:
        xx, yy = np.meshgrid(samples["x"], samples["y"])
        cs = ax.contour(xx, yy, mag, levels=8, colors="white", linewidths=0.5, alpha=0.6)
        ax.clabel(cs, fontsize=7, fmt=lambda v: f"{v:.3g}")
    if arrows:
        qp, qd, gain = samples["arrows_at"], samples["arrows"], samples["gain"]
        ax.quiver(qp[:, 0], qp[:, 1], qd[:, 0] * gain, qd[:, 1] * gain, angles="xy",
                  scale_units="xy", scale=1.0, color=ARROW_COLOUR, width=0.0025)
    ax.set_xlim(-0.5, width - 0.5)
    ax.set_ylim(height - 0.5, -0.5)
    return norm


def plot_field(
    model: Any,
    image_size: Sequence[int],
    path: str | os.PathLike,
    *,
    step: float | None = None,
    title: str | None = None,
    what: str = "undistort(p) - p",
    bar_label: str = "displacement (px)",
    note: str = "",
) -> Path:
    """Draw the displacement ``undistort(p) - p`` of a distortion model over the frame.

    The background is the displacement magnitude (px, with contours), the arrows its direction
    on a coarse grid, magnified so the longest is about one grid step (the factor is printed).

    Parameters
    ----------
    model : object with ``undistort(xy)``, or a callable mapping (N, 2) to (N, 2)
    image_size : (width, height)
    path : str or path-like
    step : float, optional
        Arrow spacing in pixels (about 1/16 of the long side by default).
    title : str, optional
        The name in the title (default: the model's type).
    what : str
        What the field is, after the name in the title.
    bar_label : str
        The colour bar's label.
    note : str
        Said first on the line under the title.

    Returns
    -------
    Path
    """
    from matplotlib.cm import ScalarMappable

    samples = field_samples(model, image_size, step=step)
    width, height = int(image_size[0]), int(image_size[1])
    disp_w = 900
    disp_h = round(disp_w * height / width)
    fw, fh = disp_w + 150, disp_h + 90
    fig = new_figure(fw, fh)
    ax = fig.add_axes((50 / fw, 40 / fh, disp_w / fw, disp_h / fh))
    norm = draw_field(ax, samples, width, height)
    ax.tick_params(labelsize=8)
    name = title or getattr(model, "type_name", "") or type(model).__name__
    fig.text(50 / fw, 1 - 8 / fh, f"{name}: {what} over {width}x{height} px",
             ha="left", va="top", fontsize=12, weight="bold")
    fig.text(50 / fw, 1 - 30 / fh, f"{note}max {fmt_px(norm_limits(norm)[1])}; arrows magnified "
             f"\u00d7{samples['gain']:.3g}", ha="left", va="top", fontsize=9)
    cax = fig.add_axes(((60 + disp_w) / fw, (40 + 0.1 * disp_h) / fh, 16 / fw,
                        0.8 * disp_h / fh))
    fig.colorbar(ScalarMappable(norm=norm, cmap=FIELD_CMAP), cax=cax).set_label(bar_label)
    return _save(fig, path)
