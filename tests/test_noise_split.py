"""The noise of a photo separated from the shape of its strings (issue 19).

Synthetic photos of known straightness (straight, and bent by a known lens) at several SNR and
JPEG q30: the noise-separated shape ``shape_rms_px`` against the truth where the classic figure
(the seed's S, per edge) is off; the noise figure against the noise of the smoothed edges,
read from the truth curves; and the estimator itself, with and without a correlation of the
two edges' noise, on profiles of known noise.
"""

import numpy as np
import pytest

from calharp import measure_image
from calharp.pipeline import remeasure, remeasure_all
from calharp.results import NO_STRINGS, SHORT_STRINGS, summarize
from calharp.straightness import (
    common_profiles,
    cubic_interp,
    separate_noise,
    smooth_points,
    smoothing_covariance,
    tls_fit,
)
from calharp.synth import (
    HarpScene,
    Look,
    RadialLens,
    Strings,
    degrade_photo,
    edge_truth_distance,
    render,
)


def _profiles(rng, rho=0.0, bend=1e-5, n=900, noise=0.05):
    """Two edges 8 px apart of a parabola, with raw noise correlated by ``rho`` between them."""
    y = np.arange(float(n))
    common = rng.normal(0.0, noise, n)

    def edge(x0):
        e = np.sqrt(1 - rho) * rng.normal(0.0, noise, n) + np.sqrt(rho) * common
        return np.column_stack([x0 + e + bend * (y - n / 2) ** 2, y])

    raw = edge(0.0)
    a, b = smooth_points(raw), smooth_points(edge(8.0))
    ta = np.column_stack([bend * (a[:, 1] - n / 2) ** 2, a[:, 1]])
    tb = np.column_stack([8.0 + bend * (b[:, 1] - n / 2) ** 2, b[:, 1]])
    return a, b, ta, tb, smoothing_covariance(raw)


@pytest.mark.parametrize("rho", [0.0, 0.3])
def test_estimator_unbiased_and_correlated_noise(rho):
    """Independent noise: the noise and the shape's mean square come out unbiased, the error
    bars cover. Correlated noise (rho): the noise reads sqrt(1 - rho) low and the shape's mean
    square high by about rho times the smoothed noise's variance, as docs/method.md says."""
    rng = np.random.default_rng(5)
    ratio, err, pred_bias, se = [], [], [], []
    for _ in range(150):
        a, b, ta, tb, cov = _profiles(rng, rho=rho, bend=0.0)
        true_noise = np.sqrt(0.5 * (np.var(a[:, 0] - ta[:, 0]) + np.var(b[:, 0] - tb[:, 0])))
        sp = separate_noise(a, b, cov=cov)
        ratio.append(sp.noise_px / true_noise)
        err.append(sp.shape_ms_px2)  # the truth is a straight string: 0
        se.append(sp.shape_ms_err_px2)
        pred_bias.append(rho * true_noise**2)
    ratio, err = np.array(ratio), np.array(err)
    sem = err.std() / np.sqrt(len(err))
    if rho == 0:
        assert abs(ratio.mean() - 1.0) < 0.05
        assert abs(err.mean()) < 3 * sem
        # the standard error is that of the scatter, within 30%
        assert np.mean(se) == pytest.approx(err.std(), rel=0.3)
    else:
        assert ratio.mean() == pytest.approx(np.sqrt(1 - rho), abs=0.05)
        # the bias: rho s2 on the centre's noise, less what the TLS line takes of it
        assert err.mean() == pytest.approx(np.mean(pred_bias), rel=0.3)
        assert err.mean() > 5 * sem


def test_estimator_bent_string():
    """A parabola of 0.6 px RMS: its mean square comes back within 0.5%, and the noise within
    5%, though the bend is a hundred times the noise."""
    rng = np.random.default_rng(6)
    ratio, rel = [], []
    for _ in range(60):
        a, b, ta, tb, cov = _profiles(rng)
        true_noise = np.sqrt(0.5 * (np.var(a[:, 0] - ta[:, 0]) + np.var(b[:, 0] - tb[:, 0])))
        sp = separate_noise(a, b, cov=cov)
        truth = separate_noise(ta, tb, corr_px=24.0)
        ratio.append(sp.noise_px / true_noise)
        rel.append(sp.shape_ms_px2 / truth.centre_ms_px2 - 1)
    assert abs(np.mean(ratio) - 1) < 0.05
    assert abs(np.mean(rel)) < 0.005
    assert truth.centre_ms_px2 > 0.3


def test_cubic_interp_against_scipy():
    from scipy.interpolate import CubicSpline

    x = np.cumsum(np.random.default_rng(1).uniform(20, 40, 30))
    y = np.sin(x / 90.0)
    xi = np.linspace(x[0], x[-1], 333)
    ref = CubicSpline(x, y, bc_type="natural")(xi)
    assert np.max(np.abs(cubic_interp(x, y, xi) - ref)) < 1e-12


def test_common_profiles_need_overlap():
    a = np.column_stack([np.zeros(20), np.arange(20.0) * 30])
    assert common_profiles(a, a[:5] + [8, 0]) is None
    assert common_profiles(a, a[::-1] + [8, 0]) is not None  # order along the string is free
    assert separate_noise(a, a[15:] + [8, 3000], corr_px=24.0) is None


# --------------------------------------------------------------------------------------------
# photos
# --------------------------------------------------------------------------------------------
def _matcher(harp):
    from scipy.spatial import cKDTree

    pts = np.concatenate([e.points[::8] for e in harp.edges])
    label = np.concatenate([np.full(len(e.points[::8]), k) for k, e in enumerate(harp.edges)])
    tree = cKDTree(pts)

    def match(ln):
        d, i = tree.query(ln.points)
        k = np.bincount(label[i]).argmax()
        assert np.median(d) < 3.0
        return harp.edges[int(k)]

    return match


def _on_common_samples(a, b, va, vb):
    """Values at the points of two edges, at the samples :func:`common_profiles` uses
    (``a``'s, inside ``b``'s stretch), mean removed."""
    f = tls_fit(np.concatenate([a, b]))
    sa, sb = f.coordinates(a)[0], f.coordinates(b)[0]
    oa, ob = np.argsort(sa), np.argsort(sb)
    sa, va, sb, vb = sa[oa], va[oa], sb[ob], vb[ob]
    inside = (sa >= sb[0]) & (sa <= sb[-1])
    x, y = va[inside], cubic_interp(sb, vb, sa[inside])
    return x - x.mean(), y - y.mean()


def _noise_var(d, line):
    """The noise variance of a smoothed edge from its distances to the true curve: their
    variance, corrected for what removing their mean (the edge's bias) takes of the noise."""
    r = smoothing_covariance(line.raw_points)
    return float(np.var(d)) * np.trace(r) / (np.trace(r) - r.sum() / len(d))


def score(harp, res):
    """Of a measured synthetic photo: mean |classic - true| over the edges, |pooled shape -
    pooled true shape|, the true shape, estimated / true noise, the true noise and the true
    correlation of the two edges' noise (pooled over the strings)."""
    match = _matcher(harp)
    by: dict[int, dict[int, object]] = {}
    for ln in res.lines:
        if ln.string is not None:
            by.setdefault(ln.string, {})[ln.polarity] = ln
    classic, w, true_ms, true_n2, cov = [], [], [], [], np.zeros(3)
    for c in res.centres:
        pair = by.get(c.string, {})
        if c.split is None or set(pair) != {-1, 1}:
            continue
        a, b = pair[1], pair[-1]
        da, fa = edge_truth_distance(a.points, match(a))
        db, fb = edge_truth_distance(b.points, match(b))
        classic += [abs(a.rms_px - tls_fit(fa).rms_px), abs(b.rms_px - tls_fit(fb).rms_px)]
        # the truth at the same places: the feet of the smoothed points on the true curves
        truth = separate_noise(fa, fb, corr_px=24.0)
        w.append(c.split.n_samples)
        true_ms.append(truth.centre_ms_px2)
        true_n2.append(0.5 * (_noise_var(da, a) + _noise_var(db, b)))
        # the noise of each edge (distance to its true curve) on the common samples
        na, nb = _on_common_samples(a.points, b.points, da, db)
        cov += [na @ nb, na @ na, nb @ nb]
    w = np.array(w) / np.sum(w)
    true_shape = float(np.sqrt(np.sum(w * true_ms)))
    true_noise = float(np.sqrt(np.sum(w * true_n2)))
    s = res.summary
    return (float(np.mean(classic)), abs(s.shape_rms_px - true_shape), true_shape,
            s.noise_px / true_noise, true_noise, cov[0] / np.sqrt(cov[1] * cov[2]))


CONDITIONS = {  # (contrast, noise, JPEG quality)
    "snr100": (100.0, 1.0, None),
    "snr30": (100.0, 10 / 3, None),
    "snr10": (100.0, 10.0, None),
    "jpeg30": (100.0, 1.0, 30),
}
#: straight strings, and strings bent by a lens that leaves about what a correction does
LENSES = {"straight": None, "bent": -0.4}


@pytest.mark.parametrize("cond", list(CONDITIONS))
@pytest.mark.parametrize("lens", list(LENSES))
@pytest.mark.slow
def test_shape_against_truth(lens, cond):
    """Three photos (strings at 10, 45 and 97 degrees) per lens and condition:

    - the noise-separated shape is within 0.005 px of the truth (mean over the photos),
      in particular where the classic figure is off by 0.015 px or more (SNR 10);
    - on clean photos (SNR 100) the two figures agree within the noise floor (0.004 px);
    - the noise figure is within 20% of the true noise of the smoothed edges (JPEG q30 too:
      on these 6 px strings its blocks hardly correlate the two edges; where they do, see
      docs/method.md and benchmarks/bench_noise_split.py).
    """
    contrast, noise, q = CONDITIONS[cond]
    rows = []
    for seed, angle in ((1, 10.0), (2, 45.0), (3, 97.0)):
        scene = HarpScene(1200, 900, Strings(n_strings=10, angle_deg=angle, string_width_px=6.0),
                          look=Look(contrast=contrast, noise=noise, seed=seed))
        harp = render(scene if LENSES[lens] is None else scene.with_corner_shift(LENSES[lens]))
        img = harp.image if q is None else degrade_photo(harp.image, jpeg_quality=q)
        rows.append(score(harp, measure_image(img)))
    r = np.array(rows)
    classic, shape, true = r[:, 0].mean(), r[:, 1].mean(), r[:, 2].mean()
    print(f"{lens} {cond}: classic off {classic:.4f} px, shape off {shape:.4f} px (true "
          f"{true:.4f}), noise est/true {np.round(r[:, 3], 3)} (true {r[:, 4].mean():.4f} px, "
          f"edge noise correlation {np.round(r[:, 5], 2)})")
    assert shape <= 0.005
    if cond == "snr10":
        assert classic >= 0.015  # where the classic figure is off
    if cond == "snr100":
        assert classic <= 0.004 and shape <= 0.004
    # also with JPEG, though its blocks (and the pixels a thin string's two edges share)
    # correlate the two edges' noise a little (rho, printed; test_jpeg_blocks_aligned)
    assert np.all(np.abs(r[:, 3] - 1.0) <= 0.2)
    if lens == "bent":
        assert true > 0.01


def test_remeasure_splits_after_correction():
    """After correction by the true lens a bent harp's shape falls to the straight floor, the
    noise stays that of the edges."""
    lens = RadialLens.for_corner_shift(1200, 900, -30.0)
    harp = render(HarpScene(1200, 900, Strings(n_strings=8, angle_deg=10), lens=lens,
                            look=Look(noise=3.0, seed=3)))
    res = measure_image(harp.image)
    after = remeasure(res, lens)
    b, a = res.summary, after.summary
    assert b.shape_rms_px > 0.3
    assert a.shape_rms_px < 0.005
    assert a.noise_px == pytest.approx(b.noise_px, rel=0.2)
    # the two short strings in the corners are not split (too short a stretch)
    assert a.n_strings_split == b.n_strings_split >= 6
    # every centre line carries its split, in the JSON too
    d = after.to_dict()
    for c, cd in zip(after.centres, d["centres"], strict=True):
        if c.split is None:
            assert cd["shape_rms_px"] is None and cd["split_note"] == SHORT_STRINGS
        else:
            assert cd["shape_rms_px"] == c.split.shape_rms_px and cd["split_note"] is None
    assert d["summary"]["shape_rms_px"] == pytest.approx(a.shape_rms_px)


def test_remeasure_all_corrects_each_line_once():
    """A photo and the same photo with some of its centre lines only (as calibrate remeasures
    them): the same results as remeasured one by one, bit for bit, each distinct line through
    the model once."""
    from dataclasses import replace

    lens = RadialLens.for_corner_shift(800, 600, -12.0)
    harp = render(HarpScene(800, 600, Strings(n_strings=6, angle_deg=10), lens=lens,
                            look=Look(noise=2.0, seed=5)))
    res = measure_image(harp.image)
    kept = replace(res, lines=res.centres[1:], centres=[])
    calls = []

    def model(xy):
        calls.append(len(xy))
        return lens.undistort(xy)

    together = remeasure_all([kept, res], model)
    # every distinct line's points in one call (an implicit model solves them together)
    assert calls == [sum(len(ln.raw_points) for ln in res.lines + res.centres)]
    alone = [remeasure(kept, lens), remeasure(res, lens)]
    for a, b in zip(together, alone, strict=True):
        assert a.to_dict() == b.to_dict()
        for la, lb in zip(a.lines + a.centres, b.lines + b.centres, strict=True):
            assert np.array_equal(la.points, lb.points)
            assert (la.outlier, la.angle_deg, la.split) == (lb.outlier, lb.angle_deg, lb.split)
    assert together[1].summary == alone[1].summary


def test_remeasure_refuses_points_the_model_cannot_correct():
    """A model whose map cannot be inverted at some of the photo's points (NaN, as an implicit
    OpenCV map whose Newton iterations do not converge) is refused in one line that counts
    them, instead of failing inside the smoothing."""
    from calharp.io import InputError

    harp = render(HarpScene(800, 600, Strings(n_strings=6, angle_deg=10),
                            look=Look(noise=2.0, seed=5)))
    res = measure_image(harp.image)

    def model(xy):
        q = np.array(xy, dtype=np.float64)
        q[q[:, 0] > 700] = np.nan  # not invertible on the right of the frame
        return q

    n_bad = sum(int((ln.raw_points[:, 0] > 700).sum()) for ln in res.lines + res.centres)
    assert n_bad > 0
    with pytest.raises(InputError, match=f"cannot correct {n_bad} of .* edge points"):
        remeasure(res, model)
    with pytest.raises(InputError, match=f"cannot correct {n_bad} of .* edge points"):
        measure_image(harp.image, model=model)


def test_unpaired_says_why():
    harp = render(HarpScene(800, 600, Strings(n_strings=4), look=Look(noise=1.0, seed=2)))
    res = measure_image(harp.image)
    lonely = [ln.__class__(**{**ln.__dict__, "string": None}) for ln in res.lines]
    s = summarize(lonely, strings=[])
    assert s.shape_rms_px is None and s.noise_px is None
    assert s.split_note == NO_STRINGS and "not available" in s.split_note
    assert s.rms_px is not None  # the classic figure stays


# --------------------------------------------------------------------------------------------
# the commands
# --------------------------------------------------------------------------------------------
def _write(tmp_path, name, image):
    import cv2

    p = tmp_path / name
    cv2.imwrite(str(p), image)
    return p


def test_measure_outputs_the_split(tmp_path, capsys):
    """The text table, the JSON and the CSV carry the same noise-separated figures."""
    import csv
    import json

    from calharp.cli import main

    harp = render(HarpScene(900, 700, Strings(n_strings=5),
                            look=Look(noise=6.0, seed=4)).with_corner_shift(-10.0))
    photo = _write(tmp_path, "h.png", harp.image)
    j, c = tmp_path / "r.json", tmp_path / "r.csv"
    assert main(["measure", str(photo), "--json", str(j), "--csv", str(c)]) == 0
    assert main(["measure", str(photo)]) == 0
    out = capsys.readouterr().out
    rep = json.loads(j.read_text())
    im = rep["images"][0]
    s = im["summary"]
    assert s["shape_rms_px"] is not None and s["split_note"] is None
    assert f"noise separated: shape {s['shape_rms_px']:.4f} +- {s['shape_rms_err_px']:.4f} px, " \
           f"edge noise {s['noise_px']:.4f} px" in out
    assert rep["summary"]["shape_rms_px"] == pytest.approx(s["shape_rms_px"])
    cen = {cd["string"]: cd for cd in im["centres"]}
    assert all("shape_rms_px" in cd and "noise_px" in cd for cd in cen.values())
    rows = list(csv.DictReader(c.open()))
    assert rows and all(r["string_shape_rms_px"] for r in rows)
    for r in rows:
        assert float(r["string_noise_px"]) == pytest.approx(cen[int(r["string"])]["noise_px"],
                                                             abs=1e-6)
    for cd in cen.values():  # the per-string table
        assert f"{cd['shape_rms_px']:>9.4f} {cd['shape_rms_err_px']:>7.4f} " \
               f"{cd['noise_px']:>9.4f}" in out


def test_unpaired_edges_say_not_available(tmp_path, capsys):
    """Bars too wide to pair as strings: their edges measured, the split not available."""
    import json

    from calharp.cli import main

    harp = render(HarpScene(900, 700, Strings(n_strings=2, string_width_px=120.0, spacing_px=400.0),
                            look=Look(noise=1.0, seed=5)))
    photo = _write(tmp_path, "bars.png", harp.image)
    j = tmp_path / "r.json"
    main(["measure", str(photo), "--json", str(j), "--pairs", "keep", "--keep-steps"])
    out = capsys.readouterr().out
    rep = json.loads(j.read_text())
    s = rep["images"][0]["summary"]
    assert s["n_lines"] >= 2 and s["rms_px"] is not None
    assert s["shape_rms_px"] is None and s["split_note"] == NO_STRINGS
    assert "noise separated: not available: no string has both of its edges" in out


def test_validate_gives_shape_beside_classic(tmp_path, capsys):
    """validate with the true lens: the classic after-figure is the noise floor, the shape
    after it near 0; both in the table, the JSON and the CSV."""
    import csv
    import json

    import cv2

    from calharp.cli import main

    lens = RadialLens.for_corner_shift(900, 700, -15.0)
    harp = render(HarpScene(900, 700, Strings(n_strings=6), lens=lens,
                            look=Look(noise=8.0, seed=6)))
    photo = _write(tmp_path, "h.png", harp.image)
    model = tmp_path / "m.yml"  # the true lens as an OpenCV calibration (f = r_norm)
    fs = cv2.FileStorage(str(model), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 900)
    fs.write("image_height", 700)
    fs.write("camera_matrix", np.array([[lens.r_norm, 0, lens.cx], [0, lens.r_norm, lens.cy],
                                        [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array([[lens.k1, lens.k2, 0.0, 0.0, lens.k3]]))
    fs.release()
    j, c = tmp_path / "v.json", tmp_path / "v.csv"
    assert main(["validate", "--model", str(model), str(photo), "--json", str(j),
                 "--csv", str(c)]) == 0
    assert main(["validate", "--model", str(model), str(photo)]) == 0
    out = capsys.readouterr().out
    rep = json.loads(j.read_text())
    after = rep["photos"][0]["after"]
    assert after["mean_line_rms_px"] > 0.01  # the noise of SNR 12
    assert after["shape_rms_px"] < 0.5 * after["mean_line_rms_px"]
    assert rep["after"]["shape_rms_px"] == pytest.approx(after["shape_rms_px"])
    assert "shape after" in out and f"{after['shape_rms_px']:.4f}" in out
    row = next(csv.DictReader(c.open()))
    assert float(row["shape_rms_after_px"]) == pytest.approx(after["shape_rms_px"])


def test_calibrate_held_out_shape():
    """Noisy photos (SNR 12) of a radial lens, fitted by a radial model: the held-out figure
    users read is the photos' noise, the held-out shape what the model leaves: near 0."""
    from calharp.calibration import calibrate

    lens = RadialLens.for_corner_shift(900, 700, -15.0)
    imgs = [render(HarpScene(900, 700, Strings(n_strings=6, angle_deg=a), lens=lens,
                             look=Look(noise=8.0, seed=s))).image
            for s, a in ((1, 10.0), (2, 100.0), (3, 50.0))]
    cal = calibrate(imgs, model="radial")
    for ph in cal.photos:
        assert ph.held_out_mean_line_rms_px > 0.015
        assert ph.held_out_shape_rms_px is not None
        assert ph.held_out_shape_rms_px < 0.4 * ph.held_out_rms_px
        assert ph.held_out_shape_rms_px <= ph.held_out_shape_rms_err_px + 0.003
        assert ph.in_sample.noise_px == pytest.approx(ph.before.noise_px, rel=0.2)
        held = ph.to_dict()["held_out"]
        assert held["shape_rms_px"] == ph.held_out_shape_rms_px
        assert ph.to_dict()["before"]["shape_rms_px"] > 0.3  # the lens's bend, before


def test_bundled_harp_split(harp_photo):
    """The bundled harp (SNR 61): a string in the vignetting's fall-off, whose two edges are
    not parallel, is left out of the pooled figures; the others' noise is that of an SNR-61
    photo, and before correction the shape is the strings' bend, noise hardly changing it."""
    res = measure_image(harp_photo)
    sp = [c.split for c in res.centres if c.split is not None]
    out = [s for s in sp if s.left_out]
    kept = [s for s in sp if not s.left_out]
    assert len(out) == 1 and len(kept) >= 8
    assert out[0].noise_px > 3 * np.median([s.noise_px for s in kept])
    s = res.summary
    assert 0.02 < s.noise_px < 0.06 and s.n_strings_split == len(kept)
    for c in res.centres:
        if c.split is not None and not c.split.left_out:
            assert c.split.shape_rms_px == pytest.approx(c.rms_px, rel=0.01)
