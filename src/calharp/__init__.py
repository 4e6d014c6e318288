"""calharp: measure lens distortion, and the precision of any correction, with a calibration harp.

The pipeline reads as the method reads, strings first (:mod:`calharp.measure` runs it): LSD
segments on the reduced photo (:mod:`calharp.support`) -> whole edge curves
(:mod:`calharp.strings`) -> Devernay sub-pixel points in a band around each curve
(:mod:`calharp.edges`) -> edges traced along the strings (:mod:`calharp.trace`) -> edges paired
into numbered strings (:mod:`calharp.lines`) -> smoothed points and straightness
(:mod:`calharp.straightness`). Models and their fitting live in :mod:`calharp.models` and
:mod:`calharp.fit`; calibration, validation and undistortion in :mod:`calharp.calibration`,
:mod:`calharp.validation` and :mod:`calharp.undistort`.

Coordinates everywhere: (0, 0) is the centre of the top-left pixel, x to the right, y down.
"""

__version__ = "0.1.0"  # the one version source (pyproject.toml reads it: dynamic)

import importlib
from typing import Any

# The public API, imported on first use so that ``calharp --help`` does not load OpenCV.
_LAZY = {
    "calibrate": ".calibration", "Calibration": ".calibration",
    "ImageData": ".io", "read_image": ".io",
    "CalharpError": ".errors", "InputError": ".errors", "ParameterError": ".errors",
    "MeasureParams": ".pipeline", "measure": ".batch", "measure_image": ".pipeline",
    "ImageResult": ".results", "LineResult": ".results", "MeasureResult": ".results",
    "Summary": ".results",
    "validate": ".validation", "Validation": ".validation",
    "undistort_file": ".undistort", "check_correction": ".models.base",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'calharp' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "__version__",
    "measure",
    "measure_image",
    "calibrate",
    "Calibration",
    "MeasureParams",
    "MeasureResult",
    "ImageResult",
    "LineResult",
    "Summary",
    "ImageData",
    "CalharpError",
    "InputError",
    "ParameterError",
    "read_image",
    "load_model",
    "validate",
    "Validation",
    "undistort_file",
    "check_correction",
]


def load_model(path, *, camera_id=None):
    """Load a correction model: a ``calharp.model/1`` file or another tool's calibration.

    Parameters
    ----------
    path : str or path-like
        A calharp model (JSON), or another tool's calibration recognised by its content
        (OpenCV YAML/XML/JSON, ROS camera_info, COLMAP ``cameras.txt``, mrcal ``.cameramodel``,
        discorpy coefficients; see :mod:`calharp.models.formats`).
    camera_id : int, optional
        Which camera of a COLMAP file with several.

    Returns
    -------
    object with ``undistort(xy)`` and ``distort(xy)`` on (N, 2) arrays, and ``image_size``
        Pixel convention: (0, 0) is the centre of the top-left pixel.
    """
    from .models.io import load_any_model

    return load_any_model(path, camera_id=camera_id)
