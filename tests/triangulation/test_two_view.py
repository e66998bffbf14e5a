"""Two-view triangulation: against cv2.triangulatePoints, covariance against Monte Carlo, the
epipolar gate, shapes and errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from laserkit.camera import mono_camera, webcam_camera
from laserkit.camera.stereo import StereoRig, epipolar_distances
from laserkit.errors import EstimationError, InputError
from laserkit.geometry import rot_x, rot_y
from laserkit.triangulation.two_view import (
    TRIANGULATION_METHODS,
    _epipolar_px,
    _normalized,
    _params,
    _project_jac,
    triangulate,
)


def webcam_rig(baseline: float = 100.0) -> StereoRig:
    left = webcam_camera("left")
    right = webcam_camera("right").with_(fx=589.0, fy=588.0, cx=321.0, cy=238.0,
                                         dist=np.array([0.07, -0.18, 0.0005, -0.0003, 0.0]))
    return StereoRig.from_rt(left, right, rot_y(np.radians(-0.8)) @ rot_x(np.radians(0.2)), [-baseline, 0.4, 0.8])


def points(rng, n=40, zmin=600.0, zmax=2000.0):
    z = rng.uniform(zmin, zmax, n)
    return np.column_stack([rng.uniform(-0.3, 0.3, n) * z, rng.uniform(-0.2, 0.2, n) * z, z])


def pixels(rig, P):
    return rig.left.project(P), rig.right.project(rig.right_from_left.apply(P))


@pytest.mark.parametrize("method", TRIANGULATION_METHODS)
def test_noise_free_matches_cv2_triangulate_points(method, rng):
    rig = webcam_rig()
    P = points(rng)
    ul, ur = pixels(rig, P)
    t = triangulate(rig, ul, ur, method=method)
    np.testing.assert_allclose(t.points_mm, P, atol=1e-6)
    # OpenCV on undistorted ideal pixels with the rig's projection matrices.
    Pl, Pr = rig.projection_matrices()
    il = cv2.undistortPoints(ul.reshape(-1, 1, 2), rig.left.K, rig.left.dist, P=rig.left.K).reshape(-1, 2)
    ir = cv2.undistortPoints(ur.reshape(-1, 1, 2), rig.right.K, rig.right.dist, P=rig.right.K).reshape(-1, 2)
    X = cv2.triangulatePoints(Pl, Pr, il.T, ir.T)
    np.testing.assert_allclose(t.points_mm, (X[:3] / X[3]).T, atol=1e-3)
    assert t.reprojection_error_px.max() < 1e-6 and t.epipolar_distance_px.max() < 1e-6
    assert t.consistent.all() and t.method == method


def test_optimal_beats_dlt_on_noisy_pixels(rng):
    rig = webcam_rig()
    P = points(rng, 200)
    ul, ur = pixels(rig, P)
    ul, ur = ul + rng.normal(0, 0.3, ul.shape), ur + rng.normal(0, 0.3, ur.shape)
    opt = triangulate(rig, ul, ur, sigma_left_px=0.3, method="optimal")
    for m in ("dlt", "midpoint"):
        other = triangulate(rig, ul, ur, sigma_left_px=0.3, method=m)
        # Optimal = least reprojection error, point by point.
        assert np.all(np.sum(opt.reprojection_error_px**2, axis=1)
                      <= np.sum(other.reprojection_error_px**2, axis=1) + 1e-9)
    # Against cv2.triangulatePoints on the same noisy pixels: a few mm at most at 2 m.
    Pl, Pr = rig.projection_matrices()
    il = cv2.undistortPoints(ul.reshape(-1, 1, 2), rig.left.K, rig.left.dist, P=rig.left.K).reshape(-1, 2)
    ir = cv2.undistortPoints(ur.reshape(-1, 1, 2), rig.right.K, rig.right.dist, P=rig.right.K).reshape(-1, 2)
    X = cv2.triangulatePoints(Pl, Pr, il.T, ir.T)
    d = np.linalg.norm(opt.points_mm - (X[:3] / X[3]).T, axis=1)
    assert np.median(d) < 0.5 and d.max() < 5 * opt.position_std_mm.max()


def test_covariance_matches_monte_carlo(rng):
    rig = webcam_rig()
    X0 = np.array([[80.0, -50.0, 1500.0]])
    u0, v0 = pixels(rig, X0)
    n, sl, sr = 3000, 0.2, 0.3
    t = triangulate(rig, u0 + rng.normal(0, sl, (n, 2)), v0 + rng.normal(0, sr, (n, 2)), sigma_left_px=sl,
                    sigma_right_px=sr)
    mc = np.cov((t.points_mm - X0).T)
    pred = t.covariance_mm2[0]
    np.testing.assert_allclose(np.sqrt(np.diag(mc)), np.sqrt(np.diag(pred)), rtol=0.06)
    # Correlations (depth with y here) agree too.
    assert abs(mc[1, 2] / np.sqrt(mc[1, 1] * mc[2, 2]) - pred[1, 2] / np.sqrt(pred[1, 1] * pred[2, 2])) < 0.05
    # Bias: the mean error is within 4 standard errors (depth has a second-order bias of
    # Z (sigma_d / d)^2 ~ 0.13 mm here, depth being the inverse of the disparity).
    sem = np.sqrt(np.diag(pred) / n)
    assert np.all(np.abs((t.points_mm - X0).mean(axis=0)) < 4 * sem + [0, 0, 0.13])
    # The covariance is evaluated at each estimate: it varies only as Z^2 does (2 sigma_Z / Z = 1.8 %).
    assert np.std(t.depth_std_mm) / t.depth_std_mm.mean() < 0.025


@pytest.mark.parametrize("z", [600.0, 1000.0, 2000.0])
def test_depth_std_grows_with_z_squared_over_f_b(z):
    """A rectified rig without distortion: sigma_Z = Z^2 / (f b) * sqrt(s_l^2 + s_r^2) on the axis."""
    cam = webcam_camera().with_(dist=np.zeros(5))
    rig = StereoRig.from_rt(cam.with_(name="l"), cam.with_(name="r"), np.eye(3), [-100.0, 0, 0])
    X = np.array([[50.0, 0.0, z]])
    ul, ur = pixels(rig, X)
    t = triangulate(rig, ul, ur, sigma_left_px=0.1, sigma_right_px=0.2)
    expect = z**2 / (cam.fx * 100.0) * np.hypot(0.1, 0.2)
    assert t.depth_std_mm[0] == pytest.approx(expect, rel=0.01)


def test_unequal_sigmas_weight_the_images(rng):
    rig = webcam_rig()
    P = points(rng, 5)
    ul, ur = pixels(rig, P)
    ur = ur + [0.0, 0.8]  # the right pixels are off (within the epipolar gate)
    t = triangulate(rig, ul, ur, sigma_left_px=0.01, sigma_right_px=1.0)
    assert t.reprojection_error_px[:, 0].max() < 0.01  # the precise left image is kept
    assert t.reprojection_error_px[:, 1].min() > 0.3


def test_epipolar_gate_rejects_another_dot(rng):
    rig = webcam_rig()
    P = points(rng, 3)
    ul, ur = pixels(rig, P)
    bad = ur.copy()
    bad[1] += [0.0, 6.0]  # 6 px off its epipolar line: another dot
    with pytest.raises(EstimationError, match=r"not the same dot: point 1: .* px from each other's epipolar lines"):
        triangulate(rig, ul, bad)
    t = triangulate(rig, ul, bad, on_inconsistent="flag")
    assert t.consistent.tolist() == [True, False, True]
    assert t.epipolar_distance_px[1] > 2.0
    t = triangulate(rig, ul, bad, max_epipolar_px=None)
    assert t.consistent.all()
    with pytest.raises(EstimationError, match="max 10 px"):
        triangulate(rig, ul, ur + [0.0, 12.0], max_epipolar_px=10.0)


def test_swapped_images_and_parallel_rays_are_estimation_errors(rng):
    rig = webcam_rig()
    P = points(rng, 1)
    ul, ur = pixels(rig, P)
    with pytest.raises(EstimationError, match="behind a camera"):
        triangulate(rig, ur, ul, max_epipolar_px=None)
    cam = webcam_camera().with_(dist=np.zeros(5))
    parallel = StereoRig.from_rt(cam, cam, np.eye(3), [-100.0, 0, 0])
    with pytest.raises(EstimationError, match="infinity|parallel|behind"):
        triangulate(parallel, [[320.0, 240.0]], [[320.0, 240.0]])


def test_shapes_and_to_dict(rng):
    rig = webcam_rig()
    P = points(rng, 7)
    ul, ur = pixels(rig, P)
    t = triangulate(rig, ul[0], ur[0], sigma_left_px=0.05)
    assert t.points_mm.shape == (1, 3) and len(t) == 1
    assert t.covariance_mm2.shape == (1, 3, 3) and t.std_mm.shape == (1, 3)
    t = triangulate(rig, ul, ur, sigma_left_px=np.full(7, 0.05), sigma_right_px=0.1)
    assert t.points_mm.shape == (7, 3) and t.reprojection_error_px.shape == (7, 2)
    assert t.sigma_px.shape == (7, 2) and np.allclose(t.sigma_px[:, 1], 0.1)
    assert np.allclose(t.covariance_mm2, np.transpose(t.covariance_mm2, (0, 2, 1)))
    d = t.to_dict(3)
    assert {"point_mm", "left_px", "right_px", "reprojection_error_px", "epipolar_distance_px", "std_mm",
            "covariance_mm2", "range_mm"} <= set(d)
    assert np.allclose(d["point_mm"], P[3], atol=1e-6)
    with pytest.raises(InputError, match="out of range"):
        t.to_dict(7)


def test_input_errors():
    rig = webcam_rig()
    with pytest.raises(InputError, match="differ in shape"):
        triangulate(rig, np.zeros((2, 2)), np.zeros((3, 2)))
    with pytest.raises(InputError, match=r"expected shape \(N, 2\)"):
        triangulate(rig, np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(InputError, match="NaN"):
        triangulate(rig, [[np.nan, 1.0]], [[1.0, 1.0]])
    with pytest.raises(InputError, match="sigma_left_px"):
        triangulate(rig, [[300.0, 200.0]], [[250.0, 200.0]], sigma_left_px=0.0)
    with pytest.raises(InputError, match="sigma_right_px"):
        triangulate(rig, [[300.0, 200.0]], [[250.0, 200.0]], sigma_right_px=[0.1, 0.2])
    with pytest.raises(InputError, match="method"):
        triangulate(rig, [[300.0, 200.0]], [[250.0, 200.0]], method="sturm")
    with pytest.raises(InputError, match="on_inconsistent"):
        triangulate(rig, [[300.0, 200.0]], [[250.0, 200.0]], on_inconsistent="ignore")
    with pytest.raises(InputError, match="max_epipolar_px"):
        triangulate(rig, [[300.0, 200.0]], [[250.0, 200.0]], max_epipolar_px=-1.0)
    with pytest.raises(InputError, match="StereoRig"):
        triangulate("rig.yaml", [[300.0, 200.0]], [[250.0, 200.0]])
    with pytest.raises(InputError, match="no points"):
        triangulate(rig, np.zeros((0, 2)), np.zeros((0, 2)))


def test_internal_models_agree_with_the_camera(rng):
    """The written-out projection, undistortion and epipolar distance equal the library's."""
    rig = webcam_rig()
    P = points(rng, 30)
    for cam in (rig.left, rig.right, mono_camera()):
        uv, J = _project_jac(_params(cam), P)
        np.testing.assert_allclose(uv, cam.project(P), atol=1e-9)
        np.testing.assert_allclose(J, cam.project_jacobian(P)[1], rtol=1e-9, atol=1e-12)
        for k in range(0, 30, 2):  # the plain-float path for one or two points
            uv2, J2 = _project_jac(_params(cam), P[k:k + 2])
            np.testing.assert_allclose(uv2, uv[k:k + 2], atol=1e-9)
            np.testing.assert_allclose(J2, J[k:k + 2], rtol=1e-9, atol=1e-12)
    # Undistortion, including the corners of a strongly distorted lens.
    mono = mono_camera()
    strong = StereoRig.from_rt(mono, mono.with_(name="r"), np.eye(3), [-60.0, 0, 0])
    grid = np.array([[u, v] for u in (0.0, 100.0, 320.0, 639.0) for v in (0.0, 240.0, 479.0)])
    prm = np.repeat(_params(strong.left, strong.right), len(grid), axis=0)
    xl, xr = _normalized(strong, prm, grid, grid)
    np.testing.assert_allclose(xl, mono.normalized_from_pixels(grid), atol=1e-10)
    ul, ur = rng.uniform(0, 480, (20, 2)), rng.uniform(0, 480, (20, 2))
    np.testing.assert_allclose(
        _epipolar_px(rig, rig.left.normalized_from_pixels(ul), rig.right.normalized_from_pixels(ur)),
        epipolar_distances(rig, ul, ur), atol=1e-9)


def test_single_point_fast_path_equals_the_vectorised_one(rng):
    """One point goes through a plain-float Gauss-Newton; it gives what the array code gives."""
    rig = webcam_rig()
    P = points(rng, 6)
    ul, ur = pixels(rig, P)
    ul, ur = ul + rng.normal(0, 0.2, ul.shape), ur + rng.normal(0, 0.2, ur.shape)
    many = triangulate(rig, ul, ur, sigma_left_px=0.1, sigma_right_px=0.3)
    for k in range(6):
        one = triangulate(rig, ul[k], ur[k], sigma_left_px=0.1, sigma_right_px=0.3)
        # (the array loop iterates until every point has converged: differences at the 1e-5 tolerance)
        np.testing.assert_allclose(one.points_mm[0], many.points_mm[k], atol=2e-5)
        np.testing.assert_allclose(one.covariance_mm2[0], many.covariance_mm2[k], rtol=1e-5, atol=1e-12)
        np.testing.assert_allclose(one.reprojection_error_px[0], many.reprojection_error_px[k], atol=1e-5)
