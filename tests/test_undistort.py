"""Resampling photos into the corrected image."""

import numpy as np
import pytest
from scipy import ndimage

from calharp.models import RadialModel
from calharp.undistort import output_frame, undistort_image, undistort_maps

SIZE = (900, 600)
MODEL = RadialModel(SIZE, [0.03, 0.005], centre=(460.0, 290.0))  # corners move ~16 px
EDGE_WIDTH = 1.2  # px, a sharp but not aliased edge


def pattern(q: np.ndarray) -> np.ndarray:
    """Smooth edges along straight lines of the corrected image (two families)."""
    x, y = q[..., 0], q[..., 1]

    def edges(s, period):
        return np.tanh(np.sin(2 * np.pi * s / period) * period / (2 * np.pi) / EDGE_WIDTH)

    return 0.5 + 0.2 * edges(x, 97.0) + 0.2 * edges(0.6 * x + 0.8 * y, 131.0)


def photo_of_pattern(model=MODEL) -> np.ndarray:
    w, h = model.image_size
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    p = np.column_stack([xx.ravel(), yy.ravel()])
    return pattern(model.undistort(p)).reshape(h, w)


@pytest.fixture(scope="module")
def photo():
    return photo_of_pattern()


def edge_position_error(result) -> np.ndarray:
    """|intensity error| / |gradient| on edge pixels: how far the edges moved, in px."""
    h, w = result.image.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    ref = pattern(np.stack([xx + result.offset[0], yy + result.offset[1]], -1))
    gy, gx = np.gradient(ref)
    grad = np.hypot(gx, gy)
    inner = ndimage.binary_erosion(result.valid, iterations=8)
    inner[:8], inner[-8:], inner[:, :8], inner[:, -8:] = False, False, False, False
    sel = inner & (grad > 0.1)
    assert sel.sum() > 5000
    img = result.image if result.image.ndim == 2 else result.image[..., 0]
    return np.abs(img - ref)[sel] / grad[sel]


@pytest.mark.parametrize("fit", ["same", "all", "valid"])
def test_edges_land_where_the_model_says(photo, fit):
    res = undistort_image(photo, MODEL, fit=fit)
    assert res.map_error_px < 1e-3
    err = edge_position_error(res)
    assert err.max() < 0.05
    assert np.sqrt(np.mean(err**2)) < 0.015


def test_frames(photo):
    (w, h), off = output_frame(MODEL, "all")
    corners = np.array([[0, 0], [899, 0], [0, 599], [899, 599]], float)
    q = MODEL.undistort(corners)
    assert (q[:, 0] >= off[0]).all() and (q[:, 0] <= off[0] + w - 1).all()
    assert (q[:, 1] >= off[1]).all() and (q[:, 1] <= off[1] + h - 1).all()
    res = undistort_image(photo, MODEL, fit="valid")
    assert res.valid.all()
    same = undistort_image(photo, MODEL, fit="same")
    assert same.image.shape == photo.shape and same.offset == (0.0, 0.0)
    # This lens's corrected photo is larger than the frame: "same" is all valid, "all" is not.
    assert same.valid.all()
    assert not undistort_image(photo, MODEL, fit="all").valid.all()


def test_maps_match_exact_distort():
    map_x, map_y, err = undistort_maps(MODEL, SIZE, (0.0, 0.0), grid_step=16)
    rng = np.random.default_rng(2)
    i, j = rng.integers(0, SIZE[1], 500), rng.integers(0, SIZE[0], 500)
    exact = MODEL.distort(np.column_stack([j, i]).astype(float))
    approx = np.column_stack([map_x[i, j], map_y[i, j]])
    assert np.abs(exact - approx).max() < 1e-3 and err < 1e-3


def test_dtype_and_channels(photo):
    img8 = np.clip(np.rint(photo * 255), 0, 255).astype(np.uint8)
    img16 = np.clip(np.rint(photo * 65535), 0, 65535).astype(np.uint16)
    rgb = np.stack([img16, img16 // 2, img16 // 4], axis=-1)
    out8 = undistort_image(img8, MODEL, order=3).image
    assert out8.dtype == np.uint8 and out8.shape == img8.shape
    out16 = undistort_image(rgb, MODEL, order=3).image
    assert out16.dtype == np.uint16 and out16.shape == rgb.shape
    single = undistort_image(rgb[..., 1], MODEL, order=3).image
    np.testing.assert_array_equal(out16[..., 1], single)
    # 16-bit keeps the precision: edges still land within a few hundredths of a pixel.
    res = undistort_image(img16.astype(np.float64) / 65535, MODEL)
    assert edge_position_error(res).max() < 0.05


def test_lanczos_runs_and_is_coarser(photo):
    spline = edge_position_error(undistort_image(photo, MODEL))
    lanczos = edge_position_error(undistort_image(photo, MODEL, method="lanczos4"))
    assert lanczos.max() < 0.15
    assert np.sqrt(np.mean(spline**2)) < np.sqrt(np.mean(lanczos**2))


def test_checks(photo):
    with pytest.raises(ValueError, match="model is for 900x600"):
        undistort_image(photo[:, :-1], MODEL)
    with pytest.raises(ValueError, match="fit should be"):
        undistort_image(photo, MODEL, fit="crop")


def test_outputs_planned_before_any_work(tmp_path):
    """plan_outputs: each photo's output in the folder, with the suffix; an output that is a
    photo, or that two photos share, is refused (OutputClash) naming both."""
    from calharp.errors import OutputClash
    from calharp.undistort import plan_outputs

    a, b = tmp_path / "d1" / "x.png", tmp_path / "d2" / "y.tif"
    assert plan_outputs([a, b], tmp_path / "out", suffix="_u") == [
        (a, tmp_path / "out" / "x_u.png"), (b, tmp_path / "out" / "y_u.tif")]
    with pytest.raises(OutputClash) as e:
        plan_outputs([a, tmp_path / "d2" / "x.png"], tmp_path / "out")
    assert (e.value.source, e.value.output, e.value.other) == (
        str(tmp_path / "d2" / "x.png"), str(tmp_path / "out" / "x.png"), str(a))
    with pytest.raises(OutputClash) as e:  # the photos' own folder, no suffix
        plan_outputs([a], tmp_path / "d1")
    assert e.value.other is None and e.value.output == str(a)
    assert plan_outputs([a], tmp_path / "d1", suffix="_u") == [(a, tmp_path / "d1" / "x_u.png")]
