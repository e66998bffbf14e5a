import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from laserkit.errors import InputError
from laserkit.geometry import FrameMismatchError, Pose
from laserkit.robot.dh import DHChain, DHJoint, chain_from_rows, dh_matrix

D = math.radians


# ---------------------------------------------------------------- an independent FK, written from the table
def Rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def Rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def Tx(a):
    m = np.eye(4)
    m[0, 3] = a
    return m


def Tz(d):
    m = np.eye(4)
    m[2, 3] = d
    return m


def published_fk_by_hand(t0, t1, t2):
    """The published table, row by row: RotX(alpha_{i-1}) TransX(a_{i-1}) RotZ(theta_i) TransZ(d_i)."""
    T01 = Rx(0) @ Tx(0) @ Rz(t0) @ Tz(100)
    T12 = Rx(D(-90)) @ Tx(50) @ Rz(t1 - D(90)) @ Tz(0)
    T23 = Rx(0) @ Tx(100) @ Rz(t2 + D(180)) @ Tz(0)
    T3F = Rx(D(90)) @ Tx(0) @ Rz(0) @ Tz(68)
    return [T01, T01 @ T12, T01 @ T12 @ T23, T01 @ T12 @ T23 @ T3F]


def published_chain(**kw):
    return chain_from_rows([(0, 0, 100), (-90, 50, 0), (0, 100, 0)], offsets_deg=[0, -90, 180],
                           tool=dh_matrix(D(90), 0, 0, 68), **kw)


def test_fk_matches_hand_written_table(rng):
    chain = published_chain()
    q = rng.uniform(-math.pi, math.pi, size=(50, 3))
    frames = chain.fk_matrices(q)
    assert frames.shape == (50, 4, 4, 4)
    for k in range(q.shape[0]):
        ref = published_fk_by_hand(*q[k])
        np.testing.assert_allclose(frames[k], np.stack(ref), atol=1e-9)
    # single posture, Pose objects with frame names
    poses = chain.link_poses(q[0])
    assert [p.name for p in poses] == ["base_from_link1", "base_from_link2", "base_from_link3", "base_from_tool"]
    np.testing.assert_allclose(chain.base_from_tool(q[0]).matrix, published_fk_by_hand(*q[0])[-1], atol=1e-9)


def test_home_posture_of_published_arm():
    # theta = 0: link 2 straight up, the 68 mm forearm and the laser horizontal along +x
    T = published_chain().base_from_tool(np.zeros(3))
    np.testing.assert_allclose(T.t_mm, [118.0, 0.0, 200.0], atol=1e-12)
    np.testing.assert_allclose(T.R[:, 2], [1.0, 0.0, 0.0], atol=1e-12)


def test_standard_convention_matches_hand_written(rng):
    rows = [(90, 0, 120), (0, 250, 0), (-90, 30, 10), (45, 0, 80)]
    chain = chain_from_rows(rows, convention="standard", offsets_deg=[10, -20, 30, 0], directions=[1, -1, 1, -1])
    q = rng.uniform(-2, 2, size=(20, 4))
    T = chain.tool_matrices(q)
    for k in range(q.shape[0]):
        acc = np.eye(4)
        for (al, a, d), off, sgn, qi in zip(rows, [10, -20, 30, 0], [1, -1, 1, -1], q[k], strict=True):
            acc = acc @ Rz(sgn * qi + D(off)) @ Tz(d) @ Tx(a) @ Rx(D(al))
        np.testing.assert_allclose(T[k], acc, atol=1e-9)


def test_direction_and_offset_enter_as_theta():
    j = DHJoint(0.3, 20.0, 5.0, offset_rad=0.2, direction=-1)
    chain = DHChain((j,), "modified")
    np.testing.assert_allclose(chain.dh_theta([0.5]), [-0.5 + 0.2])
    np.testing.assert_allclose(chain.tool_matrices([0.5]), dh_matrix(0.3, 20.0, -0.3, 5.0), atol=1e-15)


def test_shapes_and_batch_consistency(rng):
    chain = published_chain()
    q = rng.uniform(-1, 1, size=(7, 3))
    batch = chain.tool_matrices(q)
    assert batch.shape == (7, 4, 4)
    single = np.stack([chain.tool_matrices(qk) for qk in q])
    np.testing.assert_allclose(batch, single, atol=1e-12)
    assert chain.jacobian(q).shape == (7, 6, 3)
    assert chain.jacobian(q[0]).shape == (6, 3)
    axes, pts = chain.joint_axes(q)
    assert axes.shape == (7, 3, 3) and pts.shape == (7, 3, 3)
    T, J = chain.forward_and_jacobian(q, [0, 0, 10])
    np.testing.assert_allclose(T, batch)
    np.testing.assert_allclose(J, chain.jacobian(q, [0, 0, 10]))


def test_pose_composition_uses_frame_names():
    chain = published_chain()
    base_from_tool = chain.base_from_tool(np.zeros(3))
    tool_from_cam = Pose.from_rt(np.eye(3), [0, 30, 0], "tool", "cam")
    base_from_cam = base_from_tool @ tool_from_cam
    assert base_from_cam.name == "base_from_cam"
    with pytest.raises(FrameMismatchError):
        _ = tool_from_cam @ base_from_tool


def _fd_jacobian(chain, q, p_tool, h=1e-6):
    n = q.size
    J = np.zeros((6, n))
    T0 = chain.tool_matrices(q)
    for i in range(n):
        dq = np.zeros(n)
        dq[i] = h
        Tp, Tm = chain.tool_matrices(q + dq), chain.tool_matrices(q - dq)
        pp, pm = Tp[:3, :3] @ p_tool + Tp[:3, 3], Tm[:3, :3] @ p_tool + Tm[:3, 3]
        J[:3, i] = (pp - pm) / (2 * h)
        J[3:, i] = (Rotation.from_matrix(Tp[:3, :3] @ T0[:3, :3].T).as_rotvec()
                    - Rotation.from_matrix(Tm[:3, :3] @ T0[:3, :3].T).as_rotvec()) / (2 * h)
    return J


@pytest.mark.parametrize("convention", ["modified", "standard"])
def test_jacobian_matches_finite_differences(convention, rng):
    rows = [(0, 0, 100), (-90, 50, 0), (0, 100, 0), (90, 20, 15)]
    chain = chain_from_rows(rows, convention=convention, offsets_deg=[5, -90, 180, 30], directions=[1, -1, 1, -1],
                            tool=Pose.from_rotvec([0.1, -0.2, 0.3], [5, 10, 68], "link4", "tool"))
    p_tool = np.array([3.0, -4.0, 25.0])
    for q in rng.uniform(-math.pi, math.pi, size=(10, 4)):
        J = chain.jacobian(q, p_tool)
        # central differences: error ~ h^2 * third derivative ~ 1e-12 * 300 mm, far below 1e-6
        np.testing.assert_allclose(J, _fd_jacobian(chain, q, p_tool), atol=1e-6)


def test_limits():
    chain = published_chain(limits_deg=[(-150, 150), (-90, 90), (-150, 60)])
    assert chain.within_limits(np.radians([0, 0, 0]))
    assert not chain.within_limits(np.radians([0, 95, 0]))
    np.testing.assert_array_equal(chain.within_limits(np.radians([[0, 0, 0], [0, 0, 61]])), [True, False])
    with pytest.raises(InputError, match=r"q2 = 61\.000 deg is outside its limits \[-150\.000, 60\.000\]"):
        chain.check_limits(np.radians([0, 0, 61]))
    wider = chain.with_limits(np.full(3, -4.0), np.full(3, 4.0))
    assert wider.within_limits(np.radians([0, 0, 200]))


def test_validation_errors():
    with pytest.raises(InputError, match="at least one joint"):
        DHChain(())
    with pytest.raises(InputError, match="convention"):
        DHChain((DHJoint(0, 0, 0),), "craig")
    with pytest.raises(InputError, match="direction"):
        DHJoint(0, 0, 0, direction=0)
    with pytest.raises(InputError, match="lower < upper"):
        DHJoint(0, 0, 0, lower_rad=1.0, upper_rad=1.0)
    with pytest.raises(InputError, match="a_mm: not finite"):
        DHJoint(0, float("nan"), 0)
    with pytest.raises(InputError, match="link1_from_tool"):
        DHChain((DHJoint(0, 0, 0),), tool=Pose.identity("link2", "tool"))
    with pytest.raises(InputError, match="not a rotation"):
        DHChain((DHJoint(0, 0, 0),), tool=np.diag([2.0, 1, 1, 1]))
    chain = published_chain()
    with pytest.raises(InputError, match=r"expected shape \(3,\), got \(2,\)"):
        chain.tool_matrices([0.0, 1.0])
    with pytest.raises(InputError, match=r"expected shape \(N, 3\)"):
        chain.tool_matrices(np.zeros((2, 4)))
    with pytest.raises(InputError, match="NaN"):
        chain.tool_matrices([0.0, float("nan"), 0.0])
    with pytest.raises(InputError, match="convention"):
        dh_matrix(0, 0, 0, 0, "craig")
    with pytest.raises(InputError, match="limits_deg: expected 3 values"):
        chain_from_rows([(0, 0, 0)] * 3, limits_deg=[(-1, 1)])
