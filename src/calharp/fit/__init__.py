"""Plumb-line estimation of a distortion model from lines that should be straight.

Each observed line is a set of photo points (N, 2). The model's ``undistort`` is fitted so that,
for every line, the corrected points lie on a straight line; the line's orientation and offset are
nuisance parameters eliminated inside the residual (total least squares on the corrected points,
variable projection). The residual of a point is its signed distance, in pixels, to its line's TLS
line.

The package follows the method:

- `options`: `FitOptions`, the settings of a fit, checked on construction;
- `stages`: the initial model, Levenberg-Marquardt over degrees 3, 5, ..., d (the polynomial of
  Tang, Grompone von Gioi, Monasse and Morel) or over the parameters of the physical models, and
  the linear refinement (fix each line's normal, solve for the coefficients and one offset per
  line, repeat until the RMS changes by < 0.001 px);
- `robust`: outlier lines, then outlier points, dropped and the fit repeated;
- `diagnostics`: frame coverage and the predicted uncertainty of the correction;
- `core`: `fit_model`, which runs them in turn, and `FitResult`;
- `crossval`: held-out orientations, photos or lines (`cross_validate`);
- `select`: the choice of the model by prediction (`choose_model`);
- `_lsq`: the numeric kernels (packed lines, TLS residuals and their exact Jacobian, LM).

What the data cannot tell:

- Straightness is blind to homographies of the corrected image: the polynomial is defined modulo
  a homography (see `calharp.models.PolyModel` for the gauge), and two fits must be compared with
  `field_difference`, never coefficient by coefficient.
- With one orientation the model is unconstrained across the strings (refused unless allowed);
  a polynomial needs at least 4 orientations: three families of parallel lines can be kept
  straight by maps that are not homographies. The fit warns, and reports the predicted 1-sigma
  uncertainty of the correction over the frame (`predicted_field_sigma`), which shows any gap.

References
----------
Z. Tang, R. Grompone von Gioi, P. Monasse, J.-M. Morel, "A Precision Analysis of Camera Distortion
Models", IEEE TIP 26(6), 2017, doi:10.1109/TIP.2017.2686001.
"""

from ..models.compare import FieldDifference, field_difference, fit_homography
from .core import FitResult, fit_model
from .crossval import LEVELS, CrossValidation, CrossValidationRow, cross_validate, plan_folds
from .diagnostics import coverage_map, predicted_field_sigma
from .lines import LineObs, Straightness, orientation_groups, straightness
from .options import HOMOGRAPHY_NOTE, OPENCV_TERMS, FitOptions, needed_orientations
from .select import Candidate, CandidateScore, ModelChoice, choose_model, default_candidates

__all__ = [
    "HOMOGRAPHY_NOTE",
    "LEVELS",
    "OPENCV_TERMS",
    "Candidate",
    "CandidateScore",
    "CrossValidation",
    "CrossValidationRow",
    "FieldDifference",
    "FitOptions",
    "FitResult",
    "LineObs",
    "ModelChoice",
    "Straightness",
    "choose_model",
    "coverage_map",
    "cross_validate",
    "default_candidates",
    "field_difference",
    "fit_homography",
    "fit_model",
    "needed_orientations",
    "orientation_groups",
    "plan_folds",
    "predicted_field_sigma",
    "straightness",
]
