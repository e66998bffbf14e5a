import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from laserkit.errors import InputError
from laserkit.geometry import FrameMismatchError, Pose


def random_pose(rng, dst, src):
    R = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    return Pose.from_rt(R, rng.normal(0, 100, 3), dst, src)


def test_compose_and_apply(rng):
    a_from_b = random_pose(rng, "a", "b")
    b_from_c = random_pose(rng, "b", "c")
    a_from_c = a_from_b @ b_from_c
    assert (a_from_c.dst, a_from_c.src) == ("a", "c")
    p_c = rng.normal(0, 50, (10, 3))
    np.testing.assert_allclose(a_from_c.apply(p_c), a_from_b.apply(b_from_c.apply(p_c)), atol=1e-9)


def test_compose_refuses_mismatched_frames(rng):
    with pytest.raises(FrameMismatchError, match="'b' != 'x'"):
        random_pose(rng, "a", "b") @ random_pose(rng, "x", "c")


def test_inverse(rng):
    p = random_pose(rng, "cam1", "cam2")
    inv = p.inverse()
    assert inv.name == "cam2_from_cam1"
    np.testing.assert_allclose((p @ inv).matrix, np.eye(4), atol=1e-12)


def test_apply_single_point_and_shape_error(rng):
    p = random_pose(rng, "a", "b")
    assert p.apply([1.0, 2.0, 3.0]).shape == (1, 3)
    with pytest.raises(InputError, match=r"expected shape \(N, 3\), got \(4, 2\)"):
        p.apply(np.zeros((4, 2)))


def test_rejects_non_rotation():
    m = np.eye(4)
    m[0, 0] = 2.0
    with pytest.raises(InputError, match="not a rotation"):
        Pose(m, "a", "b")
    m = np.eye(4)
    m[0, 0] = -1.0  # reflection
    with pytest.raises(InputError, match="not a rotation"):
        Pose(m, "a", "b")


def test_rejects_nan_and_bad_last_row():
    m = np.eye(4)
    m[0, 3] = np.nan
    with pytest.raises(InputError, match="NaN"):
        Pose(m, "a", "b")
    m = np.eye(4)
    m[3, 0] = 1.0
    with pytest.raises(InputError, match="last row"):
        Pose(m, "a", "b")


def test_matrix_is_read_only(rng):
    p = random_pose(rng, "a", "b")
    with pytest.raises(ValueError):
        p.matrix[0, 0] = 5.0


def test_rotvec_roundtrip_and_distance(rng):
    rv = np.array([0.1, -0.2, 0.3])
    p = Pose.from_rotvec(rv, [1, 2, 3], "a", "b")
    np.testing.assert_allclose(p.rotvec, rv, atol=1e-12)
    q = Pose.from_rotvec(rv + [0, 0, 0.01], [1, 2, 4], "a", "b")
    dt, dr = p.distance_to(q)
    assert dt == pytest.approx(1.0)
    assert dr == pytest.approx(0.01, rel=0.01)  # rotvec increments compose only to first order


def test_from_list_names_the_key():
    with pytest.raises(InputError, match="camera_from_belt"):
        Pose.from_list([[1, 0, 0], [0, 1, 0]], "camera", "belt", name="camera_from_belt")
