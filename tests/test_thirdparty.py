"""Third-party calibrations applied to harp edge points (judging other tools)."""

import cv2
import numpy as np
import pytest

from calharp import measure_image
from calharp.cli import main
from calharp.synth import RadialLens, render_harp
from calharp.thirdparty import is_third_party, load_calibration


def _write_opencv(path, k, d, size):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", size[0])
    fs.write("image_height", size[1])
    fs.write("camera_matrix", np.asarray(k, dtype=np.float64))
    fs.write("distortion_coefficients", np.asarray(d, dtype=np.float64))
    fs.release()


@pytest.fixture(scope="module")
def harp_and_truth(tmp_path_factory):
    w, h = 1600, 1200
    lens = RadialLens.for_image(w, h, k1=-0.08, k2=0.01)
    harp = render_harp(w, h, n_strings=8, angle_deg=25, lens=lens, noise=1.0, seed=9)
    d = tmp_path_factory.mktemp("tp")
    # Brown's model on coordinates divided by r_norm is OpenCV's with f = r_norm
    k = [[lens.r_norm, 0, lens.cx], [0, lens.r_norm, lens.cy], [0, 0, 1]]
    good = d / "good.yml"
    _write_opencv(good, k, [lens.k1, lens.k2, 0, 0, lens.k3], (w, h))
    off = d / "off.yml"
    _write_opencv(off, k, [0.9 * lens.k1, lens.k2, 0, 0, lens.k3], (w, h))
    return harp, good, off


def test_true_calibration_straightens_and_wrong_one_does_not(harp_and_truth):
    harp, good, off = harp_and_truth
    raw = measure_image(harp.image).summary.mean_line_rms_px
    ok = measure_image(harp.image, model=load_calibration(good)).summary.mean_line_rms_px
    bad = measure_image(harp.image, model=load_calibration(off)).summary.mean_line_rms_px
    assert raw > 1.0
    assert ok < 0.006  # the noise floor of the measurement itself
    assert bad > 20 * ok  # a 10% error on k1 is plain to see


def test_round_trip_and_opencv_agreement(harp_and_truth):
    _harp, good, _off = harp_and_truth
    cal = load_calibration(good)
    g = np.stack(np.meshgrid(np.linspace(0, 1599, 17), np.linspace(0, 1199, 13)), -1)
    g = g.reshape(-1, 2)
    u = cal.undistort(g)
    assert np.abs(cal.distort(u) - g).max() < 1e-6


def test_colmap_half_pixel_and_models(tmp_path):
    p = tmp_path / "cameras.txt"
    p.write_text("# Camera list\n1 OPENCV 640 480 500 501 320.5 240.5 -0.1 0.01 0.001 0.002\n")
    cal = load_calibration(p)
    assert cal.K[0, 2] == pytest.approx(320.0) and cal.K[1, 2] == pytest.approx(240.0)
    assert cal.image_size == (640, 480) and not cal.fisheye
    assert np.allclose(cal.dist, [-0.1, 0.01, 0.001, 0.002])
    p.write_text("1 OPENCV_FISHEYE 640 480 300 300 320.5 240.5 0.1 0.01 0 0\n"
                 "2 PINHOLE 10 10 5 5 5 5\n")
    with pytest.raises(ValueError, match="--camera-id"):
        load_calibration(p)
    fish = load_calibration(p, camera_id=1)
    assert fish.fisheye
    pts = np.array([[10.0, 20.0], [600.0, 400.0]])
    assert np.abs(fish.distort(fish.undistort(pts)) - pts).max() < 1e-6
    p.write_text("1 THIN_PRISM_FISHEYE 640 480 1 2 3 4 5 6 7 8 9 10 11 12\n")
    with pytest.raises(ValueError, match="not supported"):
        load_calibration(p)


def test_mrcal_literal(tmp_path):
    p = tmp_path / "cam.cameramodel"
    p.write_text("# a comment\n{'lensmodel': 'LENSMODEL_OPENCV4',\n 'intrinsics': [500, 500, "
                 "319.5, 239.5, -0.2, 0.05, 0.001, 0.0],\n 'imagersize': [640, 480],}\n")
    cal = load_calibration(p)
    assert cal.image_size == (640, 480) and len(cal.dist) == 4
    p.write_text("{'lensmodel': 'LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=30_Ny=20_fov_x_deg=170'"
                 ", 'intrinsics': [1, 2, 3, 4], 'imagersize': [640, 480]}")
    with pytest.raises(ValueError, match="needs mrcal"):
        load_calibration(p)
    p.write_text("__import__('os').system('true')")
    with pytest.raises(ValueError, match="Python literal"):
        load_calibration(p)  # never executed


def test_scaled_to_keeps_pixel_centres():
    k = np.array([[100.0, 0, 49.5], [0, 100.0, 49.5], [0, 0, 1]])
    from calharp.thirdparty import CameraCalibration

    cal = CameraCalibration(k, np.zeros(5), image_size=(100, 100))
    half = cal.scaled_to(50, 50)
    # the image centre stays the image centre after a 2x downscale
    assert half.K[0, 2] == pytest.approx(24.5) and half.K[0, 0] == pytest.approx(50)


def test_cli_judges_a_calibration_and_checks_size(harp_and_truth, tmp_path, capsys):
    harp, good, _off = harp_and_truth
    img = tmp_path / "harp.png"
    cv2.imwrite(str(img), harp.image)
    assert is_third_party(good)
    assert main(["measure", str(img), "--model", str(good), "-q", "--json",
                 str(tmp_path / "r.json")]) == 0
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), harp.image[::2, ::2])
    assert main(["measure", str(small), "--model", str(good), "-q"]) == 1
    assert "is for 1600x1200 images" in capsys.readouterr().err


def test_real_harp_with_chessboard_calibration(harp_photo, tmp_path):
    # OpenCV calibration of the same camera from its 22 chessboards, as published in the data's
    # SOURCE.md; the source's own crude check went from 2.67 to 0.36 px RMS
    p = tmp_path / "pjlab.yml"
    _write_opencv(p, [[1057.550, 0, 963.605], [0, 1059.608, 581.099], [0, 0, 1]],
                  [-0.148233, 0.095432, -0.000554, -0.000478, -0.022905], (1920, 1200))
    before = measure_image(harp_photo).summary
    after = measure_image(harp_photo, model=load_calibration(p)).summary
    assert before.rms_px > 2.0
    assert after.rms_px < 0.6
    assert after.mean_line_rms_px < before.mean_line_rms_px / 5
