"""Distortion models: round trips, Jacobians, OpenCV agreement, model files."""

import json

import cv2
import numpy as np
import pytest

from calharp.models import (
    SCHEMA,
    DistortionModel,
    DivisionModel,
    OpenCVModel,
    PolyModel,
    RadialModel,
    load_model,
    save_model,
)
from calharp.models.base import frame_grid
from calharp.models.poly import basis, monomial_exponents, n_terms

SIZE = (3504, 2336)


def _poly_like(true: DistortionModel, degree: int = 11) -> PolyModel:
    """A poly model approximating `true` (least squares on a grid)."""
    pm = PolyModel(SIZE, degree)
    g = frame_grid(SIZE, 40.0)
    u, v = pm._normalise(g)
    m = basis(u, v, degree)
    uq, vq = pm._normalise(true.undistort(g))
    cx = np.linalg.lstsq(m, uq, rcond=None)[0]
    cy = np.linalg.lstsq(m, vq, rcond=None)[0]
    return PolyModel(SIZE, degree, cx, cy)


def make_models() -> dict[str, DistortionModel]:
    radial = RadialModel(SIZE, [0.02, 0.004, -0.002], centre=(1780.0, 1150.0),
                         tangential=(2e-4, -1e-4))
    division = DivisionModel(SIZE, [0.019, 0.002], centre=(1740.0, 1175.0))
    opencv = OpenCVModel(SIZE, {"k1": -0.02, "k2": 0.01, "k3": 0.001, "k4": 0.1, "p1": 1e-4,
                                "p2": -2e-4, "s1": 1e-4, "s4": 2e-4}, centre=(1760.0, 1160.0))
    return {"radial": radial, "division": division, "opencv": opencv,
            "poly": _poly_like(RadialModel(SIZE, [-0.02, 0.003], centre=(1790.0, 1140.0)))}


MODELS = make_models()


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n == "poly" else n
                                  for n in sorted(MODELS)])
def test_round_trip_over_frame(name):
    model = MODELS[name]
    g = frame_grid(SIZE, 20.0)  # dense, edges and corners included
    q = model.undistort(g)
    assert np.abs(q - g).max() > 20  # a real distortion (~40 px at the corners)
    back = model.distort(q)
    assert np.all(np.isfinite(back))
    assert np.abs(back - g).max() < 1e-4
    # and the other way round, from corrected points
    again = model.undistort(model.distort(g))
    assert np.abs(again - g).max() < 1e-4


@pytest.mark.parametrize("name", sorted(MODELS))
def test_jacobian_matches_finite_differences(name):
    model = MODELS[name]
    p = frame_grid(SIZE, 500.0)
    jac = model.jacobian(p)
    fd = DistortionModel.jacobian(model, p)
    assert np.abs(jac - fd).max() < 1e-6


@pytest.mark.parametrize("name", ["radial", "division", "opencv"])
def test_parameter_derivatives(name):
    model = MODELS[name]
    p = frame_grid(SIZE, 400.0)
    _, dq = model.dundistort_dparams(p)
    _, fd = DistortionModel.dundistort_dparams(model, p)
    scale = np.abs(fd).max(axis=(0, 1)) + 1e-12
    assert (np.abs(dq - fd).max(axis=(0, 1)) / scale).max() < 1e-5


def test_opencv_agrees_with_cv2():
    model = MODELS["opencv"]
    q = frame_grid(SIZE, 50.0)
    k, d = model.camera_matrix(), model.dist_coeffs()
    obj = np.column_stack([(q - model.centre) / model.focal, np.ones(len(q))])
    proj, _ = cv2.projectPoints(obj.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k, d)
    assert np.abs(proj.reshape(-1, 2) - model.distort(q)).max() < 1e-8
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    und = cv2.undistortPoints(q.reshape(-1, 1, 2), k, d, None, k, criteria=crit).reshape(-1, 2)
    assert np.abs(und - model.undistort(q)).max() < 1e-6


def test_opencv_undistort_of_many_points_from_the_grid_start():
    """Many points start Newton from a coarse grid's interpolated solution: the same
    corrected points (to the 1e-9 px tolerance) as each solved from its photo point, with as
    many converged, in a few iterations (a strong lens whose centre lies far outside the
    frame, like the discorpy line grid's fit, takes some 30 from the photo point)."""
    from calharp.models import opencv

    m = OpenCVModel((2560, 2160), {"k1": -0.0303, "k2": 0.00116, "k3": -4.5e-6, "p1": 2e-3,
                                   "s1": 1e-3}, centre=(11925.4, 612.7))
    rng = np.random.default_rng(3)
    p = rng.uniform([0, 0], [2559, 2159], (20000, 2))
    assert len(p) >= opencv.GRID_START_MIN
    x, y = m._solve(p, p)  # every point from itself
    alone = m._to_px(x, y)
    calls = []
    forward = m._map_n

    def counted(xa, ya):
        calls.append(xa.size)
        return forward(xa, ya)

    m._map_n = counted  # type: ignore[method-assign]
    batch = m.undistort(p)
    ok = np.all(np.isfinite(alone), axis=1)
    assert ok.all() and np.all(np.isfinite(batch))
    assert np.abs(batch - alone).max() < 1e-8
    assert np.abs(m.distort(batch) - p).max() < 1e-8
    # the map is evaluated at each point a few times only (the rest is the small grid's
    # nodes, solved from themselves)
    at_points = sum(calls)
    calls.clear()
    m._start_grid(p, 50)
    assert at_points - sum(calls) <= 4 * len(p)


def test_poly_gauge_and_params():
    model = MODELS["poly"]
    assert model.n_params == 2 * (n_terms(11) - 3) - 2 == 148
    # a fitted-like model built from params satisfies the gauge exactly
    rng = np.random.default_rng(1)
    m2 = model.with_params(1e-4 * rng.normal(size=model.n_params))
    e = monomial_exponents(11)
    idx = {tuple(x): i for i, x in enumerate(e)}
    assert m2.coef_x[idx[(1, 0)]] == 1 and m2.coef_y[idx[(0, 1)]] == 1
    assert m2.coef_x[idx[(0, 0)]] == 0 and m2.coef_x[idx[(0, 1)]] == 0
    assert m2.coef_x[idx[(2, 0)]] + m2.coef_y[idx[(1, 1)]] == 0
    assert m2.coef_x[idx[(1, 1)]] + m2.coef_y[idx[(0, 2)]] == 0
    assert np.allclose(m2.with_params(m2.params).coef_x, m2.coef_x, atol=1e-15)
    assert m2.gauge_violation() < 1e-15


def test_poly_identity_and_centre_fixed():
    m = PolyModel(SIZE, 5)
    p = frame_grid(SIZE, 300.0)
    assert np.allclose(m.undistort(p), p)
    assert np.allclose(m.distort(p), p)


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n == "poly" else n
                                  for n in sorted(MODELS)])
def test_json_round_trip(tmp_path, name):
    model = MODELS[name]
    model.meta["fit"] = {"rms_after_px": 0.01}
    path = tmp_path / "m.json"
    save_model(model, path, command="calharp fit photo*.png")
    d = json.loads(path.read_text())
    assert d["schema"] == SCHEMA and d["type"] == name
    assert d["provenance"]["command"] == "calharp fit photo*.png"
    assert "calharp_version" in d["provenance"] and "date" in d["provenance"]
    back = load_model(path)
    assert type(back) is type(model)
    assert back.image_size == model.image_size
    np.testing.assert_array_equal(back.params, model.params)
    assert back.to_dict()["parameters"] == model.to_dict()["parameters"]
    assert back.meta["fit"] == {"rms_after_px": 0.01}
    g = frame_grid(SIZE, 200.0)
    np.testing.assert_array_equal(back.undistort(g), model.undistort(g))
    np.testing.assert_allclose(back.distort(g), model.distort(g), atol=1e-9)
    assert not list(tmp_path.glob("*.tmp"))  # the temporary file is gone


def test_load_errors(tmp_path):
    d = MODELS["division"].to_dict()
    path = tmp_path / "bad.json"
    for key in ("type", "image_size", "parameters"):
        broken = dict(d)
        del broken[key]
        path.write_text(json.dumps(broken))
        with pytest.raises(ValueError, match=f"model file .*bad.json: missing key '{key}'"):
            load_model(path)
    path.write_text(json.dumps({**d, "schema": "calharp.model/9"}))
    with pytest.raises(ValueError, match="unknown schema"):
        load_model(path)
    path.write_text(json.dumps({**d, "type": "fisheye"}))
    with pytest.raises(ValueError, match="unknown model type 'fisheye'"):
        load_model(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="invalid JSON"):
        load_model(path)
    bad = json.loads(json.dumps(d))
    del bad["parameters"]["k"]
    path.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="missing key 'k' in 'parameters'"):
        load_model(path)
    path.write_text(json.dumps(d).replace('"k": [', '"k": [NaN, '))
    with pytest.raises(ValueError, match="non-finite"):
        load_model(path)


def test_input_checks():
    with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
        MODELS["radial"].undistort(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="image_size"):
        RadialModel((0, 10))
    with pytest.raises(ValueError, match="unknown OpenCV coefficients"):
        OpenCVModel(SIZE, {"k9": 1.0})
