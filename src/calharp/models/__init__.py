"""Distortion models: photo pixels to corrected pixels (``undistort``) and back (``distort``).

Every model works on float arrays of shape (N, 2) in pixels, (0, 0) being the centre of the top-left
pixel, x to the right, y down. Model files follow the ``calharp.model/1`` schema
(docs/model-format.md).
"""

from .base import DegenerateModelError, DistortionModel, check_correction
from .compare import FieldDifference, field_difference, fit_homography
from .composite import CompositeModel
from .division import DivisionModel
from .io import SCHEMA, load_any_model, load_model, model_from_dict, save_model
from .opencv import OpenCVModel
from .poly import PolyModel
from .radial import RadialModel

__all__ = [
    "SCHEMA",
    "CompositeModel",
    "DegenerateModelError",
    "DistortionModel",
    "DivisionModel",
    "FieldDifference",
    "OpenCVModel",
    "PolyModel",
    "RadialModel",
    "check_correction",
    "field_difference",
    "fit_homography",
    "load_any_model",
    "load_model",
    "model_from_dict",
    "save_model",
]
