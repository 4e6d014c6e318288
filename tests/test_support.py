"""Unit tests of calharp.support: the adaptive reduction of the photo before LSD."""

import numpy as np

from calharp.support import detect_segments


def _grid(spacing: int, both: bool, shape=(1100, 1500)) -> np.ndarray:
    import cv2

    img = np.full(shape, 125.0)
    for x in range(20, shape[1] - 20, spacing):
        img[:, x: x + 3] = 20.0
    if both:
        for y in range(20, shape[0] - 20, spacing):
            img[y: y + 3, :] = 20.0
    return cv2.GaussianBlur(img, (0, 0), 1.5)


def test_reduction_halved_for_a_dense_grid_of_thin_lines():
    # 1.65 Mpx: reduced 4 times by default; there, 3 px lines crossing every 55 px leave
    # pieces of a dozen reduced pixels that LSD hardly sees; at 2 it sees them all
    _segs, factor = detect_segments(_grid(55, both=True))
    assert factor == 2
    # the same lines in one direction (nothing crossing them: strings) are seen at 4
    segs, factor = detect_segments(_grid(55, both=False))
    assert factor == 4
    assert np.sum(segs.length > 500) >= 2 * 26

