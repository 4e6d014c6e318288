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
import tempfile
from pathlib import Path
from typing import Any

from .base import DistortionModel

__all__ = ["SCHEMA", "load_model", "model_from_dict", "provenance", "require", "save_model"]

SCHEMA = "calharp.model/1"


def _registry() -> dict[str, type[DistortionModel]]:
    from .division import DivisionModel
    from .opencv import OpenCVModel
    from .poly import PolyModel
    from .radial import RadialModel

    return {m.type_name: m for m in (PolyModel, RadialModel, DivisionModel, OpenCVModel)}


def require(d: Any, key: str, where: str = "") -> Any:
    """``d[key]``, or a ValueError saying which key is missing (and where)."""
    if not isinstance(d, dict):
        raise ValueError(f"{where or 'model'} should be a JSON object, got {type(d).__name__}")
    if key not in d:
        loc = f" in '{where}'" if where else ""
        raise ValueError(f"missing key '{key}'{loc}")
    return d[key]


def _check_finite(obj: Any, where: str) -> None:
    if isinstance(obj, float) and not math.isfinite(obj):
        raise ValueError(f"non-finite number in '{where}'")
    if isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_finite(v, f"{where}[{i}]")
    elif isinstance(obj, dict):
        for k, v in obj.items():
            _check_finite(v, f"{where}.{k}")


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
        size_t = (int(size[0]), int(size[1]))
        centre_t = (float(centre[0]), float(centre[1]))
        scale_f = float(scale)
    except (TypeError, IndexError, ValueError) as exc:
        raise ValueError(f"malformed image_size, centre or scale: {exc}") from None
    if len(size) != 2 or len(centre) != 2:
        raise ValueError("image_size and centre should hold two numbers")
    _check_finite(params, "parameters")
    if not math.isfinite(scale_f) or scale_f <= 0:
        raise ValueError(f"scale should be a positive number, got {scale!r}")
    model = reg[kind]._from_parameters(size_t, centre_t, scale_f, params)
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
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
        d = json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(
            ValueError(f"non-finite number {c}")))
        return model_from_dict(d)
    except json.JSONDecodeError as exc:
        raise ValueError(f"model file {path}: invalid JSON ({exc})") from None
    except ValueError as exc:
        raise ValueError(f"model file {path}: {exc}") from None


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
    """Write a model file atomically (a temporary file in the same folder, then `os.replace`).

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
    from ..io import _finite

    text = json.dumps(_finite(d), indent=1, allow_nan=False) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
