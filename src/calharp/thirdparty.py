"""Other tools' calibrations (moved to :mod:`calharp.models.formats`; kept for imports)."""

from .models.formats import (  # noqa: F401
    CameraCalibration,
    DiscorpyCamera,
    FOVCamera,
    is_third_party,
    load_calibration,
)

__all__ = ["CameraCalibration", "DiscorpyCamera", "FOVCamera", "is_third_party",
           "load_calibration"]
