"""The options of a plumb-line fit, checked on construction."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

from ..decisions import Notice
from ..models import DistortionModel, PolyModel
from ..outliers import LINE_OUTLIER_MIN_PX, LINE_OUTLIER_SIGMA

__all__ = ["HOMOGRAPHY_NOTE", "OPENCV_TERMS", "FitOptions", "needed_orientations"]

HOMOGRAPHY_NOTE = Notice("modulo_homography")
"""The note of every fit: straightness cannot see a homography of the corrected image."""

OPENCV_TERMS = {
    "radial": ("k1", "k2", "k3"),
    "brown": ("k1", "k2", "k3", "p1", "p2"),
    "prism": ("k1", "k2", "k3", "p1", "p2", "s1", "s2", "s3", "s4"),
    "rational": ("k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2"),
    "full": ("k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2", "s1", "s2", "s3", "s4"),
}
"""Named sets of OpenCV coefficients fitted (besides the centre)."""

MODELS = ("poly", "radial", "division", "opencv")


@dataclass(frozen=True)
class FitOptions:
    """How `fit_model` fits a model to lines.

    Parameters
    ----------
    model : {"poly", "radial", "division", "opencv"} or DistortionModel
        Model family, or an initial model (its type, centre, scale and free parameters are kept).
    degree : int or "auto"
        Final total degree of the "poly" model (odd, 3..11 usual); fitted as 3, 5, ..., degree.
        "auto": climb 3, 5, ..., `max_degree` and keep the degree of lowest BIC
        (``N log(RSS / N) + P log N``). `calharp.fit.choose_model` chooses by prediction instead.
    max_degree : int
        Highest degree tried by ``degree="auto"``.
    centre, scale : optional
        Normalisation centre and length (poly) or initial centre and fixed scale (other models).
    centre_margin : float or None
        How far outside the frame the fitted distortion centre of a physical model (radial,
        division, opencv) may lie, as a fraction of the frame's width (x) and height (y): 0
        (default) keeps it within the frame, the pixel box ``[-0.5, W - 0.5] x [-0.5, H -
        0.5]``; None leaves it free. The distortion centre of a real lens lies near the middle
        of the frame; a centre far outside it is not a lens's but the family's limit (as the
        centre recedes, radial terms about it turn into a smooth non-radial warp of the frame,
        which with the tangential and prism terms follows whatever the lines leave, one slow
        step after another). docs/calibration.md.
    n_radial : int
        Number of radial coefficients of the "radial" model (1 to 3).
    tangential : bool
        Include p1, p2 in the "radial" model.
    n_division : int
        Number of coefficients of the "division" model (1 or 2).
    focal : float, optional
        Nominal focal length of the "opencv" model (default: half the diagonal; unobservable).
    opencv_terms : {"radial", "brown", "prism", "rational", "full"} or sequence of str
        Coefficients of the "opencv" model to fit (besides the centre): "brown" is k1, k2, k3,
        p1, p2; "prism" adds the thin-prism s1..s4; "rational" is brown with k4, k5, k6; "full"
        all twelve. Rational terms are fitted after a Brown stage (k1..k3 and k4..k6 are
        degenerate at zero), with residuals divided by the ratio of corrected to photo point
        spread: otherwise the rational model can shrink the corrected image (R(r) ~ k1/k4 away
        from the centre) and "straighten" lines by shrinking.
    refine : bool
        Run the linear refinement after LM (poly only).
    robust : bool
        Drop outlier lines and points and refit (reported in the result).
    outlier_sigma, outlier_min_px : float
        A point is an outlier when ``|residual| > max(outlier_sigma * sigma, outlier_min_px)``,
        sigma being the MAD-based spread of all residuals.
    line_outlier_sigma, line_outlier_min_px : float
        A line is an outlier when its robust RMS (1.4826 x median |residual|) exceeds
        ``max(median + line_outlier_sigma * MAD-sigma, 2 * median, line_outlier_min_px)``:
        the rule by which every command flags outlier lines (:mod:`calharp.outliers`).
    min_points : int
        Lines with fewer kept points are dropped.
    max_rounds : int
        Maximum number of drop-and-refit rounds.
    allow_single_orientation : bool
        Fit even if all lines share one orientation (within `min_orientation_spread_deg`); the
        result then carries a warning instead of raising.
    min_orientation_spread_deg : float
        Orientation spread below which the lines count as one orientation.
    max_field_sigma_px : float
        Warn when the predicted 1-sigma uncertainty of the correction (`predicted_field_sigma`)
        exceeds this anywhere in the frame.
    max_nfev : int, optional
        Cap on function evaluations per LM stage.
    diagnostics : bool
        Compute the predicted uncertainty map and the inverse polynomial (off in the folds of a
        cross-validation, which only need the map).
    """

    model: str | DistortionModel = "poly"
    degree: int | str = 11
    max_degree: int = 11
    centre: Sequence[float] | None = None
    scale: float | None = None
    centre_margin: float | None = 0.0
    n_radial: int = 3
    tangential: bool = False
    n_division: int = 2
    focal: float | None = None
    opencv_terms: str | Sequence[str] = "brown"
    refine: bool = True
    robust: bool = True
    outlier_sigma: float = 4.0
    outlier_min_px: float = 0.5
    line_outlier_sigma: float = LINE_OUTLIER_SIGMA
    line_outlier_min_px: float = LINE_OUTLIER_MIN_PX
    min_points: int = 10
    max_rounds: int = 10
    allow_single_orientation: bool = False
    min_orientation_spread_deg: float = 20.0
    max_field_sigma_px: float = 0.2
    max_nfev: int | None = None
    diagnostics: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.model, str) and self.model.lower() not in MODELS:
            raise ValueError(f"unknown model {self.model!r} (poly, radial, division or opencv)")
        if isinstance(self.degree, str):
            if self.degree != "auto":
                raise ValueError(f"degree should be an integer or 'auto', got {self.degree!r}")
        elif self.is_poly and int(self.degree) < 2:
            raise ValueError(f"degree should be >= 2, got {self.degree}")
        if not 1 <= int(self.n_radial) <= 3:
            raise ValueError(f"n_radial should be 1 to 3, got {self.n_radial}")
        if int(self.n_division) not in (1, 2):
            raise ValueError(f"n_division should be 1 or 2, got {self.n_division}")
        terms = self.opencv_terms
        if isinstance(terms, str):
            if terms not in OPENCV_TERMS:
                raise ValueError(f"opencv_terms should be one of {', '.join(OPENCV_TERMS)} or a "
                                 f"list of coefficient names, got {terms!r}")
        else:
            from ..models.opencv import OPENCV_COEFFS

            unknown = set(terms) - set(OPENCV_COEFFS)
            if unknown:
                raise ValueError(f"unknown opencv terms {sorted(unknown)}")
        if self.centre_margin is not None and not float(self.centre_margin) >= 0:
            raise ValueError(f"centre_margin should be >= 0 or None, got {self.centre_margin}")
        if self.min_points < 3:
            raise ValueError(f"min_points should be >= 3, got {self.min_points}")

    @property
    def is_poly(self) -> bool:
        m = self.model
        return isinstance(m, PolyModel) or (isinstance(m, str) and m.lower() == "poly")

    @property
    def terms(self) -> tuple[str, ...]:
        """The OpenCV coefficients fitted."""
        t = self.opencv_terms
        return OPENCV_TERMS[t] if isinstance(t, str) else tuple(t)

    @classmethod
    def from_kwargs(cls, base: FitOptions | None = None, **changes: Any) -> FitOptions:
        """`base` (or the defaults) with some fields changed; unknown names raise TypeError."""
        names = {f.name for f in fields(cls)}
        unknown = set(changes) - names
        if unknown:
            raise TypeError(f"unknown fit options {sorted(unknown)}")
        return replace(base or cls(), **changes)


def needed_orientations(options: FitOptions) -> int:
    """Line orientations needed to constrain the model: 4 for a polynomial, else 2.

    Three families of parallel lines can be kept straight by maps that are not homographies,
    so a polynomial needs four; the physical models' structure is pinned down by two.
    """
    return 4 if options.is_poly else 2
