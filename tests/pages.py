"""Comparing two report pages that may differ in the last printed digit of their figures.

A fresh measurement's page is computed from the full-precision points; a saved ``calharp
measure --json`` file holds them rounded (the smoothed points to 1e-5 px, the raw points to
1e-4 px), which moves a figure computed again from them (the lines corrected by a model: RMS of
a few thousandths of a pixel) by up to one unit of its last printed digit, a colour of the
line RMS colour scale with it, and a drawn coordinate of the corrected lines' residuals (magnified
thousands of times) by a fraction of a pixel of the page; the map of the correction's predicted
uncertainty, propagated from the lines' points, may gain or lose a contour (left out of the
comparison; its largest value, in the text beneath, is compared). Everything else must be the
same.
"""

from __future__ import annotations

import re

_NUMBER = re.compile(r"(?<![\w#.])-?\d+(?:\.\d+)?")
_COLOUR = re.compile(r"#[0-9a-f]{6}\b")
_STAMP = re.compile(r"<time[^>]*>.*?</time>")
_DATA = re.compile(r"data:[^\"')]*")
#: the map of the correction's predicted uncertainty, propagated from the lines' points
_UNCERTAINTY = re.compile(r"(<h3>Predicted uncertainty</h3>)<svg.*?</svg>", re.S)


def _unit(token: str) -> float:
    """One unit of the last digit printed."""
    return 10.0 ** -(len(token.split(".")[1]) if "." in token else 0)


def _pictures_differ(xs: list[str], ys: list[str]) -> list[str]:
    """The embedded pictures: the photos (JPEG) exactly; a map drawn from the lines' figures
    (PNG: the correction's uncertainty) within 3 levels of 255."""
    import base64

    import cv2
    import numpy as np

    if len(xs) != len(ys):
        return [f"{len(xs)} vs {len(ys)} embedded pictures"]
    out = []
    for k, (x, y) in enumerate(zip(xs, ys, strict=True)):
        if x == y:
            continue
        if not (x.startswith("data:image/png;base64,") and y.startswith("data:image/png;")):
            out.append(f"embedded picture {k} ({x[:22]}) differs")
            continue
        px, py = (cv2.imdecode(np.frombuffer(base64.b64decode(u.split(",", 1)[1]), np.uint8),
                               cv2.IMREAD_UNCHANGED) for u in (x, y))
        if px.shape != py.shape or np.abs(px.astype(int) - py.astype(int)).max() > 3:
            out.append(f"embedded map {k} differs by more than 3 levels")
    return out


def differences_beyond_last_digit(a: str, b: str) -> list[str]:
    """Where pages `a` and `b` differ by more than one unit of a number's last printed digit
    and more than 1e-3 of it (colours of the line RMS scale and the time stamp aside; the
    embedded photos exactly, the maps drawn from the figures within 3 levels): empty when
    they are the same page up to that."""
    a, b = (_UNCERTAINTY.sub(r"\1<svg/>", t) for t in (a, b))
    bad = _pictures_differ(_DATA.findall(a), _DATA.findall(b))
    if bad:
        return bad
    a, b = (_COLOUR.sub("#colour", _STAMP.sub("<time></time>", _DATA.sub("data:", t)))
            for t in (a, b))
    ta, tb = _NUMBER.split(a), _NUMBER.split(b)
    if ta != tb:
        for x, y in zip(ta, tb, strict=False):
            if x != y:
                return [f"text differs: {x[:120]!r} vs {y[:120]!r}"]
        return [f"{len(ta)} vs {len(tb)} pieces of text"]
    out = []
    for x, y in zip(_NUMBER.findall(a), _NUMBER.findall(b), strict=True):
        fx, fy = float(x), float(y)
        if x != y and abs(fx - fy) > 1.0001 * max(_unit(x), _unit(y)) \
                and abs(fx - fy) > 1e-3 * max(abs(fx), abs(fy)):
            out.append(f"{x} vs {y}")
    return out
