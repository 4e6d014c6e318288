"""Tests of the synthetic harp renderer against its analytic ground truth."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import tifffile
from scipy.special import ndtr

from calharp.cli import main
from calharp.synth import (
    SCHEMA,
    HarpScene,
    Look,
    Props,
    RadialLens,
    Strings,
    edge_truth_distance,
    ideal_map,
    render,
)

LENSES = [
    RadialLens.for_image(1600, 1200, k1=-0.08),
    RadialLens.for_image(1600, 1200, k1=0.05, k2=0.01),
    RadialLens.for_image(1600, 1200, k1=-0.05, k2=0.004, k3=-0.001, p1=1e-3, p2=-5e-4),
    RadialLens(791.3, 612.7, k1=0.02, r_norm=500.0),
]


def _random_points(rng: np.random.Generator, n: int, w: int, h: int) -> np.ndarray:
    return np.stack([rng.uniform(-2, w + 1, n), rng.uniform(-2, h + 1, n)], axis=1)


@pytest.mark.parametrize("lens", LENSES)
def test_lens_round_trip(lens: RadialLens) -> None:
    rng = np.random.default_rng(3)
    p = _random_points(rng, 5000, 1600, 1200)
    assert np.abs(lens.distort(lens.undistort(p)) - p).max() < 1e-9
    assert np.abs(lens.undistort(lens.distort(p)) - p).max() < 1e-9


def test_identity_lens_and_centre_fixed() -> None:
    lens = RadialLens.for_image(640, 480)
    p = _random_points(np.random.default_rng(0), 100, 640, 480)
    np.testing.assert_array_equal(lens.distort(p), p)
    barrel = RadialLens.for_image(640, 480, k1=-0.1)
    np.testing.assert_allclose(barrel.distort(np.array([[319.5, 239.5]])), [[319.5, 239.5]])


@pytest.mark.parametrize("lens", LENSES[2:])
def test_jacobian_matches_finite_differences(lens: RadialLens) -> None:
    p = _random_points(np.random.default_rng(1), 50, 1600, 1200)
    h = 1e-4
    num = np.stack(
        [(lens.distort(p + [h, 0]) - lens.distort(p - [h, 0])) / (2 * h),
         (lens.distort(p + [0, h]) - lens.distort(p - [0, h])) / (2 * h)], axis=-1)
    np.testing.assert_allclose(lens.jacobian(p), num, atol=1e-8)


def test_undistort_raises_where_the_lens_folds() -> None:
    lens = RadialLens.for_image(1600, 1200, k1=-0.5)  # photo radius <= 0.544 r_norm
    far = np.array([[0.0, 0.0], [799.5, 599.5]])
    with pytest.raises(ValueError, match="not invertible"):
        lens.undistort(far)
    q = lens.undistort(far, strict=False)
    assert np.isnan(q[0]).all() and np.allclose(q[1], [799.5, 599.5])


@pytest.mark.parametrize("shift", [-40.0, -3.0, 25.0])
@pytest.mark.parametrize("k2", [0.0, 0.01])
def test_for_corner_shift(shift: float, k2: float) -> None:
    w, h = 3504, 2336
    lens = RadialLens.for_corner_shift(w, h, shift, k2=k2)
    assert np.sign(lens.k1) == np.sign(shift) or k2 != 0
    assert lens.r_norm == pytest.approx(math.hypot(w, h) / 2)
    c = np.array([lens.cx, lens.cy])
    for corner in ([0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]):
        q = np.array([corner], dtype=float)
        moved = np.hypot(*(lens.distort(q) - c)[0]) - np.hypot(*(q - c)[0])
        assert moved == pytest.approx(shift, abs=1e-9)
        # radial: the corner moves along its ray
        d = lens.distort(q)[0] - c
        assert abs(d[0] * (q[0, 1] - c[1]) - d[1] * (q[0, 0] - c[0])) < 1e-6


def test_ideal_map_error_is_below_1e4_px() -> None:
    w, h = 1000, 700
    rng = np.random.default_rng(2)
    for lens in (RadialLens.for_corner_shift(w, h, -40.0),
                 RadialLens.for_image(w, h, k1=0.05, k2=-0.02, p1=2e-3, p2=1e-3)):
        xi, yi = ideal_map(lens, w, h)
        cols, rows = rng.integers(0, w, 4000), rng.integers(0, h, 4000)
        exact = lens.undistort(np.stack([cols, rows], axis=1).astype(float))
        err = np.hypot(xi[rows, cols] - exact[:, 0], yi[rows, cols] - exact[:, 1])
        assert err.max() < 1e-4


def _bar(d: np.ndarray, w: float, s: float) -> np.ndarray:
    return ndtr((d + w / 2) / s) - ndtr((d - w / 2) / s)


def test_undistorted_profile_matches_analytic_bar() -> None:
    harp = render(HarpScene(400, 120, Strings(n_strings=5, string_width_px=3.3),
                            look=Look(background=210, contrast=150, noise=0, blur=0.8,
                                      bit_depth=16)))
    img = harp.image.astype(float) * (255.0 / 65535.0)
    s = math.sqrt(0.8**2 + 1 / 12)
    x = np.arange(400, dtype=float)
    expected = np.full_like(x, 210.0)
    for st in harp.strings:
        assert st.normal == (1.0, 0.0)
        expected -= 150.0 * _bar(x - st.c_px, 3.3, s)
    # every row is the same analytic profile, up to 16-bit rounding
    assert np.abs(img - expected[None, :]).max() < 0.6 * 255 / 65535
    # the string centres by centroid of darkness, at the right sub-pixel place
    for st in harp.strings:
        lo, hi = int(st.c_px) - 8, int(st.c_px) + 9
        dark = 210.0 - img[60, lo:hi]
        centroid = float(np.sum(dark * x[lo:hi]) / np.sum(dark))
        assert centroid == pytest.approx(st.c_px, abs=2e-3)
    spacing = np.diff([st.c_px for st in harp.strings])
    np.testing.assert_allclose(spacing, 399.0 / 5)  # pixel-centre extent / n_strings


def _crossing(profile: np.ndarray, level: float, guess: float) -> float:
    """Sub-pixel position near ``guess`` where ``profile`` crosses ``level`` (linear)."""
    i0 = int(math.floor(guess)) - 2
    seg = profile[i0:i0 + 6] - level
    sign = np.flatnonzero(np.sign(seg[:-1]) != np.sign(seg[1:]))
    assert sign.size == 1
    j = int(sign[0])
    return i0 + j + seg[j] / (seg[j] - seg[j + 1])


@pytest.mark.parametrize("angle", [0.0, 15.0, -30.0])
def test_truth_polylines_lie_at_half_contrast(angle: float) -> None:
    harp = render(HarpScene(640, 480, Strings(n_strings=6, angle_deg=angle, string_width_px=5.0),
                            look=Look(noise=0, blur=1.0, bit_depth=16)).with_corner_shift(-12))
    img = harp.image.astype(float) * (255.0 / 65535.0)
    half = 200.0 - 100.0 / 2
    assert len(harp.edges) >= 10
    checked = 0
    for edge in harp.edges:
        pts = edge.points
        assert np.all(np.diff(pts[:, 1]) > 0)  # ordered along +y for these angles
        for row in np.linspace(pts[0, 1] + 2, pts[-1, 1] - 2, 5).round().astype(int):
            x_true = np.interp(row, pts[:, 1], pts[:, 0])
            if not 4 < x_true < img.shape[1] - 5:
                continue
            x_img = _crossing(img[row], half, x_true)
            assert x_img == pytest.approx(x_true, abs=0.05)
            checked += 1
    assert checked >= 50


def test_horizontal_strings_and_polarity() -> None:
    harp = render(HarpScene(300, 400, Strings(n_strings=4, angle_deg=90),
                            look=Look(noise=0)).with_corner_shift(5))
    img = harp.image.astype(float)
    for edge in harp.edges:
        a, b, _ = edge.line
        assert a == 0.0 and b == 1.0
        x, y = edge.points[len(edge.points) // 2]
        col = int(round(x))
        # intensity increases along +n = +y across a polarity +1 edge
        step = img[int(round(y)) + 3, col] - img[int(round(y)) - 3, col]
        assert np.sign(step) == edge.polarity
        assert np.all(np.diff(edge.points[:, 0]) < 0)  # ordered along (-b, a) = -x


def test_edge_truth_distance_recovers_known_offsets() -> None:
    harp = render(HarpScene(800, 600, Strings(n_strings=4, angle_deg=25),
                            look=Look(noise=0)).with_corner_shift(-30))
    edge = harp.edges[3]
    t = np.linspace(*edge.t_range, 40)
    on = edge.curve(t)
    tangent = edge.lens.jacobian(edge.ideal_point(t)) @ edge.direction
    normal = np.stack([tangent[:, 1], -tangent[:, 0]], 1)
    normal /= np.hypot(*normal.T)[:, None]
    offsets = np.linspace(-3, 3, 40)
    dist, foot = edge_truth_distance(on + offsets[:, None] * normal, edge)
    np.testing.assert_allclose(dist, offsets, atol=1e-9)
    np.testing.assert_allclose(foot, on, atol=1e-8)
    # the dense polyline is on the curve, and the normal's sign follows (a, b)
    d0, _ = edge_truth_distance(edge.points[::50], edge)
    assert np.abs(d0).max() < 1e-9
    a, b, _ = edge.line
    assert float(normal[20] @ [a, b]) > 0.99


@pytest.mark.parametrize("k1", [-0.12, 0.15])
def test_polyline_spacing_and_clipping(k1: float) -> None:
    harp = render(HarpScene(500, 400, Strings(n_strings=7, angle_deg=40),
                            lens=RadialLens.for_image(500, 400, k1=k1), look=Look(noise=0),
                            margin_px=3))
    for edge in harp.edges:
        seg = np.hypot(*np.diff(edge.points, axis=0).T)
        assert seg.max() <= 0.25
        assert edge.points.min() >= 3 and edge.points[:, 0].max() <= 496
        assert edge.points[:, 1].max() <= 396
        assert edge.length_px >= 20


def test_true_straightness() -> None:
    straight = render(HarpScene(600, 400, Strings(n_strings=5), look=Look(noise=0)))
    assert max(e.rms_px for e in straight.edges) < 1e-9
    curved = render(HarpScene(600, 400, Strings(n_strings=5),
                              look=Look(noise=0)).with_corner_shift(-20))
    rms = np.array([e.rms_px for e in curved.edges])
    ptp = np.array([e.ptp_px for e in curved.edges])
    assert rms.max() > 0.5 and np.all(ptp >= rms)
    # the middle string passes through the centre: straight; outer ones bend most
    middle = [e for e in curved.edges if e.string == 2]
    outer = [e for e in curved.edges if e.string == 0]
    assert max(e.rms_px for e in middle) < 0.05 < min(e.rms_px for e in outer)


def test_noise_std_and_seed() -> None:
    scene = HarpScene(400, 300, Strings(n_strings=3), look=Look(bit_depth=16))
    clean = render(scene.with_look(noise=0)).image.astype(float)
    noisy = render(scene.with_look(noise=3.0, seed=7)).image.astype(float)
    diff = (noisy - clean) * (255.0 / 65535.0)
    assert diff.std() == pytest.approx(3.0, rel=0.02)
    assert abs(diff.mean()) < 0.05
    again = render(scene.with_look(noise=3.0, seed=7)).image
    other = render(scene.with_look(noise=3.0, seed=8)).image
    np.testing.assert_array_equal(again, noisy.astype(np.uint16))
    assert np.any(other != again)


def test_16_bit_keeps_precision() -> None:
    im8 = render(HarpScene(300, 200, Strings(n_strings=3), look=Look(noise=0))).image
    im16 = render(HarpScene(300, 200, Strings(n_strings=3), look=Look(noise=0, bit_depth=16))).image
    assert im8.dtype == np.uint8 and im16.dtype == np.uint16
    assert np.abs(im16 / 257.0 - im8).max() <= 0.5 + 1e-3
    assert np.mean(im16 % 257 != 0) > 0.01  # values between the 8-bit levels


def test_colour_luminance_equals_gray() -> None:
    gray = render(HarpScene(300, 200, Strings(n_strings=3),
                            look=Look(noise=1.0))).image.astype(float)
    rgb = render(HarpScene(300, 200, Strings(n_strings=3), look=Look(noise=1.0, colour=True))).image
    assert rgb.shape == (200, 300, 3) and rgb.dtype == np.uint8
    luma = rgb.astype(float) @ [0.299, 0.587, 0.114]
    assert np.abs(luma - gray).max() < 1.0
    assert rgb[..., 2].mean() > rgb[..., 1].mean() > rgb[..., 0].mean()  # light blue


def test_vignetting_ring_and_frame() -> None:
    harp = render(HarpScene(600, 400, Strings(n_strings=6),
                            look=Look(noise=0, vignetting=0.4, ring_radius_frac=0.9),
                            props=Props(frame=True, frame_px=30)))
    img = harp.image.astype(float)
    assert img[0, 0] == 0  # outside the image circle
    assert img[200, 15] == pytest.approx(100 * (1 - 0.4 * (284.5 / 360.2) ** 2), abs=1)
    centre = img[190:210, 280:320].max()
    assert centre == pytest.approx(200, abs=1)
    r_ring = 0.9 * math.hypot(299.5, 199.5)
    for edge in harp.edges:
        r = np.hypot(edge.points[:, 0] - 299.5, edge.points[:, 1] - 199.5)
        assert r.max() <= r_ring - 4
        assert edge.points[:, 1].min() >= 30 + 4 and edge.points[:, 1].max() <= 369 - 4


def test_invalid_parameters() -> None:
    with pytest.raises(ValueError, match="bit_depth"):
        render(HarpScene(100, 100, look=Look(bit_depth=12)))
    with pytest.raises(ValueError, match="vignetting"):
        render(HarpScene(100, 100, look=Look(vignetting=1.0)))
    with pytest.raises(ValueError, match="spacing"):
        render(HarpScene(100, 100, Strings(spacing_px=3.0)))


def test_truth_dict_is_json() -> None:
    harp = render(HarpScene(400, 300, Strings(n_strings=4)).with_corner_shift(-8))
    truth = json.loads(json.dumps(harp.truth_dict()))
    assert truth["schema"] == SCHEMA
    assert (truth["width_px"], truth["height_px"]) == (400, 300)
    assert truth["lens"]["k1"] == harp.lens.k1
    assert len(truth["edges"]) == len(harp.edges) == 8
    e = truth["edges"][0]
    poly = np.array(e["polyline_px"])
    seg = np.hypot(*np.diff(poly, axis=0).T)
    assert 0.5 < np.median(seg) <= 1.05
    np.testing.assert_allclose(poly[[0, -1]], harp.edges[0].points[[0, -1]], atol=1e-6)
    assert e["straightness_rms_px"] == harp.edges[0].rms_px


def test_cli_writes_png_and_truth(tmp_path, capsys) -> None:
    out, truth = tmp_path / "harp.png", tmp_path / "harp.json"
    rc = synth_main([str(out), "--truth", str(truth), "--width", "320", "--height", "240",
                     "--strings", "4", "--corner-shift", "-6", "--angle", "10"])
    assert rc == 0
    img = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert img.shape == (240, 320) and img.dtype == np.uint8
    data = json.loads(truth.read_text())
    assert data["schema"] == SCHEMA and data["params"]["angle_deg"] == 10
    assert "corner-shift" in data["provenance"]["command"]
    assert capsys.readouterr().out.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["harp.json", "harp.png"]


@pytest.mark.parametrize("ext", [".tif", ".png"])
def test_cli_16_bit_colour(tmp_path, ext: str) -> None:
    out = tmp_path / ("harp" + ext)
    rc = synth_main([str(out), "--width", "200", "--height", "150", "--strings", "3",
                     "--bit-depth", "16", "--colour", "--noise", "0"])
    assert rc == 0
    if ext == ".tif":
        img = tifffile.imread(out)
    else:
        img = cv2.cvtColor(cv2.imread(str(out), cv2.IMREAD_UNCHANGED), cv2.COLOR_BGR2RGB)
    assert img.shape == (150, 200, 3) and img.dtype == np.uint16
    assert img[75, 0, 2] > img[75, 0, 0]  # blue tint, in RGB order


@pytest.mark.parametrize("argv", [
    ["x.png", "--bit-depth", "12"],
    ["x.png", "--vignetting", "1.5"],
    ["x.jpg"],
    ["x.png", "--noise"],
    [],
])
def test_cli_usage_errors(tmp_path, capsys, argv) -> None:
    argv = [str(tmp_path / a) if a.startswith("x.") else a for a in argv]
    assert synth_main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("calharp synth: error:") and err.count("\n") == 1
    assert not list(tmp_path.iterdir())


def test_cli_help(capsys) -> None:
    assert synth_main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "half contrast" in out and "``" not in out  # a manual, not a docstring


def synth_main(argv: list[str]) -> int:
    return main(["synth", *argv])


def test_scene_helpers_change_one_part_of_the_scene():
    """with_corner_shift gives the scene the lens of that corner shift (recorded in the truth);
    with_strings and with_look replace fields of one part and keep the rest."""
    from calharp.synth import lens_for

    base = HarpScene(320, 240, Strings(n_strings=5, angle_deg=20.0),
                     look=Look(contrast=80.0, noise=2.0, vignetting=0.2, seed=4),
                     props=Props(corner_frame_px=30.0))
    bent = base.with_corner_shift(-6.0)
    assert bent.lens == RadialLens.for_corner_shift(320, 240, -6.0) == lens_for(
        320, 240, corner_shift_px=-6.0)
    assert bent.corner_shift_px == -6.0 and bent.strings == base.strings
    assert bent.with_corner_shift(-6.0, k2=0.01).lens.k2 == 0.01
    harp = render(bent)
    corner = np.array([[0.0, 0.0]])
    shift = np.hypot(*(harp.lens.distort(corner) - [159.5, 119.5])[0]) - np.hypot(159.5, 119.5)
    assert shift == pytest.approx(-6.0, abs=1e-9)
    assert harp.truth_dict()["params"]["corner_shift_px"] == -6.0
    turned = bent.with_strings(angle_deg=30.0).with_look(seed=5)
    assert turned.strings == Strings(n_strings=5, angle_deg=30.0)
    assert turned.look == Look(contrast=80.0, noise=2.0, vignetting=0.2, seed=5)
    assert (turned.lens, turned.props) == (bent.lens, bent.props)
    assert render(HarpScene(64, 48, Strings(2), look=Look(noise=0))).lens.k1 == 0.0
    with pytest.raises(ValueError, match="n_strings should be >= 1"):
        render(HarpScene(64, 48, Strings(0)))
