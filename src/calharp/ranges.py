"""The range of every numeric measurement parameter, for :class:`calharp.pipeline.MeasureParams`
and the command line's options alike (no numpy here, so that ``calharp --help`` stays instant).

A value outside would run for minutes (sigma 200), exhaust memory or mean nothing.
"""

from __future__ import annotations

#: name of a :class:`calharp.pipeline.MeasureParams` field -> (lowest, highest) value
PARAM_RANGES: dict[str, tuple[float, float]] = {
    "t": (1.0, 1000.0), "m": (1, 20), "sigma": (0.0, 10.0), "low": (0.0, 1000.0),
    "high": (0.0, 1000.0), "lsd_scale": (0.0, 1.0), "lsd_density": (0.0, 1.0),
    "max_pixels": (1, 2_000_000_000),
}
#: parameters whose lower bound is excluded (a zero would divide or mean nothing)
OPEN_LOW = ("sigma", "lsd_scale", "lsd_density")
