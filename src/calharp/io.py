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

import contextlib
import contextvars
import errno
import os
import re
import shutil
import stat
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import field
from pathlib import Path
from typing import Any

import numpy as np

from ._record import record
from .errors import InputError, Name, OutputError, ParameterError

__all__ = [
    "ImageData",
    "InputError",
    "read_image",
    "read_pixels",
    "check_regular_file",
    "as_image_data",
    "OutputError",
    "protect_inputs",
    "protected_inputs",
    "write_atomic",
    "write_text_atomic",
    "write_json_atomic",
    "json_form",
    "write_image",
    "clean_stale_temps",
    "DEFAULT_MAX_PIXELS",
    "expand_inputs",
]

#: Default largest photo accepted, in pixels (raise it with ``max_pixels`` / ``--max-pixels``).
DEFAULT_MAX_PIXELS = 120_000_000

RAW_EXTENSIONS = {".cr2", ".cr3", ".nef", ".arw", ".dng", ".orf", ".rw2", ".raf", ".pef", ".srw"}
_LUMA = np.array([0.2126, 0.7152, 0.0722])  # R, G, B


@record(frozen=True)
class ImageData:
    """A photo reduced to one float32 plane, with the map back to the photo's pixel grid.

    Attributes
    ----------
    gray : ndarray of shape (M, N), float32
        Intensity in units 0..255, normalised by the data's range (see :func:`read_image`):
        16-bit data scaled by 255 / (2^b - 1) for the b bits its values use, not rounded.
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


_PNG_IEND = b"IEND\xaeB`\x82"  # the IEND chunk type and its (constant) CRC


def _check_truncated(path: Path, data: bytes) -> None:
    ext = path.suffix.lower()
    if ext == ".png":
        if not data.startswith(b"\x89PNG\r\n\x1a\n"):
            raise InputError(f"{path}: not a PNG file (bad signature)")
        if _PNG_IEND not in data:  # bytes after IEND (some tools append data) are fine
            raise InputError(f"{path}: truncated PNG file (no IEND chunk); copy the photo again")
    elif ext in (".jpg", ".jpeg"):
        if not data.startswith(b"\xff\xd8"):
            raise InputError(f"{path}: not a JPEG file (bad signature)")
        if b"\xff\xd9" not in data[-1024:] and not _jpeg_decodes(data):
            raise InputError(f"{path}: truncated JPEG file (no end marker); copy the photo again")


def _jpeg_decodes(data: bytes) -> bool:
    """Whether a JPEG without an end marker near its end still decodes whole (trailing data)."""
    import io as _io

    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with Image.open(_io.BytesIO(data)) as im:
                # Pillow pads a truncated stream only when LOAD_TRUNCATED_IMAGES is set; it is
                # not (calharp never sets it), so a truncated file raises here
                im.load()
        return True
    except Exception:
        return False


def _stderr_of(fn: Callable[[], Any]) -> tuple[Any, str]:
    """Run ``fn`` while capturing what C libraries print on file descriptor 2 (libjpeg's
    "Corrupt JPEG data" warnings are only printed there)."""
    try:
        fd2 = sys.__stderr__.fileno() if sys.__stderr__ is not None else 2
        saved = os.dup(fd2)
    except (OSError, ValueError, AttributeError):
        return fn(), ""
    with tempfile.TemporaryFile() as tf:
        os.dup2(tf.fileno(), fd2)
        try:
            out = fn()
        finally:
            os.dup2(saved, fd2)
            os.close(saved)
        tf.seek(0)
        return out, tf.read().decode("utf-8", "replace")


def _decode(path: Path, data: bytes) -> np.ndarray | None:
    import cv2

    buf = np.frombuffer(data, dtype=np.uint8)
    flags = cv2.IMREAD_UNCHANGED | cv2.IMREAD_IGNORE_ORIENTATION
    try:
        if path.suffix.lower() in (".jpg", ".jpeg") or data[:2] == b"\xff\xd8":
            arr, said = _stderr_of(lambda: cv2.imdecode(buf, flags))
            if "corrupt" in said.lower() or "premature" in said.lower():
                msg = " ".join(said.split())[:120]
                raise InputError(f"{path}: corrupt JPEG data (libjpeg: {msg}); its pixels "
                                 "cannot be trusted: copy the photo again")
            return arr
        return cv2.imdecode(buf, flags)
    except cv2.error as exc:
        what = str(exc).strip().splitlines()[-1][:160] if str(exc).strip() else "decoder error"
        raise InputError(f"{path}: the image decoder failed ({what}); is the file complete and "
                         "an image?") from None


def _check_photo_file(p: Path, folder_message: str) -> None:
    """Refuse, before any read, a photo path that is missing, a folder or not a regular file."""
    try:
        check_regular_file(p, "photo file", folder_message=folder_message)
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None


def check_regular_file(path: str | os.PathLike, what: str = "file", *,
                       folder_message: str | None = None) -> None:
    """Refuse, before any read, a path that is missing, a folder, or not a regular file.

    A device (``/dev/zero``) or a FIFO would be read until memory runs out, or block forever.

    Parameters
    ----------
    path : str or path-like
    what : str
        What the file should be, for the messages ("a photo file", "a model file").
    folder_message : str, optional
        What to say of a folder instead of "is a folder, not a <what>".

    Raises
    ------
    FileNotFoundError
        No such file (callers word it for their kind of file).
    InputError
        A folder, a device, a FIFO or a socket; one line naming the path.
    """
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{path}: {folder_message or f'is a folder, not a {what}'}")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{path}: not a regular file (a device, FIFO or socket); give a "
                         f"{what}")


def read_pixels(path: str | os.PathLike, max_pixels: int = DEFAULT_MAX_PIXELS
                ) -> tuple[np.ndarray, int]:
    """Decode a photo with its own bit depth and channels (RGB order), no normalisation.

    Parameters
    ----------
    path : path-like
    max_pixels : int
        Larger photos are refused before being decoded where the header tells their size.

    Returns
    -------
    array : ndarray of shape (H, W) or (H, W, 3)
    bit_depth : int

    Raises
    ------
    InputError
        Missing, not a regular file, unreadable, truncated, corrupt or oversized.
    """
    p = Path(path)
    _check_photo_file(p, "is a folder, not a photo")
    try:
        return _read_pixels(p, max_pixels)
    except PermissionError:
        raise InputError(f"{p}: permission denied") from None
    except MemoryError:
        raise ParameterError(f"{p}: not enough memory to decode it; lower ", Name("max_pixels"),
                             " or use a smaller photo") from None
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror or exc})") from None


def _read_pixels(path: Path, max_pixels: int) -> tuple[np.ndarray, int]:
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
                full = [pg for pg in tif.pages if not getattr(pg, "is_reduced", False)]
                if len(full) > 1:  # reduced-resolution previews (thumbnails) are fine
                    raise InputError(f"{path}: a TIFF of {len(full)} pages; calharp measures "
                                     "one photo per file: save each page as its own file")
                page = tif.pages[0]
                shape = page.shape
                if int(np.prod(shape[:2])) > max_pixels:
                    raise _too_big(path, shape[1], shape[0], max_pixels)
                arr = page.asarray()
        except InputError:
            raise
        except MemoryError:
            raise InputError(f"{path}: not enough memory to decode this TIFF") from None
        except Exception as exc:  # tifffile raises many types on corrupt files
            raise InputError(f"{path}: cannot read TIFF ({exc}); is the file complete?") from None
        if arr.ndim == 3 and arr.shape[0] in (3, 4) and arr.shape[-1] not in (3, 4):
            arr = np.moveaxis(arr, 0, -1)
        if arr.ndim == 3:
            arr = arr[..., :3]
        return arr, _bit_depth(arr, path)
    data = path.read_bytes()
    if not data:
        raise InputError(f"{path}: empty file (0 bytes); copy the photo again")
    _check_truncated(path, data)
    _check_single_frame(path, data)
    size = _header_size(path, data)
    if size is not None and size[0] * size[1] > max_pixels:
        raise _too_big(path, size[0], size[1], max_pixels)
    decoded = _decode(path, data)
    if decoded is None and ext in (".pgm", ".ppm", ".pnm", ".pbm"):
        raise InputError(f"{path}: truncated or corrupt PNM file; copy the photo again")
    if decoded is None:
        raise InputError(
            f"{path}: not a readable image (PNG, JPEG, TIFF, PGM/PPM, BMP, WebP; RAW with "
            "calharp[raw])"
        )
    arr = decoded
    if arr.ndim == 3:
        if arr.shape[2] == 4:
            arr = arr[..., :3]
        arr = arr[..., ::-1]  # OpenCV decodes to BGR
    if arr.shape[0] * arr.shape[1] > max_pixels:
        raise _too_big(path, arr.shape[1], arr.shape[0], max_pixels)
    if ext in (".pgm", ".ppm", ".pnm"):
        _check_pnm_complete(path, data, arr)
    return arr, _bit_depth(arr, path)


def _check_single_frame(path: Path, data: bytes) -> None:
    """Refuse animations (APNG, animated WebP): decoders silently return their first frame."""
    frames = None
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        i = 8  # walk the chunks up to the image data: acTL, if any, comes before it
        while i + 8 <= len(data):
            n, kind = int.from_bytes(data[i:i + 4], "big"), data[i + 4:i + 8]
            if kind == b"acTL" and i + 12 <= len(data):
                frames = int.from_bytes(data[i + 8:i + 12], "big")
                break
            if kind in (b"IDAT", b"IEND"):
                break
            i += 12 + n
    elif data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        riff = int.from_bytes(data[4:8], "little")
        if riff + 8 > len(data) or riff < 4:
            raise InputError(f"{path}: truncated or damaged WebP file (its RIFF size says "
                             f"{riff + 8} bytes, the file has {len(data)}); copy it again")
        if data[12:16] == b"VP8X" and len(data) > 20 and data[20] & 0x02:
            frames = 2 if b"ANMF" in data else 1
    if frames is not None and frames > 1:
        png = data[:1] == b"\x89"
        what = f"an APNG of {frames} frames" if png else "an animated WebP"
        raise InputError(f"{path}: {what}; calharp measures one photo: save the frame to "
                         "measure as its own file")


def _check_pnm_complete(path: Path, data: bytes, arr: np.ndarray) -> None:
    header = data[:2]
    if header not in (b"P5", b"P6"):
        return
    nbytes = arr.size * arr.dtype.itemsize
    if len(data) < nbytes:
        raise InputError(f"{path}: truncated PNM file; copy the photo again")


_HDR_SIZE = re.compile(rb"\n[-+]Y\s+(\d+)\s+[-+]X\s+(\d+)")


def _header_size(path: Path, data: bytes | None = None) -> tuple[int, int] | None:
    """(width, height) from the file's header without decoding it, or None when unknown.

    Pillow's own decompression-bomb limit is left as it is (no global change): above it the
    header is read by hand for PNG and Radiance HDR, else the size is checked after decoding.
    """
    if data is not None:
        if data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) >= 24:
            return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        if data.startswith((b"#?RADIANCE", b"#?RGBE")):
            m = _HDR_SIZE.search(data[:4096])
            return (int(m.group(2)), int(m.group(1))) if m else None
        if data.startswith(b"\xff\xd8"):
            size = _jpeg_size(data)
            if size is not None:
                return size
        if data[:1] == b"P" and data[1:2] in b"123456":
            size = _pnm_size(data)
            if size is not None:
                return size
    try:
        from PIL import Image

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # DecompressionBombWarning: we check the size
            with Image.open(path) as im:
                return im.size
    except Exception:
        return None


_PNM_FIELD = re.compile(rb"(?:\s|#[^\n\r]*[\n\r])*(\d+)")


def _pnm_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) of a PBM/PGM/PPM header (P1-P6: the magic, then the width and the
    height, separated by whitespace and '#' comments), read by hand (no Pillow import: 60 ms
    of a fresh process)."""
    pos, size = 2, []
    for _ in range(2):
        m = _PNM_FIELD.match(data, pos, min(len(data), pos + 4096))
        if m is None:
            return None
        size.append(int(m.group(1)))
        pos = m.end()
    return size[0], size[1]


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's first start-of-frame marker, or None if none is found.

    The markers are walked by their lengths (no scan of the compressed data, which comes
    after the frame header).
    """
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:          # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):   # markers without a length
            i += 2
            continue
        length = int.from_bytes(data[i + 2:i + 4], "big")
        # SOF0..SOF15 except DHT (C4), JPG (C8) and DAC (CC)
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if i + 9 > n:
                return None
            h = int.from_bytes(data[i + 5:i + 7], "big")
            w = int.from_bytes(data[i + 7:i + 9], "big")
            return (w, h) if w > 0 and h > 0 else None
        if marker == 0xDA or length < 2:   # start of scan before any frame: give up
            return None
        i += 2 + length
    return None


def _too_big(path: Path, w: int, h: int, max_pixels: int) -> ParameterError:
    return ParameterError(
        f"{path}: {w}x{h} = {w * h / 1e6:.1f} Mpx is above the limit of {max_pixels / 1e6:.0f} Mpx;"
        " raise it with ", Name("max_pixels"), " if you have the memory (about 60 bytes per pixel)",
        value=max_pixels)


def _bit_depth(arr: np.ndarray, what: object = "image") -> int:
    if arr.dtype == np.uint8:
        return 8
    if arr.dtype == np.uint16:
        return 16
    if arr.dtype.kind == "f":
        return 32
    if arr.dtype == np.bool_:
        return 1
    raise InputError(f"{what}: unsupported pixel type {arr.dtype}; use 8 or 16-bit images")


def _luminance(rgb: np.ndarray, work: type[np.floating[Any]]) -> np.ndarray:
    """Rec. 709 luminance ``(r w_r + g w_g) + b w_b`` in ``work`` precision, each product and
    sum rounded once.

    8- and 16-bit data go through one table of the products per channel and OpenCV's
    additions (a 10 Mpx photo in a third of the time of numpy's float copy and contraction,
    the same values); other data through numpy.
    """
    w = _LUMA.astype(work)
    if rgb.dtype in (np.uint8, np.uint16) and work is np.float32:
        import cv2

        levels = np.arange(256 if rgb.dtype == np.uint8 else 65536, dtype=np.float32)
        tables = [np.ascontiguousarray((levels * w[c])[:, None]) for c in range(3)]
        try:
            plane = cv2.LUT(rgb[..., 0], tables[0])
            cv2.add(plane, cv2.LUT(rgb[..., 1], tables[1]), dst=plane)
            cv2.add(plane, cv2.LUT(rgb[..., 2], tables[2]), dst=plane)
            return plane.reshape(rgb.shape[:2])
        except cv2.error:  # an OpenCV without 16-bit tables
            pass
    return np.tensordot(rgb.astype(work), w, axes=([2], [0]))


def _to_plane(arr: np.ndarray, channel: str | None, what: str) -> np.ndarray:
    """One float32 plane in units 0..255, normalised by the data's range.

    8-bit data is kept as it is. Integer data wider than 8 bits is scaled by its bit depth as
    the data shows it (the smallest ``2^b - 1``, b >= 8, holding the largest value): 10-, 12- and
    14-bit sensor data stored in 16-bit files gets the full 0..255 range. Float data in 0..1 is
    scaled by 255, in 0..255 kept when it spans at least a tenth of it (8-bit units), in any
    other range (0..65535, 0..4, offset by -1000) mapped linearly from its min..max. The
    arithmetic is done in float64 before the one rounding to float32, so relative precision is
    kept. Non-finite pixels are refused.
    """
    if arr.dtype == np.bool_:
        arr = arr.astype(np.uint8) * np.uint8(255)
    work: type[np.floating[Any]] = np.float64 if arr.dtype.kind == "f" else np.float32
    plane: np.ndarray
    if arr.ndim == 2:
        if channel not in (None, "gray", "luminance"):
            raise ParameterError(f"{what}: ", Name("channel"), f" {channel} asked for but the "
                                 "image is gray", value=channel)
        plane = arr.astype(work)
    elif arr.ndim == 3 and arr.shape[2] >= 3:
        rgb = arr[..., :3]
        if channel in (None, "luminance", "gray"):
            plane = _luminance(rgb, work)
        else:
            idx = {"r": 0, "g": 1, "b": 2}.get(channel)
            if idx is None:
                raise InputError(f"unknown channel {channel!r}; use r, g, b or luminance")
            plane = rgb[..., idx].astype(work)
    else:
        raise InputError(
            f"{what}: unsupported image shape {arr.shape}; give a 2-D gray or RGB image"
        )
    if plane.size == 0:
        return np.ascontiguousarray(plane, dtype=np.float32)
    if arr.dtype.kind == "f":
        bad = ~np.isfinite(plane)
        if bad.any():
            raise InputError(f"{what}: {int(bad.sum())} pixels are NaN or infinite; calharp needs "
                             "finite pixel values (fill or crop them first)")
        lo, hi = float(plane.min()), float(plane.max())
        if lo >= 0 and hi <= 1.0 + 1e-6:
            plane = plane * 255.0
        elif not (lo >= 0 and hi <= 255.0 and hi - lo >= 25.5) and hi > lo:
            plane = (plane - lo) * (255.0 / (hi - lo))
    elif arr.dtype.itemsize > 1 and arr.dtype.kind in "ui":
        hi = max(int(arr.max()), 1)
        bits = max(8, int(hi).bit_length())
        plane *= work(255.0 / (2**bits - 1))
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
        raise _too_big(path, w, h, max_pixels)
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
    _check_photo_file(p, "a folder with no photo in it (PNG, JPEG, TIFF, PGM or RAW)")
    if p.suffix.lower() in RAW_EXTENSIONS:
        return _read_raw(p, max_pixels)
    arr, depth = read_pixels(p, max_pixels)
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
        raise _too_big(Path("<array>"), arr.shape[1], arr.shape[0], max_pixels)
    plane = _to_plane(arr, channel, "<array>")
    return ImageData(
        gray=plane, width=plane.shape[1], height=plane.shape[0], bit_depth=_bit_depth(arr)
    )


IMAGE_EXTENSIONS = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".pgm", ".ppm", ".pnm", ".bmp",
                    ".webp"}


def natural_key(name: str | os.PathLike) -> tuple[tuple[int, int | str], ...]:
    """Sort key that orders numbers by value: ``harp2`` before ``harp10``, case ignored.

    >>> sorted(["harp10.png", "harp2.png", "Harp1.png"], key=natural_key)
    ['Harp1.png', 'harp2.png', 'harp10.png']
    """
    parts = re.split(r"(\d+)", str(name).casefold())
    return tuple((0, int(p)) if p.isdigit() else (1, p) for p in parts if p)


def expand_inputs(paths: list[str]) -> list[str]:
    """Command-line inputs with every folder replaced by the photos in it (in natural order of
    their names: ``harp2`` before ``harp10``).

    Files are kept as given, whatever their extension (a wrong one gets its own error); a
    folder contributes its PNG, JPEG, TIFF, PNM and RAW files, not recursively.
    """
    out: list[str] = []
    for p in paths:
        if not str(p).strip():  # Path("") is the current folder: never measure it unasked
            raise InputError("an empty path was given as a photo; give a photo file or folder")
        q = Path(p)
        if q.is_dir():
            found = sorted((str(f) for f in q.iterdir() if f.is_file()
                            and f.suffix.lower() in IMAGE_EXTENSIONS | RAW_EXTENSIONS
                            and not f.name.startswith(".")),
                           key=lambda f: (natural_key(Path(f).name), f))
            if not found:
                out.append(str(q))  # reported as "is a folder, not an image"
            out.extend(found)
        else:
            out.append(p)
    return out


#: Temporary files of the writer are named ``.calharp-tmp-<pid>-<random>-<name>``: recognisable,
#: so that those a killed run (SIGKILL) left behind can be cleaned (see :func:`clean_stale_temps`).
TEMP_PREFIX = ".calharp-tmp-"
#: Age after which a temporary file of ours in a destination folder is stale, seconds.
STALE_TEMP_S = 3600.0

_PROTECTED: contextvars.ContextVar[frozenset[str]] = contextvars.ContextVar(
    "calharp_protected_inputs", default=frozenset())


def _key(path: str | os.PathLike) -> str:
    return os.path.normcase(os.path.realpath(path))


def protect_inputs(paths: Iterable[str | os.PathLike]) -> None:
    """From now on, in the current context, the writer refuses to write to any of ``paths``.

    The command line runs each command in a context of its own; in a library use
    :func:`protected_inputs`, which undoes it on exit.
    """
    _PROTECTED.set(_PROTECTED.get() | {_key(p) for p in paths})


@contextlib.contextmanager
def protected_inputs(paths: Iterable[str | os.PathLike]) -> Iterator[None]:
    """Within this context the writer refuses to write to any of ``paths`` (links followed)."""
    token = _PROTECTED.set(_PROTECTED.get() | {_key(p) for p in paths})
    try:
        yield
    finally:
        _PROTECTED.reset(token)


def _umask() -> int:
    try:  # Linux: read it without changing it (os.umask is process-wide and racy)
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def clean_stale_temps(folder: str | os.PathLike[str], max_age_s: float = STALE_TEMP_S) -> int:
    """Remove this writer's temporary files older than ``max_age_s`` from ``folder``.

    A run killed by SIGKILL cannot clean up after itself; its temporary files carry
    :data:`TEMP_PREFIX` and are removed by the next write into the same folder once they are an
    hour old (younger ones may belong to a run in progress). Returns how many were removed.
    """
    n, now = 0, time.time()
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return 0
    for e in entries:
        if not e.name.startswith(TEMP_PREFIX):
            continue
        try:
            if e.is_file(follow_symlinks=False) and now - e.stat().st_mtime > max_age_s:
                os.unlink(e.path)
                n += 1
        except OSError:
            pass
    return n


def _os_error(dest: object, exc: OSError) -> OutputError:
    if exc.errno == errno.ENOSPC:
        return OutputError(f"{dest}: no space left on the device; free some space or write "
                           "the output elsewhere")
    if exc.errno == errno.EDQUOT:
        return OutputError(f"{dest}: disk quota exceeded; free some space or write elsewhere")
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return OutputError(f"{dest}: cannot write here ({exc.strerror}); choose another path")
    return OutputError(f"{dest}: cannot write ({exc.strerror or exc})")


def _stream_to(dest: str, tmp: Path) -> None:
    """Copy a finished temporary file into a non-regular destination (stdout, FIFO, device)."""
    if dest == "-":
        out = sys.stdout.buffer
        sys.stdout.flush()
        with open(tmp, "rb") as fh:
            shutil.copyfileobj(fh, out)
        out.flush()
        return
    with open(tmp, "rb") as fh, open(dest, "ab") as out:  # "ab": never truncate a device
        shutil.copyfileobj(fh, out)


def write_atomic(path: str | os.PathLike, writer: Callable[[Path], object]) -> None:
    """The one output writer: ``writer(tmp)`` fills a temporary file, which then replaces
    ``path`` atomically.

    - ``path`` may not be an input of the running command (see :func:`protected_inputs`) nor
      a folder: :class:`OutputError`.
    - A symbolic link is written through: the file it points to is replaced (atomically, in
      its own folder) and the link is kept.
    - ``-`` is standard output; a FIFO or a character device (``/dev/stdout``) is written to
      directly, without renaming anything over it.
    - The folder is created when missing; the file gets the permissions the umask gives a new
      file (those of the file it replaces when there is one).
    - The temporary file lives in the destination folder (same file system), keeps the
      destination's extension (so image writers pick the right format), is named
      ``.calharp-tmp-...`` and is removed on every exit path that runs Python code (errors,
      Ctrl-C, SIGTERM through the command line's handler); stale ones are cleaned.
    - ``OSError`` while writing (no space left, read-only...) becomes one-line
      :class:`OutputError`.
    """
    dest = str(path)
    if dest != "-" and _key(dest) in _PROTECTED.get():
        raise OutputError(f"{dest}: this output is one of the inputs; it would be overwritten: "
                          "choose another output path")
    special = dest == "-"
    target = Path(dest)
    if not special:
        try:
            st = os.stat(dest)  # links followed (/dev/stdout is a link to /proc/self/fd/1)
        except FileNotFoundError:
            st = None
        except OSError as exc:
            raise _os_error(dest, exc) from None
        if st is not None and stat.S_ISDIR(st.st_mode):
            raise OutputError(f"{dest}: is a folder; give a file name")
        special = st is not None and not stat.S_ISREG(st.st_mode)
        if not special:
            target = Path(os.path.realpath(dest))  # through links, to the file they point to
    folder = Path(tempfile.gettempdir()) if special else target.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if not special:
            clean_stale_temps(folder)
        fd, tmp_name = tempfile.mkstemp(prefix=f"{TEMP_PREFIX}{os.getpid()}-",
                                        suffix=f"-{target.name}" if target.suffix
                                        else f"-{target.name}.tmp", dir=folder)
    except OSError as exc:
        raise _os_error(dest, exc) from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        writer(tmp)
        if special:
            _stream_to(dest, tmp)
            return
        try:
            mode = stat.S_IMODE(os.stat(target).st_mode)
        except FileNotFoundError:
            mode = 0o666 & ~_umask()  # mkstemp makes 0600 files; give the usual permissions
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except OSError as exc:
        if isinstance(exc, BrokenPipeError):
            raise
        raise _os_error(dest, exc) from None
    finally:
        tmp.unlink(missing_ok=True)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) with :func:`write_atomic`."""
    write_atomic(path, lambda p: p.write_text(text, encoding="utf-8"))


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


def json_form(obj: Any) -> Any:
    """`obj` as a JSON file holds it and reads it back (:func:`write_json_atomic`): NaN and
    infinities as None, tuples as lists, numpy scalars as Python numbers."""
    import json  # (only where JSON is written: a measurement printing its table needs none)

    return json.loads(json.dumps(_finite(obj), allow_nan=False))


def require_schema(d: Any, schema: str, what: str) -> None:
    """Refuse a document that is not a dictionary of `schema` (its ``"schema"`` key):
    ValueError "not a `what` (schema `schema`)"."""
    if not isinstance(d, dict) or d.get("schema") != schema:
        raise ValueError(f"not a {what} (schema {schema})")


def write_json_atomic(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically; NaN and infinities are written as null."""
    import json

    write_text_atomic(path, json.dumps(_finite(obj), indent=1, allow_nan=False) + "\n")


def write_image(dest: str | os.PathLike, image: np.ndarray, *,
                exif_from: str | os.PathLike | None = None) -> None:
    """Write an image in the format of ``dest``'s extension, keeping its depth, with the one
    output writer. TIFF through tifffile (any dtype), JPEG through Pillow (8 bit, quality 95,
    no chroma subsampling; the EXIF of ``exif_from`` kept), others through OpenCV."""
    dest = Path(dest)
    ext = dest.suffix.lower()

    def writer(tmp: Path) -> None:
        if ext in (".tif", ".tiff"):
            import tifffile

            tifffile.imwrite(tmp, image)
        elif ext in (".jpg", ".jpeg"):
            from PIL import Image

            exif = None
            if exif_from is not None:
                try:
                    with Image.open(exif_from) as im:
                        exif = im.info.get("exif")
                except Exception:
                    exif = None
            arr = image if image.dtype == np.uint8 else np.clip(
                np.nan_to_num(image) / (257.0 if image.dtype == np.uint16 else 1.0), 0, 255
            ).astype(np.uint8)
            kw: dict[str, Any] = {"quality": 95, "subsampling": 0}
            if exif:
                kw["exif"] = exif
            Image.fromarray(arr).save(tmp, format="JPEG", **kw)
        else:
            import cv2

            arr = image[..., ::-1] if image.ndim == 3 else image
            try:  # encoded in memory, then written: a full disk is an OSError, not a format
                ok, buf = cv2.imencode(ext or ".png", np.ascontiguousarray(arr))
            except cv2.error:
                ok = False
            if not ok:
                raise OutputError(f"{dest}: cannot write this image format ({image.dtype}, "
                                  f"{ext or 'no extension'}); use .tif")
            with open(tmp, "wb") as fh:
                fh.write(buf.tobytes())

    write_atomic(dest, writer)
