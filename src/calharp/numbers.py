"""How figures are written, in one place: what a missing figure is, and the style of each
place that shows figures.

- :func:`fixed`: the command line's tables (a fixed number of decimals, aligned; ``-``);
- :func:`table`: the report's tables (4 decimals below 10, 2 above; ``n/a``);
- :func:`short`: the report's verdict and its cards (3 significant digits, ``%`` and ``x``);
- :func:`caption`: the captions of pictures (3 significant digits below 1, fewer above).

A figure is missing when it is None or not finite (NaN, inf): each style writes it its way.
Nothing here imports numpy, so that the command line's help stays instant.
"""

from __future__ import annotations

import math
from typing import Any, TypeGuard

__all__ = ["caption", "fixed", "is_missing", "is_number", "short", "table"]


def is_number(v: Any) -> TypeGuard[int | float]:
    """A number as JSON holds one: an int or a float, not a bool (``true`` is no figure)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def is_missing(v: Any) -> bool:
    """None, NaN or infinite: a figure that could not be computed."""
    return v is None or not math.isfinite(v)


def _present(v: float | None) -> float | None:
    """The figure as a float, None when it is missing (`is_missing`)."""
    return None if v is None or is_missing(v) else float(v)


def fixed(v: float | None, nd: int = 4, width: int = 0) -> str:
    """A figure with `nd` decimals in `width` characters; ``-`` when missing.

    >>> fixed(0.012345), fixed(None, width=3), fixed(2.5, 1, 5)
    ('0.0123', '  -', '  2.5')
    """
    if is_missing(v):
        return f"{'-':>{width}}"
    return f"{v:{width}.{nd}f}"


def table(v: float | None, unit: str = "") -> str:
    """A figure of the report's tables: 4 decimals below 10, 2 above; ``n/a`` when missing.

    >>> table(0.012345), table(12.345, " px"), table(float("nan"))
    ('0.0123', '12.35 px', 'n/a')
    """
    x = _present(v)
    if x is None:
        return "n/a"
    return f"{x:.4f}{unit}" if abs(x) < 10 else f"{x:.2f}{unit}"


def short(v: float | None, unit: str = "") -> str:
    """A figure of the verdict in its unit: 3 significant digits (none after the point from
    100), fractions as ``%``, ratios as ``x``; ``n/a`` when missing.

    >>> short(0.01234, "px"), short(0.0004, "%"), short(0.25, "%"), short(250.4)
    ('0.0123 px', '0.04%', '25.0%', '250')
    >>> short(1.5, "x") == "1.50\\u00d7"
    True
    """
    x = _present(v)
    if x is None:
        return "n/a"
    if unit == "%":
        p = 100.0 * x
        return f"{p:.2g}%" if 0 < p < 0.1 else f"{p:.1f}%"
    if unit == "x":
        return f"{x:.2f}\u00d7"
    s = f"{x:.3g}" if abs(x) < 100 else f"{x:.0f}"
    return f"{s} {unit}".strip()


def caption(v: float | None, unit: str = " px") -> str:
    """A length for a caption: 3 significant digits below 1, fewer above; ``n/a`` if missing.

    >>> caption(0.01234), caption(3.14159), caption(42.42), caption(123.4, "")
    ('0.0123 px', '3.14 px', '42.4 px', '123')
    """
    x = _present(v)
    if x is None:
        return "n/a"
    a = abs(x)
    if a >= 100:
        s = f"{x:.0f}"
    elif a >= 10:
        s = f"{x:.1f}"
    elif a >= 1:
        s = f"{x:.2f}"
    else:
        s = f"{x:.3g}"
    return s + unit
