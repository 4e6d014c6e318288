"""Synthetic plumb lines with known distortion, for tests and benchmarks."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .base import DistortionModel, frame_grid

__all__ = ["synthetic_lines"]


def synthetic_lines(
    true_model: DistortionModel,
    angles_deg: Sequence[float] = (0.0, 45.0, 90.0, 135.0),
    *,
    spacing: float = 90.0,
    step: float = 30.0,
    noise_px: float = 0.0,
    min_points: int = 10,
    margin: float = 0.0,
    rng: np.random.Generator | None = None,
) -> list[tuple[np.ndarray, int]]:
    """Straight lines of the corrected image, seen through `true_model`, one photo per angle.

    Parameters
    ----------
    true_model : DistortionModel
        Ground truth; the photo points are ``true_model.distort`` of points on straight lines.
    angles_deg : sequence of float
        One photo per angle: lines at that orientation (0 = along x), `spacing` apart.
    spacing : float
        Distance between neighbouring lines, corrected pixels.
    step : float
        Distance between neighbouring points along a line, corrected pixels.
    noise_px : float
        Standard deviation of the Gaussian noise added to each photo coordinate.
    min_points : int
        Keep lines with at least this many points inside the frame.
    margin : float
        Keep points at least this far inside the frame.
    rng : numpy.random.Generator, optional

    Returns
    -------
    list of (points (N, 2), photo index)
    """
    rng = np.random.default_rng(0) if rng is None else rng
    w, h = true_model.image_size
    region = true_model.undistort(frame_grid((w, h), 50.0))
    centre = region.mean(axis=0)
    radius = float(np.hypot(*(region - centre).T).max()) + spacing
    out = []
    for img, ang in enumerate(angles_deg):
        a = np.radians(ang)
        d = np.array([np.cos(a), np.sin(a)])
        n = np.array([-d[1], d[0]])
        s = np.arange(-radius, radius + step, step)
        for off in np.arange(-radius + spacing / 2, radius, spacing):
            q = centre + off * n + s[:, None] * d
            p = true_model.distort(q)
            ok = np.all(np.isfinite(p), axis=1)
            ok &= (p[:, 0] >= margin) & (p[:, 0] <= w - 1 - margin)
            ok &= (p[:, 1] >= margin) & (p[:, 1] <= h - 1 - margin)
            if ok.sum() < min_points:
                continue
            p = p[ok]
            if noise_px > 0:
                p = p + rng.normal(0.0, noise_px, p.shape)
            out.append((p, img))
    return out
