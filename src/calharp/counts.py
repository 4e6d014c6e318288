"""What is counted, counted one way: strings, lines, centre lines, orientations.

Every command (measure, calibrate, validate, compare, report) and every JSON document counts
with these functions:

- a **string** is a pair of edges found together (``LineResult.string`` set); an edge paired
  with no other is a *line*, never a string;
- **lines** are the measured edges, **centres** the strings' centre lines (one per string
  whose two edges overlap enough);
- an **orientation** is a direction of strings (modulo 180 degrees; strings within
  ``GAP_DEG`` of each other, through a chain, share one) held by at least
  ``MIN_STRINGS_PER_ORIENTATION`` strings: a single string, or a lone edge, does not make one
  (it cannot tell a lens's bending from a bent string, and a step edge left in would add one).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

__all__ = ["GAP_DEG", "MIN_STRINGS_PER_ORIENTATION", "circular_mean_deg", "n_strings",
           "orientation_clusters", "orientations", "string_angles_of"]

#: strings whose directions differ by less than this (degrees, through a chain) share one
#: orientation: those of one photo differ by a few degrees under distortion
GAP_DEG = 10.0
#: the least number of strings that make an orientation
MIN_STRINGS_PER_ORIENTATION = 2


def n_strings(lines: Iterable[Any]) -> int:
    """Number of strings among a photo's lines: distinct ``string`` indices, unpaired lines
    left out."""
    return len({ln.string for ln in lines if ln.string is not None})


def string_angles_of(result: Any) -> list[float]:
    """One direction (degrees, modulo 180) per string of a measured photo.

    The angle of its centre line when it has one, else the mean of its edges' angles
    (doubled-angle mean, so 179.9 and 0.1 give 0).
    """
    by: dict[int, list[float]] = {}
    for ln in result.lines:
        if ln.string is not None:
            by.setdefault(ln.string, []).append(float(ln.angle_deg))
    centre = {ln.string: float(ln.angle_deg) for ln in getattr(result, "centres", [])
              if ln.string is not None}
    out = []
    for s, angs in sorted(by.items()):
        if s in centre:
            out.append(centre[s] % 180.0)
        else:
            a = np.radians(np.asarray(angs)) * 2.0
            out.append(math.degrees(0.5 * math.atan2(np.sin(a).sum(), np.cos(a).sum()))
                       % 180.0)
    return out


def circular_mean_deg(angles_deg: np.ndarray) -> float:
    """The mean of directions modulo 180 degrees (doubled-angle mean), in [0, 180)."""
    return float(np.degrees(0.5 * np.angle(np.exp(2j * np.radians(angles_deg)).mean())) % 180.0)


def orientation_clusters(angles_deg: Sequence[float] | np.ndarray, gap_deg: float = GAP_DEG
                         ) -> list[np.ndarray]:
    """The one clustering of directions (modulo 180 degrees), for strings and for lines.

    Two directions share a cluster when a chain of directions less than `gap_deg` apart joins
    them. Returns the indices into `angles_deg` of each cluster's members, each in the order
    of their directions (a cluster across 0/180 from its end near 180); the caller filters
    them (:func:`orientations` keeps those of at least ``MIN_STRINGS_PER_ORIENTATION``
    strings, :func:`calharp.fit.lines.orientation_groups` every cluster of lines).
    """
    a = np.asarray(angles_deg, dtype=float) % 180.0
    if a.size == 0:
        return []
    order = np.argsort(a, kind="stable")
    s = a[order]
    gaps = np.diff(np.concatenate([s, [s[0] + 180.0]]))
    big = np.flatnonzero(gaps > gap_deg)
    if big.size == 0:
        return [order]
    rolled = np.roll(order, -((big[-1] + 1) % s.size))
    cut = np.flatnonzero(np.diff(a[rolled]) % 180.0 > gap_deg) + 1
    return np.split(rolled, cut)


def orientations(angles_deg: Sequence[float], *, gap_deg: float = GAP_DEG,
                 min_strings: int = MIN_STRINGS_PER_ORIENTATION
                 ) -> list[tuple[float, int]]:
    """The orientations of a set of strings: (mean direction, number of strings) of each.

    Parameters
    ----------
    angles_deg : sequence of float
        One direction per string (:func:`string_angles_of`), over one or several photos.
    gap_deg : float
        Directions closer than this (through a chain) are one orientation.
    min_strings : int
        Groups with fewer strings are not orientations.

    Returns
    -------
    list of (float, int)
        Sorted by direction, in [0, 180).

    Examples
    --------
    >>> orientations([0.2, 179.9, 1.0, 45.0, 90.3, 89.8])
    [(0.3667, 3), (90.05, 2)]
    """
    a = np.asarray([x for x in angles_deg if math.isfinite(x)], dtype=float) % 180.0
    return sorted((round(circular_mean_deg(a[idx]), 4) % 180.0, int(idx.size))
                  for idx in orientation_clusters(a, gap_deg) if idx.size >= min_strings)
