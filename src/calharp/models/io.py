"""Reading and writing ``calharp.model/1`` files (see docs/model-format.md).

Plain JSON, parsed with `json` only; every required key is checked with a message that names the
file and the key.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from .base import SCHEMA, DistortionModel, require

__all__ = ["SCHEMA", "is_calharp_model", "load_any_model", "load_model", "model_from_dict",
           "provenance", "read_json", "require", "save_model"]

def _registry() -> dict[str, type[DistortionModel]]:
    from .composite import CompositeModel
    from .division import DivisionModel
    from .opencv import OpenCVModel
    from .poly import PolyModel
    from .radial import RadialModel

    return {m.type_name: m for m in (PolyModel, RadialModel, DivisionModel, OpenCVModel,
                                     CompositeModel)}


#: Bounds on what a model file may ask for: a calharp model has a few hundred numbers at most.
MAX_MODEL_BYTES = 16_000_000
MAX_NUMBERS = 20_000
MAX_DEGREE = 25
MAX_IMAGE_SIDE = 1_000_000


def _check_finite(obj: Any, where: str, *, _depth: int = 0) -> int:
    """Refuse non-finite numbers and nulls inside number lists; return how many numbers."""
    if _depth > 20:
        raise ValueError(f"'{where}' is nested too deeply for a model file")
    if isinstance(obj, bool):
        return 0
    if isinstance(obj, float) and not math.isfinite(obj):
        raise ValueError(f"non-finite number in '{where}'")
    if isinstance(obj, (int, float)):
        return 1
    n = 0
    if isinstance(obj, list):
        for i, v in enumerate(obj):
            if v is None:
                raise ValueError(f"null where a number is expected in '{where}[{i}]'")
            n += _check_finite(v, f"{where}[{i}]", _depth=_depth + 1)
    elif isinstance(obj, dict):
        for k, v in obj.items():
            n += _check_finite(v, f"{where}.{k}", _depth=_depth + 1)
    return n


def _check_sizes(params: dict[str, Any]) -> None:
    """Refuse parameter blocks that would make a model absurdly big (degree 100000...)."""
    n = _check_finite(params, "parameters")
    if n > MAX_NUMBERS:
        raise ValueError(f"{n} numbers in 'parameters'; a calharp model has far fewer")
    stack = [("parameters", params)]
    while stack:
        where, d = stack.pop()
        if not isinstance(d, dict):
            continue
        for k, v in d.items():
            if k.endswith("degree"):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or v != int(v) \
                        or not 0 <= v <= MAX_DEGREE:
                    raise ValueError(f"'{where}.{k}' should be a whole number 0..{MAX_DEGREE}, "
                                     f"got {v!r}")
            stack.append((f"{where}.{k}", v))


def model_from_dict(d: dict[str, Any]) -> DistortionModel:
    """Build a model from a ``calharp.model/1`` dictionary.

    Raises
    ------
    ValueError
        On an unknown schema or type, a missing key or a malformed value.
    """
    schema = require(d, "schema")
    if schema != SCHEMA:
        raise ValueError(f"unknown schema {schema!r} (this calharp reads {SCHEMA!r})")
    kind = require(d, "type")
    reg = _registry()
    if kind not in reg:
        raise ValueError(f"unknown model type {kind!r} (known: {', '.join(sorted(reg))})")
    size = require(d, "image_size")
    centre = require(d, "centre")
    scale = require(d, "scale")
    params = require(d, "parameters")
    try:
        if isinstance(size, (str, bytes)) or isinstance(centre, (str, bytes)) \
                or isinstance(scale, (str, bytes, bool)):
            raise TypeError("numbers expected")
        if len(size) != 2 or len(centre) != 2:
            raise ValueError("image_size and centre should hold two numbers")
        size_f = (float(size[0]), float(size[1]))
        centre_t = (float(centre[0]), float(centre[1]))
        scale_f = float(scale)
    except (TypeError, IndexError, ValueError, OverflowError, KeyError) as exc:
        raise ValueError(f"malformed image_size, centre or scale: {exc}") from None
    if not all(math.isfinite(v) and v == int(v) and 1 <= v <= MAX_IMAGE_SIDE for v in size_f):
        raise ValueError(f"image_size should be two whole numbers 1..{MAX_IMAGE_SIDE}, "
                         f"got {size!r}")
    size_t = (int(size_f[0]), int(size_f[1]))
    half_diag = 0.5 * math.hypot(*size_t)
    if not all(math.isfinite(v) and abs(v) <= 100 * half_diag for v in centre_t):
        raise ValueError(f"centre should be finite and near the frame, got {centre!r}")
    if not (math.isfinite(scale_f) and 1e-3 * half_diag <= scale_f <= 1e3 * half_diag):
        raise ValueError(f"scale should be a length comparable to the frame (about "
                         f"{half_diag:.0f} px, half its diagonal), got {scale!r}")
    if not isinstance(params, dict):
        raise ValueError(f"'parameters' should be a JSON object, got {type(params).__name__}")
    _check_sizes(params)
    try:
        model = reg[kind]._from_parameters(size_t, centre_t, scale_f, params)
    except (TypeError, IndexError, KeyError, AttributeError, OverflowError) as exc:
        raise ValueError(f"malformed 'parameters' for a {kind} model: {exc}") from None
    for key in ("fit", "provenance"):
        if d.get(key) is not None:
            model.meta[key] = d[key]
    return model


def load_model(path: str | os.PathLike[str]) -> DistortionModel:
    """Read a model file.

    Parameters
    ----------
    path : path-like
        A ``calharp.model/1`` JSON file.

    Returns
    -------
    DistortionModel

    Raises
    ------
    ValueError
        ``"model file X: ..."`` on invalid JSON, an unknown schema or type, or a missing key.
    """
    from ..io import check_regular_file

    path = Path(path)
    check_regular_file(path, "model file")
    try:
        d = read_json(path)
        if not isinstance(d, dict):
            raise ValueError(f"a model file holds a JSON object, this one holds "
                             f"{'null' if d is None else type(d).__name__}")
        return model_from_dict(d)
    except ValueError as exc:
        raise ValueError(f"model file {path}: {exc}") from None


def _finite_float(s: str) -> float:
    v = float(s)
    if not math.isfinite(v):
        raise ValueError(f"the number {s[:30]} is out of range")
    return v


def _no_constant(c: str) -> Any:
    raise ValueError(f"non-finite number {c}")


def read_json(path: str | os.PathLike[str]) -> Any:
    """Parse a small JSON file safely: UTF-8 with or without BOM, numbers finite, bounded size
    and nesting. Raises ValueError (``FileNotFoundError`` when missing) with one line."""
    from ..io import check_regular_file

    path = Path(path)
    check_regular_file(path, "model file")
    size = path.stat().st_size
    if size > MAX_MODEL_BYTES:
        raise ValueError(f"{size / 1e6:.0f} MB is too big for a model file")
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError:
        raise ValueError("not UTF-8 text (is it a binary file?)") from None
    if not text.strip():
        raise ValueError("the file is empty")
    try:
        return json.loads(text, parse_constant=_no_constant, parse_float=_finite_float)
    except json.JSONDecodeError as exc:
        raise ValueError(f"invalid JSON ({exc})") from None
    except RecursionError:
        raise ValueError("invalid JSON (nested too deeply)") from None


def is_calharp_model(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is meant as a ``calharp.model`` file: JSON whose top-level ``schema``
    starts with ``calharp.model`` (whatever the key order, BOM or indentation). Empty, null,
    list or unparsable ``.json`` files count as calharp files, so that the error is ours."""
    p = Path(path)
    if p.suffix.lower() in (".yml", ".yaml", ".xml", ".cameramodel", ".txt"):
        return False
    try:
        d = read_json(p)
    except (OSError, ValueError):
        # OpenCV's FileStorage JSON is valid JSON: a .json that does not parse is ours to report
        return p.suffix.lower() == ".json"
    if isinstance(d, dict):
        return str(d.get("schema", "")).startswith("calharp.") or (
            "schema" in d and "type" in d and "parameters" in d)
    return True


def load_any_model(path: str | os.PathLike[str], *, camera_id: int | None = None) -> Any:
    """A calharp model file, or a third-party calibration (OpenCV, COLMAP, mrcal).

    Raises
    ------
    FileNotFoundError, ValueError
    """
    from ..io import check_regular_file

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such model file")
    check_regular_file(p, "model file")
    if is_calharp_model(p):
        return load_model(p)
    from .formats import load_calibration

    cal = load_calibration(p, camera_id=camera_id)
    size = getattr(cal, "image_size", None)
    if size is not None:
        try:
            ok = len(size) == 2 and all(1 <= int(v) <= MAX_IMAGE_SIDE and int(v) == v
                                        for v in size)
        except (TypeError, ValueError, OverflowError):
            ok = False
        if not ok:
            raise ValueError(f"the image size {list(size)!r} is not two whole numbers (width, "
                             "height)")
    return cal


def provenance(command: str | None = None) -> dict[str, Any]:
    """A provenance block: the command line, the calharp version and the UTC date."""
    from .. import __version__

    return {
        "command": command if command is not None else " ".join(sys.argv),
        "calharp_version": __version__,
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }


def save_model(
    model: DistortionModel, path: str | os.PathLike[str], *, command: str | None = None
) -> None:
    """Write a model file with calharp's one output writer (:func:`calharp.io.write_atomic`:
    atomic, through links, the umask's permissions).

    Parameters
    ----------
    model : DistortionModel
    path : path-like
    command : str, optional
        The command line to record in ``provenance.command`` (default: ``sys.argv``), unless the
        model already carries a provenance block.
    """
    path = Path(path)
    d = model.to_dict()
    if not d.get("provenance"):
        d["provenance"] = provenance(command)
    # the model's own numbers must be finite; a statistic that could not be computed is null
    _check_finite({k: v for k, v in d.items() if k not in ("fit", "provenance")}, str(path))
    from ..io import _finite, write_text_atomic

    write_text_atomic(path, json.dumps(_finite(d), indent=1, allow_nan=False) + "\n")
