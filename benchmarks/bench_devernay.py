"""Accuracy and speed of :func:`calharp.edges.devernay` on analytic synthetic edges.

Renders straight step edges and thin dark bars (a string, both edges) of known sub-pixel position,
blurred by a Gaussian of ``BLUR`` px and integrated over each pixel (supersampled), adds Gaussian
noise, and measures for each variant the bias (mean signed error perpendicular to the edge) and the
spread (standard deviation) against the edge angle and the SNR (contrast / noise sigma).  Then times
``devernay`` on an 8 Mpx harp-like image.

Usage: ``python benchmarks/bench_devernay.py [--quick]``.  Prints markdown tables on stdout.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
from scipy.special import ndtr

from calharp.edges import chains, devernay

ANGLES_DEG = (0.0, 5.0, 10.0, 22.5, 30.0, 45.0, 60.0, 80.0)
SNRS = (np.inf, 100.0, 30.0, 10.0)
VARIANTS = ("ipol", "seed")
VERTICES = ("gaussian", "parabola")
CONTRAST = 100.0
BACKGROUND = 180.0
BLUR = 1.0
SIZE = 80
MARGIN = 10
BAR_WIDTHS = (3.0, 4.0, 6.0)


def render(
    shape: tuple[int, int],
    angle_deg: float,
    offset: float,
    *,
    width: float | None = None,
    contrast: float = CONTRAST,
    background: float = BACKGROUND,
    blur: float = BLUR,
    supersample: int = 8,
) -> np.ndarray:
    """Blurred step (dark side at negative distance) or dark bar, integrated over each pixel.

    The edge (or the bar's centre line) runs at `angle_deg` from the vertical through the image
    centre moved by `offset` along the unit normal ``n = (cos a, -sin a)``; the signed distance
    of a point p is ``n . (p - centre) - offset``.  A step is bright where the distance is
    positive; a bar of `width` is dark where ``|distance| < width / 2``.
    """
    a = np.deg2rad(angle_deg)
    nx, ny = np.cos(a), -np.sin(a)
    k = (np.arange(supersample) + 0.5) / supersample - 0.5
    rows, cols = shape
    cy, cx = (rows - 1) / 2.0, (cols - 1) / 2.0
    y = (np.arange(rows)[:, None] + k[None, :]).ravel() - cy
    x = (np.arange(cols)[:, None] + k[None, :]).ravel() - cx
    s = nx * x[None, :] + ny * y[:, None] - offset
    if width is None:
        fine = background - contrast + contrast * ndtr(s / blur)
    else:
        fine = background - contrast * (ndtr((s + width / 2) / blur) - ndtr((s - width / 2) / blur))
    return fine.reshape(rows, supersample, cols, supersample).mean(axis=(1, 3))


def signed_distance(xy: np.ndarray, shape: tuple[int, int], angle_deg: float, offset: float):
    a = np.deg2rad(angle_deg)
    cy, cx = (shape[0] - 1) / 2.0, (shape[1] - 1) / 2.0
    return np.cos(a) * (xy[:, 0] - cx) - np.sin(a) * (xy[:, 1] - cy) - offset


def inner(edges, shape):
    c, r = edges.pixel[:, 0], edges.pixel[:, 1]
    return (c >= MARGIN) & (c < shape[1] - MARGIN) & (r >= MARGIN) & (r < shape[0] - MARGIN)


def measure(variant, angle, snr, *, width=None, trials=12, seed=0, vertex="gaussian"):
    """Per-point errors over trials with sub-pixel offsets spread evenly over a pixel, and noise.

    Returns the signed errors perpendicular to the edge (for a bar: of each edge, positive
    outwards) and, for a bar, the error of the bar's centre (the mean of its two edges' mean
    positions) per trial.
    """
    rng = np.random.default_rng(seed)
    shape = (SIZE, SIZE)
    errors, centres = [], []
    for k in range(trials):
        offset = (k + 0.5) / trials - 0.5
        img = render(shape, angle, offset, width=width)
        if np.isfinite(snr):
            img = img + rng.normal(0.0, CONTRAST / snr, shape)
        edges = devernay(img, variant=variant, vertex=vertex)
        d = signed_distance(edges.xy, shape, angle, offset)[inner(edges, shape)]
        if width is None:
            errors.append(d[np.abs(d) < 2.0])
        else:
            d = d[np.abs(np.abs(d) - width / 2) < 2.0]
            errors.append(np.abs(d) - width / 2)
            centres.append(0.5 * (d[d < 0].mean() + d[d > 0].mean()))
    return np.concatenate(errors), np.array(centres)


def table_steps(trials):
    print(
        f"Step edges (contrast {CONTRAST:g}, scene blur {BLUR:g} px, pixel-integrated; detector"
        " sigma 1, automatic thresholds): bias / std of the signed error perpendicular to the"
        " edge, px\n"
    )
    print("| variant | vertex | SNR | " + " | ".join(f"{a:g} deg" for a in ANGLES_DEG) + " |")
    print("|" + "---|" * (len(ANGLES_DEG) + 3))
    for variant in VARIANTS:
        for vertex in VERTICES:
            for snr in SNRS:
                cells = []
                for angle in ANGLES_DEG:
                    e, _ = measure(variant, angle, snr, trials=trials, vertex=vertex)
                    cells.append(f"{e.mean():+.4f} / {e.std():.4f}")
                print(f"| {variant} | {vertex} | {snr:g} | " + " | ".join(cells) + " |")
    print()


def table_bars(trials):
    print(
        "Thin dark bars (strings), both edges: edge bias (positive outwards) / edge std /"
        " centre bias (mid-point of the two edges' mean positions, averaged over images), px\n"
    )
    angles = (0.0, 22.5, 45.0)
    print("| variant | width px | SNR | " + " | ".join(f"{a:g} deg" for a in angles) + " |")
    print("|" + "---|" * (len(angles) + 3))
    for variant in VARIANTS:
        for width in BAR_WIDTHS:
            for snr in (np.inf, 100.0):
                cells = []
                for angle in angles:
                    e, c = measure(variant, angle, snr, width=width, trials=trials)
                    cells.append(f"{e.mean():+.3f} / {e.std():.3f} / {c.mean():+.4f}")
                print(f"| {variant} | {width:g} | {snr:g} | " + " | ".join(cells) + " |")
    print()


def harp_image(shape=(2336, 3504), period=60.0, width=4.0, tilt=0.0087, seed=0):
    """Harp-like float32 image: dark strings of `width` every `period` px, noise sigma 1."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float32)
    phase = ((x - tilt * y) % period) - period / 2
    img = BACKGROUND - 150.0 * (ndtr((phase + width / 2) / BLUR) - ndtr((phase - width / 2) / BLUR))
    return (img + rng.normal(0.0, 1.0, shape)).astype(np.float32)


def timed(func, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = func()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), float(np.min(times)), out


def table_speed(repeat):
    img = harp_image()
    rows, cols = img.shape
    base, _, _ = timed(lambda: cv2.GaussianBlur(img, (9, 9), 1.0), repeat)
    canny_in = np.clip(img, 0, 255).astype(np.uint8)
    canny, _, _ = timed(lambda: cv2.Canny(canny_in, 20, 40), repeat)
    print(
        f"Speed on a {cols}x{rows} ({rows * cols / 1e6:.1f} Mpx) float32 harp-like image (58"
        f" strings of 4 px, noise 1), median / min of {repeat} runs\n"
    )
    print("| what | points | median s | min s | / GaussianBlur | / cv2.Canny (uint8) |")
    print("|---|---|---|---|---|---|")
    print(f"| cv2.GaussianBlur sigma 1 (baseline) | | {base:.3f} | | 1.0 | |")
    print(f"| cv2.Canny 3x3 Sobel, uint8 (baseline) | | {canny:.3f} | | {canny / base:.1f} | 1.0 |")
    for variant in VARIANTS:
        med, best, edges = timed(lambda v=variant: devernay(img, variant=v), repeat)
        n_chains = len(chains(edges))
        print(
            f"| devernay variant={variant} | {len(edges)} ({n_chains} chains) | {med:.3f} |"
            f" {best:.3f} | {med / base:.1f} | {med / canny:.1f} |"
        )
    print()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer trials and runs")
    args = parser.parse_args(argv)
    trials = 4 if args.quick else 12
    table_steps(trials)
    table_bars(trials)
    table_speed(3 if args.quick else 9)


if __name__ == "__main__":
    main()
