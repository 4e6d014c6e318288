"""Other tools' calibration files (calharp.models.formats): each reader against its reference
formula or library, round trips through the writers, detection by content, hardening against bad
files, and third-party calibrations applied to harp edge points (judging other tools)."""

import ast
import math
import re

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from calharp import measure_image
from calharp.cli import main
from calharp.io import InputError
from calharp.models.compare import apply_homography, fit_homography
from calharp.models.formats import (
    CameraCalibration,
    DiscorpyCamera,
    FOVCamera,
    is_third_party,
    load_calibration,
    parse_calibration,
    write_calibration,
)
from calharp.synth import HarpScene, Look, RadialLens, Strings, render

W, H = 1000, 750
RNG = np.random.default_rng(12)
CRIT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


def _points(n=200, margin=0.0):
    return np.column_stack([RNG.uniform(-margin, W - 1 + margin, n),
                            RNG.uniform(-margin, H - 1 + margin, n)])


# ----------------------------------------------------------------------------------------------
# COLMAP: its camera models written out independently (COLMAP's camera_models.h, in normalised
# coordinates u, v; its pixel grid puts the centre of the top-left pixel at (0.5, 0.5))
# ----------------------------------------------------------------------------------------------
def colmap_distortion(model, extra, u, v):
    r2 = u * u + v * v
    if model == "SIMPLE_RADIAL":
        (k,) = extra
        return u * k * r2, v * k * r2
    if model == "RADIAL":
        k1, k2 = extra
        rad = k1 * r2 + k2 * r2 * r2
        return u * rad, v * rad
    if model in ("OPENCV", "FULL_OPENCV"):
        if model == "OPENCV":
            k1, k2, p1, p2 = extra
            k3 = k4 = k5 = k6 = 0.0
        else:
            k1, k2, p1, p2, k3, k4, k5, k6 = extra
        rad = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
        du = u * rad + 2 * p1 * u * v + p2 * (r2 + 2 * u * u) - u
        dv = v * rad + 2 * p2 * u * v + p1 * (r2 + 2 * v * v) - v
        return du, dv
    if model == "OPENCV_FISHEYE":
        k1, k2, k3, k4 = extra
        r = np.sqrt(r2)
        th = np.arctan(r)
        t2 = th * th
        thd = th * (1 + k1 * t2 + k2 * t2**2 + k3 * t2**3 + k4 * t2**4)
        return u * thd / r - u, v * thd / r - v
    if model == "FOV":
        (omega,) = extra
        r = np.sqrt(r2)
        factor = np.arctan(r * 2 * np.tan(omega / 2)) / (r * omega)
        return u * factor - u, v * factor - v
    raise AssertionError(model)


def colmap_world_to_image(model, params, u, v):
    """COLMAP's WorldToImage: normalised (u, v) -> COLMAP pixel coordinates."""
    if model in ("SIMPLE_RADIAL", "RADIAL"):
        f, cx, cy, *extra = params
        fx = fy = f
    else:
        fx, fy, cx, cy, *extra = params
    du, dv = colmap_distortion(model, extra, u, v)
    return fx * (u + du) + cx, fy * (v + dv) + cy


COLMAP_CASES = {
    "SIMPLE_RADIAL": [900.0, 500.3, 376.1, -0.08],
    "RADIAL": [900.0, 500.3, 376.1, -0.08, 0.01],
    "OPENCV": [905.0, 902.0, 497.2, 371.9, -0.1, 0.02, 0.001, -0.0007],
    "FULL_OPENCV": [905.0, 902.0, 497.2, 371.9, -0.1, 0.02, 0.001, -0.0007, 0.003, 0.05, 0.002,
                    0.0001],
    "OPENCV_FISHEYE": [600.0, 601.0, 500.7, 374.2, 0.05, -0.01, 0.002, -0.0003],
    "FOV": [700.0, 701.0, 500.2, 375.9, 0.9],
}


@pytest.mark.parametrize("model", sorted(COLMAP_CASES))
def test_colmap_models_agree_with_colmap_formulas(model, tmp_path):
    params = COLMAP_CASES[model]
    path = tmp_path / "cameras.txt"
    path.write_text("# Camera list with one line of data per camera:\n"
                    f"7 {model} {W} {H} " + " ".join(repr(v) for v in params) + "\n")
    cam = load_calibration(path)
    assert cam.image_size == (W, H) and cam.meta["camera_id"] == 7
    # ideal pinhole pixels in calharp's convention -> the normalised coordinates COLMAP uses
    q = _points()
    k = cam.K
    u = (q[:, 0] - k[0, 2]) / k[0, 0]
    v = (q[:, 1] - k[1, 2]) / k[1, 1]
    x, y = colmap_world_to_image(model, params, u, v)
    expected = np.column_stack([x, y]) - 0.5  # COLMAP's pixel grid -> calharp's
    assert np.abs(cam.distort(q) - expected).max() < 1e-6
    assert np.abs(cam.undistort(expected) - q).max() < 1e-6
    # principal point: COLMAP's minus half a pixel, exactly
    cx_colmap = params[1] if model in ("SIMPLE_RADIAL", "RADIAL") else params[2]
    assert k[0, 2] == cx_colmap - 0.5
    # written back, the file holds the same model and numbers
    out = tmp_path / "back.txt"
    write_calibration(cam, out, "colmap")
    row = [ln for ln in out.read_text().splitlines() if not ln.startswith("#")][0].split()
    assert row[1] == model and [int(row[2]), int(row[3])] == [W, H]
    assert [float(t) for t in row[4:]] == params
    again = load_calibration(out)
    assert np.array_equal(again.K, cam.K)
    if isinstance(cam, CameraCalibration):
        assert np.array_equal(again.dist, cam.dist)
    else:
        assert again.omega == cam.omega


# ----------------------------------------------------------------------------------------------
# ROS camera_info
# ----------------------------------------------------------------------------------------------
ROS_CASES = {
    "plumb_bob": [-0.21, 0.034, 0.0011, -0.0007, 0.012],
    "rational_polynomial": [-0.21, 0.034, 0.0011, -0.0007, 0.012, 0.05, 0.002, 0.0004],
    "equidistant": [0.05, -0.01, 0.002, -0.0003],
}


def _ros_yaml(model, d, k=(812.5, 0.0, 501.25, 0.0, 815.0, 372.75, 0.0, 0.0, 1.0)):
    return (f"image_width: {W}\nimage_height: {H}\ncamera_name: narrow_stereo\n"
            f"camera_matrix:\n  rows: 3\n  cols: 3\n  data: {list(k)}\n"
            f"distortion_model: {model}\n"
            f"distortion_coefficients:\n  rows: 1\n  cols: {len(d)}\n  data: {list(d)}\n"
            "rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n"
            "projection_matrix:\n  rows: 3\n  cols: 4\n"
            "  data: [812.5, 0, 501.25, 0, 0, 815.0, 372.75, 0, 0, 0, 1, 0]\n")


@pytest.mark.parametrize("model", sorted(ROS_CASES))
def test_ros_camera_info_agrees_with_opencv(model, tmp_path):
    d = np.array(ROS_CASES[model])
    path = tmp_path / "camera.yaml"
    path.write_text(_ros_yaml(model, ROS_CASES[model]))
    cam = load_calibration(path)
    k = np.array([[812.5, 0, 501.25], [0, 815.0, 372.75], [0, 0, 1]])
    assert cam.fisheye == (model == "equidistant") and cam.image_size == (W, H)
    p = _points().reshape(-1, 1, 2)
    if cam.fisheye:
        ref = cv2.fisheye.undistortPoints(p, k, d, P=k, criteria=CRIT)
    else:
        ref = cv2.undistortPoints(p, k, d, P=k, criteria=CRIT)
    assert np.abs(cam.undistort(p.reshape(-1, 2)) - ref.reshape(-1, 2)).max() < 1e-6
    out = tmp_path / "back.yaml"
    write_calibration(cam, out, "ros")
    again = load_calibration(out)
    assert np.array_equal(again.K, cam.K) and np.array_equal(again.dist, cam.dist)
    assert again.fisheye == cam.fisheye and again.meta["ros_model"] == model


# ----------------------------------------------------------------------------------------------
# OpenCV fisheye, mrcal
# ----------------------------------------------------------------------------------------------
def test_opencv_fisheye_agrees_with_kannala_brandt(tmp_path):
    k = np.array([[600.0, 0, 499.3], [0, 602.0, 376.8], [0, 0, 1]])
    d = np.array([0.05, -0.01, 0.002, -0.0003])
    cam = CameraCalibration(k, d, True, (W, H))
    path = tmp_path / "fish.yml"
    write_calibration(cam, path, "opencv")
    back = load_calibration(path)
    assert back.fisheye and np.array_equal(back.K, k) and np.array_equal(back.dist, d)
    q = _points()
    x = (q[:, 0] - k[0, 2]) / k[0, 0]
    y = (q[:, 1] - k[1, 2]) / k[1, 1]
    r = np.hypot(x, y)
    th = np.arctan(r)
    thd = th * (1 + d[0] * th**2 + d[1] * th**4 + d[2] * th**6 + d[3] * th**8)
    expected = np.column_stack([k[0, 0] * x * thd / r + k[0, 2], k[1, 1] * y * thd / r + k[1, 2]])
    assert np.abs(back.distort(q) - expected).max() < 1e-6
    assert np.abs(back.undistort(expected) - q).max() < 1e-6


@pytest.mark.parametrize("n", [4, 5, 8, 12])
def test_mrcal_opencv_models(n, tmp_path):
    d = [-0.2, 0.03, 0.001, -0.0004, 0.01, 0.02, 0.001, 0.0002, 0.0003, -0.0001, 0.0002, 0.0001]
    intr = [811.0, 809.5, 500.2, 373.8, *d[:n]]
    path = tmp_path / "cam.cameramodel"
    path.write_text(f"# mrcal\n{{\n    'lensmodel':  'LENSMODEL_OPENCV{n}',\n"
                    "    # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....\n"
                    f"    'intrinsics': {intr!r},\n    'extrinsics': [0, 0, 0, 0, 0, 0],\n"
                    f"    'imagersize': [{W}, {H}],\n}}\n")
    cam = load_calibration(path)
    k = np.array([[811.0, 0, 500.2], [0, 809.5, 373.8], [0, 0, 1]])
    p = _points().reshape(-1, 1, 2)
    ref = cv2.undistortPoints(p, k, np.array(d[:n]), P=k, criteria=CRIT).reshape(-1, 2)
    assert np.abs(cam.undistort(p.reshape(-1, 2)) - ref).max() < 1e-6
    out = tmp_path / "back.cameramodel"
    write_calibration(cam, out, "mrcal")
    lit = ast.literal_eval(out.read_text())
    assert lit["lensmodel"] == f"LENSMODEL_OPENCV{n}" and lit["intrinsics"] == intr
    again = load_calibration(out)
    assert np.array_equal(again.K, cam.K) and np.array_equal(again.dist, cam.dist)


def test_mrcal_splined_refused_naming_the_model(shared_photo):
    path = shared_photo("mrcal_figueroa/splined-0.cameramodel")
    with pytest.raises(InputError, match="LENSMODEL_SPLINED_STEREOGRAPHIC is not supported"):
        load_calibration(path)
    cam = load_calibration(shared_photo("mrcal_figueroa/opencv8-0.cameramodel"))
    assert cam.image_size == (6016, 4016) and cam.K[0, 0] == pytest.approx(2073.872915)


# ----------------------------------------------------------------------------------------------
# discorpy
# ----------------------------------------------------------------------------------------------
# discorpy's own figures for the GoPro line pattern (4000x3000), from its documentation
GOPRO_CENTRE = (2004.2138466438653, 1525.2905119790387)
GOPRO_FACTORS = [1.00436507e00, 2.20747615e-05, -1.39181487e-07, 4.66637301e-11,
                 -5.39892968e-15]


def test_discorpy_backward_polynomial(tmp_path):
    path = tmp_path / "coefficients.txt"
    path.write_text(f"xcenter = {GOPRO_CENTRE[0]}\nycenter = {GOPRO_CENTRE[1]}\n"
                    + "".join(f"factor{i} = {v}\n" for i, v in enumerate(GOPRO_FACTORS)))
    cam = load_calibration(path)
    assert isinstance(cam, DiscorpyCamera)
    rng = np.random.default_rng(3)
    q = np.column_stack([rng.uniform(0, 3999, 300), rng.uniform(0, 2999, 300)])
    # discorpy's backward model: x_d = c + (x_u - c) * sum_i k_i r_u^i, r_u in pixels
    xu, yu = q[:, 0] - GOPRO_CENTRE[0], q[:, 1] - GOPRO_CENTRE[1]
    ru = np.hypot(xu, yu)
    fact = sum(k * ru**i for i, k in enumerate(GOPRO_FACTORS))
    expected = np.column_stack([GOPRO_CENTRE[0] + fact * xu, GOPRO_CENTRE[1] + fact * yu])
    assert np.abs(cam.distort(q) - expected).max() < 1e-6
    assert np.abs(cam.undistort(expected) - q).max() < 1e-6
    out = tmp_path / "back.txt"
    write_calibration(cam, out, "discorpy")
    again = load_calibration(out)
    assert again.centre == cam.centre and np.array_equal(again.factors, cam.factors)
    # the JSON variant reads the same
    js = tmp_path / "coefficients.json"
    js.write_text(f'{{"xcenter": {GOPRO_CENTRE[0]!r}, "ycenter": {GOPRO_CENTRE[1]!r}, '
                  f'"list_fact": {GOPRO_FACTORS!r}}}')
    assert np.array_equal(load_calibration(js).factors, cam.factors)


# ----------------------------------------------------------------------------------------------
# detection by content, and the calharp / third-party split
# ----------------------------------------------------------------------------------------------
def test_detected_by_content_not_extension(tmp_path):
    ros = tmp_path / "calib.txt"  # a ROS file named .txt is not read as COLMAP
    ros.write_text(_ros_yaml("plumb_bob", ROS_CASES["plumb_bob"]))
    assert load_calibration(ros).meta["ros_model"] == "plumb_bob"
    dis = tmp_path / "coeffs.yml"
    dis.write_text("xcenter = 10.5\nycenter = 20.25\nfactor0 = 1.0\nfactor1 = 1e-6\n")
    assert isinstance(load_calibration(dis), DiscorpyCamera)
    col = tmp_path / "cameras.dat"
    col.write_text("1 PINHOLE 640 480 500 500 320 240\n")
    assert load_calibration(col).K[0, 2] == 319.5
    ocv = tmp_path / "calib.txt"
    write_calibration(CameraCalibration(np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]),
                                        np.zeros(5), image_size=(640, 480)),
                      tmp_path / "o.yml", "opencv")
    ocv.write_text((tmp_path / "o.yml").read_text())
    assert load_calibration(ocv).K[0, 0] == 500
    model = tmp_path / "model.yml"
    model.write_text('{"schema": "calharp.model/1", "type": "division"}')
    assert not is_third_party(model) and is_third_party(ocv)


BAD = {
    "empty": b"",
    "blank": b"   \n\n",
    "binary": bytes(range(256)) * 4,
    "latin1": "xcenter = 1\n\xe9".encode("latin-1"),
    "opencv syntax": b"%YAML:1.0\ncamera_matrix: !!opencv-matrix\n  rows: 3\n  cols: [\n",
    "opencv K as a string": b"%YAML:1.0\ncamera_matrix: \"500 0 320 0 500 240 0 0 1\"\n",
    "opencv K 2x2": (b"%YAML:1.0\ncamera_matrix: !!opencv-matrix\n  rows: 2\n  cols: 2\n"
                     b"  dt: d\n  data: [1., 0., 0., 1.]\n"),
    "opencv zero focal": (b"%YAML:1.0\ncamera_matrix: !!opencv-matrix\n  rows: 3\n  cols: 3\n"
                          b"  dt: d\n  data: [0., 0., 320., 0., 500., 240., 0., 0., 1.]\n"),
    "opencv nan focal": (b"%YAML:1.0\ncamera_matrix: !!opencv-matrix\n  rows: 3\n  cols: 3\n"
                         b"  dt: d\n  data: [.nan, 0., 320., 0., 500., 240., 0., 0., 1.]\n"),
    "opencv 3 coefficients": (b"%YAML:1.0\ncamera_matrix: !!opencv-matrix\n  rows: 3\n"
                              b"  cols: 3\n  dt: d\n  data: [500., 0., 320., 0., 500., 240., 0.,"
                              b" 0., 1.]\ndistortion_coefficients: !!opencv-matrix\n  rows: 3\n"
                              b"  cols: 1\n  dt: d\n  data: [0.1, 0.01, 0.]\n"),
    "colmap one token": b"1\n",
    "colmap no params": b"1 OPENCV 640 480\n",
    "colmap text param": b"1 PINHOLE 640 480 500 500 abc 240\n",
    "colmap inf focal": b"1 PINHOLE 640 480 inf 500 320 240\n",
    "colmap zero focal": b"1 SIMPLE_RADIAL 640 480 0 320 240 0.1\n",
    "colmap negative width": b"1 PINHOLE -640 480 500 500 320 240\n",
    "colmap unknown model": b"1 THIN_PRISM_FISHEYE 640 480 1 2 3 4 5 6 7 8 9 10 11 12\n",
    "mrcal imagersize 1": (b"{'lensmodel': 'LENSMODEL_OPENCV4', 'intrinsics': [500, 500, 320,"
                           b" 240, 0, 0, 0, 0], 'imagersize': [800]}"),
    "mrcal intrinsics text": b"{'lensmodel': 'LENSMODEL_OPENCV4', 'intrinsics': 'abc'}",
    "mrcal short": b"{'lensmodel': 'LENSMODEL_OPENCV8', 'intrinsics': [500, 500, 320, 240]}",
    "mrcal syntax": b"{'lensmodel': 'LENSMODEL_OPENCV4', 'intrinsics': [500, ",
    "mrcal code": b"{'lensmodel': __import__('os').system('true')}",
    "mrcal nan": (b"{'lensmodel': 'LENSMODEL_PINHOLE', 'intrinsics': [float('nan'), 1, 2, 3],"
                  b" 'imagersize': [8, 8]}"),
    "ros syntax": b"camera_matrix: [\n  data: {\n",
    "ros K string": b"camera_matrix: 500 0 320\ndistortion_model: plumb_bob\n",
    "ros K short": b"camera_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 2, 3]\n",
    "ros model": (b"camera_matrix:\n  rows: 3\n  cols: 3\n  data: [500, 0, 320, 0, 500, 240, 0, 0,"
                  b" 1]\ndistortion_model: kannala\n"),
    "ros zero focal": (b"camera_matrix:\n  rows: 3\n  cols: 3\n  data: [0, 0, 320, 0, 500, 240, 0,"
                       b" 0, 1]\n"),
    "discorpy missing centre": b"xcenter = 1\nfactor0 = 1\n",
    "discorpy gap": b"xcenter = 1\nycenter = 2\nfactor0 = 1\nfactor2 = 0.1\n",
    "discorpy text": b"xcenter = 1\nycenter = two\nfactor0 = 1\n",
    "discorpy zero": b"xcenter = 1\nycenter = 2\nfactor0 = 0\n",
    "json array": b"[1, 2, 3]",
    "prose": b"Hello, this is not a calibration.\n",
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_files_give_one_input_error_line(name, tmp_path):
    path = tmp_path / "bad.txt"
    path.write_bytes(BAD[name])
    with pytest.raises(InputError) as info:
        load_calibration(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(path)) and len(msg) < 400


def test_cli_reports_a_bad_model_in_one_line(tmp_path, capsys):
    img = tmp_path / "x.png"
    cv2.imwrite(str(img), np.full((64, 64), 128, np.uint8))
    bad = tmp_path / "cam.yml"
    bad.write_bytes(BAD["mrcal imagersize 1"])
    assert main(["measure", str(img), "--model", str(bad), "-q"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "imagersize" in err and "internal" not in err


# ----------------------------------------------------------------------------------------------
# property-based: random and mutated files never give anything but a camera or an InputError
# ----------------------------------------------------------------------------------------------
def _valid_files():
    k = np.array([[500.0, 0, 320], [0, 501, 240], [0, 0, 1]])
    cam = CameraCalibration(k, np.array([-0.1, 0.01, 0.001, 0.0, 0.002]), image_size=(640, 480))
    import tempfile
    from pathlib import Path

    from calharp.models.formats import colmap_text, discorpy_text, mrcal_text, ros_text

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "o.yml"
        write_calibration(cam, p, "opencv")
        ocv = p.read_text()
        p = Path(d) / "o.xml"
        write_calibration(cam, p, "opencv")
        xml = p.read_text()
    fov = FOVCamera(k, 0.8, (640, 480))
    return [ocv, xml, ros_text(cam), colmap_text(cam), colmap_text(fov), mrcal_text(cam),
            discorpy_text(DiscorpyCamera((320.0, 240.0), np.array([1.0, 1e-5, -1e-8])))]


VALID = _valid_files()


def _check(data: bytes | str, suffix: str = ".txt") -> None:
    try:
        cam = parse_calibration(data, "f", suffix=suffix)
    except InputError as exc:
        assert "\n" not in str(exc)
        return
    q = np.array([[10.0, 20.0], [320.0, 240.0]])
    out = cam.undistort(q)
    assert out.shape == (2, 2)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=300), st.sampled_from([".txt", ".yml", ".cameramodel", ".json"]))
def test_random_bytes(data, suffix):
    _check(data, suffix)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(range(len(VALID))), st.lists(
    st.tuples(st.floats(0, 1), st.integers(0, 6), st.text(
        alphabet="0123456789.-e:[]{},'\"\n #xnaifEN!%", max_size=6)), min_size=1, max_size=4))
def test_mutated_valid_files(which, edits):
    text = VALID[which]
    for pos, op, s in edits:
        i = int(pos * len(text))
        if op == 0:
            text = text[:i] + text[i + 1 + len(s):]  # delete
        elif op == 1:
            text = text[:i] + s + text[i:]  # insert
        elif op == 2:
            text = text[:i] + s + text[i + len(s):]  # overwrite
        elif op == 3:
            text = text[:i]  # truncate
        elif op == 4:
            text = text.replace("500", s or "0", 1)  # a focal length
        elif op == 5:
            text = text.replace("480", s or "nan", 1)  # the height
        else:
            lines = text.splitlines()
            if lines:
                del lines[int(pos * (len(lines) - 1))]
            text = "\n".join(lines)
    _check(text)


def test_valid_files_do_read():
    for text in VALID:
        cam = parse_calibration(text, "f")
        assert np.all(np.isfinite(cam.undistort(np.array([[100.0, 100.0]]))))
    assert math.isclose(parse_calibration(VALID[4], "f").omega, 0.8)


@pytest.mark.parametrize("ext", [".yml", ".xml", ".json"])
@pytest.mark.parametrize("n", [5, 8, 12, 14])
def test_opencv_files_round_trip_exactly(ext, n, tmp_path):
    d = RNG.normal(0, 0.01, n)
    k = np.array([[812.123456789, 0.25, 501.987654321], [0, 815.5, 372.125], [0, 0, 1]])
    notes = ["a note: kept as a comment", "calharp export --to opencv"]
    cam = CameraCalibration(k, d, False, (W, H), meta={"notes": notes})
    path = tmp_path / f"cam{ext}"
    write_calibration(cam, path, "opencv")
    back = load_calibration(path)
    assert np.array_equal(back.K, k) and np.array_equal(back.dist, d)
    assert back.image_size == (W, H) and not back.fisheye
    # and cv2.FileStorage reads what was written
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert np.array_equal(fs.getNode("camera_matrix").mat(), k)
    fs.release()
    p = _points(50).reshape(-1, 1, 2)
    ref = cv2.undistortPoints(p, k, d, P=k, criteria=CRIT).reshape(-1, 2)
    assert np.abs(back.undistort(p.reshape(-1, 2)) - ref).max() < 1e-6


@pytest.mark.parametrize("to,name", [("ros", "cam.yaml"), ("mrcal", "cam.cameramodel"),
                                     ("colmap", "cameras.txt"), ("opencv", "cam.yml")])
def test_export_of_a_camera_into_its_own_format_gives_it_back(to, name, tmp_path, capsys):
    k = np.array([[812.5, 0, 501.25], [0, 815.0, 372.75], [0, 0, 1]])
    d = np.array([-0.21, 0.034, 0.0011, -0.0007, 0.012, 0.05, 0.002, 0.0004])
    src = tmp_path / f"src_{name}"
    write_calibration(CameraCalibration(k, d, False, (W, H)), src, to)
    out = tmp_path / name
    assert main(["export", "--model", str(src), "--camera-matrix", str(src), "--to", to,
                 "--terms", "8", "-o", str(out)]) == 0
    assert "max 0.0000 px" in capsys.readouterr().out
    back = load_calibration(out)
    assert np.array_equal(back.K, load_calibration(src).K)
    assert np.allclose(back.dist, d, rtol=1e-6, atol=1e-9)


def test_discorpy_coefficients_export_to_opencv(tmp_path, capsys):
    # discorpy's backward polynomial (corrected -> photo, radial in pixels) is Brown-like: the
    # OpenCV family holds it closely once its frame is given
    path = tmp_path / "coefficients.txt"
    path.write_text("xcenter = 1002.1\nycenter = 762.6\nfactor0 = 1.0\nfactor1 = 0.0\n"
                    "factor2 = -6e-8\nfactor3 = 0.0\nfactor4 = 1e-14\n")
    out = tmp_path / "cam.yml"
    assert main(["export", "--model", str(path), "--to", "opencv", "-o", str(out)]) == 1
    assert "--image-size" in capsys.readouterr().err
    assert main(["export", "--model", str(path), "--to", "opencv", "-o", str(out),
                 "--image-size", "2000x1500", "--terms", "5"]) == 0
    max_px = float(re.search(r"max ([0-9.]+) px", capsys.readouterr().out).group(1))
    assert max_px < 0.05
    cam, ref = load_calibration(out), load_calibration(path)
    p = np.column_stack([RNG.uniform(0, 1999, 100), RNG.uniform(0, 1499, 100)])
    hh = fit_homography(ref.undistort(p), cam.undistort(p))
    assert np.abs(cam.undistort(p) - apply_homography(hh, ref.undistort(p))).max() <= max_px + 1e-4


def test_opencv_variants_without_header_or_with_nested_lists():
    cam = parse_calibration("camera_matrix: !!opencv-matrix\n  rows: 3\n  cols: 3\n  dt: d\n"
                            "  data: [500., 0., 320., 0., 501., 240., 0., 0., 1.]\n", "f")
    assert cam.K[1, 1] == 501 and cam.source.startswith("OpenCV")
    cam = parse_calibration('{"K": [[500, 0, 320], [0, 501, 240], [0, 0, 1]], '
                            '"D": [-0.1, 0.01, 0, 0, 0]}', "f.json")
    assert cam.K[1, 1] == 501 and cam.dist[0] == -0.1


# --- third-party calibrations applied to harp edge points (judging other tools) -------------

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
    harp = render(HarpScene(w, h, Strings(n_strings=8, angle_deg=25), lens=lens,
                            look=Look(noise=1.0, seed=9)))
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
    with pytest.raises(ValueError, match="say which with camera_id") as e:
        load_calibration(p)
    assert e.value.parameter == "camera_id"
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


@pytest.mark.slow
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
