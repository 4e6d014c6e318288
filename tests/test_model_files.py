"""Model files: safe parsing (property-based), robust detection, and the check that a model's
map is a correction of its frame before it is used."""

import json

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from calharp.cli import main
from calharp.cli.options import load_model_arg
from calharp.io import InputError
from calharp.models import (
    DegenerateModelError,
    PolyModel,
    RadialModel,
    check_correction,
    load_any_model,
)
from calharp.synth import HarpScene, Look, Strings, render

W, H = 480, 360


def _radial() -> RadialModel:
    return RadialModel((W, H), [-0.03, 0.004], tangential=(1e-4, -2e-4))


def _poly(scale: float = 1.0) -> PolyModel:
    d = _radial_as_poly().to_dict()
    d["parameters"]["undistort"]["x"] = [v * scale for v in d["parameters"]["undistort"]["x"]]
    d["parameters"]["undistort"]["y"] = [v * scale for v in d["parameters"]["undistort"]["y"]]
    del d["parameters"]["distort_initial"]
    from calharp.models import model_from_dict

    return model_from_dict(d)


def _radial_as_poly() -> PolyModel:
    from calharp.models.base import frame_grid
    from calharp.models.poly import basis

    true = _radial()
    pm = PolyModel((W, H), 5)
    g = frame_grid((W, H), 20.0)
    u, v = pm._normalise(g)
    m = basis(u, v, 5)
    uq, vq = pm._normalise(true.undistort(g))
    return PolyModel((W, H), 5, np.linalg.lstsq(m, uq, rcond=None)[0],
                     np.linalg.lstsq(m, vq, rcond=None)[0])


@pytest.fixture(scope="module")
def harp(tmp_path_factory):
    d = tmp_path_factory.mktemp("mf")
    p = d / "harp.png"
    cv2.imwrite(str(p), render(HarpScene(W, H, Strings(n_strings=4),
                                         look=Look(noise=0.5, seed=2)).with_corner_shift(-6)).image)
    return p


# --- check_correction ------------------------------------------------------------------------


def test_a_real_correction_passes():
    check_correction(_radial(), W, H)
    check_correction(_radial_as_poly(), W, H)


def _opencv_yaml(path, dist):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", W)
    fs.write("image_height", H)
    fs.write("camera_matrix", np.array([[400.0, 0, 240], [0, 400.0, 180], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array(dist, dtype=np.float64).reshape(1, -1))
    fs.release()


def test_degenerate_opencv_is_refused_not_scored_perfect(harp, tmp_path, capsys):
    """D = 1e300 maps every point to the principal point: it scored 0.0000 px, exit 0."""
    y = tmp_path / "degenerate.yml"
    _opencv_yaml(y, [1e300, 1e300, 0, 0, 1e300])
    rc = main(["measure", str(harp), "--model", str(y), "--json", str(tmp_path / "r.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert len(err) == 1 and "refused" in err[0] and "internal error" not in err[0]
    assert not (tmp_path / "r.json").exists()  # no figure at all rather than a perfect one


@pytest.mark.slow
def test_all_zero_and_shrunk_poly_models_are_refused(harp, tmp_path, capsys):
    """An all-zero poly scored 0.0000 px and one scaled by 1e-3 0.0010 px."""
    for name, model in (("zero", _poly(0.0)), ("shrunk", _poly(1e-3))):
        with pytest.raises(DegenerateModelError):
            check_correction(model, W, H)
        path = tmp_path / f"{name}.json"
        d = model.to_dict() if name == "shrunk" else _radial_as_poly().to_dict()
        if name == "zero":
            for k in ("x", "y"):
                d["parameters"]["undistort"][k] = [0.0] * len(d["parameters"]["undistort"][k])
            del d["parameters"]["distort_initial"]
        path.write_text(json.dumps(d))
        assert main(["measure", str(harp), "--model", str(path), "-q"]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "refused" in err[0], err


def test_the_api_checks_models_too(harp):
    from calharp import measure

    with pytest.raises(DegenerateModelError):
        measure([str(harp)], model=_poly(1e-3))
    good = measure([str(harp)], model=_radial())
    assert good.images[0].error is None


def test_folding_and_non_finite_maps_are_refused():
    class Fold:
        image_size = (W, H)

        def undistort(self, xy):
            xy = np.asarray(xy, float)
            return np.column_stack([W - 1 - xy[:, 0], xy[:, 1]])  # a mirror: det < 0

    class Holes:
        image_size = (W, H)

        def undistort(self, xy):
            out = np.asarray(xy, float).copy()
            out[::7] = np.nan
            return out

    with pytest.raises(DegenerateModelError, match="area change"):
        check_correction(Fold(), W, H)
    with pytest.raises(DegenerateModelError, match="not finite"):
        check_correction(Holes(), W, H)


def test_scale_model_refuses_another_aspect_ratio(harp, tmp_path, capsys):
    y = tmp_path / "cal.yml"
    fs = cv2.FileStorage(str(y), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 2 * W)
    fs.write("image_height", 3 * H)  # another aspect ratio: a crop, not a resize
    fs.write("camera_matrix", np.array([[800.0, 0, W], [0, 800.0, 1.5 * H], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.release()
    assert main(["measure", str(harp), "--model", str(y), "--scale-model", "-q"]) == 1
    err = capsys.readouterr().err
    assert "aspect ratio" in err and ": --scale-model: " in err  # the flag, in the CLI's words


# --- detection of calharp model files --------------------------------------------------------


def test_sorted_keys_bom_and_indentation_are_still_calharp(tmp_path):
    d = _radial().to_dict()
    d["provenance"] = {"command": "x" * 6000}  # the schema key lands far from the start
    for name, text in (("sorted.json", json.dumps(d, sort_keys=True, indent=4)),
                       ("bom.json", "\ufeff" + json.dumps(d))):
        p = tmp_path / name
        p.write_text(text, encoding="utf-8")
        m = load_any_model(p)
        assert isinstance(m, RadialModel)


@pytest.mark.parametrize("text", ["", "   \n", "null", "[]", "{}", "[1, 2]", "\"model\"",
                                  "{\"schema\": \"calharp.model/1\"}"])
def test_empty_null_list_json_are_one_line(tmp_path, text):
    p = tmp_path / "m.json"
    p.write_text(text)
    with pytest.raises(InputError) as exc:
        load_model_arg(str(p))
    assert "\n" not in str(exc.value) and str(p) in str(exc.value)


@pytest.mark.parametrize("mutate,match", [
    (lambda d: d.update(scale=1e-300), "scale"),
    (lambda d: d["parameters"].update(degree=100000), "degree"),
    (lambda d: d.update(centre=[1e308, 0.0]), "centre"),
    (lambda d: d.update(image_size=[10**12, 5]), "image_size"),
    (lambda d: d["parameters"]["undistort"].update(x=[None] * 21), "null"),
])
def test_malformed_calharp_values_are_one_line(tmp_path, mutate, match):
    d = _radial_as_poly().to_dict()
    mutate(d)
    p = tmp_path / "m.json"
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match=match) as exc:
        load_model_arg(str(p))
    assert "\n" not in str(exc.value)


def test_1e999_and_deep_nesting(tmp_path):
    text = json.dumps(_radial().to_dict()).replace('"scale": ', '"scale": 1e999, "x": ', 1)
    p = tmp_path / "inf.json"
    p.write_text(text)
    with pytest.raises(InputError, match="out of range"):
        load_model_arg(str(p))
    q = tmp_path / "deep.json"
    q.write_text('{"schema": "calharp.model/1", "x": ' + "[" * 100000 + "]" * 100000 + "}")
    with pytest.raises(InputError, match="nested too deeply"):
        load_model_arg(str(q))


# --- property-based: random and mutated files never give an internal error ------------------

SEED = json.dumps(_radial().to_dict()).encode()
SEED_POLY = json.dumps(_radial_as_poly().to_dict()).encode()


def _load_or_input_error(path):
    try:
        m = load_model_arg(str(path))
    except InputError as exc:
        assert "\n" not in str(exc)
        return None
    # whatever loads is either refused by the check or usable
    try:
        check_correction(m, *m.image_size)
    except DegenerateModelError:
        pass
    return m


def _mutate(data: bytes, ops) -> bytes:
    b = bytearray(data)
    for pos, kind, val in ops:
        if not b:
            break
        i = pos % len(b)
        if kind == 0:
            b[i] = val
        elif kind == 1:
            del b[i:i + 1 + val % 8]
        else:
            b[i:i] = bytes([val]) * (1 + val % 3)
    return bytes(b)


FIXTURE = [HealthCheck.function_scoped_fixture]
ops = st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 2), st.integers(0, 255)),
               min_size=1, max_size=8)


@settings(max_examples=60, deadline=None, suppress_health_check=FIXTURE)
@given(data=st.binary(max_size=400), suffix=st.sampled_from([".json", ".yml", ".xml", ".txt",
                                                             ".cameramodel", ".model"]))
def test_random_bytes_never_internal_error(tmp_path, data, suffix):
    p = tmp_path / f"random{suffix}"
    p.write_bytes(data)
    _load_or_input_error(p)


@settings(max_examples=80, deadline=None, suppress_health_check=FIXTURE)
@given(seed=st.sampled_from([SEED, SEED_POLY]), ops=ops)
def test_mutated_model_files_never_internal_error(tmp_path, seed, ops):
    p = tmp_path / "mutated.json"
    p.write_bytes(_mutate(seed, ops))
    _load_or_input_error(p)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**20, 10**20)
    | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=5),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=6), kids,
                                                              max_size=4),
    max_leaves=12)


@pytest.mark.slow
@settings(max_examples=80, deadline=None, suppress_health_check=FIXTURE)
@given(key=st.sampled_from(["image_size", "centre", "scale", "parameters", "type", "schema"]),
       value=json_values)
def test_structured_mutations_never_internal_error(tmp_path, key, value):
    d = json.loads(SEED_POLY)
    d[key] = value
    p = tmp_path / "structured.json"
    p.write_text(json.dumps(d))
    _load_or_input_error(p)


def test_degenerate_model_file_is_refused_by_undistort(harp, tmp_path, capsys):
    """A broken model (all zeros) wrote the unchanged photo with exit 0."""
    d = _radial_as_poly().to_dict()
    for k in ("x", "y"):
        d["parameters"]["undistort"][k] = [0.0] * len(d["parameters"]["undistort"][k])
    del d["parameters"]["distort_initial"]
    p = tmp_path / "zero.json"
    p.write_text(json.dumps(d))
    out = tmp_path / "out"
    assert main(["undistort", "--model", str(p), str(harp), "-o", str(out)]) == 1
    assert "refused" in capsys.readouterr().err
    assert not (out / harp.name).exists()


@pytest.mark.parametrize("name,text", [
    ("empty.yml", ""),
    ("binary.yml", "\x00\x01\x02\xff" * 20),
    ("syntax.yml", "%YAML:1.0\ncamera_matrix: [1, 2\n"),
    ("kstring.yml", "%YAML:1.0\ncamera_matrix: \"not a matrix\"\n"),
    ("empty.xml", ""),
    ("broken.xml", "<?xml version=\"1.0\"?><opencv_storage><camera_matrix>"),
    ("cameras.txt", "1\n"),
    ("notes.txt", "just some notes about the lens\n"),
    ("m.cameramodel", "{'lensmodel': 'LENSMODEL_OPENCV4', 'intrinsics': [1, 1, 1, 1, 0, 0, 0, 0],"
                      " 'imagersize': [800]}"),
    ("zero_focal.txt", "1 PINHOLE 640 480 0 0 320 240\n"),
    ("nan_focal.txt", "1 PINHOLE 640 480 nan nan 320 240\n"),
])
def test_malformed_third_party_files_are_one_line(tmp_path, name, text):
    """About 30 malformed files gave "internal error ... please report it"."""
    p = tmp_path / name
    p.write_text(text, encoding="latin-1")
    try:
        m = load_model_arg(str(p))
    except InputError as exc:
        assert "\n" not in str(exc) and str(p) in str(exc)
        return
    size = getattr(m, "image_size", None) or (640, 480)
    with pytest.raises(DegenerateModelError):  # loaded, but never used as a correction
        check_correction(m, *size)


def test_a_homography_is_no_change_of_area():
    """A plumb-line fit is known modulo a homography: one that shrinks the frame 0.3 times is
    still a correction (the area is judged after the homography is taken out), while a model
    that collapses the frame is refused by the local checks."""
    import numpy as np

    from calharp.models.base import _area_ratio_modulo_homography, check_correction

    hom = np.array([[0.3, 0.05, 10.0], [0.02, 0.35, 5.0], [1e-5, 2e-5, 1.0]])

    class Projective:
        def undistort(self, xy):
            v = np.c_[np.asarray(xy, float), np.ones(len(xy))] @ hom.T
            return v[:, :2] / v[:, 2:]

    check_correction(Projective(), 800, 600)
    n = 9
    gx, gy = np.meshgrid(np.linspace(0, 799, n), np.linspace(0, 599, n))
    p = np.column_stack([gx.ravel(), gy.ravel()])
    q = Projective().undistort(p)
    assert _area_ratio_modulo_homography(p.reshape(n, n, 2), q.reshape(n, n, 2)) == \
        pytest.approx(1.0, abs=1e-6)

    class Collapse:
        def undistort(self, xy):
            return np.asarray(xy, float) * 1e-3

    with pytest.raises(DegenerateModelError):
        check_correction(Collapse(), 800, 600)


def test_the_report_and_the_runner_fit_a_model_to_a_frame_alike():
    """One fitting of a model to a photo's frame (models.base.sized_for_frame): the report
    refuses and rescales exactly where measure does (a crop is not a resize for either)."""
    from calharp.errors import InputError
    from calharp.models.base import model_for_frame, sized_for_frame
    from calharp.models.formats import CameraCalibration
    from calharp.report import _fit_model

    k = np.array([[500.0, 0, 399.5], [0, 500.0, 299.5], [0, 0, 1]])
    cam = CameraCalibration(k, np.array([-0.05, 0.01, 0, 0, 0]), image_size=(800, 600))
    for w, h, scale, usable in [(800, 600, False, True), (400, 300, True, True),
                                (400, 300, False, False), (400, 400, True, False)]:
        in_report, why = _fit_model(cam, (w, h), scale)
        try:
            model_for_frame(cam, w, h, scale=scale)
            measured = True
        except InputError:
            measured = False
        assert (in_report is not None) == measured == usable, (w, h, scale)
        assert (why is None) == usable
    assert tuple(sized_for_frame(cam, 400, 300, scale=True).image_size) == (400, 300)
