"""The objective view's global search: grid scoring against a direct evaluation, and the
profiled refinement of a start far along the tilt/position valley."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from laserkit.markers._search import _canonical_grid, _grid_poses, _refine_poses, _wall_frame
from laserkit.markers.rig import objective_rig


def _wall_points(R, T, o, b, n, d):
    m = b @ R.T
    O = o @ R.T + T
    t = (d - O @ n) / (m @ n)
    return O + t[:, None] * m


def _direct_cost(P, R, o, b):
    """Points-to-lines cost of one rotation, its translation by plain least squares."""
    m = b @ R.T
    Ro = o @ R.T
    Q = np.eye(3)[None] - m[:, :, None] * m[:, None, :]
    A = Q.reshape(-1, 3)  # stacked projectors: sum_k |Q_k (P_k - R o_k - T)|^2
    rhs = np.einsum("kij,kj->ki", Q, P - Ro).reshape(-1)
    T, *_ = np.linalg.lstsq(A, rhs, rcond=None)
    r = np.einsum("kij,kj->ki", Q, P - Ro - T)
    return float(np.sum(r**2)), T


@pytest.fixture
def scene():
    rig = objective_rig()
    n = np.array([0.08, -0.05, 1.0])
    n /= np.linalg.norm(n)
    return rig.origins, rig.directions, n, 1800.0


def test_grid_scores_match_a_direct_evaluation(scene):
    o, b, n, d = scene
    rng = np.random.default_rng(3)
    R_true = Rotation.from_euler("xyz", [6.0, -9.0, 25.0], degrees=True).as_matrix()
    P_true = _wall_points(R_true, np.array([150.0, -40.0, 500.0]), o, b, n, d)
    P = np.array([P_true + rng.normal(0.0, 0.3, P_true.shape), P_true[[1, 0, 2, 4, 3]]])
    Rs, Ts, cs = _grid_poses(P, o, b, n, d, keep=5)
    assert Rs.shape == (2, 5, 3, 3) and Ts.shape == (2, 5, 3) and cs.shape == (2, 5)
    grid = _wall_frame(n)[None] @ _canonical_grid(75.0, 12.5, 15.0)
    for h in range(2):
        direct = []
        for R in grid:
            c, T = _direct_cost(P[h], R, o, b)
            front = (o @ R.T + T) @ n < d
            direct.append(c if front.all() and (b @ R.T @ n).min() > 0 else np.inf)
        order = np.argsort(direct)[:5]
        np.testing.assert_allclose(cs[h], np.array(direct)[order], rtol=1e-7, atol=1e-6)
        for j, g in enumerate(order):
            np.testing.assert_allclose(Rs[h, j], grid[g], atol=1e-12)
            np.testing.assert_allclose(Ts[h, j], _direct_cost(P[h], grid[g], o, b)[1], atol=1e-6)
    # The right assignment fits the lines far better than the swapped one.
    assert cs[0, 0] * 10 < cs[1, 0]


def test_refinement_crosses_the_tilt_valley(scene):
    """A start up to 15 deg off in tilt (where the grid leaves it), on the truth's side of
    the mirrored minimum, reaches the pose of noise-free spots; camera 2's position follows
    in closed form."""
    o, b, n, d = scene
    R_true = Rotation.from_euler("xyz", [8.0, -5.0, 2.0], degrees=True).as_matrix()
    T_true = np.array([200.0, -35.0, 600.0])
    P = _wall_points(R_true, T_true, o, b, n, d)
    R0 = np.array([Rotation.from_euler("xyz", e, degrees=True).as_matrix() @ R_true
                   for e in ([15.0, 0.0, 0.0], [0.0, -12.0, 4.0], [-6.0, 4.0, 0.0])])
    R, T, cost = _refine_poses(np.repeat(P[None], 3, axis=0), o, b, R0, n, d)
    for k in range(3):
        ang = np.degrees(Rotation.from_matrix(R[k] @ R_true.T).magnitude())
        assert ang < 0.01, (k, ang)
        np.testing.assert_allclose(T[k], T_true, atol=0.05)
        assert cost[k] < 1e-6


def test_refinement_never_accepts_a_pose_beyond_the_wall(scene):
    o, b, n, d = scene
    R_true = np.eye(3)
    P = _wall_points(R_true, np.array([0.0, 0.0, 1700.0]), o, b, n, d)  # camera 2 100 mm from the wall
    R, T, cost = _refine_poses(P[None], o, b, R_true[None], n, d)
    assert np.isfinite(cost[0])
    assert ((o @ R[0].T + T[0]) @ n < d).all()
