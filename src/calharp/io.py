"""Reading photos and writing outputs.

Photos are read as 2-D float32 arrays in intensity units 0..255 whatever their bit depth, so
16-bit data keeps its precision (float32 holds 24 bits) while thresholds keep one meaning. Colour
photos are reduced to luminance (Rec. 709 weights) unless a channel is chosen. RAW files (through
the optional ``rawpy``) are reduced to their Bayer green sites: the two greens of each 2x2 cell
are averaged into a half-resolution image, and the points measured on it are mapped back to
sensor pixels (``x_sensor = 2 x + 0.5``), so geometry never goes through a demosaicing algorithm.

Coordinates: (0, 0) is the centre of the top-left pixel, x to the right, y down.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "ImageData",
    "InputError",
    "read_image",
    "as_image_data",
    "write_atomic",
    "write_json_atomic",
    "DEFAULT_MAX_PIXELS",
    "expand_inputs",
]

#: Default largest photo accepted, in pixels (raise it with ``max_pixels`` / ``--max-pixels``).
DEFAULT_MAX_PIXELS = 120_000_000

RAW_EXTENSIONS = {".cr2", ".cr3", ".nef", ".arw", ".dng", ".orf", ".rw2", ".raf", ".pef", ".srw"}
_LUMA = np.array([0.2126, 0.7152, 0.0722])  # R, G, B


class InputError(ValueError):
    """A photo or a file given by the user cannot be used; the message says why and what to do."""


@dataclass(frozen=True)
class ImageData:
    """A photo reduced to one float32 plane, with the map back to the photo's pixel grid.

    Attributes
    ----------
    gray : ndarray of shape (M, N), float32
        Intensity in units 0..255 (16-bit data scaled by 255/65535, not rounded).
    width, height : int
        Size of the photo in its own pixels (for RAW, the sensor's visible area).
    bit_depth : int
        8, 16 (or 32 for float input).
    path : str or None
        Where it came from.
    scale, offset : float
        Points measured on ``gray`` map to photo pixels as ``scale * p + offset``
        (1 and 0 except for RAW green planes: 2 and 0.5).
    """

    gray: np.ndarray
    width: int
    height: int
    bit_depth: int = 8
    path: str | None = None
    scale: float = 1.0
    offset: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)


def _check_truncated(path: Path, data: bytes) -> None:
    ext = path.suffix.lower()
    if ext == ".png":
        if not data.startswith(b"\x89PNG\r\n\x1a\n"):
            raise InputError(f"{path}: not a PNG file (bad signature)")
        if data.rstrip(b"\x00")[-8:-4] != b"IEND":
            raise InputError(f"{path}: truncated PNG file (no IEND chunk); copy the photo again")
    elif ext in (".jpg", ".jpeg"):
        if not data.startswith(b"\xff\xd8"):
            raise InputError(f"{path}: not a JPEG file (bad signature)")
        if b"\xff\xd9" not in data[-1024:] and not _jpeg_decodes(data):
            raise InputError(f"{path}: truncated JPEG file (no end marker); copy the photo again")


def _jpeg_decodes(data: bytes) -> bool:
    """Whether a JPEG without an end marker near its end still decodes whole (trailing data)."""
    import io as _io

    from PIL import Image, ImageFile

    ImageFile.LOAD_TRUNCATED_IMAGES = False
    try:
        with Image.open(_io.BytesIO(data)) as im:
            im.load()
        return True
    except Exception:
        return False


def _read_pixels(path: Path, max_pixels: int) -> tuple[np.ndarray, int]:
    """Decode a photo with its own bit depth; return (array, bit_depth)."""
    import cv2

    # our own one-line errors replace OpenCV's decoder chatter on stderr
    try:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    except AttributeError:  # older OpenCV builds without the logging utilities
        pass

    ext = path.suffix.lower()
    if ext in (".tif", ".tiff"):
        import tifffile

        try:
            with tifffile.TiffFile(path) as tif:
                page = tif.pages[0]
                shape = page.shape
                if int(np.prod(shape[:2])) > max_pixels:
                    raise InputError(_too_big(path, shape[1], shape[0], max_pixels))
                arr = page.asarray()
        except InputError:
            raise
        except Exception as exc:  # tifffile raises many types on corrupt files
            raise InputError(f"{path}: cannot read TIFF ({exc}); is the file complete?") from None
        if arr.ndim == 3 and arr.shape[0] in (3, 4) and arr.shape[-1] not in (3, 4):
            arr = np.moveaxis(arr, 0, -1)
        if arr.ndim == 3:
            arr = arr[..., :3]
        return arr, _bit_depth(arr)
    data = path.read_bytes()
    _check_truncated(path, data)
    size = _header_size(path)
    if size is not None and size[0] * size[1] > max_pixels:
        raise InputError(_too_big(path, size[0], size[1], max_pixels))
    buf = np.frombuffer(data, dtype=np.uint8)
    arr = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED | cv2.IMREAD_IGNORE_ORIENTATION)
    if arr is None and ext in (".pgm", ".ppm", ".pnm", ".pbm"):
        raise InputError(f"{path}: truncated or corrupt PNM file; copy the photo again")
    if arr is None:
        raise InputError(
            f"{path}: not a readable image (PNG, JPEG, TIFF, PGM; RAW with calharp[raw])"
        )
    if arr.ndim == 3:
        if arr.shape[2] == 4:
            arr = arr[..., :3]
        arr = arr[..., ::-1]  # OpenCV decodes to BGR
    if arr.shape[0] * arr.shape[1] > max_pixels:
        raise InputError(_too_big(path, arr.shape[1], arr.shape[0], max_pixels))
    if ext in (".pgm", ".ppm", ".pnm"):
        _check_pnm_complete(path, data, arr)
    return arr, _bit_depth(arr)


def _check_pnm_complete(path: Path, data: bytes, arr: np.ndarray) -> None:
    header = data[:2]
    if header not in (b"P5", b"P6"):
        return
    nbytes = arr.size * arr.dtype.itemsize
    if len(data) < nbytes:
        raise InputError(f"{path}: truncated PNM file; copy the photo again")


def _header_size(path: Path) -> tuple[int, int] | None:
    try:
        from PIL import Image

        Image.MAX_IMAGE_PIXELS = None
        with Image.open(path) as im:
            return im.size
    except Exception:
        return None


def _too_big(path: Path, w: int, h: int, max_pixels: int) -> str:
    return (
        f"{path}: {w}x{h} = {w * h / 1e6:.1f} Mpx is above the limit of {max_pixels / 1e6:.0f} Mpx;"
        " raise it with --max-pixels if you have the memory (about 60 bytes per pixel)"
    )


def _bit_depth(arr: np.ndarray) -> int:
    if arr.dtype == np.uint8:
        return 8
    if arr.dtype == np.uint16:
        return 16
    if arr.dtype.kind == "f":
        return 32
    raise InputError(f"unsupported pixel type {arr.dtype}; use 8 or 16-bit images")


def _to_plane(arr: np.ndarray, channel: str | None, what: str) -> np.ndarray:
    if arr.ndim == 2:
        if channel not in (None, "gray", "luminance"):
            raise InputError(f"{what}: --channel {channel} asked for but the image is gray")
        plane = arr.astype(np.float32)
    elif arr.ndim == 3 and arr.shape[2] >= 3:
        rgb = arr[..., :3]
        if channel in (None, "luminance", "gray"):
            plane = np.tensordot(rgb.astype(np.float32), _LUMA.astype(np.float32), axes=([2], [0]))
        else:
            idx = {"r": 0, "g": 1, "b": 2}.get(channel)
            if idx is None:
                raise InputError(f"unknown channel {channel!r}; use r, g, b or luminance")
            plane = rgb[..., idx].astype(np.float32)
    else:
        raise InputError(
            f"{what}: unsupported image shape {arr.shape}; give a 2-D gray or RGB image"
        )
    if arr.dtype == np.uint16:
        plane *= np.float32(255.0 / 65535.0)
    elif arr.dtype.kind == "f":
        hi = float(np.nanmax(plane)) if plane.size else 0.0
        if 0 < hi <= 1.0 + 1e-6:
            plane *= np.float32(255.0)
    return np.ascontiguousarray(plane, dtype=np.float32)


def _read_raw(path: Path, max_pixels: int) -> ImageData:
    try:
        import rawpy
    except ImportError:
        raise InputError(
            f"{path}: RAW files need the optional rawpy: pip install 'calharp[raw]'"
        ) from None
    try:
        with rawpy.imread(str(path)) as raw:
            bayer = raw.raw_image_visible.astype(np.float32)
            colors = raw.raw_colors_visible
            desc = raw.color_desc.decode()
            black = np.asarray(raw.black_level_per_channel, dtype=np.float32)
            white = float(raw.white_level)
    except Exception as exc:
        raise InputError(f"{path}: cannot read RAW file ({exc})") from None
    h, w = bayer.shape
    if h * w > max_pixels:
        raise InputError(_too_big(path, w, h, max_pixels))
    h2, w2 = h // 2 * 2, w // 2 * 2
    bayer, colors = bayer[:h2, :w2], colors[:h2, :w2]
    green = np.array([c == "G" for c in desc])
    is_green = green[colors]
    cell = is_green.reshape(h2 // 2, 2, w2 // 2, 2)
    if not np.all(cell.sum(axis=(1, 3)) == 2):
        raise InputError(f"{path}: not a 2x2 Bayer mosaic with two greens; cannot use raw greens")
    # the two greens of a Bayer cell sit on a diagonal, so their mean sits at the cell centre
    vals = (bayer - black[colors]).reshape(h2 // 2, 2, w2 // 2, 2)
    plane = (vals * cell).sum(axis=(1, 3)) / 2.0
    plane *= np.float32(255.0 / max(white - float(black.max()), 1.0))
    return ImageData(
        gray=np.ascontiguousarray(plane, dtype=np.float32),
        width=w,
        height=h,
        bit_depth=16,
        path=str(path),
        scale=2.0,
        offset=0.5,
        meta={"raw": True, "bayer": desc},
    )


def read_image(
    path: str | os.PathLike, *, channel: str | None = None, max_pixels: int = DEFAULT_MAX_PIXELS
) -> ImageData:
    """Read a photo into one float32 plane in units 0..255.

    Parameters
    ----------
    path : str or path-like
        PNG, JPEG, TIFF or PGM/PPM (8 or 16 bit, gray or colour), or a camera RAW file
        (needs ``rawpy``).
    channel : {None, 'luminance', 'r', 'g', 'b'}, optional
        Colour channel to use; luminance (Rec. 709) by default.
    max_pixels : int, optional
        Largest accepted photo; bigger ones raise :class:`InputError` before being decoded.

    Returns
    -------
    ImageData

    Raises
    ------
    InputError
        Missing, unreadable, truncated or oversized file.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if p.is_dir():
        raise InputError(f"{p}: a folder with no photo in it (PNG, JPEG, TIFF, PGM or RAW)")
    if p.suffix.lower() in RAW_EXTENSIONS:
        return _read_raw(p, max_pixels)
    try:
        arr, depth = _read_pixels(p, max_pixels)
    except PermissionError:
        raise InputError(f"{p}: permission denied") from None
    plane = _to_plane(arr, channel, str(p))
    return ImageData(
        gray=plane,
        width=plane.shape[1],
        height=plane.shape[0],
        bit_depth=depth,
        path=str(p),
    )


def as_image_data(
    image: np.ndarray | str | os.PathLike | ImageData,
    *,
    channel: str | None = None,
    max_pixels: int = DEFAULT_MAX_PIXELS,
) -> ImageData:
    """Accept a path, an :class:`ImageData` or an array (gray or RGB, uint8/uint16/float)."""
    if isinstance(image, ImageData):
        return image
    if isinstance(image, (str, os.PathLike)):
        return read_image(image, channel=channel, max_pixels=max_pixels)
    arr = np.asarray(image)
    if arr.ndim not in (2, 3):
        raise InputError(f"image array should be 2-D (gray) or 3-D (RGB), got shape {arr.shape}")
    if arr.shape[0] * arr.shape[1] > max_pixels:
        raise InputError(_too_big(Path("<array>"), arr.shape[1], arr.shape[0], max_pixels))
    plane = _to_plane(arr, channel, "<array>")
    return ImageData(
        gray=plane, width=plane.shape[1], height=plane.shape[0], bit_depth=_bit_depth(arr)
    )


IMAGE_EXTENSIONS = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".pgm", ".ppm", ".pnm"}


def expand_inputs(paths: list[str]) -> list[str]:
    """Command-line inputs with every folder replaced by the photos in it (sorted by name).

    Files are kept as given, whatever their extension (a wrong one gets its own error); a
    folder contributes its PNG, JPEG, TIFF, PNM and RAW files, not recursively.
    """
    out: list[str] = []
    for p in paths:
        q = Path(p)
        if q.is_dir():
            found = sorted(str(f) for f in q.iterdir() if f.is_file()
                           and f.suffix.lower() in IMAGE_EXTENSIONS | RAW_EXTENSIONS
                           and not f.name.startswith("."))
            if not found:
                out.append(str(q))  # reported as "is a folder, not an image"
            out.extend(found)
        else:
            out.append(p)
    return out


def write_atomic(path: str | os.PathLike, writer: Callable[[Path], None]) -> None:
    """Write a file atomically: ``writer(tmp)`` fills a temporary file then it replaces ``path``.

    The temporary file lives in the destination folder (same file system), keeps the
    destination's extension (so image writers pick the right format), and is removed on failure.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.stem}.", suffix=dest.suffix, dir=dest.parent)
    os.close(fd)
    try:
        writer(Path(tmp))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600 files; give the usual permissions
        os.replace(tmp, dest)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _finite(obj: Any) -> Any:
    """JSON has no NaN or infinity: they become null."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.generic):
        return _finite(obj.item())
    return obj


def write_json_atomic(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically; NaN and infinities are written as null."""
    text = json.dumps(_finite(obj), indent=1, allow_nan=False)

    def _w(p: Path) -> None:
        p.write_text(text + "\n", encoding="utf-8")

    write_atomic(path, _w)
