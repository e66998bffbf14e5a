import numpy as np
import pytest

from laserkit.errors import EstimationError, InputError
from laserkit.geometry import Plane, fit_plane, fit_plane_ransac


def noisy_plane_points(rng, plane, n, sigma):
    e1, e2 = plane.basis()
    ab = rng.uniform(-200, 200, (n, 2))
    pts = plane.point + ab[:, :1] * e1 + ab[:, 1:] * e2
    return pts + rng.normal(0, sigma, (n, 1)) * plane.normal


def test_fit_recovers_plane_under_noise(rng):
    true = Plane([0.2, -0.3, 1.0], 750.0)
    pts = noisy_plane_points(rng, true, 2000, 0.1)
    fit = fit_plane(pts)
    assert np.degrees(fit.plane.angle_to(true)) < 0.01
    assert fit.plane.distance_mm == pytest.approx(true.distance_mm, abs=0.05)
    assert fit.rms_mm == pytest.approx(0.1, rel=0.1)
    # The predicted uncertainty matches the scatter of repeated fits.
    errs = []
    for k in range(200):
        f = fit_plane(noisy_plane_points(np.random.default_rng(k), true, 200, 0.1))
        errs.append(f.plane.distance_mm - true.distance_mm)
    assert np.std(errs) == pytest.approx(fit_plane(noisy_plane_points(rng, true, 200, 0.1)).distance_std_mm, rel=0.3)


def test_ransac_ignores_outliers(rng):
    true = Plane([0.0, 0.4, 1.0], 300.0)
    pts = noisy_plane_points(rng, true, 500, 0.05)
    outliers = rng.uniform(-300, 300, (200, 3)) + [0, 0, 300]
    fit = fit_plane_ransac(np.vstack([pts, outliers]), threshold_mm=0.3, seed=1)
    assert np.degrees(fit.plane.angle_to(true)) < 0.05
    assert fit.inliers[:500].mean() > 0.99
    assert fit.inliers[500:].mean() < 0.1
    again = fit_plane_ransac(np.vstack([pts, outliers]), threshold_mm=0.3, seed=1)
    np.testing.assert_array_equal(fit.inliers, again.inliers)


def test_fit_errors():
    with pytest.raises(EstimationError, match="at least 3"):
        fit_plane([[0, 0, 0], [1, 0, 0]])
    with pytest.raises(EstimationError, match="collinear"):
        fit_plane([[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]])
    with pytest.raises(InputError, match=r"expected shape \(N, 3\)"):
        fit_plane(np.zeros((5, 2)))
    with pytest.raises(InputError, match="threshold_mm"):
        fit_plane_ransac(np.zeros((5, 3)), threshold_mm=0)
