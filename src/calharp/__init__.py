"""calharp: measure lens distortion, and the precision of any correction, with a calibration harp.

The pipeline reads as the method reads: photo -> sub-pixel edges (:mod:`calharp.edges`) -> LSD line
support (:mod:`calharp.support`) -> lines (:mod:`calharp.lines`) -> smoothed points and
straightness (:mod:`calharp.straightness`). Models and their fitting live in :mod:`calharp.models`
and :mod:`calharp.fit`.

Coordinates everywhere: (0, 0) is the centre of the top-left pixel, x to the right, y down.
"""

__version__ = "0.1.0"

from .calibration import Calibration, calibrate  # noqa: E402
from .io import ImageData, InputError, read_image  # noqa: E402
from .measure import MeasureParams, measure, measure_image  # noqa: E402
from .results import ImageResult, LineResult, MeasureResult, Summary  # noqa: E402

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
    "InputError",
    "read_image",
    "load_model",
]


def load_model(path):
    """Load a distortion model file (``calharp.model/1``); see :func:`calharp.models.load_model`."""
    from .models import load_model as _load

    return _load(path)
