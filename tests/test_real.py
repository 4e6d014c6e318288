"""Real photos: the bundled harp photo, and line grids from ../shared/data (skipped if absent)."""

import numpy as np
import pytest

from calharp import measure_image
from calharp.straightness import tls_fit


def _span(points):
    f = tls_fit(points)
    return float(np.ptp((points - f.centroid) @ f.direction))


@pytest.fixture(scope="module")
def harp_result(harp_photo):
    return measure_image(harp_photo)


def test_harp_every_string_both_edges_one_line_each(harp_result):
    res = harp_result
    strings = {}
    for ln in res.lines:
        assert ln.string is not None  # nothing unpaired: no ring, no frame
        strings.setdefault(ln.string, []).append(ln)
    # 11 strings cross this photo (10 fully, one inside the vignetting on the left)
    assert len(strings) >= 10
    for s, lines in strings.items():
        assert sorted(ln.polarity for ln in lines) == [-1, 1], f"string {s}"
    # the strings of the bright middle of the frame are measured from top to bottom
    middle = [ln for ln in res.lines if 500 < ln.points[:, 0].mean() < 1600]
    assert len(middle) >= 12
    for ln in middle:
        assert _span(ln.raw_points) > 0.85 * res.height, f"line {ln.id} cut short"


def test_harp_nothing_on_the_vignetting_ring(harp_result, harp_photo):
    from calharp.io import read_image

    gray = read_image(harp_photo).gray
    for ln in harp_result.lines:
        assert 80 <= ln.angle_deg <= 100  # the strings are near vertical; the ring is not
        # a string edge has the bright sheet on one side: the ring's dark band has not
        p = np.rint(ln.raw_points).astype(int)
        bright = np.percentile(gray[p[:, 1], np.clip(p[:, 0] + 6, 0, gray.shape[1] - 1)], 50)
        dark = np.percentile(gray[p[:, 1], np.clip(p[:, 0] - 6, 0, gray.shape[1] - 1)], 50)
        assert max(bright, dark) > 60


def test_harp_is_strongly_barrel(harp_result):
    # the source's own crude check says about 2.7 px RMS before correction
    assert 1.5 < harp_result.summary.rms_px < 6.0
    # strings bow away from the centre: the line's middle is farther from the image centre
    cx = harp_result.width / 2
    for ln in harp_result.lines:
        x = ln.raw_points[:, 0]
        if abs(x.mean() - cx) < 300 or _span(ln.raw_points) < 1000:
            continue
        ends = 0.5 * (x[:20].mean() + x[-20:].mean())
        mid = x[len(x) // 2 - 10: len(x) // 2 + 10].mean()
        assert abs(mid - cx) > abs(ends - cx)


@pytest.mark.slow
def test_line_grid_both_directions_joined_across_crossings(shared_photo):
    res = measure_image(shared_photo("discorpy/line_pattern_01.jpg"))
    ang = np.array([ln.angle_deg for ln in res.lines])
    horizontal = [ln for ln, a in zip(res.lines, ang, strict=True) if a < 45 or a > 135]
    vertical = [ln for ln, a in zip(res.lines, ang, strict=True) if 45 <= a <= 135]
    # about 35 grid lines each way, two edges each
    assert len(horizontal) >= 60 and len(vertical) >= 60
    # each edge crosses some 40 grid lines: joined, it spans the frame
    h_span = np.median([_span(ln.raw_points) for ln in horizontal])
    v_span = np.median([_span(ln.raw_points) for ln in vertical])
    assert h_span > 0.9 * res.width and v_span > 0.9 * res.height
    # the joins are right: a wrong join would show as a step of a grid spacing (62 px)
    assert max(ln.max_px for ln in res.lines) < 5.0


@pytest.mark.parametrize("name,before_min,after_max,held_max", [
    ("discorpy/line_pattern_01.jpg", 0.3, 0.012, 0.02),
    ("discorpy/GoPro8_line_pattern_2000x1500_fig1.jpg", 5.0, 0.04, 0.08),
])
@pytest.mark.slow
def test_line_grid_calibration(shared_photo, name, before_min, after_max, held_max):
    """One photo, lines of two directions: fit, and predict held-out lines (split alternately)."""
    import warnings

    from calharp import calibrate

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # FEW ORIENTATIONS: two directions only, said loudly
        cal = calibrate([shared_photo(name)], model="poly", validate="loo")
    ph = cal.photos[0]
    assert ph.before.mean_line_rms_px > before_min
    assert ph.in_sample.mean_line_rms_px < after_max
    assert ph.held_out_mean_line_rms_px < held_max
    assert any(w.code in ("few_orientations", "single_orientation") for w in cal.fit.warnings)
    assert cal.degree_chosen_by.code == "degree_held_out"
    assert str(cal.degree_chosen_by).startswith("held-out")
    # two directions leave maps x' = f(x), y' = g(y) unseen: the default model says so and
    # takes the radial family instead
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        auto = calibrate(cal.results, validate=0)
    assert auto.model.type_name == "radial"
    assert auto.model_chosen_by.code == "radial_too_few_orientations"
    assert auto.model_chosen_by.figures == {"n_orientations": 2, "needed": 4}
    assert auto.photos[0].in_sample.mean_line_rms_px < 0.6 * ph.before.mean_line_rms_px


@pytest.mark.slow
def test_gopro_radial_centre_near_published(shared_photo):
    from calharp import calibrate

    cal = calibrate([shared_photo("discorpy/GoPro8_line_pattern_2000x1500_fig1.jpg")],
                    model="division", validate=0)
    # discorpy's centre for the 4000x3000 original, halved; it corrected perspective first,
    # which straightness cannot see, so only rough agreement is expected
    published = ((2004.21 + 0.5) / 2 - 0.5, (1525.29 + 0.5) / 2 - 0.5)
    dx, dy = np.subtract(cal.model.centre, published)
    assert np.hypot(dx, dy) < 40
    assert cal.photos[0].in_sample.mean_line_rms_px < 0.2


@pytest.mark.slow
def test_gopro_opencv_fit_that_cannot_be_inverted_is_refused(shared_photo):
    """The GoPro grid's OpenCV (Brown) fit is an implicit map whose Newton iterations do not
    converge over part of the frame: calibrate refuses it in one line counting the points it
    cannot correct (it used to fail inside the smoothing on NaN points); the default choice
    still gives a model."""
    import warnings

    from calharp import calibrate
    from calharp.io import InputError

    res = measure_image(shared_photo("discorpy/GoPro8_line_pattern_2000x1500_fig1.jpg"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(InputError, match=r"refused: the fitted opencv model is not a "
                           r"correction of its own photos: .*: the model cannot correct \d+ of "
                           r"\d+ edge points"):
            calibrate([res], model="opencv", validate=0)
        auto = calibrate([res], validate="loo")
    assert auto.model.type_name != "opencv"
    assert auto.photos[0].in_sample.mean_line_rms_px < 0.3
