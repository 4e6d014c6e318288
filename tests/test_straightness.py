import numpy as np
import pytest

from calharp.straightness import gaussian_sigma, smooth_points, tls_fit


def test_tls_fit_analytic():
    # points at distance +-d from the line y = 2x + 1 alternately: RMS = d exactly
    s = np.linspace(0, 100, 201)
    d = 0.3 * np.where(np.arange(201) % 2 == 0, 1.0, -1.0)
    u = np.array([1.0, 2.0]) / np.sqrt(5)
    n = np.array([-u[1], u[0]])
    pts = np.array([0.0, 1.0]) + s[:, None] * u + d[:, None] * n
    fit = tls_fit(pts)
    assert fit.rms_px == pytest.approx(0.3, abs=1e-3)
    assert fit.max_px == pytest.approx(0.3, abs=2e-3)
    assert fit.peak_to_peak_px == pytest.approx(0.6, abs=4e-3)
    assert fit.angle_deg == pytest.approx(np.degrees(np.arctan2(2, 1)), abs=1e-6)
    assert np.sqrt(np.mean(fit.residuals_px**2)) == pytest.approx(fit.rms_px, rel=1e-9)


@pytest.mark.parametrize("angle", [0.0, 33.0, 90.0, 179.0])
def test_tls_angle_range(angle):
    a = np.radians(angle)
    pts = np.outer(np.arange(50.0), [np.cos(a), np.sin(a)])
    fit = tls_fit(pts)
    assert 0 <= fit.angle_deg < 180
    assert min(abs(fit.angle_deg - angle), 180 - abs(fit.angle_deg - angle)) < 1e-6
    assert fit.rms_px < 1e-9


def test_tls_rejects_bad_shape():
    with pytest.raises(ValueError, match="shape"):
        tls_fit(np.zeros((1, 2)))


def test_gaussian_sigma():
    assert gaussian_sigma(1) == 0
    assert gaussian_sigma(30) == pytest.approx(0.8 * np.sqrt(899))
    with pytest.raises(ValueError, match="t should be >= 1"):
        gaussian_sigma(0.5)


def test_smoothing_keeps_a_straight_line_straight():
    s = np.sort(np.random.default_rng(0).uniform(0, 1000, 1000))
    pts = np.column_stack([3 + 0.2 * s, 5 + s])  # irregular spacing on a straight line
    for t in (1, 10, 30, 60):
        sm = smooth_points(pts, t=t)
        assert tls_fit(sm).rms_px < 1e-9
        # about N / t points, spread over the whole line
        assert abs(len(sm) - len(pts) / t) <= 2
        assert np.ptp(sm[:, 1]) > 0.9 * np.ptp(pts[:, 1]) - 3 * gaussian_sigma(t)


def test_smoothing_reduces_white_noise_by_sqrt_t():
    rng = np.random.default_rng(1)
    n = 20000
    pts = np.column_stack([np.arange(n, dtype=float), rng.normal(0, 0.1, n)])
    raw = tls_fit(pts).rms_px
    for t in (10, 30):
        sm = smooth_points(pts, t=t)
        # a Gaussian of sigma s on white noise leaves std / sqrt(2 sqrt(pi) s)
        expect = raw / np.sqrt(2 * np.sqrt(np.pi) * gaussian_sigma(t))
        assert tls_fit(sm).rms_px == pytest.approx(expect, rel=0.15)


def test_smoothing_of_a_circle_arc_shrinks_by_sigma_squared_curvature():
    r = 5000.0
    theta = np.linspace(-0.1, 0.1, 1001)
    pts = r * np.column_stack([np.sin(theta), np.cos(theta)])
    sm = smooth_points(pts, t=30)
    spacing = r * (theta[1] - theta[0])
    sig = gaussian_sigma(30) * spacing
    mid = sm[len(sm) // 2]
    # a Gaussian moves a curve towards its centre by sigma^2 / (2 r) to first order
    assert np.hypot(*mid) == pytest.approx(r - sig**2 / (2 * r), abs=1e-3)


def test_smooth_points_input_checks():
    with pytest.raises(ValueError, match="shape"):
        smooth_points(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="positive integer"):
        smooth_points(np.zeros((5, 2)), m=0)
    one = smooth_points(np.array([[1.0, 2.0]]))
    assert one.shape == (1, 2)
