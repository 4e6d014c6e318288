"""calharp chessboard on rendered chessboards seen by a known camera."""

import json

import cv2
import numpy as np
import pytest

from calharp.cli import main
from calharp.models.formats import load_calibration

W, H = 640, 480
K = np.array([[600.0, 0, 322.0], [0, 600.0, 237.0], [0, 0, 1]])
DIST = np.array([-0.2, 0.05, 0.0, 0.0, 0.0])
COLS, ROWS, SQ = 9, 6, 1.0


def _rays(ss):
    """Normalised pinhole coordinates of ss x ss sub-pixel samples of every pixel."""
    off = (np.arange(ss) + 0.5) / ss - 0.5
    gx, gy = np.meshgrid(np.arange(W), np.arange(H))
    out = []
    for dx in off:
        for dy in off:
            p = np.stack([gx + dx, gy + dy], -1).reshape(-1, 1, 2).astype(np.float64)
            out.append(cv2.undistortPoints(p, K, DIST).reshape(-1, 2))
    return out


def _render(rays, rvec, tvec):
    """A board of (COLS + 1) x (ROWS + 1) squares through K and DIST, supersampled."""
    acc = np.zeros((H, W))
    r, _ = cv2.Rodrigues(np.asarray(rvec, float))
    t = np.asarray(tvec, float).ravel()
    # board plane z = 0 -> pinhole normalised coordinates is the homography [r1 r2 t]
    hinv = np.linalg.inv(np.column_stack([r[:, 0], r[:, 1], t]))
    for x in rays:
        b = np.column_stack([x, np.ones(len(x))]) @ hinv.T
        u, v = b[:, 0] / b[:, 2], b[:, 1] / b[:, 2]
        i, j = np.floor(u / SQ + 1), np.floor(v / SQ + 1)
        inside = (i >= 0) & (i <= COLS) & (j >= 0) & (j <= ROWS)
        val = np.where(inside, np.where((i + j) % 2 == 0, 30.0, 220.0), 220.0)
        acc += val.reshape(H, W)
    return np.clip(acc / len(rays), 0, 255).astype(np.uint8)


@pytest.mark.slow
def test_chessboard_recovers_the_camera(tmp_path, capsys):
    views = [((0.3, -0.2, 0.05), (-4.0, -2.5, 14.0)), ((-0.25, 0.3, -0.1), (-4.5, -3.0, 15.0)),
             ((0.1, 0.45, 0.2), (-5.0, -2.0, 16.0)), ((-0.4, -0.1, 0.0), (-3.5, -3.5, 13.0)),
             ((0.2, 0.2, -0.3), (-3.0, -1.0, 15.0)), ((0.0, -0.4, 0.1), (-4.0, -3.0, 12.5))]
    paths, rays = [], _rays(2)
    for n, (rv, tv) in enumerate(views):
        paths.append(tmp_path / f"board{n}.png")
        cv2.imwrite(str(paths[-1]), _render(rays, rv, tv))
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((H, W), 200, np.uint8))
    out, js = tmp_path / "cam.yml", tmp_path / "cb.json"
    assert main(["chessboard", *map(str, paths), str(blank), "--pattern", f"{COLS}x{ROWS}",
                 "-o", str(out), "--json", str(js)]) == 0
    cap = capsys.readouterr()
    assert "blank.png: no 9x6 board found" in cap.err
    rep = json.loads(js.read_text())
    assert rep["reprojection_rms_px"] < 0.2 and len(rep["photos"]) == len(views)
    cam = load_calibration(out)
    assert cam.image_size == (W, H)
    assert np.abs(cam.K - K).max() < 3.0
    # where the boards were seen (the middle of the frame), the recovered correction is the
    # true one to a fraction of a pixel (it extrapolates to the corners)
    g = np.stack(np.meshgrid(np.linspace(130, 510, 9), np.linspace(90, 390, 7)), -1)
    g = g.reshape(-1, 2)
    true = cv2.undistortPoints(g.reshape(-1, 1, 2), K, DIST, P=K).reshape(-1, 2)
    assert np.abs(cam.undistort(g) - true).max() < 0.3
    assert main(["chessboard", str(blank), "--pattern", "9x6", "-o", str(out)]) == 1
    assert "found in 0 photo(s)" in capsys.readouterr().err


def test_the_camera_written_is_the_calibration_found():
    """ChessboardCalibration.camera: the OpenCV camera the command writes, its notes saying
    how it was made."""
    from calharp.chessboard import ChessboardCalibration

    k = np.array([[500.0, 0, 320], [0, 510.0, 240], [0, 0, 1]], dtype=np.float32)
    d = np.array([-0.1, 0.01, 0.001, -0.002, 0.0])
    cal = ChessboardCalibration(k, d, (640, 480), 0.123456, [("a.png", 54, 0.1)] * 3, [],
                                pattern=(9, 6))
    cam = cal.camera(command="calharp chessboard a.png")
    assert cam.K.dtype == np.float64 and np.array_equal(cam.K, k.astype(np.float64))
    assert cam.dist is d and cam.image_size == (640, 480) and not cam.fisheye
    assert cam.source == "calharp chessboard"
    assert cam.meta["notes"] == ["calharp chessboard a.png",
                                 "cv2.calibrateCamera on 3 photo(s) of a 9x6 board: "
                                 "reprojection RMS 0.1235 px"]
