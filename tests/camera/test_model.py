import cv2
import numpy as np
import pytest

from laserkit.camera import CameraModel, inspect_camera, mono_camera, webcam_camera
from laserkit.errors import InputError

CAMERAS = [inspect_camera(), webcam_camera(), mono_camera(),
           CameraModel(800, 600, 700.0, 690.0, 410.0, 290.0, np.array([-0.3, 0.12, 0.002, -0.001, -0.02]))]


def image_pixels(cam, rng, n=5000):
    uv = np.column_stack([rng.uniform(-0.5, cam.width - 0.5, n), rng.uniform(-0.5, cam.height - 0.5, n)])
    corners = [[-0.5, -0.5], [cam.width - 0.5, -0.5], [-0.5, cam.height - 0.5], [cam.width - 0.5, cam.height - 0.5]]
    return np.vstack([corners, uv])


@pytest.mark.parametrize("cam", CAMERAS, ids=lambda c: f"{c.name}-{c.width}")
def test_project_matches_opencv(cam, rng):
    uv = image_pixels(cam, rng)
    pts = cam.unproject(uv) * rng.uniform(100, 5000, (uv.shape[0], 1))
    ours = cam.project(pts)
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, cam.dist)
    np.testing.assert_allclose(ours, ref.reshape(-1, 2), atol=1e-6)


@pytest.mark.parametrize("cam", CAMERAS, ids=lambda c: f"{c.name}-{c.width}")
def test_unproject_matches_opencv_over_whole_image(cam, rng):
    uv = image_pixels(cam, rng)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist, None, None, None, crit).reshape(-1, 2)
    rays = cam.unproject(uv)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(rays[:, :2] / rays[:, 2:], ref, atol=1e-6)
    # And it inverts project exactly.
    np.testing.assert_allclose(cam.project(rays), uv, atol=1e-8)


@pytest.mark.parametrize("cam", CAMERAS)
def test_project_jacobian_matches_finite_differences(rng, cam):
    """The written-out projection-with-Jacobian kernel against project (distort_normalized)."""
    pts = cam.unproject(image_pixels(cam, rng, 50)) * 1000
    uv, J = cam.project_jacobian(pts)
    np.testing.assert_allclose(uv, cam.project(pts), atol=1e-9)
    h = 1e-4
    for k in range(3):
        dp = np.zeros(3)
        dp[k] = h
        num = (cam.project(pts + dp) - cam.project(pts - dp)) / (2 * h)
        np.testing.assert_allclose(J[:, :, k], num, atol=1e-6)


def test_points_behind_camera():
    cam = webcam_camera()
    with pytest.raises(InputError, match="behind the camera"):
        cam.project([[0, 0, -100.0]])
    px = cam.project([[0, 0, -100.0], [0, 0, 100.0]], allow_behind=True)
    assert np.isnan(px[0]).all() and np.isfinite(px[1]).all()


def test_shape_errors_name_expected_and_got():
    cam = webcam_camera()
    with pytest.raises(InputError, match=r"expected shape \(N, 3\), got \(5, 2\)"):
        cam.project(np.zeros((5, 2)))
    with pytest.raises(InputError, match=r"expected shape \(N, 2\), got \(5, 3\)"):
        cam.unproject(np.zeros((5, 3)))


@pytest.mark.parametrize("kw, msg", [
    ({"fx": -1.0}, "focal length"),
    ({"fy": 0.0}, "focal length"),
    ({"cx": float("nan")}, "not finite"),
    ({"width": 0}, "width"),
    ({"dist": np.zeros(3)}, "dist"),
])
def test_invalid_intrinsics(kw, msg):
    base = dict(width=640, height=480, fx=500.0, fy=500.0, cx=320.0, cy=240.0)
    base.update(kw)
    with pytest.raises(InputError, match=msg):
        CameraModel(**base)


def test_scaled_keeps_rays():
    cam = webcam_camera().with_(dist=np.zeros(5))
    big = cam.scaled(2.0)
    # The centre of pixel (u, v) in the small image is at 2u + 0.5 in the big one.
    uv = np.array([[10.0, 20.0], [300.0, 400.0]])
    np.testing.assert_allclose(cam.unproject(uv), big.unproject(2 * uv + 0.5), atol=1e-12)


def test_ray_map_is_cached_and_consistent():
    cam = mono_camera()
    m1 = cam.ray_map()
    assert m1 is cam.ray_map()
    assert m1.shape == (480, 640, 3)
    np.testing.assert_allclose(m1[100, 200], cam.unproject([[200.0, 100.0]])[0], atol=1e-6)
    assert cam.ray_map(2).shape == (960, 1280, 3)
