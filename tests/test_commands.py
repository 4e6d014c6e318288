"""calibrate / validate / undistort end to end on synthetic harps through a known lens."""

import json

import cv2
import numpy as np
import pytest

from calharp import load_model, measure_image
from calharp.cli import main
from calharp.synth import HarpScene, Look, RadialLens, Strings, render

W, H = 1600, 1200


@pytest.fixture(scope="module")
def harp_set(tmp_path_factory):
    d = tmp_path_factory.mktemp("set")
    lens = RadialLens.for_corner_shift(W, H, -40)
    paths = {}
    for a in (0, 45, 90, 135, 20):
        harp = render(HarpScene(W, H, Strings(n_strings=10, angle_deg=a), lens=lens,
                                look=Look(noise=1.0, seed=a + 1)))
        p = d / f"harp{a:03d}.png"
        cv2.imwrite(str(p), harp.image)
        paths[a] = p
    return d, lens, paths


@pytest.fixture(scope="module")
def calibrated(harp_set):
    d, lens, paths = harp_set
    model = d / "model.json"
    report = d / "report.json"
    rc = main(["calibrate", *[str(paths[a]) for a in (0, 45, 90, 135)], "-o", str(model),
               "--json", str(report), "--validate", "0"])
    assert rc == 0
    return model, report


@pytest.mark.slow
def test_calibrate_then_held_out_orientation(harp_set, calibrated, capsys):
    _d, lens, paths = harp_set
    model_path, report = calibrated
    rep = json.loads(report.read_text())
    assert rep["schema"] == "calharp.calibrate/1" and len(rep["photos"]) == 4
    for ph in rep["photos"]:
        assert ph["before"]["mean_line_rms_px"] > 0.5
        assert ph["in_sample"]["mean_line_rms_px"] < 0.02
    model = load_model(model_path)
    held = measure_image(paths[20], model=model).summary
    # an orientation the fit did not see: the reference C++ program reaches 0.021 px
    assert held.mean_line_rms_px <= 0.01
    # the fitted field is the true one modulo a homography
    from calharp.fit import field_difference

    class TrueInverse:
        image_size = (W, H)

        def undistort(self, xy):
            return lens.undistort(xy)

        def distort(self, xy):
            return lens.distort(xy)

    diff = field_difference(model, TrueInverse(), (W, H))
    assert diff.max_px <= 0.05


@pytest.mark.slow
def test_validate_command(harp_set, calibrated, capsys, tmp_path):
    _d, _lens, paths = harp_set
    model_path, _report = calibrated
    j = tmp_path / "v.json"
    assert main(["validate", "--model", str(model_path), str(paths[20]), "--json", str(j)]) == 0
    row = json.loads(j.read_text())["photos"][0]
    assert row["before"]["mean_line_rms_px"] > 0.5 and row["after"]["mean_line_rms_px"] < 0.01


@pytest.mark.slow
def test_undistort_command_keeps_inputs_and_depth(harp_set, calibrated, tmp_path, capsys):
    _d, _lens, paths = harp_set
    model_path, _ = calibrated
    src = paths[20]
    before = src.read_bytes()
    out = tmp_path / "out"
    assert main(["undistort", "--model", str(model_path), str(src), "-o", str(out)]) == 0
    res = cv2.imread(str(out / src.name), cv2.IMREAD_UNCHANGED)
    assert res.shape == (H, W) and res.dtype == np.uint8
    assert src.read_bytes() == before
    corrected = measure_image(out / src.name).summary
    assert corrected.mean_line_rms_px < 0.01
    # refuses to overwrite its input: a usage error, before any work (README: exit 2)
    assert main(["undistort", "--model", str(model_path), str(src), "-o", str(src.parent)]) == 2
    assert "overwrite" in capsys.readouterr().err
    assert src.read_bytes() == before


def test_calibrate_refuses_one_orientation(harp_set, tmp_path, capsys):
    _d, _lens, paths = harp_set
    rc = main(["calibrate", str(paths[0]), "-o", str(tmp_path / "m.json"), "--validate", "0"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "orientation" in err and "Traceback" not in err
    assert not (tmp_path / "m.json").exists()


def test_calibrate_usage_errors(harp_set, tmp_path):
    _d, _lens, paths = harp_set
    assert main(["calibrate", str(paths[0])]) == 2  # no -o
    assert main(["calibrate", str(paths[0]), "-o", str(tmp_path / "m.json"),
                 "--degree", "4"]) == 2


@pytest.mark.slow
def test_calibrate_api_with_leave_one_out(harp_set):
    from calharp import calibrate

    _d, _lens, paths = harp_set
    results = [measure_image(paths[a]) for a in (0, 45, 90, 135)]
    cal = calibrate(results, validate="loo")
    assert len(cal.photos) == 4 and cal.cross_validation is not None
    for ph in cal.photos:
        assert ph.before.mean_line_rms_px > 0.5
        assert ph.in_sample.mean_line_rms_px < 0.01
        # held out: fitted without this photo (or, where that leaves fewer than 4
        # orientations, without alternate lines), and still straight
        assert ph.held_out_mean_line_rms_px is not None
        assert ph.held_out_mean_line_rms_px < 0.02
    d = cal.to_dict()
    assert d["schema"] == "calharp.calibrate/1" and len(d["photos"]) == 4


@pytest.mark.slow
def test_three_orientations_fall_back_to_radial(harp_set, capsys):
    """A polynomial fitted to 3 orientations goes wild on the 4th; the default model does not."""
    from calharp import calibrate

    _d, _lens, paths = harp_set
    results = [measure_image(paths[a]) for a in (0, 45, 90)]
    with pytest.warns(UserWarning, match="FEW ORIENTATIONS"):
        poly = calibrate(results, model="poly", degree=7, validate=0)
    assert poly.fit.field_sigma_max_px > 1.0  # it knows it is unconstrained
    auto = calibrate(results, validate=0)
    assert auto.model.type_name == "radial"
    held = measure_image(paths[135], model=auto.model).summary.mean_line_rms_px
    assert held < 0.01
    wild = measure_image(paths[135], model=poly.model).summary.mean_line_rms_px
    assert wild > 10 * held


@pytest.mark.slow
def test_undistort_keeps_exif_and_16_bit_colour(harp_set, calibrated, tmp_path):
    from PIL import Image

    _d, _lens, paths = harp_set
    model_path, _ = calibrated
    gray = cv2.imread(str(paths[20]), cv2.IMREAD_UNCHANGED)
    jpg = tmp_path / "photo.jpg"
    exif = Image.Exif()
    exif[0x010F] = "calharp test camera"  # Make
    Image.fromarray(gray).save(jpg, exif=exif, quality=95)
    tif = tmp_path / "photo16.tif"
    import tifffile

    rgb16 = np.stack([gray.astype(np.uint16) * 257] * 3, axis=-1)
    tifffile.imwrite(tif, rgb16)
    out = tmp_path / "out"
    assert main(["undistort", "--model", str(model_path), str(jpg), str(tif), "-o",
                 str(out)]) == 0
    with Image.open(out / "photo.jpg") as im:
        assert im.getexif().get(0x010F) == "calharp test camera"
    res = tifffile.imread(out / "photo16.tif")
    assert res.dtype == np.uint16 and res.shape == rgb16.shape


def test_load_model_reads_third_party(tmp_path):
    from calharp import load_model

    p = tmp_path / "cameras.txt"
    p.write_text("1 SIMPLE_RADIAL 640 480 500 320.5 240.5 -0.1\n")
    m = load_model(p)
    xy = np.array([[10.0, 10.0], [600.0, 400.0]])
    assert np.abs(m.distort(m.undistort(xy)) - xy).max() < 1e-6
