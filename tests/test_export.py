"""export / compare / chessboard end to end: a poly model fitted to synthetic harps through a
radial lens, handed to OpenCV, COLMAP, mrcal and ROS and read back by each tool's own rules."""

import ast
import json
import re

import cv2
import numpy as np
import pytest
import yaml

from calharp import calibrate, measure_image
from calharp.cli import main
from calharp.models import save_model
from calharp.models.compare import apply_homography, fit_homography
from calharp.models.formats import load_calibration
from calharp.pipeline import remeasure
from calharp.synth import HarpScene, Look, RadialLens, Strings, render

W, H = 1000, 750
CRIT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    # an off-centre barrel lens with tangential terms, -25 px at the corners
    lens = RadialLens.for_corner_shift(W, H, -25, cx=511.0, cy=368.0)
    lens = RadialLens(lens.cx, lens.cy, lens.k1, 0.004, 0.0, 4e-4, -3e-4, r_norm=lens.r_norm)
    paths, results = {}, {}
    for a in (0, 45, 90, 135, 20, 110):
        harp = render(HarpScene(W, H, Strings(n_strings=9, angle_deg=a), lens=lens,
                                look=Look(noise=1.0, seed=a + 5)))
        paths[a] = d / f"harp{a:03d}.png"
        cv2.imwrite(str(paths[a]), harp.image)
        results[a] = measure_image(paths[a])
    cal = calibrate([results[a] for a in (0, 45, 90, 135)], model="poly", degree=7, validate=0)
    model = d / "poly.json"
    save_model(cal.model, model, command="test")
    return d, cal.model, model, paths, results


def _grid(step=25.0):
    gx, gy = np.meshgrid(np.linspace(-0.5, W - 0.5, int(W / step) + 1),
                         np.linspace(-0.5, H - 0.5, int(H / step) + 1))
    return np.column_stack([gx.ravel(), gy.ravel()])


def _export(model, to, out, capsys, *extra):
    assert main(["export", "--model", str(model), "--to", to, "-o", str(out), *extra]) == 0
    cap = capsys.readouterr()
    m = re.search(r"max ([0-9.]+) px, RMS ([0-9.]+) px", cap.out)
    assert m, cap.out
    return float(m.group(1)), float(m.group(2)), cap


def _colmap_undistort(line, xy):
    """COLMAP's FULL_OPENCV / OPENCV ImageToWorld written out here: COLMAP pixel coordinates
    (top-left pixel centre at 0.5, 0.5) -> normalised, by Newton on its distortion."""
    tok = line.split()
    model, params = tok[1], np.array([float(t) for t in tok[4:]])
    fx, fy, cx, cy = params[:4]
    c = np.zeros(8)
    c[:len(params) - 4] = params[4:]
    k1, k2, p1, p2, k3, k4, k5, k6 = c
    assert model in ("OPENCV", "FULL_OPENCV")

    def dist(u, v):
        r2 = u * u + v * v
        rad = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
        return (u * rad + 2 * p1 * u * v + p2 * (r2 + 2 * u * u),
                v * rad + 2 * p2 * u * v + p1 * (r2 + 2 * v * v))

    ud, vd = (xy[:, 0] - cx) / fx, (xy[:, 1] - cy) / fy
    u, v = ud.copy(), vd.copy()
    for _ in range(100):
        h = 1e-7
        f0 = dist(u, v)
        fu, fv = dist(u + h, v), dist(u, v + h)
        a, b = (fu[0] - f0[0]) / h, (fv[0] - f0[0]) / h
        c_, d_ = (fu[1] - f0[1]) / h, (fv[1] - f0[1]) / h
        ex, ey = f0[0] - ud, f0[1] - vd
        det = a * d_ - b * c_
        u, v = u - (d_ * ex - b * ey) / det, v - (-c_ * ex + a * ey) / det
    return np.column_stack([fx * u + cx, fy * v + cy])  # COLMAP pinhole pixel coordinates


def _read_back(to, out):
    """Photo grid -> pinhole pixels, computed from the file by the target tool's own rules."""
    p = _grid()
    if to == "opencv":
        fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
        k, d = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
        fs.release()
    elif to == "ros":
        y = yaml.safe_load(out.read_text())
        k = np.array(y["camera_matrix"]["data"], dtype=float).reshape(3, 3)
        d = np.array(y["distortion_coefficients"]["data"], dtype=float)
    elif to == "mrcal":
        lit = ast.literal_eval(out.read_text())
        assert lit["lensmodel"].startswith("LENSMODEL_OPENCV")
        v = lit["intrinsics"]
        k = np.array([[v[0], 0, v[2]], [0, v[1], v[3]], [0, 0, 1.0]])
        d = np.array(v[4:])
    else:
        line = [ln for ln in out.read_text().splitlines() if not ln.startswith("#")][0]
        # COLMAP's pixel grid is shifted by half a pixel: in, and back out
        return p, _colmap_undistort(line, p + 0.5) - 0.5, line
    q = cv2.undistortPoints(p.reshape(-1, 1, 2), k, d, P=k, criteria=CRIT).reshape(-1, 2)
    return p, q, (k, d)


@pytest.mark.parametrize("to,ext", [("opencv", ".yml")] + [
    pytest.param(to, ext, marks=pytest.mark.slow)
    for to, ext in (("colmap", ".txt"), ("mrcal", ".cameramodel"), ("ros", ".yaml"))])
def test_export_agrees_with_the_model_and_straightens_a_held_out_photo(setup, to, ext, capsys):
    d, model, model_path, _paths, results = setup
    out = d / f"exported_{to}{ext}"
    max_px, rms_px, cap = _export(model_path, to, out, capsys)
    assert "NOMINAL" in cap.err and "NOMINAL" in out.read_text()
    assert max_px < 0.05 and rms_px <= max_px
    p, q, _ = _read_back(to, out)
    # the tool's correction equals calharp's modulo a homography, within what export printed
    u = model.undistort(p)
    hh = fit_homography(u, q)
    diff = np.hypot(*(q - apply_homography(hh, u)).T)
    # (this least-squares homography does not minimise the max, which export reports)
    assert diff.max() <= 1.05 * max_px + 2e-4
    assert diff.max() <= 0.05
    # a photo the fit never saw, measured through the exported file: straight
    held = remeasure(results[20], load_calibration(out)).summary
    assert results[20].summary.mean_line_rms_px > 0.5
    assert held.mean_line_rms_px <= 0.01


@pytest.mark.slow
def test_export_keeps_the_fewest_terms_that_fit_as_well(setup, tmp_path, capsys):
    """Without --terms every set of the target is fitted and the smallest within 10% (or
    0.005 px) of the best is written; --terms still forces one."""
    _d, _model, model_path, _paths, _results = setup
    out = tmp_path / "a.yml"
    max_px, rms_px, cap = _export(model_path, "opencv", out, capsys)
    tried = {int(n): (float(m), float(r)) for n, m, r in re.findall(
        r"(\d+) \(max ([\d.]+), RMS ([\d.]+) px\)", cap.out)}
    assert sorted(tried) == [4, 5, 8, 12]
    kept = int(re.search(r"kept (\d+), the fewest", cap.out).group(1))
    best_max = min(m for m, _ in tried.values())
    best_rms = min(r for _, r in tried.values())
    assert max_px <= max(1.1 * best_max, best_max + 0.005) + 1e-4
    assert rms_px <= max(1.1 * best_rms, best_rms + 0.005) + 1e-4
    for n, (m, r) in tried.items():  # no smaller set would have done
        if n < kept:
            assert m > max(1.1 * best_max, best_max + 0.005) or r > max(1.1 * best_rms,
                                                                         best_rms + 0.005)
    assert np.asarray(load_calibration(out).dist).size == kept
    forced = tmp_path / "b.yml"
    _export(model_path, "opencv", forced, capsys, "--terms", "12")
    assert np.asarray(load_calibration(forced).dist).size == 12


@pytest.mark.slow
def test_colmap_has_no_half_pixel_shift(setup, capsys):
    d, _model, model_path, _paths, _results = setup
    _export(model_path, "opencv", d / "a.yml", capsys)
    _export(model_path, "colmap", d / "a.txt", capsys)
    p, q_colmap, _ = _read_back("colmap", d / "a.txt")
    _, q_cv, _ = _read_back("opencv", d / "a.yml")
    # the same camera: COLMAP's own formulas in its own pixel grid give OpenCV's result
    assert np.abs(q_colmap - q_cv).max() < 1e-6
    line = [ln for ln in (d / "a.txt").read_text().splitlines() if not ln.startswith("#")][0]
    k = load_calibration(d / "a.yml").K
    assert float(line.split()[6]) == pytest.approx(k[0, 2] + 0.5, abs=1e-9)


def test_export_with_a_camera_matrix_keeps_it(setup, tmp_path, capsys):
    d, _model, model_path, _paths, results = setup
    kfile = tmp_path / "k.yaml"
    k = np.array([[1234.5, 0, 511.0], [0, 1236.0, 368.0], [0, 0, 1]])
    fs = cv2.FileStorage(str(tmp_path / "k.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", W)
    fs.write("image_height", H)
    fs.write("camera_matrix", k)
    fs.release()
    kfile = tmp_path / "k.yml"
    out = tmp_path / "cam.yaml"
    max_px, _rms, cap = _export(model_path, "ros", out, capsys, "--camera-matrix", str(kfile),
                                "--terms", "5")
    assert "NOMINAL" not in cap.err
    cam = load_calibration(out)
    assert np.array_equal(cam.K, k)
    assert max_px < 0.05
    assert remeasure(results[110], cam).summary.mean_line_rms_px <= 0.01


@pytest.mark.slow
def test_compare_reports_what_measure_reports(setup, tmp_path, capsys):
    d, _model, model_path, paths, _results = setup
    other = d / "cmp_other.yml"
    _export(model_path, "opencv", other, capsys, "--terms", "4")
    imgs = [str(paths[20]), str(paths[110])]
    cj, plots = tmp_path / "compare.json", tmp_path / "plots"
    assert main(["compare", "--model", str(model_path), "--model", str(other), *imgs,
                 "--json", str(cj), "--plot", str(plots)]) == 0
    out = capsys.readouterr().out
    rep = json.loads(cj.read_text())
    for mpath, label in ((model_path, "poly.json"), (other, "cmp_other.yml")):
        mj = tmp_path / f"measure_{label}.json"
        assert main(["measure", *imgs, "--model", str(mpath), "-q", "--json", str(mj)]) == 0
        meas = json.loads(mj.read_text())
        for ph, row in zip(meas["images"], rep["photos"], strict=True):
            assert row["path"] == ph["path"]
            assert row["models"][label] == ph["summary"]
        assert rep["pooled"][label] == meas["summary"]
    fd = rep["field_differences"][0]
    assert fd["a"] == "poly.json" and fd["max_px"] < fd["raw_max_px"]
    assert "field difference" in out
    assert (plots / "field_poly_vs_cmp_other.png").stat().st_size > 10_000  # after the models


def test_export_refuses_what_the_format_cannot_hold(setup, tmp_path, capsys):
    _d, _model, model_path, _paths, _results = setup
    assert main(["export", "--model", str(model_path), "--to", "colmap", "--terms", "12",
                 "-o", str(tmp_path / "c.txt")]) == 2
    assert main(["export", "--model", str(model_path), "--to", "mrcal", "--fisheye",
                 "-o", str(tmp_path / "c.cameramodel")]) == 2
    assert main(["export", "--model", str(model_path), "--to", "opencv",
                 "-o", str(model_path)]) == 2  # would overwrite its input
    err = capsys.readouterr().err
    assert "takes --terms 4 or 8" in err and "no fisheye" in err and "one of the inputs" in err
    assert not (tmp_path / "c.txt").exists()


# ----------------------------------------------------------------------------------------------
# real photos: the PJLab harp photo and the same camera's chessboards (skipped when absent)
# ----------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_chessboard_baseline_on_the_pjlab_camera(shared_photo, tmp_path, capsys):
    root = shared_photo("harp_pjlab_sensorscalibration")
    yml = tmp_path / "pjlab.yml"
    # 16 x 18 squares on the board: 15 x 17 inner corners
    assert main(["chessboard", str(root / "chessboards"), "--pattern", "15x17",
                 "-o", str(yml)]) == 0
    out = capsys.readouterr().out
    rms = float(re.search(r"reprojection RMS ([0-9.]+) px", out).group(1))
    assert rms < 0.5
    cam = load_calibration(yml)
    # the data's own calibration from the same 8 boards: f 1058.1 / 1060.2, k1 -0.1486
    assert cam.K[0, 0] == pytest.approx(1058.1, abs=3) and cam.dist[0] == pytest.approx(
        -0.1486, abs=0.005)
    harp = measure_image(root / "harp_test.png")
    after = remeasure(harp, cam)
    # per string centre line, before and after (a crude check of the source: 2.67 / 0.36 px)
    before_s = np.sqrt(np.mean([c.rms_px ** 2 for c in harp.centres]))
    after_s = np.sqrt(np.mean([c.rms_px ** 2 for c in after.centres]))
    assert len(harp.centres) >= 10
    assert 2.0 < before_s < 4.0 and after_s < 0.5
    # the strings that cross the frame straighten 5-fold or better; the two at its left and
    # right ends are short pieces inside the vignetting ring
    better = [a.rms_px < b.rms_px / 5 for a, b in zip(after.centres, harp.centres, strict=True)]
    assert sum(better) >= 8


def test_calharp_opencv_model_exports_with_its_focal_or_a_real_one(tmp_path, capsys):
    from calharp.models import OpenCVModel

    m = OpenCVModel((W, H), {"k1": -0.12, "k2": 0.02, "p1": 5e-4, "p2": -3e-4, "k3": 0.004},
                    centre=(503.0, 371.0))
    path = tmp_path / "ocv.json"
    save_model(m, path, command="test")
    out = tmp_path / "nominal.yml"
    _export(path, "opencv", out, capsys, "--terms", "5")
    cam = load_calibration(out)
    # the nominal K is the model's own (f = half the diagonal, its centre): same coefficients
    assert cam.K[0, 0] == m.focal and np.allclose(cam.K[:2, 2], m.centre, atol=1e-6)
    assert np.allclose(cam.dist, m.dist_coeffs()[:5], rtol=1e-6, atol=1e-10)
    # a real focal length twice as long: the same pixel map, coefficients in its units
    kfile = tmp_path / "k.yml"
    fs = cv2.FileStorage(str(kfile), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.array([[2 * m.focal, 0, 503.0], [0, 2 * m.focal, 371.0],
                                        [0, 0, 1]]))
    fs.release()
    real = tmp_path / "real.yml"
    max_px, _rms, _cap = _export(path, "opencv", real, capsys, "--terms", "5",
                                 "--camera-matrix", str(kfile))
    assert max_px < 1e-4
    d = load_calibration(real).dist
    assert np.allclose(d, [-0.12 * 4, 0.02 * 16, 5e-4 * 2, -3e-4 * 2, 0.004 * 64], rtol=1e-5)
