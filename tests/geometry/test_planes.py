import numpy as np
import pytest

from laserkit.errors import EstimationError, InputError
from laserkit.geometry import Plane, Pose, intersect_rays_plane, matrix_from_rotvec


def test_sign_convention_flips_to_positive_distance():
    p = Plane([0, 0, -2.0], -1000.0)
    np.testing.assert_allclose(p.normal, [0, 0, 1])
    assert p.distance_mm == pytest.approx(500.0)


def test_from_points_and_signed_distance():
    p = Plane.from_points([[0, 0, 100], [10, 0, 100], [0, 10, 100]])
    np.testing.assert_allclose(p.normal, [0, 0, 1], atol=1e-12)
    assert p.distance_mm == pytest.approx(100)
    np.testing.assert_allclose(p.signed_distance([[0, 0, 110], [5, 5, 90]]), [10, -10])


def test_collinear_points_raise():
    with pytest.raises(EstimationError, match="collinear"):
        Plane.from_points([[0, 0, 0], [1, 1, 1], [2, 2, 2]])


def test_zero_normal_raises():
    with pytest.raises(InputError, match="zero"):
        Plane([0, 0, 0], 1.0)


def test_batch_ray_plane_intersection(rng):
    plane = Plane([0.1, -0.2, 1.0], 1500.0)
    dirs = rng.normal(0, 0.3, (100, 3))
    dirs[:, 2] = 1.0
    pts, t, ok = intersect_rays_plane(np.zeros(3), dirs, plane)
    assert ok.all()
    np.testing.assert_allclose(plane.signed_distance(pts), 0, atol=1e-9)
    np.testing.assert_allclose(pts, t[:, None] * dirs, atol=1e-9)


def test_parallel_and_behind_rays_are_invalid():
    plane = Plane([0, 0, 1.0], 100.0)
    pts, t, ok = intersect_rays_plane(np.zeros(3), [[1, 0, 0], [0, 0, -1], [0, 0, 1]], plane)
    assert ok.tolist() == [False, False, True]
    assert np.isnan(t[:2]).all()
    np.testing.assert_allclose(pts[2], [0, 0, 100])


def test_transformed_plane(rng):
    plane_b = Plane([0.2, 0.1, 1.0], 800.0, frame="b")
    a_from_b = Pose.from_rt(matrix_from_rotvec([0.1, 0.2, -0.3]), [10, -20, 30], "a", "b")
    plane_a = plane_b.transformed(a_from_b)
    pts_b = plane_b.project(rng.normal(0, 100, (5, 3)))
    np.testing.assert_allclose(plane_a.signed_distance(a_from_b.apply(pts_b)), 0, atol=1e-9)
    assert plane_a.frame == "a"
    with pytest.raises(InputError, match="frame"):
        plane_b.transformed(a_from_b.inverse())


def test_basis_is_orthonormal():
    p = Plane([0.3, -0.5, 0.8], 10.0)
    e1, e2 = p.basis()
    np.testing.assert_allclose(np.cross(e1, e2), p.normal, atol=1e-12)
    assert abs(e1 @ p.normal) < 1e-12
