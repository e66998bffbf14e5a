"""The batched joint model (``_batch.BatchModel``) against the per-vector one (``joint_residuals``),
written independently: same residuals, same invalid geometries."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from laserkit.camera import inspect_camera
from laserkit.geometry import Plane, Pose
from laserkit.markers.model import spot_points
from laserkit.markers.objective_model import Observations, _model, joint_residuals, params_from_pose
from laserkit.markers.rig import objective_rig, subject_rig

CAM1 = inspect_camera()
CAM2 = inspect_camera().with_(name="cam2", dist=np.array([-0.08, 0.05, 0.001, -0.0005, 0.0]))
RIG1, RIG2 = subject_rig(), objective_rig()
WALL = Plane([0.05, -0.03, 1.0], 1850.0)
TRUTH = Pose.from_rt(Rotation.from_euler("xyz", [8, -5, 20], degrees=True).as_matrix(), [150.0, -35.0, 400.0],
                     "cam1", "cam2")


def observations(rng, fused):
    R, T = TRUTH.R, TRUTH.t_mm
    X1 = spot_points(RIG1, WALL)
    rig2_in_1 = type(RIG1)(tuple(type(b)(b.name, b.color, R @ b.origin_mm + T, R @ b.direction)
                                 for b in RIG2.beams), "cam1")
    X2 = spot_points(rig2_in_1, WALL)

    def grp(cam, X, idx):
        return (np.asarray(idx), cam.project(X[idx]) + rng.normal(0, 0.05, (len(idx), 2)),
                rng.uniform(0.03, 0.08, len(idx)))

    c1own, c1oth = grp(CAM1, X1, [0, 1, 2]), grp(CAM1, X2, [0, 1, 2, 4])
    if not fused:
        return Observations(c1own, c1oth)
    return Observations(c1own, c1oth, grp(CAM2, (X2 - T) @ R, [0, 1, 2, 3]), grp(CAM2, (X1 - T) @ R, [1, 2]))


@pytest.mark.parametrize("fused", [False, True])
def test_batched_residuals_equal_the_per_vector_model(rng, fused):
    obs = observations(rng, fused)
    cam2 = CAM2 if fused else None
    model = _model(CAM1, RIG1, RIG2, obs, cam2)
    x0 = params_from_pose(WALL, TRUTH)
    scale = np.array([0.05, 0.05, 50.0, 0.1, 0.1, 0.1, 100.0, 100.0, 100.0])
    X = x0 + rng.normal(size=(200, 9)) * scale * rng.uniform(0, 4, (200, 1))
    X[0] = x0
    X[1, 3:6] = [0.0, np.pi * 0.9, 0.0]  # camera 2 turned away from the wall
    X[2, 2] = -100.0  # the wall behind camera 1
    X[3, 6] = np.nan
    # Camera 2 moved out and turned 75 deg sideways: its beams still meet the wall ahead, camera
    # 1's spots lie behind it (only that makes the fused row invalid).
    X[4] = x0
    X[4, 6] = 600.0
    X[4, 3:6] = Rotation.from_euler("y", 75, degrees=True).as_rotvec()
    r = model.residuals(X)
    ref = np.array([joint_residuals(x, CAM1, RIG1, RIG2, obs, cam2) for x in X])
    assert r.shape == ref.shape == (200, 2 * obs.count())
    finite = np.isfinite(ref).all(axis=1)
    np.testing.assert_array_equal(np.isfinite(r).all(axis=1), finite)
    assert not finite[1:4].any() and finite.sum() > 100
    if fused:
        assert not finite[4]
    np.testing.assert_allclose(r[finite], ref[finite], rtol=1e-9, atol=1e-9)


def test_rows_pick_their_batch_elements_pixels(rng):
    """``sel`` maps each row to the observed pixels of one batch element (one assignment)."""
    obs_a, obs_b = observations(rng, False), observations(rng, False)
    model = _model(CAM1, RIG1, RIG2, obs_a)
    model.uv_oth = np.stack([obs_a.c1_other[1], obs_b.c1_other[1]])
    model.w_oth = np.stack([1.0 / obs_a.c1_other[2], 1.0 / obs_b.c1_other[2]])
    x0 = params_from_pose(WALL, TRUTH)
    X = x0 + rng.normal(size=(6, 9)) * 1e-3
    sel = np.array([0, 1, 1, 0, 1, 0])
    r = model.residuals(X, sel)
    for k, x in enumerate(X):
        obs = obs_a if sel[k] == 0 else obs_b
        obs = Observations(obs_a.c1_own, obs.c1_other)
        np.testing.assert_allclose(r[k], joint_residuals(x, CAM1, RIG1, RIG2, obs), rtol=1e-9, atol=1e-9)
