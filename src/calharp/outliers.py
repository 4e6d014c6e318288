"""Outlier lines: one rule for every command that reports a figure, and for calibrate.

A line is an outlier when its RMS straightness is far outside its photo's distribution:

    rms > max(median + LINE_OUTLIER_SIGMA * MAD-sigma, 2 * median, LINE_OUTLIER_MIN_PX)

with the median and the MAD-sigma (1.4826 x the median absolute deviation) of the lines of the
same kind (edges, or centre lines) of the same photo. ``measure``, ``measure --model``,
``validate``, ``compare`` and ``report`` flag such lines (``outlier`` in the JSON) and give the
pooled figures with and without them; the headline is the figure over all lines, the one
without the flagged lines follows it. ``calibrate`` drops the lines that the same rule, with
the same constants (:class:`calharp.fit.FitOptions` ``line_outlier_sigma``,
``line_outlier_min_px``), finds among all its lines after correction by the model being fitted.

The floors keep a photo whose lines are all equally good from flagging its best-but-one, and
a distorted photo measured without a model (its lines' RMS grows with their distance from the
centre, smoothly) from flagging its outermost strings: on synthetic barrels of 15-100 px with
3-12 strings and on the bundled photo, the largest line RMS stays below half the limit.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._record import record
from ._stats import median

__all__ = ["LINE_OUTLIER_MIN_PX", "LINE_OUTLIER_SIGMA", "line_outlier_limit", "mad_sigma",
           "outlier_mask", "OutlierRule", "line_outlier_rule"]

#: how many robust standard deviations above the median a line's RMS must be to be flagged
LINE_OUTLIER_SIGMA = 6.0
#: the least RMS (px) ever flagged: lines straight to 0.1 px are never outliers
LINE_OUTLIER_MIN_PX = 0.1


def mad_sigma(x: np.ndarray) -> float:
    """1.4826 x the median absolute deviation: a robust standard deviation."""
    x = np.asarray(x, dtype=np.float64)
    med = median(x)
    return float(1.4826 * median(np.abs(x - med)))


def line_outlier_limit(rms: np.ndarray, *, sigma: float = LINE_OUTLIER_SIGMA,
                       min_px: float = LINE_OUTLIER_MIN_PX) -> float:
    """The RMS above which a line of this distribution is an outlier, px.

    Parameters
    ----------
    rms : ndarray of shape (N,)
        The lines' RMS straightness (px), N >= 1.
    sigma, min_px : float
        The rule's constants (module docstring).

    Returns
    -------
    float
        ``max(median + sigma * mad_sigma, 2 * median, min_px)``.

    Examples
    --------
    >>> round(line_outlier_limit(np.array([0.03, 0.04, 0.035, 0.05, 2.1])), 3)
    0.1
    """
    r = np.asarray(rms, dtype=np.float64)
    med = float(median(r))
    return max(med + sigma * mad_sigma(r), 2.0 * med, min_px)


def outlier_mask(rms: np.ndarray, *, sigma: float = LINE_OUTLIER_SIGMA,
                 min_px: float = LINE_OUTLIER_MIN_PX) -> np.ndarray:
    """Which lines are outliers (:func:`line_outlier_limit`); none among fewer than 3."""
    r = np.asarray(rms, dtype=np.float64)
    if r.size < 3:
        return np.zeros(r.size, dtype=bool)
    return r > line_outlier_limit(r, sigma=sigma, min_px=min_px)


@record(frozen=True)
class OutlierRule:
    """Which term of :func:`line_outlier_limit` set the limit of a photo's lines.

    Attributes
    ----------
    limit_px : float
    term : {"floor", "twice_median", "mad"}
        The rule's floor ``min_px``, twice the median, or the median + ``sigma`` MAD-sigmas.
    median_px, mad_sigma_px : float
        The lines' median RMS and its robust spread.
    sigma : float
    """

    limit_px: float
    term: str
    median_px: float
    mad_sigma_px: float
    sigma: float


def line_outlier_rule(rms: Sequence[float] | np.ndarray, *, sigma: float = LINE_OUTLIER_SIGMA,
                      min_px: float = LINE_OUTLIER_MIN_PX) -> OutlierRule:
    """The limit of :func:`line_outlier_limit` and the term that set it (what a message says of
    the outliers it flags)."""
    r = np.asarray(rms, dtype=np.float64)
    limit = line_outlier_limit(r, sigma=sigma, min_px=min_px)
    med = float(median(r))
    term = "floor" if limit == min_px else "twice_median" if limit == 2.0 * med else "mad"
    return OutlierRule(limit_px=limit, term=term, median_px=med, mad_sigma_px=mad_sigma(r),
                       sigma=sigma)
