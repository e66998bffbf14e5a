import numpy as np
import pytest

from laserkit.errors import InputError
from laserkit.geometry import (
    Rays,
    closest_points_between_lines,
    orthonormalize,
    rot_x,
    rot_z,
    rotation_angle,
    rotation_between,
    skew,
)


def test_closest_points_of_skew_lines():
    q1, q2, st = closest_points_between_lines([0, 0, 0], [1, 0, 0], [0, 1, 5], [0, 0, 1])
    np.testing.assert_allclose(q1, [[0, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(q2, [[0, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(st, [[0, -5]], atol=1e-12)


def test_closest_points_parallel_raises():
    with pytest.raises(InputError, match="parallel"):
        closest_points_between_lines([0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0])


def test_rays_normalise_and_broadcast():
    r = Rays([0, 0, 0], [[0, 0, 2], [3, 0, 0]])
    np.testing.assert_allclose(r.directions, [[0, 0, 1], [1, 0, 0]])
    assert r.origins.shape == (2, 3)
    np.testing.assert_allclose(r.at(np.array([1.0, 2.0])), [[0, 0, 1], [2, 0, 0]])
    with pytest.raises(InputError, match="zero-length"):
        Rays([0, 0, 0], [[0, 0, 0]])


def test_rotation_helpers():
    assert rotation_angle(rot_x(0.3)) == pytest.approx(0.3)
    assert rotation_angle(rot_z(-0.2).T @ rot_z(0.1)) == pytest.approx(0.3)
    R = rotation_between([0, 0, 1], [1, 0, 0])
    np.testing.assert_allclose(R @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    noisy = rot_x(0.5) + 1e-3
    Q = orthonormalize(noisy)
    np.testing.assert_allclose(Q.T @ Q, np.eye(3), atol=1e-12)
    v, w = np.array([1.0, 2, 3]), np.array([-1.0, 0.5, 2])
    np.testing.assert_allclose(skew(v) @ w, np.cross(v, w))


def test_left_jacobian_maps_rotvec_changes_to_small_rotations_about_fixed_axes():
    from scipy.spatial.transform import Rotation

    from laserkit.geometry import left_jacobian

    rng = np.random.default_rng(4)
    for phi in (np.zeros(3), np.array([0.0, 0.0, np.radians(60.0)]), rng.normal(0.0, 1.0, 3), np.full(3, 1e-8)):
        J = left_jacobian(phi)
        R0 = Rotation.from_rotvec(phi)
        for k in range(3):
            d = np.zeros(3)
            d[k] = 1e-6
            # Exp(phi + d) Exp(phi)^-1 = Exp(J d) to first order
            got = (Rotation.from_rotvec(phi + d) * R0.inv()).as_rotvec() / 1e-6
            np.testing.assert_allclose(got, J[:, k], atol=1e-5)
    np.testing.assert_allclose(left_jacobian(np.zeros(3)), np.eye(3))
