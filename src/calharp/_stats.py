"""Small statistics of the measurement path, in numpy without numpy's heavier modules."""

from __future__ import annotations

from typing import Any

import numpy as np


def median(a: Any, axis: int | None = None) -> Any:
    """``np.median(a, axis=axis)`` step for step: the same values to the bit, NaN where a slice
    holds one, without the import of numpy.ma that np.median makes on its first call (35 ms
    of a fresh process). Empty, 0-d, masked or non-numeric input goes to np.median itself."""
    a = np.asanyarray(a)
    if (type(a) is not np.ndarray or a.size == 0 or a.ndim == 0
            or a.dtype.kind not in "biuf"):
        return np.median(a, axis=axis)
    n = a.size if axis is None else a.shape[axis]
    if a.ndim == 1 and a.dtype == np.float64 and axis in (None, 0, -1):
        # the same steps on a vector without np.mean's and np.take's overheads (a third
        # of the time of a median of a few hundred values): the middle values' sum from
        # zero (np.add.reduce, as np.mean takes it) divided by their count
        half = n // 2
        part = np.partition(a, [half - 1, half, -1] if n % 2 == 0 else [half, -1])
        last = part[-1]
        if last != last:
            return last
        lo = half - 1 + n % 2
        return np.add.reduce(part[lo:half + 1]) / (half + 1 - lo)
    kth = [n // 2 - 1, n // 2] if n % 2 == 0 else [(n - 1) // 2]
    inexact = a.dtype.kind == "f"
    if inexact:
        kth.append(-1)
    part = np.partition(a, kth, axis=axis)
    if axis is None:
        axis = 0
    half = n // 2
    mid = slice(half, half + 1) if n % 2 == 1 else slice(half - 1, half + 1)
    out = np.mean(part[(slice(None),) * (axis % part.ndim) + (mid,)], axis=axis)
    if inexact:
        last = part.take(-1, axis=axis)
        nan = np.isnan(last)
        if nan.any():
            if isinstance(out, np.generic):
                return last
            np.copyto(out, last, where=nan)
    return out


def percentile(a: Any, q: float, axis: int | None = None) -> Any:
    """``np.percentile(a, q, axis=axis)`` (linear interpolation, `q` a Python number) step for
    step: the same values to the bit, NaN where a slice holds one, without the import of
    numpy.ma that np.percentile makes (through np.unique) on its first call. Anything but a
    float array, whole or along an axis of a 2-d one, goes to np.percentile itself."""
    a = np.asanyarray(a)
    if (type(a) is not np.ndarray or type(q) not in (int, float) or a.dtype.kind != "f"
            or a.size == 0 or not 0 <= q <= 100 or (axis is not None and a.ndim != 2)):
        return np.percentile(a, q, axis=axis)
    arr = a.reshape(-1) if axis is None else np.moveaxis(a, axis, 0)
    n = arr.shape[0]
    virtual = (n - 1) * np.true_divide(q, 100)
    if virtual >= n - 1:
        lo = hi = n - 1
    else:
        lo = int(np.floor(virtual))
        hi = lo + 1
    part = np.partition(arr, sorted({0, lo, hi, n - 1}), axis=0)
    t = float(virtual - (-1 if lo == n - 1 else lo))  # numpy's gamma (its index -1 above)
    below, above = part[lo], part[hi]
    diff = above - below
    out = above - diff * (1 - t) if t >= 0.5 else below + diff * t
    nan = np.isnan(part[-1])
    if np.any(nan):
        if np.ndim(out) == 0:
            return part[-1]
        out = np.where(nan, part[-1], out)
    return out


def running_median(x: np.ndarray, size: int) -> np.ndarray:
    """Running median of a 1-D signal over ``size`` samples, its ends extended by their values.

    The same as ``scipy.ndimage.median_filter(x, size=size, mode="nearest")`` (an even
    ``size`` takes the upper of the two middle values over ``x[i - size // 2 :][:size]``),
    without importing scipy.ndimage for a few hundred samples.

    Parameters
    ----------
    x : ndarray of shape (N,)
    size : int
        Window length, >= 1.

    Returns
    -------
    ndarray of shape (N,)

    Examples
    --------
    >>> import numpy as np
    >>> running_median(np.array([1.0, 9.0, 2.0, 3.0, 8.0]), 3).tolist()
    [1.0, 2.0, 3.0, 3.0, 8.0]
    """
    x = np.asarray(x)
    if x.size == 0:
        return x.copy()
    return np.partition(running_windows(x, size), size // 2, axis=1)[:, size // 2]


def running_windows(x: np.ndarray, size: int) -> np.ndarray:
    """The windows of :func:`running_median` (N, size), a read-only strided view of ``x``
    with ``size // 2`` copies of its first value before it and ``size - 1 - size // 2`` of
    its last after it (numpy's sliding_window_view's checks cost as much as the partition of
    a few hundred windows); ``x`` not empty."""
    h = size // 2
    padded = np.concatenate([np.full(h, x[0]), x, np.full(size - 1 - h, x[-1])])
    return np.lib.stride_tricks.as_strided(padded, (len(x), size), padded.strides * 2,
                                           writeable=False)
